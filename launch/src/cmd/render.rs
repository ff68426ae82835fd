//! `launch render`: draw a scenario and an episode driven by a planner (the
//! gap follower by default) to PNG or SVG.
//!
//! ```text
//! launch render                                   # room-10x15, seed 0 -> out/room-10x15-seed0.png
//! launch render --scenario room-25x25 --seed 7 --out ep.svg --step 40
//! launch render --scenario my-room.toml --no-episode
//! ```

use anyhow::bail;
use common::planner_config::PlannerConfig;
use planner_proc::PlannerName;
use sim_proc::env::Env;
use sim_proc::render::{Trace, draw};
use std::path::PathBuf;

/// Render a scenario, and an episode driven by a planner (the gap follower
/// unless --planner says otherwise), to PNG or SVG.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Preset name or TOML file.
    #[arg(long, default_value = "room-10x15")]
    pub scenario: String,
    /// Evaluation seed of the scenario.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output file; `.png` or `.svg`. Default: out/SCENARIO-seedN.png.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Step whose pedestrians and LiDAR rays are drawn. Default: the last.
    #[arg(long)]
    pub step: Option<usize>,
    /// Draw the scenario as generated, without driving an episode.
    #[arg(long)]
    pub no_episode: bool,
    /// Pixels per metre.
    #[arg(long, default_value_t = 40.0)]
    pub scale: f32,
    /// The planner that drives the episode (see `launch bench --help`).
    #[arg(long, value_enum, default_value_t = PlannerName::Gap)]
    pub planner: PlannerName,
    #[command(flatten)]
    pub weights: super::bench::WeightsArgs,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = super::scenario(&args.scenario)?;
    let out = args
        .out
        .unwrap_or_else(|| PathBuf::from(format!("out/{}-seed{}.png", cfg.name, args.seed)));
    let svg = match out.extension().and_then(|e| e.to_str()) {
        Some("png") => false,
        Some("svg") => true,
        _ => bail!("--out {}: the file must end in .png or .svg", out.display()),
    };
    if !(args.scale.is_finite() && args.scale > 0.0) {
        bail!("--scale {}: must be a number > 0", args.scale);
    }
    let mut env = Env::eval(cfg.clone(), args.seed)?;
    let mut trace = Trace::start(&env);
    if !args.no_episode {
        let mut planner =
            super::bench::make(args.planner, &cfg, &PlannerConfig::default(), &args.weights)?;
        planner.reset(&crate::eval::episode_start(
            &cfg,
            &env,
            &*planner,
            PlannerConfig::default().path.resolution,
        ))?;
        while !env.outcome().is_terminal() {
            let cmd = planner.plan(&env.observation());
            env.step(cmd)?;
            trace.push(&env);
        }
    }
    let step = args.step.unwrap_or(trace.frames.len() - 1);
    if step >= trace.frames.len() {
        bail!(
            "--step {step}: the episode has steps 0..={}",
            trace.frames.len() - 1
        );
    }
    let drawing = draw(&trace, step);
    let bytes = if svg {
        drawing.to_svg(args.scale).into_bytes()
    } else {
        drawing.to_png(args.scale)?
    };
    super::write_atomic(&out, &bytes)?;
    let s = env.scenario();
    println!(
        "wrote {}: {} seed {}, start ({:.2}, {:.2}), goal ({:.2}, {:.2}), {} obstacles, {} pedestrians",
        out.display(),
        cfg.name,
        args.seed,
        s.start.x,
        s.start.y,
        s.goal.x,
        s.goal.y,
        s.map.obstacles().len(),
        s.pedestrians.len()
    );
    if !args.no_episode {
        let m = env.metrics();
        println!(
            "episode ({}): {} after {:.1} s, path {:.2} m, min clearance {:.3} m; drawn at step {step}",
            args.planner,
            m.outcome.as_str(),
            m.time_s,
            m.path_length_m,
            m.min_clearance_m
        );
    }
    Ok(())
}
