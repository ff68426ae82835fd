//! `launch learner-bench`: TD3 and DQN updates per second, the ceiling of
//! the training pipeline, against what one core does with matrix products.
//!
//! ```text
//! launch learner-bench                       # hidden 128 and 256, batch 128, 200 updates x 3 runs
//! launch learner-bench --hidden 256 --batch 128 --updates 500
//! ```
//!
//! First a single-core sgemm probe (`gemm`, the kernel burn-flex calls, at
//! 128, 256 and 512 square; the best of them is the yardstick), then per
//! size and learner the updates/s, the useful GFLOP/s they amount to
//! (`learner_proc::flops` counts them) and that as a share of the probe.

use learner_proc::dqn::{Dqn, DqnConfig};
use learner_proc::flops;
use learner_proc::replay::Rows;
use learner_proc::td3::{Td3, Td3Config};
use learner_proc::train::TrainConfig;
use rand::{RngExt, SeedableRng};
use std::time::{Duration, Instant};

/// Time TD3 updates (twin critics every update, actor and targets every
/// 2nd) and double-DQN updates on random batches; prints
/// `sgemm n=N gflop_per_s=F` for the probe's sizes and `sgemm
/// probe_gflop_per_s=F` (their best), then `td3-burn hidden=H batch=B
/// updates_per_s=F gflop_per_s=F of_probe=R` and the same for
/// `td3-hand`, `dqn-burn` and `dqn-hand` (burn's autodiff, and the
/// updates written out by hand that training runs), per size (the median
/// of the runs), then how many transitions per second the
/// replay memory takes in (`replay ingest transitions_per_s=FLOAT`).
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Hidden layer widths to time; repeat for several. Default: the
    /// training default (128) and the TD3 paper's 256.
    #[arg(long)]
    pub hidden: Vec<usize>,
    /// Batch size. Default: the training default (128).
    #[arg(long)]
    pub batch: Option<usize>,
    /// Updates per run.
    #[arg(long, default_value_t = 200)]
    pub updates: usize,
    /// Timed runs; the median is reported.
    #[arg(long, default_value_t = 3)]
    pub runs: usize,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let defaults = TrainConfig::default();
    let b = args.batch.unwrap_or(defaults.batch);
    anyhow::ensure!(
        b > 0 && args.updates > 0 && args.runs > 0,
        "--batch, --updates and --runs must be at least 1"
    );
    let sizes = if args.hidden.is_empty() {
        vec![defaults.td3.hidden, 256]
    } else {
        args.hidden.clone()
    };
    anyhow::ensure!(
        sizes.iter().all(|&h| (1..=4096).contains(&h)),
        "--hidden must lie in 1..=4096"
    );
    let obs_dim = defaults.encoding.dims();
    // As the learner process does.
    learner_proc::train::flush_denormals();
    let mut probe = 0.0f64;
    for n in [128, 256, 512] {
        let g = flops::sgemm(n, Duration::from_millis(300), 3);
        println!("sgemm n={n} gflop_per_s={g:.1}");
        probe = probe.max(g);
    }
    println!("sgemm probe_gflop_per_s={probe:.1}");
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    let mut random =
        |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect() };
    let (obs, act, rew, next) = (
        random(b * obs_dim),
        random(b * 2),
        random(b),
        random(b * obs_dim),
    );
    // Every 10th transition terminal, the rest bootstrap.
    let discount: Vec<f32> = (0..b)
        .map(|i| if i % 10 == 0 { 0.0 } else { 0.99 })
        .collect();
    let weights = vec![1.0f32; b];
    let actions: Vec<usize> = (0..b).map(|i| i % defaults.dqn.actions.len()).collect();
    // The median of the runs' rates, and the runs.
    let time = |update: &mut dyn FnMut()| -> (f64, Vec<f64>) {
        for _ in 0..10 {
            update();
        }
        let mut rates: Vec<f64> = (0..args.runs)
            .map(|_| {
                let t0 = Instant::now();
                for _ in 0..args.updates {
                    update();
                }
                args.updates as f64 / t0.elapsed().as_secs_f64()
            })
            .collect();
        rates.sort_by(f64::total_cmp);
        (rates[rates.len() / 2], rates)
    };
    let report = |name: &str, hidden: usize, flop: f64, (median, rates): (f64, Vec<f64>)| {
        let gflops = median * flop / 1e9;
        println!(
            "{name} hidden={hidden} batch={b} updates_per_s={median:.1} gflop_per_s={gflops:.1} of_probe={:.2}",
            gflops / probe
        );
        eprintln!(
            "  runs: {:?} updates/s (obs_dim {obs_dim})",
            rates.iter().map(|r| r.round()).collect::<Vec<_>>()
        );
    };
    for hidden in sizes {
        let mut td3 = Td3::new(Td3Config::new(obs_dim, hidden));
        let r = time(&mut || {
            td3.update(&Rows {
                state: &obs,
                action: &act,
                reward: &rew,
                next: &next,
                discount: &discount,
                len: b,
                weights: &weights,
            });
        });
        let td3_flop = flops::td3_update(obs_dim, hidden, b, td3.cfg.policy_delay);
        report("td3-burn", hidden, td3_flop, r);
        let mut hand = learner_proc::handwritten::HandTd3::new(Td3Config::new(obs_dim, hidden));
        let r = time(&mut || {
            hand.update(&Rows {
                state: &obs,
                action: &act,
                reward: &rew,
                next: &next,
                discount: &discount,
                len: b,
                weights: &weights,
            });
        });
        report("td3-hand", hidden, td3_flop, r);
        let mut dqn = Dqn::new(DqnConfig::new(obs_dim, hidden));
        let r = time(&mut || {
            dqn.update(&Rows {
                state: &obs,
                action: &actions,
                reward: &rew,
                next: &next,
                discount: &discount,
                len: b,
                weights: &weights,
            });
        });
        let dqn_flop = flops::dqn_update(obs_dim, hidden, b, dqn.cfg.actions.len());
        report("dqn-burn", hidden, dqn_flop, r);
        let mut hand = learner_proc::handwritten::HandDqn::new(DqnConfig::new(obs_dim, hidden));
        let r = time(&mut || {
            hand.update(&Rows {
                state: &obs,
                action: &actions,
                reward: &rew,
                next: &next,
                discount: &discount,
                len: b,
                weights: &weights,
            });
        });
        report("dqn-hand", hidden, dqn_flop, r);
    }
    // Ingest: decoding transitions from the wire layout into the
    // prioritized replay, as the learner process does with each batch.
    let stride = common::graph::stride(obs_dim);
    let n = 100_000;
    let wire: Vec<f32> = (0..64 * stride).map(|i| (i % 97) as f32 * 0.01).collect();
    let header = common::graph::TransitionHeader {
        version: common::graph::GRAPH_VERSION,
        actor: 0,
        count: 64,
        obs_dim: obs_dim as u32,
    };
    let mut rates: Vec<f64> = (0..args.runs)
        .map(|_| {
            let mut memory =
                learner_proc::replay::TransitionReplay::new(n, defaults.alpha, obs_dim);
            let t0 = Instant::now();
            for _ in 0..n / 64 {
                for t in common::graph::WireTransition::read(&header, &wire) {
                    memory.push(&t, t.priority.map(f64::from));
                }
            }
            n as f64 / t0.elapsed().as_secs_f64()
        })
        .collect();
    rates.sort_by(f64::total_cmp);
    println!(
        "replay ingest transitions_per_s={:.0}",
        rates[rates.len() / 2]
    );
    Ok(())
}
