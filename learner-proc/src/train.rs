//! What the learner trains and how: the algorithm, the training
//! settings, the agent (TD3 or DQN) and one update on a prioritized batch.
//! The learner process and the one-process trainer (`launch::trainer`)
//! both learn through [`learn`].

use common::config::RewardConfig;
use common::encoding::{ActionGrid, EncodingConfig};
pub use common::graph::Transition;
use common::mixture::MixtureEntry;
use common::nets::{
    PolicyHeader, PolicyKind, WeightsError, module_to_bytes, policy_with_critic_to_bytes,
};
use common::planner_config::PathConfig;
use common::{check, field};
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};

use crate::dqn::DqnConfig;
use crate::handwritten::{HandDqn, HandTd3};
use crate::replay::{Gathered, TransitionReplay, beta_at};
use crate::td3::Td3Config;

/// Which learner trains the policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Algorithm {
    /// TD3: continuous actions in the window (for TD3-DWA and pure TD3).
    #[default]
    Td3,
    /// Double DQN over the window's sample grid (for DQN-DWA).
    Dqn,
}

impl Algorithm {
    pub fn as_str(self) -> &'static str {
        match self {
            Algorithm::Td3 => "td3",
            Algorithm::Dqn => "dqn",
        }
    }
}

/// What a training episode executes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Execute {
    /// The policy's action, with its exploration: the paper's training.
    #[default]
    Policy,
    /// The fused planner's command (TD3-DWA for TD3, DQN-DWA for the
    /// DQN), with the same exploration, stored in window coordinates as
    /// the action. Both learners are off-policy, so this is valid data;
    /// it shows them the states the fused planner will meet. The fusion's
    /// copy of the policy is refreshed at the start of every episode.
    Fusion,
    /// The search planner on the policy (`td3-search`; TD3 only), in the
    /// same way: its command is executed and stored as the action, so
    /// the policy and its critic learn on the states the search meets.
    Search,
}

/// Training settings; defaults are the paper's protocol where it has one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// TD3 or DQN. Default TD3.
    pub algorithm: Algorithm,
    /// Episodes to run. Default 3300.
    pub episodes: u64,
    /// Exploration: epsilon starts here... Default 1.0.
    pub epsilon_start: f32,
    /// ...is multiplied by this after every episode... Default 0.992.
    pub epsilon_decay: f32,
    /// ...and never drops below this. Default 0.05.
    pub epsilon_min: f32,
    /// Standard deviation of the Gaussian noise on the actor's actions
    /// (in window coordinates, [-1, 1]). Default 0.1.
    pub action_noise: f32,
    /// Transitions stored before updates start. Default 2000.
    pub warmup: usize,
    /// Batch size. Default 128.
    ///
    /// The defaults for the batch and the hidden widths (`td3.hidden`,
    /// `dqn.hidden`: 128, where the TD3 paper has 256) are what trains the
    /// shipped weights in reasonable time on a CPU: an update at 128 x 128
    /// costs about a third of one at 256 x 256.
    pub batch: usize,
    /// One update every this many environment steps. Default 1.
    pub update_every: u32,
    /// Steps of reward summed before bootstrapping (n-step returns).
    /// Default 3, Ape-X's choice: with one step the DQN's greedy policy
    /// settled on standing still in `room-10x15`, and TD3 learned more
    /// slowly.
    pub n_step: u32,
    /// Replay capacity. Default 1,000,000.
    pub capacity: usize,
    /// Prioritized replay exponent. Default 0.6.
    pub alpha: f64,
    /// Importance-weight exponent at the start, annealed to 1 over
    /// `beta_steps` updates. Defaults 0.4 and 1,000,000.
    pub beta_start: f64,
    pub beta_steps: u64,
    /// Seeds exploration. Default 0.
    pub seed: u64,
    /// What the episodes execute: `policy` (default), `fusion` or
    /// `search` (TD3 only).
    pub execute: Execute,
    /// The process graph (`launch train --actors N`): its actors together
    /// take at most this many steps per learner update beyond `warmup`,
    /// and wait for the learner otherwise (a rate limiter, as DeepMind's
    /// Reverb has), so the ratio of data to updates is this and not the
    /// machine's. Unset (the default): as fast as they can, as in Ape-X.
    /// The one-process trainer's ratio is `update_every`.
    pub transitions_per_update: Option<f32>,
    pub td3: Td3Config,
    pub dqn: DqnConfig,
    pub encoding: EncodingConfig,
    pub path: PathConfig,
    /// What to train on: `[[scenario]]` entries, each a preset or a
    /// scenario file with a weight (see `common::mixture`); one is drawn
    /// for each block of episodes that share a layout. Empty (the
    /// default): the command line's `--scenario`.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub scenario: Vec<MixtureEntry>,
    /// The reward to train with, replacing every training scenario's own
    /// `[reward]` (e.g. with the time-to-collision term on). Unset (the
    /// default): each scenario's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reward: Option<RewardConfig>,
}

impl TrainConfig {
    /// Checks ranges the types cannot express.
    pub fn validate(&self) -> Result<(), TrainError> {
        let bad = |b: check::Bad| TrainError::Config {
            field: b.field,
            value: b.value,
            reason: b.reason,
        };
        check::within(field!(self.epsilon_start), 0.0, 1.0).map_err(&bad)?;
        check::within(field!(self.epsilon_decay), 0.0, 1.0).map_err(&bad)?;
        check::within(field!(self.epsilon_min), 0.0, 1.0).map_err(&bad)?;
        check::within(field!(self.alpha), 0.0, 1.0).map_err(&bad)?;
        check::within(field!(self.beta_start), 0.0, 1.0).map_err(&bad)?;
        check::within(field!(self.td3.gamma), 0.0, 1.0).map_err(&bad)?;
        check::within(field!(self.td3.tau), 0.0, 1.0).map_err(&bad)?;
        check::within(field!(self.dqn.gamma), 0.0, 1.0).map_err(&bad)?;
        check::within(field!(self.dqn.tau), 0.0, 1.0).map_err(&bad)?;
        check::non_negative(field!(self.action_noise)).map_err(&bad)?;
        check::non_negative(field!(self.td3.policy_noise)).map_err(&bad)?;
        check::non_negative(field!(self.td3.noise_clip)).map_err(&bad)?;
        check::positive(field!(self.td3.actor_lr)).map_err(&bad)?;
        check::positive(field!(self.td3.critic_lr)).map_err(&bad)?;
        check::positive(field!(self.dqn.lr)).map_err(&bad)?;
        if let Some(r) = self.transitions_per_update {
            check::positive(("transitions_per_update", r)).map_err(&bad)?;
        }
        check::count(field!(self.batch), 1, 65_536).map_err(&bad)?;
        check::count(field!(self.capacity), 1, 10_000_000).map_err(&bad)?;
        check::count(field!(self.td3.hidden), 1, 4096).map_err(&bad)?;
        check::count(field!(self.dqn.hidden), 1, 4096).map_err(&bad)?;
        let grid = self.dqn.actions;
        check::rule(
            (1..=32).contains(&grid.n_v) && (1..=32).contains(&grid.n_w),
            ("dqn.actions", format!("{} x {}", grid.n_v, grid.n_w)),
            "n_v and n_w must lie in 1..=32",
        )
        .map_err(&bad)?;
        check::count(field!(self.n_step), 1, 100).map_err(&bad)?;
        check::count(field!(self.update_every), 1, 1000).map_err(&bad)?;
        self.encoding.check().map_err(&bad)?;
        check::rule(
            !(self.execute == Execute::Search && self.algorithm != Algorithm::Td3),
            ("execute", "search".to_string()),
            "the search planner runs a TD3 policy (td3-search): algorithm = \"td3\"",
        )
        .map_err(&bad)?;
        Ok(())
    }
}

impl TrainConfig {
    /// The per-step discount of the algorithm.
    pub fn gamma(&self) -> f32 {
        match self.algorithm {
            Algorithm::Td3 => self.td3.gamma,
            Algorithm::Dqn => self.dqn.gamma,
        }
    }
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            algorithm: Algorithm::Td3,
            episodes: 3300,
            epsilon_start: 1.0,
            epsilon_decay: 0.992,
            epsilon_min: 0.05,
            action_noise: 0.1,
            warmup: 2000,
            batch: 128,
            update_every: 1,
            n_step: 3,
            capacity: 1_000_000,
            alpha: 0.6,
            beta_start: 0.4,
            beta_steps: 1_000_000,
            seed: 0,
            execute: Execute::Policy,
            transitions_per_update: None,
            td3: Td3Config::default(),
            dqn: DqnConfig::default(),
            encoding: EncodingConfig::default(),
            path: PathConfig::default(),
            scenario: Vec::new(),
            reward: None,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("training config: field `{field}` = {value}: {reason}")]
    Config {
        field: &'static str,
        value: String,
        reason: String,
    },
    #[error(transparent)]
    Weights(#[from] WeightsError),
    #[error(transparent)]
    Container(#[from] common::container::ContainerError),
    #[error("checkpoint: {0}")]
    Checkpoint(String),
}

/// The learning agent: TD3 or the double DQN, each written out by hand
/// ([`HandTd3`], [`HandDqn`]: the same as burn's `Td3` and `Dqn` to
/// float rounding, and faster). Both act in window coordinates.
#[derive(Debug)]
pub enum Agent {
    Td3(Box<HandTd3>),
    Dqn(Box<HandDqn>),
}

impl Agent {
    pub fn new(cfg: &TrainConfig) -> Self {
        let obs_dim = cfg.encoding.dims();
        match cfg.algorithm {
            Algorithm::Td3 => Agent::Td3(Box::new(HandTd3::new(Td3Config {
                obs_dim,
                ..cfg.td3.clone()
            }))),
            Algorithm::Dqn => Agent::Dqn(Box::new(HandDqn::new(DqnConfig {
                obs_dim,
                ..cfg.dqn.clone()
            }))),
        }
    }

    /// Updates done so far.
    pub fn updates(&self) -> u64 {
        match self {
            Agent::Td3(a) => a.updates,
            Agent::Dqn(a) => a.updates,
        }
    }

    /// Updates skipped by this process for a loss or gradient that was not
    /// finite (nothing moved; see [`HandTd3::update`]).
    pub fn skipped(&self) -> u64 {
        match self {
            Agent::Td3(a) => a.skipped,
            Agent::Dqn(a) => a.skipped,
        }
    }

    /// The greedy action for one encoded state.
    pub fn greedy(&self, state: &[f32]) -> [f32; 2] {
        match self {
            Agent::Td3(a) => {
                let v = a.act(state, 1);
                [v[0], v[1]]
            }
            Agent::Dqn(a) => a.cfg.actions.action(a.act(state, 1)[0]),
        }
    }

    /// The planner's view of the current policy: a policy file's bytes.
    pub fn policy_bytes(
        &self,
        cfg: &TrainConfig,
        provenance: String,
    ) -> Result<Vec<u8>, TrainError> {
        self.policy_bytes_with(cfg, provenance, false)
    }

    /// [`Agent::policy_bytes`], with `critic` also TD3's first critic: the
    /// graph's actors compute their transitions' priorities with it. (A
    /// DQN's policy is its Q network, enough for that.)
    pub fn policy_bytes_with(
        &self,
        cfg: &TrainConfig,
        provenance: String,
        critic: bool,
    ) -> Result<Vec<u8>, TrainError> {
        let (kind, hidden, actions, weights) = match self {
            Agent::Td3(a) => (
                PolicyKind::Td3,
                a.cfg.hidden,
                None,
                module_to_bytes(&a.actor_module())?,
            ),
            Agent::Dqn(a) => (
                PolicyKind::Dqn,
                a.cfg.hidden,
                Some(a.cfg.actions),
                module_to_bytes(&a.qnet_module())?,
            ),
        };
        let header = PolicyHeader {
            kind,
            obs_dim: cfg.encoding.dims(),
            hidden,
            actions,
            encoding: cfg.encoding.clone(),
            provenance,
        };
        let critic = match self {
            Agent::Td3(a) if critic => Some(module_to_bytes(&a.critic1_module())?),
            _ => None,
        };
        Ok(policy_with_critic_to_bytes(
            &header,
            &weights,
            critic.as_deref(),
        )?)
    }

    /// A container of `kind` (see [`common::container`]) holding `header`
    /// and every network and optimiser: a checkpoint.
    pub fn to_container<H: Serialize>(
        &self,
        kind: &str,
        header: &H,
    ) -> Result<Vec<u8>, TrainError> {
        self.to_container_with(kind, header, &[])
    }

    /// [`Self::to_container`] with `extra` sections after the agent's
    /// (named other than `blobN`, which [`Self::restore`] takes).
    pub fn to_container_with<H: Serialize>(
        &self,
        kind: &str,
        header: &H,
        extra: &[(&str, &[u8])],
    ) -> Result<Vec<u8>, TrainError> {
        let blobs = self.blobs()?;
        let names: Vec<String> = (0..blobs.len()).map(|i| format!("blob{i}")).collect();
        let sections: Vec<(&str, &[u8])> = names
            .iter()
            .zip(&blobs)
            .map(|(n, b)| (n.as_str(), b.as_slice()))
            .chain(extra.iter().copied())
            .collect();
        common::container::write(kind, header, &sections).map_err(TrainError::from)
    }

    /// Every network and optimiser as bytes (see [`Agent::restore`]).
    pub fn blobs(&self) -> Result<Vec<Vec<u8>>, WeightsError> {
        match self {
            Agent::Td3(a) => Ok(a.blobs()),
            Agent::Dqn(a) => Ok(a.blobs()),
        }
    }

    pub fn restore(&mut self, blobs: Vec<Vec<u8>>, updates: u64) -> Result<(), WeightsError> {
        match self {
            Agent::Td3(a) => a.restore(&blobs, updates),
            Agent::Dqn(a) => a.restore(&blobs, updates),
        }
    }
}

/// Makes this thread's float arithmetic flush subnormal numbers to zero
/// (results and inputs: the FTZ and DAZ bits of x86's MXCSR; elsewhere
/// nothing). A process that trains calls it on its training thread first.
///
/// Adam's first moment of a weight whose gradient is exactly zero (an
/// input that is always 0, a unit that never fires) decays by 0.9 per
/// update and is subnormal within a few hundred updates; arithmetic on
/// subnormals is many times slower on x86, and in the graph, with real
/// observations, it took a third of the learner's time (`perf`: burn's
/// scalar kernels at 19% of it, against 0.6% on random batches). Values
/// below 1.2e-38 change nothing a network computes. PyTorch offers the
/// same switch (`torch.set_flush_denormal`).
pub fn flush_denormals() {
    #[cfg(target_arch = "x86_64")]
    {
        let mut csr: u32 = 0;
        // SAFETY: stmxcsr and ldmxcsr read and write only the thread's
        // MXCSR register and the local `csr`; setting FTZ (bit 15) and
        // DAZ (bit 6) is valid on every x86-64 CPU.
        unsafe {
            std::arch::asm!("stmxcsr [{}]", in(reg) &mut csr, options(nostack));
            csr |= (1 << 15) | (1 << 6);
            std::arch::asm!("ldmxcsr [{}]", in(reg) &csr, options(nostack, readonly));
        }
    }
}

/// One update of `agent` on a prioritized batch from `memory`; the batch's
/// priorities become its |TD errors|. Returns the (critic or Q) loss and
/// TD3's actor loss when the actor was updated. The one-process trainer
/// and the learner process both learn through this.
///
/// An update whose loss or gradients are not finite is skipped by the
/// agent ([`Agent::skipped`] counts it); the samples whose TD error was
/// not finite then drop to the replay's smallest priority, so the batch
/// that overflowed is not drawn again and again.
pub fn learn(
    cfg: &TrainConfig,
    agent: &mut Agent,
    memory: &mut TransitionReplay,
    rng: &mut StdRng,
) -> (f32, Option<f32>) {
    let b = cfg.batch;
    let beta = beta_at(cfg.beta_start, cfg.beta_steps, agent.updates());
    let batch = memory.sample(b, beta, rng);
    let mut g = Gathered::default();
    memory.gather(&batch.indices, &mut g);
    let rows = g.rows(&batch.weights);
    let skipped = agent.skipped();
    let (loss, aux, mut td) = match agent {
        Agent::Td3(agent) => agent.update(&rows),
        Agent::Dqn(agent) => {
            let grid: ActionGrid = agent.cfg.actions;
            let idx: Vec<usize> = g
                .action
                .chunks(2)
                .map(|p| grid.index([p[0], p[1]]))
                .collect();
            let (l, td) = agent.update(&rows.with_actions(&idx));
            (l, None, td)
        }
    };
    if agent.skipped() > skipped {
        td.iter_mut()
            .filter(|e| !e.is_finite())
            .for_each(|e| *e = 0.0);
    }
    memory.update(&batch.indices, &td);
    (loss, aux)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subnormals_flush_to_zero_after_the_switch() {
        // On a thread of its own: the switch is per thread.
        std::thread::spawn(|| {
            let tiny = std::hint::black_box(f32::MIN_POSITIVE);
            assert!((tiny * 0.5).is_subnormal());
            flush_denormals();
            let half = std::hint::black_box(tiny) * std::hint::black_box(0.5);
            if cfg!(target_arch = "x86_64") {
                assert_eq!(half, 0.0);
            }
            // Normal numbers are untouched.
            assert_eq!(std::hint::black_box(3.0f32) * 0.5, 1.5);
        })
        .join()
        .unwrap();
    }

    fn parse(text: &str, name: &str) -> TrainConfig {
        // A folder per file: the tests run in parallel.
        let dir = std::env::temp_dir().join(format!("td3dwa-train-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join(name);
        std::fs::write(&f, text).unwrap();
        let cfg = common::config::read_toml(&f).unwrap();
        let _ = std::fs::remove_dir_all(&dir);
        cfg
    }

    #[test]
    fn a_partial_section_keeps_the_default_widths() {
        // Once a `[td3]` or `[dqn]` section that set only a learning rate
        // trained 256-wide networks, the sections' own default, instead of
        // the 128 of the whole configuration.
        let whole = TrainConfig::default();
        let cfg = parse("[td3]\nactor_lr = 1e-3\n[dqn]\nlr = 1e-3\n", "partial.toml");
        assert_eq!(cfg.td3.hidden, whole.td3.hidden);
        assert_eq!(cfg.dqn.hidden, whole.dqn.hidden);
        assert_eq!((cfg.td3.actor_lr, cfg.dqn.lr), (1e-3, 1e-3));
        assert_eq!(whole.td3.hidden, 128);
        assert_eq!(Td3Config::default().hidden, DqnConfig::default().hidden);
        // An empty file is the defaults, field for field.
        assert_eq!(parse("", "empty.toml"), whole);
    }
}
