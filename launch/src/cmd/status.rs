//! `launch status`: the graphs running on this machine: their processes
//! (from iceoryx2's node registry), the learner's latest figures, and
//! the remote hosts where the run serves them.
//!
//! ```text
//! launch status              # every run
//! launch status --run td3
//! ```

use anyhow::Context;
use common::graph::{GRAPH_VERSION, Graph, live_nodes};
use iceoryx2::prelude::{ZeroCopySend, ipc};
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use std::fmt::Debug;

/// The newest message of this graph version on a service with history 1:
/// the publisher delivers it when it next publishes, within a second
/// (the learner's figures, the bridge's hosts); a loaded machine gets 3.
fn newest<T: Debug + Copy + ZeroCopySend + 'static>(
    service: &PortFactory<ipc::Service, T, ()>,
    what: &str,
    version: impl Fn(&T) -> u32,
) -> anyhow::Result<Option<T>> {
    let sub = service
        .subscriber_builder()
        .create()
        .with_context(|| format!("{what} subscriber"))?;
    let mut latest = None;
    for _ in 0..120 {
        while let Some(s) = sub.receive().with_context(|| what.to_string())? {
            if version(&s) == GRAPH_VERSION {
                latest = Some(*s);
            }
        }
        if latest.is_some() {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(25));
    }
    Ok(latest)
}

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Only this run.
    #[arg(long)]
    pub run: Option<String>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let nodes: Vec<_> = live_nodes()
        .into_iter()
        .filter(|n| args.run.as_ref().is_none_or(|r| *r == n.run))
        .filter(|n| n.role != "status")
        .collect();
    if nodes.is_empty() {
        println!(
            "no graph running{}",
            args.run
                .as_ref()
                .map_or(String::new(), |r| format!(" under the name `{r}`"))
        );
        return Ok(());
    }
    let mut runs: Vec<&str> = nodes.iter().map(|n| n.run.as_str()).collect();
    runs.dedup();
    for run in runs {
        println!("run {run}");
        for n in nodes.iter().filter(|n| n.run == run) {
            println!("  {:<12} pid {}", n.role, n.pid);
        }
        let graph = Graph::new(run, "status")?;
        let latest = newest(&graph.stats()?, "stats", |s| s.version)?;
        match latest {
            Some(s) => {
                println!(
                    "  learner: {} updates ({:.0}/s), replay {}, {} transitions ({:.0}/s), {} dropped, weights v{}, {} updates skipped as not finite",
                    s.updates,
                    s.updates_per_s,
                    s.replay,
                    s.transitions,
                    s.transitions_per_s,
                    s.dropped,
                    s.weights_version,
                    s.skipped
                );
                if s.disk_errors > 0 {
                    println!(
                        "  learner: {} writes failed (a full disk?): checkpoints and publications pause while they fail; see learner.log",
                        s.disk_errors
                    );
                }
            }
            None => println!("  learner: no figures yet"),
        }
        if let Some(s) = latest {
            print_rates("  ", &s.per_actor);
        }
        if nodes.iter().any(|n| n.run == run && n.role == "bridge") {
            print_hosts(&graph)?;
        }
    }
    Ok(())
}

/// The remote hosts, where the run serves them (`launch train --listen`):
/// the bridge publishes them once a second (history 1).
fn print_hosts(graph: &Graph) -> anyhow::Result<()> {
    let Some(r) = newest(&graph.hosts()?, "hosts", |r| r.version)? else {
        println!("  remote hosts: no figures yet");
        return Ok(());
    };
    if r.count == 0 {
        println!("  remote hosts: none yet");
    }
    for h in &r.hosts[..(r.count as usize).min(r.hosts.len())] {
        let state = if h.alive == 1 { "up" } else { "gone" };
        println!(
            "  host {} (number {}): {state}, {} actor(s), {} transitions ({:.0}/s) of {} sent, {} never arrived, {} dropped there, {} episodes, {} messages refused here, {} dropped here (its queue full), {} over its rate, weights v{}, heard {:.1} s ago",
            h.name(),
            h.host,
            h.actors,
            h.transitions,
            h.transitions_per_s,
            h.sent,
            h.lost,
            h.dropped,
            h.episodes,
            h.refused,
            h.queue_dropped,
            h.over_rate,
            h.weights_version,
            h.silent_s
        );
        print_rates("    ", &h.per_actor);
    }
    Ok(())
}

/// The actors that sent transitions, with their rates, indented.
fn print_rates(indent: &str, per_actor: &[f32]) {
    let rates: Vec<String> = per_actor
        .iter()
        .enumerate()
        .filter(|(_, r)| **r > 0.0)
        .map(|(i, r)| format!("actor{i} {r:.0}"))
        .collect();
    if !rates.is_empty() {
        println!("{indent}transitions/s per actor: {}", rates.join(", "));
    }
}
