//! Held-out evaluation through the graph (`launch train --actors N
//! --eval-every K`): the launcher takes the learner's published weights
//! every K updates and scores them on a thread of its own, with the same
//! code as one process ([`crate::trainer::held_out`]), while the graph
//! trains on. `eval.csv` gets a row per score; `policy.bin` is the best
//! policy by [`HeldOut::beats`], and the learner writes its last one to
//! `policy-last.bin`.

use crate::trainer::{HeldOut, TrainerError};
use common::mixture::Mixture;
use learner_proc::train::TrainConfig;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::thread::JoinHandle;

/// What held-out evaluation through the graph is started with.
pub struct GraphEval {
    /// Updates between two scores.
    pub every: u64,
    pub seeds: Vec<u64>,
    /// The scenarios the run trains on (seed k runs in entry k mod their
    /// count).
    pub mixture: Mixture,
    /// The rows of `eval.csv` so far (a resumed run continues after them).
    pub rows: Vec<HeldOut>,
}

type Scoring = JoinHandle<Result<HeldOut, TrainerError>>;

/// The scores of a graph run and the one being computed.
pub struct Evaluator {
    every: u64,
    seeds: Arc<Vec<u64>>,
    mixture: Arc<Mixture>,
    train: Arc<TrainConfig>,
    dir: PathBuf,
    rows: Vec<HeldOut>,
    best: Option<HeldOut>,
    /// The update count the next score waits for.
    next: u64,
    /// The weights being scored, and the thread scoring them.
    running: Option<(Vec<u8>, Scoring)>,
    dropped: u64,
    /// What is owed to disk ([`Evaluator::flush`]): the best policy's
    /// file, and whether `eval.csv` is behind the scores.
    owed_policy: Option<Vec<u8>>,
    owed_csv: bool,
}

impl Evaluator {
    pub fn new(e: GraphEval, train: &TrainConfig, dir: &Path) -> anyhow::Result<Self> {
        anyhow::ensure!(e.every > 0, "--eval-every must be at least 1");
        let best = HeldOut::best_of(&e.rows);
        let next = e
            .rows
            .last()
            .map_or(e.every, |r| next_after(r.updates, e.every));
        Ok(Self {
            every: e.every,
            seeds: Arc::new(e.seeds),
            mixture: Arc::new(e.mixture),
            train: Arc::new(train.clone()),
            dir: dir.to_path_buf(),
            rows: e.rows,
            best,
            next,
            running: None,
            dropped: 0,
            owed_policy: None,
            owed_csv: false,
        })
    }

    pub fn rows(&self) -> &[HeldOut] {
        &self.rows
    }

    /// The learner published `bytes` after `updates` updates, `episode`
    /// training episodes into the run: scored when due and nothing else
    /// is being scored (weights published meanwhile are skipped).
    pub fn offer(&mut self, updates: u64, episode: u64, bytes: &[u8]) -> anyhow::Result<()> {
        if self.running.is_some() || updates < self.next {
            return Ok(());
        }
        let (seeds, mixture, train) =
            (self.seeds.clone(), self.mixture.clone(), self.train.clone());
        let policy = bytes.to_vec();
        let copy = policy.clone();
        let thread = std::thread::Builder::new()
            .name("held-out".into())
            .spawn(move || {
                crate::trainer::held_out(&copy, &train, &mixture, &seeds, episode, updates)
            })?;
        self.running = Some((policy, thread));
        Ok(())
    }

    /// A score that is ready (with `wait`, the one being computed, if
    /// any): its row is owed to `eval.csv`, and its policy to `policy.bin`
    /// when it is the best so far ([`Evaluator::flush`] writes them).
    pub fn poll(&mut self, wait: bool) -> anyhow::Result<Option<HeldOut>> {
        match &self.running {
            Some((_, t)) if wait || t.is_finished() => {}
            _ => return Ok(None),
        }
        let (policy, thread) = self.running.take().expect("checked above");
        let h = match thread
            .join()
            .map_err(|_| anyhow::anyhow!("the held-out evaluation panicked"))?
        {
            Ok(h) => h,
            // Weights from shared memory that do not decode (or a policy
            // that cannot be evaluated) cost that score, not the run.
            Err(e) => {
                self.dropped += 1;
                eprintln!("held-out evaluation skipped: {e}");
                return Ok(None);
            }
        };
        if h.beats(self.best.as_ref()) {
            self.best = Some(h);
            self.owed_policy = Some(self.kept(&policy, &h)?);
        }
        self.rows.push(h);
        self.next = next_after(h.updates, self.every);
        self.owed_csv = true;
        Ok(Some(h))
    }

    /// Whether a score is not yet on disk.
    pub fn owes(&self) -> bool {
        self.owed_policy.is_some() || self.owed_csv
    }

    /// Writes what the scores owe the disk: the best policy to
    /// `policy.bin`, the rows to `eval.csv`. What fails stays owed, for
    /// the next call (a full disk costs the run nothing but the wait).
    pub fn flush(&mut self) -> anyhow::Result<()> {
        if let Some(bytes) = &self.owed_policy {
            super::write_atomic(&self.dir.join("policy.bin"), bytes)?;
            self.owed_policy = None;
        }
        if self.owed_csv {
            super::write_atomic(
                &self.dir.join("eval.csv"),
                &super::log::eval_csv(&self.rows)?,
            )?;
            self.owed_csv = false;
        }
        Ok(())
    }

    /// The best policy's bytes, its provenance naming the mixture and the
    /// held-out score that kept it.
    fn kept(&self, policy: &[u8], h: &HeldOut) -> anyhow::Result<Vec<u8>> {
        let said = |old: &str| {
            format!(
                "{old}; on {}; kept as the best held-out score, {} goals and {} collisions \
                 in {} episodes, after {} updates and {} training episodes",
                self.mixture.describe(),
                h.goals,
                h.collisions,
                h.episodes,
                h.updates,
                h.episode
            )
        };
        Ok(common::nets::with_provenance(policy, said)?)
    }

    /// A line about a score, as one process prints it.
    pub fn line(&self, h: &HeldOut) -> String {
        h.line(self.best.as_ref())
    }

    /// Published weights that could not be scored (not a policy of this
    /// run's kind, or an episode that failed), each said on stderr.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// After the learner stopped: without a score that made `policy.bin`,
    /// it is the last policy, as without evaluation.
    pub fn finish(&mut self) -> anyhow::Result<()> {
        self.poll(true)?;
        self.flush()?;
        let (best, last) = (
            self.dir.join("policy.bin"),
            self.dir.join("policy-last.bin"),
        );
        if self.best.is_none() && last.exists() {
            let bytes =
                std::fs::read(&last).map_err(|e| anyhow::anyhow!("{}: {e}", last.display()))?;
            super::write_atomic(&best, &bytes)?;
        }
        Ok(())
    }
}

/// The first multiple of `every` above `updates`.
fn next_after(updates: u64, every: u64) -> u64 {
    (updates / every + 1) * every
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::config::ScenarioConfig;
    use planner_proc::learned::Policy;

    /// Scores come at every `every` updates, one at a time; `eval.csv`
    /// holds them and `policy.bin` is the best one's weights.
    #[test]
    fn the_launcher_scores_weights_when_due_and_keeps_the_best() {
        let dir = std::env::temp_dir().join(format!("td3dwa-held-out-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let train = TrainConfig::default();
        let mut e = Evaluator::new(
            GraphEval {
                every: 100,
                seeds: vec![8000, 8001],
                mixture: Mixture::single(ScenarioConfig::room_10x15()),
                rows: Vec::new(),
            },
            &train,
            &dir,
        )
        .unwrap();
        let ahead = Policy::constant_bytes([0.8, 0.0]);
        let standing = Policy::constant_bytes([-1.0, 0.0]);
        e.offer(99, 5, &ahead).unwrap();
        assert!(e.poll(true).unwrap().is_none(), "not due before update 100");
        e.offer(120, 6, &ahead).unwrap();
        // Offered while the first is being scored: skipped.
        e.offer(180, 7, &standing).unwrap();
        let first = e.poll(true).unwrap().expect("a score");
        assert_eq!((first.updates, first.episode, first.episodes), (120, 6, 2));
        e.offer(199, 8, &standing).unwrap();
        assert!(e.poll(true).unwrap().is_none(), "next due at update 200");
        e.offer(230, 9, &standing).unwrap();
        let second = e.poll(true).unwrap().expect("a score");
        assert_eq!(second.updates, 230);
        e.flush().unwrap();
        let best = if second.beats(Some(&first)) {
            &standing
        } else {
            &ahead
        };
        // The best one's networks, its provenance naming the score.
        let kept = std::fs::read(dir.join("policy.bin")).unwrap();
        let (header, _) = common::nets::policy_from_bytes(&kept).unwrap();
        let h = if std::ptr::eq(best, &standing) {
            second
        } else {
            first
        };
        let said = format!(
            "{} collisions in 2 episodes, after {} updates",
            h.collisions, h.updates
        );
        assert!(header.provenance.contains(&said), "{}", header.provenance);
        assert!(
            header.provenance.contains("room-10x15"),
            "{}",
            header.provenance
        );
        let networks = common::nets::with_provenance(best, |_| header.provenance).unwrap();
        assert_eq!(kept, networks);
        let log = std::fs::read_to_string(dir.join("eval.csv")).unwrap();
        assert_eq!(log.lines().count(), 3, "{log}");
        assert!(log.lines().nth(2).unwrap().starts_with("9,230,2,"), "{log}");

        // A write that fails (eval.csv a folder: a full disk fails the
        // same way) stays owed, and the next flush writes it.
        e.offer(330, 10, &ahead).unwrap();
        e.poll(true).unwrap().expect("a score");
        std::fs::remove_file(dir.join("eval.csv")).unwrap();
        std::fs::create_dir(dir.join("eval.csv")).unwrap();
        assert!(e.flush().is_err());
        assert!(e.flush().is_err(), "still owed");
        std::fs::remove_dir(dir.join("eval.csv")).unwrap();
        e.flush().unwrap();
        let log = std::fs::read_to_string(dir.join("eval.csv")).unwrap();
        assert_eq!(log.lines().count(), 4, "{log}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Published bytes that are no policy are counted and skipped; the
    /// next due weights are scored as usual.
    #[test]
    fn garbage_weights_are_skipped_not_fatal() {
        let dir = std::env::temp_dir().join(format!("td3dwa-held-out-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let e = GraphEval {
            every: 10,
            seeds: vec![8000],
            mixture: Mixture::single(ScenarioConfig::room_10x15()),
            rows: Vec::new(),
        };
        let mut e = Evaluator::new(e, &TrainConfig::default(), &dir).unwrap();
        let mut truncated = Policy::constant_bytes([0.5, 0.0]);
        truncated.truncate(truncated.len() / 2);
        for garbage in [b"not a policy".to_vec(), truncated, vec![0xff; 4096]] {
            e.offer(10, 1, &garbage).unwrap();
            assert_eq!(e.poll(true).unwrap(), None);
        }
        assert_eq!(e.dropped(), 3);
        assert!(!dir.join("policy.bin").exists() && e.rows().is_empty());
        e.offer(10, 2, &Policy::constant_bytes([0.5, 0.0])).unwrap();
        assert!(e.poll(true).unwrap().is_some());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Without a score, `policy.bin` is the learner's last policy.
    #[test]
    fn without_a_score_the_last_policy_is_the_runs_policy() {
        let dir = std::env::temp_dir().join(format!("td3dwa-held-out-last-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let e = GraphEval {
            every: 1000,
            seeds: vec![8000],
            mixture: Mixture::single(ScenarioConfig::room_10x15()),
            rows: Vec::new(),
        };
        let mut e = Evaluator::new(e, &TrainConfig::default(), &dir).unwrap();
        let last = Policy::constant_bytes([0.1, 0.0]);
        std::fs::write(dir.join("policy-last.bin"), &last).unwrap();
        e.finish().unwrap();
        assert_eq!(std::fs::read(dir.join("policy.bin")).unwrap(), last);
        assert!(!dir.join("eval.csv").exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn scores_are_due_at_the_next_multiple() {
        assert_eq!(next_after(0, 100), 100);
        assert_eq!(next_after(99, 100), 100);
        assert_eq!(next_after(100, 100), 200);
        assert_eq!(next_after(250, 100), 300);
    }
}
