//! `planner-proc`: one actor of the process graph. It drives one
//! environment slot of `sim-proc` over iceoryx2 (see `common::graph`).
//!
//! - `--mode train`: the latest published policy acts with exploration
//!   (the paper's epsilon schedule over this actor's episodes, or Ape-X's
//!   constant epsilon for actor i of N); n-step transitions go to the
//!   learner in batches; new weights are loaded when their version changes.
//! - `--mode eval`: any planner drives the slot greedily (the learned ones
//!   on the latest published weights, or `--weights FILE`).
//!
//! Every finished episode is reported on the run's `episodes` service.
//! Stops on SIGINT or SIGTERM.

use anyhow::{Context, bail};
use clap::Parser;
use common::config::ScenarioConfig;
use common::encoding::action_to_twist;
use common::graph::{EpisodeReport, GRAPH_VERSION, Graph, MAX_BATCH, TransitionHeader};
use common::msg::{Command, Observation, Outcome};
use common::nets::PolicyKind;
use common::planner_config::PlannerConfig;
use planner_proc::actor::{
    Explorer, NStep, Transition, apex_epsilon, encode_observation, episode_rng, epsilon_schedule,
};
use planner_proc::global::Route;
use planner_proc::learned::Policy;
use planner_proc::record::{EpisodeInfo, Recorder, ResultRecord};
use planner_proc::{Deliberation, EpisodeStart, Planner};
use sim_proc::env::{Env, Mode};
use sim_proc::slot::slot_config;
use std::time::Duration;

#[derive(Debug, Parser)]
#[command(
    name = "planner-proc",
    about = "A td3-dwa actor: drives one simulator slot over iceoryx2"
)]
struct Args {
    #[arg(long)]
    run: String,
    /// The slot of `sim-proc` to drive.
    #[arg(long, default_value_t = 0)]
    slot: usize,
    /// The scenario `sim-proc` serves (to rebuild each episode's static map).
    #[arg(long, default_value = "room-10x15")]
    scenario: String,
    /// train or eval; must match `sim-proc --mode`.
    #[arg(long, default_value = "train")]
    mode: String,
    /// eval: dwa, teb, td3-dwa, dqn-dwa, td3, dqn or gap. train: td3 or dqn.
    #[arg(long, default_value = "td3")]
    planner: String,
    /// A policy file instead of the graph's published weights (eval).
    #[arg(long)]
    weights: Option<std::path::PathBuf>,
    /// Planner settings (TOML: [path], [dwa], [teb]). Default: built in.
    #[arg(long)]
    planner_config: Option<std::path::PathBuf>,
    /// Training exploration: `paper` (1.0 x 0.992 per episode, floor 0.05)
    /// or `apex` (constant 0.4^(1 + 7 i / (N - 1)) for actor i of N).
    #[arg(long, default_value = "paper")]
    epsilon: String,
    /// This actor's index and the number of actors (for `--epsilon apex`).
    #[arg(long, default_value_t = 0)]
    actor: usize,
    #[arg(long, default_value_t = 1)]
    actors: usize,
    /// Transitions per message to the learner.
    #[arg(long, default_value_t = 32)]
    batch: usize,
    /// n of the n-step returns, and the discount.
    #[arg(long, default_value_t = 3)]
    n_step: usize,
    #[arg(long, default_value_t = 0.99)]
    gamma: f32,
    /// Gaussian noise on a continuous policy's action (window coordinates).
    #[arg(long, default_value_t = 0.1)]
    action_noise: f32,
    /// Seeds exploration.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Record episodes into DIR as MCAP (`launch view DIR` shows them,
    /// live while the graph runs).
    #[arg(long, value_name = "DIR")]
    record: Option<std::path::PathBuf>,
    /// With --record: every Nth episode of this actor (the first, the
    /// (N+1)-th, ...).
    #[arg(long, default_value_t = 1)]
    record_every: u64,
}

fn main() {
    if let Err(e) = run(Args::parse()) {
        eprintln!("planner-proc: error: {e:#}");
        std::process::exit(1);
    }
}

fn run(args: Args) -> anyhow::Result<()> {
    let train = match args.mode.as_str() {
        "train" => true,
        "eval" => false,
        other => bail!("--mode {other:?}: expected train or eval"),
    };
    if train && !matches!(args.planner.as_str(), "td3" | "dqn") {
        bail!("--mode train drives the policy itself: --planner td3 or dqn");
    }
    anyhow::ensure!(
        (1..=MAX_BATCH).contains(&args.batch),
        "--batch must lie in 1..={MAX_BATCH}"
    );
    anyhow::ensure!(
        (1..=100).contains(&args.n_step),
        "--n-step must lie in 1..=100"
    );
    let base = ScenarioConfig::resolve(&args.scenario)
        .with_context(|| format!("scenario `{}`", args.scenario))?;
    let cfg = slot_config(&base, args.slot);
    let learned = planner_proc::policy_kind(&args.planner).is_some();
    let want_kind = planner_proc::policy_kind(&args.planner).unwrap_or(PolicyKind::Td3);

    let graph = Graph::new(&args.run, &format!("actor{}", args.actor))?;
    let obs_service = graph.obs(args.slot)?;
    let obs_sub = obs_service
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("obs subscriber: {e:?}"))?;
    let cmd_service = graph.cmd(args.slot)?;
    let cmd_pub = cmd_service
        .publisher_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("cmd publisher: {e:?}"))?;
    let weights_service = graph.weights()?;
    let weights_sub = weights_service
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("weights subscriber: {e:?}"))?;
    let transitions_service = graph.transitions()?;
    let episodes_service = graph.episodes()?;
    let episodes_pub = episodes_service
        .publisher_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("episodes publisher: {e:?}"))?;
    // An eval actor reports each episode's planning times.
    let plans_service = graph.plans()?;
    let plans_pub = if train {
        None
    } else {
        Some(
            plans_service
                .publisher_builder()
                .initial_max_slice_len(cfg.episode.max_steps as usize + 1)
                .create()
                .map_err(|e| anyhow::anyhow!("plans publisher: {e:?}"))?,
        )
    };
    let mut plan_ms: Vec<f32> = Vec::new();
    let mut no_path = false;
    // Steps on which a fused planner chose its learned candidate, and had
    // the choice.
    let mut choices = (0u32, 0u32);
    // Recording: the simulator's metrics of each episode, for its result.
    anyhow::ensure!(args.record_every >= 1, "--record-every must be at least 1");
    let results_service = graph.results()?;
    let results_sub = match &args.record {
        Some(_) => Some(
            results_service
                .subscriber_builder()
                .create()
                .map_err(|e| anyhow::anyhow!("results subscriber: {e:?}"))?,
        ),
        None => None,
    };
    let mut recorder: Option<Recorder> = None;
    let mut deliberation = Deliberation::default();

    let mut policy: Option<Policy> = match &args.weights {
        Some(p) => Some(Policy::from_file(p)?),
        None => None,
    };
    let mut weights_version = 0u64;
    let pcfg = match &args.planner_config {
        Some(p) => PlannerConfig::from_file(p)?,
        None => PlannerConfig::default(),
    };
    let limits = cfg.robot.limits();
    let mut planner: Option<Box<dyn Planner>> = None;
    let mut rebuild = false;
    let mut route: Option<Route> = None;
    let mut nstep = NStep::default();
    let mut pending: Option<(Vec<f32>, [f32; 2])> = None;
    let mut outgoing: Vec<Transition> = Vec::new();
    let mut transitions_pub = None;
    let mut current: Option<(u64, u32)> = None;
    let (mut episodes_done, mut ret, mut rng) =
        (0u64, 0.0f32, episode_rng(args.seed ^ args.actor as u64, 0));
    let mut epsilon = 1.0f32;
    let mut dropped = 0u64;
    eprintln!(
        "planner-proc: actor {} on slot {} of run {} ({}, {})",
        args.actor, args.slot, args.run, args.planner, args.mode
    );

    // Spin while observations flow, then nap: the simulator answers in
    // microseconds, and an idle actor must not hold a core.
    let mut idle = 0u32;
    let mut waiting: Option<Observation> = None;
    while graph.wait(if idle < 200 {
        Duration::ZERO
    } else {
        Duration::from_micros(200)
    }) {
        idle = idle.saturating_add(1);
        // New weights: take the latest.
        while let Some(sample) = weights_sub
            .receive()
            .map_err(|e| anyhow::anyhow!("weights: {e:?}"))?
        {
            let h = *sample.user_header();
            if h.version != GRAPH_VERSION || h.weights_version <= weights_version {
                continue;
            }
            match Policy::from_bytes(sample.payload()) {
                Ok(p) if p.kind() == want_kind => {
                    weights_version = h.weights_version;
                    policy = Some(p);
                    // An eval planner takes new weights at its next episode.
                    rebuild = !train && learned;
                }
                _ => dropped += 1,
            }
        }
        // The next observation, or the one that waited for the first
        // weights.
        let obs: Observation = match obs_sub
            .receive()
            .map_err(|e| anyhow::anyhow!("obs: {e:?}"))?
        {
            Some(sample) => {
                idle = 0;
                *sample
            }
            None => match waiting.take() {
                Some(o) => o,
                None => continue,
            },
        };
        if obs.version != common::msg::PROTOCOL_VERSION || obs.outcome().is_none() {
            dropped += 1;
            continue;
        }
        if current.is_some_and(|(e, s)| (obs.episode, obs.step) <= (e, s))
            && obs.outcome() == Some(Outcome::Running)
        {
            continue; // already answered
        }
        if (train || learned) && policy.is_none() {
            waiting = Some(obs); // until the learner's first weights arrive
            continue;
        }
        let outcome = obs.outcome().unwrap_or(Outcome::Running);
        // The last transition of the current episode, and its report.
        if current.is_some_and(|(e, _)| e == obs.episode) {
            ret += obs.reward;
        }
        // The encoded observation: the end of the pending transition and,
        // within the same episode, the start of the next one.
        let mut state = if train {
            route
                .as_ref()
                .map(|r| encode_state(&obs, r, &policy, &limits))
        } else {
            None
        };
        if let (Some((s, a)), Some(next)) = (pending.take(), state.as_ref())
            && current.is_some_and(|(e, _)| e == obs.episode)
        {
            let end = outcome
                .is_terminal()
                .then_some(matches!(outcome, Outcome::Goal | Outcome::Collision));
            nstep.push(
                (s, a, obs.reward),
                next,
                args.n_step,
                args.gamma,
                end,
                |t| outgoing.push(t),
            );
        }
        if outcome.is_terminal() {
            let report = EpisodeReport {
                version: GRAPH_VERSION,
                actor: args.actor as u32,
                episode: obs.episode,
                outcome: outcome.code(),
                steps: obs.step,
                return_: ret,
                epsilon: if train { epsilon } else { 0.0 },
                weights_version,
            };
            let _ = episodes_pub.send_copy(report);
            if let (Some(rec), Some(dir), Some(sub)) = (recorder.take(), &args.record, &results_sub)
            {
                let mut summary = None;
                while let Some(r) = sub
                    .receive()
                    .map_err(|e| anyhow::anyhow!("results: {e:?}"))?
                {
                    if r.version == GRAPH_VERSION
                        && r.slot == args.slot as u32
                        && r.episode == obs.episode
                    {
                        summary = Some(*r);
                    }
                }
                match summary {
                    Some(m) => {
                        let mut result = ResultRecord::from_summary(&m);
                        if no_path {
                            result.outcome = "no-path".into();
                        }
                        let rec = rec.finish(&obs, result);
                        // A graph started again (--resume) numbers its
                        // episodes from 0 again: never overwrite.
                        let stem = format!(
                            "actor{}-episode{:06}-{}",
                            args.actor, obs.episode, rec.info.planner
                        );
                        let mut path = dir.join(format!("{stem}.mcap"));
                        let mut k = 1;
                        while path.exists() {
                            k += 1;
                            path = dir.join(format!("{stem}-{k}.mcap"));
                        }
                        let bytes = rec.to_mcap()?;
                        common::container::write_atomic(&path, &bytes)?;
                    }
                    None => eprintln!(
                        "planner-proc: episode {}: the simulator sent no metrics; not recorded",
                        obs.episode
                    ),
                }
            }
            if let Some(publisher) = &plans_pub {
                // At least one value (nothing was planned without a path;
                // the launcher ignores the times then).
                if plan_ms.is_empty() {
                    plan_ms.push(0.0);
                }
                let n = plan_ms.len().min(cfg.episode.max_steps as usize + 1);
                let mut sample = publisher
                    .loan_slice_uninit(n)
                    .map_err(|e| anyhow::anyhow!("plans loan: {e:?}"))?;
                *sample.user_header_mut() = common::graph::PlanHeader {
                    version: GRAPH_VERSION,
                    slot: args.slot as u32,
                    episode: obs.episode,
                    no_path: no_path as u32,
                    learned_steps: choices.0,
                    fused_steps: choices.1,
                };
                sample
                    .write_from_slice(&plan_ms[..n])
                    .send()
                    .map_err(|e| anyhow::anyhow!("plans send: {e:?}"))?;
            }
            if !train {
                println!(
                    "episode {}: {} after {} steps, return {ret:.2} (weights v{weights_version})",
                    obs.episode,
                    outcome.as_str(),
                    obs.step
                );
            }
            episodes_done += 1;
            current = Some((obs.episode, obs.step));
            pending = None;
            continue;
        }
        // A new episode: its static map, its route, the planner's reset.
        if current.is_none_or(|(e, _)| e != obs.episode) {
            // The slot's episode as the simulator drew it: an evaluation
            // seed, or the slot's training episode.
            let scenario = if obs.eval == 1 {
                Env::scenario_of(&cfg, &Mode::Eval(vec![obs.eval_seed]), 0)?
            } else {
                Env::scenario_of(&cfg, &Mode::Train, obs.episode)?
            };
            let start = EpisodeStart {
                map: scenario.map_grid(pcfg.path.resolution),
                start: scenario.start,
                goal: scenario.goal,
            };
            route = Route::for_episode(&start, cfg.robot.radius, &pcfg.path).ok();
            state = None; // encoded with the last episode's route
            if !train && (planner.is_none() || rebuild) {
                rebuild = false;
                planner = Some(planner_proc::by_name(
                    &args.planner,
                    &cfg.robot,
                    cfg.episode.dt,
                    &pcfg,
                    policy.clone(),
                )?);
            }
            plan_ms.clear();
            choices = (0, 0);
            no_path = false;
            if let Some(p) = planner.as_mut() {
                // Without a path the robot stands until the episode ends;
                // the episode counts as one without a path.
                no_path = p.reset(&start).is_err();
            }
            recorder = match &args.record {
                Some(_) if episodes_done % args.record_every == 0 => {
                    let (name, route) = match planner.as_ref() {
                        Some(p) => (p.name().to_string(), p.route()),
                        None => (args.planner.clone(), route.as_ref()),
                    };
                    let seed = if obs.eval == 1 {
                        obs.eval_seed
                    } else {
                        obs.episode
                    };
                    let mode = if obs.eval == 1 { "eval" } else { "train" };
                    Some(Recorder::new(EpisodeInfo {
                        source: format!("actor {}", args.actor),
                        ..EpisodeInfo::new(&cfg, &scenario, &name, route, &obs.scan, seed, mode)
                    }))
                }
                _ => None,
            };
            nstep = NStep::default();
            ret = 0.0;
            rng = episode_rng(args.seed ^ ((args.actor as u64) << 32), episodes_done);
            epsilon = match args.epsilon.as_str() {
                "apex" => apex_epsilon(args.actor, args.actors, 0.4, 7.0),
                _ => epsilon_schedule(1.0, 0.992, 0.05, episodes_done),
            };
        }
        current = Some((obs.episode, obs.step));
        let twist = if train {
            let (Some(p), Some(r)) = (policy.as_ref(), route.as_ref()) else {
                continue;
            };
            let s = match state.take() {
                Some(s) => s,
                None => encode_state(&obs, r, &policy, &limits),
            };
            let explorer = Explorer {
                epsilon,
                action_noise: args.action_noise,
                discrete: match p.kind() {
                    PolicyKind::Td3 => None,
                    PolicyKind::Dqn => p.header.actions,
                },
            };
            let t0 = std::time::Instant::now();
            let a = explorer.act(&mut rng, || p.act(&s));
            pending = Some((s, a));
            let twist = action_to_twist(a, &limits.window(obs.velocity, cfg.episode.dt));
            if let Some(r) = recorder.as_mut() {
                let ms = t0.elapsed().as_secs_f32() * 1e3;
                r.step(&obs, &Deliberation::default(), twist, ms);
            }
            twist
        } else {
            match planner.as_mut() {
                Some(_) if no_path => {
                    let stand = common::kinematics::Twist::new(0.0, 0.0);
                    if let Some(r) = recorder.as_mut() {
                        r.step(&obs, &Deliberation::default(), stand, 0.0);
                    }
                    stand
                }
                Some(p) => {
                    let t0 = std::time::Instant::now();
                    let twist = match recorder.as_mut() {
                        Some(_) => p.plan_explained(&obs, &mut deliberation),
                        None => p.plan(&obs),
                    };
                    let ms = t0.elapsed().as_secs_f32() * 1e3;
                    plan_ms.push(ms);
                    if let Some(learned) = p.learned_chosen() {
                        choices.0 += learned as u32;
                        choices.1 += 1;
                    }
                    if let Some(r) = recorder.as_mut() {
                        r.step(&obs, &deliberation, twist, ms);
                    }
                    twist
                }
                None => continue,
            }
        };
        cmd_pub
            .send_copy(Command::reply(&obs, twist))
            .map_err(|e| anyhow::anyhow!("cmd: {e:?}"))?;
        // Full batches go to the learner.
        while outgoing.len() >= args.batch {
            let publisher = match &transitions_pub {
                Some(p) => p,
                None => {
                    let len = args.batch * common::graph::stride(outgoing[0].state.len());
                    transitions_pub = Some(
                        transitions_service
                            .publisher_builder()
                            .initial_max_slice_len(len)
                            .create()
                            .map_err(|e| anyhow::anyhow!("transitions publisher: {e:?}"))?,
                    );
                    transitions_pub.as_ref().unwrap()
                }
            };
            let batch: Vec<Transition> = outgoing.drain(..args.batch).collect();
            let obs_dim = batch[0].state.len();
            // Initial priorities: |TD error| under the current weights.
            let td = policy.as_ref().and_then(|p| p.td_errors(&batch));
            let mut flat = Vec::with_capacity(batch.len() * common::graph::stride(obs_dim));
            for (i, t) in batch.iter().enumerate() {
                let priority = td.as_ref().map(|e| e[i].abs()).filter(|p| p.is_finite());
                t.wire(priority).write(&mut flat);
            }
            let mut sample = publisher
                .loan_slice_uninit(flat.len())
                .map_err(|e| anyhow::anyhow!("transitions loan: {e:?}"))?;
            *sample.user_header_mut() = TransitionHeader {
                version: GRAPH_VERSION,
                actor: args.actor as u32,
                count: batch.len() as u32,
                obs_dim: obs_dim as u32,
            };
            sample
                .write_from_slice(&flat)
                .send()
                .map_err(|e| anyhow::anyhow!("transitions send: {e:?}"))?;
        }
    }
    eprintln!(
        "planner-proc: actor {} stopped after {episodes_done} episodes (weights version {weights_version}, {dropped} messages dropped)",
        args.actor
    );
    Ok(())
}

/// The encoded state of `obs` with the policy's encoding (the default
/// without a policy).
fn encode_state(
    obs: &Observation,
    route: &Route,
    policy: &Option<Policy>,
    limits: &common::kinematics::VelocityLimits,
) -> Vec<f32> {
    match policy {
        Some(p) => encode_observation(&p.header.encoding, limits, obs, route),
        None => encode_observation(&Default::default(), limits, obs, route),
    }
}
