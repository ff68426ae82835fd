//! The actor process's settings as one type: `planner-proc` parses its
//! command line into [`ActorArgs`], and whoever starts one (`launch train`,
//! `launch join`, `launch attach`, the evaluation graph) writes it with
//! [`ActorArgs::to_args`], so a flag is named in one place.

use crate::PlannerName;
use crate::actor::{ActorSettings, EpsilonSchedule, Pace};
use crate::learned::Policy;
use anyhow::Context;
use common::config::ScenarioConfig;
use common::graph::SlotMode;
use common::planner_config::PlannerConfig;
use std::path::PathBuf;

#[derive(Debug, Clone, PartialEq, clap::Parser)]
#[command(
    name = "planner-proc",
    about = "A td3-dwa actor: drives one simulator slot over iceoryx2"
)]
pub struct ActorArgs {
    #[arg(long)]
    pub run: String,
    /// The slot of `sim-proc` to drive.
    #[arg(long, default_value_t = 0)]
    pub slot: usize,
    /// The scenario `sim-proc` serves (its robot, control period and
    /// episode length; each episode's map comes from the simulator).
    #[arg(long, default_value = "room-10x15")]
    pub scenario: String,
    /// Must match `sim-proc --mode`.
    #[arg(long, value_enum, default_value_t = SlotMode::Train)]
    pub mode: SlotMode,
    /// Eval: any planner. Train: td3 or dqn (the policy acts), td3-dwa or
    /// dqn-dwa (the fused planner acts, its commands are the actions).
    #[arg(long, value_enum, default_value_t = PlannerName::Td3)]
    pub planner: PlannerName,
    /// A policy file instead of the graph's published weights (eval).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Planner settings (TOML: [path], [dwa], [teb]). Default: built in.
    #[arg(long)]
    pub planner_config: Option<PathBuf>,
    /// Training exploration.
    #[arg(long, value_enum, default_value_t = EpsilonSchedule::Paper)]
    pub epsilon: EpsilonSchedule,
    /// The paper's schedule: epsilon at the first episode, its decay per
    /// episode, its floor.
    #[arg(long, default_value_t = 1.0)]
    pub epsilon_start: f32,
    #[arg(long, default_value_t = 0.992)]
    pub epsilon_decay: f32,
    #[arg(long, default_value_t = 0.05)]
    pub epsilon_min: f32,
    /// Episodes this actor already ran (a restart goes on with its
    /// schedule).
    #[arg(long, default_value_t = 0)]
    pub first_episode: u64,
    /// This actor's index and the number of actors (for `--epsilon apex`).
    #[arg(long, default_value_t = 0)]
    pub actor: usize,
    #[arg(long, default_value_t = 1)]
    pub actors: usize,
    /// Transitions per message to the learner.
    #[arg(long, default_value_t = 32)]
    pub batch: usize,
    /// n of the n-step returns, and the discount.
    #[arg(long, default_value_t = 3)]
    pub n_step: usize,
    #[arg(long, default_value_t = 0.99)]
    pub gamma: f32,
    /// Gaussian noise on a continuous policy's action (window coordinates).
    #[arg(long, default_value_t = 0.1)]
    pub action_noise: f32,
    /// Seeds exploration.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Record episodes into DIR as MCAP (`launch view DIR` shows them,
    /// live while the graph runs).
    #[arg(long, value_name = "DIR")]
    pub record: Option<PathBuf>,
    /// With --record: every Nth episode of this actor (the first, the
    /// (N+1)-th, ...).
    #[arg(long, default_value_t = 1)]
    pub record_every: u64,
    /// Train: the actors together take at most this many steps per
    /// learner update (beyond --warmup), waiting for the learner's next
    /// weights otherwise; this actor takes its 1/--actors share.
    #[arg(long, value_name = "RATIO")]
    pub pace: Option<f32>,
    /// With --pace: the transitions the learner stores before it updates.
    #[arg(long, default_value_t = 2000)]
    pub warmup: u64,
}

impl ActorArgs {
    /// The actor these settings describe: the scenario and planner
    /// settings they name read, and the policy file where one is given.
    pub fn settings(&self) -> anyhow::Result<(ActorSettings, Option<Policy>)> {
        let scenario = ScenarioConfig::resolve(&self.scenario)
            .with_context(|| format!("scenario `{}`", self.scenario))?;
        let planner_config = match &self.planner_config {
            Some(p) => PlannerConfig::from_file(p)?,
            None => PlannerConfig::default(),
        };
        let policy = match &self.weights {
            Some(p) => Some(Policy::from_file(p)?),
            None => None,
        };
        let settings = ActorSettings {
            actor: self.actor,
            actors: self.actors,
            slot: self.slot,
            mode: self.mode,
            planner: self.planner,
            scenario,
            planner_config,
            epsilon: self.epsilon,
            epsilon_start: self.epsilon_start,
            epsilon_decay: self.epsilon_decay,
            epsilon_min: self.epsilon_min,
            first_episode: self.first_episode,
            batch: self.batch,
            n_step: self.n_step,
            gamma: self.gamma,
            action_noise: self.action_noise,
            seed: self.seed,
            record_every: self.record.as_ref().map(|_| self.record_every),
            pace: self.pace.map(|transitions_per_update| Pace {
                transitions_per_update,
                warmup: self.warmup,
            }),
        };
        Ok((settings, policy))
    }

    /// Settings for `slot` of `run`, every other one at its default.
    pub fn new(run: &str, slot: usize) -> Self {
        <Self as clap::Parser>::parse_from([
            "planner-proc",
            "--run",
            run,
            "--slot",
            &slot.to_string(),
        ])
    }

    /// The command line that [`clap::Parser::parse_from`] reads back into
    /// these settings (every flag written out, defaults too).
    pub fn to_args(&self) -> Vec<String> {
        let mut out: Vec<String> = Vec::new();
        let mut put = |flag: &str, value: String| {
            out.push(format!("--{flag}"));
            out.push(value);
        };
        put("run", self.run.clone());
        put("slot", self.slot.to_string());
        put("scenario", self.scenario.clone());
        put("mode", self.mode.as_str().into());
        put("planner", self.planner.as_str().into());
        if let Some(w) = &self.weights {
            put("weights", w.display().to_string());
        }
        if let Some(p) = &self.planner_config {
            put("planner-config", p.display().to_string());
        }
        put("epsilon", self.epsilon.as_str().into());
        put("epsilon-start", self.epsilon_start.to_string());
        put("epsilon-decay", self.epsilon_decay.to_string());
        put("epsilon-min", self.epsilon_min.to_string());
        put("first-episode", self.first_episode.to_string());
        put("actor", self.actor.to_string());
        put("actors", self.actors.to_string());
        put("batch", self.batch.to_string());
        put("n-step", self.n_step.to_string());
        put("gamma", self.gamma.to_string());
        put("action-noise", self.action_noise.to_string());
        put("seed", self.seed.to_string());
        if let Some(r) = &self.record {
            put("record", r.display().to_string());
        }
        put("record-every", self.record_every.to_string());
        if let Some(p) = self.pace {
            put("pace", p.to_string());
        }
        put("warmup", self.warmup.to_string());
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[test]
    fn settings_written_as_a_command_line_read_back_the_same() {
        let mut a = ActorArgs::new("demo", 3);
        assert_eq!((a.run.as_str(), a.slot, a.batch), ("demo", 3, 32));
        assert_eq!(
            ActorArgs::parse_from(std::iter::once("planner-proc".to_string()).chain(a.to_args())),
            a
        );
        a.mode = SlotMode::Eval;
        a.planner = PlannerName::Teb;
        a.weights = Some("w.policy".into());
        a.planner_config = Some("/tmp/p.toml".into());
        a.epsilon = EpsilonSchedule::Apex;
        a.epsilon_decay = 0.1 + 0.2;
        a.gamma = 0.95;
        a.first_episode = 41;
        a.record = Some("recordings".into());
        a.pace = Some(2.5);
        a.seed = u64::MAX;
        let back =
            ActorArgs::parse_from(std::iter::once("planner-proc".to_string()).chain(a.to_args()));
        assert_eq!(back, a);
    }
}
