//! Scenario configuration: everything the simulator needs to build a test
//! set, as serde/TOML with documented defaults.
//!
//! A scenario is a preset name (`room-10x15`, `room-25x25`) or a TOML file.
//! A file may start from a preset with `preset = "room-25x25"` and override
//! any field; fields it does not name keep the preset's (or, without a
//! preset, `room-10x15`'s) value. Unknown fields are errors.
//!
//! ```toml
//! preset = "room-10x15"
//! name = "crowded"
//! [pedestrians]
//! count = 20
//! robot_visible = false
//! [lidar]
//! noise_std = 0.02
//! ```

use crate::{check, field};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use crate::graph::{MAX_BEAMS, MAX_PEDESTRIANS};
use crate::kinematics::VelocityLimits;

/// The most static obstacles a scenario may ask for.
pub const MAX_OBSTACLES: usize = 1_000;

/// The most layouts a scenario may try before giving up.
pub const MAX_ATTEMPTS: u32 = 10_000;

/// Reads a TOML file into `T`; an error names the file and the field.
pub fn read_toml<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let parse_err = |field: String, message: String| ConfigError::Parse {
        path: path.to_path_buf(),
        field,
        message,
    };
    let de = toml::Deserializer::parse(&text)
        .map_err(|e| parse_err("(syntax)".into(), e.to_string()))?;
    serde_path_to_error::deserialize(de).map_err(|e| {
        parse_err(
            e.path().to_string(),
            e.into_inner().message().trim().to_string(),
        )
    })
}

/// The preset names.
pub const PRESETS: [&str; 6] = [
    "room-10x15",
    "room-25x25",
    "room-10x15-blind",
    "room-25x25-blind",
    "room-10x15-actors",
    "room-25x25-actors",
];

/// What `launch bench` runs without `--scenario`: the paper's Tables I and
/// II on Gazebo-like actors (pedestrians that do not react to the robot),
/// then the visible room 10 x 15 for success and time.
pub const BENCH_PRESETS: [&str; 3] = ["room-10x15-actors", "room-25x25-actors", "room-10x15"];

/// The actors presets' pedestrians in the 10 x 15 m room: how many, and
/// their desired speeds, m/s (calibrated with `launch calibrate-actors`;
/// see docs/benchmark.md, "Gazebo-like actors").
pub const ACTORS: (usize, f32, f32) = (6, 0.8, 1.2);

/// The same in the 25 x 25 m room: about the same density.
pub const ACTORS_25X25: (usize, f32, f32) = (20, 0.8, 1.2);

/// The rooms of the paper's Tables I and II, in the order the benchmark
/// runs them by default.
pub const PAPER_PRESETS: [&str; 2] = ["room-10x15", "room-25x25"];

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("unknown scenario preset `{0}` (known: {known})", known = PRESETS.join(", "))]
    UnknownPreset(String),
    #[error("cannot read {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: field `{field}`: {message}")]
    Parse {
        path: PathBuf,
        field: String,
        message: String,
    },
    #[error("{origin}: field `{field}` = {value}: {reason}")]
    Invalid {
        /// The file, or the scenario when it came from no file.
        origin: String,
        field: &'static str,
        value: String,
        reason: String,
    },
}

impl ConfigError {
    /// A field of `origin` (a file, a scenario) out of its range.
    pub fn invalid(origin: &str, bad: check::Bad) -> Self {
        Self::Invalid {
            origin: origin.to_string(),
            field: bad.field,
            value: bad.value,
            reason: bad.reason,
        }
    }
}

/// What [`is_file_safe_name`] allows, in words.
pub const NAME_RULE: &str = "a scenario's name goes into file names: 1 to 64 of A-Z, a-z, 0-9, '.', '_' and '-', not dots alone";

/// Whether `name` may name a scenario: it becomes part of file and folder
/// names (`bench --record`, Python's `td3dwa.bench`), so a name that is a
/// path (`../x`), empty, only dots or long is refused.
pub fn is_file_safe_name(name: &str) -> bool {
    (1..=64).contains(&name.len())
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"._-".contains(&b))
        && !name.bytes().all(|b| b == b'.')
}

/// A whole scenario: the room, what is in it, the robot and its sensor, the
/// episode rules, the reward and the seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScenarioConfig {
    /// Start from this preset and override it (only meaningful in a file).
    /// Example: `preset = "room-25x25"`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub preset: Option<String>,
    /// The name shown in tables and file names. Example: `name = "crowded"`.
    pub name: String,
    pub room: RoomConfig,
    pub obstacles: ObstacleConfig,
    pub pedestrians: PedestrianConfig,
    pub robot: RobotConfig,
    pub lidar: LidarConfig,
    pub episode: EpisodeConfig,
    pub reward: RewardConfig,
    pub seeds: SeedConfig,
}

impl ScenarioConfig {
    /// The largest |reward| one step of this scenario can give (see
    /// `sim_proc::reward`): the progress term is at most the distance the
    /// robot drives in a step (`v_max * dt`), each penalty ramp at most its
    /// scale, and an episode ends with the goal or a collision, not both.
    pub fn reward_bound(&self) -> f32 {
        let r = &self.reward;
        r.progress.abs() * self.robot.v_max * self.episode.dt
            + r.time.abs()
            + r.proximity.abs()
            + r.discomfort.abs()
            + r.ttc.abs()
            + r.goal.abs().max(r.collision.abs())
    }
}

/// The closed rectangular room; the world spans [0, width] x [0, height].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RoomConfig {
    /// Extent along x, metres. Default 10.
    pub width: f32,
    /// Extent along y, metres. Default 15.
    pub height: f32,
}

/// Static obstacles, placed at random from the scenario seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObstacleConfig {
    /// How many. Default 20.
    pub count: usize,
    /// Smallest size, metres: a box side, a circle's diameter, a polygon's
    /// circumscribed diameter. Default 0.3.
    pub size_min: f32,
    /// Largest size, metres. Default 1.5.
    pub size_max: f32,
    /// Relative weight of boxes (at any rotation). Default 1.
    pub weight_box: f32,
    /// Relative weight of circles. Default 1.
    pub weight_circle: f32,
    /// Relative weight of convex polygons (5 to 8 vertices). Default 1.
    pub weight_polygon: f32,
}

/// How pedestrians move.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PedestrianModel {
    /// Karamouzas, Skinner & Guy (2014): an anticipatory force from the
    /// time to collision of discs, with the bodies' contact forces of
    /// Helbing, Farkas & Vicsek (2000). The default.
    PowerLaw,
    /// Helbing, Farkas & Vicsek (2000): the social force on surface gaps,
    /// with body and sliding-friction forces on contact.
    #[serde(rename = "social-force-2000")]
    SocialForce2000,
    /// Helbing & Molnar (1995): the elliptic social force of point agents
    /// (the radii enter only the collision check). The crowd of the
    /// earlier tables.
    #[serde(rename = "social-force-1995")]
    SocialForce1995,
    /// Straight lines at constant velocity, bouncing off the walls and
    /// passing through obstacles: for simple tests.
    ConstantVelocity,
}

impl PedestrianModel {
    /// Every model, by its configuration name.
    pub const ALL: [PedestrianModel; 4] = [
        PedestrianModel::PowerLaw,
        PedestrianModel::SocialForce2000,
        PedestrianModel::SocialForce1995,
        PedestrianModel::ConstantVelocity,
    ];

    /// The name in a scenario file.
    pub fn as_str(&self) -> &'static str {
        match self {
            PedestrianModel::PowerLaw => "power-law",
            PedestrianModel::SocialForce2000 => "social-force-2000",
            PedestrianModel::SocialForce1995 => "social-force-1995",
            PedestrianModel::ConstantVelocity => "constant-velocity",
        }
    }

    /// The model of a configuration name; the error lists the known ones.
    pub fn parse(name: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|m| m.as_str() == name)
            .ok_or_else(|| {
                let known: Vec<&str> = Self::ALL.iter().map(|m| m.as_str()).collect();
                format!(
                    "unknown pedestrian model `{name}` (known: {})",
                    known.join(", ")
                )
            })
    }

    /// Whether pedestrians have bodies that touch (radii in the forces,
    /// contact forces, moved in sub-steps).
    pub fn has_bodies(&self) -> bool {
        matches!(
            self,
            PedestrianModel::PowerLaw | PedestrianModel::SocialForce2000
        )
    }
}

/// Pedestrians: moving discs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PedestrianConfig {
    /// How many. Default 10.
    pub count: usize,
    /// `"power-law"` (default), `"social-force-2000"`,
    /// `"social-force-1995"` or `"constant-velocity"`.
    pub model: PedestrianModel,
    /// Body radius, metres. Default 0.25.
    pub radius: f32,
    /// Desired walking speeds are drawn uniformly from
    /// [speed_min, speed_max], m/s. Default 1.0.
    pub speed_min: f32,
    /// Default 1.3.
    pub speed_max: f32,
    /// A pedestrian's speed is capped at this times its desired speed.
    /// Default 1.3.
    pub max_speed_factor: f32,
    /// Whether pedestrians see the robot: a body of its own radius and
    /// velocity in their forces. `false` is CrowdNav's invisible robot
    /// (they walk into it); during the warm-up they always see it, so no
    /// episode starts in contact. Default true.
    #[serde(alias = "yield_to_robot")]
    pub robot_visible: bool,
    /// A waypoint counts as reached within this distance, metres; the next
    /// one is drawn at random from the free space. Default 0.5.
    pub waypoint_tolerance: f32,
    /// A pedestrian that has not reached its waypoint in this many seconds
    /// picks another (it may be stuck behind an obstacle). Default 20.
    pub waypoint_timeout_s: f32,
    /// Pedestrians start at least this far from the robot's start (centre
    /// to surface), metres. Default 3.
    pub start_clearance: f32,
    /// Seconds the crowd walks, the robot standing at its start, before
    /// the episode's first step, so that it is mid-stride. Default 5.
    pub warmup_s: f32,
    /// The models with bodies move in sub-steps of at most this many
    /// seconds: the contact forces are stiff (k / mass = 1500 /s^2 is
    /// stable below about 0.05 s). Default 0.025, near the 0.02 s of
    /// Karamouzas, Skinner & Guy's (2014) simulations.
    pub substep_s: f32,
    /// Random perturbation of the models with bodies: a uniform
    /// acceleration in [-noise, noise] m/s^2 per axis, drawn each sub-step
    /// (Karamouzas, Skinner & Guy 2014 use 1). It breaks the symmetric
    /// stand-offs of two agents walking exactly at each other. Default 1.
    pub noise: f32,
    /// Helbing & Molnar (1995) parameters (`social-force-1995`).
    pub social: SocialForceConfig,
    /// Bodies and walls (`social-force-2000`; the contact, wall and
    /// obstacle forces of `power-law`).
    pub body: BodyForceConfig,
    /// The anticipatory force of `power-law`.
    pub power_law: PowerLawConfig,
}

/// Helbing, Farkas & Vicsek (2000), "Simulating dynamical features of
/// escape panic", Nature 407, 487-490: for agents i, j with radii summing
/// to r_ij, centres d_ij apart, unit normal n_ij from j to i and tangent
/// t_ij, and g(x) = max(x, 0):
///
/// ```text
/// f_ij = (A exp((r_ij - d_ij) / B) + k g(r_ij - d_ij)) n_ij + kappa g(r_ij - d_ij) (v_j - v_i).t_ij t_ij
/// f_iW = (A exp((r_i - d_iW) / B) + k g(r_i - d_iW)) n_iW - kappa g(r_i - d_iW) (v_i.t_iW) t_iW
/// ```
///
/// Defaults are the paper's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BodyForceConfig {
    /// Mass, kg. Default 80.
    pub mass: f32,
    /// Relaxation time towards the desired velocity, s. Default 0.5.
    pub relaxation_time: f32,
    /// Repulsion strength A, N. Default 2000.
    pub a: f32,
    /// Repulsion range B, m. Default 0.08.
    pub b: f32,
    /// Body force k, kg/s^2. Default 1.2e5.
    pub k: f32,
    /// Sliding friction kappa, kg/(m s). Default 2.4e5.
    pub kappa: f32,
    /// Agents and obstacles whose surface is farther than this are
    /// ignored by the repulsion, m (A exp(-1/B) is negligible). Default 1.
    pub cutoff: f32,
}

/// Karamouzas, Skinner & Guy (2014), "Universal power law governing
/// pedestrian interactions", Phys. Rev. Lett. 113, 238701: the energy of
/// a pair is `E(tau) = k / tau^2 exp(-tau / tau0)`, with tau the time to
/// collision of the two discs at their current velocities; the force is
/// minus its gradient in the relative position, capped. Defaults are the
/// paper's (and its reference simulation's cap and sight range).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PowerLawConfig {
    /// Scale k, m^2/s^2. Default 1.5.
    pub k: f32,
    /// Interaction time horizon tau0, s. Default 3.
    pub tau0: f32,
    /// The largest avoidance acceleration from one other agent, m/s^2.
    /// Default 5.
    pub max_force: f32,
    /// Agents farther than this (centre to centre) are ignored, m.
    /// Default 7.
    pub sight: f32,
    /// Half-angle of the field of view round the walking direction,
    /// degrees: the anticipation of what lies outside it is weighted by
    /// `behind_weight` (people do not see what comes from behind; the
    /// contact forces act all round). Default 100, and `behind_weight`
    /// 0.5, Helbing & Molnar's (1995) values.
    pub fov_half_angle_deg: f32,
    /// Default 0.5.
    pub behind_weight: f32,
}

/// Helbing & Molnar (1995), "Social force model for pedestrian dynamics".
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SocialForceConfig {
    /// Relaxation time towards the desired velocity, s. Default 0.5.
    pub relaxation_time: f32,
    /// Pedestrian repulsion strength V0, m^2/s^2. Default 2.1.
    pub v0: f32,
    /// Pedestrian repulsion range sigma, m. Default 0.3.
    pub sigma: f32,
    /// Obstacle repulsion strength U0, m^2/s^2. Default 10.
    pub u0: f32,
    /// Obstacle repulsion range R, m. Default 0.2.
    pub r: f32,
    /// Half-angle of the field of view, degrees. Default 100.
    pub fov_half_angle_deg: f32,
    /// Weight of forces from outside the field of view. Default 0.5.
    pub behind_weight: f32,
    /// Time the other agent's step is extrapolated over for the elliptic
    /// repulsion, s. Default 0.4.
    pub step_time: f32,
    /// Other agents and obstacles farther than this are ignored, m (their
    /// force is negligible by then). Default 3.
    pub cutoff: f32,
}

/// The differential-drive robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotConfig {
    /// Disc radius, metres. Default 0.2.
    pub radius: f32,
    /// Largest forward speed, m/s. Default 1.2.
    pub v_max: f32,
    /// Largest turn rate, rad/s. Default 1.57.
    pub w_max: f32,
    /// Linear acceleration limit, m/s^2. Default 2.5.
    pub acc_v: f32,
    /// Angular acceleration limit, rad/s^2. Default 3.2.
    pub acc_w: f32,
}

/// The 2D LiDAR.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LidarConfig {
    /// Number of beams, evenly spread over the field of view. Default 360.
    pub beams: usize,
    /// Field of view, degrees, centred on the robot's heading. Default 360.
    pub fov_deg: f32,
    /// Maximum range, metres; a beam that hits nothing reports it.
    /// Default 10.
    pub range_max: f32,
    /// Standard deviation of Gaussian range noise, metres. Default 0.
    pub noise_std: f32,
    /// Probability that a beam returns nothing (reported as range_max).
    /// Default 0.
    pub dropout: f32,
}

/// Episode rules.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EpisodeConfig {
    /// Control period, s. Default 0.1.
    pub dt: f32,
    /// An episode times out after this many steps. Default 300.
    pub max_steps: u32,
    /// The goal is reached when the robot's centre is this close, m.
    /// Default 0.3.
    pub goal_tolerance: f32,
    /// Start and goal are at least this far apart, m. Default 8.
    pub min_start_goal_distance: f32,
    /// Start and goal keep this much free space beyond the robot's radius
    /// to walls and obstacles, m. Default 0.3.
    pub free_margin: f32,
    /// In training mode, the start pose changes every this many episodes
    /// (paper, Section III). Default 20.
    pub start_change_every: u32,
    /// Cell size of the grid that checks a start-goal path exists, m.
    /// Default 0.1.
    pub grid_resolution: f32,
    /// Attempts at drawing a valid layout before giving up with an error.
    /// Default 100.
    pub max_attempts: u32,
}

/// Reward weights. Per step: `progress * (d_prev - d_now) + time +
/// proximity * max(0, 1 - c / proximity_distance) +
/// discomfort * max(0, 1 - g / discomfort_distance) +
/// ttc * max(0, 1 - tau / ttc_horizon_s)`, plus `goal` when the goal is
/// reached and `collision` on a collision; `d` is the straight-line
/// distance to the goal, `c` the clearance (the smallest gap during the
/// step between the robot's disc and any wall, obstacle or pedestrian),
/// `g` the smallest surface gap to a pedestrian during the step and `tau`
/// the smallest time to collision with a pedestrian at the step's end,
/// both moving on at their current velocities (see
/// `common::kinematics::time_to_collision`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardConfig {
    /// Per metre of progress toward the goal. Default 1.
    pub progress: f32,
    /// Once, on reaching the goal. Default 10.
    pub goal: f32,
    /// Once, on a collision (negative). Default -10.
    pub collision: f32,
    /// Scale of the proximity penalty (negative). Default -0.1.
    pub proximity: f32,
    /// Clearance below which the proximity penalty applies, m. Default 0.5.
    pub proximity_distance: f32,
    /// Every step (negative). Default -0.01.
    pub time: f32,
    /// Scale of the discomfort penalty for a pedestrian inside
    /// `discomfort_distance` (negative). Default -0.2: standing in a
    /// pedestrian's intimate space costs as much per step as 20 cm lost.
    pub discomfort: f32,
    /// Surface gap to a pedestrian below which the discomfort penalty
    /// applies, m. Default 0.45, the intimate space of Hall's proxemics
    /// as HuNavSim measures it (the benchmark's "time in intimate space").
    pub discomfort_distance: f32,
    /// Scale of the time-to-collision penalty (negative; 0 switches it
    /// off). It speaks before contact, and also while the robot stands in
    /// a walker's path. Default 0: the shipped weights were trained
    /// without it; `launch/train/mixture-td3.toml` sets it.
    pub ttc: f32,
    /// Time to collision below which the penalty applies, s. Default 3,
    /// the horizon tau_0 of the interaction energy that Karamouzas,
    /// Skinner & Guy measured in pedestrian data ("Universal power law
    /// governing pedestrian interactions", PRL 113, 2014): people respond
    /// to an encounter within about 3 s of it, not to its distance.
    pub ttc_horizon_s: f32,
}

/// Seeds. Training and evaluation draw from separate seed domains, so no
/// evaluation scenario is ever a training one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SeedConfig {
    /// Base of the training sequence. Default 0.
    pub train: u64,
    /// Evaluation seeds, one scenario each. Empty (the default) means
    /// `eval_start .. eval_start + eval_count`.
    pub eval: Vec<u64>,
    /// First evaluation seed when `eval` is empty. Default 0.
    pub eval_start: u64,
    /// Number of evaluation seeds when `eval` is empty. Default 100.
    pub eval_count: u64,
}

impl Default for ScenarioConfig {
    fn default() -> Self {
        Self::room_10x15()
    }
}

impl Default for RoomConfig {
    fn default() -> Self {
        Self {
            width: 10.0,
            height: 15.0,
        }
    }
}

impl Default for ObstacleConfig {
    fn default() -> Self {
        Self {
            count: 20,
            size_min: 0.3,
            size_max: 1.5,
            weight_box: 1.0,
            weight_circle: 1.0,
            weight_polygon: 1.0,
        }
    }
}

impl Default for PedestrianConfig {
    fn default() -> Self {
        Self {
            count: 10,
            model: PedestrianModel::PowerLaw,
            radius: 0.25,
            speed_min: 1.0,
            speed_max: 1.3,
            max_speed_factor: 1.3,
            robot_visible: true,
            waypoint_tolerance: 0.5,
            waypoint_timeout_s: 20.0,
            start_clearance: 3.0,
            warmup_s: 5.0,
            substep_s: 0.025,
            noise: 1.0,
            social: SocialForceConfig::default(),
            body: BodyForceConfig::default(),
            power_law: PowerLawConfig::default(),
        }
    }
}

impl Default for BodyForceConfig {
    fn default() -> Self {
        Self {
            mass: 80.0,
            relaxation_time: 0.5,
            a: 2000.0,
            b: 0.08,
            k: 1.2e5,
            kappa: 2.4e5,
            cutoff: 1.0,
        }
    }
}

impl Default for PowerLawConfig {
    fn default() -> Self {
        Self {
            k: 1.5,
            tau0: 3.0,
            max_force: 5.0,
            sight: 7.0,
            fov_half_angle_deg: 100.0,
            behind_weight: 0.5,
        }
    }
}

impl Default for SocialForceConfig {
    fn default() -> Self {
        Self {
            relaxation_time: 0.5,
            v0: 2.1,
            sigma: 0.3,
            u0: 10.0,
            r: 0.2,
            fov_half_angle_deg: 100.0,
            behind_weight: 0.5,
            step_time: 0.4,
            cutoff: 3.0,
        }
    }
}

impl Default for RobotConfig {
    fn default() -> Self {
        Self {
            radius: 0.2,
            v_max: 1.2,
            w_max: 1.57,
            acc_v: 2.5,
            acc_w: 3.2,
        }
    }
}

impl Default for LidarConfig {
    fn default() -> Self {
        Self {
            beams: 360,
            fov_deg: 360.0,
            range_max: 10.0,
            noise_std: 0.0,
            dropout: 0.0,
        }
    }
}

impl Default for EpisodeConfig {
    fn default() -> Self {
        Self {
            dt: 0.1,
            max_steps: 300,
            goal_tolerance: 0.3,
            min_start_goal_distance: 8.0,
            free_margin: 0.3,
            start_change_every: 20,
            grid_resolution: 0.1,
            max_attempts: 100,
        }
    }
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            progress: 1.0,
            goal: 10.0,
            collision: -10.0,
            proximity: -0.1,
            proximity_distance: 0.5,
            time: -0.01,
            discomfort: -0.2,
            discomfort_distance: 0.45,
            ttc: 0.0,
            ttc_horizon_s: 3.0,
        }
    }
}

impl Default for SeedConfig {
    fn default() -> Self {
        Self {
            train: 0,
            eval: Vec::new(),
            eval_start: 0,
            eval_count: 100,
        }
    }
}

impl RobotConfig {
    pub fn limits(&self) -> VelocityLimits {
        VelocityLimits {
            v_max: self.v_max,
            w_max: self.w_max,
            acc_v: self.acc_v,
            acc_w: self.acc_w,
        }
    }
}

/// Reads a list of seeds as written on a command line: comma-separated
/// seeds and half-open ranges, e.g. `0..100` or `3,7,1000..1010`.
pub fn parse_seeds(spec: &str) -> Result<Vec<u64>, String> {
    let mut seeds = Vec::new();
    for item in spec.split(',').map(str::trim) {
        let num = |t: &str| {
            t.trim()
                .parse::<u64>()
                .map_err(|_| format!("seed list {spec:?}: {t:?} is not a seed"))
        };
        match item.split_once("..") {
            Some((a, b)) => {
                let (a, b) = (num(a)?, num(b)?);
                if a >= b {
                    return Err(format!("seed list {spec:?}: range {item} is empty"));
                }
                if b - a > 1_000_000 {
                    return Err(format!("seed list {spec:?}: range {item} is too long"));
                }
                seeds.extend(a..b);
            }
            None => seeds.push(num(item)?),
        }
    }
    Ok(seeds)
}

/// Writes `seeds` so that [`parse_seeds`] reads them back: runs of
/// consecutive seeds as ranges.
pub fn format_seeds(seeds: &[u64]) -> String {
    let mut parts = Vec::new();
    let mut i = 0;
    while i < seeds.len() {
        let mut j = i;
        while j + 1 < seeds.len() && seeds[j].checked_add(1) == Some(seeds[j + 1]) {
            j += 1;
        }
        parts.push(if j > i {
            format!("{}..{}", seeds[i], seeds[j] + 1)
        } else {
            seeds[i].to_string()
        });
        i = j + 1;
    }
    parts.join(",")
}

impl SeedConfig {
    /// The evaluation seeds, in order.
    pub fn eval_seeds(&self) -> Vec<u64> {
        if self.eval.is_empty() {
            (self.eval_start..self.eval_start + self.eval_count).collect()
        } else {
            self.eval.clone()
        }
    }
}

impl ScenarioConfig {
    /// The 10 x 15 m room of the paper's Table I.
    pub fn room_10x15() -> Self {
        Self {
            preset: None,
            name: "room-10x15".into(),
            room: RoomConfig::default(),
            obstacles: ObstacleConfig::default(),
            pedestrians: PedestrianConfig::default(),
            robot: RobotConfig::default(),
            lidar: LidarConfig::default(),
            episode: EpisodeConfig::default(),
            reward: RewardConfig::default(),
            seeds: SeedConfig::default(),
        }
    }

    /// The 25 x 25 m room of Table II: the same obstacle and pedestrian
    /// counts, start and goal at least 15 m apart.
    pub fn room_25x25() -> Self {
        let mut c = Self::room_10x15();
        c.name = "room-25x25".into();
        c.room = RoomConfig {
            width: 25.0,
            height: 25.0,
        };
        c.episode.min_start_goal_distance = 15.0;
        c
    }

    /// A preset by name. The `-blind` rooms are CrowdNav's stress test:
    /// the pedestrians do not see the robot. The `-actors` rooms are the
    /// paper's Gazebo worlds as we read them: Gazebo's animated actors walk
    /// their scripted routes without sensing the robot, so these crowds do
    /// not see it either, and are sparser and slower than the `-blind`
    /// ones ([`ACTORS`]).
    pub fn preset(name: &str) -> Result<Self, ConfigError> {
        let blind = |mut c: Self| {
            c.name = format!("{}-blind", c.name);
            c.pedestrians.robot_visible = false;
            c
        };
        let actors = |mut c: Self, crowd: (usize, f32, f32)| {
            c.name = format!("{}-actors", c.name);
            c.pedestrians.robot_visible = false;
            (
                c.pedestrians.count,
                c.pedestrians.speed_min,
                c.pedestrians.speed_max,
            ) = crowd;
            c
        };
        match name {
            "room-10x15" => Ok(Self::room_10x15()),
            "room-25x25" => Ok(Self::room_25x25()),
            "room-10x15-blind" => Ok(blind(Self::room_10x15())),
            "room-25x25-blind" => Ok(blind(Self::room_25x25())),
            "room-10x15-actors" => Ok(actors(Self::room_10x15(), ACTORS)),
            "room-25x25-actors" => Ok(actors(Self::room_25x25(), ACTORS_25X25)),
            other => Err(ConfigError::UnknownPreset(other.to_string())),
        }
    }

    /// A preset name, or else a path to a TOML file.
    pub fn resolve(name_or_path: &str) -> Result<Self, ConfigError> {
        if PRESETS.contains(&name_or_path) {
            return Self::preset(name_or_path);
        }
        let path = Path::new(name_or_path);
        if !path.exists() && !name_or_path.ends_with(".toml") {
            return Err(ConfigError::UnknownPreset(name_or_path.to_string()));
        }
        Self::from_file(path)
    }

    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let mut cfg = Self::from_toml_str(&text, path)?;
        // A file that does not name its scenario is named after itself.
        if !text_names_key(&text, "name")
            && let Some(stem) = path.file_stem()
        {
            cfg.name = stem.to_string_lossy().into_owned();
            if !is_file_safe_name(&cfg.name) {
                return Err(ConfigError::Invalid {
                    origin: format!("scenario file {}", path.display()),
                    field: "name",
                    value: format!("{:?} (the file's own name: it sets none)", cfg.name),
                    reason: format!("{NAME_RULE}; set `name` in the file"),
                });
            }
        }
        Ok(cfg)
    }

    /// Parses TOML text; `path` only labels errors.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let parse_err = |field: String, message: String| ConfigError::Parse {
            path: path.to_path_buf(),
            field,
            message,
        };
        let de = toml::Deserializer::parse(text)
            .map_err(|e| parse_err("(syntax)".into(), e.to_string()))?;
        // First pass: types and field names, with the path of a bad field.
        let plain: ScenarioConfig = serde_path_to_error::deserialize(de).map_err(|e| {
            let field = e.path().to_string();
            parse_err(field, e.into_inner().message().trim().to_string())
        })?;
        let cfg = match &plain.preset {
            None => plain,
            Some(preset) => {
                // Second pass: the file's tables laid over the preset's.
                let base =
                    Self::preset(preset).map_err(|e| parse_err("preset".into(), e.to_string()))?;
                let mut merged = toml::Table::try_from(&base)
                    .map_err(|e| parse_err("preset".into(), e.to_string()))?;
                let mut file: toml::Table = toml::from_str(text)
                    .map_err(|e| parse_err("(syntax)".into(), e.to_string()))?;
                // A field's alias names the field in the preset's table.
                for (table, alias, field) in ALIASES {
                    if let Some(toml::Value::Table(t)) = file.get_mut(table)
                        && let Some(v) = t.remove(alias)
                    {
                        t.insert(field.to_string(), v);
                    }
                }
                merge(&mut merged, file);
                let mut cfg: ScenarioConfig = merged.try_into().map_err(|e: toml::de::Error| {
                    parse_err(
                        "preset".into(),
                        format!("the file's fields over preset `{preset}`: {e}"),
                    )
                })?;
                if !text_names_key(text, "name") {
                    cfg.name = base.name;
                }
                cfg
            }
        };
        cfg.validate().map_err(|e| match e {
            ConfigError::Invalid {
                field,
                value,
                reason,
                ..
            } => ConfigError::Invalid {
                origin: format!("scenario file {}", path.display()),
                field,
                value,
                reason,
            },
            other => other,
        })?;
        Ok(cfg)
    }

    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("a ScenarioConfig always serialises")
    }

    /// Checks ranges and relations the types cannot express.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let origin = format!("scenario `{}`", self.name);
        let invalid = |b| ConfigError::invalid(&origin, b);
        check::rule(
            is_file_safe_name(&self.name),
            ("name", format!("{:?}", self.name)),
            NAME_RULE,
        )
        .map_err(&invalid)?;
        let bad = |field: &'static str, value: String, reason: &str| {
            Err(invalid(check::Bad {
                field,
                value,
                reason: reason.to_string(),
            }))
        };
        check::positive(field!(self.room.width)).map_err(&invalid)?;
        check::positive(field!(self.room.height)).map_err(&invalid)?;
        check::positive(field!(self.obstacles.size_min)).map_err(&invalid)?;
        check::positive(field!(self.obstacles.size_max)).map_err(&invalid)?;
        check::non_negative(field!(self.obstacles.weight_box)).map_err(&invalid)?;
        check::non_negative(field!(self.obstacles.weight_circle)).map_err(&invalid)?;
        check::non_negative(field!(self.obstacles.weight_polygon)).map_err(&invalid)?;
        check::positive(field!(self.pedestrians.radius)).map_err(&invalid)?;
        check::positive(field!(self.pedestrians.speed_min)).map_err(&invalid)?;
        check::positive(field!(self.pedestrians.speed_max)).map_err(&invalid)?;
        check::positive(field!(self.pedestrians.max_speed_factor)).map_err(&invalid)?;
        check::positive(field!(self.pedestrians.waypoint_tolerance)).map_err(&invalid)?;
        check::positive(field!(self.pedestrians.waypoint_timeout_s)).map_err(&invalid)?;
        check::non_negative(field!(self.pedestrians.start_clearance)).map_err(&invalid)?;
        check::non_negative(field!(self.pedestrians.warmup_s)).map_err(&invalid)?;
        check::positive(field!(self.pedestrians.substep_s)).map_err(&invalid)?;
        check::non_negative(field!(self.pedestrians.noise)).map_err(&invalid)?;
        check::positive(field!(self.pedestrians.body.mass)).map_err(&invalid)?;
        check::positive(field!(self.pedestrians.body.relaxation_time)).map_err(&invalid)?;
        check::non_negative(field!(self.pedestrians.body.a)).map_err(&invalid)?;
        check::positive(field!(self.pedestrians.body.b)).map_err(&invalid)?;
        check::non_negative(field!(self.pedestrians.body.k)).map_err(&invalid)?;
        check::non_negative(field!(self.pedestrians.body.kappa)).map_err(&invalid)?;
        check::positive(field!(self.pedestrians.body.cutoff)).map_err(&invalid)?;
        check::non_negative(field!(self.pedestrians.power_law.k)).map_err(&invalid)?;
        check::positive(field!(self.pedestrians.power_law.tau0)).map_err(&invalid)?;
        check::positive(field!(self.pedestrians.power_law.max_force)).map_err(&invalid)?;
        check::positive(field!(self.pedestrians.power_law.sight)).map_err(&invalid)?;
        check::within(field!(self.pedestrians.power_law.behind_weight), 0.0, 1.0)
            .map_err(&invalid)?;
        check::positive(field!(self.pedestrians.social.relaxation_time)).map_err(&invalid)?;
        check::non_negative(field!(self.pedestrians.social.v0)).map_err(&invalid)?;
        check::positive(field!(self.pedestrians.social.sigma)).map_err(&invalid)?;
        check::non_negative(field!(self.pedestrians.social.u0)).map_err(&invalid)?;
        check::positive(field!(self.pedestrians.social.r)).map_err(&invalid)?;
        check::within(field!(self.pedestrians.social.behind_weight), 0.0, 1.0).map_err(&invalid)?;
        check::non_negative(field!(self.pedestrians.social.step_time)).map_err(&invalid)?;
        check::positive(field!(self.pedestrians.social.cutoff)).map_err(&invalid)?;
        check::positive(field!(self.robot.radius)).map_err(&invalid)?;
        check::positive(field!(self.robot.v_max)).map_err(&invalid)?;
        check::positive(field!(self.robot.w_max)).map_err(&invalid)?;
        check::positive(field!(self.robot.acc_v)).map_err(&invalid)?;
        check::positive(field!(self.robot.acc_w)).map_err(&invalid)?;
        check::positive(field!(self.lidar.fov_deg)).map_err(&invalid)?;
        check::positive(field!(self.lidar.range_max)).map_err(&invalid)?;
        check::non_negative(field!(self.lidar.noise_std)).map_err(&invalid)?;
        check::within(field!(self.lidar.dropout), 0.0, 1.0).map_err(&invalid)?;
        check::positive(field!(self.episode.dt)).map_err(&invalid)?;
        check::positive(field!(self.episode.goal_tolerance)).map_err(&invalid)?;
        check::non_negative(field!(self.episode.min_start_goal_distance)).map_err(&invalid)?;
        check::non_negative(field!(self.episode.free_margin)).map_err(&invalid)?;
        check::positive(field!(self.episode.grid_resolution)).map_err(&invalid)?;
        check::non_negative(field!(self.reward.proximity_distance)).map_err(&invalid)?;
        check::non_negative(field!(self.reward.discomfort_distance)).map_err(&invalid)?;
        check::non_negative(field!(self.reward.ttc_horizon_s)).map_err(&invalid)?;

        let o = &self.obstacles;
        if o.size_min > o.size_max {
            return bad(
                field!(self.obstacles.size_min).0,
                o.size_min.to_string(),
                &format!("must not exceed obstacles.size_max = {}", o.size_max),
            );
        }
        let total = o.weight_box + o.weight_circle + o.weight_polygon;
        if o.count > 0 && !(total > 0.0 && total.is_finite()) {
            return bad(
                field!(self.obstacles.weight_box).0,
                format!(
                    "{} + {} + {}",
                    o.weight_box, o.weight_circle, o.weight_polygon
                ),
                "the shape weights must add up to a finite number > 0",
            );
        }
        if o.count > MAX_OBSTACLES {
            return bad(
                field!(self.obstacles.count).0,
                o.count.to_string(),
                &format!("at most {MAX_OBSTACLES}"),
            );
        }
        let p = &self.pedestrians;
        if p.speed_min > p.speed_max {
            return bad(
                field!(self.pedestrians.speed_min).0,
                p.speed_min.to_string(),
                &format!("must not exceed pedestrians.speed_max = {}", p.speed_max),
            );
        }
        if p.max_speed_factor < 1.0 {
            return bad(
                field!(self.pedestrians.max_speed_factor).0,
                p.max_speed_factor.to_string(),
                "must be >= 1",
            );
        }
        if p.count > MAX_PEDESTRIANS {
            return bad(
                field!(self.pedestrians.count).0,
                p.count.to_string(),
                &format!("at most {MAX_PEDESTRIANS} fit in an observation"),
            );
        }
        if self.lidar.beams == 0 || self.lidar.beams > MAX_BEAMS {
            return bad(
                field!(self.lidar.beams).0,
                self.lidar.beams.to_string(),
                &format!("must lie in 1..={MAX_BEAMS}"),
            );
        }
        if self.lidar.fov_deg > 360.0 {
            return bad(
                field!(self.lidar.fov_deg).0,
                self.lidar.fov_deg.to_string(),
                "must be <= 360",
            );
        }
        if self.episode.max_steps == 0 {
            return bad(field!(self.episode.max_steps).0, "0".into(), "must be >= 1");
        }
        if self.episode.start_change_every == 0 {
            return bad(
                field!(self.episode.start_change_every).0,
                "0".into(),
                "must be >= 1",
            );
        }
        if !(1..=MAX_ATTEMPTS).contains(&self.episode.max_attempts) {
            return bad(
                field!(self.episode.max_attempts).0,
                self.episode.max_attempts.to_string(),
                &format!("must lie in 1..={MAX_ATTEMPTS}"),
            );
        }
        if self.episode.dt > 1.0 {
            return bad(
                field!(self.episode.dt).0,
                self.episode.dt.to_string(),
                "must be at most 1 s",
            );
        }
        for (field, fov) in [
            field!(self.pedestrians.social.fov_half_angle_deg),
            field!(self.pedestrians.power_law.fov_half_angle_deg),
        ] {
            if !(0.0..=180.0).contains(&fov) {
                return bad(field, fov.to_string(), "must lie in [0, 180]");
            }
        }
        for (field, v) in [
            field!(self.reward.progress),
            field!(self.reward.goal),
            field!(self.reward.collision),
            field!(self.reward.proximity),
            field!(self.reward.time),
            field!(self.reward.discomfort),
            field!(self.reward.ttc),
        ] {
            if !v.is_finite() {
                return bad(field, v.to_string(), "must be a finite number");
            }
        }
        if self.obstacles.size_max >= self.room.width.min(self.room.height) {
            return bad(
                field!(self.obstacles.size_max).0,
                self.obstacles.size_max.to_string(),
                "must be smaller than the room's shorter side",
            );
        }
        let cells = (self.room.width / self.episode.grid_resolution) as f64
            * (self.room.height / self.episode.grid_resolution) as f64;
        if cells > 16.0e6 {
            return bad(
                field!(self.episode.grid_resolution).0,
                self.episode.grid_resolution.to_string(),
                &format!("gives {cells:.0} cells for this room; at most 16 million"),
            );
        }
        let clear = 2.0 * (self.robot.radius + self.episode.free_margin);
        if self.room.width <= clear || self.room.height <= clear {
            return bad(
                field!(self.room.width).0,
                format!("{} x {}", self.room.width, self.room.height),
                "the room is too small for the robot and its free margin",
            );
        }
        if self.seeds.eval.is_empty()
            && self
                .seeds
                .eval_start
                .checked_add(self.seeds.eval_count)
                .is_none()
        {
            return bad(
                field!(self.seeds.eval_count).0,
                self.seeds.eval_count.to_string(),
                "eval_start + eval_count overflows",
            );
        }
        Ok(())
    }
}

/// Lays `over` onto `base`, table by table.
/// The fields that take another name too (serde aliases): table, alias,
/// field.
const ALIASES: [(&str, &str, &str); 1] = [("pedestrians", "yield_to_robot", "robot_visible")];

fn merge(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

fn text_names_key(text: &str, key: &str) -> bool {
    toml::from_str::<toml::Table>(text).is_ok_and(|t| t.contains_key(key))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<ScenarioConfig, ConfigError> {
        ScenarioConfig::from_toml_str(text, Path::new("test.toml"))
    }

    #[test]
    fn presets_resolve() {
        let a = ScenarioConfig::resolve("room-10x15").unwrap();
        let b = ScenarioConfig::resolve("room-25x25").unwrap();
        assert_eq!((a.room.width, a.room.height), (10.0, 15.0));
        assert_eq!((b.room.width, b.room.height), (25.0, 25.0));
        assert_eq!(a.obstacles.count, b.obstacles.count);
        assert_eq!(a.pedestrians.count, b.pedestrians.count);
        assert_eq!(b.episode.min_start_goal_distance, 15.0);
        assert!(matches!(
            ScenarioConfig::resolve("room-1x1"),
            Err(ConfigError::UnknownPreset(_))
        ));
    }

    /// A scenario's name goes into file names, so a path, an empty name,
    /// dots alone or a long name is refused, naming the file and field;
    /// every preset's name passes.
    #[test]
    fn a_scenario_name_that_is_a_path_is_refused() {
        for bad in [
            "../../x",
            "a/b",
            "",
            "..",
            ".",
            "a b",
            "x\\y",
            &"n".repeat(65),
        ] {
            let e = parse(&format!("name = {bad:?}\n")).unwrap_err().to_string();
            assert!(
                e.contains("test.toml") && e.contains("`name`") && e.contains("file names"),
                "{bad:?}: {e}"
            );
        }
        for good in ["room-10x15-actors", "a.b_c-1", &"n".repeat(64)] {
            assert_eq!(parse(&format!("name = {good:?}\n")).unwrap().name, good);
        }
        for preset in PRESETS {
            assert!(is_file_safe_name(preset), "{preset}");
        }
        // A file that sets no name takes its own, which must pass too.
        let dir = std::env::temp_dir().join(format!("td3dwa-name-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let odd = dir.join("my room.toml");
        std::fs::write(&odd, "[room]\nwidth = 12.0\n").unwrap();
        let e = ScenarioConfig::from_file(&odd).unwrap_err().to_string();
        assert!(
            e.contains("my room.toml") && e.contains("set `name`"),
            "{e}"
        );
        let fine = dir.join("my-room.toml");
        std::fs::write(&fine, "[room]\nwidth = 12.0\n").unwrap();
        assert_eq!(ScenarioConfig::from_file(&fine).unwrap().name, "my-room");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn blind_presets_hide_the_robot_and_nothing_else() {
        for room in ["room-10x15", "room-25x25"] {
            let seen = ScenarioConfig::resolve(room).unwrap();
            let mut blind = ScenarioConfig::resolve(&format!("{room}-blind")).unwrap();
            assert!(seen.pedestrians.robot_visible && !blind.pedestrians.robot_visible);
            assert_eq!(blind.name, format!("{room}-blind"));
            blind.name = seen.name.clone();
            blind.pedestrians.robot_visible = true;
            assert_eq!(blind, seen);
        }
        // A file may start from a blind preset.
        let c = parse("preset = \"room-25x25-blind\"\n").unwrap();
        assert!(!c.pedestrians.robot_visible && c.room.width == 25.0);
        // The older name of the setting still reads.
        let c = parse("[pedestrians]\nyield_to_robot = false\n").unwrap();
        assert!(!c.pedestrians.robot_visible);
    }

    #[test]
    fn pedestrian_models_by_name() {
        for m in PedestrianModel::ALL {
            assert_eq!(PedestrianModel::parse(m.as_str()), Ok(m));
            let c = parse(&format!("[pedestrians]\nmodel = \"{}\"\n", m.as_str())).unwrap();
            assert_eq!(c.pedestrians.model, m);
        }
        let e = PedestrianModel::parse("social-force").unwrap_err();
        assert!(
            e.contains("social-force-1995") && e.contains("power-law"),
            "{e}"
        );
    }

    #[test]
    fn empty_file_is_the_default() {
        assert_eq!(parse("").unwrap(), ScenarioConfig::room_10x15());
    }

    #[test]
    fn round_trips_through_toml() {
        let c = ScenarioConfig::room_25x25();
        assert_eq!(parse(&c.to_toml()).unwrap(), c);
    }

    #[test]
    fn an_alias_works_over_a_preset_too() {
        for preset in ["room-25x25", "room-10x15-blind"] {
            for visible in [false, true] {
                let c = parse(&format!(
                    "preset = \"{preset}\"\n[pedestrians]\nyield_to_robot = {visible}\n"
                ))
                .unwrap();
                assert_eq!(c.pedestrians.robot_visible, visible, "{preset}");
            }
        }
        // Both names at once: the file's own key is named.
        let e = parse("preset = \"room-25x25\"\n[pedestrians]\nyield_to_robot = false\nrobot_visible = true\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("test.toml") && e.contains("pedestrians"), "{e}");
        assert!(!e.contains("(merged)"), "{e}");
    }

    #[test]
    fn the_actors_rooms_are_the_papers_rooms_with_a_blind_sparser_crowd() {
        for (room, actors, crowd) in [
            ("room-10x15", "room-10x15-actors", ACTORS),
            ("room-25x25", "room-25x25-actors", ACTORS_25X25),
        ] {
            let (a, b) = (
                ScenarioConfig::preset(room).unwrap(),
                ScenarioConfig::preset(actors).unwrap(),
            );
            assert_eq!(
                (a.room, a.obstacles, a.episode),
                (b.room, b.obstacles, b.episode)
            );
            assert!(!b.pedestrians.robot_visible);
            assert_eq!(
                (
                    b.pedestrians.count,
                    b.pedestrians.speed_min,
                    b.pedestrians.speed_max
                ),
                crowd
            );
        }
    }

    #[test]
    fn preset_with_overrides() {
        let c = parse("preset = \"room-25x25\"\n[pedestrians]\ncount = 4\n").unwrap();
        assert_eq!(c.room.width, 25.0);
        assert_eq!(c.episode.min_start_goal_distance, 15.0);
        assert_eq!(c.pedestrians.count, 4);
        assert_eq!(c.pedestrians.speed_max, 1.3);
        assert_eq!(c.name, "room-25x25");
    }

    #[test]
    fn wrong_type_names_the_field() {
        let e = parse("[room]\nwidth = \"ten\"\n").unwrap_err().to_string();
        assert!(e.contains("room.width"), "{e}");
        assert!(e.contains("test.toml"), "{e}");
    }

    #[test]
    fn unknown_field_names_the_field() {
        let e = parse("[lidar]\nbeems = 12\n").unwrap_err().to_string();
        assert!(e.contains("beems"), "{e}");
        assert!(e.contains("lidar"), "{e}");
    }

    #[test]
    fn bad_model_names_the_field() {
        let e = parse("[pedestrians]\nmodel = \"teleport\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("pedestrians.model"), "{e}");
    }

    #[test]
    fn syntax_error_is_reported() {
        let e = parse("[room\nwidth = 3").unwrap_err().to_string();
        assert!(e.contains("test.toml"), "{e}");
    }

    #[test]
    fn out_of_range_values_name_field_and_value() {
        let e = parse("[obstacles]\nsize_min = -1.0\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("obstacles.size_min") && e.contains("-1"), "{e}");
        let e = parse("[obstacles]\nsize_min = 2.0\nsize_max = 1.0\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("obstacles.size_min"), "{e}");
        let e = parse("[lidar]\nbeams = 100000\n").unwrap_err().to_string();
        assert!(e.contains("lidar.beams") && e.contains("100000"), "{e}");
        let e = parse("[obstacles]\ncount = 1000000000\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("obstacles.count"), "{e}");
        let e = parse("[lidar]\ndropout = 1.5\n").unwrap_err().to_string();
        assert!(e.contains("lidar.dropout"), "{e}");
        let e = parse("[room]\nwidth = nan\n").unwrap_err().to_string();
        assert!(e.contains("room.width"), "{e}");
    }

    #[test]
    fn seed_lists_round_trip() {
        for seeds in [
            vec![0, 1, 2, 3],
            vec![7],
            vec![3, 7, 1000, 1001, 1002, 5],
            vec![],
        ] {
            let spec = format_seeds(&seeds);
            if seeds.is_empty() {
                assert_eq!(spec, "");
                continue;
            }
            assert_eq!(parse_seeds(&spec).unwrap(), seeds, "{spec}");
        }
        assert_eq!(format_seeds(&[0, 1, 2, 9]), "0..3,9");
        assert_eq!(parse_seeds(" 4 , 0..2").unwrap(), vec![4, 0, 1]);
        for bad in ["", "x", "5..5", "3..1", "1..2..3", "-1", "0..99999999"] {
            let e = parse_seeds(bad).unwrap_err();
            assert!(e.contains("seed list"), "{bad}: {e}");
        }
    }

    #[test]
    fn eval_seeds_from_range_or_list() {
        let mut s = SeedConfig::default();
        assert_eq!(s.eval_seeds(), (0..100).collect::<Vec<_>>());
        s.eval = vec![7, 3];
        assert_eq!(s.eval_seeds(), vec![7, 3]);
    }
}
