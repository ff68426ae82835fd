//! The policy networks (burn, CPU backend `Device::flex()`), shared by the
//! learner that trains them and the planners that run them, and their
//! byte encoding.
//!
//! - [`Actor`]: encoded observation to an action in `[-1, 1]^2` (tanh).
//! - [`Critic`]: (observation, action) to a Q value.
//! - [`QNet`]: observation to a Q value per discrete action (the DQN).
//! - [`module_to_bytes`] / [`module_from_bytes`]: weights as one burnpack
//!   blob (parameter paths, ids and data), loaded back bit for bit.

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Bytes, Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use crate::encoding::{ActionGrid, EncodingConfig};

/// Why network weights could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    /// The file's container (see [`crate::container`]): not a policy
    /// file, another format version, cut short.
    #[error(transparent)]
    Container(#[from] crate::container::ContainerError),
    /// What the weights hold does not fit (sizes, sections, burn's
    /// records: burn's message is kept).
    #[error("network weights: {0}")]
    Invalid(String),
}

impl WeightsError {
    pub fn new(message: impl Into<String>) -> Self {
        Self::Invalid(message.into())
    }
}

/// Actions are (v, w) in window coordinates.
pub const ACT_DIM: usize = 2;

/// `&[f32]` (row-major) -> `Tensor<2>` of shape `[rows, cols]` on `device`.
pub fn tensor2(data: &[f32], rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    assert_eq!(data.len(), rows * cols, "tensor data length");
    Tensor::from_data(TensorData::new(data.to_vec(), [rows, cols]), device)
}

/// Any float tensor -> `Vec<f32>` (row-major). Works for autodiff and plain tensors.
pub fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().expect("f32 tensor")
}

/// burn-flex's RNG is one process-global `Mutex<Option<Rng>>`, and `LinearConfig::init` creates
/// *lazy* params that draw from it on first use. For reproducible init (e.g. under parallel
/// `cargo test`), seed + create + force-initialise under one lock (`valid()` materialises params).
static INIT_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

pub fn seeded_init<T>(device: &Device, seed: Option<u64>, build: impl FnOnce() -> T) -> T {
    let _guard = INIT_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(seed) = seed {
        device.seed(seed);
    }
    build()
}

/// Force lazy parameters to initialise now (shares the lazy cell with `m`, so `m` sees it).
pub fn materialize<M: Module>(m: M) -> M {
    let _ = m.valid();
    m
}

#[derive(Module, Debug)]
pub struct Actor {
    pub l1: Linear,
    pub l2: Linear,
    pub l3: Linear,
}

impl Actor {
    pub fn new(obs_dim: usize, hidden: usize, device: &Device) -> Self {
        Self {
            l1: LinearConfig::new(obs_dim, hidden).init(device),
            l2: LinearConfig::new(hidden, hidden).init(device),
            l3: LinearConfig::new(hidden, ACT_DIM).init(device),
        }
    }

    /// `[B, obs_dim] -> [B, 2]` in `[-1, 1]`.
    pub fn forward(&self, obs: Tensor<2>) -> Tensor<2> {
        let x = relu(self.l1.forward(obs));
        let x = relu(self.l2.forward(x));
        self.l3.forward(x).tanh()
    }
}

#[derive(Module, Debug)]
pub struct Critic {
    pub l1: Linear,
    pub l2: Linear,
    pub l3: Linear,
}

impl Critic {
    pub fn new(obs_dim: usize, hidden: usize, device: &Device) -> Self {
        Self {
            l1: LinearConfig::new(obs_dim + ACT_DIM, hidden).init(device),
            l2: LinearConfig::new(hidden, hidden).init(device),
            l3: LinearConfig::new(hidden, 1).init(device),
        }
    }

    /// `([B, obs_dim], [B, 2]) -> [B, 1]`.
    pub fn forward(&self, obs: Tensor<2>, act: Tensor<2>) -> Tensor<2> {
        let x = Tensor::cat(vec![obs, act], 1);
        let x = relu(self.l1.forward(x));
        let x = relu(self.l2.forward(x));
        self.l3.forward(x)
    }
}

/// `dst (m x n, row-major) = lhs (m x k) . rhs (k x n)`, plus `dst` when
/// `add`, each operand given as (floats, row stride, column stride), so a
/// transposed operand is a swap of strides: one single-threaded `gemm`
/// call, the kernel burn-flex calls for its matrix products.
pub fn matmul(
    m: usize,
    n: usize,
    k: usize,
    dst: &mut [f32],
    (lhs, lhs_rs, lhs_cs): (&[f32], usize, usize),
    (rhs, rhs_rs, rhs_cs): (&[f32], usize, usize),
    add: bool,
) {
    assert!(dst.len() >= m * n, "product's destination");
    assert!(m == 0 || k == 0 || lhs.len() > (m - 1) * lhs_rs + (k - 1) * lhs_cs);
    assert!(n == 0 || k == 0 || rhs.len() > (k - 1) * rhs_rs + (n - 1) * rhs_cs);
    // SAFETY: the asserts keep every element the strides reach inside its
    // slice; dst is m x n row-major.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            add,
            lhs.as_ptr(),
            lhs_cs as isize,
            lhs_rs as isize,
            rhs.as_ptr(),
            rhs_cs as isize,
            rhs_rs as isize,
            if add { 1.0 } else { 0.0 },
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// The rows of `a` (`da` wide) and of `b` (`db` wide) side by side into
/// `out`: a critic's input from observations and actions, say.
pub fn join_rows(a: &[f32], da: usize, b: &[f32], db: usize, out: &mut Vec<f32>) {
    out.clear();
    for (ra, rb) in a.chunks_exact(da).zip(b.chunks_exact(db)) {
        out.extend_from_slice(ra);
        out.extend_from_slice(rb);
    }
}

/// One fully connected layer in plain arrays, in burn's `Linear` layout:
/// `y = x W + b`, `W` row-major `[inputs][outputs]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Dense {
    pub inputs: usize,
    pub outputs: usize,
    pub w: Vec<f32>,
    pub b: Vec<f32>,
}

impl Dense {
    pub fn from_linear(l: &Linear) -> Self {
        let [inputs, outputs] = l.weight.val().dims();
        Self {
            inputs,
            outputs,
            w: to_vec(l.weight.val()),
            b: l.bias
                .as_ref()
                .map_or_else(|| vec![0.0; outputs], |b| to_vec(b.val())),
        }
    }

    /// `out = x W + b` for the `rows` rows of `x` (row-major), then ReLU
    /// where `relu`. The product is the `gemm` call burn-flex makes for a
    /// `Linear` (same shapes, strides and single thread), and the bias and
    /// ReLU are elementwise, so the result is burn's bit for bit.
    pub fn forward(&self, x: &[f32], rows: usize, out: &mut Vec<f32>, relu: bool) {
        assert_eq!(x.len(), rows * self.inputs, "layer input length");
        let (m, n, k) = (rows, self.outputs, self.inputs);
        out.clear();
        out.resize(m * n, 0.0);
        matmul(m, n, k, out, (x, k, 1), (&self.w, n, 1), false);
        for row in out.chunks_exact_mut(n) {
            for (o, b) in row.iter_mut().zip(&self.b) {
                *o += b;
                if relu {
                    *o = o.max(0.0);
                }
            }
        }
    }
}

/// A three-layer network (ReLU between the layers, tanh on the output for
/// the TD3 actor) copied out of burn into plain arrays, for the actors' and
/// planners' small batches: at batch 1 burn's per-operation overhead
/// (tensor allocation, dispatch) is most of the cost of a 41-128-128-2
/// network, and the fusion's rollout asks the policy 20 times per planning
/// cycle. It gives burn's outputs exactly (a test compares them).
#[derive(Debug, Clone, PartialEq)]
pub struct PlainMlp {
    pub layers: [Dense; 3],
    /// tanh on the output (the TD3 actor).
    pub tanh: bool,
}

impl PlainMlp {
    pub fn from_actor(a: &Actor) -> Self {
        Self::new([&a.l1, &a.l2, &a.l3], true)
    }

    pub fn from_critic(c: &Critic) -> Self {
        Self::new([&c.l1, &c.l2, &c.l3], false)
    }

    pub fn from_qnet(q: &QNet) -> Self {
        Self::new([&q.l1, &q.l2, &q.l3], false)
    }

    pub fn from_predictor(p: &PredictorNet) -> Self {
        Self::new([&p.l1, &p.l2, &p.l3], false)
    }

    fn new(l: [&Linear; 3], tanh: bool) -> Self {
        Self {
            layers: l.map(Dense::from_linear),
            tanh,
        }
    }

    pub fn inputs(&self) -> usize {
        self.layers[0].inputs
    }

    pub fn outputs(&self) -> usize {
        self.layers[2].outputs
    }

    /// The outputs for the `rows` rows of `x` (row-major, [`Self::inputs`]
    /// numbers each) into `out`, [`Self::outputs`] numbers per row.
    pub fn forward(&self, x: &[f32], rows: usize, out: &mut Vec<f32>) {
        let (mut h1, mut h2) = (Vec::new(), Vec::new());
        self.layers[0].forward(x, rows, &mut h1, true);
        self.layers[1].forward(&h1, rows, &mut h2, true);
        self.layers[2].forward(&h2, rows, out, false);
        if self.tanh {
            out.iter_mut().for_each(|o| *o = o.tanh());
        }
    }
}

/// The DQN's network: observation to one Q value per discrete action.
#[derive(Module, Debug)]
pub struct QNet {
    pub l1: Linear,
    pub l2: Linear,
    pub l3: Linear,
}

impl QNet {
    pub fn new(obs_dim: usize, hidden: usize, actions: usize, device: &Device) -> Self {
        Self {
            l1: LinearConfig::new(obs_dim, hidden).init(device),
            l2: LinearConfig::new(hidden, hidden).init(device),
            l3: LinearConfig::new(hidden, actions).init(device),
        }
    }

    /// `[B, obs_dim] -> [B, actions]`.
    pub fn forward(&self, obs: Tensor<2>) -> Tensor<2> {
        let x = relu(self.l1.forward(obs));
        let x = relu(self.l2.forward(x));
        self.l3.forward(x)
    }
}

/// The index of the largest of each row of `q` (`[rows, n]`).
pub fn argmax_rows(q: &[f32], n: usize) -> Vec<usize> {
    q.chunks(n.max(1))
        .map(|row| {
            row.iter()
                .enumerate()
                .fold((0, f32::NEG_INFINITY), |(bi, bv), (i, &v)| {
                    if v > bv { (i, v) } else { (bi, bv) }
                })
                .0
        })
        .collect()
}

/// Module -> burnpack byte blob (parameter paths, ids and data).
pub fn module_to_bytes<M: Module>(m: &M) -> Result<Vec<u8>, WeightsError> {
    let bytes: Bytes = m
        .clone()
        .into_record()
        .into_bytes()
        .map_err(|e| WeightsError::Invalid(format!("encoding: {e}")))?;
    Ok(bytes.to_vec())
}

/// Byte blob -> parameters loaded into `fresh` (which fixes the device and
/// autodiff context). The recorded parameter ids are restored, so optimiser
/// state keyed by id stays valid. A blob of another network is an error.
pub fn module_from_bytes<M: Module>(fresh: M, bytes: &[u8]) -> Result<M, WeightsError> {
    let record = burn::store::ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes.to_vec()))
        .map_err(|e| WeightsError::Invalid(format!("decoding: {e}")))?;
    fresh
        .try_load_record(record)
        .map_err(|e| WeightsError::Invalid(format!("loading: {e}")))
}

/// Which network a policy file holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PolicyKind {
    /// A TD3 actor: an action in window coordinates.
    Td3,
    /// A DQN: a Q value per point of an action grid.
    Dqn,
}

impl PolicyKind {
    /// Its name, as policy files and the command line spell it.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Td3 => "td3",
            Self::Dqn => "dqn",
        }
    }
}

/// What a planner needs to run a trained network: its kind and shape,
/// the encoding it was trained on, and where it came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyHeader {
    pub kind: PolicyKind,
    pub obs_dim: usize,
    pub hidden: usize,
    /// The DQN's action set.
    pub actions: Option<ActionGrid>,
    pub encoding: EncodingConfig,
    /// How it was trained (scenario, episodes, updates), for people.
    pub provenance: String,
}

/// A trained network ready to run.
#[derive(Debug, Clone)]
pub enum PolicyNet {
    Td3(Actor),
    Dqn(QNet, ActionGrid),
}

/// A policy file's bytes: the header and the network's burnpack blob.
pub fn policy_to_bytes(header: &PolicyHeader, weights: &[u8]) -> Result<Vec<u8>, WeightsError> {
    policy_with_critic_to_bytes(header, weights, None)
}

/// A policy's bytes with, for TD3, a critic beside the actor (section
/// `critic`): what the process graph sends its actors, so that they can
/// compute their transitions' priorities.
pub fn policy_with_critic_to_bytes(
    header: &PolicyHeader,
    weights: &[u8],
    critic: Option<&[u8]>,
) -> Result<Vec<u8>, WeightsError> {
    let mut sections = vec![("weights", weights)];
    sections.extend(critic.map(|c| ("critic", c)));
    crate::container::write("policy", header, &sections).map_err(WeightsError::from)
}

/// A policy's bytes with its header's provenance replaced by what
/// `provenance` makes of the old one (the networks' sections as they were).
pub fn with_provenance(
    bytes: &[u8],
    provenance: impl FnOnce(&str) -> String,
) -> Result<Vec<u8>, WeightsError> {
    let (mut header, sections): (PolicyHeader, _) =
        crate::container::read("policy", bytes).map_err(WeightsError::from)?;
    header.provenance = provenance(&header.provenance);
    let sections: Vec<(&str, &[u8])> = sections
        .iter()
        .map(|(n, b)| (n.as_str(), b.as_slice()))
        .collect();
    crate::container::write("policy", &header, &sections).map_err(WeightsError::from)
}

/// Reads a policy file's bytes into its header and a network on the plain
/// CPU device.
pub fn policy_from_bytes(bytes: &[u8]) -> Result<(PolicyHeader, PolicyNet), WeightsError> {
    policy_with_critic_from_bytes(bytes).map(|(h, n, _)| (h, n))
}

/// [`policy_from_bytes`], and the critic a TD3 policy may carry.
pub fn policy_with_critic_from_bytes(
    bytes: &[u8],
) -> Result<(PolicyHeader, PolicyNet, Option<Critic>), WeightsError> {
    let (header, sections): (PolicyHeader, _) =
        crate::container::read("policy", bytes).map_err(WeightsError::from)?;
    let names: Vec<&str> = sections.iter().map(|(n, _)| n.as_str()).collect();
    let (blob, critic) = match (names.as_slice(), header.kind) {
        (["weights"], _) => (&sections[0].1, None),
        (["weights", "critic"], PolicyKind::Td3) => (&sections[0].1, Some(&sections[1].1)),
        _ => {
            return Err(WeightsError::Invalid(format!(
                "sections {names:?}: a policy has `weights`, and a TD3 one may add `critic`"
            )));
        }
    };
    // Sizes from the header are checked before any is used.
    if let Err(e) = header.encoding.check() {
        return Err(WeightsError::Invalid(format!(
            "{} = {}: {}",
            e.field, e.value, e.reason
        )));
    }
    if header.obs_dim != header.encoding.dims() {
        return Err(WeightsError::Invalid(format!(
            "obs_dim {} does not match the encoding's {} values",
            header.obs_dim,
            header.encoding.dims()
        )));
    }
    if !(1..=4096).contains(&header.hidden) {
        return Err(WeightsError::Invalid(format!(
            "hidden = {} must lie in 1..=4096",
            header.hidden
        )));
    }
    let dev = Device::flex();
    let net = match (header.kind, header.actions) {
        (PolicyKind::Td3, _) => PolicyNet::Td3(module_from_bytes(
            seeded_init(&dev, None, || {
                materialize(Actor::new(header.obs_dim, header.hidden, &dev))
            }),
            blob,
        )?),
        (PolicyKind::Dqn, Some(grid)) if (1..=1024).contains(&grid.len()) => PolicyNet::Dqn(
            module_from_bytes(
                seeded_init(&dev, None, || {
                    materialize(QNet::new(header.obs_dim, header.hidden, grid.len(), &dev))
                }),
                blob,
            )?,
            grid,
        ),
        (PolicyKind::Dqn, grid) => {
            return Err(WeightsError::Invalid(format!(
                "a DQN policy needs `actions` with 1..=1024 points, it has {grid:?}"
            )));
        }
    };
    let critic = match critic {
        Some(blob) => Some(module_from_bytes(
            seeded_init(&dev, None, || {
                materialize(Critic::new(header.obs_dim, header.hidden, &dev))
            }),
            blob,
        )?),
        None => None,
    };
    Ok((header, net, critic))
}

/// The learned pedestrian predictor's network: a walker's features to
/// [`PredictorHeader::modes`] futures (offsets at each of its points, in
/// the walker's frame) and a logit per future.
#[derive(Module, Debug)]
pub struct PredictorNet {
    pub l1: Linear,
    pub l2: Linear,
    pub l3: Linear,
}

impl PredictorNet {
    pub fn new(inputs: usize, hidden: usize, outputs: usize, device: &Device) -> Self {
        Self {
            l1: LinearConfig::new(inputs, hidden).init(device),
            l2: LinearConfig::new(hidden, hidden).init(device),
            l3: LinearConfig::new(hidden, outputs).init(device),
        }
    }

    /// `[B, inputs] -> [B, outputs]`.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let x = relu(self.l1.forward(x));
        let x = relu(self.l2.forward(x));
        self.l3.forward(x)
    }
}

/// What a predictor file says of its network: the shape of its features
/// and outputs, and where it came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PredictorHeader {
    /// Feature values per walker.
    pub inputs: usize,
    pub hidden: usize,
    /// Possible futures per walker.
    pub modes: usize,
    /// Points per future, `point_s` apart from `point_s` on.
    pub points: usize,
    pub point_s: f32,
    /// The features' own layout version (`planner_proc::predict`).
    pub features: u32,
    /// How it was trained (seeds, samples, epochs), for people.
    pub provenance: String,
}

impl PredictorHeader {
    /// Output values per walker: each future's offsets, then a logit each.
    pub fn outputs(&self) -> usize {
        self.modes * (2 * self.points + 1)
    }

    /// Checks the sizes before any is used.
    pub fn check(&self) -> Result<(), WeightsError> {
        let bad = |what: String| Err(WeightsError::Invalid(what));
        if !(1..=1024).contains(&self.inputs) {
            return bad(format!("inputs = {} must lie in 1..=1024", self.inputs));
        }
        if !(1..=4096).contains(&self.hidden) {
            return bad(format!("hidden = {} must lie in 1..=4096", self.hidden));
        }
        if !(1..=16).contains(&self.modes) {
            return bad(format!("modes = {} must lie in 1..=16", self.modes));
        }
        if !(1..=100).contains(&self.points) {
            return bad(format!("points = {} must lie in 1..=100", self.points));
        }
        if !(self.point_s.is_finite() && self.point_s > 0.0 && self.point_s <= 2.0) {
            return bad(format!("point_s = {} must lie in (0, 2]", self.point_s));
        }
        Ok(())
    }
}

/// A predictor file's bytes: the header and the network's burnpack blob.
pub fn predictor_to_bytes(
    header: &PredictorHeader,
    net: &PredictorNet,
) -> Result<Vec<u8>, WeightsError> {
    let weights = module_to_bytes(net)?;
    crate::container::write("predictor", header, &[("weights", &weights)])
        .map_err(WeightsError::from)
}

/// Reads a predictor file's bytes into its header and network (plain CPU
/// device), refusing sizes out of bounds and a network of another shape.
pub fn predictor_from_bytes(bytes: &[u8]) -> Result<(PredictorHeader, PredictorNet), WeightsError> {
    let (header, sections): (PredictorHeader, _) =
        crate::container::read("predictor", bytes).map_err(WeightsError::from)?;
    header.check()?;
    let names: Vec<&str> = sections.iter().map(|(n, _)| n.as_str()).collect();
    if names != ["weights"] {
        return Err(WeightsError::Invalid(format!(
            "sections {names:?}: a predictor has `weights` alone"
        )));
    }
    // The weights hold every parameter as an f32 at least: a section too
    // short for the header's shape is refused before any network of that
    // shape is built.
    let (i, h, o) = (header.inputs, header.hidden, header.outputs());
    let params = i * h + h + h * h + h + h * o + o;
    if sections[0].1.len() < 4 * params {
        return Err(WeightsError::Invalid(format!(
            "the weights section holds {} bytes, too few for the {params} parameters \
             of inputs = {i}, hidden = {h} and {o} outputs",
            sections[0].1.len()
        )));
    }
    let dev = Device::flex();
    let net: PredictorNet = module_from_bytes(
        seeded_init(&dev, None, || materialize(PredictorNet::new(i, h, o, &dev))),
        &sections[0].1,
    )?;
    for (name, layer) in [("l1", &net.l1), ("l2", &net.l2), ("l3", &net.l3)] {
        let mut values = to_vec(layer.weight.val());
        if let Some(b) = &layer.bias {
            values.extend(to_vec(b.val()));
        }
        if values.iter().any(|x| !x.is_finite()) {
            return Err(WeightsError::Invalid(format!(
                "layer {name} holds a weight that is not finite"
            )));
        }
    }
    Ok((header, net))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    #[test]
    fn weights_bytes_round_trip_bit_for_bit() {
        let dev = Device::flex().autodiff();
        let (actor, fresh) = seeded_init(&dev, Some(3), || {
            (
                materialize(Actor::new(6, 32, &dev)),
                materialize(Actor::new(6, 32, &dev)),
            )
        });
        let bytes = module_to_bytes(&actor).unwrap();
        let x = tensor2(
            &(0..18).map(|i| i as f32 * 0.1 - 0.9).collect::<Vec<_>>(),
            3,
            6,
            &dev,
        );
        assert_ne!(
            bits(&to_vec(fresh.forward(x.clone()))),
            bits(&to_vec(actor.forward(x.clone())))
        );
        let loaded = module_from_bytes(fresh, &bytes).unwrap();
        assert_eq!(
            bits(&to_vec(loaded.forward(x.clone()))),
            bits(&to_vec(actor.forward(x)))
        );
    }

    #[test]
    fn a_blob_of_another_network_is_an_error() {
        let dev = Device::flex();
        let (small, big) = seeded_init(&dev, None, || {
            (
                materialize(Actor::new(6, 8, &dev)),
                materialize(Actor::new(6, 16, &dev)),
            )
        });
        let bytes = module_to_bytes(&small).unwrap();
        assert!(module_from_bytes(big, &bytes).is_err());
        assert!(module_from_bytes(small, b"not a network").is_err());
    }

    #[test]
    fn a_policy_file_round_trips_and_checks_its_header() {
        let dev = Device::flex();
        let enc = EncodingConfig::default();
        let q = seeded_init(&dev, Some(2), || {
            materialize(QNet::new(enc.dims(), 8, 35, &dev))
        });
        let header = PolicyHeader {
            kind: PolicyKind::Dqn,
            obs_dim: enc.dims(),
            hidden: 8,
            actions: Some(ActionGrid::default()),
            encoding: enc.clone(),
            provenance: "a test".into(),
        };
        let bytes = policy_to_bytes(&header, &module_to_bytes(&q).unwrap()).unwrap();
        let (h, net) = policy_from_bytes(&bytes).unwrap();
        assert_eq!(h, header);
        let x = tensor2(&vec![0.5; enc.dims()], 1, enc.dims(), &dev);
        let PolicyNet::Dqn(loaded, grid) = net else {
            panic!("a DQN")
        };
        assert_eq!(grid.len(), 35);
        assert_eq!(
            bits(&to_vec(loaded.forward(x.clone()))),
            bits(&to_vec(q.forward(x)))
        );
        // The same blob declared as a TD3 actor does not load.
        let wrong = PolicyHeader {
            kind: PolicyKind::Td3,
            ..header.clone()
        };
        let bytes = policy_to_bytes(&wrong, &module_to_bytes(&q).unwrap()).unwrap();
        assert!(policy_from_bytes(&bytes).is_err());
        let no_grid = PolicyHeader {
            actions: None,
            ..header
        };
        let bytes = policy_to_bytes(&no_grid, &module_to_bytes(&q).unwrap()).unwrap();
        let e = policy_from_bytes(&bytes).unwrap_err().to_string();
        assert!(e.contains("actions"), "{e}");
    }

    /// A header that would size a network from an encoding out of range
    /// is refused, naming the field, before anything is allocated (the
    /// sizes agree with `obs_dim`, so only the range check can catch it).
    #[test]
    fn a_policy_header_out_of_range_is_refused_before_allocation() {
        let ok = EncodingConfig::default();
        let cases = [
            EncodingConfig {
                pedestrians: 1 << 40,
                ..ok.clone()
            },
            EncodingConfig {
                sectors: 50_000_000,
                ..ok.clone()
            },
            EncodingConfig {
                scan_range: f32::NAN,
                ..ok.clone()
            },
        ];
        for (enc, field) in cases
            .into_iter()
            .zip(["pedestrians", "sectors", "scan_range"])
        {
            let header = PolicyHeader {
                kind: PolicyKind::Td3,
                obs_dim: enc.dims(),
                hidden: 8,
                actions: None,
                encoding: enc,
                provenance: "an attack".into(),
            };
            let bytes = policy_to_bytes(&header, b"no network").unwrap();
            let e = policy_from_bytes(&bytes).unwrap_err().to_string();
            assert!(e.contains(&format!("encoding.{field}")), "{e}");
        }
    }

    #[test]
    fn a_td3_policy_may_carry_its_critic_and_only_a_td3_one() {
        let dev = Device::flex();
        let enc = EncodingConfig::default();
        let d = enc.dims();
        let actor = seeded_init(&dev, Some(4), || materialize(Actor::new(d, 8, &dev)));
        let critic = seeded_init(&dev, Some(5), || materialize(Critic::new(d, 8, &dev)));
        let header = PolicyHeader {
            kind: PolicyKind::Td3,
            obs_dim: d,
            hidden: 8,
            actions: None,
            encoding: enc.clone(),
            provenance: "a test".into(),
        };
        let (a, c) = (
            module_to_bytes(&actor).unwrap(),
            module_to_bytes(&critic).unwrap(),
        );
        let bytes = policy_with_critic_to_bytes(&header, &a, Some(&c)).unwrap();
        let (_, _, loaded) = policy_with_critic_from_bytes(&bytes).unwrap();
        let (s, act) = (
            tensor2(&vec![0.3; d], 1, d, &dev),
            tensor2(&[0.1, -0.2], 1, 2, &dev),
        );
        assert_eq!(
            bits(&to_vec(loaded.unwrap().forward(s.clone(), act.clone()))),
            bits(&to_vec(critic.forward(s, act)))
        );
        // A planner reading the file ignores the critic.
        assert!(policy_from_bytes(&bytes).is_ok());
        let (_, _, none) =
            policy_with_critic_from_bytes(&policy_to_bytes(&header, &a).unwrap()).unwrap();
        assert!(none.is_none());
        // A DQN has no critic; a section of another name is refused.
        let q = seeded_init(&dev, Some(6), || materialize(QNet::new(d, 8, 35, &dev)));
        let dqn = PolicyHeader {
            kind: PolicyKind::Dqn,
            actions: Some(ActionGrid::default()),
            ..header.clone()
        };
        let bytes =
            policy_with_critic_to_bytes(&dqn, &module_to_bytes(&q).unwrap(), Some(&c)).unwrap();
        let e = policy_from_bytes(&bytes).unwrap_err().to_string();
        assert!(e.contains("critic"), "{e}");
        let odd =
            crate::container::write("policy", &header, &[("weights", &a), ("extra", &c)]).unwrap();
        assert!(policy_from_bytes(&odd).is_err());
    }

    #[test]
    fn actions_are_bounded() {
        let dev = Device::flex();
        let actor = seeded_init(&dev, Some(1), || materialize(Actor::new(4, 16, &dev)));
        let x = tensor2(&[100.0, -50.0, 3.0, 9.0, 0.0, 0.0, 0.0, 0.0], 2, 4, &dev);
        let a = to_vec(actor.forward(x));
        assert_eq!(a.len(), 4);
        assert!(a.iter().all(|v| v.abs() <= 1.0));
    }

    #[test]
    fn a_predictor_file_round_trips_and_refuses_bad_sizes() {
        let dev = Device::flex();
        let header = PredictorHeader {
            inputs: 5,
            hidden: 8,
            modes: 3,
            points: 4,
            point_s: 0.5,
            features: 1,
            provenance: "test".into(),
        };
        let net = seeded_init(&dev, Some(1), || {
            materialize(PredictorNet::new(5, 8, header.outputs(), &dev))
        });
        let bytes = predictor_to_bytes(&header, &net).unwrap();
        let (back, loaded) = predictor_from_bytes(&bytes).unwrap();
        assert_eq!(back, header);
        let x = tensor2(&[0.1, -0.2, 0.3, 0.4, -0.5], 1, 5, &dev);
        assert_eq!(
            bits(&to_vec(loaded.forward(x.clone()))),
            bits(&to_vec(net.forward(x)))
        );
        // A header whose sizes are out of bounds is refused with the
        // field named; one that does not fit the weights, by burn.
        let patched = |from: &str, to: &str| {
            let text = String::from_utf8_lossy(&bytes).into_owned();
            let at = text.find(from).unwrap();
            let mut bad = bytes.clone();
            bad[at..at + from.len()].copy_from_slice(to.as_bytes());
            predictor_from_bytes(&bad).unwrap_err().to_string()
        };
        assert!(patched("modes = 3", "modes = 0").contains("modes = 0"));
        assert!(patched("points = 4", "points = 0").contains("points = 0"));
        let short = patched("hidden = 8", "hidden = 9");
        assert!(
            short.contains("loading") || short.contains("too few"),
            "{short}"
        );
        // A header that claims a large network is refused by the size of
        // its weights before one is built.
        let big = patched("hidden = 8", "hidden=999");
        assert!(big.contains("too few"), "{big}");
        assert!(predictor_from_bytes(b"td3-dwa policy 1\n").is_err());
        // A weight that is not finite is refused, the layer named.
        let w = to_vec(net.l2.weight.val())[3].to_le_bytes();
        let at = bytes.windows(4).position(|b| b == w).unwrap();
        let mut nan = bytes.clone();
        nan[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
        let err = predictor_from_bytes(&nan).unwrap_err().to_string();
        assert!(err.contains("not finite"), "{err}");
    }
}
