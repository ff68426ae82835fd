//! The bridge between hosts: actors on other machines feed the learner
//! over zenoh, and its weights reach them back.
//!
//! ```text
//!  learner's host                                   a joining host
//!  learner-proc <-transitions- bridge-proc serve <=zenoh/TCP=> bridge-proc join <-transitions- actors <-> sim-proc
//!               -weights-----> (router, listens)               (client)        -weights------>
//!  launch       <-episodes----                                                 <-episodes-----
//! ```
//!
//! Observations and commands stay in each host's shared memory; only
//! transition batches (with their priorities), finished episodes and a
//! once-a-second report cross, and the weights come back. Each travels as
//! the graph's own layout in bytes ([`wire`]) under a zenoh key of the
//! run ([`keys`]). The learner's end gives each host a number and
//! publishes its batches and episodes under actor ids
//! `common::graph::remote_actor(host, slot)`.
//!
//! Why zenoh directly and not iceoryx2's own link (`iceoryx2-link` and
//! `iceoryx2-link-tunnel` over `iceoryx2-integrations-zenoh-link-carrier`,
//! 0.10): the tunnel mirrors whole services as they are, and for this
//! graph that falls short on three points. A service mirrored on the
//! other side is created with the local system's default settings, so a
//! joining host's `weights` could lack the history that gives a late
//! actor the latest at once. Samples cross as the bytes they are, with no
//! origin, so the learner could not tell one host's actors from another's
//! (both number their slots from 0) nor list hosts. And what cannot be
//! delivered is dropped with a log line, not counted. The bridge is a few
//! hundred lines over zenoh's publishers, subscribers, liveliness tokens
//! and a queryable.
//!
//! Faults, and what the ends do:
//! - A joining host that dies: its liveliness token goes with its session
//!   (at once when its socket closes, within the 3-s lease otherwise) and
//!   the learner's end marks it gone. Nothing on the learner's host waits
//!   for it.
//! - A host that joins, or comes back: the learner's end sees its token
//!   appear and publishes the latest weights again, so it has them at
//!   once.
//! - The network drops: the joining host's actors go on with the weights
//!   they hold; its bridge sees no learner matching its publisher, or
//!   hears no acknowledgement for [`join::SILENCE`], and drops each batch,
//!   counting it (nothing queues), and delivers again once the learner
//!   answers. The learner's end shows a host it has not heard for as long
//!   gone. Neither end waits for zenoh to notice: over TLS a zenoh link
//!   whose writer is stuck on a dead peer cannot close (its close takes
//!   the writer's lock), so its lease runs out and nothing happens.
//! - A slow link: the host keeps at most a window of unacknowledged
//!   transitions in flight, twice what the learner acknowledged in the
//!   last second (`join::Window`), and drops the rest, counted. So the
//!   link's buffers never hold minutes of batches that the weights and
//!   zenoh's keep-alives would queue behind.
//! - Each batch is numbered, so the learner's end counts what was sent
//!   and never arrived (`wire::Numbering`).

pub mod cli;
pub mod hosts;
pub mod inbox;
pub mod join;
pub mod ledger;
pub mod serve;
pub mod session;
pub mod wire;

/// The zenoh keys of a run.
pub mod keys {
    /// The learner's weights publications.
    pub fn weights(run: &str) -> String {
        format!("td3dwa/{run}/weights")
    }
    /// The run's settings, answered by the learner's end: what a joining
    /// host's simulator and actors need.
    pub fn config(run: &str) -> String {
        format!("td3dwa/{run}/config")
    }
    /// A host's liveliness token.
    pub fn host(run: &str, host: &str) -> String {
        format!("td3dwa/{run}/host/{host}")
    }
    /// What the learner's end tells one host of what arrived from it
    /// (`wire::Ack`), a few times a second.
    pub fn ack(run: &str, host: &str) -> String {
        format!("td3dwa/{run}/ack/{host}")
    }
    /// All hosts' tokens.
    pub fn hosts(run: &str) -> String {
        format!("td3dwa/{run}/host/*")
    }
    /// What a host sends: `.../host/<host>/{transitions,episodes,report}`.
    pub fn from_host(run: &str, host: &str, what: &str) -> String {
        format!("td3dwa/{run}/host/{host}/{what}")
    }
    /// Everything hosts send.
    pub fn from_hosts(run: &str) -> String {
        format!("td3dwa/{run}/host/*/*")
    }
    /// The host and the kind of a key under [`from_hosts`].
    pub fn parse_from_host<'a>(run: &str, key: &'a str) -> Option<(&'a str, &'a str)> {
        let rest = key.strip_prefix("td3dwa/")?.strip_prefix(run)?;
        let rest = rest.strip_prefix("/host/")?;
        let (host, what) = rest.split_once('/')?;
        Some((host, what))
    }
    /// The host of a token key under [`hosts`].
    pub fn parse_host<'a>(run: &str, key: &'a str) -> Option<&'a str> {
        let rest = key.strip_prefix("td3dwa/")?.strip_prefix(run)?;
        rest.strip_prefix("/host/").filter(|h| !h.contains('/'))
    }
}

pub use common::graph::check_host_name;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_parse_back() {
        let k = keys::from_host("r1", "h-2", "transitions");
        assert_eq!(
            keys::parse_from_host("r1", &k),
            Some(("h-2", "transitions"))
        );
        assert_eq!(keys::parse_from_host("r10", &k), None);
        assert_eq!(
            keys::parse_host("r1", &keys::host("r1", "h-2")),
            Some("h-2")
        );
        assert_eq!(keys::parse_host("r1", &k), None);
        assert!(check_host_name("lab-3").is_ok());
        assert!(check_host_name("a/b").is_err());
        assert!(check_host_name("").is_err());
    }
}
