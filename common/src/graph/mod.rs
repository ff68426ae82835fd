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

mod admission;
mod bell;
mod names;
mod wire;

pub use admission::*;
use bell::ATTACHED;
pub use bell::*;
pub use names::*;
pub use wire::*;

use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event::PortFactory as EventService;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSub;
use iceoryx2::service::port_factory::request_response::PortFactory as ReqResp;
use iceoryx2::waitset::{WaitSet, WaitSetGuard, WaitSetRunResult};
use std::time::Duration;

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

/// A publish-subscribe service's settings: every process opens a
/// service with the same, from the table below.
#[derive(Debug, Clone, Copy)]
struct Limits {
    /// Samples a subscriber that arrives late gets at once (`None`:
    /// iceoryx2's default, none).
    history: Option<usize>,
    /// Samples each subscriber's queue holds.
    buffer: usize,
    /// Samples a subscriber may hold at once (`None`: iceoryx2's default).
    borrowed: Option<usize>,
    publishers: usize,
    subscribers: usize,
    nodes: usize,
}

impl Limits {
    fn apply<P, H>(
        self,
        builder: iceoryx2::service::builder::publish_subscribe::Builder<P, H, ipc::Service>,
    ) -> iceoryx2::service::builder::publish_subscribe::Builder<P, H, ipc::Service>
    where
        P: std::fmt::Debug + iceoryx2::prelude::IceoryxSend + ?Sized,
        H: std::fmt::Debug + ZeroCopySend,
    {
        let mut b = builder
            .subscriber_max_buffer_size(self.buffer)
            .max_publishers(self.publishers)
            .max_subscribers(self.subscribers)
            .max_nodes(self.nodes);
        if let Some(n) = self.history {
            b = b.history_size(n);
        }
        if let Some(n) = self.borrowed {
            b = b.subscriber_max_borrowed_samples(n);
        }
        b
    }
}

/// `obs`.
const OBS: Limits = Limits {
    history: Some(1),
    buffer: 4,
    borrowed: None,
    publishers: 1,
    subscribers: 4,
    nodes: 8,
};

/// `map`.
const MAP: Limits = Limits {
    history: Some(1),
    buffer: 4,
    borrowed: None,
    publishers: 1,
    subscribers: 4,
    nodes: 8,
};

/// `cmd`.
const CMD: Limits = Limits {
    history: None,
    buffer: 4,
    borrowed: None,
    publishers: 4,
    subscribers: 1,
    nodes: 8,
};

/// `transitions`. The actors, and a bridge for the remote ones.
const TRANSITIONS: Limits = Limits {
    history: None,
    buffer: 256,
    borrowed: Some(2),
    publishers: MAX_SLOTS + 1,
    subscribers: 1,
    nodes: MAX_ACTORS + 8,
};

/// `weights`.
const WEIGHTS: Limits = Limits {
    history: Some(1),
    buffer: 1,
    borrowed: Some(1),
    publishers: 1,
    subscribers: MAX_ACTORS + 2,
    nodes: MAX_ACTORS + 8,
};

/// `episodes`.
const EPISODES: Limits = Limits {
    history: None,
    buffer: 256,
    borrowed: None,
    publishers: MAX_SLOTS + 1,
    subscribers: 4,
    nodes: MAX_ACTORS + 8,
};

/// `stats`.
const STATS: Limits = Limits {
    history: Some(1),
    buffer: 4,
    borrowed: None,
    publishers: 1,
    subscribers: 4,
    nodes: MAX_ACTORS + 8,
};

/// `results`.
const RESULTS: Limits = Limits {
    history: None,
    buffer: 256,
    borrowed: None,
    publishers: 1,
    subscribers: MAX_SLOTS + 4,
    nodes: MAX_ACTORS + 8,
};

/// `hosts`.
const HOSTS: Limits = Limits {
    history: Some(1),
    buffer: 2,
    borrowed: None,
    publishers: 1,
    subscribers: 4,
    nodes: MAX_ACTORS + 8,
};

/// `plans`.
const PLANS: Limits = Limits {
    history: None,
    buffer: 256,
    borrowed: None,
    publishers: MAX_SLOTS,
    subscribers: 2,
    nodes: MAX_ACTORS + 8,
};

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
        let builder = self
            .node
            .service_builder(&name)
            .publish_subscribe::<Observation>();
        OBS.apply(builder)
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
        let builder = self
            .node
            .service_builder(&name)
            .publish_subscribe::<[WireObstacle]>()
            .user_header::<MapHeader>();
        MAP.apply(builder)
            .open_or_create()
            .map_err(ipc(format!("service {name}")))
    }

    pub fn cmd(&self, slot: usize) -> Result<PubSub<ipc::Service, Command, ()>, GraphError> {
        let name = self.name(&format!("slot/{slot}/cmd"))?;
        let builder = self
            .node
            .service_builder(&name)
            .publish_subscribe::<Command>();
        CMD.apply(builder)
            .open_or_create()
            .map_err(ipc(format!("service {name}")))
    }

    pub fn transitions(&self) -> Result<PubSub<ipc::Service, [f32], TransitionHeader>, GraphError> {
        let name = self.name("transitions")?;
        let builder = self
            .node
            .service_builder(&name)
            .publish_subscribe::<[f32]>()
            .user_header::<TransitionHeader>();
        TRANSITIONS
            .apply(builder)
            .open_or_create()
            .map_err(ipc(format!("service {name}")))
    }

    pub fn weights(&self) -> Result<PubSub<ipc::Service, [u8], WeightsHeader>, GraphError> {
        let name = self.name("weights")?;
        let builder = self
            .node
            .service_builder(&name)
            .publish_subscribe::<[u8]>()
            .user_header::<WeightsHeader>();
        WEIGHTS
            .apply(builder)
            .open_or_create()
            .map_err(ipc(format!("service {name}")))
    }

    pub fn episodes(&self) -> Result<PubSub<ipc::Service, EpisodeReport, ()>, GraphError> {
        let name = self.name("episodes")?;
        let builder = self
            .node
            .service_builder(&name)
            .publish_subscribe::<EpisodeReport>();
        EPISODES
            .apply(builder)
            .open_or_create()
            .map_err(ipc(format!("service {name}")))
    }

    pub fn stats(&self) -> Result<PubSub<ipc::Service, LearnerStats, ()>, GraphError> {
        let name = self.name("stats")?;
        let builder = self
            .node
            .service_builder(&name)
            .publish_subscribe::<LearnerStats>();
        STATS
            .apply(builder)
            .open_or_create()
            .map_err(ipc(format!("service {name}")))
    }

    pub fn results(&self) -> Result<PubSub<ipc::Service, EpisodeSummary, ()>, GraphError> {
        let name = self.name("results")?;
        let builder = self
            .node
            .service_builder(&name)
            .publish_subscribe::<EpisodeSummary>();
        RESULTS
            .apply(builder)
            .open_or_create()
            .map_err(ipc(format!("service {name}")))
    }

    pub fn hosts(&self) -> Result<PubSub<ipc::Service, HostsReport, ()>, GraphError> {
        let name = self.name("hosts")?;
        let builder = self
            .node
            .service_builder(&name)
            .publish_subscribe::<HostsReport>();
        HOSTS
            .apply(builder)
            .open_or_create()
            .map_err(ipc(format!("service {name}")))
    }

    pub fn plans(&self) -> Result<PubSub<ipc::Service, [f32], PlanHeader>, GraphError> {
        let name = self.name("plans")?;
        let builder = self
            .node
            .service_builder(&name)
            .publish_subscribe::<[f32]>()
            .user_header::<PlanHeader>();
        PLANS
            .apply(builder)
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

#[cfg(test)]
mod tests {
    use super::names::{check_private_dir, user_id};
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
