//! The zenoh sessions of the two ends, the run's certificates and each
//! host's credentials.
//!
//! The learner's end is a zenoh router listening on the run's endpoint;
//! a joining host is a client connecting to it. Both turn scouting off,
//! so they meet only at the endpoint named. A link's lease is 3 s: a host
//! that vanishes without closing its connection is gone within that.
//!
//! **Who may join.** The learner admits the hosts named when the run
//! starts (`launch train --listen ... --hosts a,b`), each with its own
//! credentials file, `runs/RUN/join/NAME.toml` (mode 0600): its name, a
//! zenoh `usrpwd` user and password of its own, and a certificate with
//! its name as common name, signed by the run's own certificate
//! authority (`runs/RUN/authority.toml`, made on the first start with
//! `rcgen`, kept for restarts). A name left out at a restart is revoked:
//! its file is removed and its user and certificate no longer get in.
//!
//! **TLS.** An endpoint `tls/HOST:PORT` (what `launch` makes of a bare
//! `HOST:PORT`) is mutual TLS 1.3: the host checks that the learner's
//! certificate names the address it dialled and is signed by the run's
//! authority (or, as zenoh always loads them too, by a public web
//! authority: someone with a publicly signed certificate for that very
//! address could pose as the learner); the learner checks that the
//! host's is the run's. Plain `tcp/` sends weights,
//! settings and transitions in clear, so it is taken only for a loopback
//! address or with `--insecure` ([`transport`]). The certificates' key
//! usages keep the roles apart: a host's certificate is for clients only,
//! so a host cannot pose as the learner to another host.
//!
//! **What a host may do** ([`serve_config_for_run`]): zenoh's access
//! control denies by default and allows each host, known by its user name
//! (and, over TLS, its certificate's common name), to put only under its
//! own `td3dwa/RUN/host/NAME/`, hold its own liveliness token, subscribe
//! to the weights and query the settings. It cannot put weights, answer a
//! query, or send as another host.

use anyhow::Context;
use base64::Engine;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Duration;
use zenoh::Wait;

/// How long a link lives without hearing from its peer.
pub const LEASE: Duration = Duration::from_secs(3);

/// The folder of the hosts' credentials files in a run's folder: one
/// `NAME.toml` per admitted host. Copy a host's file to that host.
pub const JOIN_DIR: &str = "join";

/// The run's certificate authority in its folder: its key and
/// certificate (mode 0600; never leaves the learner's host).
pub const AUTHORITY_FILE: &str = "authority.toml";

/// The router's dictionary of admitted users, beside it.
pub const USERS_FILE: &str = "zenoh-users.txt";

/// The host names `launch train --listen` admits when none are named.
pub const DEFAULT_HOSTS: [&str; 4] = ["host1", "host2", "host3", "host4"];

/// A host's credentials file: `runs/RUN/join/NAME.toml`.
pub fn credentials_path(dir: &Path, host: &str) -> PathBuf {
    dir.join(JOIN_DIR).join(format!("{host}.toml"))
}

/// One joining host's credentials: who it is in the run, and the
/// secrets that prove it.
#[derive(Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Credentials {
    pub run: String,
    /// The host's name in the run: its keys, its certificate's common name.
    pub host: String,
    pub user: String,
    pub password: String,
    /// The run's certificate authority (PEM): the learner's certificate
    /// must be signed by it.
    pub ca: String,
    /// This host's certificate (PEM), signed by the run's authority.
    pub certificate: String,
    /// This host's private key (PEM).
    pub key: String,
}

impl std::fmt::Debug for Credentials {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Credentials")
            .field("run", &self.run)
            .field("host", &self.host)
            .field("user", &self.user)
            .finish_non_exhaustive()
    }
}

/// Host `host`'s zenoh user in run `run`: one per host, so the access
/// control can tell hosts apart.
pub fn user_name(run: &str, host: &str) -> String {
    format!("td3dwa-{run}-{host}")
}

/// 128 bits from the OS's random source, in hex.
fn random_hex() -> anyhow::Result<String> {
    use std::io::Read;
    let mut bytes = [0u8; 16];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut bytes))
        .context("reading /dev/urandom for a password")?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

impl Credentials {
    /// Reads `path`; an error names the file and what is wrong.
    pub fn read(path: &Path) -> anyhow::Result<Self> {
        let c: Self = common::config::read_toml(path)?;
        crate::check_host_name(&c.host).with_context(|| format!("{}: `host`", path.display()))?;
        let plain =
            |s: &str| !s.is_empty() && s.chars().all(|ch| ch.is_ascii_graphic() && ch != ':');
        anyhow::ensure!(
            plain(&c.user) && plain(&c.password),
            "{}: `user` and `password` must be non-empty printable ASCII without ':' or spaces",
            path.display()
        );
        for (field, text) in [
            ("ca", &c.ca),
            ("certificate", &c.certificate),
            ("key", &c.key),
        ] {
            anyhow::ensure!(
                text.trim_start().starts_with("-----BEGIN "),
                "{}: `{field}` is not PEM text",
                path.display()
            );
        }
        Ok(c)
    }
}

/// The run's certificate authority: signs the learner's certificate and
/// each host's.
pub struct Authority {
    run: String,
    key: rcgen::KeyPair,
    /// Its self-signed certificate, PEM.
    pub certificate: String,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct AuthorityFile {
    run: String,
    key: String,
    certificate: String,
}

/// What the authority's certificate says: kept the same at every start,
/// so certificates signed before a restart verify after it.
fn authority_params(run: &str) -> rcgen::CertificateParams {
    let mut p = rcgen::CertificateParams::default();
    p.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Constrained(0));
    p.distinguished_name = rcgen::DistinguishedName::new();
    p.distinguished_name
        .push(rcgen::DnType::CommonName, format!("td3dwa run {run}"));
    p.key_usages = vec![
        rcgen::KeyUsagePurpose::KeyCertSign,
        rcgen::KeyUsagePurpose::DigitalSignature,
    ];
    p
}

/// A certificate of `common_name` for `names` (its subject alternative
/// names) used as `usage` says, signed by `issuer`; with its new key.
fn leaf(
    issuer: &rcgen::Issuer<'_, rcgen::KeyPair>,
    common_name: &str,
    names: Vec<String>,
    usage: rcgen::ExtendedKeyUsagePurpose,
) -> anyhow::Result<(String, String)> {
    let mut p = rcgen::CertificateParams::new(names).context("a certificate's names")?;
    p.distinguished_name
        .push(rcgen::DnType::CommonName, common_name);
    p.key_usages = vec![rcgen::KeyUsagePurpose::DigitalSignature];
    p.extended_key_usages = vec![usage];
    let key = rcgen::KeyPair::generate().context("a certificate's key")?;
    let cert = p.signed_by(&key, issuer).context("signing a certificate")?;
    Ok((cert.pem(), key.serialize_pem()))
}

impl Authority {
    /// A fresh one for `run`.
    pub fn generate(run: &str) -> anyhow::Result<Self> {
        let key = rcgen::KeyPair::generate().context("the run's authority key")?;
        let certificate = authority_params(run)
            .self_signed(&key)
            .context("the run's authority certificate")?
            .pem();
        Ok(Self {
            run: run.to_string(),
            key,
            certificate,
        })
    }

    /// The run's authority in `dir`, made and written if it is not there.
    pub fn in_run_folder(dir: &Path, run: &str) -> anyhow::Result<Self> {
        let path = dir.join(AUTHORITY_FILE);
        if path.exists() {
            let f: AuthorityFile = common::config::read_toml(&path)?;
            anyhow::ensure!(
                f.run == run,
                "{}: the authority of run `{}`, not `{run}`",
                path.display(),
                f.run
            );
            let key = rcgen::KeyPair::from_pem(&f.key)
                .map_err(|e| anyhow::anyhow!("{}: `key`: {e}", path.display()))?;
            return Ok(Self {
                run: f.run,
                key,
                certificate: f.certificate,
            });
        }
        let a = Self::generate(run)?;
        let text = format!(
            "# the run's certificate authority, written by launch train --listen:\n# it stays on this host\n{}",
            toml::to_string(&AuthorityFile {
                run: run.to_string(),
                key: a.key.serialize_pem(),
                certificate: a.certificate.clone(),
            })?
        );
        common::container::write_private(&path, text.as_bytes())?;
        Ok(a)
    }

    fn issuer(&self) -> anyhow::Result<rcgen::Issuer<'static, rcgen::KeyPair>> {
        let key = rcgen::KeyPair::from_pem(&self.key.serialize_pem())
            .context("the run's authority key")?;
        Ok(rcgen::Issuer::new(authority_params(&self.run), key))
    }

    /// New credentials for host `host`: a user and password, and a
    /// client certificate with the host's name as common name.
    pub fn host_credentials(&self, host: &str) -> anyhow::Result<Credentials> {
        crate::check_host_name(host)?;
        let (certificate, key) = leaf(
            &self.issuer()?,
            host,
            Vec::new(),
            rcgen::ExtendedKeyUsagePurpose::ClientAuth,
        )?;
        Ok(Credentials {
            run: self.run.clone(),
            host: host.to_string(),
            user: user_name(&self.run, host),
            password: random_hex()?,
            ca: self.certificate.clone(),
            certificate,
            key,
        })
    }

    /// The learner's server certificate for `names` (the addresses and
    /// host names hosts dial), made afresh at each start.
    pub fn learner_tls(&self, names: &[String]) -> anyhow::Result<ServerTls> {
        let (certificate, key) = leaf(
            &self.issuer()?,
            &format!("td3dwa run {} learner", self.run),
            names.to_vec(),
            rcgen::ExtendedKeyUsagePurpose::ServerAuth,
        )?;
        Ok(ServerTls {
            ca: self.certificate.clone(),
            certificate,
            key,
        })
    }
}

/// The learner's end's TLS material, PEM.
#[derive(Clone)]
pub struct ServerTls {
    pub ca: String,
    pub certificate: String,
    pub key: String,
}

/// The hosts a run admits, each with credentials in `dir/join/`:
/// existing files are kept (a restarted learner admits the hosts that
/// hold them), missing ones are made, and files of names not in `hosts`
/// are removed (those hosts are revoked). Writes the router's user
/// dictionary. Returns the credentials in the order of `hosts`, and the
/// names revoked.
pub fn admit(
    dir: &Path,
    run: &str,
    hosts: &[String],
) -> anyhow::Result<(Vec<Credentials>, Vec<String>)> {
    anyhow::ensure!(
        (1..=common::graph::MAX_HOSTS).contains(&hosts.len()),
        "--hosts: {} names; a run admits 1 to {}",
        hosts.len(),
        common::graph::MAX_HOSTS
    );
    for (i, h) in hosts.iter().enumerate() {
        crate::check_host_name(h).with_context(|| format!("--hosts: `{h}`"))?;
        anyhow::ensure!(!hosts[..i].contains(h), "--hosts: `{h}` is named twice");
    }
    let authority = Authority::in_run_folder(dir, run)?;
    let join = dir.join(JOIN_DIR);
    {
        use std::os::unix::fs::DirBuilderExt;
        std::fs::DirBuilder::new()
            .recursive(true)
            .mode(0o700)
            .create(&join)
            .with_context(|| format!("creating {}", join.display()))?;
    }
    let mut admitted = Vec::with_capacity(hosts.len());
    for h in hosts {
        let path = credentials_path(dir, h);
        let kept = if path.exists() {
            let c = Credentials::read(&path)?;
            anyhow::ensure!(
                c.run == run && &c.host == h && c.user == user_name(run, h),
                "{}: credentials of host `{}` (user `{}`) in run `{}`, not `{h}` (user `{}`) in `{run}`",
                path.display(),
                c.host,
                c.user,
                c.run,
                user_name(run, h)
            );
            // Signed by an authority since replaced: made again.
            (c.ca == authority.certificate).then_some(c)
        } else {
            None
        };
        let c = match kept {
            Some(c) => c,
            None => {
                let c = authority.host_credentials(h)?;
                let text = format!(
                    "# host `{h}` of run `{run}`, written by launch train --listen: copy it\n# to that host, which runs launch join ENDPOINT --credentials FILE\n{}",
                    toml::to_string(&c)?
                );
                common::container::write_private(&path, text.as_bytes())?;
                c
            }
        };
        admitted.push(c);
    }
    let mut revoked = Vec::new();
    for entry in std::fs::read_dir(&join).with_context(|| format!("reading {}", join.display()))? {
        let path = entry?.path();
        let Some(name) = path
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(|n| n.strip_suffix(".toml"))
        else {
            continue;
        };
        if !hosts.iter().any(|h| h == name) {
            std::fs::remove_file(&path).with_context(|| format!("removing {}", path.display()))?;
            revoked.push(name.to_string());
        }
    }
    let users: String = admitted
        .iter()
        .map(|c| format!("{}:{}\n", c.user, c.password))
        .collect();
    common::container::write_private(&dir.join(USERS_FILE), users.as_bytes())?;
    Ok((admitted, revoked))
}

/// How an endpoint carries the run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transport {
    /// `tls/`: mutual TLS with the run's certificates.
    Tls,
    /// `tcp/` to a loopback address: nothing leaves the machine.
    Loopback,
    /// `tcp/` elsewhere, with `--insecure`: everything in clear.
    Insecure,
}

/// `HOST:PORT` is `tls/HOST:PORT`: TLS unless said otherwise.
pub fn with_scheme(endpoint: &str) -> String {
    if endpoint.contains('/') {
        endpoint.to_string()
    } else {
        format!("tls/{endpoint}")
    }
}

/// The host part of `tcp/HOST:PORT` or `tls/HOST:PORT`, without the
/// brackets of an IPv6 address.
pub fn endpoint_host(endpoint: &str) -> Option<&str> {
    let (_, address) = endpoint.split_once('/')?;
    let address = address.split('#').next()?;
    let (host, port) = address.rsplit_once(':')?;
    port.parse::<u16>().ok()?;
    let host = host
        .strip_prefix('[')
        .and_then(|h| h.strip_suffix(']'))
        .unwrap_or(host);
    (!host.is_empty()).then_some(host)
}

/// Whether `endpoint` may carry the run: `tls/` always, `tcp/` to a
/// loopback address, or elsewhere only where `insecure` says so (the
/// caller warns). An error says what to write instead.
pub fn transport(endpoint: &str, insecure: bool) -> anyhow::Result<Transport> {
    let host = endpoint_host(endpoint).with_context(|| {
        format!("endpoint `{endpoint}`: expected tls/HOST:PORT (or tcp/HOST:PORT)")
    })?;
    match endpoint.split_once('/').map(|(s, _)| s) {
        Some("tls") => Ok(Transport::Tls),
        Some("tcp") => {
            let loopback = host == "localhost"
                || host
                    .parse::<std::net::IpAddr>()
                    .is_ok_and(|ip| ip.is_loopback());
            if loopback {
                Ok(Transport::Loopback)
            } else if insecure {
                Ok(Transport::Insecure)
            } else {
                anyhow::bail!(
                    "endpoint `{endpoint}`: plain TCP off this machine sends the run's weights, settings and transitions in clear; use tls/{} (the default for HOST:PORT), or pass --insecure",
                    endpoint.split_once('/').map_or("", |(_, a)| a)
                )
            }
        }
        _ => anyhow::bail!("endpoint `{endpoint}`: the scheme must be tls/ or tcp/"),
    }
}

/// What `--insecure` prints.
pub const INSECURE_WARNING: &str = "warning: --insecure: the run's weights, settings and transitions cross the network in clear, and anyone on the path can change them";

/// The names the learner's certificate carries for `endpoint` (its
/// address, unless it is a wildcard), the loopback names, this
/// machine's host name, and `extra` (`--tls-name`).
pub fn learner_names(endpoint: &str, extra: &[String]) -> Vec<String> {
    let mut names: Vec<String> = Vec::new();
    let mut add = |n: &str| {
        let n = n.trim();
        if !n.is_empty() && !names.iter().any(|m| m == n) {
            names.push(n.to_string());
        }
    };
    if let Some(h) = endpoint_host(endpoint) {
        let wildcard = h
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_unspecified());
        if !wildcard {
            add(h);
        }
    }
    for n in ["localhost", "127.0.0.1", "::1"] {
        add(n);
    }
    if let Ok(h) = std::fs::read_to_string("/etc/hostname") {
        add(&h);
    }
    for n in extra {
        add(n);
    }
    names
}

fn set(config: &mut zenoh::Config, key: &str, value: &str) -> anyhow::Result<()> {
    config
        .insert_json5(key, value)
        .map_err(|e| anyhow::anyhow!("zenoh setting {key} = {value}: {e}"))
}

fn quoted(s: &str) -> String {
    serde_json::to_string(s).expect("a string serialises")
}

fn base64(pem: &str) -> String {
    quoted(&base64::engine::general_purpose::STANDARD.encode(pem))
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
/// `users` (a dictionary file), over TLS with `tls` where it is given.
pub fn serve_config(
    endpoint: &str,
    users: &Path,
    tls: Option<&ServerTls>,
) -> anyhow::Result<zenoh::Config> {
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
    if let Some(t) = tls {
        set(
            &mut c,
            "transport/link/tls/root_ca_certificate_base64",
            &base64(&t.ca),
        )?;
        set(
            &mut c,
            "transport/link/tls/listen_certificate_base64",
            &base64(&t.certificate),
        )?;
        set(
            &mut c,
            "transport/link/tls/listen_private_key_base64",
            &base64(&t.key),
        )?;
        set(&mut c, "transport/link/tls/enable_mtls", "true")?;
    }
    Ok(c)
}

/// Every message kind zenoh's access control knows.
const ALL_MESSAGES: [&str; 9] = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
];

/// zenoh's access control for run `run` and its `hosts`: denied unless
/// allowed. Toward a host everything is allowed (the router sends what
/// the host subscribed to or asked). From host `H` (user `td3dwa-RUN-H`,
/// and over TLS the common name `H`): puts under `td3dwa/RUN/host/H/*`,
/// its token and the query whether its name is taken on
/// `td3dwa/RUN/host/H`, a subscriber on the weights and one on its own
/// acknowledgements (`td3dwa/RUN/ack/H`), a query for the settings.
/// Nothing else: no weights, no replies, no other host's keys.
pub fn access_control(run: &str, hosts: &[Credentials], tls: bool) -> serde_json::Value {
    use crate::keys;
    use serde_json::json;
    let mut rules = vec![
        json!({ "id": "toward-hosts", "messages": ALL_MESSAGES, "flows": ["egress"],
                "permission": "allow", "key_exprs": ["**"] }),
        json!({ "id": "weights", "messages": ["declare_subscriber"], "flows": ["ingress"],
                "permission": "allow", "key_exprs": [keys::weights(run)] }),
        json!({ "id": "settings", "messages": ["query"], "flows": ["ingress"],
                "permission": "allow", "key_exprs": [keys::config(run)] }),
    ];
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    for c in hosts {
        let (sends, token) = (format!("sends-{}", c.host), format!("token-{}", c.host));
        rules.push(
            json!({ "id": sends, "messages": ["put"], "flows": ["ingress"],
            "permission": "allow", "key_exprs": [keys::from_host(run, &c.host, "*")] }),
        );
        rules.push(
            json!({ "id": token, "messages": ["liveliness_token", "liveliness_query"],
            "flows": ["ingress"], "permission": "allow", "key_exprs": [keys::host(run, &c.host)] }),
        );
        let ack = format!("ack-{}", c.host);
        rules.push(
            json!({ "id": ack, "messages": ["declare_subscriber"], "flows": ["ingress"],
            "permission": "allow", "key_exprs": [keys::ack(run, &c.host)] }),
        );
        let mut subject = json!({ "id": format!("host-{}", c.host), "usernames": [c.user] });
        if tls {
            subject["cert_common_names"] = json!([c.host]);
        }
        subjects.push(subject);
        policies.push(json!({
            "rules": ["toward-hosts", "weights", "settings", sends, token, ack],
            "subjects": [format!("host-{}", c.host)],
        }));
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

/// [`serve_config`] for run `run` admitting `hosts`, with zenoh's access
/// control ([`access_control`]) and a size cap: a host's messages are at
/// most a batch of transitions, so a larger one is refused by zenoh
/// before it is assembled (the default is 1 GiB, copied whole before
/// anything could check it); 4 KiB above, for zenoh's own framing.
pub fn serve_config_for_run(
    endpoint: &str,
    users: &Path,
    run: &str,
    hosts: &[Credentials],
    tls: Option<&ServerTls>,
) -> anyhow::Result<zenoh::Config> {
    let mut c = serve_config(endpoint, users, tls)?;
    set(
        &mut c,
        "transport/link/rx/max_message_size",
        &(crate::wire::MAX_HOST_MESSAGE + 4096).to_string(),
    )?;
    // Sessions about the number of hosts (each may hold a stale one while
    // it reconnects), not zenoh's 1,000, and a short accept: a peer that
    // opens links and never finishes them holds little for long.
    let sessions = max_sessions(hosts.len());
    set(
        &mut c,
        "transport/unicast/max_sessions",
        &sessions.to_string(),
    )?;
    set(
        &mut c,
        "transport/unicast/accept_pending",
        &sessions.to_string(),
    )?;
    set(&mut c, "transport/unicast/accept_timeout", "3000")?;
    set(
        &mut c,
        "access_control",
        &access_control(run, hosts, tls.is_some()).to_string(),
    )?;
    Ok(c)
}

/// The sessions the learner's end accepts for `hosts` admitted hosts:
/// two each (one stale while it reconnects) and a few for strangers to
/// be refused on.
pub fn max_sessions(hosts: usize) -> usize {
    2 * hosts + 4
}

/// A joining host's end: a client of `endpoint` that takes no message
/// larger than a weights publication, with `credentials`
/// (none: as a stranger would try). Over `tls/`, the host presents its
/// certificate and takes a learner's certificate for the address it
/// dialled, signed by the run's authority (or a public web authority,
/// which zenoh always trusts as well).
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
    // What the learner's end sends is at most a weights publication:
    // larger is refused before it is assembled (zenoh's default, 1 GiB).
    set(
        &mut c,
        "transport/link/rx/max_message_size",
        &(crate::wire::MAX_LEARNER_MESSAGE + 4096).to_string(),
    )?;
    if let Some(cr) = credentials {
        set(&mut c, "transport/auth/usrpwd/user", &quoted(&cr.user))?;
        set(
            &mut c,
            "transport/auth/usrpwd/password",
            &quoted(&cr.password),
        )?;
        if endpoint.starts_with("tls/") {
            set(
                &mut c,
                "transport/link/tls/root_ca_certificate_base64",
                &base64(&cr.ca),
            )?;
            set(&mut c, "transport/link/tls/enable_mtls", "true")?;
            set(
                &mut c,
                "transport/link/tls/connect_certificate_base64",
                &base64(&cr.certificate),
            )?;
            set(
                &mut c,
                "transport/link/tls/connect_private_key_base64",
                &base64(&cr.key),
            )?;
        }
    }
    Ok(c)
}

/// How long a stopping bridge gives zenoh to close its session.
pub const CLOSE_WITHIN: Duration = Duration::from_secs(5);

/// Runs `closing` (which drops the last handle of a session, and what
/// else must end with it) on a thread of its own, and waits for it at
/// most [`CLOSE_WITHIN`]. zenoh's close waits for each link's writer, and
/// over TLS a writer stuck on a dead peer holds it for as long as TCP
/// retries (minutes): a bridge asked to stop would hang that long. Past
/// the limit it says so and goes on, and the process exits without it.
pub fn close_within(closing: impl FnOnce() + Send + 'static) {
    let (tx, rx) = std::sync::mpsc::channel();
    let spawned = std::thread::Builder::new()
        .name("close".into())
        .spawn(move || {
            closing();
            let _ = tx.send(());
        });
    if spawned.is_ok() && rx.recv_timeout(CLOSE_WITHIN).is_err() {
        eprintln!(
            "bridge-proc: zenoh did not close within {} s (a link stuck on a dead peer); leaving it",
            CLOSE_WITHIN.as_secs()
        );
    }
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
                let tls = if endpoint.starts_with("tls/") {
                    " Over TLS the learner's certificate must name the address dialled: start it with --tls-name ADDRESS if it listens on 0.0.0.0."
                } else {
                    ""
                };
                return Err(e.context(format!(
                    "no learner admitted us at {endpoint} within {} s (is launch train --listen running there, and is this a credentials file of that run that it still admits?){tls}",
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

    fn names(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn hosts_are_admitted_kept_and_revoked() {
        let dir = std::env::temp_dir().join(format!("td3dwa-bridge-cred-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let (a, revoked) = admit(&dir, "r1", &names(&["a", "b"])).unwrap();
        assert!(revoked.is_empty());
        assert_eq!(a.len(), 2);
        assert_eq!((a[0].host.as_str(), a[1].host.as_str()), ("a", "b"));
        assert_ne!(a[0].password, a[1].password, "one password per host");
        assert_ne!(a[0].user, a[1].user, "one user per host");
        assert_eq!(a[0].password.len(), 32);
        assert_eq!(
            Credentials::read(&credentials_path(&dir, "a")).unwrap(),
            a[0]
        );
        // A restart keeps the files the hosts hold, and adds new names.
        let (b, _) = admit(&dir, "r1", &names(&["a", "b", "c"])).unwrap();
        assert_eq!(&b[..2], &a[..]);
        // A name left out is revoked: its file goes, its user with it.
        let (c, revoked) = admit(&dir, "r1", &names(&["b", "c"])).unwrap();
        assert_eq!(revoked, ["a"]);
        assert!(!credentials_path(&dir, "a").exists());
        let users = std::fs::read_to_string(dir.join(USERS_FILE)).unwrap();
        assert_eq!(
            users,
            format!(
                "{}:{}\n{}:{}\n",
                c[0].user, c[0].password, c[1].user, c[1].password
            )
        );
        // Secrets: readable by their owner alone.
        use std::os::unix::fs::PermissionsExt;
        for f in [
            dir.join(USERS_FILE),
            dir.join(AUTHORITY_FILE),
            credentials_path(&dir, "b"),
        ] {
            let mode = std::fs::metadata(&f).unwrap().permissions().mode();
            assert_eq!(mode & 0o777, 0o600, "{}: {mode:o}", f.display());
        }
        // Names checked; another run's folder refused.
        for (hosts, says) in [
            (names(&["a", "a"]), "twice"),
            (names(&["a/b"]), "a/b"),
            (Vec::new(), "0 names"),
        ] {
            let e = format!("{:#}", admit(&dir, "r1", &hosts).unwrap_err());
            assert!(e.contains(says), "{e}");
        }
        let e = format!("{:#}", admit(&dir, "r2", &names(&["b"])).unwrap_err());
        assert!(e.contains(AUTHORITY_FILE) && e.contains("r1"), "{e}");
        // A damaged file names itself and its field.
        std::fs::write(
            credentials_path(&dir, "b"),
            toml::to_string(&Credentials {
                key: "not a key".into(),
                ..c[0].clone()
            })
            .unwrap(),
        )
        .unwrap();
        let e = format!(
            "{:#}",
            Credentials::read(&credentials_path(&dir, "b")).unwrap_err()
        );
        assert!(e.contains("b.toml") && e.contains("`key`"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn plain_tcp_leaves_the_machine_only_when_asked() {
        use Transport::*;
        for (endpoint, insecure, want) in [
            ("tls/10.0.0.5:7447", false, Some(Tls)),
            ("tcp/127.0.0.1:7447", false, Some(Loopback)),
            ("tcp/[::1]:7447", false, Some(Loopback)),
            ("tcp/localhost:7447", false, Some(Loopback)),
            ("tcp/10.0.0.5:7447", false, None),
            ("tcp/0.0.0.0:7447", false, None),
            ("tcp/10.0.0.5:7447", true, Some(Insecure)),
            ("udp/10.0.0.5:7447", true, None),
            ("tcp/10.0.0.5", true, None),
        ] {
            assert_eq!(transport(endpoint, insecure).ok(), want, "{endpoint}");
        }
        let e = transport("tcp/10.0.0.5:7447", false)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("tls/10.0.0.5:7447") && e.contains("--insecure"),
            "{e}"
        );
        assert_eq!(with_scheme("10.0.0.5:7447"), "tls/10.0.0.5:7447");
        assert_eq!(with_scheme("tcp/10.0.0.5:7447"), "tcp/10.0.0.5:7447");
    }

    #[test]
    fn the_learners_certificate_names_what_hosts_dial() {
        let n = learner_names("tls/10.0.0.5:7447", &names(&["gpu.lab"]));
        for want in ["10.0.0.5", "localhost", "127.0.0.1", "::1", "gpu.lab"] {
            assert!(n.iter().any(|m| m == want), "{want} in {n:?}");
        }
        let n = learner_names("tls/0.0.0.0:7447", &[]);
        assert!(!n.iter().any(|m| m == "0.0.0.0"), "{n:?}");
        assert_eq!(endpoint_host("tls/[::1]:7447"), Some("::1"));
    }

    #[test]
    fn the_configurations_are_accepted() {
        let a = Authority::generate("r").unwrap();
        let hosts = vec![
            a.host_credentials("h1").unwrap(),
            a.host_credentials("h2").unwrap(),
        ];
        let tls = a.learner_tls(&names(&["127.0.0.1"])).unwrap();
        let users = Path::new("/tmp/users.txt");
        serve_config_for_run("tls/127.0.0.1:7447", users, "r", &hosts, Some(&tls)).unwrap();
        serve_config_for_run("tcp/127.0.0.1:7447", users, "r", &hosts, None).unwrap();
        join_config("tls/127.0.0.1:7447", Some(&hosts[0])).unwrap();
        join_config("tcp/127.0.0.1:7447", None).unwrap();
        let acl = access_control("r", &hosts, true);
        assert_eq!(acl["subjects"][1]["cert_common_names"][0], "h2");
        assert_eq!(acl["default_permission"], "deny");
    }
}
