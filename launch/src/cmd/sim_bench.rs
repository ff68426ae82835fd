//! `launch sim-bench`: env steps per second, one line per scenario.
//!
//! ```text
//! launch sim-bench                          # both presets, 20000 steps, 5 runs
//! launch sim-bench --scenario room-25x25 --steps 50000
//! ```

use std::time::Duration;

use sim_proc::bench;

/// Benchmark the simulator on one thread: prints `SCENARIO env_steps_per_s=FLOAT`
/// per scenario on stdout (the median of the runs) and the cost split on stderr.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Preset name or TOML file; repeat for several. Default: both presets.
    #[arg(long = "scenario")]
    pub scenarios: Vec<String>,
    /// Env steps per run.
    #[arg(long, default_value_t = 20_000)]
    pub steps: u64,
    /// Timed runs per scenario; the median is reported.
    #[arg(long, default_value_t = 5)]
    pub runs: usize,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(args.steps > 0, "--steps must be at least 1");
    anyhow::ensure!(args.runs > 0, "--runs must be at least 1");
    let names = super::scenario_names(&args.scenarios);
    for name in &names {
        let cfg = super::scenario(name)?;
        // Warm up caches and the allocator.
        bench::run(&cfg, args.steps.min(2_000), false)?;
        let mut rates: Vec<f64> = (0..args.runs)
            .map(|_| bench::run(&cfg, args.steps, false).map(|r| r.steps_per_s()))
            .collect::<Result<_, _>>()?;
        rates.sort_by(f64::total_cmp);
        let median = rates[rates.len() / 2];
        println!("{} env_steps_per_s={median:.1}", cfg.name);

        let p = bench::run(&cfg, args.steps, true)?;
        let per_step = |d: Duration| d.as_secs_f64() * 1e6 / p.steps as f64;
        let pr = &p.profile;
        eprintln!(
            "  {}: runs {:?} steps/s; per step (profiled run, us): lidar {:.2}, pedestrians {:.2}, \
             collisions {:.2}, robot {:.2}, resets {:.2} ({} episodes, {:.0} us each); total {:.2}",
            cfg.name,
            rates.iter().map(|r| r.round() as u64).collect::<Vec<_>>(),
            per_step(pr.lidar),
            per_step(pr.pedestrians),
            per_step(pr.collisions),
            per_step(pr.robot),
            per_step(pr.reset),
            p.episodes,
            pr.reset.as_secs_f64() * 1e6 / pr.resets.max(1) as f64,
            per_step(p.elapsed),
        );
    }
    Ok(())
}
