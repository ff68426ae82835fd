//! Double DQN (van Hasselt et al. 2016) on burn over a discrete action
//! set: the DWA's velocity samples in the dynamic window
//! ([`ActionGrid`], 5 x 7 by default).
//!
//! The target of a transition is `r + discount Q_target(s', a*)`
//! with `a* = argmax_a Q_online(s', a)`: the online network picks, the
//! target network values; `discount` is gamma^n for an n-step return
//! and 0 at a terminal state. The loss is the Huber loss of the TD error,
//! scaled per sample by the importance weight; |TD errors| come back as
//! priorities. The target network tracks the online one by Polyak
//! averaging, as TD3's do. A checkpoint is both networks and the optimiser
//! as bytes plus the update counter.

use crate::replay::Rows;
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::Device;
use common::encoding::ActionGrid;
pub use common::nets::argmax_rows;
use common::nets::{
    QNet, WeightsError, materialize, module_from_bytes, module_to_bytes, seeded_init, tensor2,
    to_vec,
};
use serde::{Deserialize, Serialize};

use crate::td3::{optim_from_bytes, optim_to_bytes, polyak};

/// DQN settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DqnConfig {
    /// Length of an encoded observation.
    pub obs_dim: usize,
    /// Width of both hidden layers. Default 128, as TD3's.
    pub hidden: usize,
    /// The action set. Default 5 x 7.
    pub actions: ActionGrid,
    /// Adam learning rate. Default 3e-4.
    pub lr: f64,
    /// Discount per step. Default 0.99.
    pub gamma: f32,
    /// Polyak rate of the target network. Default 0.005.
    pub tau: f32,
    /// Seeds the initial weights. Default 0.
    pub seed: u64,
}

impl Default for DqnConfig {
    fn default() -> Self {
        Self::new(common::encoding::EncodingConfig::default().dims(), 128)
    }
}

impl DqnConfig {
    pub fn new(obs_dim: usize, hidden: usize) -> Self {
        Self {
            obs_dim,
            hidden,
            actions: ActionGrid::default(),
            lr: 3e-4,
            gamma: 0.99,
            tau: 0.005,
            seed: 0,
        }
    }
}

pub struct Dqn {
    pub cfg: DqnConfig,
    pub device: Device,
    pub plain: Device,
    pub online: QNet,
    pub target: QNet,
    pub optim: ModuleOptimizer,
    pub updates: u64,
}

impl std::fmt::Debug for Dqn {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Dqn")
            .field("cfg", &self.cfg)
            .field("updates", &self.updates)
            .finish()
    }
}

impl Dqn {
    pub fn new(cfg: DqnConfig) -> Self {
        let plain = Device::flex();
        let device = plain.clone().autodiff();
        let n = cfg.actions.len();
        let online = seeded_init(&device, Some(cfg.seed), || {
            materialize(QNet::new(cfg.obs_dim, cfg.hidden, n, &device))
        });
        Self {
            target: online.valid(),
            online,
            optim: AdamConfig::new().init(),
            updates: 0,
            cfg,
            device,
            plain,
        }
    }

    /// The Q values of a batch of observations, `[batch, actions]`.
    pub fn q_values(&self, obs: &[f32], batch: usize) -> Vec<f32> {
        let x = tensor2(obs, batch, self.cfg.obs_dim, &self.plain);
        to_vec(self.online.valid().forward(x))
    }

    /// The greedy action index per observation.
    pub fn act(&self, obs: &[f32], batch: usize) -> Vec<usize> {
        argmax_rows(&self.q_values(obs, batch), self.cfg.actions.len())
    }

    /// One double-DQN step on a batch; `act` holds action indices,
    /// `discount` each sample's bootstrap factor.
    /// Returns `(loss, |TD error| per sample)`.
    pub fn update(&mut self, rows: &Rows<'_, usize>) -> (f32, Vec<f32>) {
        let Rows {
            state: obs,
            action: act,
            reward: rew,
            next: next_obs,
            discount,
            weights,
            len: batch,
        } = *rows;
        let (d, n) = (self.cfg.obs_dim, self.cfg.actions.len());
        let next_t = tensor2(next_obs, batch, d, &self.plain);
        let pick = argmax_rows(&to_vec(self.online.valid().forward(next_t.clone())), n);
        let q_next = to_vec(self.target.forward(next_t));
        let y: Vec<f32> = (0..batch)
            .map(|i| rew[i] + discount[i] * q_next[i * n + pick[i]])
            .collect();
        let mut one_hot = vec![0.0f32; batch * n];
        for (i, &a) in act.iter().enumerate() {
            one_hot[i * n + a.min(n - 1)] = 1.0;
        }
        let dev = &self.device;
        let q = (self.online.forward(tensor2(obs, batch, d, dev))
            * tensor2(&one_hot, batch, n, dev))
        .sum_dim(1);
        let td = q - tensor2(&y, batch, 1, dev);
        let td_abs = to_vec(td.clone().detach().abs());
        // Huber: 0.5 x^2 inside |x| < 1, |x| - 0.5 outside.
        let a = td.abs();
        let inner = a.clone().clamp_max(1.0);
        let huber = inner.clone().square().mul_scalar(0.5) + (a - inner);
        let loss = (tensor2(weights, batch, 1, dev) * huber).mean();
        let loss_val: f32 = loss.clone().into_scalar();
        let grads = GradientsParams::from_grads(loss.backward(), &self.online);
        self.online = self.optim.step(self.cfg.lr, self.online.clone(), grads);
        self.target = polyak(self.target.clone(), &self.online, self.cfg.tau);
        self.updates += 1;
        (loss_val, td_abs)
    }

    /// online, target, optimiser.
    pub fn checkpoint(&self) -> Result<Vec<Vec<u8>>, WeightsError> {
        Ok(vec![
            module_to_bytes(&self.online)?,
            module_to_bytes(&self.target)?,
            optim_to_bytes(&self.optim)?,
        ])
    }

    /// Loads [`Dqn::checkpoint`]'s blobs; on an error the agent is
    /// unchanged.
    pub fn restore(&mut self, blobs: &[Vec<u8>], updates: u64) -> Result<(), WeightsError> {
        if blobs.len() != 3 {
            return Err(WeightsError::new(format!(
                "a DQN checkpoint has 3 blobs, this one {}",
                blobs.len()
            )));
        }
        let online = module_from_bytes(self.online.clone(), &blobs[0])?;
        let target = module_from_bytes(self.target.clone(), &blobs[1])?;
        let optim = optim_from_bytes(AdamConfig::new().init(), &blobs[2])?;
        (self.online, self.target, self.optim) = (online, target, optim);
        self.updates = updates;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn argmax_takes_the_first_largest() {
        assert_eq!(
            argmax_rows(&[0.0, 2.0, 2.0, -1.0, -3.0, -2.0], 3),
            vec![1, 0]
        );
    }

    /// A one-step bandit: the reward is 1 for action 4 and 0 otherwise,
    /// every transition terminal. The Q values converge to the rewards.
    #[test]
    fn learns_the_values_of_a_bandit() {
        let mut cfg = DqnConfig::new(3, 32);
        cfg.lr = 3e-3;
        let mut dqn = Dqn::new(cfg);
        let n = dqn.cfg.actions.len();
        let b = n;
        let obs: Vec<f32> = (0..b).flat_map(|_| [0.5, -0.5, 1.0]).collect();
        let act: Vec<usize> = (0..b).collect();
        let rew: Vec<f32> = act.iter().map(|&a| (a == 4) as u8 as f32).collect();
        let terminal = vec![0.0; b];
        let w = vec![1.0; b];
        for _ in 0..400 {
            dqn.update(&Rows {
                state: &obs,
                action: &act,
                reward: &rew,
                next: &obs,
                discount: &terminal,
                len: b,
                weights: &w,
            });
        }
        let q = dqn.q_values(&obs[..3], 1);
        assert_eq!(dqn.act(&obs[..3], 1), vec![4]);
        assert!((q[4] - 1.0).abs() < 0.1, "{q:?}");
        assert!(q.iter().enumerate().all(|(i, v)| i == 4 || v.abs() < 0.1));
    }

    #[test]
    fn a_checkpoint_resumes_bit_for_bit() {
        let mut a = Dqn::new(DqnConfig::new(3, 16));
        let obs = vec![0.1, 0.2, 0.3, -0.3, 0.0, 0.9];
        let (act, rew, discount, w) =
            (vec![2, 9], vec![1.0, -0.5], vec![0.99, 0.0], vec![1.0, 0.5]);
        for _ in 0..5 {
            a.update(&Rows {
                state: &obs,
                action: &act,
                reward: &rew,
                next: &obs,
                discount: &discount,
                len: 2,
                weights: &w,
            });
        }
        let ck = a.checkpoint().unwrap();
        let mut b = Dqn::new(DqnConfig {
            seed: 9,
            ..DqnConfig::new(3, 16)
        });
        b.restore(&ck, a.updates).unwrap();
        for _ in 0..3 {
            let (la, _) = a.update(&Rows {
                state: &obs,
                action: &act,
                reward: &rew,
                next: &obs,
                discount: &discount,
                len: 2,
                weights: &w,
            });
            let (lb, _) = b.update(&Rows {
                state: &obs,
                action: &act,
                reward: &rew,
                next: &obs,
                discount: &discount,
                len: 2,
                weights: &w,
            });
            assert_eq!(la.to_bits(), lb.to_bits());
        }
        let bits = |v: Vec<f32>| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(a.q_values(&obs, 2)), bits(b.q_values(&obs, 2)));
        assert!(b.restore(&ck[..2], 0).is_err());
    }
}
