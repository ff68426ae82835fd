//! The learner process's settings as one type: `learner-proc` parses its
//! command line into [`LearnerArgs`], and `launch train` writes it with
//! [`LearnerArgs::to_args`], so a flag is named in one place.

use std::path::PathBuf;

#[derive(Debug, Clone, PartialEq, clap::Parser)]
#[command(
    name = "learner-proc",
    about = "The td3-dwa learner: replay and TD3/DQN over iceoryx2"
)]
pub struct LearnerArgs {
    #[arg(long)]
    pub run: String,
    /// Training settings (TOML, as `launch train --config`).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Overrides the config's `algorithm`.
    #[arg(long, value_enum)]
    pub algorithm: Option<crate::train::Algorithm>,
    /// Updates between weight publications.
    #[arg(long, default_value_t = 100)]
    pub publish_every: u64,
    /// The checkpoint file: resumed from when it exists, written every
    /// `--checkpoint-every` updates, every `--checkpoint-secs` seconds and
    /// on stop.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    #[arg(long, default_value_t = 5000)]
    pub checkpoint_every: u64,
    /// Seconds between checkpoints, whatever the count (0: by count only).
    #[arg(long, default_value_t = 30)]
    pub checkpoint_secs: u64,
    /// A file that holds the latest published weights version, written
    /// before each publication. A restarted learner, with a checkpoint or
    /// without one, continues above it.
    #[arg(long)]
    pub version_file: Option<PathBuf>,
    /// Where the final policy goes on stop (as `launch train`'s
    /// `policy.bin`).
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// Stop after this many updates (0: run until stopped).
    #[arg(long, default_value_t = 0)]
    pub max_updates: u64,
    /// The scenario the actors' transitions come from (as sim-proc's
    /// `--scenario`): it bounds the observations and rewards the learner
    /// accepts (`common::graph::TransitionBounds`).
    #[arg(long, default_value = "room-10x15")]
    pub scenario: String,
    /// A mixture of scenarios instead (as sim-proc's `--mixture`).
    #[arg(long, conflicts_with = "scenario")]
    pub mixture: Option<PathBuf>,
    /// Keep the replay memory in each checkpoint too, so a learner
    /// started again resumes with its memory instead of an empty one. A
    /// full memory of the default 1,000,000 transitions of 41 numbers
    /// adds about 350 MB to each checkpoint.
    #[arg(long)]
    pub keep_replay: bool,
}

impl LearnerArgs {
    /// Settings for the learner of `run`, every other one at its default.
    pub fn new(run: &str) -> Self {
        <Self as clap::Parser>::parse_from(["learner-proc", "--run", run])
    }

    /// The command line that [`clap::Parser::parse_from`] reads back into
    /// these settings.
    pub fn to_args(&self) -> Vec<String> {
        let mut out: Vec<String> = Vec::new();
        let mut put = |flag: &str, value: String| {
            out.push(format!("--{flag}"));
            out.push(value);
        };
        let path = |p: &PathBuf| p.display().to_string();
        put("run", self.run.clone());
        if let Some(c) = &self.config {
            put("config", path(c));
        }
        if let Some(a) = self.algorithm {
            put("algorithm", a.as_str().into());
        }
        put("publish-every", self.publish_every.to_string());
        if let Some(c) = &self.checkpoint {
            put("checkpoint", path(c));
        }
        put("checkpoint-every", self.checkpoint_every.to_string());
        put("checkpoint-secs", self.checkpoint_secs.to_string());
        if let Some(v) = &self.version_file {
            put("version-file", path(v));
        }
        if let Some(p) = &self.policy {
            put("policy", path(p));
        }
        put("max-updates", self.max_updates.to_string());
        // The two conflict: a mixture, or the scenario.
        match &self.mixture {
            Some(m) => put("mixture", path(m)),
            None => put("scenario", self.scenario.clone()),
        }
        if self.keep_replay {
            out.push("--keep-replay".into());
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    fn back(a: &LearnerArgs) -> LearnerArgs {
        LearnerArgs::parse_from(std::iter::once("learner-proc".to_string()).chain(a.to_args()))
    }

    #[test]
    fn settings_written_as_a_command_line_read_back_the_same() {
        let mut a = LearnerArgs::new("demo");
        assert_eq!(back(&a), a);
        a.config = Some("small.toml".into());
        a.algorithm = Some(crate::train::Algorithm::Dqn);
        a.checkpoint = Some("runs/demo/learner.bin".into());
        a.checkpoint_every = 1000;
        a.version_file = Some("runs/demo/weights.version".into());
        a.policy = Some("runs/demo/policy.bin".into());
        a.keep_replay = true;
        a.scenario = "crowd-10x15".into();
        assert_eq!(back(&a), a);
        a.mixture = Some("mixture.toml".into());
        a.scenario = LearnerArgs::new("demo").scenario;
        assert_eq!(back(&a), a);
    }
}
