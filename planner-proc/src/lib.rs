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
//! - [`tracker`]: pedestrians estimated from the scans alone (clusters of
//!   what the map does not explain, a constant-velocity Kalman filter).
//! - [`explore`]: exploration and n-step transitions, for actors that
//!   train.
//! - [`actor`]: a graph actor as one handler per message (the
//!   `planner-proc` binary's logic, without its IPC).
//! - [`record`]: episode recordings as MCAP, for Foxglove and `launch view`.
//!
//! ```
//! use common::config::ScenarioConfig;
//! use common::kinematics::{Point2, Pose2};
//! use common::map::EpisodeMap;
//! use common::graph::Observation;
//! use common::planner_config::PlannerConfig;
//! use planner_proc::{dwa::Dwa, EpisodeStart, Planner};
//!
//! let cfg = ScenarioConfig::room_10x15();
//! // The static map as the simulator sends it: an empty room here.
//! let map = EpisodeMap {
//!     width: 10.0,
//!     height: 15.0,
//!     obstacles: vec![],
//!     start: Pose2::new(1.0, 1.0, 0.0),
//!     goal: Point2::new(8.0, 13.0),
//! };
//! let mut planner = Dwa::new(&cfg.robot, cfg.episode.dt, &PlannerConfig::default());
//! planner.reset(&EpisodeStart::new(&map, 0.1)).unwrap();
//! // An observation with nothing in sight.
//! let mut obs = Observation::empty();
//! obs.pose = map.start;
//! obs.goal = map.goal;
//! let cmd = planner.plan(&obs);
//! assert!(cmd.v > 0.0);
//! ```

use common::graph::Observation;
use common::grid::OccupancyGrid;
use common::kinematics::{Point2, Pose2, Twist};
use common::map::EpisodeMap;
use common::planner_config::PedestrianSource;

pub mod actor;
pub mod banded;
pub mod clairvoyant;
pub mod cli;
pub mod dwa;
pub mod explore;
pub mod field;
pub mod gap;
pub mod global;
pub mod hedge;
pub mod learned;
pub mod predict;
pub mod record;
pub mod search;
pub mod teb;
pub mod tracker;

/// What a planner is told when an episode starts: the static map as a map
/// server gives it (walls and obstacles, no pedestrians), and the task.
#[derive(Debug, Clone)]
pub struct EpisodeStart {
    pub map: OccupancyGrid,
    pub start: Pose2,
    pub goal: Point2,
    /// The world's future, for the clairvoyant bound only
    /// ([`Planner::wants_future`]); `None` for every deployable planner.
    pub world: Option<std::sync::Arc<common::future::WorldFuture>>,
}

impl EpisodeStart {
    /// The start of the episode `map` describes, its grid at `resolution`
    /// metres a cell.
    pub fn new(map: &EpisodeMap, resolution: f32) -> Self {
        Self {
            map: map.occupancy(resolution),
            start: map.start,
            goal: map.goal,
            world: None,
        }
    }
}

/// The scan's points that a planner takes as static, robot frame: all of
/// them with the simulator's pedestrians (`oracle`, the paper's DWA sees
/// people as obstacles in the scan), all but those within a radius and
/// 0.1 m of a listed pedestrian with `tracked` ones, which the planner
/// predicts instead.
pub fn static_points(
    obs: &Observation,
    source: PedestrianSource,
) -> impl Iterator<Item = Point2> + '_ {
    let peds = match source {
        PedestrianSource::Oracle => &[][..],
        PedestrianSource::Tracked => obs.pedestrians(),
    };
    obs.scan.points().filter(move |p| {
        let w = obs.pose.to_world(*p);
        peds.iter()
            .all(|q| q.position.distance(w) >= q.radius + 0.1)
    })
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
    /// The walkers' predicted futures the planner weighed (the search
    /// planners), world frame, a point per control period from now.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub predictions: Vec<Prediction>,
}

/// One predicted future of a walker.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Prediction {
    /// Its probability.
    pub weight: f32,
    pub points: Vec<Point2>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error(transparent)]
    Path(#[from] global::PathError),
    /// The clairvoyant bound was not given the world's future: it exists
    /// only for a crowd that does not see the robot, in one process.
    #[error(
        "the clairvoyant bound needs the crowd's future: a scenario whose pedestrians do not see \
         the robot (robot_visible = false), run in one process"
    )]
    NoFuture,
}

/// The planners [`by_name`] builds: the one list of their names (a new
/// planner is a variant here and an arm in [`by_name`]). Command lines
/// take them as clap values, which reject an unknown name with the list.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PlannerName {
    /// The Dynamic Window Approach (paper, Section II.A).
    Dwa,
    /// The Timed Elastic Band.
    Teb,
    /// The DWA with a double DQN's trajectory among its samples.
    DqnDwa,
    /// The DWA with the TD3 policy's trajectory among its samples (the
    /// paper's method).
    Td3Dwa,
    /// The TD3 policy's action, executed.
    Td3,
    /// The DQN's action, executed.
    Dqn,
    /// The bound's search against each walker's predicted futures
    /// ([`hedge`]).
    Search,
    /// The same search with the TD3 policy's trajectory among its
    /// candidates.
    Td3Search,
    /// A reactive gap follower.
    Gap,
    /// The clairvoyant reference: a bound on the unavoidable collisions,
    /// planned against the crowd's true future; not a planner to deploy
    /// ([`clairvoyant`]).
    Clairvoyant,
}

impl PlannerName {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Dwa => "dwa",
            Self::Teb => "teb",
            Self::DqnDwa => "dqn-dwa",
            Self::Td3Dwa => "td3-dwa",
            Self::Td3 => "td3",
            Self::Dqn => "dqn",
            Self::Search => "search",
            Self::Td3Search => "td3-search",
            Self::Gap => "gap",
            Self::Clairvoyant => "clairvoyant",
        }
    }

    /// The kind of trained policy the planner runs, if it runs one.
    pub fn policy_kind(self) -> Option<common::nets::PolicyKind> {
        use common::nets::PolicyKind;
        match self {
            Self::Td3Dwa | Self::Td3 | Self::Td3Search => Some(PolicyKind::Td3),
            Self::DqnDwa | Self::Dqn => Some(PolicyKind::Dqn),
            Self::Dwa | Self::Teb | Self::Gap | Self::Clairvoyant | Self::Search => None,
        }
    }
}

impl std::fmt::Display for PlannerName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MakeError {
    #[error("planner `{name}` needs a trained policy")]
    NoPolicy { name: PlannerName },
    #[error("planner `{name}`: its pedestrian predictor: {message}")]
    Predictor { name: PlannerName, message: String },
}

/// The predictor `cfg` names for planner `name`: the learned one from
/// `search.predictor_file`, or the shipped one.
fn predictor_for(
    name: PlannerName,
    cfg: &common::planner_config::SearchConfig,
) -> Result<Box<dyn predict::Predictor + Send>, MakeError> {
    let fail = |message: String| MakeError::Predictor { name, message };
    let file = match (&cfg.predictor_file, cfg.predictor) {
        (Some(path), common::planner_config::PredictorName::Learned) => Some(
            std::fs::read(path).map_err(|e| fail(format!("reading {}: {e}", path.display())))?,
        ),
        _ => None,
    };
    let bytes = file.as_deref().unwrap_or(predict::shipped_predictor());
    predict::by_name(cfg.predictor, Some(bytes)).map_err(|e| match &cfg.predictor_file {
        Some(path) => fail(format!("{}: {e}", path.display())),
        None => fail(e.to_string()),
    })
}

/// Planner `name` for `robot` at control period `dt`; the learned ones run
/// `policy`.
pub fn by_name(
    name: PlannerName,
    robot: &common::config::RobotConfig,
    dt: f32,
    cfg: &common::planner_config::PlannerConfig,
    policy: Option<learned::Policy>,
) -> Result<Box<dyn Planner>, MakeError> {
    let need = |p: Option<learned::Policy>| p.ok_or(MakeError::NoPolicy { name });
    // The DWA family's check with a predictor other than constant velocity.
    let predicting = |d: dwa::Dwa| -> Result<dwa::Dwa, MakeError> {
        Ok(match cfg.dwa.predictor {
            common::planner_config::PredictorName::Cv => d,
            other => d.predicting(predictor_for(
                name,
                &common::planner_config::SearchConfig {
                    predictor: other,
                    ..cfg.search.clone()
                },
            )?),
        })
    };
    let planner: Box<dyn Planner> = match name {
        PlannerName::Dwa => Box::new(predicting(dwa::Dwa::new(robot, dt, cfg))?),
        PlannerName::Teb => Box::new(teb::Teb::new(robot, dt, cfg)),
        PlannerName::Gap => Box::new(gap::GapFollower::new(robot)),
        // A bound, not a planner: it reads no observation of the crowd,
        // so no tracker goes in front of it.
        PlannerName::Clairvoyant => return Ok(Box::new(clairvoyant::Clairvoyant::new(robot, dt))),
        PlannerName::Td3Dwa | PlannerName::DqnDwa => Box::new(predicting(dwa::Dwa::with_policy(
            robot,
            dt,
            cfg,
            need(policy)?,
        ))?),
        PlannerName::Td3 | PlannerName::Dqn => {
            Box::new(learned::PolicyPlanner::new(robot, dt, cfg, need(policy)?))
        }
        PlannerName::Search => Box::new(hedge::Hedge::new(
            robot,
            dt,
            cfg,
            predictor_for(name, &cfg.search)?,
            None,
        )),
        PlannerName::Td3Search => Box::new(hedge::Hedge::new(
            robot,
            dt,
            cfg,
            predictor_for(name, &cfg.search)?,
            Some(need(policy)?),
        )),
    };
    Ok(match cfg.pedestrians {
        PedestrianSource::Oracle => planner,
        PedestrianSource::Tracked => {
            Box::new(tracker::Tracked::new(planner, cfg.tracker.clone(), dt))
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

    /// Whether the planner is handed the world's future at each episode's
    /// start ([`EpisodeStart::world`]): the clairvoyant bound only.
    fn wants_future(&self) -> bool {
        false
    }
}

/// Hand-built observations for the planners' tests.
#[cfg(test)]
pub(crate) mod testing {
    use common::graph::{Observation, Scan};
    use common::kinematics::{Point2, Pose2, Twist};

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

#[cfg(test)]
mod tests {
    use super::PlannerName;
    use clap::ValueEnum;

    #[test]
    fn planner_names_are_the_command_lines_names() {
        // Child processes are started with `as_str`; clap parses them.
        for p in PlannerName::value_variants() {
            let v = p.to_possible_value().unwrap();
            assert_eq!(v.get_name(), p.as_str());
            // And the benchmark's JSON (a baseline's name) spells the same.
            assert_eq!(serde_json::to_string(p).unwrap(), format!("\"{p}\""));
        }
        for m in common::graph::SlotMode::value_variants() {
            assert_eq!(
                serde_json::to_string(m).unwrap(),
                format!("\"{}\"", m.as_str())
            );
            assert_eq!(m.to_possible_value().unwrap().get_name(), m.as_str());
        }
        // A recording's mode is read back only as one of them.
        let odd: Result<common::graph::SlotMode, _> = serde_json::from_str("\"bogus\"");
        assert!(odd.is_err());
    }
}
