//! `launch join ENDPOINT --run NAME --actors M`: adds this host's cores
//! to a training that runs elsewhere (`launch train --actors N --listen
//! ENDPOINT` there). It starts `bridge-proc join`, which reaches the
//! learner over zenoh and fetches the run's settings, then a local
//! `sim-proc` with M slots and M exploring actors. Observations and
//! commands stay in this host's shared memory; the bridge sends the
//! transitions and brings the weights. Runs until Ctrl-C; a dead actor or
//! bridge is started again.
//!
//! ```text
//! # with runs/td3/join/host1.toml from the learner's host copied here:
//! launch join 10.0.0.5:7447 --run td3 --actors 4 --credentials host1.toml
//! ```
//!
//! The credentials file names the host: its name in the run is the one
//! the learner admitted it under (`launch train --listen ... --hosts`).

use super::graph::{GraphRun, Proc, Spec, actor_args, fresh_log, restart_dead, slot_book, stop};
use anyhow::Context;
use bridge_proc::cli::BridgeArgs;
use learner_proc::train::TrainConfig;
use sim_proc::cli::SimArgs;
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The learner's zenoh endpoint: `10.0.0.5:7447` is
    /// `tls/10.0.0.5:7447`; plain `tcp/` only to loopback, or with
    /// --insecure.
    pub endpoint: String,
    /// The run to join.
    #[arg(long)]
    pub run: String,
    /// Actors to run here.
    #[arg(long, default_value_t = 1, value_parser = super::actor_count)]
    pub actors: usize,
    /// This host's credentials file: `runs/NAME/join/HOST.toml` from the
    /// learner's host (written by launch train --listen). It names the
    /// host.
    #[arg(long)]
    pub credentials: PathBuf,
    /// Take plain TCP to an address that is not loopback (weights,
    /// settings and transitions cross the network in clear).
    #[arg(long)]
    pub insecure: bool,
    /// Where this host's side of the run lives: runs/NAME-HOST/.
    #[arg(long, default_value = "runs")]
    pub runs: PathBuf,
    /// Seconds to keep trying to reach the learner.
    #[arg(long, default_value_t = 60)]
    pub patience: u64,
}

/// A number of the host name's, so that this host's episodes and
/// exploration differ from every other host's (FNV-1a).
fn salt(host: &str) -> u64 {
    host.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

pub fn run(args: Args) -> anyhow::Result<()> {
    common::graph::check_run_name(&args.run)?;
    let credentials = args.credentials.clone();
    let cred = bridge_proc::session::Credentials::read(&credentials).with_context(|| {
        format!(
            "--credentials {} (copy this host's file from runs/{}/join/ on the learner's host)",
            credentials.display(),
            args.run
        )
    })?;
    anyhow::ensure!(
        cred.run == args.run,
        "{}: credentials of run `{}`, not `{}`",
        credentials.display(),
        cred.run,
        args.run
    );
    let host = cred.host;
    let endpoint = bridge_proc::session::with_scheme(&args.endpoint);
    if bridge_proc::session::transport(&endpoint, args.insecure)?
        == bridge_proc::session::Transport::Insecure
    {
        eprintln!("{}", bridge_proc::session::INSECURE_WARNING);
    }
    let local = format!("{}-{host}", args.run);
    common::graph::check_run_name(&local)
        .with_context(|| format!("this host's run name `{local}` (run and host together)"))?;
    let dir = args.runs.join(&local);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    // The bridge writes the learner's settings afresh into learner/;
    // this host's own (its seeds) are derived from them once, here, so a
    // restarted bridge changes nothing the actors read.
    let learner = dir.join("learner");
    let _ = std::fs::remove_dir_all(&learner);
    let bridge = BridgeArgs::Join(bridge_proc::join::Join {
        run: args.run.clone(),
        local: local.clone(),
        host: host.clone(),
        connect: endpoint.clone(),
        credentials: credentials.clone(),
        insecure: args.insecure,
        dir: learner.clone(),
        actors: args.actors as u32,
        patience: Duration::from_secs(args.patience),
    });
    let mut children = vec![Proc::start(
        "bridge",
        Spec::Bridge(bridge),
        fresh_log(&dir, "bridge.log"),
        &[],
    )?];
    let result = (|| -> anyhow::Result<()> {
        // The bridge has the settings once it reached the learner (it
        // writes the scenario last).
        let deadline = Instant::now() + Duration::from_secs(args.patience + 30);
        while !learner.join("scenario.toml").exists() {
            if let Some(status) = children[0].child.try_wait()? {
                let log = std::fs::read_to_string(&children[0].log).unwrap_or_default();
                anyhow::bail!(
                    "bridge-proc stopped ({status}) before it reached the learner:\n{}",
                    log.trim_end()
                );
            }
            anyhow::ensure!(
                Instant::now() < deadline,
                "no settings from the learner at {} (see {})",
                args.endpoint,
                children[0].log.display()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        let mut train: TrainConfig = common::config::read_toml(&learner.join("train.toml"))?;
        let graph: toml::Table = common::config::read_toml(&learner.join("graph.toml"))?;
        let epsilon = match graph.get("epsilon").and_then(|v| v.as_str()) {
            Some("apex") => planner_proc::actor::EpsilonSchedule::Apex,
            _ => planner_proc::actor::EpsilonSchedule::Paper,
        };
        // Episodes and exploration of this host's own.
        let salt = salt(&host);
        let mut sc = common::config::ScenarioConfig::from_file(&learner.join("scenario.toml"))?;
        sc.seeds.train = sc.seeds.train.wrapping_add(salt);
        let scenario = dir.join("scenario.toml");
        super::write_atomic(&scenario, sc.to_toml().as_bytes())?;
        train.seed ^= salt;
        // The learner's host paces its own actors; these explore freely.
        train.transitions_per_update = None;
        let scenario_arg = scenario.display().to_string();
        let sim = SimArgs {
            scenario: scenario_arg.clone(),
            slots: args.actors,
            state: Some(slot_book(&dir, false)?),
            ..SimArgs::new(&local)
        };
        children.push(Proc::start(
            "sim-proc",
            Spec::Sim(sim),
            fresh_log(&dir, "sim.log"),
            &[],
        )?);
        let planner_config = dir.join("planner.toml");
        let pcfg = common::planner_config::PlannerConfig {
            path: train.path.clone(),
            ..Default::default()
        };
        super::write_atomic(&planner_config, toml::to_string(&pcfg)?.as_bytes())?;
        let g = GraphRun {
            run: &local,
            dir: &dir,
            scenario: &scenario_arg,
            mixture: None,
            actors: args.actors,
            train,
            config: None,
            episodes: u64::MAX,
            checkpoint_secs: 0,
            epsilon,
            window: 100,
            duration: None,
            progress: None,
            record_every: None,
            log: Vec::new(),
            pin: false,
            listen: None,
            max_actors: args.actors,
            keep_replay: false,
            eval: None,
        };
        for i in 0..args.actors {
            children.push(Proc::actor(
                i,
                actor_args(&g, i, &planner_config, 0),
                fresh_log(&dir, &format!("actor{i}.log")),
                &[],
            )?);
        }
        eprintln!(
            "host {host} joined run {} at {} with {} actor(s); logs in {} (Ctrl-C leaves)",
            args.run,
            args.endpoint,
            args.actors,
            dir.display()
        );
        supervise(&local, &mut children)
    })();
    stop(&mut children);
    result
}

/// Until Ctrl-C: a child that died is started again (an actor goes on
/// from its first episode's schedule: its count is not kept here).
fn supervise(local: &str, children: &mut [Proc]) -> anyhow::Result<()> {
    let graph = common::graph::Graph::new(local, "launch")?;
    while graph.wait(Duration::from_millis(100)) {
        restart_dead(children, |_| 0)?;
    }
    Ok(())
}
