//! The search planners, `search` and `td3-search`: the clairvoyant bound's
//! search ([`crate::search`]) run against what a robot can know, each
//! walker's predicted futures ([`crate::predict`]), instead of the crowd's
//! true future.
//!
//! Every control period:
//! - the walkers of the observation (the tracker's, or the simulator's
//!   list) are joined to their recent past ([`Histories`]); the
//!   [`SearchConfig::max_walkers`] nearest are predicted over the horizon,
//!   each possible future an uncertain agent of the forecast with its
//!   probability;
//! - the static world is the scan: a distance field over its points that
//!   the walkers do not explain (as the DWA's), within which every rollout
//!   stays;
//! - the search weighs multi-phase control laws across the robot's whole
//!   dynamic range (braking and hard acceleration included) over
//!   [`SearchConfig::horizon_s`], the last plan kept unless a candidate is
//!   cheaper by [`SearchConfig::commitment_s`]; a candidate that meets a
//!   predicted future pays `risk_weight * p * exp(-t / risk_decay_s)`
//!   seconds, so that collision risk comes first, then progress (the time
//!   to the goal by the navigation function over the map server's grid),
//!   then comfort;
//! - `td3-search` adds the TD3 policy's own trajectory (its commands over
//!   [`SearchConfig::policy_s`], then the pursuit) as one more candidate,
//!   scored the same way: the paper's fusion generalised from DWA's cost
//!   to the bound's.

use common::config::RobotConfig;
use common::graph::Observation;
use common::kinematics::{Point2, Pose2, Twist, integrate_arc};
use common::planner_config::{PedestrianSource, PlannerConfig, SearchConfig};

use crate::field::DistanceField;
use crate::global::Route;
use crate::learned::Policy;
use crate::predict::{Histories, Mode, Predictor};
use crate::search::{Chosen, Decision, Forecast, Law, NavGrid, Search, Settings, Statics};
use crate::{Candidate, CandidateKind, Deliberation, EpisodeStart, PlanError, Planner};

/// The scan's static points as the search's static world: the distance
/// field (robot frame) less the field's error.
struct ScanStatics<'a> {
    field: &'a DistanceField,
    pose: Pose2,
    /// How much the field may overstate a distance, m.
    error: f32,
}

impl Statics for ScanStatics<'_> {
    fn clearance(&self, p: Point2) -> f32 {
        self.field.distance(self.pose.to_local(p)) - self.error
    }

    fn slack(&self) -> f32 {
        2.0 * self.error
    }
}

/// A rollout within this of the goal has reached it, m (the scenarios'
/// own tolerance is larger).
const GOAL_REACH: f32 = 0.2;

/// The search planner; see the module's documentation.
pub struct Hedge {
    cfg: SearchConfig,
    source: PedestrianSource,
    path_cfg: common::planner_config::PathConfig,
    search: Search,
    predictor: Box<dyn Predictor + Send>,
    histories: Histories,
    field: DistanceField,
    field_error: f32,
    route: Option<Route>,
    policy: Option<Policy>,
    forecast: Forecast,
    modes: Vec<Mode>,
    policy_commands: Vec<Twist>,
    policy_poses: Vec<Pose2>,
    /// What the last cycle chose.
    last: Option<Decision>,
    dt: f32,
}

impl Hedge {
    /// `search` (without a policy) or `td3-search`, with `predictor`.
    pub fn new(
        robot: &RobotConfig,
        dt: f32,
        cfg: &PlannerConfig,
        predictor: Box<dyn Predictor + Send>,
        policy: Option<Policy>,
    ) -> Self {
        let s = &cfg.search;
        let settings = Settings {
            horizon_s: s.horizon_s,
            margin: s.margin,
            commitment_s: s.commitment_s,
            comfort_gap: s.comfort_gap,
            escape_samples: s.escape_samples,
            risk_weight: s.risk_weight,
            risk_decay_s: s.risk_decay_s,
            escape_risk: s.escape_risk,
        };
        let reach = robot.v_max * s.horizon_s + robot.radius + 0.5;
        let resolution = cfg.dwa.field_resolution;
        Self {
            cfg: s.clone(),
            source: cfg.pedestrians,
            path_cfg: cfg.path.clone(),
            search: Search::new(settings, robot.limits(), robot.radius, dt),
            predictor,
            histories: Histories::new(dt),
            field: DistanceField::new(reach, resolution),
            field_error: resolution * std::f32::consts::SQRT_2,
            route: None,
            policy,
            forecast: Forecast::default(),
            modes: Vec::new(),
            policy_commands: Vec::new(),
            policy_poses: Vec::new(),
            last: None,
            dt,
        }
    }

    /// The forecast of the cycle: each of the nearest walkers' futures.
    fn predict(&mut self, obs: &Observation) {
        let horizon = self.search.horizon();
        self.forecast.clear(horizon, 1);
        let walkers = self
            .histories
            .update(obs.episode, obs.step, obs.pedestrians());
        let here = obs.pose.position();
        let mut order: Vec<usize> = (0..walkers.len()).collect();
        order.sort_by(|&a, &b| {
            walkers[a]
                .position
                .distance(here)
                .total_cmp(&walkers[b].position.distance(here))
        });
        for &i in order.iter().take(self.cfg.max_walkers) {
            let w = &walkers[i];
            self.predictor.predict(w, horizon, self.dt, &mut self.modes);
            for m in &self.modes {
                if m.weight <= 0.0 {
                    continue;
                }
                let path = std::iter::once(w.position).chain(m.path.iter().copied());
                self.forecast.push(w.radius, m.weight, false, path);
            }
        }
    }

    /// The policy's trajectory from `obs`, as a prefix of commands.
    fn propose(&mut self, obs: &Observation) -> bool {
        let Some(policy) = self.policy.as_mut() else {
            return false;
        };
        let steps = ((self.cfg.policy_s / self.dt).round() as usize).min(self.search.horizon());
        if steps == 0 {
            return false;
        }
        let route = self.route.as_ref();
        let goal = obs.goal;
        let limits = self.search.limits();
        policy.rollout(
            obs,
            &limits,
            |p| route.map_or(goal, |r| r.carrot(p)),
            self.dt,
            self.dt,
            steps,
            &mut self.policy_commands,
            &mut self.policy_poses,
        );
        !self.policy_commands.is_empty()
    }

    fn cycle(&mut self, obs: &Observation, explain: Option<&mut Deliberation>) -> Twist {
        self.field.build(crate::static_points(obs, self.source));
        self.predict(obs);
        let proposed = self.propose(obs);
        let velocity = if obs.velocity.is_finite() {
            obs.velocity
        } else {
            Twist::default()
        };
        let statics = ScanStatics {
            field: &self.field,
            pose: obs.pose,
            error: self.field_error,
        };
        let forecast = std::mem::take(&mut self.forecast);
        let commands = std::mem::take(&mut self.policy_commands);
        let laws: Vec<Law> = if proposed {
            let v_max = self.search.limits().v_max;
            vec![Law::prefixed(&commands, v_max)]
        } else {
            Vec::new()
        };
        let cycle = self
            .search
            .cycle(&forecast, &statics, obs.pose, velocity, GOAL_REACH);
        let decision = self.search.decide(&cycle, &laws, obs.step as u64);
        drop(cycle);
        drop(laws);
        if let Some(d) = explain {
            self.explain(obs, &decision, &commands, &forecast, d);
        }
        self.forecast = forecast;
        self.policy_commands = commands;
        let command = decision.command;
        self.last = Some(decision);
        command
    }

    /// What the cycle weighed: the chosen plan and the policy's
    /// trajectory as candidates, and the forecast's futures.
    fn explain(
        &self,
        obs: &Observation,
        decision: &Decision,
        policy: &[Twist],
        forecast: &Forecast,
        d: &mut Deliberation,
    ) {
        *d = Deliberation::default();
        d.step_s = self.dt;
        d.carrot = self.route.as_ref().map(|r| r.carrot(obs.pose.position()));
        let poses = |commands: &[Twist]| {
            let mut pose = obs.pose;
            commands
                .iter()
                .map(|&c| {
                    pose = integrate_arc(pose, c, self.dt);
                    pose
                })
                .collect::<Vec<_>>()
        };
        d.candidates.push(Candidate {
            kind: CandidateKind::Sampled,
            twist: decision.command,
            poses: poses(&decision.commands),
            cost: decision.score.cost,
            admissible: decision.score.clear > self.search.horizon(),
        });
        d.chosen = Some(0);
        if !policy.is_empty() {
            d.candidates.push(Candidate {
                kind: CandidateKind::Learned,
                twist: policy[0],
                poses: poses(policy),
                cost: f32::NAN,
                admissible: true,
            });
            if matches!(decision.chosen, Chosen::Proposed(0)) {
                d.candidates[0].kind = CandidateKind::Learned;
            }
        }
        d.predictions = (0..forecast.agents())
            .map(|i| crate::Prediction {
                weight: forecast.weight(i),
                points: forecast.path(i).to_vec(),
            })
            .collect();
    }
}

impl Planner for Hedge {
    fn name(&self) -> &str {
        if self.policy.is_some() {
            "td3-search"
        } else {
            "search"
        }
    }

    fn reset(&mut self, episode: &EpisodeStart) -> Result<(), PlanError> {
        self.route = None;
        self.route = Some(Route::for_episode(
            episode,
            self.search.radius(),
            &self.path_cfg,
        )?);
        self.search.reset(NavGrid::from_occupancy(
            &episode.map,
            episode.goal,
            self.search.radius(),
            self.cfg.margin,
        ));
        self.predictor.reset(&episode.map);
        self.histories.reset();
        self.last = None;
        Ok(())
    }

    fn plan(&mut self, obs: &Observation) -> Twist {
        self.cycle(obs, None)
    }

    fn plan_explained(&mut self, obs: &Observation, deliberation: &mut Deliberation) -> Twist {
        self.cycle(obs, Some(deliberation))
    }

    fn route(&self) -> Option<&Route> {
        self.route.as_ref()
    }

    fn learned_chosen(&self) -> Option<bool> {
        self.policy.as_ref().map(|_| {
            self.last
                .as_ref()
                .is_some_and(|d| matches!(d.chosen, Chosen::Proposed(0)))
        })
    }
}
