//! `launch graph-bench`: the whole training graph's throughput with 1, 2
//! and 4 actors: total env steps per second (the transitions the learner
//! received) and learner updates per second, at the training defaults,
//! each against the same work done in one process in the same run.
//!
//! ```text
//! launch graph-bench                          # 1, 2 and 4 actors, 20 s each
//! launch graph-bench --actors 2 --seconds 60
//! ```
//!
//! First the baselines, in this process:
//!
//! - `solo learner updates_per_s=F`: the learner's update (`learn`: a
//!   prioritized batch from a replay of random transitions, the update,
//!   the new priorities) alone on a quiet machine; `beside_a_busy_core=F`:
//!   the same while another thread spins on the second core, which is what
//!   the machine leaves a learner whose neighbour core is never idle.
//! - `actor loop env_steps_per_s=F`: the graph's actor and one simulator
//!   slot in one thread, no IPC (the same `Actor` and `Slot` code: the
//!   policy explores, n-step transitions are batched with their
//!   priorities).
//!
//! Then per count `actors=N env_steps_per_s=F updates_per_s=F
//! learner_of_solo=R env_of_actor_loop=R`: medians of the learner's
//! once-a-second figures over the run's second half, and their ratios to
//! the baselines. A run's seconds count from the first transitions that
//! reach the learner, so a slow start is not measured.

use common::config::ScenarioConfig;
use common::graph::Observation;
use common::graph::SlotMode;
use learner_proc::replay::TransitionReplay;
use learner_proc::train::{Agent, TrainConfig, learn};
use planner_proc::actor::{Actor, ActorSettings, EpsilonSchedule, Step};
use rand::{RngExt, SeedableRng};
use sim_proc::env::Mode;
use sim_proc::slot::{Slot, slot_config};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Actor counts to run; repeat for several. Default: 1, 2 and 4.
    #[arg(long)]
    pub actors: Vec<usize>,
    /// Seconds per run.
    #[arg(long, default_value_t = 20)]
    pub seconds: u64,
    /// Preset name or TOML file.
    #[arg(long, default_value = "room-10x15")]
    pub scenario: String,
    /// Let the scheduler place the graph's processes (as `launch train
    /// --no-pin`).
    #[arg(long)]
    pub no_pin: bool,
}

pub(super) fn median(mut v: Vec<f32>) -> f32 {
    if v.is_empty() {
        return f32::NAN;
    }
    v.sort_by(f32::total_cmp);
    v[v.len() / 2]
}

pub fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(args.seconds >= 4, "--seconds must be at least 4");
    super::scenario(&args.scenario)?;
    let counts = if args.actors.is_empty() {
        vec![1, 2, 4]
    } else {
        args.actors.clone()
    };
    let train = TrainConfig::default();
    let scenario = super::scenario(&args.scenario)?;
    // A third of a run's time for each baseline, in three timed parts.
    let part = Duration::from_secs_f64(args.seconds as f64 / 9.0);
    // The replay as full as the graph's gets in a run (at 15,000
    // transitions a second).
    let fill = (15_000 * args.seconds as usize).min(train.capacity);
    let baselines = crate::progress::Progress::new("baselines", 3, "parts");
    baselines.set(0, "the learner alone");
    let solo = solo_learner(&train, part, fill, None)?;
    baselines.set(1, "the learner beside the actor loop");
    let beside = solo_learner(&train, part, fill, Some(&scenario))?;
    baselines.set(2, "the actor loop");
    let alone = actor_loop(&scenario, &train, part)?;
    baselines.finish("measured");
    println!("solo learner updates_per_s={solo:.0} beside_the_actor_loop={beside:.0}");
    println!("actor loop env_steps_per_s={alone:.0}");
    let dir = std::env::temp_dir().join(format!("td3dwa-graph-bench-{}", std::process::id()));
    for n in counts {
        let run = format!("graphbench{}-{n}", std::process::id());
        let label = format!("actors={n}");
        let out = super::graph::run(super::graph::GraphRun {
            run: &run,
            dir: &dir.join(&run),
            scenario: &args.scenario,
            mixture: None,
            actors: n,
            train: train.clone(),
            config: None,
            episodes: u64::MAX,
            checkpoint_secs: 30,
            epsilon: planner_proc::actor::EpsilonSchedule::Paper,
            window: 100,
            duration: Some(Duration::from_secs(args.seconds)),
            progress: Some(&label),
            record_every: None,
            log: Vec::new(),
            pin: !args.no_pin,
            listen: None,
            max_actors: common::graph::MAX_ACTORS,
            keep_replay: false,
            eval: None,
        })?;
        let half = &out.stats[out.stats.len() / 2..];
        let steps = median(half.iter().map(|s| s.transitions_per_s).collect());
        let updates = median(half.iter().map(|s| s.updates_per_s).collect());
        println!(
            "actors={n} env_steps_per_s={steps:.0} updates_per_s={updates:.0} learner_of_solo={:.2} env_of_actor_loop={:.2}",
            updates / solo as f32,
            steps / alone as f32
        );
        eprintln!("  {} episodes in {} s", out.episodes, args.seconds);
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

/// The median of three timed parts of `part` each.
fn median3(mut rate: impl FnMut() -> f64) -> f64 {
    let mut r = [rate(), rate(), rate()];
    r.sort_by(f64::total_cmp);
    r[1]
}

/// The learner's updates/s alone, with its replay holding `fill`
/// transitions (random ones); `beside`: with the actor loop running in
/// another thread (on the other core where there is one).
fn solo_learner(
    cfg: &TrainConfig,
    part: Duration,
    fill: usize,
    beside: Option<&ScenarioConfig>,
) -> anyhow::Result<f64> {
    let d = cfg.encoding.dims();
    let mut memory = TransitionReplay::new(cfg.capacity, cfg.alpha, d);
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    let (mut s, mut n) = (vec![0.0f32; d], vec![0.0f32; d]);
    for i in 0..fill.max(cfg.batch) {
        s.iter_mut()
            .chain(n.iter_mut())
            .for_each(|x| *x = rng.random_range(-1.0..1.0));
        let t = common::graph::WireTransition {
            state: &s,
            action: [0.3, -0.2],
            reward: (i % 7) as f32 * 0.1,
            discount: if i % 10 == 0 { 0.0 } else { 0.97 },
            priority: None,
            next: &n,
        };
        memory.push(&t, None);
    }
    // As the learner process does.
    learner_proc::train::flush_denormals();
    let mut agent = Agent::new(cfg);
    let stop = AtomicBool::new(false);
    std::thread::scope(|scope| {
        let neighbour = beside.map(|scenario| {
            let stop = &stop;
            scope.spawn(move || -> anyhow::Result<()> {
                let mut other = ActorLoop::new(scenario, cfg)?;
                while !stop.load(Ordering::Relaxed) {
                    other.step()?;
                }
                Ok(())
            })
        });
        for _ in 0..5 {
            learn(cfg, &mut agent, &mut memory, &mut rng);
        }
        let rate = median3(|| {
            let (t0, mut k) = (Instant::now(), 0u64);
            while t0.elapsed() < part {
                learn(cfg, &mut agent, &mut memory, &mut rng);
                k += 1;
            }
            k as f64 / t0.elapsed().as_secs_f64()
        });
        stop.store(true, Ordering::Relaxed);
        if let Some(h) = neighbour {
            h.join().expect("the actor loop's thread")?;
        }
        Ok(rate)
    })
}

/// The graph's actor and a simulator slot in one thread, no IPC.
struct ActorLoop {
    slot: Slot,
    actor: Actor,
    obs: Observation,
}

impl ActorLoop {
    fn new(scenario: &ScenarioConfig, cfg: &TrainConfig) -> anyhow::Result<Self> {
        let slot = Slot::new(slot_config(scenario, 0), Mode::Train)?;
        let mut actor = Actor::new(
            ActorSettings {
                actor: 0,
                actors: 1,
                slot: 0,
                mode: SlotMode::Train,
                planner: crate::trainer::trained_planner(cfg),
                scenario: scenario.clone(),
                planner_config: common::planner_config::PlannerConfig {
                    path: cfg.path.clone(),
                    ..Default::default()
                },
                epsilon: EpsilonSchedule::Paper,
                epsilon_start: cfg.epsilon_start,
                epsilon_decay: cfg.epsilon_decay,
                epsilon_min: cfg.epsilon_min,
                first_episode: 0,
                batch: 32,
                n_step: cfg.n_step as usize,
                gamma: cfg.gamma(),
                action_noise: cfg.action_noise,
                seed: cfg.seed,
                record_every: None,
                pace: None,
            },
            None,
        )?;
        let weights = Agent::new(cfg).policy_bytes_with(cfg, "graph-bench".into(), true)?;
        actor.on_weights(1, &weights);
        let (h, o) = slot.map_message()?;
        actor.on_map(&h, &o)?;
        let mut obs = Observation::empty();
        slot.observe(&mut obs);
        let mut l = Self { slot, actor, obs };
        for _ in 0..100 {
            l.step()?;
        }
        Ok(l)
    }

    /// One env step, as the graph's simulator and actor take it.
    fn step(&mut self) -> anyhow::Result<()> {
        let (slot, actor) = (&mut self.slot, &mut self.actor);
        match actor.on_observation(&self.obs)? {
            Step::Command(c) => {
                if slot.apply(&c)?.is_ok_and(|a| a.ended) {
                    if let Some(end) = slot.take_terminal() {
                        actor.on_observation(&end)?;
                    }
                    let (h, o) = slot.map_message()?;
                    actor.on_map(&h, &o)?;
                }
            }
            // No path in this episode: the graph's simulator would free
            // the silent slot and start the next one.
            Step::Skip => {
                slot.restart()?;
                let (h, o) = slot.map_message()?;
                actor.on_map(&h, &o)?;
            }
            other => anyhow::bail!("actor loop: the actor answered {other:?}"),
        }
        slot.observe(&mut self.obs);
        while actor.take_batch().is_some() {}
        Ok(())
    }
}

/// The actor loop's env steps/s.
fn actor_loop(scenario: &ScenarioConfig, cfg: &TrainConfig, part: Duration) -> anyhow::Result<f64> {
    let mut l = ActorLoop::new(scenario, cfg)?;
    let mut failed = None;
    let rate = median3(|| {
        let (t0, mut k) = (Instant::now(), 0u64);
        while t0.elapsed() < part && failed.is_none() {
            if let Err(e) = l.step() {
                failed = Some(e);
            }
            k += 1;
        }
        k as f64 / t0.elapsed().as_secs_f64()
    });
    match failed {
        Some(e) => Err(e),
        None => Ok(rate),
    }
}
