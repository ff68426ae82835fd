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

use std::collections::VecDeque;
use std::sync::{Condvar, Mutex};
use std::time::{Duration, Instant};

/// Messages a host may have waiting: at most this many batches of the
/// largest size (`wire::MAX_HOST_MESSAGE`, 257 KiB) per host, 16 MiB.
pub const QUEUE: usize = 64;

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
    /// Dropped because the queue was full.
    dropped: u64,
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
}

impl Inbox {
    /// Queues for `hosts`, the admitted names.
    pub fn new(hosts: &[String]) -> Self {
        Self {
            state: Mutex::new(State {
                queues: hosts
                    .iter()
                    .map(|h| Queue {
                        host: h.clone(),
                        waiting: VecDeque::new(),
                        dropped: 0,
                    })
                    .collect(),
                next: 0,
                strangers: 0,
            }),
            arrived: Condvar::new(),
        }
    }

    /// Queues `message` from `host`; never blocks. Returns false where it
    /// was dropped (its queue full, or the host unknown).
    pub fn push(&self, host: &str, message: Message) -> bool {
        let mut s = self.state.lock().expect("inbox lock");
        let Some(q) = s.queues.iter_mut().find(|q| q.host == host) else {
            s.strangers += 1;
            return false;
        };
        if q.waiting.len() >= QUEUE {
            q.dropped += 1;
            return false;
        }
        q.waiting.push_back(message);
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
        let s = self.state.lock().expect("inbox lock");
        s.queues
            .iter()
            .find(|q| q.host == host)
            .map_or(0, |q| q.dropped)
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

    #[test]
    fn a_flooding_host_loses_its_own_messages_not_anothers() {
        let inbox = Inbox::new(&["flood".to_string(), "honest".to_string()]);
        // The flood fills its queue, and the rest of it is dropped.
        for i in 0..1000u32 {
            inbox.push("flood", msg("transitions", (i % 256) as u8));
        }
        assert_eq!(inbox.dropped("flood"), 1000 - QUEUE as u64);
        // The honest host's messages still get in...
        for b in 0..3 {
            assert!(inbox.push("honest", msg("episodes", b)));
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
        assert!(!inbox.push("stranger", msg("report", 0)));
        assert_eq!(inbox.strangers(), 1);
    }

    #[test]
    fn next_waits_for_a_message_and_no_longer() {
        let inbox = std::sync::Arc::new(Inbox::new(&["h".to_string()]));
        assert!(inbox.next(Duration::from_millis(10)).is_none());
        let sender = {
            let inbox = inbox.clone();
            std::thread::spawn(move || {
                std::thread::sleep(Duration::from_millis(20));
                inbox.push("h", msg("report", 7))
            })
        };
        // Waits (up to a generous deadline) for the push above.
        let got = inbox.next(Duration::from_secs(60));
        assert!(sender.join().unwrap());
        assert_eq!(got, Some(("h".to_string(), msg("report", 7))));
    }
}
