pub mod attach;
pub mod bench;
pub mod graph;
pub mod graph_bench;
pub mod ipc_bench;
pub mod learner_bench;
pub mod render;
pub mod sim_bench;
pub mod status;
pub mod train;

use anyhow::Context;
use common::config::ScenarioConfig;

/// The scenarios a command was given, or both presets when none.
pub fn scenario_names(given: &[String]) -> Vec<String> {
    if given.is_empty() {
        common::config::PRESETS
            .iter()
            .map(|s| s.to_string())
            .collect()
    } else {
        given.to_vec()
    }
}

/// A preset name or a TOML file, with a message that says which failed.
pub fn scenario(name_or_path: &str) -> anyhow::Result<ScenarioConfig> {
    ScenarioConfig::resolve(name_or_path).with_context(|| format!("scenario `{name_or_path}`"))
}

/// Writes `bytes` to `path` through a temporary file in the same folder and
/// a rename, so a reader never sees half a file; creates the folder.
pub fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> anyhow::Result<()> {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty());
    if let Some(dir) = dir {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let name = path
        .file_name()
        .with_context(|| format!("{} is not a file path", path.display()))?;
    let tmp = path.with_file_name(format!(
        ".{}.tmp{}",
        name.to_string_lossy(),
        std::process::id()
    ));
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path)
        .with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))
}
