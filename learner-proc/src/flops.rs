//! What an update costs in floating-point operations, and what one core
//! can do: the yardstick `launch learner-bench` holds the learners to.
//!
//! Only the matrix products an update needs are counted (2 m n k each;
//! the elementwise work, Adam and the Polyak blends are a few percent on
//! top): forward passes, the weight gradients (as many FLOPs as the
//! forward pass), and the input gradients of the layers whose input needs
//! one. burn's autodiff also computes some gradients nobody uses (the
//! critic's weights in the actor's update); they are not counted, so the
//! figure is the useful work.

use std::time::{Duration, Instant};

/// A three-layer network `inputs -> hidden -> hidden -> outputs` at
/// `batch` rows: its forward pass.
fn forward(batch: usize, inputs: usize, hidden: usize, outputs: usize) -> f64 {
    2.0 * batch as f64 * (inputs * hidden + hidden * hidden + hidden * outputs) as f64
}

/// The input gradients of its second and third layers.
fn back_inputs(batch: usize, hidden: usize, outputs: usize) -> f64 {
    2.0 * batch as f64 * (hidden * hidden + hidden * outputs) as f64
}

/// One TD3 update: the target actor and both target critics forward;
/// both critics forward and backward; every `policy_delay`-th update the
/// actor's: actor and first critic forward, the critic's gradient down to
/// the action, the actor's backward.
pub fn td3_update(obs_dim: usize, hidden: usize, batch: usize, policy_delay: u64) -> f64 {
    let (d, h, b) = (obs_dim, hidden, batch);
    let actor = forward(b, d, h, 2);
    let critic = forward(b, d + 2, h, 1);
    let critic_inputs = back_inputs(b, h, 1);
    let critics = actor + 2.0 * critic + 2.0 * (2.0 * critic + critic_inputs);
    let policy =
        actor + critic + critic_inputs + 2.0 * (b * h * 2) as f64 + actor + back_inputs(b, h, 2);
    critics + policy / policy_delay.max(1) as f64
}

/// One double-DQN update over `actions` discrete actions: the online
/// network on the next states (the argmax) and on the states, the target
/// on the next states, and the online network's backward.
pub fn dqn_update(obs_dim: usize, hidden: usize, batch: usize, actions: usize) -> f64 {
    let q = forward(batch, obs_dim, hidden, actions);
    4.0 * q + back_inputs(batch, hidden, actions)
}

/// Single-threaded f32 matrix products `n x n x n` through
/// [`common::nets::matmul`] (`gemm`, the kernel burn-flex calls) for at least `time` per run, best of `runs`:
/// GFLOP/s.
pub fn sgemm(n: usize, time: Duration, runs: usize) -> f64 {
    let a = vec![0.5f32; n * n];
    let b = vec![0.25f32; n * n];
    let mut c = vec![0f32; n * n];
    let mut product = || {
        common::nets::matmul(n, n, n, &mut c, (&a, n, 1), (&b, n, 1), false);
    };
    product();
    let mut best = 0.0f64;
    for _ in 0..runs.max(1) {
        let (t0, mut k) = (Instant::now(), 0u64);
        while t0.elapsed() < time {
            product();
            k += 1;
        }
        best = best.max(2.0 * (n * n * n) as f64 * k as f64 / t0.elapsed().as_secs_f64() / 1e9);
    }
    // What was timed was the product: every entry 0.5 * 0.25 * n.
    assert!(
        c.iter().all(|&x| x == 0.125 * n as f32),
        "sgemm probe: a wrong product"
    );
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_counts_add_up() {
        // By hand at obs 41, hidden 128, batch 128, delay 2: about 60.6
        // MFLOP for TD3.
        let td3 = td3_update(41, 128, 128, 2);
        assert!((td3 / 1e6 - 60.57).abs() < 0.05, "{td3}");
        // Every update the actor's too: more.
        assert!(td3_update(41, 128, 128, 1) > td3);
        // The DQN at 25 actions: 4 forward passes and the input gradients.
        let f = 2.0 * 128.0 * (41.0 * 128.0 + 128.0 * 128.0 + 128.0 * 25.0);
        let g = 2.0 * 128.0 * (128.0 * 128.0 + 128.0 * 25.0);
        assert_eq!(dqn_update(41, 128, 128, 25), 4.0 * f + g);
    }

    /// It times a correct product (it checks its result) and gives a rate.
    #[test]
    fn the_probe_times_a_product() {
        let g = sgemm(64, Duration::from_millis(20), 1);
        assert!(g.is_finite() && g > 0.1, "{g}");
    }
}
