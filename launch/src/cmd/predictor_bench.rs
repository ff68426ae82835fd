//! `launch predictor-bench`: pedestrian predictors held to the true
//! futures of the walkers a robot tracks.
//!
//! ```text
//! launch predictor-bench                                   # cv, fan and learned on the four rooms, eval seeds 40000..40100
//! launch predictor-bench --predictors cv,fan --scenario room-10x15-actors --episodes 20
//! launch predictor-bench --predictor out/predictor.bin --json out/predictors.json
//! launch predictor-bench --report docs/benchmark.md#predictors
//! ```
//!
//! Each scenario's evaluation seeds are driven by DWA on tracked
//! pedestrians; every fifth step, each tracked walker with its history is
//! predicted 2 s ahead and held to the true course of the pedestrian it
//! tracks ([`crate::prediction`]). The table gives, at 1 s and 2 s, the
//! most likely future's ADE and FDE, the best future's (minADE, minFDE),
//! the share of true futures some predicted one ends within 0.5 m of
//! (coverage), and the FDE and coverage over the walkers whose course
//! turns more than 30 degrees.

use std::path::PathBuf;

use anyhow::Context as _;

use planner_proc::predict::PredictorName;

use crate::prediction::{COVER_M, Episodes, Scores, collect, score};

/// Hold pedestrian predictors to tracked walkers' true futures: ADE and
/// FDE at 1 s and 2 s, best of the set, coverage.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// Preset name or TOML file; repeat for several. Default: the actors
    /// and visible rooms of both sizes.
    #[arg(long = "scenario")]
    pub scenarios: Vec<String>,
    /// First evaluation seed (no training episode uses one).
    #[arg(long, default_value_t = 40_000)]
    pub seed_start: u64,
    /// Episodes per scenario, on consecutive seeds.
    #[arg(long, default_value_t = 100)]
    pub episodes: u64,
    /// Comma-separated predictors.
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = [PredictorName::Cv, PredictorName::Fan, PredictorName::Learned])]
    pub predictors: Vec<PredictorName>,
    /// The learned predictor's file (`launch predictor-train` writes one).
    /// Default: the shipped one, `weights/predictor.bin`, built into this
    /// binary.
    #[arg(long, value_name = "FILE")]
    pub predictor: Option<PathBuf>,
    /// A sample every this many steps of each episode.
    #[arg(long, default_value_t = 5)]
    pub every: usize,
    /// Episodes run at the same time. Default: the CPUs this process may
    /// use.
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Write the figures as JSON to FILE.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Also write the tables as Markdown with this command;
    /// `FILE.md#NAME` replaces what lies between the file's lines
    /// `<!-- predictor-report:NAME -->` and `<!-- /predictor-report:NAME -->`.
    #[arg(long, value_name = "FILE.md[#NAME]")]
    pub report: Option<String>,
}

/// One scenario's figures.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ScenarioScores {
    pub scenario: String,
    pub seeds: [u64; 2],
    /// Tracks that matched no pedestrian, and walkers whose future ran
    /// past the episode's end: left out.
    pub unmatched: usize,
    pub cut_short: usize,
    pub predictors: Vec<Scores>,
}

fn m(x: f32) -> String {
    if x.is_finite() {
        format!("{x:.3}")
    } else {
        "-".into()
    }
}

fn share(x: f32) -> String {
    if x.is_finite() {
        format!("{:.0}%", 100.0 * x)
    } else {
        "-".into()
    }
}

/// One scenario's table.
pub fn table(s: &ScenarioScores) -> String {
    let mut out = format!(
        "\n{} (seeds {}..{}; {} walkers, {} turning more than 30 degrees within 2 s; {} false tracks left out)\n\n",
        s.scenario,
        s.seeds[0],
        s.seeds[1],
        s.predictors.first().map_or(0, |p| p.samples),
        s.predictors.first().map_or(0, |p| p.turning),
        s.unmatched
    );
    out += "| Predictor | Futures | ADE 1 s | FDE 1 s | minADE 1 s | minFDE 1 s | Coverage 1 s | ADE 2 s | FDE 2 s | minADE 2 s | minFDE 2 s | Coverage 2 s | Turning: FDE 2 s | Turning: minFDE 2 s | Turning: coverage 2 s |\n";
    out += "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n";
    for p in &s.predictors {
        let (a, b) = (&p.horizons[0], &p.horizons[p.horizons.len() - 1]);
        out += &format!(
            "| {} | {:.1} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            p.predictor,
            p.modes,
            m(a.ade),
            m(a.fde),
            m(a.min_ade),
            m(a.min_fde),
            share(a.coverage),
            m(b.ade),
            m(b.fde),
            m(b.min_ade),
            m(b.min_fde),
            share(b.coverage),
            m(b.turning_fde),
            m(b.turning_min_fde),
            share(b.turning_coverage),
        );
    }
    out
}

pub fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(args.episodes > 0, "--episodes must be at least 1");
    anyhow::ensure!(args.every > 0, "--every must be at least 1");
    if let Some(path) = &args.predictor {
        anyhow::ensure!(
            args.predictors.contains(&PredictorName::Learned),
            "--predictor {} names the learned predictor's file, but --predictors does not list learned",
            path.display()
        );
    }
    let jobs = args.jobs.unwrap_or_else(crate::eval::available_jobs).max(1);
    let learned = match &args.predictor {
        Some(path) => Some(
            std::fs::read(path)
                .map_err(|e| anyhow::anyhow!("--predictor {}: {e}", path.display()))?,
        ),
        None => None,
    };
    let mut predictors = Vec::new();
    for &name in &args.predictors {
        let bytes = learned.as_deref().or(match name {
            PredictorName::Learned => Some(planner_proc::predict::shipped_predictor()),
            _ => None,
        });
        let p = planner_proc::predict::by_name(name, bytes).map_err(|e| match &args.predictor {
            Some(path) => anyhow::anyhow!("--predictor {}: {e}", path.display()),
            None => anyhow::anyhow!("predictor {name}: {e}"),
        })?;
        predictors.push(p);
    }
    let names = super::scenario_names(&args.scenarios, &super::predictor_train::ROOMS);
    anyhow::ensure!(args.episodes > 0, "--episodes must be at least 1");
    let end = args
        .seed_start
        .checked_add(args.episodes)
        .context("--seed-start + --episodes overflows")?;
    let seeds: Vec<u64> = (args.seed_start..end).collect();
    let mut all = Vec::new();
    let mut printed = String::new();
    for name in &names {
        let cfg = super::scenario(name)?;
        let data = collect(&cfg, &Episodes::Eval(seeds.clone()), 20, args.every, jobs)?;
        let scores = ScenarioScores {
            scenario: cfg.name.clone(),
            seeds: [args.seed_start, end],
            unmatched: data.unmatched,
            cut_short: data.cut_short,
            predictors: predictors
                .iter_mut()
                .map(|p| score(p.as_mut(), &data))
                .collect(),
        };
        let t = table(&scores);
        print!("{t}");
        printed += &t;
        all.push(scores);
    }
    if let Some(path) = &args.json {
        super::write_atomic(path, serde_json::to_string_pretty(&all)?.as_bytes())?;
        eprintln!("wrote {}", path.display());
    }
    if let Some(spec) = &args.report {
        let cmd: Vec<String> = std::env::args().skip(1).collect();
        let body = format!(
            "Produced by `launch {}`. ADE, FDE: the most likely future's average and final displacement from the true course, m; minADE, minFDE: the best future's; coverage: the share of true courses that some predicted future ends within {COVER_M} m of. Turning: the walkers whose true course turns more than 30 degrees within 2 s.\n{printed}",
            cmd.join(" ")
        );
        super::bench::write_marked(spec, "predictor-report", &body)?;
        eprintln!("wrote the report to {spec}");
    }
    Ok(())
}
