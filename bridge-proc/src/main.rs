//! `bridge-proc`: the graph between hosts over zenoh (see the library).
//! `serve` runs beside the learner (`launch train --listen`), `join` on
//! a host that adds actors (`launch join`). Stops on SIGINT or SIGTERM.

use bridge_proc::cli::BridgeArgs;
use clap::Parser;

fn main() {
    let outcome = match BridgeArgs::parse() {
        BridgeArgs::Serve(s) => bridge_proc::serve::run(s),
        BridgeArgs::Join(j) => bridge_proc::join::run(j),
    };
    if let Err(e) = outcome {
        eprintln!("bridge-proc: error: {e:#}");
        std::process::exit(1);
    }
}
