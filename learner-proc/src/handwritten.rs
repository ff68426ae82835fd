//! TD3's update written out by hand over plain arrays: the same algorithm
//! as [`crate::td3::Td3`] (twin critics, target-policy smoothing, the
//! delayed actor, Polyak targets, burn's Adam), with every matrix product
//! a single-threaded `gemm` call (the kernel burn-flex itself calls) and
//! every elementwise step a loop over the layer's floats, without a
//! tensor allocation, an autodiff graph or a kernel dispatch per
//! operation.
//!
//! At the training sizes (41-128-128, batch 128) burn spends about half of
//! an update outside the matrix products; this spends a few percent
//! (`launch learner-bench` prints both, against a single-core sgemm
//! probe). It starts from the networks and the noise stream of a burn
//! `Td3`, and tests hold its gradients to burn's autodiff and its updates
//! to burn's.
//!
//! Layout: a layer is [`Dense`] (`W` row-major `[inputs][outputs]`, as
//! burn's `Linear`); a batch is row-major `[rows][features]`.

use crate::replay::Rows;
use crate::td3::{Td3, Td3Config};
use common::nets::{ACT_DIM, Dense, PlainMlp, WeightsError, join_rows as join, matmul as mm};

/// A three-layer network, ReLU between its layers, tanh on the output for
/// the actor.
#[derive(Debug, Clone, PartialEq)]
pub struct Net {
    pub layers: [Dense; 3],
    pub tanh: bool,
}

/// What a forward pass keeps for the backward one.
#[derive(Debug, Clone, Default)]
struct Acts {
    h1: Vec<f32>,
    h2: Vec<f32>,
    out: Vec<f32>,
}

/// One network's gradients, in its layers' order: w1, b1, w2, b2, w3, b3.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Grads(pub [Vec<f32>; 6]);

impl Net {
    fn from_plain(p: PlainMlp) -> Self {
        Self {
            layers: p.layers,
            tanh: p.tanh,
        }
    }

    fn params_mut(&mut self) -> [&mut Vec<f32>; 6] {
        let [a, b, c] = &mut self.layers;
        [&mut a.w, &mut a.b, &mut b.w, &mut b.b, &mut c.w, &mut c.b]
    }

    fn params(&self) -> [&Vec<f32>; 6] {
        let [a, b, c] = &self.layers;
        [&a.w, &a.b, &b.w, &b.b, &c.w, &c.b]
    }

    fn forward(&self, x: &[f32], rows: usize, acts: &mut Acts) {
        let [l1, l2, l3] = &self.layers;
        l1.forward(x, rows, &mut acts.h1, true);
        l2.forward(&acts.h1, rows, &mut acts.h2, true);
        l3.forward(&acts.h2, rows, &mut acts.out, false);
        if self.tanh {
            acts.out.iter_mut().for_each(|o| *o = o.tanh());
        }
    }

    /// Gradients of the parameters (into `g`, unless `g` is `None`) and,
    /// with `dx`, of the last `dx.1` inputs of `x` (into `dx.0`) from
    /// `d_out`, the loss's gradient at the output (before tanh's
    /// derivative, which this applies); `d_out` is used as scratch.
    #[allow(clippy::too_many_arguments)]
    fn backward(
        &self,
        x: &[f32],
        rows: usize,
        acts: &Acts,
        d_out: &mut [f32],
        mut g: Option<&mut Grads>,
        scratch: &mut (Vec<f32>, Vec<f32>),
        dx: Option<(&mut Vec<f32>, usize)>,
    ) {
        let [l1, l2, l3] = &self.layers;
        let (h, o, i) = (l2.inputs, l3.outputs, l1.inputs);
        if self.tanh {
            for (d, y) in d_out.iter_mut().zip(&acts.out) {
                *d *= 1.0 - y * y;
            }
        }
        let (d2, d1) = scratch;
        // Layer 3: gW3 = h2^T d_out, gb3 = column sums, d2 = d_out W3^T
        // (times ReLU').
        if let Some(g) = g.as_deref_mut() {
            resize(&mut g.0[4], h * o);
            mm(
                h,
                o,
                rows,
                &mut g.0[4],
                (&acts.h2, 1, h),
                (d_out, o, 1),
                false,
            );
            column_sums(d_out, rows, o, &mut g.0[5]);
        }
        resize(d2, rows * h);
        mm(rows, h, o, d2, (d_out, o, 1), (&l3.w, 1, o), false);
        relu_grad(d2, &acts.h2);
        // Layer 2.
        if let Some(g) = g.as_deref_mut() {
            resize(&mut g.0[2], h * h);
            mm(h, h, rows, &mut g.0[2], (&acts.h1, 1, h), (d2, h, 1), false);
            column_sums(d2, rows, h, &mut g.0[3]);
        }
        resize(d1, rows * h);
        mm(rows, h, h, d1, (d2, h, 1), (&l2.w, 1, h), false);
        relu_grad(d1, &acts.h1);
        // Layer 1.
        if let Some(g) = g {
            resize(&mut g.0[0], i * h);
            mm(i, h, rows, &mut g.0[0], (x, 1, i), (d1, h, 1), false);
            column_sums(d1, rows, h, &mut g.0[1]);
        }
        // The last `last` inputs' gradient: d1 times those rows of W1,
        // transposed.
        if let Some((dx, last)) = dx {
            resize(dx, rows * last);
            let w = &l1.w[(i - last) * h..];
            mm(rows, last, h, dx, (d1, h, 1), (w, 1, h), false);
        }
    }
}

/// Whether every gradient in `g` is finite.
fn finite(g: &Grads) -> bool {
    g.0.iter().flatten().all(|x| x.is_finite())
}

fn resize(v: &mut Vec<f32>, n: usize) {
    v.clear();
    v.resize(n, 0.0);
}

fn column_sums(m: &[f32], rows: usize, cols: usize, out: &mut Vec<f32>) {
    resize(out, cols);
    for r in m[..rows * cols].chunks_exact(cols) {
        for (o, x) in out.iter_mut().zip(r) {
            *o += x;
        }
    }
}

fn relu_grad(d: &mut [f32], h: &[f32]) {
    for (d, h) in d.iter_mut().zip(h) {
        if *h <= 0.0 {
            *d = 0.0;
        }
    }
}

/// burn's Adam (betas 0.9 and 0.999, epsilon 1e-5, bias-corrected, a
/// step count per parameter): the moments of one network.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Adam {
    pub m: [Vec<f32>; 6],
    pub v: [Vec<f32>; 6],
    pub steps: u32,
}

const BETA1: f32 = 0.9;
const BETA2: f32 = 0.999;
const EPSILON: f32 = 1e-5;

impl Adam {
    fn step(&mut self, net: &mut Net, g: &Grads, lr: f32) {
        self.steps += 1;
        let t = self.steps as i32;
        let bc2 = (1.0 - BETA2.powi(t)).sqrt();
        let factor = bc2 / (1.0 - BETA1.powi(t));
        let eps = EPSILON * bc2;
        for (((p, g), m), v) in net
            .params_mut()
            .into_iter()
            .zip(&g.0)
            .zip(&mut self.m)
            .zip(&mut self.v)
        {
            if m.len() != p.len() {
                resize(m, p.len());
                resize(v, p.len());
            }
            for (((p, g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
                *m = BETA1 * *m + (1.0 - BETA1) * g;
                *v = BETA2 * *v + (1.0 - BETA2) * g * g;
                *p -= lr * (*m * factor / (v.sqrt() + eps));
            }
        }
    }
}

/// `target <- (1 - tau) target + tau online`.
fn polyak(target: &mut Net, online: &Net, tau: f32) {
    for (t, o) in target.params_mut().into_iter().zip(online.params()) {
        for (t, o) in t.iter_mut().zip(o) {
            *t = *t * (1.0 - tau) + o * tau;
        }
    }
}

/// The TD3 learner on plain arrays.
#[derive(Debug, Clone)]
pub struct HandTd3 {
    pub cfg: Td3Config,
    pub actor: Net,
    pub actor_target: Net,
    pub critic1: Net,
    pub critic2: Net,
    pub critic1_target: Net,
    pub critic2_target: Net,
    pub actor_adam: Adam,
    pub critic1_adam: Adam,
    pub critic2_adam: Adam,
    pub updates: u64,
    pub noise_seed: u64,
    /// Updates skipped because a loss or a gradient was not finite (see
    /// [`HandTd3::update`]); counted from this process's start.
    pub skipped: u64,
    scratch: Scratch,
}

#[derive(Debug, Clone, Default)]
struct Scratch {
    x: Vec<f32>,
    target: Acts,
    q1t: Acts,
    q2t: Acts,
    q1: Acts,
    q2: Acts,
    pi: Acts,
    q_pi: Acts,
    d: Vec<f32>,
    dx: Vec<f32>,
    bw: (Vec<f32>, Vec<f32>),
    g: Grads,
    g2: Grads,
}

impl HandTd3 {
    /// A learner starting where `td3` stands: its networks, its step and
    /// its noise stream (a fresh `Td3` gives the same initial weights as
    /// `Td3::new` with `cfg`).
    pub fn from_burn(td3: &Td3) -> Self {
        let net = |p| Net::from_plain(p);
        Self {
            cfg: td3.cfg.clone(),
            actor: net(PlainMlp::from_actor(&td3.actor)),
            actor_target: net(PlainMlp::from_actor(&td3.actor_target)),
            critic1: net(PlainMlp::from_critic(&td3.critic1)),
            critic2: net(PlainMlp::from_critic(&td3.critic2)),
            critic1_target: net(PlainMlp::from_critic(&td3.critic1_target)),
            critic2_target: net(PlainMlp::from_critic(&td3.critic2_target)),
            actor_adam: Adam::default(),
            critic1_adam: Adam::default(),
            critic2_adam: Adam::default(),
            updates: td3.updates,
            noise_seed: td3.noise_seed,
            skipped: 0,
            scratch: Scratch::default(),
        }
    }

    pub fn new(cfg: Td3Config) -> Self {
        Self::from_burn(&Td3::new(cfg))
    }

    /// The deterministic policy for `batch` observations.
    pub fn act(&self, obs: &[f32], batch: usize) -> Vec<f32> {
        let mut acts = Acts::default();
        self.actor.forward(obs, batch, &mut acts);
        acts.out
    }

    /// The target-policy smoothing noise of this update: burn's `Td3`
    /// draws the same.
    fn smoothing_noise(&self, batch: usize) -> Vec<f32> {
        crate::td3::smoothing_noise(&self.cfg, self.noise_seed, self.updates, batch)
    }

    /// The critics' loss and gradients for a batch (nothing stepped):
    /// `(loss, |q1 - y|, grads of critic 1, grads of critic 2)` land in
    /// the scratch (`g`, `g2`).
    fn critic_pass(&mut self, rows: &Rows<'_, f32>) -> (f32, Vec<f32>) {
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
        let noise = self.smoothing_noise(batch);
        let s = &mut self.scratch;
        self.actor_target.forward(next_obs, batch, &mut s.target);
        for (a, n) in s.target.out.iter_mut().zip(&noise) {
            *a = (*a + n).clamp(-1.0, 1.0);
        }
        join(next_obs, d, &s.target.out, ACT_DIM, &mut s.x);
        self.critic1_target.forward(&s.x, batch, &mut s.q1t);
        self.critic2_target.forward(&s.x, batch, &mut s.q2t);
        let y: Vec<f32> = (0..batch)
            .map(|i| rew[i] + discount[i] * s.q1t.out[i].min(s.q2t.out[i]))
            .collect();
        join(obs, d, act, ACT_DIM, &mut s.x);
        self.critic1.forward(&s.x, batch, &mut s.q1);
        self.critic2.forward(&s.x, batch, &mut s.q2);
        let (mut loss1, mut loss2) = (0.0f32, 0.0f32);
        let mut td = Vec::with_capacity(batch);
        let mut d2 = vec![0.0; batch];
        resize(&mut s.d, batch);
        for i in 0..batch {
            let (t1, t2) = (s.q1.out[i] - y[i], s.q2.out[i] - y[i]);
            loss1 += weights[i] * t1 * t1;
            loss2 += weights[i] * t2 * t2;
            td.push(t1.abs());
            s.d[i] = 2.0 * weights[i] * t1 / batch as f32;
            d2[i] = 2.0 * weights[i] * t2 / batch as f32;
        }
        self.critic1.backward(
            &s.x,
            batch,
            &s.q1,
            &mut s.d,
            Some(&mut s.g),
            &mut s.bw,
            None,
        );
        self.critic2.backward(
            &s.x,
            batch,
            &s.q2,
            &mut d2,
            Some(&mut s.g2),
            &mut s.bw,
            None,
        );
        ((loss1 + loss2) / batch as f32, td)
    }

    /// The actor's loss, `-mean Q1(s, pi(s))`, and its gradients (into the
    /// scratch's `g`).
    fn actor_pass(&mut self, obs: &[f32], batch: usize) -> f32 {
        let d = self.cfg.obs_dim;
        let s = &mut self.scratch;
        self.actor.forward(obs, batch, &mut s.pi);
        join(obs, d, &s.pi.out, ACT_DIM, &mut s.x);
        self.critic1.forward(&s.x, batch, &mut s.q_pi);
        let loss = -s.q_pi.out.iter().sum::<f32>() / batch as f32;
        resize(&mut s.d, batch);
        s.d.iter_mut().for_each(|g| *g = -1.0 / batch as f32);
        // Down through the critic to its action input (its own weights'
        // gradients are not needed), then through the actor.
        self.critic1.backward(
            &s.x,
            batch,
            &s.q_pi,
            &mut s.d,
            None,
            &mut s.bw,
            Some((&mut s.dx, ACT_DIM)),
        );
        self.actor.backward(
            obs,
            batch,
            &s.pi,
            &mut s.dx,
            Some(&mut s.g),
            &mut s.bw,
            None,
        );
        loss
    }

    /// One TD3 step, as [`Td3::update`]: `(critic_loss, actor_loss if
    /// updated, |q1 - y| per sample)`.
    ///
    /// A step whose loss or gradients are not finite (a poisoned or
    /// overflowing batch) changes nothing: no network, optimiser moment
    /// or target moves, `updates` stays and `skipped` counts it. The critic
    /// step is checked before anything moves; the delayed actor step after
    /// the critics have moved is checked on its own and skipped alone (the
    /// targets then stay too), counted the same.
    pub fn update(&mut self, rows: &Rows<'_, f32>) -> (f32, Option<f32>, Vec<f32>) {
        let Rows {
            state: obs,
            len: batch,
            ..
        } = *rows;
        let (loss, td) = self.critic_pass(rows);
        if !(loss.is_finite() && finite(&self.scratch.g) && finite(&self.scratch.g2)) {
            self.skipped += 1;
            return (loss, None, td);
        }
        let lr = self.cfg.critic_lr as f32;
        self.critic1_adam
            .step(&mut self.critic1, &self.scratch.g, lr);
        self.critic2_adam
            .step(&mut self.critic2, &self.scratch.g2, lr);
        self.updates += 1;
        let mut actor_loss = None;
        if self.updates.is_multiple_of(self.cfg.policy_delay.max(1)) {
            let loss = self.actor_pass(obs, batch);
            if !(loss.is_finite() && finite(&self.scratch.g)) {
                self.skipped += 1;
                return (loss, None, td);
            }
            actor_loss = Some(loss);
            self.actor_adam
                .step(&mut self.actor, &self.scratch.g, self.cfg.actor_lr as f32);
            let tau = self.cfg.tau;
            polyak(&mut self.actor_target, &self.actor, tau);
            polyak(&mut self.critic1_target, &self.critic1, tau);
            polyak(&mut self.critic2_target, &self.critic2, tau);
        }
        (loss, actor_loss, td)
    }
}

/// Floats as bytes: a u32 count (little-endian) and the floats, per array.
fn encode(arrays: &[&[f32]], out: &mut Vec<u8>) {
    for a in arrays {
        out.extend_from_slice(&(a.len() as u32).to_le_bytes());
        for x in *a {
            out.extend_from_slice(&x.to_le_bytes());
        }
    }
}

/// Reads arrays of the lengths `want` back; an error names what differs.
fn decode(bytes: &[u8], want: &[usize], what: &str) -> Result<Vec<Vec<f32>>, WeightsError> {
    let mut at = 0;
    let mut take = |n: usize| -> Result<&[u8], WeightsError> {
        let s = bytes
            .get(at..at + n)
            .ok_or_else(|| WeightsError::new(format!("{what}: cut short at byte {at}")))?;
        at += n;
        Ok(s)
    };
    let mut out = Vec::with_capacity(want.len());
    for (k, &n) in want.iter().enumerate() {
        let len = u32::from_le_bytes(take(4)?.try_into().expect("4 bytes")) as usize;
        if len != n {
            return Err(WeightsError::new(format!(
                "{what}: array {k} holds {len} numbers where this network has {n}"
            )));
        }
        let v = take(4 * n)?
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
            .collect();
        out.push(v);
    }
    if at != bytes.len() {
        return Err(WeightsError::new(format!(
            "{what}: {} bytes past its end",
            bytes.len() - at
        )));
    }
    Ok(out)
}

impl Net {
    fn lens(&self) -> Vec<usize> {
        self.params().iter().map(|p| p.len()).collect()
    }

    fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::new();
        encode(&self.params().map(|p| p.as_slice()), &mut out);
        out
    }

    fn load(&mut self, bytes: &[u8], what: &str) -> Result<(), WeightsError> {
        let arrays = decode(bytes, &self.lens(), what)?;
        for (p, a) in self.params_mut().into_iter().zip(arrays) {
            *p = a;
        }
        Ok(())
    }

    /// Its layers as burn `Linear`s (for policy files).
    fn linears(&self, device: &burn::tensor::Device) -> [burn::nn::Linear; 3] {
        use burn::module::Param;
        use burn::tensor::{Tensor, TensorData};
        self.layers.clone().map(|d| {
            let mut l = burn::nn::LinearConfig::new(d.inputs, d.outputs).init(device);
            l.weight = Param::from_tensor(Tensor::from_data(
                TensorData::new(d.w, [d.inputs, d.outputs]),
                device,
            ));
            l.bias = Some(Param::from_tensor(Tensor::from_data(
                TensorData::new(d.b, [d.outputs]),
                device,
            )));
            l
        })
    }
}

impl Adam {
    fn to_bytes(&self) -> Vec<u8> {
        let mut out = self.steps.to_le_bytes().to_vec();
        let arrays: Vec<&[f32]> = self.m.iter().chain(&self.v).map(|a| a.as_slice()).collect();
        encode(&arrays, &mut out);
        out
    }

    /// Moments for `net` from `bytes` (none yet: empty moments).
    fn load(&mut self, bytes: &[u8], net: &Net, what: &str) -> Result<(), WeightsError> {
        let steps = bytes
            .get(..4)
            .ok_or_else(|| WeightsError::new(format!("{what}: no step count")))?;
        let steps = u32::from_le_bytes(steps.try_into().expect("4 bytes"));
        let lens: Vec<usize> = if steps == 0 {
            vec![0; 12]
        } else {
            let l = net.lens();
            l.iter().chain(&l).copied().collect()
        };
        let mut arrays = decode(&bytes[4..], &lens, what)?.into_iter();
        for m in self.m.iter_mut().chain(self.v.iter_mut()) {
            *m = arrays.next().expect("12 arrays");
        }
        self.steps = steps;
        Ok(())
    }
}

impl HandTd3 {
    /// The actor as a burn module (what policy files hold).
    pub fn actor_module(&self) -> common::nets::Actor {
        let dev = burn::tensor::Device::flex();
        let [l1, l2, l3] = self.actor.linears(&dev);
        common::nets::Actor { l1, l2, l3 }
    }

    /// The first critic as a burn module (sent with the graph's weights).
    pub fn critic1_module(&self) -> common::nets::Critic {
        let dev = burn::tensor::Device::flex();
        let [l1, l2, l3] = self.critic1.linears(&dev);
        common::nets::Critic { l1, l2, l3 }
    }

    /// Every network, every optimiser's moments and the noise seed as byte
    /// blobs (the update count lives in the checkpoint's header):
    /// [`HandTd3::restore`] resumes bit for bit.
    pub fn blobs(&self) -> Vec<Vec<u8>> {
        let mut b: Vec<Vec<u8>> = [
            &self.actor,
            &self.actor_target,
            &self.critic1,
            &self.critic2,
            &self.critic1_target,
            &self.critic2_target,
        ]
        .iter()
        .map(|n| n.to_bytes())
        .collect();
        for a in [&self.actor_adam, &self.critic1_adam, &self.critic2_adam] {
            b.push(a.to_bytes());
        }
        b.push(self.noise_seed.to_le_bytes().to_vec());
        b
    }

    /// Loads [`HandTd3::blobs`] into a learner of the same sizes; on an
    /// error it is unchanged.
    pub fn restore(&mut self, blobs: &[Vec<u8>], updates: u64) -> Result<(), WeightsError> {
        if blobs.len() != 10 {
            return Err(WeightsError::new(format!(
                "a TD3 checkpoint has 10 blobs, this one {} (checkpoints of burn's TD3, before the learner was written out by hand, do not load)",
                blobs.len()
            )));
        }
        let mut next = self.clone();
        let names = [
            "actor",
            "actor target",
            "critic 1",
            "critic 2",
            "critic 1 target",
            "critic 2 target",
        ];
        for ((net, bytes), name) in [
            &mut next.actor,
            &mut next.actor_target,
            &mut next.critic1,
            &mut next.critic2,
            &mut next.critic1_target,
            &mut next.critic2_target,
        ]
        .into_iter()
        .zip(blobs)
        .zip(names)
        {
            net.load(bytes, name)?;
        }
        next.actor_adam
            .load(&blobs[6], &next.actor, "the actor's Adam")?;
        next.critic1_adam
            .load(&blobs[7], &next.critic1, "critic 1's Adam")?;
        next.critic2_adam
            .load(&blobs[8], &next.critic2, "critic 2's Adam")?;
        let seed: [u8; 8] = blobs[9]
            .as_slice()
            .try_into()
            .map_err(|_| WeightsError::new("the noise seed: not 8 bytes"))?;
        next.noise_seed = u64::from_le_bytes(seed);
        next.updates = updates;
        *self = next;
        Ok(())
    }
}

/// The double DQN of [`crate::dqn::Dqn`] on plain arrays: the online
/// network picks the next action, the target values it, a Huber loss
/// weighted by the importance weights, burn's Adam, a Polyak target every
/// update.
#[derive(Debug, Clone)]
pub struct HandDqn {
    pub cfg: crate::dqn::DqnConfig,
    pub online: Net,
    pub target: Net,
    pub adam: Adam,
    pub updates: u64,
    /// Updates skipped for a loss or gradient that was not finite.
    pub skipped: u64,
    scratch: DqnScratch,
}

#[derive(Debug, Clone, Default)]
struct DqnScratch {
    next: Acts,
    target: Acts,
    q: Acts,
    d: Vec<f32>,
    bw: (Vec<f32>, Vec<f32>),
    g: Grads,
}

impl HandDqn {
    /// A learner starting where `dqn` stands (a fresh `Dqn` gives the same
    /// initial weights as `Dqn::new` with `cfg`).
    pub fn from_burn(dqn: &crate::dqn::Dqn) -> Self {
        Self {
            cfg: dqn.cfg.clone(),
            online: Net::from_plain(PlainMlp::from_qnet(&dqn.online)),
            target: Net::from_plain(PlainMlp::from_qnet(&dqn.target)),
            adam: Adam::default(),
            updates: dqn.updates,
            skipped: 0,
            scratch: DqnScratch::default(),
        }
    }

    pub fn new(cfg: crate::dqn::DqnConfig) -> Self {
        Self::from_burn(&crate::dqn::Dqn::new(cfg))
    }

    /// The greedy action index for each of `batch` observations.
    pub fn act(&self, obs: &[f32], batch: usize) -> Vec<usize> {
        let mut acts = Acts::default();
        self.online.forward(obs, batch, &mut acts);
        common::nets::argmax_rows(&acts.out, self.cfg.actions.len())
    }

    /// The loss and its gradients (into the scratch's `g`), as
    /// `(loss, |TD error| per sample)`.
    fn pass(&mut self, rows: &Rows<'_, usize>) -> (f32, Vec<f32>) {
        let Rows {
            state: obs,
            action: act,
            reward: rew,
            next: next_obs,
            discount,
            weights,
            len: batch,
        } = *rows;
        let n = self.cfg.actions.len();
        let s = &mut self.scratch;
        self.online.forward(next_obs, batch, &mut s.next);
        let pick = common::nets::argmax_rows(&s.next.out, n);
        self.target.forward(next_obs, batch, &mut s.target);
        self.online.forward(obs, batch, &mut s.q);
        resize(&mut s.d, batch * n);
        let (mut loss, mut td_abs) = (0.0f32, Vec::with_capacity(batch));
        for i in 0..batch {
            let y = rew[i] + discount[i] * s.target.out[i * n + pick[i]];
            let a = i * n + act[i].min(n - 1);
            let td = s.q.out[a] - y;
            let inner = td.abs().min(1.0);
            loss += weights[i] * (0.5 * inner * inner + (td.abs() - inner));
            td_abs.push(td.abs());
            s.d[a] = weights[i] * td.clamp(-1.0, 1.0) / batch as f32;
        }
        self.online
            .backward(obs, batch, &s.q, &mut s.d, Some(&mut s.g), &mut s.bw, None);
        (loss / batch as f32, td_abs)
    }

    /// One double-DQN step, as [`crate::dqn::Dqn::update`]; one whose loss
    /// or gradients are not finite changes nothing and counts in
    /// `skipped` (as [`HandTd3::update`]).
    pub fn update(&mut self, rows: &Rows<'_, usize>) -> (f32, Vec<f32>) {
        let out = self.pass(rows);
        if !(out.0.is_finite() && finite(&self.scratch.g)) {
            self.skipped += 1;
            return out;
        }
        self.adam
            .step(&mut self.online, &self.scratch.g, self.cfg.lr as f32);
        polyak(&mut self.target, &self.online, self.cfg.tau);
        self.updates += 1;
        out
    }

    /// The online network as a burn module (what policy files hold).
    pub fn qnet_module(&self) -> common::nets::QNet {
        let [l1, l2, l3] = self.online.linears(&burn::tensor::Device::flex());
        common::nets::QNet { l1, l2, l3 }
    }

    /// The online and target networks and the optimiser's moments: what
    /// [`HandDqn::restore`] resumes bit for bit.
    pub fn blobs(&self) -> Vec<Vec<u8>> {
        vec![
            self.online.to_bytes(),
            self.target.to_bytes(),
            self.adam.to_bytes(),
        ]
    }

    /// Loads [`HandDqn::blobs`] into a learner of the same sizes; on an
    /// error it is unchanged.
    pub fn restore(&mut self, blobs: &[Vec<u8>], updates: u64) -> Result<(), WeightsError> {
        let mut next = self.clone();
        match blobs {
            [online, target, adam] if adam.len() >= 4 && !online.is_empty() => {
                next.online.load(online, "the online network")?;
                next.target.load(target, "the target network")?;
                let net = next.online.clone();
                next.adam.load(adam, &net, "the optimiser")?;
            }
            _ => {
                return Err(WeightsError::new(format!(
                    "a DQN checkpoint has 3 blobs (the online and target networks and the optimiser's moments), this one {} (checkpoints of burn's DQN, before the learner was written out by hand, do not load)",
                    blobs.len()
                )));
            }
        }
        next.updates = updates;
        *self = next;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::Owned;
    use burn::module::Module;
    use burn::tensor::Tensor;
    use common::nets::{tensor2, to_vec};
    use rand::rngs::StdRng;
    use rand::{RngExt, SeedableRng};

    fn random(rng: &mut StdRng, n: usize) -> Vec<f32> {
        (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect()
    }

    fn batch(rng: &mut StdRng, d: usize, b: usize) -> Owned {
        Owned {
            state: random(rng, b * d),
            action: random(rng, b * 2),
            reward: random(rng, b),
            next: random(rng, b * d),
            discount: (0..b)
                .map(|i| if i % 5 == 0 { 0.0 } else { 0.97 })
                .collect(),
            weights: (0..b).map(|_| rng.random_range(0.2f32..1.0)).collect(),
        }
    }

    /// Largest |a - b| relative to the larger magnitude in `a` (and 1e-3).
    fn rel(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        let scale = a.iter().fold(1e-3f32, |m, x| m.max(x.abs()));
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
            / scale
    }

    fn grads_of(g: &burn::tensor::Gradients, l: [&burn::nn::Linear; 3]) -> Vec<Vec<f32>> {
        l.iter()
            .flat_map(|l| {
                let w = to_vec(l.weight.val().grad(g).unwrap());
                let b = to_vec(l.bias.as_ref().unwrap().val().grad(g).unwrap());
                [w, b]
            })
            .collect()
    }

    /// The hand-written gradients are burn autodiff's, for the critics'
    /// weighted TD loss and for the actor's loss through the first critic.
    #[test]
    fn the_gradients_are_burns() {
        let cfg = Td3Config::new(41, 32);
        let burn = Td3::new(cfg.clone());
        let mut fused = HandTd3::from_burn(&burn);
        let mut rng = StdRng::seed_from_u64(3);
        let (d, b) = (41, 16);
        let x = batch(&mut rng, d, b);
        let (loss, td) = fused.critic_pass(&x.rows());
        // burn: the same loss, by autodiff.
        let (dev, plain) = (&burn.device, &burn.plain);
        let noise = tensor2(&fused.smoothing_noise(b), b, 2, plain);
        let next = tensor2(&x.next, b, d, plain);
        let next_act = (burn.actor_target.forward(next.clone()) + noise).clamp(-1.0, 1.0);
        let q_next = burn
            .critic1_target
            .forward(next.clone(), next_act.clone())
            .min_pair(burn.critic2_target.forward(next, next_act));
        let y = (tensor2(&x.reward, b, 1, plain) + tensor2(&x.discount, b, 1, plain) * q_next)
            .autodiff();
        let (s, a) = (tensor2(&x.state, b, d, dev), tensor2(&x.action, b, 2, dev));
        let w = tensor2(&x.weights, b, 1, dev);
        let td1 = burn.critic1.forward(s.clone(), a.clone()) - y.clone();
        let td2 = burn.critic2.forward(s.clone(), a) - y;
        let burn_td = to_vec(td1.clone().detach().abs());
        let l: Tensor<1> = (w.clone() * td1.square()).mean() + (w * td2.square()).mean();
        let burn_loss: f32 = l.clone().into_scalar();
        let g = l.backward();
        assert!(
            (loss - burn_loss).abs() < 1e-5 * burn_loss.abs().max(1.0),
            "{loss} {burn_loss}"
        );
        assert!(rel(&burn_td, &td) < 1e-5);
        let c1 = [&burn.critic1.l1, &burn.critic1.l2, &burn.critic1.l3];
        for (want, got) in grads_of(&g, c1).iter().zip(&fused.scratch.g.0) {
            assert!(rel(want, got) < 1e-4, "critic 1: {}", rel(want, got));
        }
        let c2 = [&burn.critic2.l1, &burn.critic2.l2, &burn.critic2.l3];
        for (want, got) in grads_of(&g, c2).iter().zip(&fused.scratch.g2.0) {
            assert!(rel(want, got) < 1e-4, "critic 2: {}", rel(want, got));
        }
        // The actor's.
        let loss = fused.actor_pass(&x.state, b);
        let q = burn
            .critic1
            .forward(s.clone(), burn.actor.forward(s))
            .mean()
            .neg();
        let burn_loss: f32 = q.clone().into_scalar();
        assert!((loss - burn_loss).abs() < 1e-5 * burn_loss.abs().max(1.0));
        let g = q.backward();
        let a = [&burn.actor.l1, &burn.actor.l2, &burn.actor.l3];
        for (want, got) in grads_of(&g, a).iter().zip(&fused.scratch.g.0) {
            assert!(rel(want, got) < 1e-4, "actor: {}", rel(want, got));
        }
    }

    /// Updates step for step as burn's: after 6 (3 with the actor's and
    /// the targets'), every network agrees to float rounding, and so do
    /// the losses and the TD errors along the way.
    #[test]
    fn the_updates_are_burns() {
        let cfg = Td3Config::new(41, 32);
        let mut burn = Td3::new(cfg.clone());
        let mut fused = HandTd3::from_burn(&burn);
        let mut rng = StdRng::seed_from_u64(5);
        for _ in 0..6 {
            let x = batch(&mut rng, 41, 32);
            let a = burn.update(&x.rows());
            let f = fused.update(&x.rows());
            assert!(
                (a.0 - f.0).abs() < 1e-4 * a.0.abs().max(1.0),
                "{} {}",
                a.0,
                f.0
            );
            assert_eq!(a.1.is_some(), f.1.is_some());
            assert!(rel(&a.2, &f.2) < 1e-3, "{}", rel(&a.2, &f.2));
        }
        let nets = [
            (PlainMlp::from_actor(&burn.actor), &fused.actor),
            (
                PlainMlp::from_actor(&burn.actor_target),
                &fused.actor_target,
            ),
            (PlainMlp::from_critic(&burn.critic1), &fused.critic1),
            (PlainMlp::from_critic(&burn.critic2), &fused.critic2),
            (
                PlainMlp::from_critic(&burn.critic1_target),
                &fused.critic1_target,
            ),
            (
                PlainMlp::from_critic(&burn.critic2_target),
                &fused.critic2_target,
            ),
        ];
        for (k, (want, got)) in nets.iter().enumerate() {
            for (w, g) in want.layers.iter().zip(&got.layers) {
                assert!(rel(&w.w, &g.w) < 1e-3, "net {k}: {}", rel(&w.w, &g.w));
                assert!(rel(&w.b, &g.b) < 1e-3, "net {k}: {}", rel(&w.b, &g.b));
            }
        }
        // And they moved: the first critic is not where it started.
        let start = HandTd3::new(cfg);
        assert!(rel(&start.critic1.layers[0].w, &fused.critic1.layers[0].w) > 1e-4);
    }

    /// A checkpoint resumes bit for bit, and a damaged one is an error
    /// that names the part.
    #[test]
    fn a_checkpoint_resumes_bit_for_bit() {
        let cfg = Td3Config::new(41, 16);
        let mut a = HandTd3::new(cfg.clone());
        let mut rng = StdRng::seed_from_u64(9);
        let batches: Vec<Owned> = (0..6).map(|_| batch(&mut rng, 41, 8)).collect();
        let step = |t: &mut HandTd3, x: &Owned| t.update(&x.rows()).2;
        for x in &batches[..3] {
            step(&mut a, x);
        }
        let blobs = a.blobs();
        let mut b = HandTd3::new(Td3Config { seed: 77, ..cfg });
        b.restore(&blobs, a.updates).unwrap();
        for x in &batches[3..] {
            let (ta, tb) = (step(&mut a, x), step(&mut b, x));
            assert_eq!(
                ta.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                tb.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
            );
        }
        assert_eq!(a.actor, b.actor);
        assert_eq!(a.critic2_adam, b.critic2_adam);
        let mut cut = blobs.clone();
        cut[3].truncate(100);
        let e = b.restore(&cut, 1).unwrap_err().to_string();
        assert!(e.contains("critic 2"), "{e}");
        assert!(b.restore(&blobs[..8], 1).is_err());
        // The burn modules hold the same weights.
        let m = PlainMlp::from_actor(&a.actor_module());
        assert_eq!(m.layers, a.actor.layers);
    }

    /// The DQN's gradients are burn autodiff's, and its updates burn's.
    #[test]
    fn the_dqn_is_burns() {
        let cfg = crate::dqn::DqnConfig::new(41, 32);
        let n = cfg.actions.len();
        let mut burn = crate::dqn::Dqn::new(cfg.clone());
        let mut fused = HandDqn::from_burn(&burn);
        let mut rng = StdRng::seed_from_u64(11);
        let b = 16;
        let x = batch(&mut rng, 41, b);
        // Rewards big enough that some errors pass the Huber loss's knee.
        let rew: Vec<f32> = x.reward.iter().map(|r| 3.0 * r).collect();
        let act: Vec<usize> = (0..b).map(|i| (i * 7) % n).collect();
        let (loss, td) = fused.pass(&Rows {
            state: &x.state,
            action: &act,
            reward: &rew,
            next: &x.next,
            discount: &x.discount,
            len: b,
            weights: &x.weights,
        });
        assert!(
            td.iter().any(|t| *t > 1.0) && td.iter().any(|t| *t < 1.0),
            "{td:?}"
        );
        // burn's loss by autodiff, as `Dqn::update` builds it.
        let (dev, plain) = (&burn.device, &burn.plain);
        let next = tensor2(&x.next, b, 41, plain);
        let pick = common::nets::argmax_rows(&to_vec(burn.online.valid().forward(next.clone())), n);
        let q_next = to_vec(burn.target.forward(next));
        let y: Vec<f32> = (0..b)
            .map(|i| rew[i] + x.discount[i] * q_next[i * n + pick[i]])
            .collect();
        let mut one_hot = vec![0.0f32; b * n];
        for (i, &a) in act.iter().enumerate() {
            one_hot[i * n + a] = 1.0;
        }
        let q = (burn.online.forward(tensor2(&x.state, b, 41, dev)) * tensor2(&one_hot, b, n, dev))
            .sum_dim(1);
        let e = q - tensor2(&y, b, 1, dev);
        let a = e.abs();
        let inner = a.clone().clamp_max(1.0);
        let huber = inner.clone().square().mul_scalar(0.5) + (a - inner);
        let l: Tensor<1> = (tensor2(&x.weights, b, 1, dev) * huber).mean();
        let burn_loss: f32 = l.clone().into_scalar();
        assert!((loss - burn_loss).abs() < 1e-5 * burn_loss.abs().max(1.0));
        let g = l.backward();
        let layers = [&burn.online.l1, &burn.online.l2, &burn.online.l3];
        for (want, got) in grads_of(&g, layers).iter().zip(&fused.scratch.g.0) {
            assert!(rel(want, got) < 1e-4, "{}", rel(want, got));
        }
        // Six updates on both agree.
        for _ in 0..6 {
            let x = batch(&mut rng, 41, 32);
            let act: Vec<usize> = (0..32).map(|_| rng.random_range(0..n)).collect();
            let a = burn.update(&x.rows().with_actions(&act));
            let f = fused.update(&x.rows().with_actions(&act));
            assert!(
                (a.0 - f.0).abs() < 1e-4 * a.0.abs().max(1.0),
                "{} {}",
                a.0,
                f.0
            );
            assert!(rel(&a.1, &f.1) < 1e-3);
        }
        for (want, got) in [
            (PlainMlp::from_qnet(&burn.online), &fused.online),
            (PlainMlp::from_qnet(&burn.target), &fused.target),
        ] {
            for (w, g) in want.layers.iter().zip(&got.layers) {
                assert!(rel(&w.w, &g.w) < 1e-3 && rel(&w.b, &g.b) < 1e-3);
            }
        }
        // A checkpoint resumes bit for bit.
        let mut back = HandDqn::new(crate::dqn::DqnConfig { seed: 9, ..cfg });
        back.restore(&fused.blobs(), fused.updates).unwrap();
        let x = batch(&mut rng, 41, 8);
        let act = vec![3; 8];
        let (ta, tb) = (
            fused.update(&x.rows().with_actions(&act)),
            back.update(&x.rows().with_actions(&act)),
        );
        assert_eq!(ta.0.to_bits(), tb.0.to_bits());
        assert_eq!(fused.online, back.online);
        assert!(back.restore(&fused.blobs()[..2], 1).is_err());
    }

    /// A batch that overflows the loss (a reward of 3e38, an observation
    /// of NaN) moves nothing in either learner and is counted; the next
    /// sound batch trains as if it had never come.
    #[test]
    fn a_non_finite_update_is_skipped_and_counted() {
        let mut rng = StdRng::seed_from_u64(11);
        let (d, b) = (41, 16);
        let mut td3 = HandTd3::new(Td3Config::new(d, 32));
        let mut clean = td3.clone();
        let good = batch(&mut rng, d, b);
        for poison in [3.0e38f32, f32::NAN, f32::INFINITY] {
            let mut bad = batch(&mut rng, d, b);
            bad.reward[3] = poison;
            bad.state[5] = if poison.is_nan() { poison } else { 1.0 };
            let before = td3.blobs();
            let (loss, actor, _) = td3.update(&bad.rows());
            assert!(!loss.is_finite() && actor.is_none(), "{poison}: {loss}");
            assert_eq!(td3.blobs(), before, "{poison}: something moved");
        }
        assert_eq!((td3.skipped, td3.updates), (3, 0));
        let step = |t: &mut HandTd3, x: &Owned| t.update(&x.rows());
        for _ in 0..2 {
            let (a, c) = (step(&mut td3, &good), step(&mut clean, &good));
            assert!(a.0.is_finite() && a.0 == c.0);
        }
        assert_eq!(td3.blobs(), clean.blobs());
        assert_eq!(td3.updates, 2);

        let mut dqn = HandDqn::new(crate::dqn::DqnConfig::new(d, 32));
        let act: Vec<usize> = (0..b).map(|i| i % 5).collect();
        let mut bad = batch(&mut rng, d, b);
        // A huge reward alone does not overflow the Huber loss. A NaN in
        // an observation does not reach it either (ReLU's max drops it),
        // but it makes the first layer's gradient NaN: the gradients are
        // checked, not the loss alone.
        bad.state[7] = f32::NAN;
        let before = dqn.blobs();
        dqn.update(&bad.rows().with_actions(&act));
        assert_eq!(dqn.blobs(), before);
        assert_eq!((dqn.skipped, dqn.updates), (1, 0));
        let (loss, _) = dqn.update(&good.rows().with_actions(&act));
        assert!(loss.is_finite() && dqn.updates == 1 && dqn.skipped == 1);
    }
}
