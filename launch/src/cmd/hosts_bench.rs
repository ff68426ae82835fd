//! `launch hosts-bench`: what the bridge between hosts costs, in one run.
//! The same N actors feed the learner twice, at the training defaults:
//!
//! - `local`: on the learner's host (`launch train --actors N`);
//! - `bridge`: on a "host" that joins over zenoh through 127.0.0.1
//!   (`launch train --actors 0 --listen` and `launch join --actors N`),
//!   its simulator and actors on the same CPUs as in the local run, over
//!   plain TCP;
//! - `tls`: the same over mutual TLS, as a run between machines goes.
//!
//! For each it prints the transitions/s the learner received (the median
//! of its once-a-second figures over the run's second half) and the delay
//! from each weights publication until an actor has loaded them (median
//! and p99 over the run's publications but each actor's first, from the
//! actors' own clocks: one machine, one clock), then `bridge_of_local`,
//! the ratio of the bridged and the local transition rates, and
//! `tls_of_tcp`, that of the two bridged ones.
//!
//! ```text
//! launch hosts-bench                      # 1 actor, 20 s each
//! launch hosts-bench --actors 2 --seconds 60
//! ```

use super::graph::{GraphRun, Placement, spawn};
use learner_proc::train::TrainConfig;
use planner_proc::actor::EpsilonSchedule;
use std::path::{Path, PathBuf};
use std::time::Duration;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Actors in each run.
    #[arg(long, default_value_t = 1, value_parser = super::actor_count)]
    pub actors: usize,
    /// Seconds per run.
    #[arg(long, default_value_t = 20)]
    pub seconds: u64,
    /// Preset name or TOML file.
    #[arg(long, default_value = "room-10x15")]
    pub scenario: String,
}

/// The delays the actors' logs in `dir` report: (median, p99) in ms, and
/// publications, from the worst actor.
fn delays(dir: &Path) -> (f64, f64, u64) {
    let mut worst = (f64::NAN, f64::NAN, 0);
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if !(name.starts_with("actor") && name.ends_with(".log")) {
            continue;
        }
        let log = std::fs::read_to_string(e.path()).unwrap_or_default();
        let Some(line) = log.lines().rev().find(|l| l.contains("weights delay ms")) else {
            continue;
        };
        let num = |after: &str| -> Option<f64> {
            let at = line.find(after)? + after.len();
            line[at..].split_whitespace().next()?.parse().ok()
        };
        if let (Some(m), Some(p), Some(n)) = (num("median "), num("p99 "), num("over "))
            && (worst.0.is_nan() || p > worst.1)
        {
            worst = (m, p, n as u64);
        }
    }
    worst
}

fn graph_run<'a>(
    args: &'a Args,
    run: &'a str,
    dir: &'a Path,
    actors: usize,
    label: &'a str,
) -> GraphRun<'a> {
    GraphRun {
        run,
        dir,
        scenario: &args.scenario,
        mixture: None,
        actors,
        train: TrainConfig::default(),
        config: None,
        episodes: u64::MAX,
        checkpoint_secs: 0,
        epsilon: EpsilonSchedule::Paper,
        window: 100,
        duration: Some(Duration::from_secs(args.seconds)),
        progress: Some(label),
        record_every: None,
        log: Vec::new(),
        pin: true,
        listen: None,
        max_actors: common::graph::MAX_ACTORS,
        keep_replay: false,
        eval: None,
    }
}

/// The median transitions/s over the second half of a run's figures.
fn rate(stats: &[common::graph::LearnerStats]) -> f32 {
    let half = &stats[stats.len() / 2..];
    super::graph_bench::median(half.iter().map(|s| s.transitions_per_s).collect())
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let pid = std::process::id();
    let root = std::env::temp_dir().join(format!("td3dwa-hosts-bench-{pid}"));
    let _ = std::fs::remove_dir_all(&root);
    let outcome = bench(&args, &root, pid);
    let _ = std::fs::remove_dir_all(&root);
    outcome
}

fn bench(args: &Args, root: &Path, pid: u32) -> anyhow::Result<()> {
    let n = args.actors;
    let run = format!("hostsbench{pid}-local");
    let dir = root.join(&run);
    let out = super::graph::run(graph_run(args, &run, &dir, n, "local"))?;
    anyhow::ensure!(!out.stats.is_empty(), "the local run gave no figures");
    let local = rate(&out.stats);
    let (m, p, k) = delays(&dir);
    println!(
        "local   actors={n} transitions_per_s={local:.0} weights_delay_ms median={m:.3} p99={p:.3} publications={k}"
    );

    let tcp = bridged(args, root, pid, "tcp")?;
    println!("bridge_of_local={:.2}", tcp / local);
    let tls = bridged(args, root, pid, "tls")?;
    println!("tls_of_tcp={:.2}", tls / tcp);
    Ok(())
}

/// The bridged run over `scheme` (`tcp` or `tls`, through 127.0.0.1):
/// prints its line, returns its transitions/s.
fn bridged(args: &Args, root: &Path, pid: u32, scheme: &str) -> anyhow::Result<f32> {
    let n = args.actors;
    let run = format!("hostsbench{pid}-{scheme}");
    let dir = root.join(&run);
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let endpoint = format!("{scheme}/127.0.0.1:{port}");
    let label = if scheme == "tls" { "tls" } else { "bridge" };
    let mut g = graph_run(args, &run, &dir, 0, label);
    g.listen = Some(super::graph::Listen {
        endpoint: endpoint.clone(),
        hosts: vec!["h1".into()],
        insecure: false,
        tls_names: Vec::new(),
        host_rate: bridge_proc::inbox::Rate::DEFAULT_MIB_PER_S,
    });
    // The joining host's processes where the local run's actors were.
    let rest = Placement::here().map(|p| p.rest).unwrap_or_default();
    let host_dir: PathBuf = root.join(format!("{run}-h1"));
    let log = root.join(format!("join-{scheme}.log"));
    let stats = std::thread::scope(|s| -> anyhow::Result<_> {
        let learner = s.spawn(|| super::graph::run(g));
        let credentials = bridge_proc::session::credentials_path(&dir, "h1");
        while !credentials.exists() {
            anyhow::ensure!(!learner.is_finished(), "the learner's graph stopped");
            std::thread::sleep(Duration::from_millis(20));
        }
        std::fs::create_dir_all(root)?;
        let mut host = spawn(
            "launch",
            &[
                "join".to_string(),
                endpoint.clone(),
                "--run".into(),
                run.clone(),
                "--actors".into(),
                n.to_string(),
                "--credentials".into(),
                credentials.display().to_string(),
                "--runs".into(),
                root.display().to_string(),
            ],
            &log,
            &rest,
        )?;
        let result = learner
            .join()
            .map_err(|_| anyhow::anyhow!("the learner's graph panicked"))?;
        // SAFETY: a signal to our own child.
        unsafe { libc::kill(host.id() as libc::pid_t, libc::SIGINT) };
        let _ = host.wait();
        result
    })?;
    anyhow::ensure!(
        !stats.stats.is_empty(),
        "the bridged run over {scheme} gave no figures (see {})",
        log.display()
    );
    let bridged = rate(&stats.stats);
    let (m, p, k) = delays(&host_dir);
    println!(
        "{label:<7} actors={n} transitions_per_s={bridged:.0} weights_delay_ms median={m:.3} p99={p:.3} publications={k}"
    );
    Ok(bridged)
}
