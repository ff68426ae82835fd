//! The step loop's messages between the simulator and its actors:
//! `#[repr(C)]`, plain data, fixed capacity with a length field, so
//! iceoryx2 can hand them over without copying.
//!
//! Modules are named by who talks to whom, as in the process graph of
//! docs/graph.md: `sim_to_planner` carries observations, `planner_to_sim` commands.

use iceoryx2::prelude::ZeroCopySend;

pub use planner_to_sim::Command;
pub use sim_to_planner::{MapHeader, Observation, Outcome, PedestrianObs, Scan, WireObstacle};

/// The version of every message between the graph's processes and hosts
/// (these and the rest of `crate::graph::wire`): bumped whenever a layout changes; a
/// receiver drops messages of any other version.
pub const GRAPH_VERSION: u32 = 10;

/// Capacity of a scan: the most beams a LiDAR may have.
pub const MAX_BEAMS: usize = 1024;

/// Capacity of the pedestrian list in an observation.
pub const MAX_PEDESTRIANS: usize = 32;

/// The most vertices a polygon obstacle may have on the wire.
pub const MAX_POLYGON_VERTICES: usize = 8;

pub mod sim_to_planner {
    use super::*;
    use crate::kinematics::{Point2, Pose2, Twist};

    /// How an episode stands after a step.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
    #[serde(rename_all = "kebab-case")]
    #[repr(u32)]
    pub enum Outcome {
        Running = 0,
        Goal = 1,
        Collision = 2,
        Timeout = 3,
    }

    impl Outcome {
        pub fn code(self) -> u32 {
            self as u32
        }

        pub fn from_code(code: u32) -> Option<Self> {
            Some(match code {
                0 => Self::Running,
                1 => Self::Goal,
                2 => Self::Collision,
                3 => Self::Timeout,
                _ => return None,
            })
        }

        pub fn is_terminal(self) -> bool {
            self != Self::Running
        }

        pub fn as_str(self) -> &'static str {
            match self {
                Self::Running => "running",
                Self::Goal => "goal",
                Self::Collision => "collision",
                Self::Timeout => "timeout",
            }
        }
    }

    /// A LiDAR scan in the robot frame: beam `i` points at
    /// `angle_min + i * angle_increment` from the heading.
    #[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
    #[repr(C)]
    pub struct Scan {
        pub angle_min: f32,
        pub angle_increment: f32,
        pub range_max: f32,
        /// Number of valid entries in `ranges`.
        pub len: u32,
        pub ranges: [f32; MAX_BEAMS],
    }

    /// A pedestrian the robot sees: in sensor range and not hidden behind
    /// a static obstacle. World frame.
    #[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
    #[repr(C)]
    pub struct PedestrianObs {
        pub position: Point2,
        pub velocity: Point2,
        pub radius: f32,
    }

    /// What the simulator tells the planner after every step (and after a
    /// reset, with `step == 0`).
    #[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
    #[repr(C)]
    pub struct Observation {
        pub version: u32,
        /// [`Outcome`] as its code; read it with [`Observation::outcome`].
        pub outcome: u32,
        pub episode: u64,
        pub step: u32,
        /// Reward for the step that led here (0 after a reset).
        pub reward: f32,
        /// The evaluation seed of the episode when `eval` is 1 (the
        /// episode's map comes on its own service, see [`MapHeader`]).
        pub eval_seed: u64,
        /// 1 for an evaluation episode, 0 for a training one.
        pub eval: u32,
        pub pose: Pose2,
        pub velocity: Twist,
        pub goal: Point2,
        pub scan: Scan,
        /// Number of valid entries in `pedestrians`.
        pub pedestrian_count: u32,
        pub pedestrians: [PedestrianObs; MAX_PEDESTRIANS],
    }

    /// An episode's static map, sent once per episode before its first
    /// observation, as this header and one [`WireObstacle`] per obstacle
    /// (`crate::map::EpisodeMap` writes and reads them).
    #[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
    #[repr(C)]
    pub struct MapHeader {
        pub version: u32,
        /// 1 for an evaluation episode, 0 for a training one.
        pub eval: u32,
        /// The episode and evaluation seed, as in [`Observation`].
        pub episode: u64,
        pub eval_seed: u64,
        pub width: f32,
        pub height: f32,
        pub start: Pose2,
        pub goal: Point2,
        pub obstacle_count: u32,
    }

    impl MapHeader {
        /// Whether this is the map of the episode `obs` belongs to.
        pub fn is_for(&self, obs: &Observation) -> bool {
            (self.episode, self.eval, self.eval_seed) == (obs.episode, obs.eval, obs.eval_seed)
        }
    }

    /// One obstacle of a [`MapHeader`]'s map: a box (`half_extents`), a
    /// circle (`radius`) or a convex polygon (`vertex_count` vertices,
    /// counter-clockwise, in its own frame), placed at `pose`.
    #[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
    #[repr(C)]
    pub struct WireObstacle {
        pub kind: u32,
        pub vertex_count: u32,
        pub pose: Pose2,
        pub half_extents: Point2,
        pub radius: f32,
        pub vertices: [Point2; MAX_POLYGON_VERTICES],
    }

    impl WireObstacle {
        pub const BOX: u32 = 0;
        pub const CIRCLE: u32 = 1;
        pub const POLYGON: u32 = 2;
    }

    impl Scan {
        pub const fn empty() -> Self {
            Self {
                angle_min: 0.0,
                angle_increment: 0.0,
                range_max: 0.0,
                len: 0,
                ranges: [0.0; MAX_BEAMS],
            }
        }

        /// The valid ranges.
        pub fn ranges(&self) -> &[f32] {
            &self.ranges[..(self.len as usize).min(MAX_BEAMS)]
        }

        pub fn angle(&self, i: usize) -> f32 {
            self.angle_min + i as f32 * self.angle_increment
        }

        /// Beam end points in the robot frame, skipping beams that hit
        /// nothing (range at or beyond `range_max`).
        pub fn points(&self) -> impl Iterator<Item = Point2> + '_ {
            self.ranges()
                .iter()
                .enumerate()
                .filter(|(_, r)| **r < self.range_max)
                .map(|(i, r)| {
                    let (s, c) = self.angle(i).sin_cos();
                    Point2::new(r * c, r * s)
                })
        }
    }

    impl Observation {
        pub const fn empty() -> Self {
            Self {
                version: GRAPH_VERSION,
                outcome: 0,
                episode: 0,
                step: 0,
                reward: 0.0,
                eval_seed: 0,
                eval: 0,
                pose: Pose2::new(0.0, 0.0, 0.0),
                velocity: Twist::new(0.0, 0.0),
                goal: Point2::new(0.0, 0.0),
                scan: Scan::empty(),
                pedestrian_count: 0,
                pedestrians: [PedestrianObs {
                    position: Point2::new(0.0, 0.0),
                    velocity: Point2::new(0.0, 0.0),
                    radius: 0.0,
                }; MAX_PEDESTRIANS],
            }
        }

        /// The outcome, or `None` for a code no version of the protocol has.
        pub fn outcome(&self) -> Option<Outcome> {
            Outcome::from_code(self.outcome)
        }

        /// The visible pedestrians.
        pub fn pedestrians(&self) -> &[PedestrianObs] {
            &self.pedestrians[..(self.pedestrian_count as usize).min(MAX_PEDESTRIANS)]
        }
    }

    impl Default for Observation {
        fn default() -> Self {
            Self::empty()
        }
    }
}

pub mod planner_to_sim {
    use super::*;
    use crate::kinematics::Twist;

    /// The velocity the planner wants for the next step. `episode` and
    /// `step` echo the observation it answers, so a stale command can be
    /// told from a fresh one.
    #[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
    #[repr(C)]
    pub struct Command {
        pub version: u32,
        pub step: u32,
        pub episode: u64,
        pub twist: Twist,
    }

    impl Command {
        pub fn new(twist: Twist) -> Self {
            Self {
                version: GRAPH_VERSION,
                step: 0,
                episode: 0,
                twist,
            }
        }

        /// A command answering `obs`.
        pub fn reply(obs: &super::Observation, twist: Twist) -> Self {
            Self {
                version: GRAPH_VERSION,
                step: obs.step,
                episode: obs.episode,
                twist,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::Twist;
    use iceoryx2::prelude::*;

    #[test]
    fn scan_points_skip_misses() {
        let mut s = Scan::empty();
        s.angle_min = 0.0;
        s.angle_increment = std::f32::consts::FRAC_PI_2;
        s.range_max = 10.0;
        s.len = 3;
        s.ranges[..3].copy_from_slice(&[2.0, 10.0, 3.0]);
        let pts: Vec<_> = s.points().collect();
        assert_eq!(pts.len(), 2);
        assert!((pts[0].x - 2.0).abs() < 1e-6 && pts[0].y.abs() < 1e-6);
        assert!((pts[1].x + 3.0).abs() < 1e-5 && pts[1].y.abs() < 1e-5);
    }

    #[test]
    fn outcome_codes_round_trip() {
        for o in [
            Outcome::Running,
            Outcome::Goal,
            Outcome::Collision,
            Outcome::Timeout,
        ] {
            assert_eq!(Outcome::from_code(o.code()), Some(o));
        }
        assert_eq!(Outcome::from_code(9), None);
    }

    /// The messages really travel through iceoryx2 by zero-copy publish-
    /// subscribe (process-local service, so the test needs no shared memory).
    #[test]
    fn observation_and_command_cross_iceoryx2() {
        let node = NodeBuilder::new().create::<local::Service>().unwrap();
        let obs_service = node
            .service_builder(&"td3dwa-test/obs".try_into().unwrap())
            .publish_subscribe::<Observation>()
            .open_or_create()
            .unwrap();
        let publisher = obs_service.publisher_builder().create().unwrap();
        let subscriber = obs_service.subscriber_builder().create().unwrap();

        let mut obs = Observation::empty();
        obs.episode = 7;
        obs.step = 42;
        obs.scan.len = 360;
        obs.scan.ranges[359] = 4.5;
        obs.pedestrian_count = 1;
        obs.pedestrians[0].radius = 0.25;
        publisher.send_copy(obs).unwrap();
        let got = subscriber.receive().unwrap().unwrap();
        assert_eq!(*got, obs);

        let cmd_service = node
            .service_builder(&"td3dwa-test/cmd".try_into().unwrap())
            .publish_subscribe::<Command>()
            .open_or_create()
            .unwrap();
        let publisher = cmd_service.publisher_builder().create().unwrap();
        let subscriber = cmd_service.subscriber_builder().create().unwrap();
        let cmd = Command::reply(&obs, Twist::new(0.5, -0.2));
        publisher.send_copy(cmd).unwrap();
        let got = subscriber.receive().unwrap().unwrap();
        assert_eq!(*got, cmd);
        assert_eq!((got.episode, got.step), (7, 42));
    }
}
