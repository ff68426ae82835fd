//! What crosses the graph: the step loop's observations, maps and
//! commands ([`step`]), the headers of messages without a fixed size, the
//! figures the processes publish, and transitions on the wire. One
//! version, [`GRAPH_VERSION`], covers them all.

use super::*;

pub mod step;
pub use step::*;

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
    /// [`Outcome`] as its code.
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
    /// [`Outcome`] as its code.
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
