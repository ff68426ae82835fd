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
use common::encoding::twist_to_action;
use common::graph::Observation;
use common::kinematics::{Point2, Pose2, Twist, integrate_arc};
use common::planner_config::{PedestrianSource, PlannerConfig, SearchConfig};

use crate::field::DistanceField;
use crate::global::Route;
use crate::learned::Policy;
use crate::predict::{Histories, Mode, Predictor};
use crate::search::{Chosen, Decision, Forecast, Law, NavGrid, Search, Settings, Statics, Value};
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

/// A scan point this close to the map's occupied cells is static even
/// beside a walker, m: a walker brushing an obstacle does not hide it.
const ON_MAP: f32 = 0.1;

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
    /// The map's occupied cells grown by [`ON_MAP`].
    on_map: Option<common::grid::OccupancyGrid>,
    route: Option<Route>,
    policy: Option<Policy>,
    forecast: Forecast,
    modes: Vec<Mode>,
    /// The walkers of this cycle's forecast: where each is, and its
    /// radius.
    predicted: Vec<(Point2, f32)>,
    /// Walkers left out of a forecast because it was full
    /// ([`crate::search::MAX_AGENTS`] futures), over the episode.
    dropped: u64,
    policy_commands: Vec<Twist>,
    policy_poses: Vec<Pose2>,
    /// What the last cycle chose.
    last: Option<Decision>,
    /// The nearest the robot has come to the goal (the navigation
    /// function's length), and the seconds since it came 0.3 m nearer.
    nearest: f32,
    stalled_s: f32,
    dt: f32,
}

/// Coming this much nearer the goal is progress, m.
const PROGRESS_M: f32 = 0.3;

impl Hedge {
    /// Walkers left out of this episode's forecasts because a forecast
    /// was full (a predictor of many futures and a crowd of many walkers:
    /// [`crate::search::MAX_AGENTS`] futures at most). Those walkers stay
    /// obstacles of the scan.
    pub fn dropped_walkers(&self) -> u64 {
        self.dropped
    }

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
            best_along: s.score_along,
            margin_from_here: s.margin_from_here,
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
            on_map: None,
            route: None,
            policy,
            forecast: Forecast::default(),
            modes: Vec::new(),
            predicted: Vec::new(),
            dropped: 0,
            policy_commands: Vec::new(),
            policy_poses: Vec::new(),
            last: None,
            nearest: f32::INFINITY,
            stalled_s: 0.0,
            dt,
        }
    }

    /// The risk weight of this cycle: the configured one, or less once the
    /// robot has made no progress for `patience_s`, and less again with
    /// every further `patience_s` without progress.
    fn risk_weight(&mut self, pose: Pose2) -> f32 {
        let to_go = self.search.nav().cost(pose.position());
        if to_go.is_finite() && to_go < self.nearest - PROGRESS_M {
            self.nearest = to_go;
            self.stalled_s = 0.0;
        } else {
            self.stalled_s += self.dt;
        }
        let patience = self.cfg.patience_s.max(self.dt);
        if self.stalled_s > patience {
            // Once more for every further stretch of patience.
            let stretches = self.stalled_s / patience;
            self.cfg.risk_weight * self.cfg.impatience.powf(stretches)
        } else {
            self.cfg.risk_weight
        }
    }

    /// The forecast of the cycle: each of the nearest walkers' futures,
    /// whole walkers only (the farthest left out, and counted, where the
    /// forecast would overflow).
    fn predict(&mut self, obs: &Observation) {
        let horizon = self.search.horizon();
        self.forecast.clear(horizon, 1);
        self.predicted.clear();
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
        let nearest = &order[..order.len().min(self.cfg.max_walkers)];
        for (n, &i) in nearest.iter().enumerate() {
            let mut w = walkers[i].clone();
            w.robot = Some(crate::predict::Robot::at(obs.pose, obs.velocity));
            let w = &w;
            self.predictor.predict(w, horizon, self.dt, &mut self.modes);
            let futures = self.modes.iter().filter(|m| m.weight > 0.0).count();
            if self.forecast.agents() + futures > crate::search::MAX_AGENTS {
                self.dropped += (nearest.len() - n) as u64;
                break;
            }
            for m in self.modes.iter().filter(|m| m.weight > 0.0) {
                let path = std::iter::once(w.position).chain(m.path.iter().copied());
                self.forecast.push(w.radius, m.weight, false, path);
            }
            self.predicted.push((w.position, w.radius));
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

    /// The scan's points the planner takes as static: those the map
    /// explains, and (tracked) the rest that no walker of this cycle's
    /// forecast explains; a walker left out of the forecast stays an
    /// obstacle. With the simulator's list, every point.
    fn sense(&mut self, obs: &Observation) {
        let on_map = self.on_map.as_ref();
        let walkers = match self.source {
            PedestrianSource::Oracle => &[][..],
            PedestrianSource::Tracked => &self.predicted[..],
        };
        self.field.build(obs.scan.points().filter(|p| {
            let w = obs.pose.to_world(*p);
            on_map.is_some_and(|g| g.cell_of(w).is_some_and(|(c, r)| !g.is_free(c, r)))
                || walkers
                    .iter()
                    .all(|&(q, radius)| q.distance(w) >= radius + 0.1)
        }));
    }

    fn cycle(&mut self, obs: &Observation, explain: Option<&mut Deliberation>) -> Twist {
        self.predict(obs);
        self.sense(obs);
        self.search.settings.risk_weight = self.risk_weight(obs.pose);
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
        // The critic's second ranking, where it has a weight and the
        // policy carries its critic.
        let policy = self
            .policy
            .as_ref()
            .filter(|p| proposed && self.cfg.value_weight > 0.0 && p.has_values());
        let window = self.search.limits().window(velocity, self.dt);
        let mut of = |first: &[Twist]| {
            let actions: Vec<[f32; 2]> = first
                .iter()
                .map(|&c| twist_to_action(c, &window).map(|x| x.clamp(-1.0, 1.0)))
                .collect();
            policy?.values(&actions)
        };
        let value = policy.map(|_| Value {
            weight: self.cfg.value_weight,
            candidates: self.cfg.value_candidates,
            of: &mut of,
        });
        let decision = self
            .search
            .decide_valued(&cycle, &laws, obs.step as u64, value);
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
        self.on_map = Some(episode.map.inflated(ON_MAP));
        self.histories.reset();
        self.last = None;
        self.nearest = f32::INFINITY;
        self.stalled_s = 0.0;
        self.dropped = 0;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::predict::{ConstantVelocity, Learned};
    use common::graph::PedestrianObs;
    use common::map::EpisodeMap;

    fn room() -> EpisodeMap {
        EpisodeMap {
            width: 10.0,
            height: 6.0,
            obstacles: vec![],
            start: Pose2::new(1.0, 3.0, 0.0),
            goal: Point2::new(9.0, 3.0),
        }
    }

    /// `planner` reset on the empty room, and its first observation: the
    /// robot at the start, no walker.
    fn started(planner: &mut Hedge) -> Observation {
        let map = room();
        planner.reset(&EpisodeStart::new(&map, 0.1)).unwrap();
        let mut obs = Observation::empty();
        obs.pose = map.start;
        obs.goal = map.goal;
        obs
    }

    /// Drives `planner` in the empty room with the robot model alone and
    /// one walker that does not see it, at `walker(t)`: the smallest
    /// surface gap to it, and whether the goal was reached.
    fn drive(planner: &mut Hedge, walker: impl Fn(f32) -> Point2) -> (f32, bool) {
        let robot = RobotConfig::default();
        let map = room();
        let mut obs = started(planner);
        let mut gap = f32::INFINITY;
        for step in 0..300u32 {
            let t = step as f32 * 0.1;
            obs.step = step;
            let (p, ahead) = (walker(t), walker(t + 0.1));
            obs.pedestrian_count = 1;
            obs.pedestrians[0] = PedestrianObs {
                position: p,
                velocity: Point2::new((ahead.x - p.x) / 0.1, (ahead.y - p.y) / 0.1),
                radius: 0.25,
            };
            let cmd = planner.plan(&obs);
            let applied = robot.limits().window(obs.velocity, 0.1).clamp(cmd);
            assert_eq!(applied, cmd, "the command lies in the dynamic window");
            // Checked at sub-steps of the period, as the simulator does.
            for m in 1..=10 {
                let at = integrate_arc(obs.pose, applied, 0.01 * m as f32).position();
                gap = gap.min(at.distance(walker(t + 0.01 * m as f32)) - robot.radius - 0.25);
            }
            obs.pose = integrate_arc(obs.pose, applied, 0.1);
            obs.velocity = applied;
            if obs.pose.position().distance(map.goal) <= 0.3 {
                return (gap, true);
            }
        }
        (gap, false)
    }

    fn planner(predictor: Box<dyn Predictor + Send>) -> Hedge {
        Hedge::new(
            &RobotConfig::default(),
            0.1,
            &PlannerConfig::default(),
            predictor,
            None,
        )
    }

    #[test]
    fn it_steps_aside_from_a_walker_coming_head_on() {
        // A walker blind to the robot down the robot's line at 1.2 m/s.
        let walker = |t: f32| Point2::new(8.5 - 1.2 * t, 3.0);
        for predictor in [
            Box::new(ConstantVelocity) as Box<dyn Predictor + Send>,
            Box::new(Learned::shipped().unwrap()),
        ] {
            let name = predictor.name();
            let (gap, goal) = drive(&mut planner(predictor), walker);
            assert!(goal, "{name}");
            assert!(gap > 0.05, "{name}: {gap}");
        }
    }

    /// `value_weight`: with a critic that values slowness, td3-search's
    /// first command is slower than the search's own choice; without a
    /// critic, or with weight 0, the choice stands.
    #[test]
    fn the_critics_value_moves_td3_search_where_it_has_a_weight() {
        use crate::learned::tests::policy_valuing_slowness;
        let first = |weight: f32, policy: Policy| {
            let mut cfg = PlannerConfig::default();
            cfg.search.value_weight = weight;
            cfg.search.value_candidates = 1000;
            let mut p = Hedge::new(
                &RobotConfig::default(),
                0.1,
                &cfg,
                Box::new(ConstantVelocity),
                Some(policy),
            );
            let mut obs = started(&mut p);
            obs.velocity = Twist::new(0.4, 0.0);
            p.plan(&obs)
        };
        let p = policy_valuing_slowness([0.5, 0.0]);
        let own = first(0.0, p.clone());
        let valued = first(100.0, p);
        assert!(valued.v < own.v - 0.05, "{valued:?} against {own:?}");
        let plain = first(100.0, Policy::constant([0.5, 0.0]));
        assert_eq!(plain, own, "a policy without its critic");
    }

    /// Ten straight futures per walker, each as likely.
    #[derive(Debug, Clone)]
    struct Ten;

    impl Predictor for Ten {
        fn boxed(&self) -> Box<dyn Predictor + Send> {
            Box::new(self.clone())
        }
        fn name(&self) -> &'static str {
            "ten"
        }
        fn predict(&self, w: &crate::predict::Walker, steps: usize, dt: f32, out: &mut Vec<Mode>) {
            out.clear();
            for k in 0..10 {
                let v = 0.1 * k as f32;
                out.push(Mode {
                    weight: 0.1,
                    path: (1..=steps)
                        .map(|j| Point2::new(w.position.x + v * j as f32 * dt, w.position.y))
                        .collect(),
                });
            }
        }
    }

    #[test]
    fn a_full_forecast_leaves_out_whole_walkers_and_counts_them() {
        // 32 walkers of 10 futures each is more than the forecast holds
        // (256): the 25 nearest go in whole, 7 are counted out.
        let mut cfg = PlannerConfig::default();
        cfg.search.max_walkers = 64;
        let mut p = Hedge::new(&RobotConfig::default(), 0.1, &cfg, Box::new(Ten), None);
        let mut obs = started(&mut p);
        obs.pedestrian_count = 32;
        for (i, q) in obs.pedestrians.iter_mut().enumerate() {
            *q = PedestrianObs {
                position: Point2::new(3.0 + 0.2 * (i % 16) as f32, 1.0 + 4.0 * (i / 16) as f32),
                velocity: Point2::new(0.0, 0.0),
                radius: 0.2,
            };
        }
        assert!(p.plan(&obs).is_finite());
        assert_eq!(p.forecast.agents(), 250);
        assert_eq!(p.predicted.len(), 25);
        assert_eq!(p.dropped_walkers(), 7);
        started(&mut p);
        assert_eq!(p.dropped_walkers(), 0);
    }

    #[test]
    fn it_lets_a_faster_walker_from_behind_pass() {
        // The walker starts behind the robot on its line and walks through
        // it at 1.6 m/s (the robot cannot outrun it).
        let walker = |t: f32| Point2::new(-0.5 + 1.6 * t, 3.0);
        let (gap, goal) = drive(&mut planner(Box::new(ConstantVelocity)), walker);
        assert!(goal);
        assert!(gap > 0.0, "{gap}");
    }

    #[test]
    fn with_a_policy_it_weighs_the_policys_trajectory_and_says_so() {
        let policy = Policy::constant([1.0, 0.0]);
        let mut p = Hedge::new(
            &RobotConfig::default(),
            0.1,
            &PlannerConfig::default(),
            Box::new(ConstantVelocity),
            Some(policy),
        );
        assert_eq!(p.name(), "td3-search");
        let mut obs = started(&mut p);
        obs.pedestrian_count = 1;
        obs.pedestrians[0] = PedestrianObs {
            position: Point2::new(5.0, 4.5),
            velocity: Point2::new(0.0, -0.5),
            radius: 0.25,
        };
        let mut d = Deliberation::default();
        let cmd = p.plan_explained(&obs, &mut d);
        assert!(cmd.is_finite());
        assert!(p.learned_chosen().is_some());
        // The chosen plan and the policy's trajectory, and the walker's
        // one future (constant velocity) from where it is.
        assert_eq!(d.candidates.len(), 2);
        assert_eq!(d.candidates[1].kind, CandidateKind::Learned);
        assert_eq!(d.predictions.len(), 1);
        assert_eq!(d.predictions[0].points[0], Point2::new(5.0, 4.5));
        assert!((d.predictions[0].points[10].y - 4.0).abs() < 1e-4);
        // Without a policy: no such candidate, and no claim about it.
        let mut plain = planner(Box::new(ConstantVelocity));
        started(&mut plain);
        plain.plan_explained(&obs, &mut d);
        assert_eq!(d.candidates.len(), 1);
        assert_eq!(plain.learned_chosen(), None);
    }

    #[test]
    fn a_walker_who_stands_in_the_way_is_passed_in_time() {
        // A walker standing on the robot's line: every way past it comes
        // within reach of one of its possible futures; patience lets the
        // robot go round it in the end.
        let walker = |_: f32| Point2::new(3.0, 3.0);
        let (gap, goal) = drive(&mut planner(Box::new(Learned::shipped().unwrap())), walker);
        assert!(goal);
        assert!(gap > 0.0, "{gap}");
    }
}
