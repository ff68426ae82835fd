//! The td3-dwa command line, and what wires the simulator, the planners
//! and the learner together in one process.
//!
//! - [`cmd`]: one module per subcommand.
//! - [`eval`]: the evaluation harness: a planner drives the simulator for
//!   N episodes, with recordings on request.
//! - [`gym`]: the simulator stepped as a learning library steps it (the
//!   Python package's environments).
//! - [`live`]: `launch view --live`: the newest recording played to
//!   Foxglove over its WebSocket protocol.
//! - [`prediction`]: pedestrian predictors measured on tracked walkers
//!   (ADE, FDE, best of K, coverage), and the learned one's training
//!   data.
//! - [`progress`]: a live bar on a terminal, plain lines elsewhere.
//! - [`trainer`]: the one-process trainer: the simulator, an actor's
//!   exploration and the learner in one loop.

use clap::{Parser, Subcommand};

pub mod cmd;
pub mod eval;
pub mod gym;
pub mod live;
pub mod prediction;
pub mod progress;
pub mod trainer;

/// td3-dwa: collision-free robot navigation with DWA, TEB and learned planners.
#[derive(Debug, Parser)]
#[command(name = "launch", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    Attach(cmd::attach::Args),
    Bench(cmd::bench::Args),
    BenchScaling(cmd::bench_scaling::Args),
    CalibrateActors(cmd::calibrate_actors::Args),
    Export(cmd::export::Args),
    GraphBench(cmd::graph_bench::Args),
    HostsBench(cmd::hosts_bench::Args),
    IpcBench(cmd::ipc_bench::Args),
    Join(cmd::join::Args),
    LearnerBench(cmd::learner_bench::Args),
    PredictorBench(cmd::predictor_bench::Args),
    PredictorTrain(cmd::predictor_train::Args),
    Render(cmd::render::Args),
    SimBench(cmd::sim_bench::Args),
    Status(cmd::status::Args),
    Train(cmd::train::Args),
    View(cmd::view::Args),
}

pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Attach(a) => cmd::attach::run(a),
        Command::Bench(a) => cmd::bench::run(a),
        Command::BenchScaling(a) => cmd::bench_scaling::run(a),
        Command::CalibrateActors(a) => cmd::calibrate_actors::run(a),
        Command::Export(a) => cmd::export::run(a),
        Command::GraphBench(a) => cmd::graph_bench::run(a),
        Command::HostsBench(a) => cmd::hosts_bench::run(a),
        Command::IpcBench(a) => cmd::ipc_bench::run(a),
        Command::Join(a) => cmd::join::run(a),
        Command::LearnerBench(a) => cmd::learner_bench::run(a),
        Command::PredictorBench(a) => cmd::predictor_bench::run(a),
        Command::PredictorTrain(a) => cmd::predictor_train::run(a),
        Command::Render(a) => cmd::render::run(a),
        Command::SimBench(a) => cmd::sim_bench::run(a),
        Command::Status(a) => cmd::status::run(a),
        Command::Train(a) => cmd::train::run(a),
        Command::View(a) => cmd::view::run(a),
    }
}
