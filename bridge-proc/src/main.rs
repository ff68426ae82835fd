//! `bridge-proc`: the graph between hosts over zenoh (see the library).
//! `serve` runs beside the learner (`launch train --listen`), `join` on
//! a host that adds actors (`launch join`). Stops on SIGINT or SIGTERM.

use clap::Parser;
use std::path::PathBuf;
use std::time::Duration;

#[derive(Debug, Parser)]
#[command(
    name = "bridge-proc",
    about = "The td3-dwa bridge between hosts over zenoh"
)]
enum Args {
    /// The learner's end: listen for joining hosts.
    Serve {
        #[arg(long)]
        run: String,
        /// A zenoh endpoint, e.g. tls/0.0.0.0:7447.
        #[arg(long)]
        listen: String,
        /// The run's folder (credentials and settings).
        #[arg(long)]
        dir: PathBuf,
        /// The hosts admitted (comma-separated names).
        #[arg(long, value_delimiter = ',', required = true)]
        hosts: Vec<String>,
        /// Take plain TCP to an address that is not loopback.
        #[arg(long)]
        insecure: bool,
        /// Another name or address for the learner's certificate.
        #[arg(long)]
        tls_name: Vec<String>,
        /// What each host may send, MiB/s (a burst of one second's
        /// worth); the rest is dropped on arrival and counted.
        #[arg(long, default_value_t = bridge_proc::inbox::Rate::DEFAULT_MIB_PER_S, value_parser = bridge_proc::inbox::Rate::parse_mib)]
        host_rate: f64,
    },
    /// A joining host's end.
    Join {
        /// The learner's run.
        #[arg(long)]
        run: String,
        /// This host's graph.
        #[arg(long)]
        local: String,
        /// This host's name in the learner's graph.
        #[arg(long)]
        host: String,
        /// The learner's endpoint, e.g. tcp/10.0.0.5:7447.
        #[arg(long)]
        connect: String,
        /// This host's credentials file (runs/RUN/join/HOST.toml on the
        /// learner's host).
        #[arg(long)]
        credentials: PathBuf,
        /// Take plain TCP to an address that is not loopback.
        #[arg(long)]
        insecure: bool,
        /// Where the run's settings are written.
        #[arg(long)]
        dir: PathBuf,
        #[arg(long, default_value_t = 1)]
        actors: u32,
        /// Seconds to keep trying to reach the learner at the start.
        #[arg(long, default_value_t = 60)]
        patience: u64,
    },
}

fn main() {
    let outcome = match Args::parse() {
        Args::Serve {
            run,
            listen,
            dir,
            hosts,
            insecure,
            tls_name,
            host_rate,
        } => bridge_proc::serve::run(bridge_proc::serve::Serve {
            run,
            listen,
            dir,
            hosts,
            insecure,
            tls_names: tls_name,
            rate: bridge_proc::inbox::Rate::mib_per_s(host_rate),
        }),
        Args::Join {
            run,
            local,
            host,
            connect,
            credentials,
            insecure,
            dir,
            actors,
            patience,
        } => bridge_proc::join::run(bridge_proc::join::Join {
            run,
            local,
            host,
            connect,
            credentials,
            insecure,
            dir,
            actors,
            patience: Duration::from_secs(patience),
        }),
    };
    if let Err(e) = outcome {
        eprintln!("bridge-proc: error: {e:#}");
        std::process::exit(1);
    }
}
