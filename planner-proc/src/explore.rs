//! What an actor does around its policy while it trains: exploration and
//! n-step transitions. The one-process trainer and the actor processes of
//! the graph use the same pieces.
//!
//! - [`Explorer`]: with probability epsilon a uniformly random action
//!   (a random grid point for a discrete policy), else the policy's, with
//!   Gaussian noise for a continuous one.
//! - [`epsilon_schedule`] (the paper's: a start, a decay per episode, a
//!   floor) and [`apex_epsilon`] (Ape-X's constant epsilon per actor).
//! - [`NStep`]: single steps in, n-step [`Transition`]s out.
//! - [`encode_observation`]: the observation as the policy sees it.

use common::encoding::{ActionGrid, EncodingConfig, encode, twist_to_action};
use common::graph::Observation;
use common::kinematics::{DynamicWindow, Point2, Twist, VelocityLimits};

use crate::global::Route;
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};

pub use common::graph::Transition;

/// Turns single steps into n-step transitions.
#[derive(Debug, Default)]
pub struct NStep {
    /// (state, action, reward) of the steps not yet stored.
    pending: std::collections::VecDeque<(Vec<f32>, [f32; 2], f32)>,
}

impl NStep {
    /// Takes one step (its start state, action, reward and end state) and
    /// hands out the transitions that are complete: the oldest once n
    /// steps are pending, all of them when the episode ended.
    pub fn push(
        &mut self,
        step: (Vec<f32>, [f32; 2], f32),
        next: &[f32],
        n: usize,
        gamma: f32,
        end: Option<bool>,
        mut out: impl FnMut(Transition),
    ) {
        self.pending.push_back(step);
        let emit = |pending: &std::collections::VecDeque<(Vec<f32>, [f32; 2], f32)>,
                    terminal: bool| {
            let (ret, g) = pending
                .iter()
                .fold((0.0f32, 1.0f32), |(r, g), s| (r + g * s.2, g * gamma));
            let (state, action, _) = &pending[0];
            Transition {
                state: state.clone(),
                action: *action,
                reward: ret,
                next: next.to_vec(),
                discount: if terminal { 0.0 } else { g },
            }
        };
        match end {
            Some(terminal) => {
                while !self.pending.is_empty() {
                    out(emit(&self.pending, terminal));
                    self.pending.pop_front();
                }
            }
            None if self.pending.len() >= n => {
                out(emit(&self.pending, false));
                self.pending.pop_front();
            }
            None => {}
        }
    }
}

/// The encoded state of `obs` steering for the carrot on `route`: what a
/// training policy sees, in the one-process trainer and in the graph's
/// actors alike.
pub fn encode_observation(
    enc: &EncodingConfig,
    limits: &VelocityLimits,
    obs: &Observation,
    route: &Route,
) -> Vec<f32> {
    let mut out = vec![0.0; enc.dims()];
    let carrot = obs.pose.to_local(route.carrot(obs.pose.position()));
    let pedestrians: Vec<(Point2, Point2)> = if enc.pedestrians > 0 {
        let (s, c) = obs.pose.theta.sin_cos();
        obs.pedestrians()
            .iter()
            .map(|p| {
                let v = p.velocity;
                (
                    obs.pose.to_local(p.position),
                    Point2::new(c * v.x + s * v.y, -s * v.x + c * v.y),
                )
            })
            .collect()
    } else {
        Vec::new()
    };
    encode(
        enc,
        limits,
        obs.scan.points(),
        obs.scan.range_max,
        obs.velocity,
        carrot,
        &pedestrians,
        &mut out,
    );
    out
}

/// How an exploring actor chooses its action.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Explorer {
    /// Probability of a uniformly random action.
    pub epsilon: f32,
    /// Standard deviation of the Gaussian noise on a continuous policy's
    /// action, in window coordinates.
    pub action_noise: f32,
    /// A discrete policy's action grid (no noise; random actions are grid
    /// points).
    pub discrete: Option<ActionGrid>,
}

impl Explorer {
    /// The exploring action; `greedy` is the policy's own, asked only when
    /// needed.
    pub fn act(&self, rng: &mut StdRng, greedy: impl FnOnce() -> [f32; 2]) -> [f32; 2] {
        if rng.random::<f32>() < self.epsilon {
            return match self.discrete {
                None => [rng.random_range(-1.0..=1.0), rng.random_range(-1.0..=1.0)],
                Some(grid) => grid.action(rng.random_range(0..grid.len().max(1))),
            };
        }
        let a = greedy();
        match self.discrete {
            None => a.map(|x| (x + self.action_noise * gaussian(rng)).clamp(-1.0, 1.0)),
            Some(_) => a,
        }
    }
}

/// A fused planner's command as a training action: window coordinates,
/// clamped to [-1, 1], and for a discrete policy the nearest point of its
/// grid (what a DQN learns on). Training inside the fusion stores these.
pub fn fused_action(cmd: Twist, window: &DynamicWindow, grid: Option<ActionGrid>) -> [f32; 2] {
    let a = twist_to_action(cmd, window).map(|x| x.clamp(-1.0, 1.0));
    grid.map_or(a, |g| g.action(g.index(a)))
}

/// The paper's schedule: `start * decay^episode`, never below `min`.
pub fn epsilon_schedule(start: f32, decay: f32, min: f32, episode: u64) -> f32 {
    (start * decay.powf(episode as f32)).max(min)
}

/// Ape-X's constant epsilon of actor `i` of `n`: `base^(1 + alpha i / (n - 1))`
/// with base 0.4 and alpha 7 in the Ape-X paper (one actor gets `base`).
pub fn apex_epsilon(i: usize, n: usize, base: f32, alpha: f32) -> f32 {
    let frac = if n > 1 {
        i as f32 / (n - 1) as f32
    } else {
        0.0
    };
    base.powf(1.0 + alpha * frac)
}

/// The exploration generator of one episode: seeded by (seed, episode), so
/// a resumed run explores as the uninterrupted one would.
pub fn episode_rng(seed: u64, episode: u64) -> StdRng {
    StdRng::seed_from_u64(seed ^ episode.wrapping_mul(0x9E37_79B9_7F4A_7C15).rotate_left(17))
}

/// A standard normal draw (Box-Muller).
pub fn gaussian(rng: &mut StdRng) -> f32 {
    let u1 = rng.random::<f32>().max(1e-12);
    let u2 = rng.random::<f32>();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn n_step_transitions_sum_rewards_and_stop_at_the_end() {
        let mut ns = NStep::default();
        let mut out = vec![];
        let g = 0.5;
        for k in 0..4 {
            let end = (k == 3).then_some(true);
            ns.push(
                (vec![k as f32], [0.0, 0.0], 1.0 + k as f32),
                &[k as f32 + 1.0],
                3,
                g,
                end,
                |t| out.push(t),
            );
        }
        // Rewards 1, 2, 3, 4; terminal after the 4th step.
        assert_eq!(out.len(), 4);
        assert_eq!(
            (out[0].state[0], out[0].reward, out[0].discount),
            (0.0, 1.0 + 1.0 + 0.75, 0.125)
        );
        assert_eq!(out[0].next, vec![3.0]);
        assert_eq!((out[1].reward, out[1].discount), (2.0 + 1.5 + 1.0, 0.0));
        assert_eq!(
            (out[3].state[0], out[3].reward, out[3].discount),
            (3.0, 4.0, 0.0)
        );
        assert!(out[1..].iter().all(|t| t.next == vec![4.0]));
        // A timeout bootstraps from the last state with gamma^m.
        let mut out = vec![];
        for k in 0..2 {
            let end = (k == 1).then_some(false);
            ns.push((vec![0.0], [0.0, 0.0], 1.0), &[9.0], 3, g, end, |t| {
                out.push(t)
            });
        }
        assert_eq!(
            out.iter().map(|t| t.discount).collect::<Vec<_>>(),
            vec![0.25, 0.5]
        );
        // One step: the plain transition.
        let mut out = vec![];
        ns.push((vec![1.0], [0.5, 0.5], 2.0), &[2.0], 1, 0.99, None, |t| {
            out.push(t)
        });
        assert_eq!((out[0].reward, out[0].discount), (2.0, 0.99));
    }

    #[test]
    fn exploration_mixes_random_and_policy_actions() {
        let mut rng = episode_rng(0, 0);
        let e = Explorer {
            epsilon: 0.3,
            action_noise: 0.0,
            discrete: None,
        };
        let n = 10_000;
        let policy = (0..n)
            .filter(|_| e.act(&mut rng, || [0.25, -0.25]) == [0.25, -0.25])
            .count();
        assert!((policy as f32 / n as f32 - 0.7).abs() < 0.02, "{policy}");
        let grid = ActionGrid::default();
        let d = Explorer {
            epsilon: 1.0,
            discrete: Some(grid),
            ..e
        };
        for _ in 0..100 {
            let a = d.act(&mut rng, || unreachable!("epsilon 1 never asks the policy"));
            assert_eq!(grid.action(grid.index(a)), a);
        }
        let noisy = Explorer {
            epsilon: 0.0,
            action_noise: 0.5,
            discrete: None,
        };
        let a = noisy.act(&mut rng, || [0.9, 0.0]);
        assert!(a[0] <= 1.0 && a != [0.9, 0.0]);
    }

    #[test]
    fn epsilon_schedules() {
        assert_eq!(epsilon_schedule(1.0, 0.992, 0.05, 0), 1.0);
        assert!((epsilon_schedule(1.0, 0.992, 0.05, 100) - 0.992f32.powi(100)).abs() < 1e-5);
        assert_eq!(epsilon_schedule(1.0, 0.992, 0.05, 3000), 0.05);
        // Ape-X with 8 actors: 0.4 for the first, 0.4^8 for the last.
        assert!((apex_epsilon(0, 8, 0.4, 7.0) - 0.4).abs() < 1e-6);
        assert!((apex_epsilon(7, 8, 0.4, 7.0) - 0.4f32.powi(8)).abs() < 1e-7);
        assert_eq!(apex_epsilon(0, 1, 0.4, 7.0), 0.4);
    }
}
