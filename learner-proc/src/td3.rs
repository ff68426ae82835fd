//! TD3 (Fujimoto et al. 2018) on burn: twin critics with the minimum for
//! targets, target-policy smoothing (Gaussian noise 0.2 clipped at 0.5),
//! the actor updated every 2nd critic update, targets tracked by Polyak
//! averaging, Adam. Importance weights (from prioritized replay) scale each
//! sample's squared TD error; the update returns |TD errors| as new
//! priorities.
//!
//! Target networks live on the plain CPU device (no graph is recorded for
//! them); the online ones on its autodiff decorator. A checkpoint is every
//! network and both optimisers as byte blobs plus the update counter, and
//! resumes bit for bit.

use crate::replay::Rows;
use std::collections::HashMap;

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Bytes, Device, Tensor};
use common::nets::{
    ACT_DIM, Actor, Critic, WeightsError, materialize, module_from_bytes, module_to_bytes,
    seeded_init, tensor2, to_vec,
};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};

/// Collects every float parameter of the online module, flattened to `Tensor<1>` (the const rank
/// `D` differs per parameter), keyed by its module path ("l1.weight", ...).
#[derive(Default)]
struct ParamCollector {
    path: Vec<String>,
    params: HashMap<String, Tensor<1>>,
}

impl ModuleVisitor for ParamCollector {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }
    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        // Drop the autodiff association: the blend must not enter any graph.
        let t = param.val().without_autodiff();
        let n = t.shape().num_elements();
        self.params.insert(self.path.join("."), t.reshape([n]));
    }
}

/// Blends the collected online parameters into the target: `t <- (1 - tau) t + tau o`.
struct PolyakMapper {
    path: Vec<String>,
    online: HashMap<String, Tensor<1>>,
    tau: f32,
}

impl ModuleMapper for PolyakMapper {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }
    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let key = self.path.join(".");
        let online = self
            .online
            .remove(&key)
            .unwrap_or_else(|| panic!("polyak: online module has no parameter {key}"));
        let tau = self.tau;
        // `Param::map` keeps the id and the configured training state of the target param.
        param.map(|t| {
            let was_autodiff = t.is_autodiff();
            let require_grad = t.is_require_grad();
            let shape = t.shape();
            let o = online.reshape(shape);
            // (1 - tau) * t + tau * o : tau = 1 -> exactly o, tau = 0 -> exactly t.
            let out = t.without_autodiff().mul_scalar(1.0 - tau) + o.mul_scalar(tau);
            if was_autodiff {
                out.autodiff().set_require_grad(require_grad)
            } else {
                out
            }
        })
    }
}

/// `target <- (1 - tau) * target + tau * online`, matched by parameter path.
pub fn polyak<M: Module>(target: M, online: &M, tau: f32) -> M {
    let mut collector = ParamCollector::default();
    online.visit(&mut collector);
    let mut mapper = PolyakMapper {
        path: Vec::new(),
        online: collector.params,
        tau,
    };
    let target = target.map(&mut mapper);
    assert!(
        mapper.online.is_empty(),
        "polyak: target lacks some online parameters"
    );
    target
}

/// Optimiser state (Adam moments and step counts, keyed by parameter id)
/// to bytes.
pub fn optim_to_bytes(o: &ModuleOptimizer) -> Result<Vec<u8>, WeightsError> {
    o.into_bytes()
        .map(|b| b.to_vec())
        .map_err(|e| WeightsError::new(format!("optimiser state: {e}")))
}

pub fn optim_from_bytes(
    fresh: ModuleOptimizer,
    bytes: &[u8],
) -> Result<ModuleOptimizer, WeightsError> {
    fresh
        .from_bytes(Bytes::from_bytes_vec(bytes.to_vec()))
        .map_err(|e| WeightsError::new(format!("optimiser state: {e}")))
}

/// TD3 settings; the defaults are the TD3 paper's but for the hidden
/// width (see `hidden`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Td3Config {
    /// Length of an encoded observation.
    pub obs_dim: usize,
    /// Width of both hidden layers of every network. Default 128, where
    /// the TD3 paper has 256: an update at 128 costs about a third of one
    /// at 256 on a CPU. The same default wherever a `Td3Config` comes
    /// from, so a `[td3]` section that sets other fields keeps it.
    pub hidden: usize,
    /// Adam learning rates. Defaults 3e-4.
    pub actor_lr: f64,
    pub critic_lr: f64,
    /// Discount per step. Default 0.99.
    pub gamma: f32,
    /// Polyak rate of the targets. Default 0.005.
    pub tau: f32,
    /// Target-policy smoothing noise and its clip. Defaults 0.2 and 0.5.
    pub policy_noise: f32,
    pub noise_clip: f32,
    /// Critic updates per actor update. Default 2.
    pub policy_delay: u64,
    /// Seeds the initial weights and the smoothing noise. Default 0.
    pub seed: u64,
}

impl Default for Td3Config {
    fn default() -> Self {
        Self::new(common::encoding::EncodingConfig::default().dims(), 128)
    }
}

impl Td3Config {
    pub fn new(obs_dim: usize, hidden: usize) -> Self {
        Self {
            obs_dim,
            hidden,
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            gamma: 0.99,
            tau: 0.005,
            policy_noise: 0.2,
            noise_clip: 0.5,
            policy_delay: 2,
            seed: 0,
        }
    }
}

/// TD3's target-policy smoothing noise for update `updates`: `batch x 2`
/// draws of `clamp(N(0, policy_noise), -noise_clip, noise_clip)` (Box-
/// Muller) from a generator seeded with `noise_seed + updates`, so a
/// checkpoint needs only the counter.
pub fn smoothing_noise(cfg: &Td3Config, noise_seed: u64, updates: u64, batch: usize) -> Vec<f32> {
    let mut rng = StdRng::seed_from_u64(noise_seed.wrapping_add(updates));
    let c = cfg.noise_clip;
    (0..batch * ACT_DIM)
        .map(|_| {
            let u1: f32 = rng.random::<f32>().max(1e-12);
            let u2: f32 = rng.random::<f32>();
            let z = (-2.0 * u1.ln()).sqrt() * (2.0 * std::f32::consts::PI * u2).cos();
            (z * cfg.policy_noise).clamp(-c, c)
        })
        .collect()
}

pub struct Td3 {
    pub cfg: Td3Config,
    /// Autodiff device (online nets, training graph).
    pub device: Device,
    /// Plain device (targets; no graph is ever recorded there).
    pub plain: Device,
    pub actor: Actor,
    pub actor_target: Actor,
    pub critic1: Critic,
    pub critic2: Critic,
    pub critic1_target: Critic,
    pub critic2_target: Critic,
    pub actor_optim: ModuleOptimizer,
    /// One Adam for both critics: its state is per ParamId, so stepping critic1 and critic2
    /// separately with the same optimizer is fine.
    pub critic_optim: ModuleOptimizer,
    /// Number of `update` calls so far (also seeds the target-smoothing noise, so the whole
    /// state is checkpointable as bytes + this counter).
    pub updates: u64,
    pub noise_seed: u64,
}

/// Everything needed to resume training bit-identically.
#[derive(Clone, Debug)]
pub struct Td3Checkpoint {
    /// actor, actor_target, critic1, critic2, critic1_target, critic2_target, actor_optim,
    /// critic_optim (burnpack bytes each).
    pub blobs: Vec<Vec<u8>>,
    pub updates: u64,
    pub noise_seed: u64,
}

impl std::fmt::Debug for Td3 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Td3")
            .field("cfg", &self.cfg)
            .field("updates", &self.updates)
            .finish()
    }
}

impl Td3 {
    pub fn new(cfg: Td3Config) -> Self {
        let plain = Device::flex();
        let device = plain.clone().autodiff();
        let (actor, critic1, critic2) = seeded_init(&device, Some(cfg.seed), || {
            (
                materialize(Actor::new(cfg.obs_dim, cfg.hidden, &device)),
                materialize(Critic::new(cfg.obs_dim, cfg.hidden, &device)),
                materialize(Critic::new(cfg.obs_dim, cfg.hidden, &device)),
            )
        });
        Self {
            // `valid()`: copy without autodiff -> target nets live on the plain device.
            actor_target: actor.valid(),
            critic1_target: critic1.valid(),
            critic2_target: critic2.valid(),
            actor,
            critic1,
            critic2,
            actor_optim: AdamConfig::new().init(),
            critic_optim: AdamConfig::new().init(),
            updates: 0,
            noise_seed: cfg.seed ^ 0x9E37_79B9_7F4A_7C15,
            cfg,
            device,
            plain,
        }
    }

    /// Deterministic policy (no grad).
    pub fn act(&self, obs: &[f32], batch: usize) -> Vec<f32> {
        let x = tensor2(obs, batch, self.cfg.obs_dim, &self.plain);
        to_vec(self.actor.valid().forward(x))
    }

    /// Clipped gaussian noise `clamp(N(0, policy_noise), -noise_clip, noise_clip)`, `[B, 2]`.
    fn smoothing_noise(&self, batch: usize) -> Tensor<2> {
        let v = smoothing_noise(&self.cfg, self.noise_seed, self.updates, batch);
        tensor2(&v, batch, ACT_DIM, &self.plain)
    }

    /// One TD3 step. `discount` is each sample's bootstrap factor: gamma^n
    /// for an n-step return, 0 at a terminal state. Returns `(critic_loss,
    /// actor_loss if updated, |q1 - y| per sample)`.
    pub fn update(&mut self, rows: &Rows<'_, f32>) -> (f32, Option<f32>, Vec<f32>) {
        let Rows {
            state: obs,
            action: act,
            reward: rew,
            next: next_obs,
            discount,
            weights,
            len: batch,
        } = *rows;
        let d = self.cfg.obs_dim;
        let (dev, plain) = (&self.device, &self.plain);

        // ---- targets, no gradient: plain-device tensors and plain (valid) target nets ----
        let next_obs_t = tensor2(next_obs, batch, d, plain);
        let rew_t = tensor2(rew, batch, 1, plain);
        let discount_t = tensor2(discount, batch, 1, plain);
        let next_act = (self.actor_target.forward(next_obs_t.clone())
            + self.smoothing_noise(batch))
        .clamp(-1.0, 1.0);
        let q1_t = self
            .critic1_target
            .forward(next_obs_t.clone(), next_act.clone());
        let q2_t = self.critic2_target.forward(next_obs_t, next_act);
        let y = rew_t + discount_t * q1_t.min_pair(q2_t);
        // Bring the constant target into the autodiff context (no require_grad => constant).
        let y = y.autodiff();

        // ---- critic update ----
        let obs_t = tensor2(obs, batch, d, dev);
        let act_t = tensor2(act, batch, ACT_DIM, dev);
        let w_t = tensor2(weights, batch, 1, dev);
        let td1 = self.critic1.forward(obs_t.clone(), act_t.clone()) - y.clone();
        let td2 = self.critic2.forward(obs_t.clone(), act_t) - y;
        let td_errors = to_vec(td1.clone().detach().abs());
        let critic_loss = (w_t.clone() * td1.square()).mean() + (w_t * td2.square()).mean();
        let critic_loss_val: f32 = critic_loss.clone().into_scalar();

        let mut grads = critic_loss.backward();
        // `from_module` takes only that module's grads out of `grads` (from_grads consumes all).
        let g1 = GradientsParams::from_module(&mut grads, &self.critic1);
        let g2 = GradientsParams::from_module(&mut grads, &self.critic2);
        let lr = self.cfg.critic_lr;
        self.critic1 = self.critic_optim.step(lr, self.critic1.clone(), g1);
        self.critic2 = self.critic_optim.step(lr, self.critic2.clone(), g2);

        self.updates += 1;

        // ---- delayed actor update + Polyak ----
        let mut actor_loss_val = None;
        if self.updates.is_multiple_of(self.cfg.policy_delay.max(1)) {
            // Gradient flows through critic1 into the actor; critic1's grads are just dropped
            // (from_grads(.., &actor) extracts only the actor's parameters).
            let q = self
                .critic1
                .forward(obs_t.clone(), self.actor.forward(obs_t));
            let actor_loss = q.mean().neg();
            actor_loss_val = Some(actor_loss.clone().into_scalar::<f32>());
            let grads = GradientsParams::from_grads(actor_loss.backward(), &self.actor);
            self.actor = self
                .actor_optim
                .step(self.cfg.actor_lr, self.actor.clone(), grads);

            let tau = self.cfg.tau;
            self.actor_target = polyak(self.actor_target.clone(), &self.actor, tau);
            self.critic1_target = polyak(self.critic1_target.clone(), &self.critic1, tau);
            self.critic2_target = polyak(self.critic2_target.clone(), &self.critic2, tau);
        }

        (critic_loss_val, actor_loss_val, td_errors)
    }

    pub fn checkpoint(&self) -> Result<Td3Checkpoint, WeightsError> {
        let blobs = vec![
            module_to_bytes(&self.actor)?,
            module_to_bytes(&self.actor_target)?,
            module_to_bytes(&self.critic1)?,
            module_to_bytes(&self.critic2)?,
            module_to_bytes(&self.critic1_target)?,
            module_to_bytes(&self.critic2_target)?,
            optim_to_bytes(&self.actor_optim)?,
            optim_to_bytes(&self.critic_optim)?,
        ];
        Ok(Td3Checkpoint {
            blobs,
            updates: self.updates,
            noise_seed: self.noise_seed,
        })
    }

    /// Loads a checkpoint into an agent built with the same `obs_dim` and
    /// `hidden` (any seed). On an error the agent is unchanged.
    pub fn restore(&mut self, ck: &Td3Checkpoint) -> Result<(), WeightsError> {
        let b = &ck.blobs;
        if b.len() != 8 {
            return Err(WeightsError::new(format!(
                "a TD3 checkpoint has 8 blobs, this one {}",
                b.len()
            )));
        }
        let actor = module_from_bytes(self.actor.clone(), &b[0])?;
        let actor_target = module_from_bytes(self.actor_target.clone(), &b[1])?;
        let critic1 = module_from_bytes(self.critic1.clone(), &b[2])?;
        let critic2 = module_from_bytes(self.critic2.clone(), &b[3])?;
        let critic1_target = module_from_bytes(self.critic1_target.clone(), &b[4])?;
        let critic2_target = module_from_bytes(self.critic2_target.clone(), &b[5])?;
        let actor_optim = optim_from_bytes(AdamConfig::new().init(), &b[6])?;
        let critic_optim = optim_from_bytes(AdamConfig::new().init(), &b[7])?;
        (self.actor, self.actor_target, self.critic1, self.critic2) =
            (actor, actor_target, critic1, critic2);
        (self.critic1_target, self.critic2_target) = (critic1_target, critic2_target);
        (self.actor_optim, self.critic_optim) = (actor_optim, critic_optim);
        self.updates = ck.updates;
        self.noise_seed = ck.noise_seed;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::Owned;

    fn rand_vec(rng: &mut StdRng, n: usize, lo: f32, hi: f32) -> Vec<f32> {
        (0..n)
            .map(|_| lo + (hi - lo) * rng.random::<f32>())
            .collect()
    }

    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    /// reward = -sum_i (a_i - 0.5)^2, every transition terminal.
    fn bandit_batch(rng: &mut StdRng, obs_dim: usize, b: usize) -> Owned {
        let act = rand_vec(rng, b * ACT_DIM, -1.0, 1.0);
        let rew = act
            .chunks(ACT_DIM)
            .map(|a| -a.iter().map(|x| (x - 0.5) * (x - 0.5)).sum::<f32>())
            .collect();
        Owned {
            state: rand_vec(rng, b * obs_dim, -1.0, 1.0),
            action: act,
            reward: rew,
            next: rand_vec(rng, b * obs_dim, -1.0, 1.0),
            discount: vec![0.0; b],
            weights: vec![1.0; b],
        }
    }

    fn generic_batch(rng: &mut StdRng, obs_dim: usize, b: usize) -> Owned {
        Owned {
            state: rand_vec(rng, b * obs_dim, -1.0, 1.0),
            action: rand_vec(rng, b * ACT_DIM, -1.0, 1.0),
            reward: rand_vec(rng, b, -1.0, 1.0),
            next: rand_vec(rng, b * obs_dim, -1.0, 1.0),
            discount: (0..b)
                .map(|i| if i % 10 == 0 { 0.0 } else { 0.99 })
                .collect(),
            weights: rand_vec(rng, b, 0.5, 1.0),
        }
    }

    #[test]
    fn shapes_and_update_runs() {
        let (d, b) = (5, 8);
        let mut td3 = Td3::new(Td3Config::new(d, 16));
        let mut rng = StdRng::seed_from_u64(1);
        let bt = generic_batch(&mut rng, d, b);
        let (cl, al, td) = td3.update(&bt.rows());
        assert!(cl.is_finite() && al.is_none() && td.len() == b);
        let (_, al, _) = td3.update(&bt.rows());
        assert!(al.is_some_and(f32::is_finite));
        let a = td3.act(&bt.state, b);
        assert_eq!(a.len(), b * ACT_DIM);
        assert!(a.iter().all(|x| x.abs() <= 1.0));
        // Targets are plain (no autodiff), online nets are autodiff.
        assert!(!td3.actor_target.l1.weight.val().is_autodiff());
        assert!(td3.actor.l1.weight.val().is_autodiff());
        assert!(td3.actor.l1.weight.val().is_require_grad());
    }

    #[test]
    fn polyak_tau_one_copies_and_tau_zero_keeps() {
        let plain = Device::flex();
        let dev = plain.clone().autodiff();
        let (online, target) = seeded_init(&dev, None, || {
            (
                materialize(Actor::new(7, 32, &dev)),
                Actor::new(7, 32, &dev).valid(),
            )
        });
        let mut rng = StdRng::seed_from_u64(3);
        let x = tensor2(&rand_vec(&mut rng, 4 * 7, -1.0, 1.0), 4, 7, &plain);
        let out_online = bits(&to_vec(online.valid().forward(x.clone())));
        let out_target = bits(&to_vec(target.forward(x.clone())));
        assert_ne!(out_online, out_target);

        let kept = polyak(target.clone(), &online, 0.0);
        assert_eq!(bits(&to_vec(kept.forward(x.clone()))), out_target);

        let copied = polyak(target, &online, 1.0);
        assert_eq!(bits(&to_vec(copied.forward(x.clone()))), out_online);
        assert_eq!(
            bits(&to_vec(copied.l2.weight.val())),
            bits(&to_vec(online.l2.weight.val()))
        );

        // Also works when the target is an autodiff module (keeps its autodiff/require_grad).
        let ad_target = seeded_init(&dev, None, || materialize(Actor::new(7, 32, &dev)));
        let ad_copied = polyak(ad_target, &online, 1.0);
        assert!(ad_copied.l1.weight.val().is_autodiff());
        assert!(ad_copied.l1.weight.val().is_require_grad());
        assert_eq!(bits(&to_vec(ad_copied.valid().forward(x))), out_online);
    }

    /// Modules + Adam state round trip: a restored agent continues bit-identically.
    #[test]
    fn full_checkpoint_round_trip_including_adam() {
        let (d, b) = (6, 16);
        let mut cfg = Td3Config::new(d, 32);
        cfg.actor_lr = 1e-3;
        cfg.critic_lr = 1e-3;
        let mut rng = StdRng::seed_from_u64(11);
        let batches: Vec<Owned> = (0..10).map(|_| generic_batch(&mut rng, d, b)).collect();

        let mut a = Td3::new(cfg.clone());
        for bt in &batches[..6] {
            a.update(&bt.rows());
        }
        let ck = a.checkpoint().unwrap();
        assert!(!ck.blobs[6].is_empty() && !ck.blobs[7].is_empty());

        let mut restored = Td3::new(Td3Config {
            seed: 999,
            ..cfg.clone()
        });
        restored.restore(&ck).unwrap();
        // Control: same weights/counters but fresh (empty) Adam state.
        let mut no_optim = Td3::new(Td3Config {
            seed: 999,
            ..cfg.clone()
        });
        let mut ck2 = ck.clone();
        ck2.blobs[6] = optim_to_bytes(&AdamConfig::new().init()).unwrap();
        ck2.blobs[7] = optim_to_bytes(&AdamConfig::new().init()).unwrap();
        no_optim.restore(&ck2).unwrap();

        let mut outs = Vec::new();
        for t in [&mut a, &mut restored, &mut no_optim] {
            let mut losses = Vec::new();
            for bt in &batches[6..] {
                let (cl, al, _) = t.update(&bt.rows());
                losses.push((cl.to_bits(), al.map(f32::to_bits)));
            }
            let probe = &batches[0].state;
            let q = t.critic1.valid().forward(
                tensor2(probe, b, d, &t.plain),
                tensor2(&batches[0].action, b, ACT_DIM, &t.plain),
            );
            outs.push((losses, bits(&t.act(probe, b)), bits(&to_vec(q))));
        }
        assert_eq!(outs[0], outs[1], "restored agent diverged");
        assert_ne!(outs[0].1, outs[2].1, "Adam state should matter");
    }

    #[test]
    fn learns_bandit_optimum() {
        let (d, b) = (4, 64);
        let mut cfg = Td3Config::new(d, 256);
        cfg.actor_lr = 5e-4;
        cfg.critic_lr = 3e-3;
        cfg.seed = 5;
        let mut td3 = Td3::new(cfg);
        let mut rng = StdRng::seed_from_u64(42);
        for _ in 0..500 {
            let bt = bandit_batch(&mut rng, d, b);
            td3.update(&bt.rows());
        }
        let probe = rand_vec(&mut rng, 5 * d, -1.0, 1.0);
        let a = td3.act(&probe, 5);
        for x in &a {
            assert!(
                (x - 0.5).abs() < 0.1,
                "action {x} not within 0.1 of 0.5: {a:?}"
            );
        }
    }
}
