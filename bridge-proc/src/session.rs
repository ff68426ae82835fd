//! The zenoh sessions of the two ends, and the run's credentials.
//!
//! The learner's end is a zenoh router listening on the run's endpoint;
//! a joining host is a client connecting to it. Both turn scouting off,
//! so they meet only at the endpoint named, and the router admits only
//! peers that present the run's user and password (zenoh's `usrpwd`
//! authentication: the router holds a dictionary file of `user:password`
//! lines, a client its pair). A link's lease is 3 s: a host that vanishes
//! without closing its connection is gone within that.

use anyhow::Context;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::time::Duration;
use zenoh::Wait;

/// How long a link lives without hearing from its peer.
pub const LEASE: Duration = Duration::from_secs(3);

/// The file of a run's credentials in its folder: what `launch join`
/// needs, besides the endpoint. Copy it to the joining host.
pub const CREDENTIALS_FILE: &str = "join.toml";

/// The router's dictionary of admitted users, beside it.
pub const USERS_FILE: &str = "zenoh-users.txt";

/// A run's user and password.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Credentials {
    pub run: String,
    pub user: String,
    pub password: String,
}

impl Credentials {
    /// Fresh ones for `run`: a 128-bit password from the OS's random
    /// source.
    pub fn generate(run: &str) -> anyhow::Result<Self> {
        use std::io::Read;
        let mut bytes = [0u8; 16];
        std::fs::File::open("/dev/urandom")
            .and_then(|mut f| f.read_exact(&mut bytes))
            .context("reading /dev/urandom for the run's password")?;
        Ok(Self {
            run: run.to_string(),
            user: format!("td3dwa-{run}"),
            password: bytes.iter().map(|b| format!("{b:02x}")).collect(),
        })
    }

    /// Reads `path`; an error names the file and what is wrong.
    pub fn read(path: &Path) -> anyhow::Result<Self> {
        let c: Self = common::config::read_toml(path)?;
        anyhow::ensure!(
            !c.user.is_empty() && !c.user.contains(':') && !c.password.is_empty(),
            "{}: `user` must be non-empty without ':', `password` non-empty",
            path.display()
        );
        Ok(c)
    }

    /// This run's credentials in `dir`, written (with the router's
    /// dictionary) if they are not there yet: a learner started again
    /// keeps the ones its hosts hold.
    pub fn in_run_folder(dir: &Path, run: &str) -> anyhow::Result<Self> {
        let path = dir.join(CREDENTIALS_FILE);
        let c = if path.exists() {
            let c = Self::read(&path)?;
            anyhow::ensure!(
                c.run == run,
                "{}: credentials of run `{}`, not `{run}`",
                path.display(),
                c.run
            );
            c
        } else {
            let c = Self::generate(run)?;
            let text = format!(
                "# written by launch train --listen: copy it to a host that runs\n# launch join, which reads it with --credentials\n{}",
                toml::to_string(&c)?
            );
            common::container::write_private(&path, text.as_bytes())?;
            c
        };
        common::container::write_private(
            &dir.join(USERS_FILE),
            format!("{}:{}\n", c.user, c.password).as_bytes(),
        )?;
        Ok(c)
    }
}

fn set(config: &mut zenoh::Config, key: &str, value: &str) -> anyhow::Result<()> {
    config
        .insert_json5(key, value)
        .map_err(|e| anyhow::anyhow!("zenoh setting {key} = {value}: {e}"))
}

fn quoted(s: &str) -> String {
    serde_json::to_string(s).expect("a string serialises")
}

/// What both ends share: no scouting, the lease.
fn base(mode: &str) -> anyhow::Result<zenoh::Config> {
    let mut c = zenoh::Config::default();
    set(&mut c, "mode", &quoted(mode))?;
    set(&mut c, "scouting/multicast/enabled", "false")?;
    set(&mut c, "scouting/gossip/enabled", "false")?;
    set(
        &mut c,
        "transport/link/tx/lease",
        &LEASE.as_millis().to_string(),
    )?;
    Ok(c)
}

/// The learner's end: a router on `endpoint` admitting the users in
/// `users` (a dictionary file).
pub fn serve_config(endpoint: &str, users: &Path) -> anyhow::Result<zenoh::Config> {
    let mut c = base("router")?;
    set(
        &mut c,
        "listen/endpoints",
        &format!("[{}]", quoted(endpoint)),
    )?;
    set(
        &mut c,
        "transport/auth/usrpwd/dictionary_file",
        &quoted(&users.display().to_string()),
    )?;
    Ok(c)
}

/// [`serve_config`] for run `run`, with zenoh's access control on the
/// joined hosts (every session of `user`, the run's one user): they may
/// not put (or delete) on the run's weights or settings keys, and may not
/// declare a queryable or send a reply anywhere. So the weights a host
/// gets come from the learner's end alone, and a host cannot answer
/// another's query for the run's settings (with a settings file of its
/// own, a room of 1e9 m, say). What is not refused is allowed: a host
/// puts under `td3dwa/RUN/host/NAME/`, subscribes to the weights, queries
/// the settings and holds a liveliness token, as `bridge-proc join` does.
/// That every host is one user means one host can still send as another:
/// per-host credentials are not built.
pub fn serve_config_for_run(
    endpoint: &str,
    users: &Path,
    run: &str,
    user: &str,
) -> anyhow::Result<zenoh::Config> {
    let mut c = serve_config(endpoint, users)?;
    // A host's messages are at most a batch of transitions: a larger one
    // is refused by zenoh before it is assembled (the default is 1 GiB,
    // copied whole before anything could check it). 4 KiB above, for
    // zenoh's own framing.
    set(
        &mut c,
        "transport/link/rx/max_message_size",
        &(crate::wire::MAX_HOST_MESSAGE + 4096).to_string(),
    )?;
    let learners_keys = [crate::keys::weights(run), crate::keys::config(run)];
    set(
        &mut c,
        "access_control",
        &format!(
            r#"{{
  enabled: true,
  default_permission: "allow",
  rules: [
    {{ id: "learners-keys", messages: ["put", "delete"], flows: ["ingress"], permission: "deny", key_exprs: [{}, {}] }},
    {{ id: "no-answers", messages: ["declare_queryable", "reply"], flows: ["ingress"], permission: "deny", key_exprs: ["**"] }},
  ],
  subjects: [ {{ id: "hosts", usernames: [{}] }} ],
  policies: [ {{ rules: ["learners-keys", "no-answers"], subjects: ["hosts"] }} ],
}}"#,
            quoted(&learners_keys[0]),
            quoted(&learners_keys[1]),
            quoted(user)
        ),
    )?;
    Ok(c)
}

/// A joining host's end: a client of `endpoint`, with `credentials`
/// (none: as a stranger would try).
pub fn join_config(
    endpoint: &str,
    credentials: Option<&Credentials>,
) -> anyhow::Result<zenoh::Config> {
    let mut c = base("client")?;
    set(
        &mut c,
        "connect/endpoints",
        &format!("[{}]", quoted(endpoint)),
    )?;
    if let Some(cr) = credentials {
        set(&mut c, "transport/auth/usrpwd/user", &quoted(&cr.user))?;
        set(
            &mut c,
            "transport/auth/usrpwd/password",
            &quoted(&cr.password),
        )?;
    }
    Ok(c)
}

/// Opens a session, or an error naming the endpoint.
pub fn open(config: zenoh::Config, endpoint: &str) -> anyhow::Result<zenoh::Session> {
    zenoh::open(config)
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh at {endpoint}: {e}"))
}

/// Opens a client session to `endpoint`, trying again each second until
/// `patience` has passed (the learner's end may not be up yet).
pub fn connect(
    endpoint: &str,
    credentials: &Credentials,
    patience: Duration,
) -> anyhow::Result<zenoh::Session> {
    let start = std::time::Instant::now();
    loop {
        match open(join_config(endpoint, Some(credentials))?, endpoint) {
            Ok(s) => return Ok(s),
            Err(e) if start.elapsed() >= patience => {
                return Err(e.context(format!(
                    "no learner admitted us at {endpoint} within {} s (is launch train --listen running there, and are these its credentials?)",
                    patience.as_secs()
                )));
            }
            Err(_) => std::thread::sleep(Duration::from_secs(1)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn credentials_are_kept_and_checked() {
        let dir = std::env::temp_dir().join(format!("td3dwa-bridge-cred-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let a = Credentials::in_run_folder(&dir, "r1").unwrap();
        assert_eq!(a.password.len(), 32);
        let b = Credentials::in_run_folder(&dir, "r1").unwrap();
        assert_eq!(a, b, "a restarted learner keeps its credentials");
        let users = std::fs::read_to_string(dir.join(USERS_FILE)).unwrap();
        assert_eq!(users, format!("{}:{}\n", a.user, a.password));
        // Secrets: readable by their owner alone.
        use std::os::unix::fs::PermissionsExt;
        for f in [CREDENTIALS_FILE, USERS_FILE] {
            let mode = std::fs::metadata(dir.join(f)).unwrap().permissions().mode();
            assert_eq!(mode & 0o777, 0o600, "{f}: {mode:o}");
        }
        let e = Credentials::in_run_folder(&dir, "r2")
            .unwrap_err()
            .to_string();
        assert!(e.contains("join.toml") && e.contains("r1"), "{e}");
        std::fs::write(dir.join(CREDENTIALS_FILE), "run = \"r1\"\nuser = \"u\"\n").unwrap();
        let e = format!(
            "{:#}",
            Credentials::read(&dir.join(CREDENTIALS_FILE)).unwrap_err()
        );
        assert!(e.contains("join.toml") && e.contains("password"), "{e}");
        assert_ne!(Credentials::generate("r1").unwrap().password, a.password);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_configurations_are_accepted() {
        let users = Path::new("/tmp/users.txt");
        serve_config("tcp/127.0.0.1:7447", users).unwrap();
        let c = Credentials::generate("r").unwrap();
        join_config("tcp/127.0.0.1:7447", Some(&c)).unwrap();
        join_config("tcp/127.0.0.1:7447", None).unwrap();
    }
}
