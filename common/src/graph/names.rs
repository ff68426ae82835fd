//! The graph's names and files: run and host names, the per-user
//! shared-memory root and iceoryx2's settings, and the nodes of dead
//! processes.

use super::*;

/// Checks a run name: it becomes part of service names.
pub fn check_run_name(run: &str) -> Result<(), GraphError> {
    if run.is_empty()
        || run.len() > 64
        || !run
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
    {
        return Err(GraphError::Invalid {
            what: format!("run name {run:?}"),
            message: "use 1-64 letters, digits, '-' or '_'".into(),
        });
    }
    Ok(())
}

/// Checks a remote host's name: 1 to [`MAX_HOST_NAME`] letters, digits,
/// '-' or '_' (it becomes part of zenoh keys and of the host's own run
/// name).
pub fn check_host_name(host: &str) -> Result<(), GraphError> {
    if host.is_empty()
        || host.len() > MAX_HOST_NAME
        || !host
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
    {
        return Err(GraphError::Invalid {
            what: format!("host name {host:?}"),
            message: format!("use 1-{MAX_HOST_NAME} letters, digits, '-' or '_'"),
        });
    }
    Ok(())
}

/// Where this user's graphs keep iceoryx2's files: `$XDG_RUNTIME_DIR/td3dwa-iceoryx2`
/// where that is set (a folder of the user's own, made by the login
/// manager), else `td3dwa-iceoryx2-<uid>` in the temporary folder. Each
/// root is a domain of its own (its processes see no other root's
/// services), so a second `XDG_RUNTIME_DIR` gives one user two domains.
pub fn shm_root() -> std::path::PathBuf {
    match std::env::var_os("XDG_RUNTIME_DIR").map(std::path::PathBuf::from) {
        Some(d) if d.is_absolute() && d.is_dir() => d.join("td3dwa-iceoryx2"),
        _ => std::env::temp_dir().join(format!("td3dwa-iceoryx2-{}", user_id())),
    }
}

/// The effective user of this process (the owner of `/proc/self`).
pub(super) fn user_id() -> u32 {
    use std::os::unix::fs::MetadataExt;
    std::fs::metadata("/proc/self").map_or(0, |m| m.uid())
}

/// The iceoryx2 settings of every node of every graph, set here and never
/// read from a file: iceoryx2 would otherwise take `config/iceoryx2.toml`
/// from the working folder, or a user's or the system's, and share one
/// root (`/tmp/iceoryx2`) and one name prefix between all users, so a
/// second user's graph of the same run name could not start and a user
/// who made the root first could host another's services. Here the root
/// is [`shm_root`], made with mode 0700 and refused unless it is a
/// folder (not a link) of this user that no one else may write, and the
/// prefix of every shared-memory segment names the user.
pub fn iceoryx_config() -> Result<&'static Config, GraphError> {
    static CONFIG: std::sync::OnceLock<Result<Config, GraphError>> = std::sync::OnceLock::new();
    CONFIG
        .get_or_init(|| {
            let uid = user_id();
            let root = shm_root();
            check_private_dir(&root, uid)?;
            let mut cfg = Config::default();
            let path = format!("{}/", root.display());
            cfg.global.set_root_path(
                &iceoryx2::prelude::Path::new(path.as_bytes())
                    .map_err(ipc(format!("root folder {path}")))?,
            );
            // The root's hash too: a domain per root, for segments in
            // /dev/shm that do not live under the root.
            let domain = fnv1a(root.as_os_str().as_encoded_bytes());
            let prefix = format!("td3dwa{uid}_{:08x}_", domain as u32);
            // Event sockets are named `ROOT/PREFIX<30 digits>.event`, and
            // a Unix socket's path holds at most 107 bytes.
            let longest = path.len() + prefix.len() + 36;
            if longest > 107 {
                return Err(GraphError::Invalid {
                    what: format!("shared-memory folder {}", root.display()),
                    message: format!(
                        "too long: its event sockets' paths would take {longest} bytes, a Unix socket's at most 107; set XDG_RUNTIME_DIR to a folder of at most {} bytes",
                        107 - prefix.len() - 36 - "/td3dwa-iceoryx2/".len()
                    ),
                });
            }
            cfg.global.prefix = FileName::new(prefix.as_bytes()).map_err(ipc("file name prefix"))?;
            Ok(cfg)
        })
        .as_ref()
        .map_err(Clone::clone)
}

/// FNV-1a, 64 bits: a stable hash of a few bytes.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

/// Makes `dir` (mode 0700) where it is missing, and checks that it is a
/// folder of user `uid` that no other user may write or read.
pub(super) fn check_private_dir(dir: &std::path::Path, uid: u32) -> Result<(), GraphError> {
    use std::os::unix::fs::{DirBuilderExt, MetadataExt};
    let fail = |message: String| GraphError::Invalid {
        what: format!("shared-memory folder {}", dir.display()),
        message,
    };
    match std::fs::DirBuilder::new().mode(0o700).create(dir) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(fail(format!("cannot be made: {e}"))),
    }
    let m = std::fs::symlink_metadata(dir).map_err(|e| fail(e.to_string()))?;
    if !m.is_dir() || m.uid() != uid || m.mode() & 0o077 != 0 {
        return Err(fail(format!(
            "must be a folder (not a link) of user {uid} with mode 0700; it is {} of user {} with mode {:o}: another user may have made it, remove it",
            if m.is_dir() {
                "a folder"
            } else {
                "not a folder"
            },
            m.uid(),
            m.mode() & 0o7777
        )));
    }
    Ok(())
}

/// Removes what processes that died without cleaning up (SIGKILL, a
/// crash) left in shared memory; returns how many such nodes there were.
pub fn reclaim_dead_nodes() -> usize {
    quiet();
    let Ok(config) = iceoryx_config() else {
        return 0;
    };
    let mut dead = 0;
    let _ = Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Dead(d) = state {
            dead += 1;
            let _ = d.try_remove_stale_resources();
        }
        CallbackProgression::Continue
    });
    dead
}

/// Only iceoryx2's errors are shown.
fn quiet() {
    iceoryx2::prelude::set_log_level(LogLevel::Error);
}

/// A live process of some graph, from its iceoryx2 node.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LiveNode {
    pub run: String,
    /// sim, learner, actorN, launch, ...
    pub role: String,
    pub pid: i32,
}

/// The live nodes of every graph on this machine (names `run/role`).
pub fn live_nodes() -> Vec<LiveNode> {
    quiet();
    let mut out = Vec::new();
    let Ok(config) = iceoryx_config() else {
        return out;
    };
    let _ = Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Alive(view) = state
            && let Some(d) = view.details()
        {
            let name = d.name().as_str().to_string();
            if let Some((run, role)) = name.split_once('/') {
                out.push(LiveNode {
                    run: run.to_string(),
                    role: role.to_string(),
                    pid: d.process_id().value(),
                });
            }
        }
        CallbackProgression::Continue
    });
    out.sort_by(|a, b| (&a.run, &a.role).cmp(&(&b.run, &b.role)));
    out
}
