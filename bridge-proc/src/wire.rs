//! The bridge's messages as bytes: the graph's own layouts
//! (`common::graph`), each field little-endian in declaration order, a
//! header before its payload. Decoding checks lengths and versions and
//! names what is wrong; it never trusts a peer's counts.

use common::graph::{EpisodeReport, GRAPH_VERSION, MAX_WEIGHTS, TransitionHeader, WeightsHeader};

/// Why a message from a peer was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WireError {
    #[error("{what}: {len} bytes, expected {expected}")]
    Length {
        what: &'static str,
        len: usize,
        expected: String,
    },
    #[error("{what}: graph version {found}, this build speaks {GRAPH_VERSION}")]
    Version { what: &'static str, found: u32 },
    #[error("transitions: header does not match its {floats} floats ({header:?})")]
    Header {
        header: TransitionHeader,
        floats: usize,
    },
}

/// Reads little-endian fields in order.
struct Reader<'a>(&'a [u8]);

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let (head, rest) = self.0.split_at(N);
        self.0 = rest;
        head.try_into().expect("split_at gives N bytes")
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }
    fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.take())
    }
}

fn length(what: &'static str, len: usize, expected: impl ToString) -> WireError {
    WireError::Length {
        what,
        len,
        expected: expected.to_string(),
    }
}

/// A batch's number (8 bytes), then the graph's header (16).
const TRANSITION_HEADER: usize = 24;

/// The largest message a host sends: a batch of
/// [`common::graph::MAX_BATCH`] transitions of the largest observation
/// ([`common::graph::MAX_OBS_DIM`]), about 257 KiB. Episode reports and
/// figures are far smaller.
pub const MAX_HOST_MESSAGE: usize =
    TRANSITION_HEADER + 4 * common::graph::MAX_BATCH * (2 * common::graph::MAX_OBS_DIM + 5);

/// A transition batch: its number `seq` (the transitions the host sent
/// before it, so that the learner's end can count what never arrived:
/// [`Numbering`]), its header, then its floats.
pub fn encode_transitions(seq: u64, h: &TransitionHeader, data: &[f32]) -> Vec<u8> {
    let mut out = Vec::with_capacity(TRANSITION_HEADER + 4 * data.len());
    out.extend_from_slice(&seq.to_le_bytes());
    for x in [h.version, h.actor, h.count, h.obs_dim] {
        out.extend_from_slice(&x.to_le_bytes());
    }
    for x in data {
        out.extend_from_slice(&x.to_le_bytes());
    }
    out
}

/// The number, header and floats of a batch (the floats into `data`,
/// reused), checked as the learner checks a local batch
/// ([`TransitionHeader::valid`]).
pub fn decode_transitions(
    bytes: &[u8],
    data: &mut Vec<f32>,
) -> Result<(u64, TransitionHeader), WireError> {
    if bytes.len() < TRANSITION_HEADER || !(bytes.len() - TRANSITION_HEADER).is_multiple_of(4) {
        return Err(length("transitions", bytes.len(), "24 + 4 per float"));
    }
    let mut r = Reader(bytes);
    let seq = r.u64();
    let h = TransitionHeader {
        version: r.u32(),
        actor: r.u32(),
        count: r.u32(),
        obs_dim: r.u32(),
    };
    if h.version != GRAPH_VERSION {
        return Err(WireError::Version {
            what: "transitions",
            found: h.version,
        });
    }
    let floats = r.0.len() / 4;
    if !h.valid(floats) {
        return Err(WireError::Header { header: h, floats });
    }
    data.clear();
    data.extend(
        r.0.chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().expect("chunks of 4"))),
    );
    Ok((seq, h))
}

/// What the learner's end tells a host, a few times a second: the batch
/// number it expects next (every transition before it arrived or was
/// counted lost) and when it said so.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Ack {
    pub version: u32,
    pub expected: u64,
}

const ACK: usize = 12;

pub fn encode_ack(a: &Ack) -> Vec<u8> {
    let mut out = Vec::with_capacity(ACK);
    out.extend_from_slice(&a.version.to_le_bytes());
    out.extend_from_slice(&a.expected.to_le_bytes());
    out
}

pub fn decode_ack(bytes: &[u8]) -> Result<Ack, WireError> {
    if bytes.len() != ACK {
        return Err(length("ack", bytes.len(), ACK));
    }
    let mut r = Reader(bytes);
    let a = Ack {
        version: r.u32(),
        expected: r.u64(),
    };
    if a.version != GRAPH_VERSION {
        return Err(WireError::Version {
            what: "ack",
            found: a.version,
        });
    }
    Ok(a)
}

/// What the learner's end makes of one host's batch numbers: each batch
/// says how many transitions the host sent before it, so a batch whose
/// number is past the end of the last one shows how many never arrived.
/// zenoh drops a message its congestion control cannot queue, and a link
/// that dies takes what it carried, without a word to either end; a full
/// queue here drops a batch too (`crate::inbox`). A number below the
/// expected one is a host that started counting again (its bridge was
/// started again): nothing is lost, the count goes on from there. What is
/// lost after the host's last batch shows when a later batch comes, or
/// when [`TAIL_REPORTS`] of the host's reports in a row say it sent more
/// than arrived and nothing came meanwhile; a batch written off that way
/// and arriving after all is taken back from the lost.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Numbering {
    expected: Option<u64>,
    /// Transitions the host numbered that never arrived.
    pub lost: u64,
    /// The host's reported total while it stays past `expected`, and how
    /// many reports in a row said so.
    tail: Option<(u64, u32)>,
    /// The last range written off from the reports.
    written_off: Option<(u64, u64)>,
}

/// Reports in a row (about a second apart) that show the same transitions
/// sent and not arrived before they are counted lost: longer than a
/// batch waits in a slow link's buffers behind the host's window.
pub const TAIL_REPORTS: u32 = 5;

impl Numbering {
    /// The number the next batch should carry; none before the first.
    pub fn expected(&self) -> Option<u64> {
        self.expected
    }

    /// Batch `seq` of `count` transitions arrived.
    pub fn arrived(&mut self, seq: u64, count: u32) {
        self.tail = None;
        if let Some((from, to)) = self.written_off
            && seq >= from
            && seq.saturating_add(count as u64) <= to
        {
            self.lost = self.lost.saturating_sub(count as u64);
            return;
        }
        if let Some(e) = self.expected
            && seq > e
        {
            self.lost = self.lost.saturating_add(seq - e);
        }
        self.expected = Some(seq.saturating_add(count as u64));
    }

    /// The host reports `sent` transitions sent in all.
    pub fn reported(&mut self, sent: u64) {
        let Some(e) = self.expected.filter(|&e| sent > e) else {
            self.tail = None;
            return;
        };
        let n = match self.tail {
            Some((s, n)) if s == sent => n + 1,
            _ => 1,
        };
        self.tail = Some((sent, n));
        if n >= TAIL_REPORTS {
            self.lost = self.lost.saturating_add(sent - e);
            self.written_off = Some((e, sent));
            self.expected = Some(sent);
            self.tail = None;
        }
    }
}

const WEIGHTS_HEADER: usize = 28;

/// The largest message a host takes from the learner's end: a weights
/// publication of [`MAX_WEIGHTS`] (the settings reply and the
/// acknowledgements are far smaller). A host's zenoh refuses a larger
/// one before it is assembled (`session::join_config`).
pub const MAX_LEARNER_MESSAGE: usize = WEIGHTS_HEADER + MAX_WEIGHTS;

/// The largest settings reply a host reads (the run's `graph.toml`,
/// `train.toml` and `scenario.toml`, a few KiB).
pub const MAX_SETTINGS: usize = 1 << 20;

/// A weights publication: its header, then the blob.
pub fn encode_weights(h: &WeightsHeader, blob: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(WEIGHTS_HEADER + blob.len());
    out.extend_from_slice(&h.version.to_le_bytes());
    out.extend_from_slice(&h.weights_version.to_le_bytes());
    out.extend_from_slice(&h.updates.to_le_bytes());
    out.extend_from_slice(&h.published_ns.to_le_bytes());
    out.extend_from_slice(blob);
    out
}

/// The header of a weights publication and its blob.
pub fn decode_weights(bytes: &[u8]) -> Result<(WeightsHeader, &[u8]), WireError> {
    if bytes.len() <= WEIGHTS_HEADER || bytes.len() - WEIGHTS_HEADER > MAX_WEIGHTS {
        return Err(length(
            "weights",
            bytes.len(),
            format!("{WEIGHTS_HEADER} + 1..={MAX_WEIGHTS}"),
        ));
    }
    let mut r = Reader(bytes);
    let h = WeightsHeader {
        version: r.u32(),
        weights_version: r.u64(),
        updates: r.u64(),
        published_ns: r.u64(),
    };
    if h.version != GRAPH_VERSION {
        return Err(WireError::Version {
            what: "weights",
            found: h.version,
        });
    }
    Ok((h, r.0))
}

const EPISODE: usize = 40;

pub fn encode_episode(e: &EpisodeReport) -> Vec<u8> {
    let mut out = Vec::with_capacity(EPISODE);
    out.extend_from_slice(&e.version.to_le_bytes());
    out.extend_from_slice(&e.actor.to_le_bytes());
    out.extend_from_slice(&e.episode.to_le_bytes());
    out.extend_from_slice(&e.outcome.to_le_bytes());
    out.extend_from_slice(&e.steps.to_le_bytes());
    out.extend_from_slice(&e.return_.to_le_bytes());
    out.extend_from_slice(&e.epsilon.to_le_bytes());
    out.extend_from_slice(&e.weights_version.to_le_bytes());
    out
}

pub fn decode_episode(bytes: &[u8]) -> Result<EpisodeReport, WireError> {
    if bytes.len() != EPISODE {
        return Err(length("episode", bytes.len(), EPISODE));
    }
    let mut r = Reader(bytes);
    let e = EpisodeReport {
        version: r.u32(),
        actor: r.u32(),
        episode: r.u64(),
        outcome: r.u32(),
        steps: r.u32(),
        return_: r.f32(),
        epsilon: r.f32(),
        weights_version: r.u64(),
    };
    if e.version != GRAPH_VERSION {
        return Err(WireError::Version {
            what: "episode",
            found: e.version,
        });
    }
    Ok(e)
}

/// What a remote host says of itself about once a second.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct HostReport {
    pub version: u32,
    /// Its actors (slots).
    pub actors: u32,
    /// Transitions it sent, and those it dropped because no learner was
    /// reachable, since it started.
    pub sent: u64,
    pub dropped: u64,
    /// The newest weights version it holds.
    pub weights_version: u64,
}

const REPORT: usize = 32;

pub fn encode_report(r: &HostReport) -> Vec<u8> {
    let mut out = Vec::with_capacity(REPORT);
    out.extend_from_slice(&r.version.to_le_bytes());
    out.extend_from_slice(&r.actors.to_le_bytes());
    out.extend_from_slice(&r.sent.to_le_bytes());
    out.extend_from_slice(&r.dropped.to_le_bytes());
    out.extend_from_slice(&r.weights_version.to_le_bytes());
    out
}

pub fn decode_report(bytes: &[u8]) -> Result<HostReport, WireError> {
    if bytes.len() != REPORT {
        return Err(length("report", bytes.len(), REPORT));
    }
    let mut r = Reader(bytes);
    let rep = HostReport {
        version: r.u32(),
        actors: r.u32(),
        sent: r.u64(),
        dropped: r.u64(),
        weights_version: r.u64(),
    };
    if rep.version != GRAPH_VERSION {
        return Err(WireError::Version {
            what: "report",
            found: rep.version,
        });
    }
    Ok(rep)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch(count: u32, obs_dim: u32) -> (TransitionHeader, Vec<f32>) {
        let h = TransitionHeader {
            version: GRAPH_VERSION,
            actor: 3,
            count,
            obs_dim,
        };
        let data = (0..count as usize * h.stride())
            .map(|i| i as f32 * 0.25 - 7.0)
            .collect();
        (h, data)
    }

    #[test]
    fn a_batch_travels_bit_for_bit() {
        let (h, data) = batch(5, 28);
        let bytes = encode_transitions(1 << 35, &h, &data);
        assert_eq!(bytes.len(), 24 + 4 * data.len());
        let mut back = vec![1.0; 3];
        assert_eq!(decode_transitions(&bytes, &mut back), Ok((1 << 35, h)));
        assert_eq!(back, data);
    }

    #[test]
    fn a_lost_tail_is_written_off_from_the_reports_and_taken_back_if_it_comes() {
        let mut n = Numbering::default();
        n.arrived(0, 32);
        // The host says it sent 96: 64 not here (yet).
        for _ in 0..TAIL_REPORTS - 1 {
            n.reported(96);
        }
        assert_eq!(n.lost, 0);
        // A batch arriving restarts the count.
        n.arrived(32, 32);
        for _ in 0..TAIL_REPORTS - 1 {
            n.reported(96);
        }
        assert_eq!(n.lost, 0);
        n.reported(96);
        assert_eq!((n.lost, n.expected()), (32, Some(96)));
        // The written-off batch comes after all: taken back.
        n.arrived(64, 32);
        assert_eq!((n.lost, n.expected()), (0, Some(96)));
        // Reports that match what arrived change nothing.
        for _ in 0..2 * TAIL_REPORTS {
            n.reported(96);
        }
        assert_eq!(n.lost, 0);
        n.arrived(96, 32);
        assert_eq!((n.lost, n.expected()), (0, Some(128)));
    }

    #[test]
    fn gaps_in_a_hosts_numbering_are_counted_as_lost() {
        let mut n = Numbering::default();
        n.arrived(0, 32);
        n.arrived(32, 32);
        assert_eq!(n.lost, 0);
        // Batches 64 and 96 never came.
        n.arrived(128, 32);
        assert_eq!(n.lost, 64);
        // The host's bridge started again: it counts from 0.
        n.arrived(0, 32);
        n.arrived(32, 16);
        assert_eq!(n.lost, 64);
        n.arrived(80, 32);
        assert_eq!(n.lost, 96);
        // Numbers at the end of the range saturate; they cannot wrap.
        n.arrived(u64::MAX, u32::MAX);
        n.arrived(u64::MAX, 1);
        assert_eq!(n.lost, u64::MAX - 16);
        n.arrived(0, 0);
        n.arrived(u64::MAX, 0);
        assert_eq!(n.lost, u64::MAX);
    }

    #[test]
    fn a_damaged_batch_is_refused_with_its_reason() {
        let (h, data) = batch(2, 8);
        let bytes = encode_transitions(7, &h, &data);
        let mut out = Vec::new();
        // A float short.
        let e = decode_transitions(&bytes[..bytes.len() - 4], &mut out).unwrap_err();
        assert!(
            matches!(e, WireError::Header { floats, .. } if floats == data.len() - 1),
            "{e}"
        );
        // Not whole floats, or not even a header.
        assert!(matches!(
            decode_transitions(&bytes[..bytes.len() - 1], &mut out),
            Err(WireError::Length { .. })
        ));
        assert!(matches!(
            decode_transitions(&bytes[..20], &mut out),
            Err(WireError::Length { .. })
        ));
        // A count the payload does not hold.
        let mut lying = bytes.clone();
        lying[16..20].copy_from_slice(&3u32.to_le_bytes());
        assert!(decode_transitions(&lying, &mut out).is_err());
        // Another graph version.
        let mut old = bytes.clone();
        old[8..12].copy_from_slice(&(GRAPH_VERSION - 1).to_le_bytes());
        let e = decode_transitions(&old, &mut out).unwrap_err();
        assert!(e.to_string().contains("graph version"), "{e}");
    }

    #[test]
    fn weights_episodes_and_reports_round_trip() {
        let h = WeightsHeader {
            version: GRAPH_VERSION,
            weights_version: 41,
            updates: 4100,
            published_ns: 1_797_000_000_123_456_789,
        };
        let blob: Vec<u8> = (0..1000).map(|i| (i * 7) as u8).collect();
        let bytes = encode_weights(&h, &blob);
        let (back, b) = decode_weights(&bytes).unwrap();
        assert_eq!((back, b), (h, &blob[..]));
        assert!(decode_weights(&bytes[..WEIGHTS_HEADER]).is_err());

        let e = EpisodeReport {
            version: GRAPH_VERSION,
            actor: common::graph::remote_actor(2, 5).unwrap(),
            episode: 17,
            outcome: 1,
            steps: 300,
            return_: -3.5,
            epsilon: 0.25,
            weights_version: 40,
        };
        assert_eq!(decode_episode(&encode_episode(&e)), Ok(e));
        assert!(decode_episode(&encode_episode(&e)[1..]).is_err());

        let a = Ack {
            version: GRAPH_VERSION,
            expected: 1 << 50,
        };
        assert_eq!(decode_ack(&encode_ack(&a)), Ok(a));
        assert!(decode_ack(&encode_ack(&a)[1..]).is_err());

        let r = HostReport {
            version: GRAPH_VERSION,
            actors: 3,
            sent: 1 << 40,
            dropped: 12,
            weights_version: 9,
        };
        assert_eq!(decode_report(&encode_report(&r)), Ok(r));
    }
}
