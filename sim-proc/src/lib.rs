//! The td3-dwa simulator: a closed room with static obstacles and walking
//! pedestrians, a differential-drive robot with a 2D LiDAR, and episodes
//! with outcomes, rewards and metrics. Pure computation: no IPC, no I/O
//! (but [`render`], which only builds images in memory).
//!
//! - [`world`]: the room and its parry2d obstacles in a BVH; ray casts and
//!   distance queries.
//! - [`scenario`]: layouts, starts, goals and pedestrians drawn from a seed,
//!   with a path check on an inflated occupancy grid.
//! - [`crowd`]: pedestrians with bodies (the power law over the social
//!   force of 2000, that force alone, the point agents of 1995) or at
//!   constant velocity.
//! - [`robot`]: the unicycle with its limits.
//! - [`lidar`]: the scan.
//! - [`reward`]: the reward, term by term.
//! - [`env`]: episodes, observations, metrics, the step profile.
//! - [`slot`]: a slot of the process graph: an episode stream that steps
//!   on fresh commands and sends each episode's map.
//! - [`book`]: where each slot stands, so that a restarted simulator goes
//!   on from there.
//! - [`table`]: the simulator process's slot table: which numbers are
//!   served, on which episodes and seeds, granted, freed and restarted
//!   by which rules.
//! - [`cli`]: `sim-proc`'s settings, parsed and written by one type.
//! - [`bench`]: the env-steps-per-second benchmark behind `launch sim-bench`.
//! - [`render`]: a scenario and an episode drawn to SVG or PNG.
//!
//! ```
//! use common::config::ScenarioConfig;
//! use common::kinematics::Twist;
//! use sim_proc::env::Env;
//!
//! let mut env = Env::eval(ScenarioConfig::room_10x15(), 42).unwrap();
//! let obs = env.observation();
//! assert_eq!(obs.scan.len, 360);
//! let out = env.step(Twist::new(0.2, 0.0)).unwrap();
//! assert_eq!(env.step_count(), 1);
//! # let _ = out;
//! ```

pub mod bench;
pub mod book;
pub mod cli;
pub mod crowd;
pub mod env;
pub mod lidar;
pub mod render;
pub mod reward;
pub mod robot;
pub mod scenario;
pub mod slot;
pub mod table;
pub mod world;
