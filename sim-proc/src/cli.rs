//! The simulator process's settings as one type: `sim-proc` parses its
//! command line into [`SimArgs`], and the launcher (`launch train`,
//! `launch join`, the evaluation graph) writes it with
//! [`SimArgs::to_args`], so a flag is named in one place. (The end-to-end
//! tests type their flags as a user would.) [`SimArgs::plan`]
//! holds the checks between flags that clap does not make, and
//! [`SimArgs::scenarios`] reads the scenarios they name.

use anyhow::Context;
use common::graph::{MAX_ACTORS, MAX_SLOTS, SlotMode};
use common::mixture::Mixture;
use std::path::PathBuf;

#[derive(Debug, Clone, PartialEq, clap::Parser)]
#[command(
    name = "sim-proc",
    about = "The td3-dwa simulator process: environment slots over iceoryx2"
)]
pub struct SimArgs {
    /// The graph's run name (the services' prefix).
    #[arg(long)]
    pub run: String,
    /// Preset name or TOML file.
    #[arg(long, default_value = "room-10x15")]
    pub scenario: String,
    /// train: a mixture of scenarios instead (a file `launch train`
    /// writes from a training file's `[[scenario]]` entries; see
    /// `common::mixture`).
    #[arg(long, conflicts_with_all = ["scenario", "seeds"])]
    pub mixture: Option<PathBuf>,
    /// Environment slots to serve (one per actor).
    #[arg(long, default_value_t = 1)]
    pub slots: usize,
    /// train: the most slots in all, counting those created on request.
    /// Default: --slots.
    #[arg(long)]
    pub max_slots: Option<usize>,
    /// train (training seeds) or eval (evaluation seeds, each run once).
    #[arg(long, value_enum, default_value_t = SlotMode::Train)]
    pub mode: SlotMode,
    /// eval: the seeds, e.g. `0..100` or `3,7,1000..1010`, dealt to the
    /// slots in turn (slot i of K runs the i-th, (i+K)-th, ...). Default:
    /// the scenario's evaluation seeds.
    #[arg(long)]
    pub seeds: Option<String>,
    /// train: keep the slot book in FILE (see `sim_proc::book`), written
    /// after each episode start. A simulator that finds it at its start
    /// goes on where the last one stood: each slot at the episode after
    /// the one it was running, and a slot made on request served again
    /// while its actor is there. A damaged book is reported and set
    /// aside: a slot whose actor outlived the last simulator then starts
    /// far ahead, the others at 0.
    #[arg(long, value_name = "FILE")]
    pub state: Option<PathBuf>,
    /// This simulator replaces one that died (the launcher says so): a
    /// missing book is then a lost one, not a first start, and a slot
    /// whose actor outlived the dead simulator starts far ahead.
    #[arg(long, requires = "state")]
    pub restarted: bool,
}

/// What a simulator serves, as its settings allow it.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// The first slots, `0..slots`.
    pub slots: usize,
    /// The most slots in all.
    pub max_slots: usize,
    /// Evaluation: the seeds dealt to the slots; training: none.
    pub eval_seeds: Option<Vec<u64>>,
}

impl SimArgs {
    /// Settings for `run`, every other one at its default.
    pub fn new(run: &str) -> Self {
        <Self as clap::Parser>::parse_from(["sim-proc", "--run", run])
    }

    /// The command line that [`clap::Parser::parse_from`] reads back into
    /// these settings.
    pub fn to_args(&self) -> Vec<String> {
        let mut out: Vec<String> = Vec::new();
        let mut put = |flag: &str, value: String| {
            out.push(format!("--{flag}"));
            out.push(value);
        };
        put("run", self.run.clone());
        match &self.mixture {
            Some(m) => put("mixture", m.display().to_string()),
            None => put("scenario", self.scenario.clone()),
        }
        put("slots", self.slots.to_string());
        if let Some(m) = self.max_slots {
            put("max-slots", m.to_string());
        }
        put("mode", self.mode.as_str().into());
        if let Some(s) = &self.seeds {
            put("seeds", s.clone());
        }
        if let Some(s) = &self.state {
            put("state", s.display().to_string());
        }
        if self.restarted {
            out.push("--restarted".into());
        }
        out
    }

    /// These settings as the simulator that replaces a dead one takes
    /// them: one with a slot book is told that the book it does not find
    /// was lost, not never written.
    pub fn restart(&mut self) {
        self.restarted = self.state.is_some();
    }

    /// The scenarios served: the `--mixture` file read, or `--scenario`
    /// resolved (a preset, or a file read).
    pub fn scenarios(&self) -> anyhow::Result<Mixture> {
        match &self.mixture {
            Some(path) => {
                anyhow::ensure!(
                    self.mode == SlotMode::Train,
                    "--mixture: only with --mode train"
                );
                Ok(Mixture::from_toml_file(path)?)
            }
            None => Ok(Mixture::single(
                common::config::ScenarioConfig::resolve(&self.scenario)
                    .with_context(|| format!("scenario `{}`", self.scenario))?,
            )),
        }
    }

    /// The slots and seeds to serve of `mixture` (the scenarios that
    /// `--scenario` or `--mixture` named), or why these settings do not go
    /// together.
    pub fn plan(&self, mixture: &Mixture) -> anyhow::Result<Plan> {
        anyhow::ensure!(
            (1..=MAX_ACTORS).contains(&self.slots),
            "--slots {}: must lie in 1..={MAX_ACTORS}",
            self.slots
        );
        let train = self.mode == SlotMode::Train;
        anyhow::ensure!(
            self.state.is_none() || train,
            "--state: only with --mode train"
        );
        let eval_seeds = match (self.mode, &self.seeds) {
            (SlotMode::Train, None) => None,
            (SlotMode::Train, Some(_)) => anyhow::bail!("--seeds: only with --mode eval"),
            (SlotMode::Eval, None) => Some(mixture.first().seeds.eval_seeds()),
            (SlotMode::Eval, Some(spec)) => Some(
                common::config::parse_seeds(spec).map_err(|e| anyhow::anyhow!("--seeds: {e}"))?,
            ),
        };
        if let Some(seeds) = &eval_seeds {
            anyhow::ensure!(
                seeds.len() >= self.slots,
                "--slots {}: more slots than the {} evaluation seeds",
                self.slots,
                seeds.len()
            );
        }
        let max_slots = self.max_slots.unwrap_or(self.slots);
        anyhow::ensure!(
            (self.slots..=MAX_SLOTS).contains(&max_slots),
            "--max-slots {max_slots}: must lie in {}..={MAX_SLOTS}",
            self.slots
        );
        anyhow::ensure!(
            max_slots == self.slots || train,
            "--max-slots: only with --mode train"
        );
        Ok(Plan {
            slots: self.slots,
            max_slots,
            eval_seeds,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;
    use common::config::ScenarioConfig;

    fn parse(extra: &[&str]) -> Result<SimArgs, clap::Error> {
        SimArgs::try_parse_from(["sim-proc", "--run", "r"].iter().chain(extra))
    }

    fn room() -> Mixture {
        Mixture::single(ScenarioConfig::room_10x15())
    }

    #[test]
    fn settings_read_back_the_same() {
        let every = SimArgs {
            run: "r".into(),
            scenario: "room-25x25".into(),
            mixture: None,
            slots: 3,
            max_slots: Some(8),
            mode: SlotMode::Eval,
            seeds: Some("3,7,1000..1010".into()),
            state: Some("/tmp/x/sim-slots.toml".into()),
            restarted: true,
        };
        // A mixture stands in for the scenario (clap refuses both).
        let mixed = SimArgs {
            mixture: Some("/tmp/x/mixture.toml".into()),
            seeds: None,
            scenario: SimArgs::new("r").scenario,
            ..every.clone()
        };
        for a in [SimArgs::new("r"), every, mixed] {
            let back =
                SimArgs::try_parse_from(std::iter::once("sim-proc".to_string()).chain(a.to_args()))
                    .unwrap();
            assert_eq!(back, a);
        }
    }

    #[test]
    fn a_restart_is_said_only_where_there_is_a_book() {
        let mut a = SimArgs::new("r");
        a.restart();
        assert!(!a.restarted && !a.to_args().contains(&"--restarted".to_string()));
        a.state = Some("/tmp/x/sim-slots.toml".into());
        a.restart();
        assert!(a.to_args().contains(&"--restarted".to_string()));
        // clap refuses --restarted without a book.
        assert!(parse(&["--restarted"]).is_err());
    }

    #[test]
    fn a_plan_deals_the_scenario_s_evaluation_seeds_or_the_ones_given() {
        let plan = parse(&["--mode", "eval", "--slots", "2"])
            .unwrap()
            .plan(&room())
            .unwrap();
        assert_eq!(
            plan.eval_seeds,
            Some(ScenarioConfig::room_10x15().seeds.eval_seeds())
        );
        assert_eq!((plan.slots, plan.max_slots), (2, 2));
        let plan = parse(&["--mode", "eval", "--seeds", "5,9..11"])
            .unwrap()
            .plan(&room())
            .unwrap();
        assert_eq!(plan.eval_seeds, Some(vec![5, 9, 10]));
        let plan = parse(&["--slots", "2", "--max-slots", "6"])
            .unwrap()
            .plan(&room())
            .unwrap();
        assert_eq!((plan.slots, plan.max_slots, plan.eval_seeds), (2, 6, None));
    }

    #[test]
    fn settings_that_do_not_go_together_are_refused_with_the_flag_named() {
        let refused = |extra: &[&str], flag: &str| {
            let e = parse(extra).unwrap().plan(&room()).unwrap_err().to_string();
            assert!(e.starts_with(flag), "{extra:?}: {e}");
        };
        refused(&["--slots", "0"], "--slots 0");
        refused(&["--slots", "65"], "--slots 65");
        refused(&["--seeds", "1..3"], "--seeds");
        refused(&["--mode", "eval", "--seeds", "x"], "--seeds");
        refused(
            &["--mode", "eval", "--seeds", "1,2", "--slots", "3"],
            "--slots 3",
        );
        refused(&["--mode", "eval", "--state", "b.toml"], "--state");
        refused(&["--slots", "4", "--max-slots", "3"], "--max-slots 3");
        refused(&["--max-slots", "1000"], "--max-slots 1000");
        refused(&["--mode", "eval", "--max-slots", "3"], "--max-slots");
        let mixed = parse(&["--mode", "eval", "--mixture", "/nonexistent/m.toml"]).unwrap();
        let e = mixed.scenarios().unwrap_err().to_string();
        assert!(e.starts_with("--mixture: only"), "{e}");
        let e = parse(&["--scenario", "room-1x1"])
            .unwrap()
            .scenarios()
            .unwrap_err();
        assert!(format!("{e:#}").contains("room-1x1"), "{e:#}");
        // clap's own: a mixture and a scenario at once.
        assert!(parse(&["--mixture", "m.toml", "--scenario", "room-25x25"]).is_err());
    }
}
