//! td3-dwa learner: the replay memory and the TD3 and DQN training that
//! the learner process runs.
//!
//! - [`replay`]: prioritized replay on a sum tree (alpha, annealed beta,
//!   new items at the largest priority), and uniform replay.
//!
//! - [`td3`]: TD3's update (twin critics, delayed actor updates,
//!   target-policy smoothing, Polyak targets) and its checkpoint as bytes.
//!
//! - [`dqn`]: double DQN over the DWA's velocity samples in the window.
//!
//! - [`handwritten`]: TD3's and the DQN's updates written out by hand
//!   over `gemm`, held to [`td3`] and [`dqn`] by tests: what trains.
//!
//! - [`train`]: the training settings, the agent (TD3 or DQN), its
//!   checkpoint as bytes, and one update on a prioritized batch. The
//!   one-process trainer that runs it over the simulator lives in
//!   `launch::trainer`.
//!
//! - [`checkpoint`]: when to checkpoint, by count and by time.
//!
//! - [`node`]: the learner process's state and phases (ingest, learn,
//!   publish, report) without IPC or files, driven by the binary and by
//!   tests with hand-made batches.
//!
//! - [`predictor`]: the learned pedestrian predictor's training (a few
//!   futures per walker, winner takes all).
//!
//! - [`flops`]: what an update costs in FLOPs, and a single-core matrix
//!   product probe to hold it against.
//!
//! The binary, `learner-proc`, takes transitions from the graph's actors
//! over iceoryx2 into the replay, trains, and publishes weights.
//!
//! ```
//! use learner_proc::replay::PrioritizedReplay;
//! use rand::SeedableRng;
//!
//! let mut memory = PrioritizedReplay::new(1000, 0.6);
//! memory.push("transition", None);
//! let batch = memory.sample(4, 0.4, &mut rand::rngs::StdRng::seed_from_u64(0));
//! assert_eq!(batch.indices, vec![0; 4]);
//! ```

pub mod checkpoint;
pub mod cli;
pub mod dqn;
pub mod flops;
pub mod handwritten;
pub mod node;
pub mod predictor;
pub mod replay;
pub mod td3;
pub mod train;
