//! `launch graph-bench`: the whole training graph's throughput with 1, 2
//! and 4 actors: total env steps per second (the transitions the learner
//! received) and learner updates per second, at the training defaults.
//!
//! ```text
//! launch graph-bench                          # 1, 2 and 4 actors, 20 s each
//! launch graph-bench --actors 2 --seconds 60
//! ```
//!
//! Prints `actors=N env_steps_per_s=F updates_per_s=F` per count: medians of
//! the learner's once-a-second figures over the run's second half. A run's
//! seconds count from the first transitions that reach the learner, so a
//! slow start is not measured.

use std::time::Duration;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Actor counts to run; repeat for several. Default: 1, 2 and 4.
    #[arg(long)]
    pub actors: Vec<usize>,
    /// Seconds per run.
    #[arg(long, default_value_t = 20)]
    pub seconds: u64,
    /// Preset name or TOML file.
    #[arg(long, default_value = "room-10x15")]
    pub scenario: String,
}

fn median(mut v: Vec<f32>) -> f32 {
    if v.is_empty() {
        return f32::NAN;
    }
    v.sort_by(f32::total_cmp);
    v[v.len() / 2]
}

pub fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(args.seconds >= 4, "--seconds must be at least 4");
    super::scenario(&args.scenario)?;
    let counts = if args.actors.is_empty() {
        vec![1, 2, 4]
    } else {
        args.actors.clone()
    };
    let dir = std::env::temp_dir().join(format!("td3dwa-graph-bench-{}", std::process::id()));
    for n in counts {
        let run = format!("graphbench{}-{n}", std::process::id());
        let out = super::graph::run(super::graph::GraphRun {
            run: &run,
            dir: &dir.join(&run),
            scenario: &args.scenario,
            actors: n,
            train: learner_proc::train::TrainConfig::default(),
            config: None,
            episodes: u64::MAX,
            checkpoint_secs: 30,
            epsilon: planner_proc::actor_loop::EpsilonSchedule::Paper,
            window: 100,
            duration: Some(Duration::from_secs(args.seconds)),
            quiet: true,
            record_every: None,
            log: Vec::new(),
        })?;
        let half = &out.stats[out.stats.len() / 2..];
        let steps = median(half.iter().map(|s| s.transitions_per_s).collect());
        let updates = median(half.iter().map(|s| s.updates_per_s).collect());
        println!("actors={n} env_steps_per_s={steps:.0} updates_per_s={updates:.0}");
        eprintln!("  {} episodes in {} s", out.episodes, args.seconds);
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}
