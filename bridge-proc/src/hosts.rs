//! The learner's end's table of remote hosts, without zenoh or iceoryx2:
//! what `bridge-proc serve` runs between its ports, and what the tests
//! drive with hand-made messages and a scripted clock.
//!
//! The serve loop's phases, each a method here:
//!
//! 1. [`HostTable::token`]: a host's liveliness token appeared (it joined:
//!    it gets the latest weights at once, at most once a second) or went;
//! 2. [`HostTable::message`]: one message from a host's queue, decoded,
//!    checked and counted, and what to put on this graph
//!    ([`Forward`]), under the host's remote actor ids;
//! 3. [`HostTable::acks`]: what arrived, to each host, and the hosts gone
//!    silent shown gone (zenoh's lease may never end a stuck link: see
//!    the crate's doc);
//! 4. [`HostTable::report`]: the hosts' figures for `launch status`.

use crate::inbox::Message;
use crate::ledger::Ledger;
use crate::wire;
use common::graph::{
    Admission, EpisodeReport, GRAPH_VERSION, HostEntry, HostsReport, MAX_ACTORS, MAX_HOST_NAME,
    MAX_HOSTS, TransitionHeader, remote_actor,
};
use std::time::{Duration, Instant};

/// A host's weights are put again for it at most this often (a host that
/// drops and declares its token in a loop cannot make the learner's end
/// flood every host with weights).
pub const RESEND_EVERY: Duration = Duration::from_secs(1);

/// One remote host as this end tracks it.
#[derive(Debug)]
struct Host {
    name: String,
    number: u32,
    alive: bool,
    /// Its liveliness token is there (a host shown gone for its silence
    /// may still hold it, and comes back up at its next message).
    token: bool,
    transitions: u64,
    episodes: u64,
    /// Per slot, transitions since the last figures.
    window: [u64; MAX_ACTORS],
    per_actor: [f32; MAX_ACTORS],
    rate: f32,
    report: wire::HostReport,
    heard: Instant,
    /// What its episode reports may claim.
    ledger: Ledger,
    /// Its messages refused (malformed, or reports its transitions do
    /// not cover).
    refused: u64,
    /// Its batch numbers: what it sent that never arrived.
    numbering: wire::Numbering,
    /// When the latest weights were last put again for it.
    weights_resent: Option<Instant>,
    /// Lines about it: when one was last said, and those held back since.
    said: Throttle,
}

/// At most one line a second about one thing (a host whose token comes
/// and goes in a loop would fill the log), with a count of those held
/// back in the next line said.
#[derive(Debug, Clone, Default)]
struct Throttle {
    last: Option<Instant>,
    held: u64,
}

impl Throttle {
    const EVERY: Duration = Duration::from_secs(1);

    /// `line` to say at `now`, or `None` to hold it back.
    fn say(&mut self, line: String, now: Instant) -> Option<String> {
        if self
            .last
            .is_some_and(|t| now.saturating_duration_since(t) < Self::EVERY)
        {
            self.held += 1;
            return None;
        }
        self.last = Some(now);
        let held = std::mem::take(&mut self.held);
        Some(if held > 0 {
            format!("{line} ({held} more such lines since the last, not shown)")
        } else {
            line
        })
    }
}

impl Host {
    fn new(name: &str, number: u32, now: Instant) -> Self {
        Self {
            name: name.to_string(),
            number,
            alive: true,
            token: true,
            transitions: 0,
            episodes: 0,
            window: [0; MAX_ACTORS],
            per_actor: [0.0; MAX_ACTORS],
            rate: 0.0,
            report: wire::HostReport::default(),
            heard: now,
            ledger: Ledger::default(),
            refused: 0,
            numbering: wire::Numbering::default(),
            weights_resent: None,
            said: Throttle::default(),
        }
    }

    /// Whether to put the latest weights for it now (and notes it).
    fn resend(&mut self, now: Instant) -> bool {
        let due = self
            .weights_resent
            .is_none_or(|t| now.saturating_duration_since(t) >= RESEND_EVERY);
        if due {
            self.weights_resent = Some(now);
        }
        due
    }
}

/// A token that came or went.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Token {
    Appeared,
    Went,
}

/// What a token or a message calls for besides what it forwards.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Heard {
    /// A line for the log.
    pub say: Option<String>,
    /// Put the latest weights again (the host joined, or is heard again
    /// after it was shown gone).
    pub send_weights: bool,
}

/// What a host's message puts on this graph.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Forward<'a> {
    /// A batch under the host's remote actor id.
    Transitions {
        header: TransitionHeader,
        floats: &'a [f32],
    },
    /// An episode its transitions paid for, under its remote actor id.
    Episode(EpisodeReport),
    /// The host's own figures: nothing to forward.
    Nothing,
}

/// Why a message was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refused {
    #[error("no host of that name has joined")]
    Stranger,
    #[error(transparent)]
    Wire(#[from] wire::WireError),
    #[error("slot {0} (at most {MAX_ACTORS} per host)")]
    Slot(u32),
    #[error("episode report: {0}")]
    Episode(String),
    #[error("unknown message kind {0:?}")]
    Kind(String),
    #[error("observations of {got} floats, the run's are {want}")]
    ObsDim { got: u32, want: usize },
    #[error("transitions out of the run's bounds: {0}")]
    OutOfBounds(#[from] common::graph::OutOfBounds),
}

/// An acknowledgement for one host.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AckFor {
    pub host: String,
    pub ack: wire::Ack,
}

/// The remote hosts by name; numbers from 1 in the order they first
/// appeared, kept when a host goes and comes back, and never given twice,
/// so actor ids stay apart.
#[derive(Debug)]
pub struct HostTable {
    hosts: Vec<Host>,
    next_number: u32,
    /// Messages refused, all hosts together.
    refused: u64,
    /// The floats of the last batch decoded.
    floats: Vec<f32>,
    /// What a message must pass before it is forwarded or credited.
    admission: Admission,
    /// Lines about names refused.
    refusals_said: Throttle,
}

impl HostTable {
    /// A table admitting what `admission` allows.
    pub fn new(admission: Admission) -> Self {
        Self {
            hosts: Vec::new(),
            next_number: 1,
            refused: 0,
            floats: Vec::new(),
            admission,
            refusals_said: Throttle::default(),
        }
    }

    /// Messages refused so far, all hosts together.
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// Counts a message of `name`'s refused after it was taken (it could
    /// not be put on this graph).
    pub fn refuse(&mut self, name: &str) {
        self.refused += 1;
        if let Some(h) = self.hosts.iter_mut().find(|h| h.name == name) {
            h.refused += 1;
        }
    }

    /// A host whose token appeared: known, or added (a gone host's entry
    /// makes room when the table is full).
    fn get_or_add(&mut self, name: &str, now: Instant) -> Option<&mut Host> {
        if let Some(i) = self.hosts.iter().position(|h| h.name == name) {
            return Some(&mut self.hosts[i]);
        }
        if crate::check_host_name(name).is_err()
            || self.next_number > common::graph::MAX_HOST_NUMBER
        {
            return None;
        }
        if self.hosts.len() >= MAX_HOSTS {
            let gone = self.hosts.iter().position(|h| !h.alive)?;
            self.hosts.remove(gone);
        }
        self.hosts.push(Host::new(name, self.next_number, now));
        self.next_number += 1;
        self.hosts.last_mut()
    }

    /// The token of host `name` appeared or went.
    pub fn token(&mut self, name: &str, token: Token, now: Instant) -> Heard {
        let Some(h) = self.get_or_add(name, now) else {
            let line = format!(
                "host {name:?} refused (a bad name, {MAX_HOSTS} hosts alive already, or the run's host numbers used up)"
            );
            return Heard {
                say: self.refusals_said.say(line, now),
                send_weights: false,
            };
        };
        h.heard = now;
        match token {
            Token::Appeared => {
                if !h.token {
                    // Joined again: perhaps from a fresh folder, its
                    // episodes numbered from 0 again.
                    h.ledger.rejoined();
                }
                h.alive = true;
                h.token = true;
                let line = format!("host {name} (number {}) joined", h.number);
                Heard {
                    say: h.said.say(line, now),
                    send_weights: h.resend(now),
                }
            }
            Token::Went => {
                h.alive = false;
                h.token = false;
                Heard {
                    say: h.said.say(format!("host {name} gone"), now),
                    send_weights: false,
                }
            }
        }
    }

    /// A message from host `name`'s queue: what to forward, or why it was
    /// refused (counted for the host, and in [`Self::refused`]). `heard`
    /// says what else it calls for, refused or not.
    pub fn message(
        &mut self,
        name: &str,
        message: &Message,
        now: Instant,
        heard: &mut Heard,
    ) -> Result<Forward<'_>, Refused> {
        *heard = Heard::default();
        let Some(i) = self.hosts.iter().position(|h| h.name == name) else {
            self.refused += 1;
            return Err(Refused::Stranger);
        };
        let h = &mut self.hosts[i];
        h.heard = now;
        if !h.alive && h.token {
            // Shown gone for its silence, with its token still there: it is
            // up again, and gets the latest weights.
            h.alive = true;
            *heard = Heard {
                say: h.said.say(format!("host {name} heard again"), now),
                send_weights: h.resend(now),
            };
        }
        let outcome = Self::take(h, &mut self.floats, &self.admission, message);
        if outcome.is_err() {
            self.refused += 1;
            h.refused += 1;
        }
        outcome.map(|f| match f {
            Taken::Transitions(header) => Forward::Transitions {
                header,
                floats: &self.floats,
            },
            Taken::Episode(e) => Forward::Episode(e),
            Taken::Nothing => Forward::Nothing,
        })
    }

    fn take(
        h: &mut Host,
        floats: &mut Vec<f32>,
        admission: &Admission,
        message: &Message,
    ) -> Result<Taken, Refused> {
        let bytes = &message.bytes;
        match message.what.as_str() {
            "transitions" => {
                let (seq, mut header) = wire::decode_transitions(bytes, floats)?;
                let slot = header.actor;
                if slot as usize >= MAX_ACTORS {
                    return Err(Refused::Slot(slot));
                }
                // The learner's own check, before anything is credited:
                // a batch it would refuse buys no episode.
                if header.obs_dim as usize != admission.obs_dim {
                    return Err(Refused::ObsDim {
                        got: header.obs_dim,
                        want: admission.obs_dim,
                    });
                }
                admission.bounds.check(floats)?;
                header.actor = remote_actor(h.number, slot).ok_or(Refused::Slot(slot))?;
                h.numbering.arrived(seq, header.count);
                h.transitions += header.count as u64;
                h.window[slot as usize] += header.count as u64;
                h.ledger.transitions(slot as usize, header.count);
                Ok(Taken::Transitions(header))
            }
            "episodes" => {
                let mut e = wire::decode_episode(bytes)?;
                h.ledger
                    .episode(e.actor as usize, &e, admission.min_goal_steps)
                    .map_err(Refused::Episode)?;
                e.actor = remote_actor(h.number, e.actor).ok_or(Refused::Slot(e.actor))?;
                h.episodes += 1;
                Ok(Taken::Episode(e))
            }
            "report" => {
                h.report = wire::decode_report(bytes)?;
                h.numbering.reported(h.report.sent);
                Ok(Taken::Nothing)
            }
            other => Err(Refused::Kind(other.to_string())),
        }
    }

    /// What arrived, for each host up; before its first batch too (a host
    /// that hears nothing sends nothing). A host not heard for `silence`
    /// is shown gone instead, and named in the second list.
    pub fn acks(&mut self, now: Instant, silence: Duration) -> (Vec<AckFor>, Vec<String>) {
        let (mut acks, mut silent) = (Vec::new(), Vec::new());
        for h in self.hosts.iter_mut().filter(|h| h.alive) {
            if now.saturating_duration_since(h.heard) >= silence {
                h.alive = false;
                silent.push(h.name.clone());
                continue;
            }
            acks.push(AckFor {
                host: h.name.clone(),
                ack: wire::Ack {
                    version: GRAPH_VERSION,
                    expected: h.numbering.expected().unwrap_or(0),
                },
            });
        }
        (acks, silent)
    }

    /// The figures, with rates over the `elapsed` seconds since the last;
    /// `queues` gives each host's messages dropped so far at its queue
    /// (full, and over its rate).
    pub fn report(
        &mut self,
        elapsed: f32,
        now: Instant,
        queues: impl Fn(&str) -> (u64, u64),
    ) -> HostsReport {
        let mut r = HostsReport {
            version: GRAPH_VERSION,
            count: self.hosts.len() as u32,
            ..Default::default()
        };
        for (h, e) in self.hosts.iter_mut().zip(r.hosts.iter_mut()) {
            for (rate, n) in h.per_actor.iter_mut().zip(h.window.iter_mut()) {
                *rate = *n as f32 / elapsed;
                *n = 0;
            }
            h.rate = h.per_actor.iter().sum();
            let (queue_dropped, over_rate) = queues(&h.name);
            let mut name = [0u8; MAX_HOST_NAME];
            let n = h.name.len().min(MAX_HOST_NAME);
            name[..n].copy_from_slice(&h.name.as_bytes()[..n]);
            *e = HostEntry {
                name,
                host: h.number,
                alive: h.alive as u32,
                actors: h.per_actor.iter().filter(|r| **r > 0.0).count() as u32,
                transitions_per_s: h.rate,
                transitions: h.transitions,
                sent: h.report.sent,
                dropped: h.report.dropped,
                episodes: h.episodes,
                weights_version: h.report.weights_version,
                silent_s: now.saturating_duration_since(h.heard).as_secs_f32(),
                per_actor: h.per_actor,
                refused: h.refused,
                queue_dropped,
                over_rate,
                lost: h.numbering.lost,
            };
        }
        r
    }
}

/// What [`HostTable::take`] took, before the floats are lent out.
enum Taken {
    Transitions(TransitionHeader),
    Episode(EpisodeReport),
    Nothing,
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::graph::stride;

    /// A run of a small encoding (6 floats an observation) in
    /// `room-10x15`.
    fn admission() -> Admission {
        let t = common::graph::TransitionSettings {
            encoding: common::encoding::EncodingConfig {
                sectors: 1,
                pedestrians: 0,
                ..Default::default()
            },
            reward: None,
            n_step: 3,
        };
        Admission::new(&t, &common::config::ScenarioConfig::room_10x15())
    }

    fn table() -> HostTable {
        HostTable::new(admission())
    }

    const OBS: u32 = 6;

    fn msg(what: &str, bytes: Vec<u8>) -> Message {
        Message {
            what: what.into(),
            bytes,
        }
    }

    /// Batch `seq` of `count` transitions of [`OBS`] floats from `slot`.
    fn batch(seq: u64, slot: u32, count: u32) -> Message {
        batch_of(seq, slot, count, OBS, 0.5)
    }

    /// Batch `seq` of `count` transitions of `obs_dim` floats, each
    /// `value`, from `slot`.
    fn batch_of(seq: u64, slot: u32, count: u32, obs_dim: u32, value: f32) -> Message {
        let h = TransitionHeader {
            version: GRAPH_VERSION,
            actor: slot,
            count,
            obs_dim,
        };
        let data = vec![value; count as usize * stride(obs_dim as usize)];
        msg("transitions", wire::encode_transitions(seq, &h, &data))
    }

    /// A goal of `steps` on `slot`.
    fn episode(slot: u32, episode: u64, steps: u32) -> Message {
        ended(slot, episode, steps, common::graph::Outcome::Goal)
    }

    fn ended(slot: u32, episode: u64, steps: u32, outcome: common::graph::Outcome) -> Message {
        msg(
            "episodes",
            wire::encode_episode(&EpisodeReport {
                version: GRAPH_VERSION,
                actor: slot,
                episode,
                outcome: outcome.code(),
                steps,
                return_: 1.0,
                epsilon: 0.5,
                weights_version: 1,
            }),
        )
    }

    fn take<'a>(
        t: &'a mut HostTable,
        name: &str,
        m: &Message,
        now: Instant,
    ) -> Result<Forward<'a>, Refused> {
        t.message(name, m, now, &mut Heard::default())
    }

    #[test]
    fn host_numbers_never_wrap_into_local_actor_ids() {
        let now = Instant::now();
        let mut t = table();
        // Names cycled through the table: each new name a new number, the
        // gone ones making room.
        for i in 0..40 {
            t.token(&format!("h{i}"), Token::Appeared, now);
            assert_eq!(t.hosts.last().unwrap().number, i + 1);
            t.token(&format!("h{i}"), Token::Went, now);
        }
        t.next_number = common::graph::MAX_HOST_NUMBER;
        assert!(
            t.token("last", Token::Appeared, now)
                .say
                .unwrap()
                .contains("joined")
        );
        let last = t.hosts.last().unwrap().number;
        let id = remote_actor(last, 0xffff).unwrap();
        assert!(id >= 1 << 16, "{id:#x} is a local actor's id");
        let refused = t.token("one-more", Token::Appeared, now);
        assert!(refused.say.unwrap().contains("refused") && !refused.send_weights);
        // A second later: lines about the same host are not held back.
        let later = now + Duration::from_secs(2);
        assert!(
            t.token("last", Token::Appeared, later)
                .say
                .unwrap()
                .contains("joined")
        );
        assert!(
            t.token("bad name!", Token::Appeared, later)
                .say
                .unwrap()
                .contains("refused")
        );
        assert_eq!(remote_actor(0x1_0000, 3), None);
        assert_eq!(remote_actor(0, 3), None);
    }

    #[test]
    fn batches_go_on_under_the_hosts_actor_ids_and_bad_ones_are_refused_and_counted() {
        let now = Instant::now();
        let mut t = table();
        // Before its token: a stranger.
        assert_eq!(
            take(&mut t, "a", &batch(0, 0, 2), now),
            Err(Refused::Stranger)
        );
        t.token("a", Token::Appeared, now);
        t.token("b", Token::Appeared, now);
        match take(&mut t, "b", &batch(0, 3, 2), now).unwrap() {
            Forward::Transitions { header, floats } => {
                assert_eq!(header.actor, remote_actor(2, 3).unwrap());
                assert_eq!((header.count, floats.len()), (2, 2 * stride(OBS as usize)));
            }
            other => panic!("{other:?}"),
        }
        let slot = batch(2, MAX_ACTORS as u32, 1);
        assert_eq!(
            take(&mut t, "b", &slot, now),
            Err(Refused::Slot(MAX_ACTORS as u32))
        );
        let mut cut = batch(2, 0, 1);
        cut.bytes.truncate(cut.bytes.len() - 4);
        assert!(matches!(
            take(&mut t, "b", &cut, now),
            Err(Refused::Wire(_))
        ));
        let odd = msg("weights", vec![0; 8]);
        assert_eq!(
            take(&mut t, "b", &odd, now),
            Err(Refused::Kind("weights".into()))
        );
        // Batch 2 never came: 2 of b's transitions are lost by the time
        // batch 4 arrives.
        take(&mut t, "b", &batch(4, 3, 1), now).unwrap();
        assert_eq!(t.refused(), 4);
        let r = t.report(1.0, now, |h| if h == "b" { (7, 9) } else { (0, 0) });
        assert_eq!(r.count, 2);
        let b = r.hosts[1];
        assert_eq!((b.host, b.transitions, b.refused, b.lost), (2, 3, 3, 2));
        assert_eq!(
            (b.queue_dropped, b.over_rate, b.actors, b.per_actor[3]),
            (7, 9, 1, 3.0)
        );
        assert_eq!((r.hosts[0].refused, r.hosts[0].transitions), (0, 0));
        // The window starts over.
        assert_eq!(t.report(1.0, now, |_| (0, 0)).hosts[1].per_actor[3], 0.0);
    }

    #[test]
    fn episodes_pass_only_when_transitions_paid_for_them_and_a_rejoin_numbers_anew() {
        let now = Instant::now();
        let mut t = table();
        t.token("a", Token::Appeared, now);
        // An episode far longer than anything sent.
        let forged = take(&mut t, "a", &episode(0, 1, 5000), now);
        assert!(matches!(forged, Err(Refused::Episode(_))), "{forged:?}");
        for seq in 0..4 {
            take(&mut t, "a", &batch(seq * 50, 0, 50), now).unwrap();
        }
        match take(&mut t, "a", &episode(0, 1, 200), now).unwrap() {
            Forward::Episode(e) => {
                assert_eq!((e.actor, e.episode), (remote_actor(1, 0).unwrap(), 1))
            }
            other => panic!("{other:?}"),
        }
        // The same number again is refused, until the host joins anew.
        take(&mut t, "a", &batch(200, 0, 10), now).unwrap();
        let short = ended(0, 1, 5, common::graph::Outcome::Collision);
        assert!(take(&mut t, "a", &short, now).is_err());
        t.token("a", Token::Went, now);
        t.token("a", Token::Appeared, now);
        assert!(matches!(
            take(&mut t, "a", &short, now),
            Ok(Forward::Episode(_))
        ));
        assert_eq!(t.report(1.0, now, |_| (0, 0)).hosts[0].episodes, 2);
    }

    /// Batches the learner would refuse (another observation size, a
    /// value out of the run's bounds) are refused here, before they are
    /// credited: they buy no episode, and a one-step goal buys none.
    #[test]
    fn batches_the_learner_would_refuse_buy_no_episode() {
        let now = Instant::now();
        let mut t = table();
        t.token("a", Token::Appeared, now);
        let wrong = take(&mut t, "a", &batch_of(0, 0, 64, OBS + 1, 0.5), now);
        assert_eq!(
            wrong,
            Err(Refused::ObsDim {
                got: OBS + 1,
                want: OBS as usize
            })
        );
        let far = take(&mut t, "a", &batch_of(64, 0, 64, OBS, 50.0), now);
        assert!(matches!(far, Err(Refused::OutOfBounds(_))), "{far:?}");
        assert!(
            far.unwrap_err().to_string().contains("state[0] = 50"),
            "names the field"
        );
        // Nothing was credited: an episode of more than the unpaid
        // allowance is refused, and a one-step goal whatever the credit.
        assert!(take(&mut t, "a", &episode(0, 1, 100), now).is_err());
        take(&mut t, "a", &batch(128, 0, 64), now).unwrap();
        let goal = take(&mut t, "a", &episode(0, 2, 1), now);
        assert!(
            matches!(&goal, Err(Refused::Episode(why)) if why.contains("at least")),
            "{goal:?}"
        );
        assert!(take(&mut t, "a", &episode(0, 3, 100), now).is_ok());
        assert_eq!(t.refused(), 4);
    }

    /// A host whose token comes and goes in a loop gets at most one line
    /// a second in the log, the next saying how many were held back; so
    /// does a flood of refused names; another host's lines are its own.
    #[test]
    fn a_flapping_token_gets_a_line_a_second() {
        let now = Instant::now();
        let mut t = table();
        let mut lines = Vec::new();
        for k in 0..1000 {
            let token = if k % 2 == 0 {
                Token::Appeared
            } else {
                Token::Went
            };
            lines.extend(t.token("a", token, now).say);
            lines.extend(t.token(&format!("bad name {k}"), Token::Appeared, now).say);
        }
        assert_eq!(lines.len(), 2, "{lines:?}");
        assert!(
            t.token("b", Token::Appeared, now)
                .say
                .unwrap()
                .contains("host b")
        );
        let later = now + Duration::from_secs(1);
        let next = t.token("a", Token::Appeared, later).say.unwrap();
        assert!(next.contains("999 more such lines"), "{next}");
        let refused = t.token("bad!", Token::Appeared, later).say.unwrap();
        assert!(refused.contains("999 more such lines"), "{refused}");
        // The table still knows the host's state: it is up.
        assert!(t.hosts.iter().find(|h| h.name == "a").unwrap().alive);
    }

    #[test]
    fn weights_go_again_on_joining_at_most_once_a_second_and_to_a_host_heard_after_silence() {
        let t0 = Instant::now();
        let silence = Duration::from_secs(5);
        let mut t = table();
        assert!(t.token("a", Token::Appeared, t0).send_weights);
        // A token dropped and declared in a loop.
        t.token("a", Token::Went, t0);
        assert!(
            !t.token("a", Token::Appeared, t0 + RESEND_EVERY / 2)
                .send_weights
        );
        t.token("a", Token::Went, t0);
        assert!(
            t.token("a", Token::Appeared, t0 + RESEND_EVERY)
                .send_weights
        );
        t.token("b", Token::Appeared, t0);
        // Acks to both, before any batch too.
        let (acks, silent) = t.acks(t0 + Duration::from_secs(2), silence);
        assert_eq!(
            acks.iter().map(|a| a.ack.expected).collect::<Vec<_>>(),
            [0, 0]
        );
        assert!(silent.is_empty());
        // b keeps talking, a falls silent: shown gone, no ack for it.
        let b_said = t0 + Duration::from_secs(4);
        take(&mut t, "b", &batch(0, 0, 3), b_said).unwrap();
        let (acks, silent) = t.acks(t0 + Duration::from_secs(7), silence);
        assert_eq!(silent, ["a"]);
        assert_eq!(
            acks,
            [AckFor {
                host: "b".into(),
                ack: wire::Ack {
                    version: GRAPH_VERSION,
                    expected: 3
                }
            }]
        );
        let r = t.report(1.0, t0 + Duration::from_secs(7), |_| (0, 0));
        assert_eq!((r.hosts[0].alive, r.hosts[0].silent_s), (0, 6.0));
        // Its next message brings it back, with the weights.
        let mut heard = Heard::default();
        t.message(
            "a",
            &batch(0, 0, 1),
            t0 + Duration::from_secs(8),
            &mut heard,
        )
        .unwrap();
        assert_eq!(heard.say.as_deref(), Some("host a heard again"));
        assert!(heard.send_weights);
        let (acks, _) = t.acks(t0 + Duration::from_secs(8), silence);
        assert_eq!(acks.len(), 2);
        // A host whose token went is not brought back by a message.
        t.token("b", Token::Went, t0 + Duration::from_secs(8));
        let mut heard = Heard::default();
        let _ = t.message(
            "b",
            &batch(3, 0, 1),
            t0 + Duration::from_secs(9),
            &mut heard,
        );
        assert!(!heard.send_weights);
        assert_eq!(t.acks(t0 + Duration::from_secs(9), silence).0.len(), 1);
    }
}
