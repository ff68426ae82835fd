//! What a remote host's episode reports may claim: only episodes its
//! transitions paid for. `launch train` counts episode reports toward
//! `--episodes` and writes them into `log.csv`, so a host that sends
//! reports without the transitions behind them (3,300 forged "goal"
//! reports of 40 bytes) would end the run as if trained, with a log made
//! up.
//!
//! Each slot of a host holds a credit: the transitions it sent (only
//! those that passed the learner's own bounds check, which the caller
//! runs first: `common::graph::Admission`), less the steps of the
//! episodes it reported. An actor sends one transition per step of an
//! episode with a path, in batches of at most [`MAX_BATCH`], so a report
//! may arrive before the last batch of its episode and an episode
//! without a path sends none: the credit of a slot that has sent
//! transitions may go below zero by at most [`MAX_BATCH`] or what it has
//! sent, whichever is less (so 64 one-transition batches on 64 slots buy
//! 64 steps, not 4,096); the slots that have sent none share one
//! [`MAX_BATCH`] allowance per host (an actor's first episode may end
//! before its first batch). A report is also refused when its episode
//! number does not grow on its slot, its outcome is not one, its step
//! count is 0, a goal comes in fewer steps than the run's world allows
//! (the nearest start at full speed), or its return or exploration rate
//! is not a number of the kind the actor sends.
//!
//! A host that joins again (its token appears anew) may number its
//! episodes from 0 again (a fresh folder, a fresh slot book): its
//! episode numbers start over, its credit does not, so that leaving and
//! joining buys no episode.

use common::graph::{EpisodeReport, MAX_ACTORS, MAX_BATCH};

/// Per slot of one host: credit and the last episode reported.
#[derive(Debug, Clone)]
pub struct Ledger {
    credit: [i64; MAX_ACTORS],
    last: [Option<u64>; MAX_ACTORS],
    /// Whether the slot has sent transitions.
    paid: [bool; MAX_ACTORS],
    /// The transitions each slot has sent (capped at [`MAX_BATCH`]: what
    /// its allowance below zero can be).
    sent: [u32; MAX_ACTORS],
}

impl Default for Ledger {
    fn default() -> Self {
        Self {
            credit: [0; MAX_ACTORS],
            last: [None; MAX_ACTORS],
            paid: [false; MAX_ACTORS],
            sent: [0; MAX_ACTORS],
        }
    }
}

/// The most credit a slot keeps (transitions far ahead of any report buy
/// no more than a few episodes' worth).
const MAX_CREDIT: i64 = 1 << 20;

impl Ledger {
    /// `count` transitions arrived from `slot` (checked by the caller).
    pub fn transitions(&mut self, slot: usize, count: u32) {
        if let Some(c) = self.credit.get_mut(slot) {
            *c = (*c + count as i64).min(MAX_CREDIT);
            self.paid[slot] = true;
            self.sent[slot] = self.sent[slot].saturating_add(count).min(MAX_BATCH as u32);
        }
    }

    /// The host joined again: its slots' episode numbers may start over.
    /// Credit and the shared allowance are kept.
    pub fn rejoined(&mut self) {
        self.last = [None; MAX_ACTORS];
    }

    /// Admits the report `e` of `slot`, or says why not (then nothing
    /// changes); a goal takes at least `min_goal_steps`.
    pub fn episode(
        &mut self,
        slot: usize,
        e: &EpisodeReport,
        min_goal_steps: u32,
    ) -> Result<(), String> {
        if slot >= MAX_ACTORS {
            return Err(format!("slot {slot}"));
        }
        if common::graph::Outcome::from_code(e.outcome).is_none() {
            return Err(format!("outcome code {}", e.outcome));
        }
        if e.steps == 0 {
            return Err("an episode of 0 steps".into());
        }
        if e.outcome == common::graph::Outcome::Goal.code() && e.steps < min_goal_steps {
            return Err(format!(
                "a goal in {} steps, where the run's world needs at least {min_goal_steps}",
                e.steps
            ));
        }
        if !e.return_.is_finite() || !(0.0..=1.0).contains(&e.epsilon) {
            return Err(format!(
                "return {} and exploration rate {}",
                e.return_, e.epsilon
            ));
        }
        if self.last[slot].is_some_and(|l| e.episode <= l) {
            return Err(format!(
                "episode {} after episode {} on slot {slot}",
                e.episode,
                self.last[slot].unwrap_or(0)
            ));
        }
        let after = self.credit[slot] - e.steps as i64;
        let slack = MAX_BATCH as i64;
        let short = if self.paid[slot] {
            after < -(self.sent[slot] as i64).min(slack)
        } else {
            // The unpaid slots' deficits together, this one's as it would be.
            let others: i64 = (0..MAX_ACTORS)
                .filter(|&k| k != slot && !self.paid[k])
                .map(|k| (-self.credit[k]).max(0))
                .sum();
            others + (-after).max(0) > slack
        };
        if short {
            return Err(format!(
                "an episode of {} steps that slot {slot}'s transitions do not cover (credit {})",
                e.steps, self.credit[slot]
            ));
        }
        self.credit[slot] = after;
        self.last[slot] = Some(e.episode);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(episode: u64, steps: u32) -> EpisodeReport {
        EpisodeReport {
            version: common::graph::GRAPH_VERSION,
            actor: 0,
            episode,
            outcome: common::graph::Outcome::Goal.code(),
            steps,
            return_: 9.5,
            epsilon: 0.3,
            weights_version: 4,
        }
    }

    #[test]
    fn an_honest_actor_s_reports_pass() {
        // Batches of 64 lag behind the reports; one episode had no path
        // and sent nothing.
        let mut l = Ledger::default();
        let (mut pending, mut sent) = (0u32, 0u64);
        for (k, steps) in [120u32, 37, 300, 5, 64, 200].into_iter().enumerate() {
            let with_path = k != 3;
            if with_path {
                pending += steps;
            }
            while pending >= 64 {
                l.transitions(2, 64);
                pending -= 64;
                sent += 64;
            }
            l.episode(2, &report(k as u64 + 10, steps), 0).unwrap();
        }
        assert!(sent > 0);
    }

    #[test]
    fn reports_without_transitions_are_refused() {
        let mut l = Ledger::default();
        // Forged goals: the slack of one batch, then nothing.
        let admitted = (0..3300u64)
            .filter(|&i| l.episode(0, &report(i, 1), 0).is_ok())
            .count();
        assert_eq!(admitted, MAX_BATCH);
        // Transitions buy episodes again.
        l.transitions(0, 200);
        assert!(l.episode(0, &report(5000, 150), 0).is_ok());
        assert!(l.episode(0, &report(5001, 150), 0).is_err());
        // Replays, bad codes, zero steps, NaN returns.
        l.transitions(1, 10_000);
        l.episode(1, &report(7, 10), 0).unwrap();
        for (e, why) in [
            (report(7, 10), "after episode 7"),
            (report(3, 10), "after episode 7"),
            (
                EpisodeReport {
                    outcome: 99,
                    ..report(8, 10)
                },
                "outcome code 99",
            ),
            (report(9, 0), "0 steps"),
            (
                EpisodeReport {
                    return_: f32::NAN,
                    ..report(10, 10)
                },
                "return NaN",
            ),
            (
                EpisodeReport {
                    epsilon: 7.0,
                    ..report(11, 10)
                },
                "exploration rate 7",
            ),
        ] {
            let got = l.episode(1, &e, 0).unwrap_err();
            assert!(got.contains(why), "{got}");
        }
        assert!(l.episode(MAX_ACTORS, &report(1, 1), 0).is_err());
        // The allowance of slots that sent nothing is one for the host,
        // not one per slot.
        let mut l = Ledger::default();
        let admitted = (0..MAX_ACTORS)
            .flat_map(|slot| (0..100u64).map(move |i| (slot, i)))
            .filter(|&(slot, i)| l.episode(slot, &report(i, 1), 0).is_ok())
            .count();
        assert_eq!(admitted, MAX_BATCH);
    }

    /// The crediting bypass: a host sends 64 one-transition batches (52
    /// bytes each), one per slot, then floods one-step reports. Before,
    /// each slot's own allowance of a batch bought 65 episodes, some
    /// 4,160 in all, enough to end a default run with 100% success.
    #[test]
    fn tiny_batches_on_every_slot_buy_no_flood_of_episodes() {
        let mut l = Ledger::default();
        for slot in 0..MAX_ACTORS {
            l.transitions(slot, 1);
        }
        let goals = (0..MAX_ACTORS)
            .flat_map(|slot| (0..100u64).map(move |i| (slot, i)))
            .filter(|&(slot, i)| l.episode(slot, &report(i, 1), 70).is_ok())
            .count();
        assert_eq!(goals, 0, "a one-step goal where 70 steps are the least");
        let why = l.episode(0, &report(200, 1), 70).unwrap_err();
        assert!(why.contains("at least 70"), "{why}");
        let collision = |i| EpisodeReport {
            outcome: common::graph::Outcome::Collision.code(),
            ..report(i, 1)
        };
        let collisions = (0..MAX_ACTORS)
            .flat_map(|slot| (300..400u64).map(move |i| (slot, i)))
            .filter(|&(slot, i)| l.episode(slot, &collision(i), 70).is_ok())
            .count();
        // What was sent, and as much again below zero: 2 steps a slot.
        assert_eq!(collisions, 2 * MAX_ACTORS);
    }

    #[test]
    fn a_host_that_joins_again_numbers_anew_and_buys_nothing_by_it() {
        let mut l = Ledger::default();
        l.transitions(0, 100);
        l.episode(0, &report(25, 90), 0).unwrap();
        assert!(l.episode(0, &report(0, 5), 0).is_err());
        // Joined again from a fresh folder: episode 0 is taken, on the
        // credit left (10 and one batch's slack), no more.
        l.rejoined();
        l.episode(0, &report(0, 70), 0).unwrap();
        assert!(l.episode(0, &report(1, 10), 0).is_err());
        // Nor does joining again refill the allowance of unpaid slots.
        let mut l = Ledger::default();
        let forged = |l: &mut Ledger| {
            (0..100u64)
                .filter(|&i| l.episode(3, &report(i, 1), 0).is_ok())
                .count()
        };
        assert_eq!(forged(&mut l), MAX_BATCH);
        l.rejoined();
        assert_eq!(forged(&mut l), 0);
    }
}
