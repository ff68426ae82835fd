//! Planner configuration: the global path, DWA and TEB, as serde/TOML with
//! documented defaults. Robot limits come from the scenario's `[robot]`.
//!
//! ```toml
//! [dwa]
//! n_v = 10
//! n_w = 15
//! alpha = 1.5
//! [teb]
//! max_iterations = 8
//! ```
//!
//! `pedestrians = "tracked"` (top level) makes the planners estimate the
//! pedestrians from the scans (`[tracker]`) instead of taking the
//! simulator's list.

use serde::{Deserialize, Serialize};
use std::path::Path;

use crate::config::ConfigError;
use crate::{check, field};

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerConfig {
    /// Where the planners' pedestrian states come from. Default `oracle`.
    pub pedestrians: PedestrianSource,
    pub path: PathConfig,
    pub dwa: DwaConfig,
    pub teb: TebConfig,
    pub tracker: TrackerConfig,
    pub search: SearchConfig,
}

/// Which pedestrian predictor a planner runs (`planner_proc::predict`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum PredictorName {
    /// Straight on at the velocity now.
    Cv,
    /// A fan of turns, settling within half a second.
    Fan,
    /// The network trained on the simulator's crowds.
    #[default]
    Learned,
}

impl PredictorName {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Cv => "cv",
            Self::Fan => "fan",
            Self::Learned => "learned",
        }
    }
}

impl std::fmt::Display for PredictorName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The search planners (`search`, `td3-search`: `planner_proc::hedge`):
/// the bound's search over control laws, against each walker's predicted
/// futures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SearchConfig {
    /// The pedestrian predictor: `cv`, `fan` or `learned`. Default
    /// `learned`.
    pub predictor: PredictorName,
    /// The learned predictor's file (`launch predictor-train` writes one).
    /// Default: the shipped `weights/predictor.bin`, built in.
    pub predictor_file: Option<std::path::PathBuf>,
    /// How far ahead each candidate is rolled out, s. Default 4.
    pub horizon_s: f32,
    /// The clearance kept beyond contact with the static world and with
    /// a walker's predicted futures, m. Default 0.05.
    pub margin: f32,
    /// Seconds of cost per unit of risk: a candidate that meets a
    /// predicted future of probability p, t seconds ahead, costs
    /// `risk_weight * p * exp(-t / risk_decay_s)` more. Default 120.
    pub risk_weight: f32,
    /// How fast a contact's weight falls with how far ahead it lies, s.
    /// Default 1.
    pub risk_decay_s: f32,
    /// A new candidate replaces the last cycle's plan only when it is
    /// cheaper by this much, s. Default 0.2.
    pub commitment_s: f32,
    /// Passing a predicted walker closer than this surface gap costs a
    /// little, m. Default 0.25.
    pub comfort_gap: f32,
    /// Random candidates tried when the regular ones fall short. Default
    /// 200.
    pub escape_samples: usize,
    /// The random candidates also run when the best carries more risk
    /// than this. Default 0.3.
    pub escape_risk: f32,
    /// The nearest walkers predicted; the farther are left out. Default 12.
    pub max_walkers: usize,
    /// `td3-search`: the policy's trajectory over this many seconds (then
    /// the pursuit) joins the candidates. Default 2.
    pub policy_s: f32,
    /// After this many seconds without coming 0.3 m nearer the goal (by
    /// the navigation function), the risk weighs `impatience` to the power
    /// of the stalled time over this much until it does: a robot beside a
    /// walker who waits for it to move otherwise waits for ever (the
    /// freezing robot problem of Trautman & Krause 2010). Default 5.
    pub patience_s: f32,
    /// The risk weight's factor per stretch of patience once it is out.
    /// Default 0.25.
    pub impatience: f32,
    /// Score each rollout by its best time to the goal along its second
    /// half, not at its end. Default true.
    pub score_along: bool,
    /// A robot already closer to a static obstacle than `margin` keeps,
    /// for that cycle, the clearance it has (less 2 mm) instead: any
    /// candidate may move that does not close in. Without it every
    /// candidate then breaks the margin at once and none is preferred.
    /// Default false (an experiment: docs/benchmark.md).
    pub margin_from_here: bool,
    /// `td3-search` with a policy that carries its critic (the graph's
    /// weights do): the `value_candidates` cheapest candidates as clear
    /// as the best are ranked again, each paying this many seconds times
    /// how far the critic's Q(s, a) of its first command falls below the
    /// best of theirs (min-max normalised over them). 0, the default, or
    /// a policy without its critic: the search's cost alone.
    pub value_weight: f32,
    /// How many candidates the critic ranks again. Default 16.
    pub value_candidates: usize,
}

impl Default for SearchConfig {
    fn default() -> Self {
        Self {
            predictor: PredictorName::Learned,
            predictor_file: None,
            horizon_s: 4.0,
            margin: 0.05,
            risk_weight: 120.0,
            risk_decay_s: 1.0,
            commitment_s: 0.2,
            comfort_gap: 0.25,
            escape_samples: 200,
            escape_risk: 0.3,
            max_walkers: 12,
            policy_s: 2.0,
            patience_s: 5.0,
            impatience: 0.25,
            score_along: true,
            margin_from_here: false,
            value_weight: 0.0,
            value_candidates: 16,
        }
    }
}

impl PedestrianSource {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Oracle => "oracle",
            Self::Tracked => "tracked",
        }
    }
}

/// Where a planner's pedestrian states come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum PedestrianSource {
    /// The simulator's ground truth for the pedestrians in sight (the
    /// observation's list).
    #[default]
    Oracle,
    /// Estimated from the scans alone by `planner_proc::tracker`, as a
    /// robot with a 2D LiDAR must; their points leave the static
    /// distance field.
    Tracked,
}

/// The global path that local planners follow.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PathConfig {
    /// Cell size of the occupancy grid A* searches, m. Default 0.1.
    pub resolution: f32,
    /// Inflation beyond the robot's radius, m. Default 0.1. Where no path
    /// exists with it, the search retries with the radius alone.
    pub margin: f32,
    /// The carrot is this far along the path beyond the robot's nearest
    /// path point, m. Default 1.5.
    pub lookahead: f32,
}

/// The Dynamic Window Approach (paper, Section II.A).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DwaConfig {
    /// Linear velocity samples across the window (the sampling interval is
    /// the window's width over n_v - 1). Default 20.
    pub n_v: usize,
    /// Angular velocity samples across the window. Default 20.
    pub n_w: usize,
    /// Prediction horizon, s. Default 2.
    pub horizon_s: f32,
    /// Rollout step, s. Default 0.1.
    pub step_s: f32,
    /// Weight of the obstacle term `dist`. Default 1.
    pub alpha: f32,
    /// Weight of the heading term. Default 1.
    pub beta: f32,
    /// Weight of the velocity term. Default 1.
    pub gamma: f32,
    /// A rollout pose closer than the robot's radius plus this to a scan
    /// point is a collision, m. Default 0.05.
    pub safety_margin: f32,
    /// Free arc length beyond which the obstacle term no longer cares, m.
    /// Default 1.
    pub dist_cap: f32,
    /// Cell size of the per-cycle distance field over the scan, m.
    /// Default 0.05.
    pub field_resolution: f32,
    /// How far ahead the pedestrians in the observation are predicted
    /// (constant velocity) against each rollout pose at its time, s; 0
    /// turns it off and leaves the scan alone, as in the paper's DWA.
    /// Default 2.
    pub pedestrian_horizon_s: f32,
    /// A rollout pose closer than the robot's radius plus this to a
    /// predicted pedestrian is a collision, m. Default 0.1.
    pub pedestrian_margin: f32,
    /// Admissibility by braking (Fiorini & Shiller's velocity obstacles
    /// read with a stopping manoeuvre): a candidate is admissible towards
    /// pedestrians when one control period of it followed by the hardest
    /// braking along its arc keeps clear of each predicted pedestrian,
    /// whose disc grows by `pedestrian_growth` per second of prediction;
    /// stop, brake-and-turn and accelerate-away candidates join the
    /// samples. Off by default (the check over the whole horizon).
    pub braking: bool,
    /// Growth of a predicted pedestrian's disc, m per second ahead (the
    /// prediction's uncertainty), in the `braking` check. Default 0.3.
    pub pedestrian_growth: f32,
    /// The same growth in the check over the whole horizon (`braking`
    /// off) and in the pedestrian term of G: a pedestrian predicted t
    /// seconds ahead counts as `horizon_growth * t` metres closer, since a
    /// constant-velocity prediction drifts from where people go the
    /// farther it looks (Schöller et al. 2020, "What the constant velocity
    /// model can teach us about pedestrian motion prediction"). Default 0.
    pub horizon_growth: f32,
    /// Weight of the pedestrian term of G: 1 - min(the smallest predicted
    /// gap along the rollout, dist_cap) / dist_cap. Default 0 (the
    /// paper's G).
    pub delta: f32,
    /// Subtracted from the learned trajectory's G (TD3-DWA, DQN-DWA), so
    /// that it is executed whenever it is admissible and no sample beats
    /// it by more than this; G's terms each lie in [0, 1] after
    /// normalisation. Default 0.3 (0 is the paper's fusion, one candidate
    /// among equals: with the shipped TD3 in room-10x15, tracked, 0.3 took
    /// the goals from 92 to 96 in 100 and the mean time from 13.7 s to
    /// 12.5 s; 1 and 3 did no better).
    pub learned_bonus: f32,
    /// Along the learned trajectory's rollout (TD3-DWA, DQN-DWA), the scan
    /// points on a listed pedestrian move with it, so that each walker
    /// appears once per step, in the scan and in the policy's pedestrian
    /// list at the same place, as in every training observation; off, the
    /// scan stays as observed at t = 0 while the listed pedestrians move
    /// on (a phantom where each stood), as the policies shipped before
    /// the mixture-trained ones were measured. Default on: with the
    /// shipped weights it cost nothing on the development seeds and
    /// TD3-DWA's collisions in the actors rooms fell (docs/planners.md,
    /// TD3-DWA).
    pub moving_walkers: bool,
    /// Value-aware fusion (TD3-DWA, DQN-DWA; beyond the paper): the
    /// `value_candidates` cheapest admissible candidates under G are
    /// ranked again with the learned value of their first command
    /// subtracted, this weight times it min-max normalised over them (the
    /// TD3 critic's Q(s, a), for a policy file that carries the critic as
    /// the graph's do, or the DQN's Q of the nearest grid action). 0, the
    /// default, or a TD3 policy without its critic: G alone.
    pub value_weight: f32,
    /// How many candidates value-aware fusion ranks again. Default 16.
    pub value_candidates: usize,
    /// The pedestrian predictor of the check over the horizon: `cv` (the
    /// default, the pedestrians' velocities now), or `fan` or `learned`
    /// (`planner_proc::predict`), whose each possible future at least
    /// `predictor_min_weight` likely a rollout must keep clear of, as of
    /// a pedestrian; the learned one's file is `[search] predictor_file`.
    pub predictor: PredictorName,
    /// The least likely future the check keeps clear of (each walker's
    /// most likely one is kept whatever its weight). Default 0.1.
    pub predictor_min_weight: f32,
}

/// The tracker's settings (`[tracker]` of the planner configuration).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerConfig {
    /// A point closer than this to the static map is static, m. Default 0.2.
    pub static_margin: f32,
    /// Consecutive points farther apart start a new cluster, m. Default 0.3.
    pub cluster_gap: f32,
    /// A wider cluster is not a pedestrian, m. Default 1.0.
    pub max_width: f32,
    /// The radius assumed for a pedestrian, m. Default 0.25.
    pub radius: f32,
    /// A measurement farther than this from a track's prediction starts a
    /// new track, m. Default 0.8.
    pub gate: f32,
    /// Hits before a track is reported. Default 2.
    pub confirm: u32,
    /// Steps without a hit before a track is dropped. Default 5.
    pub max_misses: u32,
    /// Spectral density of the white-noise acceleration, m^2/s^3.
    /// Default 4 (about 2 m/s^2 of unmodelled acceleration over a second).
    pub accel_noise: f32,
    /// Standard deviation of a measured centre, m. Default 0.08.
    pub measurement_sd: f32,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            static_margin: 0.2,
            cluster_gap: 0.3,
            max_width: 1.0,
            radius: 0.25,
            gate: 0.8,
            confirm: 2,
            max_misses: 5,
            accel_noise: 4.0,
            measurement_sd: 0.08,
        }
    }
}

/// The Timed Elastic Band (after teb_local_planner).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TebConfig {
    /// Reference time between band poses, s. Default 0.3.
    pub dt_ref: f32,
    /// Hysteresis around dt_ref before poses are added or removed, s.
    /// Default 0.1.
    pub dt_hysteresis: f32,
    /// Fewest and most poses in the band. Defaults 3 and 30.
    pub min_samples: usize,
    pub max_samples: usize,
    /// Levenberg-Marquardt iterations per cycle. Default 10.
    pub max_iterations: usize,
    /// The band ends this far along the global path, m. Default 3.
    pub goal_lookahead: f32,
    /// Minimum distance to obstacle points and pedestrians, m (beyond the
    /// robot's radius). Default 0.15.
    pub min_obstacle_dist: f32,
    /// Scan points farther from the robot than the band reaches plus this
    /// are left out of the optimisation, m. Default 1.5.
    pub obstacle_influence: f32,
    /// Penalty weights (teb_local_planner's names; forward drive is much
    /// heavier than teb's default because this robot cannot reverse).
    pub weight_max_vel: f32,
    pub weight_acc: f32,
    pub weight_kinematics_nh: f32,
    pub weight_kinematics_forward: f32,
    pub weight_optimaltime: f32,
    pub weight_obstacle: f32,
    pub weight_dynamic_obstacle: f32,
    pub weight_viapoint: f32,
    /// Bands optimised each cycle, each in its own homotopy class
    /// (teb_local_planner's `max_number_classes`). Default 4; 1 is the
    /// single band along the global path.
    pub max_bands: usize,
    /// Another band replaces the one executed last only when its cost is
    /// below this share of it (teb's `selection_hysteresis`). Default 0.9.
    pub selection_hysteresis: f32,
    /// Poses of the chosen band checked for contact with the static points
    /// and the predicted pedestrians before its command is sent (teb's
    /// `feasibility_check_no_poses`); with none feasible the robot brakes.
    /// Default 5.
    pub feasibility_poses: usize,
}

impl Default for PathConfig {
    fn default() -> Self {
        Self {
            resolution: 0.1,
            margin: 0.1,
            lookahead: 1.5,
        }
    }
}

impl Default for DwaConfig {
    fn default() -> Self {
        Self {
            n_v: 20,
            n_w: 20,
            horizon_s: 2.0,
            step_s: 0.1,
            alpha: 1.0,
            beta: 1.0,
            gamma: 1.0,
            safety_margin: 0.05,
            dist_cap: 1.0,
            field_resolution: 0.05,
            pedestrian_horizon_s: 2.0,
            pedestrian_margin: 0.1,
            braking: false,
            pedestrian_growth: 0.3,
            horizon_growth: 0.0,
            delta: 0.0,
            learned_bonus: 0.3,
            moving_walkers: true,
            value_weight: 0.0,
            value_candidates: 16,
            predictor: PredictorName::Cv,
            predictor_min_weight: 0.1,
        }
    }
}

impl Default for TebConfig {
    fn default() -> Self {
        Self {
            dt_ref: 0.3,
            dt_hysteresis: 0.1,
            min_samples: 3,
            max_samples: 30,
            max_iterations: 10,
            goal_lookahead: 3.0,
            min_obstacle_dist: 0.15,
            obstacle_influence: 1.5,
            weight_max_vel: 2.0,
            weight_acc: 1.0,
            weight_kinematics_nh: 1000.0,
            weight_kinematics_forward: 1000.0,
            weight_optimaltime: 1.0,
            weight_obstacle: 50.0,
            weight_dynamic_obstacle: 50.0,
            weight_viapoint: 1.0,
            max_bands: 4,
            selection_hysteresis: 0.9,
            feasibility_poses: 5,
        }
    }
}

impl PlannerConfig {
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let cfg: Self = crate::config::read_toml(path)?;
        cfg.validate(path)?;
        Ok(cfg)
    }

    pub fn validate(&self, source: &Path) -> Result<(), ConfigError> {
        let origin = format!("planner config {}", source.display());
        let bad = |b| ConfigError::invalid(&origin, b);
        check::positive(field!(self.path.resolution)).map_err(&bad)?;
        check::positive(field!(self.path.lookahead)).map_err(&bad)?;
        check::positive(field!(self.dwa.horizon_s)).map_err(&bad)?;
        check::positive(field!(self.dwa.step_s)).map_err(&bad)?;
        check::positive(field!(self.dwa.dist_cap)).map_err(&bad)?;
        check::positive(field!(self.dwa.field_resolution)).map_err(&bad)?;
        check::positive(field!(self.teb.dt_ref)).map_err(&bad)?;
        check::positive(field!(self.teb.obstacle_influence)).map_err(&bad)?;
        check::positive(field!(self.teb.goal_lookahead)).map_err(&bad)?;
        check::positive(field!(self.tracker.cluster_gap)).map_err(&bad)?;
        check::positive(field!(self.tracker.max_width)).map_err(&bad)?;
        check::positive(field!(self.tracker.radius)).map_err(&bad)?;
        check::positive(field!(self.tracker.gate)).map_err(&bad)?;
        check::positive(field!(self.tracker.accel_noise)).map_err(&bad)?;
        check::positive(field!(self.tracker.measurement_sd)).map_err(&bad)?;
        check::non_negative(field!(self.path.margin)).map_err(&bad)?;
        check::non_negative(field!(self.dwa.alpha)).map_err(&bad)?;
        check::non_negative(field!(self.dwa.beta)).map_err(&bad)?;
        check::non_negative(field!(self.dwa.gamma)).map_err(&bad)?;
        check::non_negative(field!(self.dwa.safety_margin)).map_err(&bad)?;
        check::non_negative(field!(self.dwa.pedestrian_growth)).map_err(&bad)?;
        check::non_negative(field!(self.dwa.horizon_growth)).map_err(&bad)?;
        check::non_negative(field!(self.dwa.delta)).map_err(&bad)?;
        check::non_negative(field!(self.dwa.learned_bonus)).map_err(&bad)?;
        check::non_negative(field!(self.dwa.value_weight)).map_err(&bad)?;
        check::non_negative(field!(self.teb.dt_hysteresis)).map_err(&bad)?;
        check::non_negative(field!(self.teb.min_obstacle_dist)).map_err(&bad)?;
        check::non_negative(field!(self.tracker.static_margin)).map_err(&bad)?;
        check::within(field!(self.path.resolution), 0.01, 1.0).map_err(&bad)?;
        check::within(field!(self.path.lookahead), 0.0, 20.0).map_err(&bad)?;
        check::within(field!(self.path.margin), 0.0, 2.0).map_err(&bad)?;
        check::within(field!(self.dwa.horizon_s), 0.0, 10.0).map_err(&bad)?;
        check::within(field!(self.dwa.step_s), 0.01, 1.0).map_err(&bad)?;
        check::within(field!(self.dwa.dist_cap), 0.0, 10.0).map_err(&bad)?;
        check::within(field!(self.dwa.field_resolution), 0.01, 0.5).map_err(&bad)?;
        check::within(field!(self.dwa.safety_margin), 0.0, 2.0).map_err(&bad)?;
        check::within(field!(self.dwa.pedestrian_horizon_s), 0.0, 10.0).map_err(&bad)?;
        check::within(field!(self.dwa.pedestrian_margin), 0.0, 2.0).map_err(&bad)?;
        check::within(field!(self.teb.dt_ref), 0.01, 5.0).map_err(&bad)?;
        check::within(field!(self.teb.obstacle_influence), 0.0, 10.0).map_err(&bad)?;
        check::within(field!(self.teb.goal_lookahead), 0.0, 20.0).map_err(&bad)?;
        check::within(field!(self.teb.min_obstacle_dist), 0.0, 5.0).map_err(&bad)?;
        check::non_negative(field!(self.teb.weight_max_vel)).map_err(&bad)?;
        check::non_negative(field!(self.teb.weight_acc)).map_err(&bad)?;
        check::non_negative(field!(self.teb.weight_kinematics_nh)).map_err(&bad)?;
        check::non_negative(field!(self.teb.weight_kinematics_forward)).map_err(&bad)?;
        check::non_negative(field!(self.teb.weight_optimaltime)).map_err(&bad)?;
        check::non_negative(field!(self.teb.weight_obstacle)).map_err(&bad)?;
        check::non_negative(field!(self.teb.weight_dynamic_obstacle)).map_err(&bad)?;
        check::non_negative(field!(self.teb.weight_viapoint)).map_err(&bad)?;
        check::count(field!(self.teb.max_bands), 1, 16).map_err(&bad)?;
        check::count(field!(self.teb.feasibility_poses), 1, 100).map_err(&bad)?;
        let h = field!(self.teb.selection_hysteresis);
        check::rule(h.1 > 0.0 && h.1 <= 1.0, h, "must lie in (0, 1]").map_err(&bad)?;
        check::count(field!(self.teb.max_iterations), 1, 100).map_err(&bad)?;
        check::count(field!(self.dwa.n_v), 1, 100).map_err(&bad)?;
        check::count(field!(self.dwa.n_w), 1, 100).map_err(&bad)?;
        check::count(field!(self.dwa.value_candidates), 1, 1000).map_err(&bad)?;
        check::within(field!(self.dwa.predictor_min_weight), 0.0, 1.0).map_err(&bad)?;
        check::within(field!(self.search.horizon_s), 0.1, 10.0).map_err(&bad)?;
        check::within(field!(self.search.margin), 0.0, 1.0).map_err(&bad)?;
        check::within(field!(self.search.risk_weight), 0.0, 1e4).map_err(&bad)?;
        check::within(field!(self.search.risk_decay_s), 0.01, 100.0).map_err(&bad)?;
        check::within(field!(self.search.commitment_s), 0.0, 100.0).map_err(&bad)?;
        check::within(field!(self.search.comfort_gap), 0.0, 2.0).map_err(&bad)?;
        check::non_negative(field!(self.search.escape_risk)).map_err(&bad)?;
        check::count(field!(self.search.escape_samples), 0, 10_000).map_err(&bad)?;
        check::count(field!(self.search.max_walkers), 0, 64).map_err(&bad)?;
        check::within(field!(self.search.policy_s), 0.0, 10.0).map_err(&bad)?;
        check::within(field!(self.search.patience_s), 0.0, 1e4).map_err(&bad)?;
        check::within(field!(self.search.impatience), 0.0, 1.0).map_err(&bad)?;
        check::within(field!(self.search.value_weight), 0.0, 1e3).map_err(&bad)?;
        check::count(field!(self.search.value_candidates), 1, 1000).map_err(&bad)?;
        if let Some(file) = &self.search.predictor_file {
            // A file no planner would read is a mistake to say, not to
            // ignore.
            check::rule(
                self.search.predictor == PredictorName::Learned
                    || self.dwa.predictor == PredictorName::Learned,
                ("search.predictor_file", file.display()),
                "names the learned predictor's file, but neither search.predictor \
                 nor dwa.predictor is \"learned\"",
            )
            .map_err(&bad)?;
        }
        check::rule(
            self.dwa.horizon_s / self.dwa.step_s <= 1000.0,
            field!(self.dwa.step_s),
            "at most 1000 rollout steps",
        )
        .map_err(&bad)?;
        let t = &self.teb;
        check::rule(
            2 <= t.min_samples && t.min_samples <= t.max_samples && t.max_samples <= 200,
            field!(self.teb.min_samples),
            format!(
                "need 2 <= min_samples <= max_samples = {} <= 200",
                t.max_samples
            ),
        )
        .map_err(&bad)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn file_errors_name_the_field() {
        let dir = std::env::temp_dir().join(format!("td3dwa-pcfg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("p.toml");
        std::fs::write(&f, "[dwa]\nn_v = -3\n").unwrap();
        let e = PlannerConfig::from_file(&f).unwrap_err().to_string();
        assert!(e.contains("dwa.n_v") && e.contains("p.toml"), "{e}");
        std::fs::write(&f, "[dwa]\nhorizon_s = 0.0\n").unwrap();
        let e = PlannerConfig::from_file(&f).unwrap_err().to_string();
        assert!(e.contains("dwa.horizon_s"), "{e}");
        for bad in [
            "[dwa]\nfield_resolution = 1e-5\n",
            "[path]\nresolution = 1e-5\n",
            "[dwa]\nhorizon_s = 1e9\nstep_s = 1e7\n",
            "[dwa]\nn_v = 4294967296\nn_w = 4294967296\n",
            "[teb]\nweight_obstacle = -1.0\n",
            "[teb]\nmax_iterations = 0\n",
        ] {
            std::fs::write(&f, bad).unwrap();
            let e = PlannerConfig::from_file(&f).unwrap_err().to_string();
            assert!(e.contains("p.toml"), "{bad}: {e}");
        }
        // A predictor file that no planner of the settings would read.
        std::fs::write(
            &f,
            "[search]\npredictor = \"cv\"\npredictor_file = \"x.bin\"\n",
        )
        .unwrap();
        let e = PlannerConfig::from_file(&f).unwrap_err().to_string();
        assert!(
            e.contains("search.predictor_file") && e.contains("x.bin") && e.contains("p.toml"),
            "{e}"
        );
        for read in [
            "[search]\npredictor_file = \"x.bin\"\n",
            "[search]\npredictor = \"fan\"\npredictor_file = \"x.bin\"\n[dwa]\npredictor = \"learned\"\n",
        ] {
            std::fs::write(&f, read).unwrap();
            assert!(PlannerConfig::from_file(&f).is_ok(), "{read}");
        }
        std::fs::write(&f, "[dwa]\nn_v = 5\n").unwrap();
        assert_eq!(PlannerConfig::from_file(&f).unwrap().dwa.n_v, 5);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
