//! An extra actor on a running training graph: it asks the graph's
//! simulator for a slot of its own, drives it with DWA (any
//! `planner_proc::Planner` would do), prints each episode's end, and
//! leaves after a few episodes, when the simulator frees its slot.
//!
//! ```sh
//! cargo run --release -p launch -- train --actors 1 --run demo &                # a graph to attach to
//! cargo run --release -p td3dwa-examples --example attach_actor -- demo 3 room-10x15
//! ```
//!
//! This is what `launch attach --mode eval` does through `planner-proc`,
//! in one file: the slot's observations and maps come over iceoryx2 on
//! services named by `common::graph::Graph`, each command answers one
//! observation, and ringing the `Cmd` doorbell wakes the simulator. The
//! scenario named must be the graph's (its `runs/NAME/graph.toml` says
//! which): it gives DWA the robot's limits.

use anyhow::Context;
use common::graph::{Command, MapHeader, Observation};
use common::graph::{GRAPH_VERSION, Graph, TICK, Topic, Waiter};
use common::kinematics::Twist;
use common::map::EpisodeMap;
use common::planner_config::PlannerConfig;
use planner_proc::{EpisodeStart, PlannerName};
use std::time::Duration;

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let run = args
        .next()
        .context("usage: attach_actor RUN [EPISODES] [SCENARIO]")?;
    let episodes: u64 = match args.next() {
        Some(n) => n
            .parse()
            .map_err(|_| anyhow::anyhow!("episodes: expected a count, found {n:?}"))?,
        None => 3,
    };
    let scenario = args.next().unwrap_or_else(|| "room-10x15".into());
    let cfg = common::config::ScenarioConfig::resolve(&scenario)?;
    let pcfg = PlannerConfig::default();
    let mut planner =
        planner_proc::by_name(PlannerName::Dwa, &cfg.robot, cfg.episode.dt, &pcfg, None)?;

    let graph = Graph::new(&run, "example-actor")?;
    let grant = graph.request_slot(Duration::from_secs(30))?;
    anyhow::ensure!(
        grant.version == GRAPH_VERSION && grant.granted == 1,
        "run `{run}` gave no slot (graph version {}, this build {GRAPH_VERSION}; it serves at most {} actors)",
        grant.version,
        grant.max_slots
    );
    let slot = grant.slot as usize;
    let observations = graph
        .obs(slot)?
        .subscriber_builder()
        .create()
        .context("obs subscriber")?;
    let maps = graph
        .map(slot)?
        .subscriber_builder()
        .create()
        .context("map subscriber")?;
    // While this publisher lives the slot is this actor's.
    let commands = graph
        .cmd(slot)?
        .publisher_builder()
        .create()
        .context("cmd publisher")?;
    let inbox = graph.inbox(Topic::Obs(slot))?;
    let waiter = Waiter::new()?;
    let _attached = waiter.attach(&inbox)?;
    // Created last: its arrival makes the simulator send the slot's
    // current map and observation to the subscribers above.
    let wake_simulator = graph.bell(Topic::Cmd)?;
    println!("attached to slot {slot} of run {run}");

    let mut map: Option<(MapHeader, EpisodeMap)> = None;
    // The episode the planner was reset for, and the last step answered.
    let (mut current, mut answered) = (None, None);
    // The planner found no path for the current episode: the robot stands.
    let mut stand = false;
    let mut waiting: Option<Observation> = None;
    let mut done = 0;
    while done < episodes && waiter.wait_for(|| observations.has_samples().unwrap_or(true), TICK)? {
        inbox.drain();
        while let Some(m) = maps.receive().context("map")? {
            match EpisodeMap::from_wire(m.user_header(), m.payload()) {
                Ok(m2) => map = Some((*m.user_header(), m2)),
                Err(e) => eprintln!("a map dropped: {e}"),
            }
        }
        let mut arrived: Vec<Observation> = waiting.take().into_iter().collect();
        while let Some(o) = observations.receive().context("obs")? {
            arrived.push(*o.payload());
        }
        for obs in arrived {
            let Some(outcome) = obs.outcome().filter(|_| obs.version == GRAPH_VERSION) else {
                continue;
            };
            if outcome.is_terminal() {
                if current.take() == Some(obs.episode) {
                    done += 1;
                    println!(
                        "episode {}: {} after {} steps",
                        obs.episode,
                        outcome.as_str(),
                        obs.step
                    );
                }
                continue;
            }
            if answered.is_some_and(|a| (obs.episode, obs.step) <= a) {
                continue;
            }
            if current != Some(obs.episode) {
                // A new episode: the planner needs its map first.
                let Some((_, m)) = map.as_ref().filter(|(h, _)| h.is_for(&obs)) else {
                    waiting = Some(obs);
                    continue;
                };
                stand = planner
                    .reset(&EpisodeStart::new(m, pcfg.path.resolution))
                    .is_err();
                if stand {
                    println!("episode {}: no path; the robot stands", obs.episode);
                }
                current = Some(obs.episode);
            }
            let twist = if stand {
                Twist::default()
            } else {
                planner.plan(&obs)
            };
            commands
                .send_copy(Command::reply(&obs, twist))
                .context("cmd")?;
            wake_simulator.ring();
            answered = Some((obs.episode, obs.step));
        }
    }
    println!("left slot {slot} after {done} episodes");
    Ok(())
}
