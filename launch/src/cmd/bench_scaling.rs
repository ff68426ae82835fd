//! `launch bench-scaling`: what `launch bench --jobs` buys on this
//! machine. The same benchmark twice in one run, first one episode at a
//! time, then on `--jobs` threads: the wall time of each, their ratio, and
//! whether the tables agree (every figure but the planning times).
//!
//! ```text
//! launch bench-scaling                        # the default tables, --jobs 1 against every CPU
//! launch bench-scaling --jobs 4 --episodes 20
//! launch bench-scaling --runs 3 --scenario room-10x15 --planners dwa,teb
//! ```
//!
//! It prints `jobs=1 wall_s=F`, `jobs=N wall_s=F` (medians over `--runs`,
//! the two interleaved), `of_one_job=R` and `tables_identical=yes|no`, and
//! fails when the tables differ. Nothing is written.

use super::bench;
use crate::eval::Summary;
use std::time::Instant;

/// Time `launch bench` with one job against several, and check that
/// their tables agree.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Runs of each; the figures are medians.
    #[arg(long, default_value_t = 1)]
    pub runs: usize,
    /// The benchmark, as `launch bench` takes it (`--jobs`: the count
    /// compared with one job; default every CPU). Outputs, reports and
    /// recordings are not written.
    #[command(flatten)]
    pub bench: bench::Args,
}

/// The summaries as JSON, but the planning-time fields.
pub fn without_planning_times(summaries: &[Summary]) -> anyhow::Result<Vec<serde_json::Value>> {
    summaries
        .iter()
        .map(|s| {
            let mut v = serde_json::to_value(s)?;
            if let Some(o) = v.as_object_mut() {
                for field in ["plan_ms_mean", "plan_ms_p99", "plan_jobs"] {
                    o.remove(field);
                }
            }
            Ok(v)
        })
        .collect()
}

pub fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(args.runs >= 1, "--runs must be at least 1");
    anyhow::ensure!(
        args.bench.record.is_none() && args.bench.report.is_none(),
        "bench-scaling writes nothing: drop --record and --report"
    );
    anyhow::ensure!(
        !args.bench.graph,
        "bench-scaling runs in this process: drop --graph"
    );
    let jobs = args.bench.jobs.unwrap_or_else(crate::eval::available_jobs);
    let mut walls: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
    // The first run's figures, which every other run must match.
    let mut first: Option<Vec<serde_json::Value>> = None;
    let mut identical = true;
    for run in 0..args.runs {
        for (k, j) in [1, jobs].into_iter().enumerate() {
            let b = bench::Args {
                jobs: Some(j),
                ..args.bench.clone()
            };
            eprintln!("run {} of {}: --jobs {j}", run + 1, args.runs);
            let t0 = Instant::now();
            let summaries = bench::summaries(&b)?;
            walls[k].push(t0.elapsed().as_secs_f64());
            let table = without_planning_times(&summaries)?;
            identical &= *first.get_or_insert_with(|| table.clone()) == table;
        }
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (one, many) = (median(&mut walls[0]), median(&mut walls[1]));
    println!("jobs=1 wall_s={one:.1}");
    println!("jobs={jobs} wall_s={many:.1}");
    println!("of_one_job={:.2}", many / one);
    println!("tables_identical={}", if identical { "yes" } else { "no" });
    anyhow::ensure!(
        identical,
        "the tables with --jobs {jobs} differ from those with --jobs 1"
    );
    Ok(())
}
