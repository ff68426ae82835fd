//! `launch calibrate-actors`: how the actors presets' crowd was chosen.
//!
//! For a few crowds in the paper's two rooms (pedestrians that do not see
//! the robot; a count and a range of desired speeds), the clairvoyant
//! floor and DWA's collisions on a development range of seeds that no
//! reported table uses. A room separates planners when its floor is low
//! (few collisions unavoidable) and DWA's count clearly above it; the
//! presets take their crowds ([`common::config::ACTORS`],
//! [`common::config::ACTORS_25X25`]) from this table (see docs/benchmark.md, "Gazebo-like actors").
//!
//! ```text
//! launch calibrate-actors                      # 50 development seeds per setting
//! launch calibrate-actors --episodes 20 --jobs 4
//! ```

use super::bench;
use anyhow::Context;

/// The first development seed: far from the evaluation seeds the benchmark's
/// tables use.
pub const DEV_SEED_START: u64 = 900_000;

/// A crowd: pedestrians, and their desired speeds' range, m/s.
pub type Crowd = (usize, f32, f32);

/// The crowds tried per room.
pub const SETTINGS: [(&str, [Crowd; 4]); 2] = [
    (
        "room-10x15",
        [(4, 0.8, 1.2), (6, 0.8, 1.2), (8, 0.8, 1.2), (6, 1.0, 1.3)],
    ),
    (
        "room-25x25",
        [
            (6, 0.8, 1.2),
            (12, 0.8, 1.2),
            (20, 0.8, 1.2),
            (20, 1.0, 1.3),
        ],
    ),
];

/// Prints the floor and DWA's collisions for each crowd of [`SETTINGS`]
/// in each of the paper's rooms.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Development seeds per setting, from `--seed-start`.
    #[arg(long, default_value_t = 50)]
    pub episodes: u64,
    #[arg(long, default_value_t = DEV_SEED_START)]
    pub seed_start: u64,
    /// Episodes run at the same time. Default: the CPUs.
    #[arg(long)]
    pub jobs: Option<usize>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let dir = std::env::temp_dir().join(format!("td3dwa-calibrate-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let result = calibrate(&args, &dir);
    let _ = std::fs::remove_dir_all(&dir);
    result
}

fn calibrate(args: &Args, dir: &std::path::Path) -> anyhow::Result<()> {
    let mut scenarios = Vec::new();
    for (room, crowds) in SETTINGS {
        for (count, lo, hi) in crowds {
            let path = dir.join(format!("{room}-{count}-{lo}-{hi}.toml"));
            let name = format!("{room} {count} at {lo}-{hi} m/s");
            std::fs::write(
                &path,
                format!(
                    "preset = \"{room}-actors\"\nname = \"{name}\"\n[pedestrians]\ncount = {count}\nspeed_min = {lo}\nspeed_max = {hi}\n"
                ),
            )
            .with_context(|| format!("writing {}", path.display()))?;
            scenarios.push(path.display().to_string());
        }
    }
    let mut command = vec![
        "bench".to_string(),
        "--planners".into(),
        "dwa".into(),
        "--seed-start".into(),
        args.seed_start.to_string(),
        "--episodes".into(),
        args.episodes.to_string(),
        // The full bound alone: the floor.
        "--no-foresight".into(),
    ];
    if let Some(j) = args.jobs {
        command.extend(["--jobs".into(), j.to_string()]);
    }
    for s in &scenarios {
        command.extend(["--scenario".into(), s.clone()]);
    }
    let bench: bench::Args = {
        #[derive(clap::Parser)]
        struct Bench {
            #[command(flatten)]
            args: bench::Args,
        }
        <Bench as clap::Parser>::try_parse_from(&command)?.args
    };
    println!(
        "Seeds {}..{} (development: no reported table uses them)\n",
        args.seed_start,
        args.seed_start + args.episodes
    );
    println!("| Crowd | Floor (bound's collisions) | DWA collisions | DWA vs floor p |");
    println!("|---|---|---|---|");
    bench::summaries_each(&bench, |table| {
        let floor = table.iter().find(|s| s.bound);
        let dwa = table.iter().find(|s| !s.bound);
        if let (Some(f), Some(d)) = (floor, dwa) {
            // DWA against the bound, seed by seed, from the counts the
            // table keeps: the bound's collisions DWA avoided, and DWA's
            // beyond the bound's.
            let only_bound = d.beat_bound.unwrap_or(0);
            let only_dwa = d.collisions + only_bound - f.collisions;
            let p = common::stats::mcnemar_exact(only_dwa, only_bound);
            println!(
                "| {} | {}/{} | {}/{} | {} |",
                d.scenario,
                f.collisions,
                f.episodes,
                d.collisions,
                d.episodes,
                if p < 0.001 {
                    "<0.001".to_string()
                } else {
                    format!("{p:.3}")
                }
            );
        }
    })?;
    Ok(())
}
