//! The byte layout of checkpoints and policy files: a magic line, a TOML
//! header, and binary sections whose lengths the header lists.
//!
//! ```text
//! td3-dwa <kind> 1\n          the magic line: kind and format version
//! <header length>\n           decimal, bytes
//! <header>                    TOML: the caller's fields plus `sections`
//! <section 0><section 1>...   raw bytes, lengths as listed in the header
//! ```
//!
//! The header stays readable with `head`; a truncated or foreign file is
//! an error naming what is wrong, never a panic.

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

pub const FORMAT_VERSION: u32 = 1;

/// The largest header accepted, bytes.
const MAX_HEADER: usize = 1 << 20;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ContainerError {
    #[error("not a td3-dwa {expected} file (it starts with {found:?})")]
    Magic { expected: String, found: String },
    #[error("format version {found}, this build reads {FORMAT_VERSION}")]
    Version { found: String },
    #[error("header: {0}")]
    Header(String),
    #[error("truncated: section `{name}` needs {len} bytes, {left} are left")]
    Truncated { name: String, len: u64, left: usize },
    #[error("{extra} bytes after the last section")]
    Trailing { extra: usize },
}

/// Named sections, in file order.
pub type Sections = Vec<(String, Vec<u8>)>;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Section {
    name: String,
    len: u64,
}

#[derive(Serialize, Deserialize)]
struct Envelope<H> {
    sections: Vec<Section>,
    #[serde(flatten)]
    header: H,
}

/// `header` and the named `sections` as one byte string of `kind`.
pub fn write<H: Serialize>(
    kind: &str,
    header: &H,
    sections: &[(&str, &[u8])],
) -> Result<Vec<u8>, ContainerError> {
    let envelope = Envelope {
        sections: sections
            .iter()
            .map(|(name, b)| Section {
                name: name.to_string(),
                len: b.len() as u64,
            })
            .collect(),
        header,
    };
    let text = toml::to_string(&envelope).map_err(|e| ContainerError::Header(e.to_string()))?;
    let mut out = format!("td3-dwa {kind} {FORMAT_VERSION}\n{}\n", text.len()).into_bytes();
    out.extend_from_slice(text.as_bytes());
    for (_, b) in sections {
        out.extend_from_slice(b);
    }
    Ok(out)
}

/// The header and the sections, by name in order, of a byte string of
/// `kind`.
pub fn read<H: DeserializeOwned>(
    kind: &str,
    bytes: &[u8],
) -> Result<(H, Sections), ContainerError> {
    let mut rest = bytes;
    let mut line = |what: &str| -> Result<String, ContainerError> {
        let end = rest
            .iter()
            .take(256)
            .position(|&b| b == b'\n')
            .ok_or_else(|| ContainerError::Header(format!("no {what} line")))?;
        let s = String::from_utf8_lossy(&rest[..end]).into_owned();
        rest = &rest[end + 1..];
        Ok(s)
    };
    let magic = line("magic").map_err(|_| ContainerError::Magic {
        expected: kind.into(),
        found: String::from_utf8_lossy(&bytes[..bytes.len().min(24)]).into_owned(),
    })?;
    let prefix = format!("td3-dwa {kind} ");
    let Some(version) = magic.strip_prefix(&prefix) else {
        return Err(ContainerError::Magic {
            expected: kind.into(),
            found: magic,
        });
    };
    if version != FORMAT_VERSION.to_string() {
        return Err(ContainerError::Version {
            found: version.into(),
        });
    }
    let len_line = line("header length")?;
    let len: usize = len_line
        .trim()
        .parse()
        .ok()
        .filter(|&n| n <= MAX_HEADER)
        .ok_or_else(|| ContainerError::Header(format!("bad header length {len_line:?}")))?;
    if rest.len() < len {
        return Err(ContainerError::Truncated {
            name: "header".into(),
            len: len as u64,
            left: rest.len(),
        });
    }
    let text = std::str::from_utf8(&rest[..len])
        .map_err(|e| ContainerError::Header(format!("not UTF-8: {e}")))?;
    rest = &rest[len..];
    let envelope: Envelope<H> =
        toml::from_str(text).map_err(|e| ContainerError::Header(e.to_string()))?;
    let mut sections = Vec::with_capacity(envelope.sections.len());
    for s in envelope.sections {
        if (rest.len() as u64) < s.len {
            return Err(ContainerError::Truncated {
                name: s.name,
                len: s.len,
                left: rest.len(),
            });
        }
        let (head, tail) = rest.split_at(s.len as usize);
        sections.push((s.name, head.to_vec()));
        rest = tail;
    }
    if !rest.is_empty() {
        return Err(ContainerError::Trailing { extra: rest.len() });
    }
    Ok((envelope.header, sections))
}

/// A file that could not be written.
#[derive(Debug, thiserror::Error)]
#[error("{action} {path}: {source}")]
pub struct FileError {
    pub action: &'static str,
    pub path: std::path::PathBuf,
    pub source: std::io::Error,
}

/// Writes `bytes` to `path` through a temporary file in the same folder and
/// a rename, so a reader never sees half a file; creates the folder. Every
/// checkpoint, policy, log and result file goes through here.
pub fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> Result<(), FileError> {
    write_atomic_mode(path, bytes, 0o666, false)
}

/// [`write_atomic`] that also reaches the disk before it returns: the
/// file's data is synced before the rename and the folder after it, so a
/// power cut leaves the old file or the new one, never an empty name
/// (ext4 and xfs may otherwise commit the rename before the data).
/// Checkpoints and policies go through here.
pub fn write_durable(path: &std::path::Path, bytes: &[u8]) -> Result<(), FileError> {
    write_atomic_mode(path, bytes, 0o666, true)
}

/// [`write_atomic`] for a secret: the file is readable by its owner
/// alone (mode 0600) from the moment it exists.
pub fn write_private(path: &std::path::Path, bytes: &[u8]) -> Result<(), FileError> {
    write_atomic_mode(path, bytes, 0o600, true)
}

/// [`write_atomic`] with the temporary file created with `mode` (before
/// the umask), synced to the disk with its folder where `sync` says. A
/// write that fails (a full disk) removes its temporary file.
fn write_atomic_mode(
    path: &std::path::Path,
    bytes: &[u8],
    mode: u32,
    sync: bool,
) -> Result<(), FileError> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let fail = |action, path: &std::path::Path| {
        let path = path.to_path_buf();
        move |source| FileError {
            action,
            path,
            source,
        }
    };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(fail("creating", dir))?;
    }
    let name = path.file_name().ok_or_else(|| FileError {
        action: "writing",
        path: path.to_path_buf(),
        source: std::io::Error::other("not a file path"),
    })?;
    let tmp = path.with_file_name(format!(
        ".{}.tmp{}",
        name.to_string_lossy(),
        std::process::id()
    ));
    let _ = std::fs::remove_file(&tmp);
    let written = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(mode)
        .open(&tmp)
        .and_then(|mut f| {
            f.write_all(bytes)?;
            if sync { f.sync_all() } else { Ok(()) }
        })
        .map_err(fail("writing", &tmp))
        .and_then(|()| std::fs::rename(&tmp, path).map_err(fail("renaming to", path)));
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written?;
    if sync {
        sync_dir(path)?;
    }
    Ok(())
}

/// Syncs the folder that holds `path` (its entries: a rename in it).
pub fn sync_dir(path: &std::path::Path) -> Result<(), FileError> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => std::path::Path::new("."),
    };
    std::fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(|source| FileError {
            action: "syncing",
            path: dir.to_path_buf(),
            source,
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    struct H {
        episodes: u64,
        name: String,
    }

    fn sample() -> Vec<u8> {
        let h = H {
            episodes: 7,
            name: "x".into(),
        };
        write("checkpoint", &h, &[("a", b"abc"), ("b", &[0u8, 255, 10])]).unwrap()
    }

    #[test]
    fn round_trips() {
        let (h, s): (H, _) = read("checkpoint", &sample()).unwrap();
        assert_eq!(h.episodes, 7);
        assert_eq!(s[0], ("a".to_string(), b"abc".to_vec()));
        assert_eq!(s[1].1, vec![0u8, 255, 10]);
        assert!(sample().starts_with(b"td3-dwa checkpoint 1\n"));
    }

    #[test]
    fn damage_is_an_error_that_says_what() {
        let bytes = sample();
        let e = |b: &[u8], kind: &str| read::<H>(kind, b).unwrap_err().to_string();
        assert!(e(&bytes, "policy").contains("not a td3-dwa policy"));
        assert!(e(&bytes[..bytes.len() - 2], "checkpoint").contains("section `b`"));
        let mut long = bytes.clone();
        long.push(1);
        assert!(e(&long, "checkpoint").contains("1 bytes after"));
        assert!(e(b"", "checkpoint").contains("not a td3-dwa"));
        let v2 = String::from_utf8_lossy(&bytes).replacen("checkpoint 1", "checkpoint 2", 1);
        assert!(e(v2.as_bytes(), "checkpoint").contains("format version 2"));
        let bad = String::from_utf8_lossy(&bytes).replacen("episodes = 7", "episodes = \"7\"", 1);
        assert!(e(bad.as_bytes(), "checkpoint").contains("header"));
    }
}
