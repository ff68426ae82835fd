//! `launch predictor-train`: the learned pedestrian predictor, trained on
//! the simulator's own crowds.
//!
//! ```text
//! launch predictor-train                                  # the four rooms, 300 training episodes each: out/predictor.bin
//! launch predictor-train --out weights/predictor.bin      # the shipped predictor's recipe
//! launch predictor-train --scenario room-10x15-actors --episodes 50 --epochs 5
//! ```
//!
//! Walkers tracked from the scans while DWA drives training episodes
//! (the training seed domain: no evaluation seed is touched), each with
//! its history, the static map round it and its true 2 s future
//! ([`crate::prediction`]); the network learns a few futures per walker
//! by the winner-takes-all loss (`learner_proc::predictor`). `launch
//! predictor-bench` measures it against constant velocity and the fan.

use anyhow::Context;
use common::nets::PredictorHeader;
use std::path::PathBuf;

use crate::prediction::{Episodes, collect, training_rows};

/// The rooms the predictor learns from by default.
pub const ROOMS: [&str; 4] = [
    "room-10x15-actors",
    "room-25x25-actors",
    "room-10x15",
    "room-25x25",
];

/// Train the learned pedestrian predictor on walkers tracked in training
/// episodes, and write it as a predictor file.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// Preset name or TOML file; repeat for several. Default: the actors
    /// and visible rooms of both sizes.
    #[arg(long = "scenario")]
    pub scenarios: Vec<String>,
    /// Training episodes per scenario (from the first).
    #[arg(long, default_value_t = 300)]
    pub episodes: u64,
    /// A sample every this many steps of each episode.
    #[arg(long, default_value_t = 2)]
    pub every: usize,
    /// Passes over the samples.
    #[arg(long, default_value_t = 30)]
    pub epochs: usize,
    /// Hidden units per layer.
    #[arg(long, default_value_t = 128)]
    pub hidden: usize,
    /// Futures per walker.
    #[arg(long, default_value_t = 6)]
    pub modes: usize,
    /// Initialisation and shuffling.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Episodes collected at the same time. Default: the CPUs this process
    /// may use.
    #[arg(long)]
    pub jobs: Option<usize>,
    /// The predictor file to write.
    #[arg(long, default_value = "out/predictor.bin")]
    pub out: PathBuf,
}

/// Points per future, and their spacing in control periods: 2 s at 0.2 s.
const POINTS: usize = 10;
const POINT_EVERY: usize = 2;

pub fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(args.episodes > 0, "--episodes must be at least 1");
    anyhow::ensure!(args.epochs > 0, "--epochs must be at least 1");
    anyhow::ensure!((1..=16).contains(&args.modes), "--modes must lie in 1..=16");
    anyhow::ensure!(
        (1..=4096).contains(&args.hidden),
        "--hidden must lie in 1..=4096"
    );
    anyhow::ensure!(args.every > 0, "--every must be at least 1");
    let jobs = args.jobs.unwrap_or_else(crate::eval::available_jobs).max(1);
    let names = super::scenario_names(&args.scenarios, &ROOMS);
    let (mut x, mut y) = (Vec::new(), Vec::new());
    let mut dt = None;
    for name in &names {
        let cfg = super::scenario(name)?;
        anyhow::ensure!(
            dt.is_none_or(|d| d == cfg.episode.dt),
            "scenario `{name}`: a control period of {} s, the others' is {} s",
            cfg.episode.dt,
            dt.unwrap_or_default()
        );
        dt = Some(cfg.episode.dt);
        let t0 = std::time::Instant::now();
        let data = collect(
            &cfg,
            &Episodes::Train {
                first: 0,
                count: args.episodes,
            },
            POINTS * POINT_EVERY,
            args.every,
            jobs,
        )?;
        let (xs, ys) = training_rows(&data, POINT_EVERY, POINTS);
        eprintln!(
            "{name}: {} walkers from {} training episodes ({} false tracks left out) in {:.0} s",
            xs.len() / planner_proc::predict::FEATURES,
            args.episodes,
            data.unmatched,
            t0.elapsed().as_secs_f32()
        );
        x.extend(xs);
        y.extend(ys);
    }
    let rows = x.len() / planner_proc::predict::FEATURES;
    anyhow::ensure!(rows > 0, "no walker was tracked in the training episodes");
    let settings = learner_proc::predictor::Settings {
        hidden: args.hidden,
        modes: args.modes,
        epochs: args.epochs,
        seed: args.seed,
        ..Default::default()
    };
    let data = learner_proc::predictor::Data {
        x: &x,
        y: &y,
        rows,
        inputs: planner_proc::predict::FEATURES,
        points: POINTS,
    };
    let t0 = std::time::Instant::now();
    let mut last = f32::NAN;
    let net = learner_proc::predictor::train(&data, &settings, &mut |epoch, error| {
        last = error;
        eprintln!(
            "epoch {epoch}/{}: winner's average displacement {error:.3} m ({:.0} s)",
            settings.epochs,
            t0.elapsed().as_secs_f32()
        );
    });
    let header = PredictorHeader {
        inputs: planner_proc::predict::FEATURES,
        hidden: args.hidden,
        modes: args.modes,
        points: POINTS,
        point_s: POINT_EVERY as f32 * dt.unwrap_or(0.1),
        features: planner_proc::predict::FEATURES_VERSION,
        provenance: format!(
            "launch predictor-train{}: {rows} walkers from training episodes 0..{} of {}, every {} steps; {} epochs, last winner's ADE {last:.3} m",
            std::env::args()
                .skip(2)
                .map(|a| format!(" {a}"))
                .collect::<String>(),
            args.episodes,
            names.join(", "),
            args.every,
            args.epochs,
        ),
    };
    let bytes = common::nets::predictor_to_bytes(&header, &net)?;
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    super::write_atomic(&args.out, &bytes)?;
    let scenarios: String = args
        .scenarios
        .iter()
        .map(|s| format!(" --scenario {s}"))
        .collect();
    println!(
        "wrote {} ({rows} walkers, {} epochs, winner's ADE {last:.3} m); measure it on evaluation seeds: launch predictor-bench --predictor {}{scenarios}",
        args.out.display(),
        args.epochs,
        args.out.display()
    );
    Ok(())
}
