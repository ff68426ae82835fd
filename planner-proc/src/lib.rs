//! td3-dwa local planners: an observation in, a (v, w) command out.
//!
//! - [`Planner`]: the interface every planner implements.
//! - [`gap`]: a reactive gap follower, the simple controller that drives
//!   episodes for rendering and smoke tests. DWA, TEB and the learned
//!   planners join it here.
//! - [`global`]: A* on the inflated static map and the carrot along it.
//!
//! ```
//! use common::config::ScenarioConfig;
//! use planner_proc::{gap::GapFollower, Planner};
//! use sim_proc::env::Env;
//!
//! let cfg = ScenarioConfig::room_10x15();
//! let mut env = Env::eval(cfg.clone(), 0).unwrap();
//! let mut planner = GapFollower::new(&cfg.robot);
//! let cmd = planner.plan(&env.observation());
//! env.step(cmd).unwrap();
//! ```

use common::kinematics::Twist;
use common::msg::Observation;

pub mod gap;
pub mod global;

/// A local planner.
pub trait Planner {
    /// A short name for tables and logs, e.g. `"gap"`.
    fn name(&self) -> &str;

    /// Forgets per-episode state; called before an episode starts.
    fn reset(&mut self) {}

    /// The command for the next step. Must be finite.
    fn plan(&mut self, obs: &Observation) -> Twist;
}
