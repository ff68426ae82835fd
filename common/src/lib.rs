//! What two or more td3-dwa processes agree on.
//!
//! - [`config`]: the scenario configuration (serde/TOML, documented
//!   defaults, presets `room-10x15`, `room-25x25` and their `-blind`
//!   variants).
//! - [`container`]: the byte layout of checkpoints and policy files.
//! - [`encoding`]: the observation as a learned policy sees it.
//! - [`future`]: the replayed future of a crowd blind to the robot (for
//!   the clairvoyant bound).
//! - [`graph`]: the process graph's iceoryx2 services, named per run, and
//!   what crosses them (its `wire` module, the step loop's messages among it).
//! - [`grid`]: an occupancy grid of the static map and a reachability search.
//! - [`kinematics`]: poses, velocities, the unicycle model of the paper's
//!   eq. (1) integrated exactly, and the dynamic window of eqs. (2)-(3).
//! - `nets` (feature `nets`): the policy networks (burn), their byte
//!   encoding and the policy file planners load.
//! - [`map`]: an episode's static map as the simulator sends it, its
//!   distances and the planners' occupancy grid of it.
//! - [`mixture`]: a training mixture, several scenarios with weights.
//! - [`planner_config`]: global path, DWA and TEB settings (TOML).
//! - [`stats`]: Wilson intervals and the exact McNemar test.
//!
//! ```
//! use common::config::ScenarioConfig;
//! use common::kinematics::{integrate_arc, Pose2, Twist};
//!
//! let cfg = ScenarioConfig::resolve("room-25x25").unwrap();
//! assert_eq!(cfg.room.width, 25.0);
//! let p = integrate_arc(Pose2::default(), Twist::new(1.0, 0.0), cfg.episode.dt);
//! assert!((p.x - 0.1).abs() < 1e-6);
//! ```

pub mod check;
pub mod config;
pub mod container;
pub mod encoding;
pub mod future;
pub mod graph;
pub mod grid;
pub mod kinematics;
pub mod map;
pub mod mixture;
#[cfg(feature = "nets")]
pub mod nets;
pub mod planner_config;
pub mod stats;
