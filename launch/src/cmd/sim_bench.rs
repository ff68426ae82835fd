//! `launch sim-bench`: env steps per second, per scenario and pedestrian
//! model.
//!
//! ```text
//! launch sim-bench                          # both presets, their own crowd and social-force-1995
//! launch sim-bench --scenario room-25x25 --steps 50000
//! launch sim-bench --models power-law,social-force-2000,social-force-1995
//! ```

use common::config::PedestrianModel;
use std::time::Duration;

use sim_proc::bench;

/// Benchmark the simulator on one thread: prints
/// `SCENARIO model=MODEL env_steps_per_s=FLOAT` per scenario and model on
/// stdout (the median of the runs, the models' runs interleaved), then
/// `SCENARIO FIRST/OTHER=RATIO` for each other model, and the cost split
/// on stderr.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Preset name or TOML file; repeat for several. Default: both presets.
    #[arg(long = "scenario")]
    pub scenarios: Vec<String>,
    /// Pedestrian models to run each scenario with, comma-separated.
    /// Default: the scenario's own, then social-force-1995 (the crowd of
    /// the earlier tables).
    #[arg(long, value_delimiter = ',')]
    pub models: Vec<String>,
    /// Env steps per run.
    #[arg(long, default_value_t = 20_000)]
    pub steps: u64,
    /// Timed runs per scenario and model; the median is reported.
    #[arg(long, default_value_t = 5)]
    pub runs: usize,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(args.steps > 0, "--steps must be at least 1");
    anyhow::ensure!(args.runs > 0, "--runs must be at least 1");
    let given: Vec<PedestrianModel> = args
        .models
        .iter()
        .map(|m| PedestrianModel::parse(m).map_err(|e| anyhow::anyhow!("--models: {e}")))
        .collect::<Result<_, _>>()?;
    let names = super::scenario_names(&args.scenarios, &common::config::PAPER_PRESETS);
    for name in &names {
        let base = super::scenario(name)?;
        let mut models = given.clone();
        if models.is_empty() {
            models.push(base.pedestrians.model);
            if base.pedestrians.model != PedestrianModel::SocialForce1995 {
                models.push(PedestrianModel::SocialForce1995);
            }
        }
        let cfgs: Vec<_> = models
            .iter()
            .map(|m| {
                let mut c = base.clone();
                c.pedestrians.model = *m;
                c
            })
            .collect();
        // Warm up caches and the allocator.
        for cfg in &cfgs {
            bench::run(cfg, args.steps.min(2_000), false)?;
        }
        let mut rates = vec![Vec::with_capacity(args.runs); cfgs.len()];
        for _ in 0..args.runs {
            for (cfg, r) in cfgs.iter().zip(&mut rates) {
                r.push(bench::run(cfg, args.steps, false)?.steps_per_s());
            }
        }
        let mut medians = Vec::new();
        for ((cfg, r), model) in cfgs.iter().zip(&mut rates).zip(&models) {
            r.sort_by(f64::total_cmp);
            let median = r[r.len() / 2];
            medians.push(median);
            println!(
                "{} model={} env_steps_per_s={median:.1}",
                cfg.name,
                model.as_str()
            );
            let p = bench::run(cfg, args.steps, true)?;
            let per_step = |d: Duration| d.as_secs_f64() * 1e6 / p.steps as f64;
            let pr = &p.profile;
            eprintln!(
                "  {} {}: runs {:?} steps/s; per step (profiled run, us): lidar {:.2}, pedestrians {:.2}, \
                 collisions {:.2}, robot {:.2}, resets {:.2} ({} episodes, {:.0} us each); total {:.2}",
                cfg.name,
                model.as_str(),
                r.iter().map(|r| r.round() as u64).collect::<Vec<_>>(),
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
        for (model, rate) in models.iter().zip(&medians).skip(1) {
            println!(
                "{} {}/{}={:.3}",
                base.name,
                models[0].as_str(),
                model.as_str(),
                medians[0] / rate
            );
        }
    }
    Ok(())
}
