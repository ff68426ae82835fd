//! What the hosts send, queued per host and served in turn.
//!
//! zenoh hands each arriving message to a callback on its own threads. A
//! single shared queue that blocks when full (zenoh's default channel)
//! would let one host that floods the learner's end hold up every other
//! host's messages, and then zenoh's reading of their links. Here each
//! admitted host has a bounded queue of its own: a message that finds its
//! host's queue full is dropped and counted against that host, nothing
//! ever blocks zenoh, and the learner's end takes one message from each
//! host in turn. So a host gets its share of the learner's end and no
//! more: when all are busy, each of `k` hosts gets a `k`-th of it; a host
//! that floods loses its own messages, not another's.
//!
//! Each host is also held to a fixed rate ([`Rate`], a token bucket in
//! bytes): what it sends beyond it is dropped on arrival and counted,
//! before it is copied or queued. The round-robin alone gives a flooding
//! host a `k`-th of the learner's end while the others are busy, and all
//! of it while they are idle; the rate bounds what one host can make the
//! learner's end decode and publish, whatever the others do.

use std::collections::VecDeque;
use std::sync::{Condvar, Mutex};
use std::time::{Duration, Instant};

/// Messages a host may have waiting: at most this many batches of the
/// largest size (`wire::MAX_HOST_MESSAGE`, 257 KiB) per host, 16 MiB.
pub const QUEUE: usize = 64;

/// A host's allowance at the learner's end: `bytes_per_s` on average,
/// and up to `burst` bytes at once. Each message costs its length, and
/// at least [`Rate::LEAST_COST`], so that a flood of tiny messages is
/// bounded too.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rate {
    pub bytes_per_s: f64,
    pub burst: f64,
}

impl Rate {
    /// What a message costs at least, bytes. An episode report is 40
    /// bytes: a host whose 64 actors each ended 10 episodes a second
    /// would spend 640 KiB/s of its allowance on them.
    pub const LEAST_COST: usize = 1024;

    /// The default, MiB/s: 16 MiB/s is about 48,000 transitions a second
    /// of the default observation (41 floats, 348 bytes each), several
    /// times what one actor that is not paced sends (docs/hosts.md gives
    /// `launch hosts-bench`'s figures).
    pub const DEFAULT_MIB_PER_S: f64 = 16.0;

    /// `mib_per_s` MiB/s, with a burst of one second's worth, and never
    /// less than a full queue of the largest messages (so that a host
    /// under its rate can always fill its queue).
    pub fn mib_per_s(mib_per_s: f64) -> Self {
        let bytes_per_s = mib_per_s * (1 << 20) as f64;
        Self {
            bytes_per_s,
            burst: bytes_per_s.max((QUEUE * crate::wire::MAX_HOST_MESSAGE) as f64),
        }
    }

    /// The most a rate may be set to, MiB/s.
    pub const MAX_MIB_PER_S: f64 = 10240.0;

    /// A rate as a flag gives it, MiB/s: a number above 0 and at most
    /// [`Rate::MAX_MIB_PER_S`].
    pub fn parse_mib(text: &str) -> Result<f64, String> {
        let v: f64 = text
            .trim()
            .parse()
            .map_err(|_| format!("{text:?}: not a number (MiB/s)"))?;
        if v > 0.0 && v <= Self::MAX_MIB_PER_S {
            Ok(v)
        } else {
            Err(format!(
                "{text}: a rate above 0 and at most {} MiB/s",
                Self::MAX_MIB_PER_S
            ))
        }
    }

    /// What a message of `len` bytes costs.
    fn cost(len: usize) -> f64 {
        len.max(Self::LEAST_COST) as f64
    }
}

/// A token bucket: `tokens` bytes left at `at`.
#[derive(Debug)]
struct Bucket {
    tokens: f64,
    at: Instant,
}

impl Bucket {
    fn full(rate: &Rate, now: Instant) -> Self {
        Self {
            tokens: rate.burst,
            at: now,
        }
    }

    /// Refills up to `now`; true where `cost` is left (not yet taken).
    fn has(&mut self, rate: &Rate, cost: f64, now: Instant) -> bool {
        let dt = now.saturating_duration_since(self.at).as_secs_f64();
        self.tokens = (self.tokens + dt * rate.bytes_per_s).min(rate.burst);
        self.at = self.at.max(now);
        self.tokens >= cost
    }
}

/// One message: the kind (`transitions`, `episodes`, `report`) and its
/// bytes.
#[derive(Debug, Clone, PartialEq)]
pub struct Message {
    pub what: String,
    pub bytes: Vec<u8>,
}

#[derive(Debug)]
struct Queue {
    host: String,
    waiting: VecDeque<Message>,
    bucket: Bucket,
    /// Dropped because the queue was full.
    dropped: u64,
    /// Dropped because the host was over its rate.
    over_rate: u64,
}

#[derive(Debug)]
struct State {
    queues: Vec<Queue>,
    /// The queue to look at first next time.
    next: usize,
    /// Messages for no admitted host (a name zenoh's access control
    /// would not have let through).
    strangers: u64,
}

/// The per-host queues of the admitted hosts.
#[derive(Debug)]
pub struct Inbox {
    state: Mutex<State>,
    arrived: Condvar,
    rate: Rate,
}

impl Inbox {
    /// Queues for `hosts`, the admitted names, each held to `rate`.
    pub fn new(hosts: &[String], rate: Rate) -> Self {
        let now = Instant::now();
        Self {
            state: Mutex::new(State {
                queues: hosts
                    .iter()
                    .map(|h| Queue {
                        host: h.clone(),
                        waiting: VecDeque::new(),
                        bucket: Bucket::full(&rate, now),
                        dropped: 0,
                        over_rate: 0,
                    })
                    .collect(),
                next: 0,
                strangers: 0,
            }),
            arrived: Condvar::new(),
            rate,
        }
    }

    /// Queues a copy of `bytes`, a message of kind `what` from `host`;
    /// never blocks. Returns false where it was dropped (the host
    /// unknown, over its rate, or its queue full): then nothing was
    /// copied.
    pub fn push(&self, host: &str, what: &str, bytes: &[u8]) -> bool {
        self.push_at(host, what, bytes, Instant::now())
    }

    /// [`Inbox::push`] at the time `now`.
    pub fn push_at(&self, host: &str, what: &str, bytes: &[u8], now: Instant) -> bool {
        let mut s = self.state.lock().expect("inbox lock");
        let Some(q) = s.queues.iter_mut().find(|q| q.host == host) else {
            s.strangers += 1;
            return false;
        };
        let cost = Rate::cost(bytes.len());
        if !q.bucket.has(&self.rate, cost, now) {
            q.over_rate += 1;
            return false;
        }
        // A full queue costs the host nothing of its rate.
        if q.waiting.len() >= QUEUE {
            q.dropped += 1;
            return false;
        }
        q.bucket.tokens -= cost;
        q.waiting.push_back(Message {
            what: what.to_string(),
            bytes: bytes.to_vec(),
        });
        drop(s);
        self.arrived.notify_one();
        true
    }

    /// The next message, from the host after the one served last that
    /// has one waiting; waits up to `wait` for one.
    pub fn next(&self, wait: Duration) -> Option<(String, Message)> {
        let deadline = Instant::now() + wait;
        let mut s = self.state.lock().expect("inbox lock");
        loop {
            let n = s.queues.len();
            for k in 0..n {
                let i = (s.next + k) % n;
                if let Some(m) = s.queues[i].waiting.pop_front() {
                    s.next = (i + 1) % n;
                    return Some((s.queues[i].host.clone(), m));
                }
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return None;
            }
            s = self.arrived.wait_timeout(s, left).expect("inbox lock").0;
        }
    }

    /// Messages of `host` dropped so far because its queue was full.
    pub fn dropped(&self, host: &str) -> u64 {
        self.count(host, |q| q.dropped)
    }

    /// Messages of `host` dropped so far because it was over its rate.
    pub fn over_rate(&self, host: &str) -> u64 {
        self.count(host, |q| q.over_rate)
    }

    /// A count of `host`'s queue (0 for a name not admitted).
    fn count(&self, host: &str, of: impl Fn(&Queue) -> u64) -> u64 {
        let s = self.state.lock().expect("inbox lock");
        s.queues.iter().find(|q| q.host == host).map_or(0, of)
    }

    /// Messages for no admitted host.
    pub fn strangers(&self) -> u64 {
        self.state.lock().expect("inbox lock").strangers
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn msg(what: &str, b: u8) -> Message {
        Message {
            what: what.into(),
            bytes: vec![b],
        }
    }

    fn push(inbox: &Inbox, host: &str, m: Message) -> bool {
        inbox.push(host, &m.what, &m.bytes)
    }

    #[test]
    fn a_flooding_host_loses_its_own_messages_not_anothers() {
        let inbox = Inbox::new(
            &["flood".to_string(), "honest".to_string()],
            Rate::mib_per_s(Rate::DEFAULT_MIB_PER_S),
        );
        // The flood fills its queue, and the rest of it is dropped.
        for i in 0..1000u32 {
            push(&inbox, "flood", msg("transitions", (i % 256) as u8));
        }
        assert_eq!(inbox.dropped("flood"), 1000 - QUEUE as u64);
        // The honest host's messages still get in...
        for b in 0..3 {
            assert!(push(&inbox, "honest", msg("episodes", b)));
        }
        assert_eq!(inbox.dropped("honest"), 0);
        // ...and are served in turn with the flood's, not after it.
        let served: Vec<String> = (0..6)
            .map(|_| inbox.next(Duration::ZERO).unwrap().0)
            .collect();
        assert_eq!(
            served,
            ["flood", "honest", "flood", "honest", "flood", "honest"]
        );
        // In each host's order.
        let (_, m) = inbox.next(Duration::ZERO).unwrap();
        assert_eq!(m, msg("transitions", 3));
        // A name not admitted is counted and not queued.
        assert!(!push(&inbox, "stranger", msg("report", 0)));
        assert_eq!(inbox.strangers(), 1);
        // Well within their rates, both.
        assert_eq!(
            (inbox.over_rate("flood"), inbox.over_rate("honest")),
            (0, 0)
        );
    }

    #[test]
    fn a_host_gets_its_rate_and_no_more_and_another_keeps_its_own() {
        // 1 MiB/s, burst 16 MiB (a full queue of the largest messages).
        let rate = Rate::mib_per_s(1.0);
        assert_eq!(rate.burst, (QUEUE * crate::wire::MAX_HOST_MESSAGE) as f64);
        let inbox = Inbox::new(&["flood".to_string(), "honest".to_string()], rate);
        let t0 = Instant::now();
        let big = vec![7u8; 256 << 10];
        let (mut queued, mut sent) = (0u64, 0u64);
        // Over 10 s of the clock given, the flood sends 100 MiB and the
        // learner's end takes each message at once (its queue never full).
        for k in 0..400u32 {
            let now = t0 + Duration::from_millis(25 * k as u64);
            sent += 1;
            if inbox.push_at("flood", "transitions", &big, now) {
                queued += 1;
                inbox.next(Duration::ZERO).unwrap();
            }
            // The honest host: a small batch every 25 ms.
            assert!(inbox.push_at("honest", "transitions", &[1; 2000], now));
            inbox.next(Duration::ZERO).unwrap();
        }
        // What got in: the burst and 10 s of the rate, no more, and at
        // least that less two messages.
        let allowed = (rate.burst + 10.0 * rate.bytes_per_s) / big.len() as f64;
        assert!((queued as f64) <= allowed, "{queued} > {allowed}");
        assert!((queued as f64) >= allowed - 2.0, "{queued} < {allowed} - 2");
        assert_eq!(inbox.over_rate("flood"), sent - queued);
        assert_eq!((inbox.over_rate("honest"), inbox.dropped("honest")), (0, 0));
    }

    #[test]
    fn tiny_messages_cost_the_least_cost_and_a_full_queue_costs_nothing() {
        let rate = Rate {
            bytes_per_s: 0.0,
            burst: (10 * Rate::LEAST_COST) as f64,
        };
        let inbox = Inbox::new(&["h".to_string()], rate);
        let now = Instant::now();
        // Ten 40-byte reports use up a burst of ten least costs.
        for _ in 0..10 {
            assert!(inbox.push_at("h", "episodes", &[0; 40], now));
        }
        assert!(!inbox.push_at("h", "episodes", &[0; 40], now));
        assert_eq!(inbox.over_rate("h"), 1);
        // With the queue full, a message is dropped as such and its cost
        // kept: once the queue has room, it goes in.
        let rate = Rate {
            bytes_per_s: 0.0,
            burst: ((QUEUE + 1) * Rate::LEAST_COST) as f64,
        };
        let inbox = Inbox::new(&["h".to_string()], rate);
        for _ in 0..QUEUE {
            assert!(inbox.push_at("h", "episodes", &[0; 40], now));
        }
        assert!(!inbox.push_at("h", "episodes", &[0; 40], now));
        assert_eq!((inbox.dropped("h"), inbox.over_rate("h")), (1, 0));
        inbox.next(Duration::ZERO).unwrap();
        assert!(inbox.push_at("h", "episodes", &[0; 40], now));
        assert!(!inbox.push_at("h", "episodes", &[0; 40], now));
        assert_eq!((inbox.dropped("h"), inbox.over_rate("h")), (1, 1));
    }

    #[test]
    fn next_waits_for_a_message_and_no_longer() {
        let inbox = std::sync::Arc::new(Inbox::new(
            &["h".to_string()],
            Rate::mib_per_s(Rate::DEFAULT_MIB_PER_S),
        ));
        assert!(inbox.next(Duration::from_millis(10)).is_none());
        let sender = {
            let inbox = inbox.clone();
            std::thread::spawn(move || {
                std::thread::sleep(Duration::from_millis(20));
                push(&inbox, "h", msg("report", 7))
            })
        };
        // Waits (up to a generous deadline) for the push above.
        let got = inbox.next(Duration::from_secs(60));
        assert!(sender.join().unwrap());
        assert_eq!(got, Some(("h".to_string(), msg("report", 7))));
    }
}
