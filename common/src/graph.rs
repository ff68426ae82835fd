//! The process graph's services over iceoryx2: their names under a run's
//! prefix, the headers of the messages that have no fixed size, and one
//! builder per service, so every process opens a service with the same
//! settings.
//!
//! ```text
//! td3dwa/<run>/slot/<i>/obs     Observation                  sim -> actor i   (history 1: a late actor gets the current one)
//! td3dwa/<run>/slot/<i>/map     [WireObstacle] + MapHeader   sim -> actor i   (each episode's static map, before its first observation; history 1)
//! td3dwa/<run>/slot/<i>/cmd     Command                      actor i -> sim
//! td3dwa/<run>/slots            SlotRequest -> SlotGrant     request-response: an actor asks the sim for a slot
//! td3dwa/<run>/transitions      [f32] + TransitionHeader     actors -> learner
//! td3dwa/<run>/weights          [u8] + WeightsHeader         learner -> actors (history 1: the latest at once)
//! td3dwa/<run>/episodes         EpisodeReport                actors -> launch
//! td3dwa/<run>/stats            LearnerStats                 learner -> launch (history 1)
//! td3dwa/<run>/results          EpisodeSummary               sim -> launch    (every finished episode, its metrics)
//! td3dwa/<run>/plans            [f32] + PlanHeader           eval actors -> launch (an episode's planning times, ms)
//! td3dwa/<run>/hosts            HostsReport                  bridge -> launch (the remote hosts; history 1)
//! ```
//!
//! Actors on other hosts reach the learner through `bridge-proc` (zenoh):
//! it publishes their transitions and episodes here under actor ids
//! [`remote_actor`]`(host, slot)`, so they never collide with this host's.
//!
//! The services of the robot's loop and of the learner's data each have an
//! event service of the same name beside it, its doorbell ([`Bell`],
//! [`Inbox`]): a sender rings it after each message and
//! the receiver blocks on its inboxes in a [`Waiter`] (an iceoryx2
//! `WaitSet`), so a waiting process uses no CPU and wakes when a message
//! arrives. A new sender's notifier announces itself ([`Rang::attached`]),
//! so a publisher with history can deliver it to a newcomer at once. Every
//! wait also ends after a second, so a missed ring costs at most that.
//!
//! ```text
//! slot/<i>/obs       rung by sim        heard by actor i  (after each observation or map)
//! cmd                rung by actors     heard by sim      (after each command; attached: an actor came)
//! slots              rung by requesters heard by sim      (after each slot request)
//! transitions        rung by actors     heard by learner  (after each batch; attached: an actor came)
//! weights            rung by learner    heard by actors   (after each publication)
//! ```
//!
//! A transition on the wire is `state (obs_dim), action (2), reward,
//! discount, priority, next (obs_dim)`: [`TransitionHeader::stride`]
//! floats ([`WireTransition`] writes and reads them). The priority is the
//! actor's |TD error|, or negative when it computed none.
//! Every header carries [`GRAPH_VERSION`]; a receiver drops (and counts) a
//! message of another version or with impossible values.

use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event::PortFactory as EventService;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSub;
use iceoryx2::service::port_factory::request_response::PortFactory as ReqResp;
use iceoryx2::waitset::{WaitSet, WaitSetGuard, WaitSetRunResult};
use std::time::Duration;

use crate::msg::{Command, MapHeader, Observation, WireObstacle};

/// The `slots` request-response service.
pub type SlotService = ReqResp<ipc::Service, SlotRequest, (), SlotGrant, ()>;

/// A data service with a doorbell (see [`Graph::bell`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Topic {
    Obs(usize),
    /// Every slot's commands: the simulator hears one doorbell for all.
    Cmd,
    Transitions,
    Weights,
    /// Requests for a slot ([`Graph::request_slot`]).
    Slots,
}

/// What a slot's episodes are for: `sim-proc --mode` and `planner-proc
/// --mode` name the same.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum SlotMode {
    /// Training episodes from the slot's training seeds; the actor's
    /// policy explores and its transitions go to the learner.
    Train,
    /// Evaluation episodes, each seed once; the actor's planner drives
    /// greedily.
    Eval,
}

impl SlotMode {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Train => "train",
            Self::Eval => "eval",
        }
    }
}

pub use crate::msg::GRAPH_VERSION;

/// Most actors (and slots) one graph serves.
pub const MAX_ACTORS: usize = 64;

/// Most slots of one simulator: one per actor. Those beyond its
/// `--slots` it creates when an actor asks for one (`launch attach`) and
/// frees when that actor leaves.
pub const MAX_SLOTS: usize = MAX_ACTORS;

/// A request for a slot of a training simulator.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
pub struct SlotRequest {
    pub version: u32,
    /// The requester's process id, for the simulator's log.
    pub pid: u32,
}

/// The simulator's answer.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
pub struct SlotGrant {
    pub version: u32,
    /// 1: `slot` is the requester's; 0: refused (every slot up to the
    /// simulator's `--max-slots` is taken, or it runs evaluation seeds).
    pub granted: u32,
    pub slot: u32,
    /// The most slots it serves.
    pub max_slots: u32,
}

/// Most transitions in one batch.
pub const MAX_BATCH: usize = 64;

/// Largest encoded observation on the wire.
pub const MAX_OBS_DIM: usize = 512;

/// Largest weights blob, bytes.
pub const MAX_WEIGHTS: usize = 16 << 20;

/// Most remote hosts one graph lists.
pub const MAX_HOSTS: usize = 16;

/// Longest host name, bytes.
pub const MAX_HOST_NAME: usize = 32;

/// The largest remote host number: numbers are never given twice in a
/// run, and above this one `host << 16` would wrap into this host's own
/// actor ids, so a run refuses new hosts past it.
pub const MAX_HOST_NUMBER: u32 = 0xffff;

/// The actor id, in the learner's graph, of slot `slot` of remote host
/// number `host` (1..=[`MAX_HOST_NUMBER`]): the host in the upper 16 bits.
/// This host's own actors are their slots, below 2^16. `None` for a host
/// number out of that range.
pub fn remote_actor(host: u32, slot: u32) -> Option<u32> {
    (1..=MAX_HOST_NUMBER)
        .contains(&host)
        .then_some((host << 16) | (slot & 0xffff))
}

/// The remote host number and slot of an actor id (host 0: this host).
pub fn actor_origin(actor: u32) -> (u32, u32) {
    (actor >> 16, actor & 0xffff)
}

/// One remote host, as the learner's bridge sees it.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct HostEntry {
    /// UTF-8, zero-padded.
    pub name: [u8; MAX_HOST_NAME],
    /// Its number in actor ids ([`remote_actor`]).
    pub host: u32,
    /// 1 while its session is up, 0 once gone.
    pub alive: u32,
    /// Actors that sent transitions in the last seconds.
    pub actors: u32,
    pub transitions_per_s: f32,
    /// Transitions received from it.
    pub transitions: u64,
    /// Transitions it sent, and those it dropped because no learner was
    /// reachable, as it last reported. What zenoh itself loses (its
    /// congestion control, a link that dies with data in flight) is in
    /// neither: it is what `sent` exceeds `transitions` by.
    pub sent: u64,
    pub dropped: u64,
    pub episodes: u64,
    /// The newest weights version it holds, as it last reported.
    pub weights_version: u64,
    /// Seconds since anything arrived from it.
    pub silent_s: f32,
    /// Transitions per second from each of its slots.
    pub per_actor: [f32; MAX_ACTORS],
    /// Its messages the learner's end refused: malformed, or episode
    /// reports its transitions do not cover (`bridge_proc::ledger`).
    pub refused: u64,
    /// Its messages the learner's end dropped because the host's own
    /// queue was full (`bridge_proc::inbox`): it sent faster than its
    /// share.
    pub queue_dropped: u64,
    /// Its messages the learner's end dropped on arrival because the host
    /// was over its rate (`bridge_proc::inbox::Rate`).
    pub over_rate: u64,
    /// Transitions it sent that never reached the learner: gaps in its
    /// batch numbers (`bridge_proc::wire::Numbering`), lost on the way,
    /// dropped at its full queue here or over its rate. Its `sent` is
    /// `transitions + lost`, give or take what is in flight.
    pub lost: u64,
}

impl HostEntry {
    pub fn name(&self) -> String {
        let end = self
            .name
            .iter()
            .position(|b| *b == 0)
            .unwrap_or(MAX_HOST_NAME);
        String::from_utf8_lossy(&self.name[..end]).into_owned()
    }
}

impl Default for HostEntry {
    fn default() -> Self {
        Self {
            name: [0; MAX_HOST_NAME],
            host: 0,
            alive: 0,
            actors: 0,
            transitions_per_s: 0.0,
            transitions: 0,
            sent: 0,
            dropped: 0,
            episodes: 0,
            weights_version: 0,
            silent_s: 0.0,
            per_actor: [0.0; MAX_ACTORS],
            refused: 0,
            queue_dropped: 0,
            over_rate: 0,
            lost: 0,
        }
    }
}

/// The remote hosts of a graph, published by its bridge about once a
/// second.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct HostsReport {
    pub version: u32,
    /// Entries in use.
    pub count: u32,
    pub hosts: [HostEntry; MAX_HOSTS],
}

impl Default for HostsReport {
    fn default() -> Self {
        Self {
            version: GRAPH_VERSION,
            count: 0,
            hosts: [HostEntry::default(); MAX_HOSTS],
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
pub struct TransitionHeader {
    pub version: u32,
    pub actor: u32,
    pub count: u32,
    pub obs_dim: u32,
}

impl TransitionHeader {
    /// Floats per transition.
    pub fn stride(&self) -> usize {
        stride(self.obs_dim as usize)
    }

    /// Whether a payload of `len` floats matches this header.
    pub fn valid(&self, len: usize) -> bool {
        self.version == GRAPH_VERSION
            && (1..=MAX_BATCH as u32).contains(&self.count)
            && (1..=MAX_OBS_DIM as u32).contains(&self.obs_dim)
            && len == self.count as usize * self.stride()
    }
}

/// The largest magnitude of any float in a transitions payload.
/// Legitimate values are far below it: encoded observations are a few
/// units at most, rewards and n-step returns are tens to hundreds with any
/// sane reward weights, discounts lie in [0, 1], priorities are |TD
/// errors|. Far above it, a finite value (3e38, say) still overflows the
/// critic's squared error into infinity and poisons the networks.
pub const WIRE_VALUE_BOUND: f32 = 1.0e6;

/// Whether every float of a transitions payload is finite and within
/// [`WIRE_VALUE_BOUND`]: the wire's magnitude alone, without a world to
/// bound it by. The learner checks [`TransitionBounds`], which implies
/// this for every field but the priority (capped by the replay).
pub fn payload_in_bounds(data: &[f32]) -> bool {
    data.iter()
        .all(|x| x.is_finite() && x.abs() <= WIRE_VALUE_BOUND)
}

/// What a learner accepts of a transition from an actor it cannot trust
/// (a joined host's above all): every observation component within the
/// range its encoding gives it ([`crate::encoding::EncodingConfig::component_ranges`]),
/// actions in [-1, 1], discounts in [0, 1], and a reward (an n-step
/// return) no larger than `n_step` steps of the largest reward any of the
/// run's scenarios gives ([`crate::config::ScenarioConfig::reward_bound`]).
/// Legitimate transitions sit inside with room to spare (a small slack
/// absorbs float rounding); a batch with one transition outside is
/// dropped whole and counted.
#[derive(Debug, Clone, PartialEq)]
pub struct TransitionBounds {
    observation: Vec<(f32, f32)>,
    reward: f32,
}

/// Why a transitions payload was refused: which transition, which field
/// and the value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("transition {transition}: {field} = {value} is outside [{lo}, {hi}]")]
pub struct OutOfBounds {
    pub transition: usize,
    pub field: String,
    pub value: f32,
    pub lo: f32,
    pub hi: f32,
}

impl TransitionBounds {
    /// Slack on every range, for float rounding.
    const SLACK: f32 = 1e-3;

    /// The bounds for observations of `encoding` in any of `scenarios`
    /// (its rewards as each gives them, or as `reward` replaces them) and
    /// returns of `n_step` steps.
    pub fn new<'a>(
        encoding: &crate::encoding::EncodingConfig,
        scenarios: impl IntoIterator<Item = &'a crate::config::ScenarioConfig>,
        reward: Option<&crate::config::RewardConfig>,
        n_step: u32,
    ) -> Self {
        let (mut v_max, mut step) = (f32::INFINITY, 0.0f32);
        for s in scenarios {
            v_max = v_max.min(s.robot.v_max);
            step = step.max(s.reward_bound());
            if let Some(r) = reward {
                let replaced = crate::config::ScenarioConfig {
                    reward: r.clone(),
                    ..s.clone()
                };
                step = step.max(replaced.reward_bound());
            }
        }
        let observation = if v_max.is_finite() {
            encoding.component_ranges(v_max)
        } else {
            vec![(-WIRE_VALUE_BOUND, WIRE_VALUE_BOUND); encoding.dims()]
        };
        Self {
            observation,
            reward: (step * n_step.max(1) as f32 * 1.01 + Self::SLACK).min(WIRE_VALUE_BOUND),
        }
    }

    /// The largest |reward| accepted.
    pub fn reward(&self) -> f32 {
        self.reward
    }

    /// Checks every transition of a payload laid out as
    /// [`WireTransition::write_into`] writes it (its length already
    /// checked against its header).
    pub fn check(&self, data: &[f32]) -> Result<(), OutOfBounds> {
        let d = self.observation.len();
        let e = Self::SLACK;
        let within = |transition, field: &dyn Fn() -> String, value: f32, lo: f32, hi: f32| {
            if value.is_finite() && value >= lo - e && value <= hi + e {
                Ok(())
            } else {
                Err(OutOfBounds {
                    transition,
                    field: field(),
                    value,
                    lo,
                    hi,
                })
            }
        };
        for (t, x) in data.chunks_exact(stride(d)).enumerate() {
            let (state, rest) = x.split_at(d);
            let next = &rest[5..];
            for (which, obs) in [("state", state), ("next state", next)] {
                for (i, (&v, &(lo, hi))) in obs.iter().zip(&self.observation).enumerate() {
                    within(t, &|| format!("{which}[{i}]"), v, lo, hi)?;
                }
            }
            within(t, &|| "action[0]".into(), rest[0], -1.0, 1.0)?;
            within(t, &|| "action[1]".into(), rest[1], -1.0, 1.0)?;
            within(t, &|| "reward".into(), rest[2], -self.reward, self.reward)?;
            within(t, &|| "discount".into(), rest[3], 0.0, 1.0)?;
        }
        Ok(())
    }
}

/// Floats per transition on the wire for observations of `obs_dim`.
pub fn stride(obs_dim: usize) -> usize {
    2 * obs_dim + 5
}

/// One transition as it travels from an actor to the learner.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WireTransition<'a> {
    pub state: &'a [f32],
    pub action: [f32; 2],
    pub reward: f32,
    /// gamma^n, or 0 at a terminal state.
    pub discount: f32,
    /// The actor's |TD error|, if it computed one.
    pub priority: Option<f32>,
    pub next: &'a [f32],
}

impl<'a> WireTransition<'a> {
    /// Writes the transition's floats into `out`, exactly [`stride`] of
    /// them (a loaned shared-memory slice, say).
    pub fn write_into(&self, out: &mut [std::mem::MaybeUninit<f32>]) {
        assert_eq!(
            out.len(),
            stride(self.state.len()),
            "a transition's place on the wire"
        );
        let tail = [
            self.action[0],
            self.action[1],
            self.reward,
            self.discount,
            self.priority.unwrap_or(-1.0),
        ];
        let floats = self.state.iter().chain(&tail).chain(self.next);
        for (o, v) in out.iter_mut().zip(floats) {
            o.write(*v);
        }
    }

    /// Appends the transition's floats to `out`.
    pub fn write(&self, out: &mut Vec<f32>) {
        out.extend_from_slice(self.state);
        out.extend_from_slice(&self.action);
        out.push(self.reward);
        out.push(self.discount);
        out.push(self.priority.unwrap_or(-1.0));
        out.extend_from_slice(self.next);
    }

    /// The transitions of a payload `h` describes (check it with
    /// [`TransitionHeader::valid`] first). Actions are clamped to the
    /// window, discounts to [0, 1]; a negative or non-finite priority is
    /// none.
    pub fn read(h: &TransitionHeader, data: &'a [f32]) -> impl Iterator<Item = Self> + 'a {
        let obs_dim = h.obs_dim as usize;
        data.chunks_exact(h.stride()).map(move |t| {
            let (state, rest) = t.split_at(obs_dim);
            Self {
                state,
                action: [rest[0].clamp(-1.0, 1.0), rest[1].clamp(-1.0, 1.0)],
                reward: rest[2],
                discount: rest[3].clamp(0.0, 1.0),
                priority: (rest[4].is_finite() && rest[4] >= 0.0).then_some(rest[4]),
                next: &rest[5..],
            }
        })
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
pub struct WeightsHeader {
    pub version: u32,
    /// Increases with every publication.
    pub weights_version: u64,
    /// Learner updates behind these weights.
    pub updates: u64,
    /// When the learner published them: nanoseconds since the Unix epoch
    /// on its clock ([`unix_ns`]). An actor on the same clock measures the
    /// delay to its arrival.
    pub published_ns: u64,
}

/// Now, in nanoseconds since the Unix epoch (0 before it).
pub fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// An actor's finished episode.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
pub struct EpisodeReport {
    pub version: u32,
    pub actor: u32,
    pub episode: u64,
    /// [`crate::msg::Outcome`] as its code.
    pub outcome: u32,
    pub steps: u32,
    pub return_: f32,
    pub epsilon: f32,
    pub weights_version: u64,
}

/// A finished episode of one slot as the simulator measured it.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
pub struct EpisodeSummary {
    pub version: u32,
    pub slot: u32,
    pub episode: u64,
    /// The evaluation seed when `eval` is 1.
    pub eval_seed: u64,
    pub eval: u32,
    /// [`crate::msg::Outcome`] as its code.
    pub outcome: u32,
    pub steps: u32,
    pub time_s: f32,
    pub path_m: f32,
    pub min_clearance_m: f32,
    pub start_clearance_m: f32,
    pub jerk: f32,
    pub return_: f32,
    pub clamped_commands: u32,
    /// 1: the collision was with a pedestrian.
    pub pedestrian_collision: u32,
    /// 1: the collision came with the robot at rest.
    pub passive_collision: u32,
    pub min_pedestrian_gap_m: f32,
    /// Steps within the intimate space of a pedestrian.
    pub intimate_steps: u32,
}

/// The planning times of one episode of one slot.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
pub struct PlanHeader {
    pub version: u32,
    pub slot: u32,
    pub episode: u64,
    /// The episode found no global path: nothing was planned.
    pub no_path: u32,
    /// Steps on which a fused planner chose its learned candidate, and
    /// steps on which it had the choice (0 for other planners).
    pub learned_steps: u32,
    pub fused_steps: u32,
}

/// The learner's figures, published about once a second.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct LearnerStats {
    pub version: u32,
    pub updates: u64,
    pub updates_per_s: f32,
    pub replay: u64,
    pub transitions: u64,
    pub transitions_per_s: f32,
    /// Messages dropped as malformed.
    pub dropped: u64,
    pub weights_version: u64,
    /// Mean losses over the updates since the last figures (NaN without
    /// updates; the actor loss also without a delayed policy update).
    pub critic_loss: f32,
    pub actor_loss: f32,
    /// Transitions per second from each actor, by its index (an actor's
    /// index is its slot).
    pub per_actor: [f32; MAX_SLOTS],
    /// Updates skipped since the learner started because a loss or a
    /// gradient was not finite (nothing moved).
    pub skipped: u64,
    /// Checkpoint and weights-version writes that failed (a full disk):
    /// while they fail, checkpoints and publications pause.
    pub disk_errors: u64,
}

impl Default for LearnerStats {
    fn default() -> Self {
        Self {
            version: GRAPH_VERSION,
            updates: 0,
            updates_per_s: 0.0,
            replay: 0,
            transitions: 0,
            transitions_per_s: 0.0,
            dropped: 0,
            weights_version: 0,
            critic_loss: f32::NAN,
            actor_loss: f32::NAN,
            per_actor: [0.0; MAX_SLOTS],
            skipped: 0,
            disk_errors: 0,
        }
    }
}

/// Why the graph, or a port of it, could not be had.
#[derive(Debug, Clone, thiserror::Error)]
pub enum GraphError {
    /// iceoryx2 refused `what`; its own error is the source.
    #[error("iceoryx2 {what}")]
    Ipc {
        what: String,
        #[source]
        source: std::sync::Arc<dyn std::error::Error + Send + Sync>,
    },
    /// A name or a folder the graph does not take.
    #[error("{what}: {message}")]
    Invalid { what: String, message: String },
    /// The simulator did not answer `what` in time.
    #[error("{what}: no answer from the simulator within {secs} s")]
    NoAnswer { what: &'static str, secs: u64 },
}

/// iceoryx2's error `e` in doing `what`, kept as the source.
fn ipc<E: std::error::Error + Send + Sync + 'static>(
    what: impl Into<String>,
) -> impl FnOnce(E) -> GraphError {
    let what = what.into();
    move |e| GraphError::Ipc {
        what,
        source: std::sync::Arc::new(e),
    }
}

/// Checks a run name: it becomes part of service names.
pub fn check_run_name(run: &str) -> Result<(), GraphError> {
    if run.is_empty()
        || run.len() > 64
        || !run
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
    {
        return Err(GraphError::Invalid {
            what: format!("run name {run:?}"),
            message: "use 1-64 letters, digits, '-' or '_'".into(),
        });
    }
    Ok(())
}

/// Checks a remote host's name: 1 to [`MAX_HOST_NAME`] letters, digits,
/// '-' or '_' (it becomes part of zenoh keys and of the host's own run
/// name).
pub fn check_host_name(host: &str) -> Result<(), GraphError> {
    if host.is_empty()
        || host.len() > MAX_HOST_NAME
        || !host
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
    {
        return Err(GraphError::Invalid {
            what: format!("host name {host:?}"),
            message: format!("use 1-{MAX_HOST_NAME} letters, digits, '-' or '_'"),
        });
    }
    Ok(())
}

/// Where this user's graphs keep iceoryx2's files: `$XDG_RUNTIME_DIR/td3dwa-iceoryx2`
/// where that is set (a folder of the user's own, made by the login
/// manager), else `td3dwa-iceoryx2-<uid>` in the temporary folder. Each
/// root is a domain of its own (its processes see no other root's
/// services), so a second `XDG_RUNTIME_DIR` gives one user two domains.
pub fn shm_root() -> std::path::PathBuf {
    match std::env::var_os("XDG_RUNTIME_DIR").map(std::path::PathBuf::from) {
        Some(d) if d.is_absolute() && d.is_dir() => d.join("td3dwa-iceoryx2"),
        _ => std::env::temp_dir().join(format!("td3dwa-iceoryx2-{}", user_id())),
    }
}

/// The effective user of this process (the owner of `/proc/self`).
fn user_id() -> u32 {
    use std::os::unix::fs::MetadataExt;
    std::fs::metadata("/proc/self").map_or(0, |m| m.uid())
}

/// The iceoryx2 settings of every node of every graph, set here and never
/// read from a file: iceoryx2 would otherwise take `config/iceoryx2.toml`
/// from the working folder, or a user's or the system's, and share one
/// root (`/tmp/iceoryx2`) and one name prefix between all users, so a
/// second user's graph of the same run name could not start and a user
/// who made the root first could host another's services. Here the root
/// is [`shm_root`], made with mode 0700 and refused unless it is a
/// folder (not a link) of this user that no one else may write, and the
/// prefix of every shared-memory segment names the user.
pub fn iceoryx_config() -> Result<&'static Config, GraphError> {
    static CONFIG: std::sync::OnceLock<Result<Config, GraphError>> = std::sync::OnceLock::new();
    CONFIG
        .get_or_init(|| {
            let uid = user_id();
            let root = shm_root();
            check_private_dir(&root, uid)?;
            let mut cfg = Config::default();
            let path = format!("{}/", root.display());
            cfg.global.set_root_path(
                &iceoryx2::prelude::Path::new(path.as_bytes())
                    .map_err(ipc(format!("root folder {path}")))?,
            );
            // The root's hash too: a domain per root, for segments in
            // /dev/shm that do not live under the root.
            let domain = fnv1a(root.as_os_str().as_encoded_bytes());
            let prefix = format!("td3dwa{uid}_{:08x}_", domain as u32);
            // Event sockets are named `ROOT/PREFIX<30 digits>.event`, and
            // a Unix socket's path holds at most 107 bytes.
            let longest = path.len() + prefix.len() + 36;
            if longest > 107 {
                return Err(GraphError::Invalid {
                    what: format!("shared-memory folder {}", root.display()),
                    message: format!(
                        "too long: its event sockets' paths would take {longest} bytes, a Unix socket's at most 107; set XDG_RUNTIME_DIR to a folder of at most {} bytes",
                        107 - prefix.len() - 36 - "/td3dwa-iceoryx2/".len()
                    ),
                });
            }
            cfg.global.prefix = FileName::new(prefix.as_bytes()).map_err(ipc("file name prefix"))?;
            Ok(cfg)
        })
        .as_ref()
        .map_err(Clone::clone)
}

/// FNV-1a, 64 bits: a stable hash of a few bytes.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

/// Makes `dir` (mode 0700) where it is missing, and checks that it is a
/// folder of user `uid` that no other user may write or read.
fn check_private_dir(dir: &std::path::Path, uid: u32) -> Result<(), GraphError> {
    use std::os::unix::fs::{DirBuilderExt, MetadataExt};
    let fail = |message: String| GraphError::Invalid {
        what: format!("shared-memory folder {}", dir.display()),
        message,
    };
    match std::fs::DirBuilder::new().mode(0o700).create(dir) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(fail(format!("cannot be made: {e}"))),
    }
    let m = std::fs::symlink_metadata(dir).map_err(|e| fail(e.to_string()))?;
    if !m.is_dir() || m.uid() != uid || m.mode() & 0o077 != 0 {
        return Err(fail(format!(
            "must be a folder (not a link) of user {uid} with mode 0700; it is {} of user {} with mode {:o}: another user may have made it, remove it",
            if m.is_dir() {
                "a folder"
            } else {
                "not a folder"
            },
            m.uid(),
            m.mode() & 0o7777
        )));
    }
    Ok(())
}

/// Removes what processes that died without cleaning up (SIGKILL, a
/// crash) left in shared memory; returns how many such nodes there were.
pub fn reclaim_dead_nodes() -> usize {
    quiet();
    let Ok(config) = iceoryx_config() else {
        return 0;
    };
    let mut dead = 0;
    let _ = Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Dead(d) = state {
            dead += 1;
            let _ = d.try_remove_stale_resources();
        }
        CallbackProgression::Continue
    });
    dead
}

/// Only iceoryx2's errors are shown.
fn quiet() {
    iceoryx2::prelude::set_log_level(LogLevel::Error);
}

/// A live process of some graph, from its iceoryx2 node.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LiveNode {
    pub run: String,
    /// sim, learner, actorN, launch, ...
    pub role: String,
    pub pid: i32,
}

/// The live nodes of every graph on this machine (names `run/role`).
pub fn live_nodes() -> Vec<LiveNode> {
    quiet();
    let mut out = Vec::new();
    let Ok(config) = iceoryx_config() else {
        return out;
    };
    let _ = Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Alive(view) = state
            && let Some(d) = view.details()
        {
            let name = d.name().as_str().to_string();
            if let Some((run, role)) = name.split_once('/') {
                out.push(LiveNode {
                    run: run.to_string(),
                    role: role.to_string(),
                    pid: d.process_id().value(),
                });
            }
        }
        CallbackProgression::Continue
    });
    out.sort_by(|a, b| (&a.run, &a.role).cmp(&(&b.run, &b.role)));
    out
}

/// One process's handle on a run's services.
pub struct Graph {
    pub node: Node<ipc::Service>,
    pub run: String,
}

impl std::fmt::Debug for Graph {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Graph").field("run", &self.run).finish()
    }
}

impl Graph {
    /// A node named `name` in run `run`. Dead nodes' resources of earlier
    /// crashed graphs are reclaimed on the way (iceoryx2 does so on node
    /// creation).
    pub fn new(run: &str, name: &str) -> Result<Self, GraphError> {
        check_run_name(run)?;
        reclaim_dead_nodes();
        let node_name = NodeName::new(&format!("{run}/{name}")).map_err(ipc("node name"))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(iceoryx_config()?)
            .create::<ipc::Service>()
            .map_err(ipc("node"))?;
        Ok(Self {
            node,
            run: run.to_string(),
        })
    }

    fn name(&self, suffix: &str) -> Result<ServiceName, GraphError> {
        let full = format!("td3dwa/{}/{suffix}", self.run);
        ServiceName::new(&full).map_err(ipc(format!("service name {full}")))
    }

    pub fn obs(&self, slot: usize) -> Result<PubSub<ipc::Service, Observation, ()>, GraphError> {
        let name = self.name(&format!("slot/{slot}/obs"))?;
        self.node
            .service_builder(&name)
            .publish_subscribe::<Observation>()
            .history_size(1)
            .subscriber_max_buffer_size(4)
            .max_publishers(1)
            .max_subscribers(4)
            .max_nodes(8)
            .open_or_create()
            .map_err(ipc(format!("service {name}")))
    }

    /// The static map of the slot's current episode, sent before its first
    /// observation (history 1: a late actor gets the current one).
    pub fn map(
        &self,
        slot: usize,
    ) -> Result<PubSub<ipc::Service, [WireObstacle], MapHeader>, GraphError> {
        let name = self.name(&format!("slot/{slot}/map"))?;
        self.node
            .service_builder(&name)
            .publish_subscribe::<[WireObstacle]>()
            .user_header::<MapHeader>()
            .history_size(1)
            .subscriber_max_buffer_size(4)
            .max_publishers(1)
            .max_subscribers(4)
            .max_nodes(8)
            .open_or_create()
            .map_err(ipc(format!("service {name}")))
    }

    pub fn cmd(&self, slot: usize) -> Result<PubSub<ipc::Service, Command, ()>, GraphError> {
        let name = self.name(&format!("slot/{slot}/cmd"))?;
        self.node
            .service_builder(&name)
            .publish_subscribe::<Command>()
            .subscriber_max_buffer_size(4)
            .max_publishers(4)
            .max_subscribers(1)
            .max_nodes(8)
            .open_or_create()
            .map_err(ipc(format!("service {name}")))
    }

    pub fn transitions(&self) -> Result<PubSub<ipc::Service, [f32], TransitionHeader>, GraphError> {
        let name = self.name("transitions")?;
        self.node
            .service_builder(&name)
            .publish_subscribe::<[f32]>()
            .user_header::<TransitionHeader>()
            .subscriber_max_buffer_size(256)
            .subscriber_max_borrowed_samples(2)
            // The actors, and a bridge for the remote ones.
            .max_publishers(MAX_SLOTS + 1)
            .max_subscribers(1)
            .max_nodes(MAX_ACTORS + 8)
            .open_or_create()
            .map_err(ipc(format!("service {name}")))
    }

    pub fn weights(&self) -> Result<PubSub<ipc::Service, [u8], WeightsHeader>, GraphError> {
        let name = self.name("weights")?;
        self.node
            .service_builder(&name)
            .publish_subscribe::<[u8]>()
            .user_header::<WeightsHeader>()
            .history_size(1)
            .subscriber_max_buffer_size(1)
            .subscriber_max_borrowed_samples(1)
            .max_publishers(1)
            .max_subscribers(MAX_ACTORS + 2)
            .max_nodes(MAX_ACTORS + 8)
            .open_or_create()
            .map_err(ipc(format!("service {name}")))
    }

    pub fn episodes(&self) -> Result<PubSub<ipc::Service, EpisodeReport, ()>, GraphError> {
        let name = self.name("episodes")?;
        self.node
            .service_builder(&name)
            .publish_subscribe::<EpisodeReport>()
            .subscriber_max_buffer_size(256)
            .max_publishers(MAX_SLOTS + 1)
            .max_subscribers(4)
            .max_nodes(MAX_ACTORS + 8)
            .open_or_create()
            .map_err(ipc(format!("service {name}")))
    }

    pub fn stats(&self) -> Result<PubSub<ipc::Service, LearnerStats, ()>, GraphError> {
        let name = self.name("stats")?;
        self.node
            .service_builder(&name)
            .publish_subscribe::<LearnerStats>()
            .history_size(1)
            .subscriber_max_buffer_size(4)
            .max_publishers(1)
            .max_subscribers(4)
            .max_nodes(MAX_ACTORS + 8)
            .open_or_create()
            .map_err(ipc(format!("service {name}")))
    }

    pub fn results(&self) -> Result<PubSub<ipc::Service, EpisodeSummary, ()>, GraphError> {
        let name = self.name("results")?;
        self.node
            .service_builder(&name)
            .publish_subscribe::<EpisodeSummary>()
            .subscriber_max_buffer_size(256)
            .max_publishers(1)
            .max_subscribers(MAX_SLOTS + 4)
            .max_nodes(MAX_ACTORS + 8)
            .open_or_create()
            .map_err(ipc(format!("service {name}")))
    }

    pub fn hosts(&self) -> Result<PubSub<ipc::Service, HostsReport, ()>, GraphError> {
        let name = self.name("hosts")?;
        self.node
            .service_builder(&name)
            .publish_subscribe::<HostsReport>()
            .history_size(1)
            .subscriber_max_buffer_size(2)
            .max_publishers(1)
            .max_subscribers(4)
            .max_nodes(MAX_ACTORS + 8)
            .open_or_create()
            .map_err(ipc(format!("service {name}")))
    }

    pub fn plans(&self) -> Result<PubSub<ipc::Service, [f32], PlanHeader>, GraphError> {
        let name = self.name("plans")?;
        self.node
            .service_builder(&name)
            .publish_subscribe::<[f32]>()
            .user_header::<PlanHeader>()
            .subscriber_max_buffer_size(256)
            .max_publishers(MAX_SLOTS)
            .max_subscribers(2)
            .max_nodes(MAX_ACTORS + 8)
            .open_or_create()
            .map_err(ipc(format!("service {name}")))
    }

    /// The doorbell beside data service `suffix`.
    fn doorbell(
        &self,
        suffix: &str,
        notifiers: usize,
        listeners: usize,
    ) -> Result<EventService<ipc::Service>, GraphError> {
        let name = self.name(suffix)?;
        self.node
            .service_builder(&name)
            .event()
            .max_notifiers(notifiers)
            .max_listeners(listeners)
            .max_nodes(MAX_ACTORS + 8)
            .notifier_created_event(ATTACHED)
            .open_or_create()
            .map_err(ipc(format!("event service {name}")))
    }

    /// Who rings and who hears each doorbell (see the module's table).
    fn doorbell_of(&self, topic: Topic) -> Result<EventService<ipc::Service>, GraphError> {
        match topic {
            Topic::Obs(slot) => self.doorbell(&format!("slot/{slot}/obs"), 2, 4),
            Topic::Cmd => self.doorbell("cmd", MAX_SLOTS + 4, 2),
            Topic::Transitions => self.doorbell("transitions", MAX_SLOTS + 1, 2),
            Topic::Weights => self.doorbell("weights", 2, MAX_ACTORS + 2),
            Topic::Slots => self.doorbell("slots", MAX_SLOTS + 4, 2),
        }
    }

    /// A doorbell to ring after each message on `topic`.
    pub fn bell(&self, topic: Topic) -> Result<Bell, GraphError> {
        let service = self.doorbell_of(topic)?;
        let notifier = service
            .notifier_builder()
            .create()
            .map_err(ipc(format!("{topic:?} notifier")))?;
        Ok(Bell {
            notifier,
            _service: service,
        })
    }

    /// An inbox that hears `topic`'s doorbell.
    pub fn inbox(&self, topic: Topic) -> Result<Inbox, GraphError> {
        let service = self.doorbell_of(topic)?;
        let listener = service
            .listener_builder()
            .create()
            .map_err(ipc(format!("{topic:?} listener")))?;
        Ok(Inbox {
            listener,
            _service: service,
        })
    }

    /// Whether the run's simulator serves slot `slot`.
    pub fn slot_exists(&self, slot: usize) -> bool {
        let Ok(name) = self.name(&format!("slot/{slot}/obs")) else {
            return false;
        };
        self.node
            .service_builder(&name)
            .publish_subscribe::<Observation>()
            .open()
            .is_ok()
    }

    /// The simulator's slot requests.
    pub fn slots(&self) -> Result<SlotService, GraphError> {
        let name = self.name("slots")?;
        self.node
            .service_builder(&name)
            .request_response::<SlotRequest, SlotGrant>()
            .max_servers(1)
            .max_clients(MAX_SLOTS + 4)
            .max_active_requests_per_client(1)
            .max_nodes(MAX_ACTORS + 8)
            .open_or_create()
            .map_err(ipc(format!("service {name}")))
    }

    /// Asks the run's simulator for a slot of its own and waits up to
    /// `patience` for its grant (granted, or refused at its
    /// `max_slots`).
    pub fn request_slot(&self, patience: Duration) -> Result<SlotGrant, GraphError> {
        let service = self.slots()?;
        let client = service
            .client_builder()
            .create()
            .map_err(ipc("slots client"))?;
        let pending = client
            .send_copy(SlotRequest {
                version: GRAPH_VERSION,
                pid: std::process::id(),
            })
            .map_err(ipc("slot request"))?;
        self.bell(Topic::Slots)?.ring();
        let start = std::time::Instant::now();
        loop {
            if let Some(r) = pending.receive().map_err(ipc("slot grant"))? {
                return Ok(*r);
            }
            if start.elapsed() >= patience {
                return Err(GraphError::NoAnswer {
                    what: "slot request",
                    secs: patience.as_secs(),
                });
            }
            // A one-off wait for the simulator's next wake, not a loop
            // of the graph's.
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Sleeps up to `d`; false when the process was asked to stop (SIGINT
    /// or SIGTERM).
    pub fn wait(&self, d: std::time::Duration) -> bool {
        match self.node.wait(d) {
            Ok(()) => true,
            // Any signal cuts the sleep short (SIGCONT after Ctrl-Z and
            // `fg`, say), and iceoryx2 calls that an interrupt; asked again
            // without sleeping, the node says whether it was SIGINT or
            // SIGTERM.
            Err(iceoryx2::node::NodeWaitFailure::Interrupt) => {
                self.node.wait(Duration::ZERO).is_ok()
            }
            Err(_) => false,
        }
    }
}

/// The event ids the graph's doorbells carry.
const SENT: EventId = EventId::new(0);
const ATTACHED: EventId = EventId::new(1);

/// The longest a [`Waiter`] blocks without a ring.
pub const TICK: Duration = Duration::from_secs(1);

/// How long [`Waiter::wait_for`] polls, yielding the CPU between polls,
/// before it sleeps, in a process that may run on more than one CPU: an
/// answer from another CPU within this time is taken without a wake-up
/// (the kernel's wake-up of a sleeping process across CPUs is most of an
/// event-driven round trip on a virtual machine; `launch ipc-bench`
/// measures both, docs/graph.md has the figures). A process pinned to
/// one CPU sleeps at once: the partner it waits for shares that CPU (the
/// graph's simulator and actors on a 2-CPU machine), and polling only
/// delayed it. A process without messages for this long sleeps, so an
/// idle graph still uses no CPU.
pub const SPIN: Duration = Duration::from_micros(100);

/// What an [`Inbox`] heard since it was last drained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Rang {
    /// A message was sent.
    pub sent: bool,
    /// A sender attached (its notifier was created).
    pub attached: bool,
}

/// The sending side of a doorbell: rung after each message.
pub struct Bell {
    notifier: Notifier<ipc::Service>,
    _service: EventService<ipc::Service>,
}

impl std::fmt::Debug for Bell {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bell").finish_non_exhaustive()
    }
}

impl Bell {
    /// Wakes every receiver waiting on this doorbell. A receiver that
    /// has not drained its inbox for long is already awake to come, so a
    /// full buffer is no loss, and a receiver gone is none either.
    pub fn ring(&self) {
        let _ = self.notifier.notify_with_custom_event_id(SENT);
    }
}

/// The receiving side of a doorbell.
pub struct Inbox {
    listener: Listener<ipc::Service>,
    _service: EventService<ipc::Service>,
}

impl std::fmt::Debug for Inbox {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Inbox").finish_non_exhaustive()
    }
}

impl Inbox {
    /// What was heard since the last drain; does not block. Drain an inbox
    /// before the messages it announces, so a message sent after the drain
    /// rings again.
    pub fn drain(&self) -> Rang {
        let mut rang = Rang::default();
        let _ = self.listener.try_wait(|e| {
            if e.id == SENT {
                rang.sent = true;
            } else if e.id == ATTACHED {
                rang.attached = true;
            }
        });
        rang
    }
}

/// Blocks a process on its inboxes (an iceoryx2 `WaitSet`).
pub struct Waiter {
    waitset: WaitSet<ipc::Service>,
    /// [`SPIN`], or nothing on a single CPU.
    spin: Duration,
}

impl std::fmt::Debug for Waiter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Waiter").finish_non_exhaustive()
    }
}

/// An inbox attached to a [`Waiter`]; detached when dropped.
pub type Attached<'w, 'i> = WaitSetGuard<'w, 'i, ipc::Service>;

impl Waiter {
    pub fn new() -> Result<Self, GraphError> {
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<ipc::Service>()
            .map_err(ipc("waitset"))?;
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        Ok(Self {
            waitset,
            spin: if cpus > 1 { SPIN } else { Duration::ZERO },
        })
    }

    /// Wakes [`Waiter::wait`] when `inbox` is rung, while the guard lives.
    pub fn attach<'w, 'i>(&'w self, inbox: &'i Inbox) -> Result<Attached<'w, 'i>, GraphError> {
        self.waitset
            .attach_notification(&inbox.listener)
            .map_err(ipc("waitset attach"))
    }

    /// [`Waiter::wait`], but first polls `ready` (a subscriber has
    /// samples, say) for up to [`SPIN`], yielding the CPU between polls,
    /// where this process may run on more than one CPU.
    pub fn wait_for(
        &self,
        mut ready: impl FnMut() -> bool,
        timeout: Duration,
    ) -> Result<bool, GraphError> {
        let t0 = std::time::Instant::now();
        while t0.elapsed() < self.spin {
            if ready() {
                return Ok(true);
            }
            std::thread::yield_now();
        }
        self.wait(timeout)
    }

    /// Blocks until an attached inbox is rung or `timeout` passes (drain
    /// the inboxes afterwards); false when the process was asked to stop
    /// (SIGINT or SIGTERM).
    pub fn wait(&self, timeout: Duration) -> Result<bool, GraphError> {
        match self
            .waitset
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout)
        {
            Ok(WaitSetRunResult::TerminationRequest) => Ok(false),
            // Any signal cuts the wait short (SIGCONT after a stop, say);
            // asked again without waiting, the waitset says whether it
            // was SIGINT or SIGTERM (it checks those first).
            Ok(WaitSetRunResult::Interrupt) => Ok(!matches!(
                self.waitset.wait_and_process_once_with_timeout(
                    |_| CallbackProgression::Continue,
                    Duration::ZERO
                ),
                Ok(WaitSetRunResult::TerminationRequest)
            )),
            Ok(_) => Ok(true),
            Err(e) => Err(ipc("waitset wait")(e)),
        }
    }
}

/// One stored transition: an n-step return from `state` and `action`.
#[derive(Debug, Clone, PartialEq)]
pub struct Transition {
    pub state: Vec<f32>,
    pub action: [f32; 2],
    /// The discounted sum of the next m <= n rewards.
    pub reward: f32,
    /// The state m steps on.
    pub next: Vec<f32>,
    /// The bootstrap factor: gamma^m, or 0 when the episode ended at a
    /// terminal state (goal, collision) within those steps (a timeout
    /// bootstraps).
    pub discount: f32,
}

impl Transition {
    /// The transition as it goes to the learner, with its priority.
    pub fn wire(&self, priority: Option<f32>) -> WireTransition<'_> {
        WireTransition {
            state: &self.state,
            action: self.action,
            reward: self.reward,
            discount: self.discount,
            priority,
            next: &self.next,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_iceoryx2_failure_keeps_its_cause() {
        // A service name iceoryx2 refuses (empty).
        let e = ServiceName::new("")
            .map_err(ipc("service name"))
            .unwrap_err();
        assert_eq!(e.to_string(), "iceoryx2 service name");
        let cause = std::error::Error::source(&e).expect("iceoryx2's error as the source");
        assert!(!cause.to_string().is_empty());
        // A name the graph refuses says which and why, without a cause.
        let e = check_run_name("a b").unwrap_err();
        assert!(
            e.to_string().contains("run name \"a b\": use 1-64 letters"),
            "{e}"
        );
        assert!(std::error::Error::source(&e).is_none());
    }

    #[test]
    fn transition_headers_check_the_payload() {
        let h = TransitionHeader {
            version: GRAPH_VERSION,
            actor: 0,
            count: 2,
            obs_dim: 41,
        };
        assert_eq!(h.stride(), 87);
        assert!(h.valid(174));
        assert!(!h.valid(173));
        assert!(
            !TransitionHeader {
                version: GRAPH_VERSION + 1,
                ..h
            }
            .valid(174)
        );
        assert!(!TransitionHeader { count: 0, ..h }.valid(0));
        assert!(
            !TransitionHeader {
                obs_dim: 100_000,
                ..h
            }
            .valid(2 * 200_005)
        );
    }

    #[test]
    fn transitions_round_trip_on_the_wire() {
        let (s, n) = ([1.0, 2.0, 3.0], [4.0, 5.0, 6.0]);
        let t = |priority| WireTransition {
            state: &s,
            action: [0.5, -0.25],
            reward: 1.5,
            discount: 0.97,
            priority,
            next: &n,
        };
        let mut wire = Vec::new();
        t(Some(0.3)).write(&mut wire);
        t(None).write(&mut wire);
        // Written in place, the same floats.
        let mut place = vec![std::mem::MaybeUninit::new(f32::NAN); 2 * stride(3)];
        let (a, b) = place.split_at_mut(stride(3));
        t(Some(0.3)).write_into(a);
        t(None).write_into(b);
        // SAFETY: every element was initialised.
        let place: Vec<f32> = place.iter().map(|x| unsafe { x.assume_init() }).collect();
        assert_eq!(place, wire);
        let h = TransitionHeader {
            version: GRAPH_VERSION,
            actor: 0,
            count: 2,
            obs_dim: 3,
        };
        assert!(h.valid(wire.len()));
        let back: Vec<_> = WireTransition::read(&h, &wire).collect();
        assert_eq!(back, vec![t(Some(0.3)), t(None)]);
        // Out-of-range values are clamped or dropped, never trusted.
        wire[3] = 7.0;
        wire[7] = f32::NAN; // the priority
        let odd = WireTransition::read(&h, &wire).next().unwrap();
        assert_eq!((odd.action[0], odd.priority), (1.0, None));
        // A batch with any value that is not finite, or finite but huge,
        // is refused whole, before it is read.
        wire[7] = 0.3;
        assert!(payload_in_bounds(&wire));
        for poison in [f32::NAN, f32::INFINITY, 3.0e38, -2.0e6] {
            for at in [0, 3, 5, 9] {
                let mut bad = wire.clone();
                bad[at] = poison;
                assert!(!payload_in_bounds(&bad), "{poison} at {at}");
            }
        }
    }

    #[test]
    fn transitions_outside_the_worlds_bounds_are_refused_with_the_field() {
        let enc = crate::encoding::EncodingConfig {
            pedestrians: 1,
            ..Default::default()
        };
        let room = crate::config::ScenarioConfig::room_10x15();
        let b = TransitionBounds::new(&enc, [&room], None, 3);
        // Defaults: 1.2 m/s x 0.1 s of progress, 0.01 + 0.1 + 0.2, and 10.
        let step = 0.12 + 0.01 + 0.1 + 0.2 + 10.0;
        assert!(
            (b.reward() - 3.0 * step * 1.01).abs() < 0.01,
            "{}",
            b.reward()
        );
        let d = enc.dims();
        let state: Vec<f32> = (0..d).map(|i| if i < 36 { 0.5 } else { 0.0 }).collect();
        let t = WireTransition {
            state: &state,
            action: [1.0, -1.0],
            reward: -30.0,
            discount: 0.97,
            priority: Some(2.0),
            next: &state,
        };
        let mut good = Vec::new();
        t.write(&mut good);
        t.write(&mut good);
        assert_eq!(b.check(&good), Ok(()));
        let s = stride(d);
        // (float index within the second transition, value, field named)
        for (at, value, field) in [
            (3, 1.5, "state[3]"),
            (3, f32::NAN, "state[3]"),
            (37, -1.2, "state[37]"),
            (36 + 5 + 2, 3.0e38, "state[43]"),
            (d, 7.0, "action[0]"),
            (d + 1, f32::NAN, "action[1]"),
            (d + 2, 3.0e38, "reward"),
            (d + 2, 1.0e5, "reward"),
            (d + 3, 2.0, "discount"),
            (d + 5 + 40, 1.0e6, "next state[40]"),
        ] {
            let mut bad = good.clone();
            bad[s + at] = value;
            let e = b.check(&bad).unwrap_err();
            assert_eq!((e.transition, e.field.as_str()), (1, field), "{e}");
        }
        // A walker's velocity of 10 m/s against a robot at 1.2 m/s passes,
        // 12 does not.
        let mut fast = good.clone();
        fast[36 + 5 + 2] = 10.0 / 1.2;
        assert_eq!(b.check(&fast), Ok(()));
        fast[36 + 5 + 2] = 12.0 / 1.2 + 1.0;
        assert!(b.check(&fast).is_err());
        // A training file's larger reward widens the bound.
        let big = crate::config::RewardConfig {
            goal: 100.0,
            ..Default::default()
        };
        assert!(TransitionBounds::new(&enc, [&room], Some(&big), 3).reward() > 300.0);
    }

    #[test]
    fn the_shared_memory_root_must_be_this_users_private_folder() {
        use std::os::unix::fs::PermissionsExt;
        let base = std::env::temp_dir().join(format!("td3dwa-shmroot-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&base);
        std::fs::create_dir_all(&base).unwrap();
        let uid = user_id();
        let ok = base.join("ok");
        check_private_dir(&ok, uid).unwrap();
        let mode = std::fs::metadata(&ok).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o700);
        // Made by someone else first: open to all, another owner, a link.
        let open = base.join("open");
        std::fs::create_dir(&open).unwrap();
        std::fs::set_permissions(&open, std::fs::Permissions::from_mode(0o777)).unwrap();
        let e = check_private_dir(&open, uid).unwrap_err().to_string();
        assert!(e.contains("mode 777") && e.contains("open"), "{e}");
        let e = check_private_dir(&ok, uid + 1).unwrap_err().to_string();
        assert!(e.contains(&format!("of user {uid} with mode 700")), "{e}");
        let link = base.join("link");
        std::os::unix::fs::symlink(&ok, &link).unwrap();
        let e = check_private_dir(&link, uid).unwrap_err().to_string();
        assert!(e.contains("not a folder"), "{e}");
        let _ = std::fs::remove_dir_all(&base);
        // The config names the user in its prefix and reads no file.
        let cfg = iceoryx_config().unwrap();
        let prefix = cfg.global.prefix.to_string();
        assert!(prefix.starts_with(&format!("td3dwa{uid}_")), "{prefix}");
    }

    #[test]
    fn run_names_are_checked() {
        assert!(check_run_name("td3-a_1").is_ok());
        for bad in ["", "a/b", "a b", &"x".repeat(65)] {
            assert!(check_run_name(bad).is_err(), "{bad}");
        }
    }
}
