//! td3-dwa learner: the replay memory and the TD3 and DQN training that
//! the learner process runs.
//!
//! Nothing is implemented here yet. The planned module map:
//!
//! - `replay`: prioritized replay on a sum tree, and uniform replay.
//! - `td3`: twin critics, delayed actor updates, target-policy smoothing.
//! - `dqn`: double DQN over the DWA's discrete velocity samples.
//! - `checkpoint`: networks, optimiser state and counters, written
//!   atomically and resumable.
//!
//! The binary that consumes transitions and publishes weights over
//! iceoryx2 comes with the process graph.
