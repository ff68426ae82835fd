pub mod attach;
pub mod bench;
pub mod bench_scaling;
pub mod calibrate_actors;
pub mod export;
pub mod graph;
pub mod graph_bench;
pub mod held_out;
pub mod hosts_bench;
pub mod ipc_bench;
pub mod join;
pub mod learner_bench;
pub mod log;
pub mod predictor_bench;
pub mod predictor_train;
pub mod render;
pub mod sim_bench;
pub mod status;
pub mod train;
pub mod view;

use anyhow::Context;
use common::config::ScenarioConfig;

/// The scenarios a command was given, or both presets when none.
/// `--actors N` as every command takes it: 1 to [`common::graph::MAX_ACTORS`]
/// (what one graph serves), checked as clap parses it.
pub fn actor_count(text: &str) -> Result<usize, String> {
    let n: usize = text
        .parse()
        .map_err(|_| format!("{text:?} is not a count of actors"))?;
    if (1..=common::graph::MAX_ACTORS).contains(&n) {
        Ok(n)
    } else {
        Err(format!("must lie in 1..={}", common::graph::MAX_ACTORS))
    }
}

pub fn scenario_names(given: &[String], default: &[&str]) -> Vec<String> {
    if given.is_empty() {
        default.iter().map(|s| s.to_string()).collect()
    } else {
        given.to_vec()
    }
}

/// A preset name or a TOML file, with a message that says which failed.
pub fn scenario(name_or_path: &str) -> anyhow::Result<ScenarioConfig> {
    ScenarioConfig::resolve(name_or_path).with_context(|| format!("scenario `{name_or_path}`"))
}

/// Writes `bytes` to `path` atomically (see
/// [`common::container::write_atomic`]).
pub fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> anyhow::Result<()> {
    Ok(common::container::write_atomic(path, bytes)?)
}

#[cfg(test)]
mod tests {
    #[test]
    fn an_actor_count_lies_in_what_a_graph_serves() {
        assert_eq!(super::actor_count("1"), Ok(1));
        assert_eq!(super::actor_count("64"), Ok(common::graph::MAX_ACTORS));
        for bad in ["0", "65", "-1", "two"] {
            assert!(super::actor_count(bad).is_err(), "{bad}");
        }
        assert_eq!(super::actor_count("65").unwrap_err(), "must lie in 1..=64");
    }
}
