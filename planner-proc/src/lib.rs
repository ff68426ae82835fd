//! td3-dwa local planners: an observation in, a (v, w) command out, and on
//! request what the planner considered.
//!
//! - [`Planner`]: the interface every planner implements; [`EpisodeStart`]
//!   is what it learns once per episode (the static map, start and goal).
//! - [`global`]: A* on the inflated static map and the carrot along it.
//! - [`field`]: the per-cycle distance field over the scan's points.
//! - [`dwa`]: the Dynamic Window Approach (paper, Section II.A).
//! - [`teb`]: the Timed Elastic Band, optimised by Levenberg-Marquardt.
//! - [`learned`]: trained policies: their trajectory for TD3-DWA and
//!   DQN-DWA (scored by [`dwa::Dwa::with_policy`]), and pure TD3.
//! - [`gap`]: a reactive gap follower, the simple controller for renders.
//! - [`eval`]: the evaluation harness: N episodes in one process.
//! - [`actor`]: exploration and n-step transitions, for actors that train.
//! - [`record`]: episode recordings as MCAP, for Foxglove and `launch view`.
//!
//! ```
//! use common::config::ScenarioConfig;
//! use common::planner_config::PlannerConfig;
//! use planner_proc::{dwa::Dwa, EpisodeStart, Planner};
//! use sim_proc::env::Env;
//!
//! let cfg = ScenarioConfig::room_10x15();
//! let mut env = Env::eval(cfg.clone(), 0).unwrap();
//! let mut planner = Dwa::new(&cfg.robot, cfg.episode.dt, &PlannerConfig::default());
//! let s = env.scenario();
//! planner.reset(&EpisodeStart { map: s.map_grid(0.1), start: s.start, goal: s.goal }).unwrap();
//! let cmd = planner.plan(&env.observation());
//! env.step(cmd).unwrap();
//! ```

use common::grid::OccupancyGrid;
use common::kinematics::{Point2, Pose2, Twist};
use common::msg::Observation;

pub mod actor;
pub mod dwa;
pub mod eval;
pub mod field;
pub mod gap;
pub mod global;
pub mod learned;
pub mod record;
pub mod teb;

/// What a planner is told when an episode starts: the static map as a map
/// server gives it (walls and obstacles, no pedestrians), and the task.
#[derive(Debug, Clone)]
pub struct EpisodeStart {
    pub map: OccupancyGrid,
    pub start: Pose2,
    pub goal: Point2,
}

/// Which process produced a candidate trajectory.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum CandidateKind {
    /// A constant (v, w) sample of the dynamic window.
    Sampled,
    /// A trajectory from a learned policy.
    Learned,
    /// An optimised band (TEB).
    Band,
}

/// One trajectory a planner weighed, world frame.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Candidate {
    pub kind: CandidateKind,
    /// The command it starts with.
    pub twist: Twist,
    pub poses: Vec<Pose2>,
    /// Total cost, lower is better; infinite when not admissible.
    pub cost: f32,
    pub admissible: bool,
}

/// What a planner considered in one cycle.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Deliberation {
    pub candidates: Vec<Candidate>,
    /// Index of the chosen candidate, if one was chosen (a fallback
    /// command chooses none).
    pub chosen: Option<usize>,
    /// The carrot the planner steered for.
    pub carrot: Option<Point2>,
    /// Seconds between the poses of a sampled candidate.
    pub step_s: f32,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error(transparent)]
    Path(#[from] global::PathError),
}

/// The planners [`by_name`] builds.
pub const PLANNERS: [&str; 7] = ["dwa", "teb", "dqn-dwa", "td3-dwa", "td3", "dqn", "gap"];

/// The kind of trained policy planner `name` runs, if it runs one.
pub fn policy_kind(name: &str) -> Option<common::nets::PolicyKind> {
    use common::nets::PolicyKind;
    match name {
        "td3-dwa" | "td3" => Some(PolicyKind::Td3),
        "dqn-dwa" | "dqn" => Some(PolicyKind::Dqn),
        _ => None,
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MakeError {
    #[error("unknown planner `{name}` (known: {known})", known = PLANNERS.join(", "))]
    Unknown { name: String },
    #[error("planner `{name}` needs a trained policy")]
    NoPolicy { name: String },
}

/// Planner `name` (one of [`PLANNERS`]) for `robot` at control period
/// `dt`; the learned ones run `policy`.
pub fn by_name(
    name: &str,
    robot: &common::config::RobotConfig,
    dt: f32,
    cfg: &common::planner_config::PlannerConfig,
    policy: Option<learned::Policy>,
) -> Result<Box<dyn Planner>, MakeError> {
    let need = |p: Option<learned::Policy>| {
        p.ok_or_else(|| MakeError::NoPolicy {
            name: name.to_string(),
        })
    };
    Ok(match name {
        "dwa" => Box::new(dwa::Dwa::new(robot, dt, cfg)),
        "teb" => Box::new(teb::Teb::new(robot, dt, cfg)),
        "gap" => Box::new(gap::GapFollower::new(robot)),
        "td3-dwa" | "dqn-dwa" => Box::new(dwa::Dwa::with_policy(robot, dt, cfg, need(policy)?)),
        "td3" | "dqn" => Box::new(learned::PolicyPlanner::new(robot, dt, cfg, need(policy)?)),
        other => {
            return Err(MakeError::Unknown {
                name: other.to_string(),
            });
        }
    })
}

/// A local planner.
pub trait Planner {
    /// A short name for tables and logs, e.g. `"dwa"`.
    fn name(&self) -> &str;

    /// Prepares for a new episode (a global path, cleared warm starts).
    fn reset(&mut self, episode: &EpisodeStart) -> Result<(), PlanError>;

    /// The command for the next step. Always finite.
    fn plan(&mut self, obs: &Observation) -> Twist;

    /// The same as [`Planner::plan`], also telling what was considered.
    /// Planners that weigh no candidates leave `deliberation` empty.
    fn plan_explained(&mut self, obs: &Observation, deliberation: &mut Deliberation) -> Twist {
        *deliberation = Deliberation::default();
        self.plan(obs)
    }

    /// The global path of the current episode, if the planner follows one.
    fn route(&self) -> Option<&global::Route> {
        None
    }

    /// For a planner that fuses a learned trajectory among others
    /// (TD3-DWA, DQN-DWA): whether its last cycle chose the learned one.
    /// `None` for the others.
    fn learned_chosen(&self) -> Option<bool> {
        None
    }
}

/// Hand-built observations for the planners' tests.
#[cfg(test)]
pub(crate) mod testing {
    use common::kinematics::{Point2, Pose2, Twist};
    use common::msg::{Observation, Scan};

    /// An observation at the origin heading +x, with the goal at `goal`
    /// and scan points from `wall` (robot frame = world frame here).
    pub fn obs(velocity: Twist, goal: Point2, wall: &dyn Fn(f32) -> f32) -> Observation {
        let mut o = Observation::empty();
        o.pose = Pose2::new(0.0, 0.0, 0.0);
        o.velocity = velocity;
        o.goal = goal;
        o.scan = Scan::empty();
        o.scan.len = 360;
        o.scan.angle_min = -std::f32::consts::PI;
        o.scan.angle_increment = std::f32::consts::TAU / 360.0;
        o.scan.range_max = 10.0;
        for i in 0..360 {
            o.scan.ranges[i] = wall(o.scan.angle(i)).min(10.0);
        }
        o
    }

    /// Range to the walls of a corridor |y| = half along x.
    pub fn corridor(half: f32) -> impl Fn(f32) -> f32 {
        move |a: f32| {
            if a.sin().abs() < 1e-6 {
                10.0
            } else {
                half / a.sin().abs()
            }
        }
    }
}
