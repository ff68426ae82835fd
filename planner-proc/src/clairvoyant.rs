//! The clairvoyant reference: a bound, not a planner to deploy.
//!
//! Where the pedestrians do not see the robot, their whole future on a seed
//! is fixed, and the simulator can replay it ([`common::future`]). This
//! planner is handed that future and the exact static map, and searches
//! the robot's controls against them ([`crate::search`]): whatever it still
//! collides with, no planner driving the same robot could have avoided *by
//! this search*, so its collision count per room is an estimate from above
//! of the unavoidable ones (the floor printed beside the benchmark's
//! tables).
//!
//! It drives the same robot as every other planner: each command goes
//! through the dynamic window of the robot's limits (as the simulator
//! applies it) and is integrated along the same arcs, once per control
//! period. It sees no more than the world's future: the map, the goal, and
//! where each pedestrian will be at each of the crowd's sub-steps.
//!
//! **Limited foresight.** [`Clairvoyant::with_foresight`] knows the
//! crowd's true future only `tau` seconds ahead: beyond, each pedestrian
//! goes on at the velocity it has then (its last sub-step's), as a
//! constant-velocity prediction would have it. The same search against
//! that forecast, for `tau` from 0 up, says how much of a planner's
//! collisions comes from what it could not know (the gap between the
//! bound at `tau` and the full bound) and how much from how it planned
//! (the gap between the planner and the bound at `tau = 0`, which knows
//! the present exactly and predicts as the planners do).
//!
//! The search, every control period ([`crate::search`] has the details):
//! two-phase control laws over [`HORIZON_S`], a fixed target from a grid
//! over the robot's limits held for one of a few durations, then a pursuit
//! of the static navigation function (Dijkstra on a 5 cm grid of the exact
//! map) at full, half or no speed; the last cycle's best shifted by one;
//! every candidate checked at every crowd sub-step with [`MARGIN`] to
//! spare; the one that stays clear longest chosen, then the quickest to
//! the goal with a small penalty for passing pedestrians closer than
//! [`COMFORT_GAP`].

use std::sync::Arc;

use common::config::RobotConfig;
use common::future::WorldFuture;
use common::graph::Observation;
use common::kinematics::{Point2, Twist};

use crate::search::{Forecast, NavGrid, Search, Settings};
use crate::{EpisodeStart, PlanError, Planner};

/// How far ahead each candidate is rolled out, s.
pub const HORIZON_S: f32 = 4.0;

/// The clearance every check keeps beyond contact, m: the simulator
/// measures the robot's arc in finer chords than the sub-steps here.
pub const MARGIN: f32 = 0.03;

/// Passing a pedestrian closer than this surface gap, m, costs a little.
pub const COMFORT_GAP: f32 = 0.25;

/// The static grid's cell, m.
const CELL: f32 = 0.05;

/// The reference planner; see the module's documentation.
pub struct Clairvoyant {
    search: Search,
    world: Option<Arc<WorldFuture>>,
    /// Seconds of the true future known; `None`: all of it.
    foresight: Option<f32>,
    forecast: Forecast,
    name: String,
}

impl Clairvoyant {
    /// The full bound: the crowd's whole future known.
    pub fn new(robot: &RobotConfig, dt: f32) -> Self {
        let settings = Settings {
            horizon_s: HORIZON_S,
            margin: MARGIN,
            comfort_gap: COMFORT_GAP,
            ..Settings::default()
        };
        Self {
            search: Search::new(settings, robot.limits(), robot.radius, dt),
            world: None,
            foresight: None,
            forecast: Forecast::default(),
            name: "clairvoyant".into(),
        }
    }

    /// The bound that knows the crowd's true future `tau` seconds ahead
    /// and predicts it at constant velocity beyond (`tau` is clamped to
    /// 0..=[`HORIZON_S`]).
    pub fn with_foresight(robot: &RobotConfig, dt: f32, tau: f32) -> Self {
        let tau = if tau.is_finite() {
            tau.clamp(0.0, HORIZON_S)
        } else {
            0.0
        };
        Self {
            foresight: Some(tau),
            name: format!("clairvoyant-tau{tau}"),
            ..Self::new(robot, dt)
        }
    }

    /// Seconds of the true future known; `None`: all of it.
    pub fn foresight(&self) -> Option<f32> {
        self.foresight
    }

    /// The crowd over the horizon from `step`, as this bound knows it.
    fn forecast(&mut self, world: &WorldFuture, step: usize) {
        let crowd = &world.crowd;
        let s = crowd.substeps.max(1);
        let h = crowd.dt / s as f32;
        self.forecast.clear(self.search.horizon(), s);
        let rows = self.forecast.rows();
        let base = step * s;
        // Sub-steps of the true future known beyond now.
        let known = self
            .foresight
            .map_or(rows, |tau| ((tau / h).round() as usize).min(rows - 1));
        for i in 0..crowd.pedestrians() {
            let at = |j: usize| crowd.row(j)[i];
            let last = base + known.min(rows - 1);
            // The velocity of the last known sub-step (at the episode's
            // first, the first sub-step's).
            let (a, b) = if last > 0 {
                (at(last - 1), at(last))
            } else {
                (at(0), at(1))
            };
            let v = Point2::new((b.x - a.x) / h, (b.y - a.y) / h);
            let from = at(last);
            self.forecast.push(
                crowd.radii[i],
                1.0,
                true,
                (0..rows).map(|j| {
                    if j <= known {
                        at(base + j)
                    } else {
                        let t = (j - known) as f32 * h;
                        Point2::new(from.x + v.x * t, from.y + v.y * t)
                    }
                }),
            );
        }
    }
}

impl Planner for Clairvoyant {
    fn name(&self) -> &str {
        &self.name
    }

    fn wants_future(&self) -> bool {
        true
    }

    fn reset(&mut self, episode: &EpisodeStart) -> Result<(), PlanError> {
        let world = episode
            .world
            .clone()
            .filter(|w| (1..=crate::search::MAX_SUBSTEPS).contains(&w.crowd.substeps))
            .filter(|w| w.crowd.pedestrians() <= crate::search::MAX_AGENTS)
            .ok_or(PlanError::NoFuture)?;
        let radius = self.search.radius();
        self.search
            .reset(NavGrid::from_map(&world.map, radius, CELL, MARGIN));
        self.world = Some(world);
        Ok(())
    }

    fn plan(&mut self, obs: &Observation) -> Twist {
        let Some(world) = self.world.clone() else {
            return Twist::default();
        };
        let step = obs.step as usize;
        self.forecast(&world, step);
        let forecast = std::mem::take(&mut self.forecast);
        let nav = self.search.nav();
        let cycle = self.search.cycle(
            &forecast,
            &*nav,
            obs.pose,
            obs.velocity,
            world.goal_tolerance,
        );
        let decision = self.search.decide(&cycle, &[], step as u64);
        drop(cycle);
        self.forecast = forecast;
        decision.command
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::search::Law;
    use common::future::CrowdFuture;
    use common::kinematics::{Pose2, integrate_arc};
    use common::map::EpisodeMap;

    fn world(crowd: CrowdFuture) -> Arc<WorldFuture> {
        Arc::new(WorldFuture {
            map: EpisodeMap {
                width: 10.0,
                height: 6.0,
                obstacles: vec![],
                start: Pose2::new(1.0, 3.0, 0.0),
                goal: Point2::new(9.0, 3.0),
            },
            crowd,
            goal_tolerance: 0.3,
        })
    }

    /// Drives the planner through the known future with the robot model
    /// alone; the smallest surface gap to the pedestrian, and whether the
    /// goal was reached.
    fn drive(world: Arc<WorldFuture>) -> (f32, bool) {
        drive_with(world, None)
    }

    /// [`drive`] with `foresight` seconds of the future known (all of it
    /// with `None`).
    fn drive_with(world: Arc<WorldFuture>, foresight: Option<f32>) -> (f32, bool) {
        let robot = RobotConfig::default();
        let mut p = match foresight {
            Some(tau) => Clairvoyant::with_foresight(&robot, 0.1, tau),
            None => Clairvoyant::new(&robot, 0.1),
        };
        let map = world.map.clone();
        let start = EpisodeStart {
            world: Some(world.clone()),
            ..EpisodeStart::new(&map, 0.05)
        };
        p.reset(&start).unwrap();
        let mut obs = Observation::empty();
        obs.pose = map.start;
        obs.goal = map.goal;
        let mut gap = f32::INFINITY;
        let s = world.crowd.substeps;
        for step in 0..300u32 {
            obs.step = step;
            let cmd = p.plan(&obs);
            let applied = robot.limits().window(obs.velocity, 0.1).clamp(cmd);
            assert_eq!(applied, cmd, "the command lies in the dynamic window");
            obs.pose = integrate_arc(obs.pose, applied, 0.1);
            obs.velocity = applied;
            for q in world.crowd.row((step as usize + 1) * s) {
                gap = gap.min(q.distance(obs.pose.position()) - robot.radius - 0.25);
            }
            if obs.pose.position().distance(map.goal) <= 0.3 {
                return (gap, true);
            }
        }
        (gap, false)
    }

    /// A pedestrian walking straight down the robot's line towards it at
    /// 1.3 m/s: a robot that drove straight would meet it head on.
    fn head_on() -> Arc<WorldFuture> {
        let rows = 400;
        let positions = (0..=rows)
            .map(|j| Point2::new(9.5 - 1.3 * 0.05 * j as f32, 3.0))
            .collect();
        world(CrowdFuture {
            dt: 0.1,
            substeps: 2,
            radii: vec![0.25],
            positions,
        })
    }

    #[test]
    fn it_steps_aside_from_a_walker_it_knows_is_coming() {
        let (gap, goal) = drive(head_on());
        assert!(goal);
        assert!(gap >= MARGIN * 0.5, "{gap}");
    }

    #[test]
    fn laws_that_share_their_target_score_as_their_own_rollouts() {
        // Three walkers: head-on, crossing, and one standing by the way;
        // the goal within reach of some laws.
        let rows = 400;
        let mut positions = Vec::new();
        for j in 0..=rows {
            let t = 0.05 * j as f32;
            positions.extend([
                Point2::new(6.0 - 1.1 * t, 3.0),
                Point2::new(3.5, 0.5 + 0.9 * t),
                Point2::new(2.6, 3.6),
            ]);
        }
        let mut w = (*world(CrowdFuture {
            dt: 0.1,
            substeps: 2,
            radii: vec![0.25, 0.3, 0.25],
            positions,
        }))
        .clone();
        w.map.goal = Point2::new(3.2, 3.0);
        let robot = RobotConfig::default();
        let mut p = Clairvoyant::new(&robot, 0.1);
        let map = w.map.clone();
        let w = Arc::new(w);
        let start = EpisodeStart {
            world: Some(w.clone()),
            ..EpisodeStart::new(&map, 0.05)
        };
        p.reset(&start).unwrap();
        let (holds, caps) = ([3, 8, 15, 25], [robot.v_max, 0.5 * robot.v_max, 0.0]);
        let (mut ended_early, mut goals, mut compared, mut risky) = (0, 0, 0, 0);
        let nav = p.search.nav();
        for certain in [true, false] {
            for (step, pose, twist) in [
                (0, map.start, Twist::default()),
                (7, Pose2::new(1.4, 2.9, 0.3), Twist::new(0.8, 0.2)),
                (15, Pose2::new(2.0, 3.3, -0.4), Twist::new(1.2, -0.5)),
            ] {
                p.forecast(&w, step);
                // The same walkers as possible futures of probability 0.6.
                let mut forecast = p.forecast.clone();
                if !certain {
                    forecast.clear(p.search.horizon(), 2);
                    for i in 0..p.forecast.agents() {
                        let path = p.forecast.path(i).to_vec();
                        forecast.push(p.forecast.radius(i), 0.6, false, path);
                    }
                }
                let mut search = p.search.clone();
                search.settings.risk_weight = 10.0;
                let cycle = search.cycle(&forecast, &*nav, pose, twist, 0.3);
                for iv in 0..5 {
                    for iw in 0..9 {
                        let target = Twist::new(
                            robot.v_max * iv as f32 / 4.0,
                            robot.w_max * (iw as f32 - 4.0) / 4.0,
                        );
                        search.rollout_holds(&cycle, target, &holds, &caps, |shared, hold, cap| {
                            let law = Law {
                                prefix: &[],
                                target,
                                hold,
                                cap,
                            };
                            let own = search.rollout(&cycle, law, None);
                            assert_eq!(shared, own, "target {target:?} hold {hold} cap {cap}");
                            compared += 1;
                            ended_early += usize::from(own.clear <= hold);
                            goals += usize::from(own.cost.is_finite() && own.cost < 4.0);
                            risky += usize::from(own.risk > 0.0);
                        });
                    }
                }
            }
        }
        assert_eq!(compared, 2 * 3 * 45 * 12);
        // Both ways of ending inside the target's periods were met, and
        // uncertain walkers were met along the way.
        assert!(
            ended_early > 0 && goals > 0 && risky > 0,
            "{ended_early} {goals} {risky}"
        );
    }

    /// A walker that walks along the robot's way, then turns onto it:
    /// the bound with the whole future knows the turn, the bound with
    /// no foresight sees it going straight on; with foresight past the
    /// horizon both forecasts are the truth.
    #[test]
    fn limited_foresight_predicts_at_constant_velocity_beyond_tau() {
        let rows = 400;
        let h = 0.05;
        let positions: Vec<Point2> = (0..=rows)
            .map(|j| {
                let t = h * j as f32;
                if t < 1.0 {
                    Point2::new(5.0 + t, 1.0)
                } else {
                    Point2::new(6.0, 1.0 + (t - 1.0))
                }
            })
            .collect();
        let w = world(CrowdFuture {
            dt: 0.1,
            substeps: 2,
            radii: vec![0.25],
            positions: positions.clone(),
        });
        let robot = RobotConfig::default();
        let map = w.map.clone();
        let start = EpisodeStart {
            world: Some(w.clone()),
            ..EpisodeStart::new(&map, 0.05)
        };
        let mut full = Clairvoyant::new(&robot, 0.1);
        let mut blind = Clairvoyant::with_foresight(&robot, 0.1, 0.0);
        let mut half = Clairvoyant::with_foresight(&robot, 0.1, 0.5);
        let mut long = Clairvoyant::with_foresight(&robot, 0.1, 9.0);
        assert_eq!(long.foresight(), Some(HORIZON_S));
        for p in [&mut full, &mut blind, &mut half, &mut long] {
            p.reset(&start).unwrap();
            p.forecast(&w, 2);
        }
        let j = |t: f32| (t / h).round() as usize;
        // Two steps in (0.2 s): 2 s on, the truth is 1 m up the turn.
        let truth = positions[4 + j(2.0)];
        assert!(full.forecast.at(0, j(2.0)).distance(truth) < 1e-5);
        assert!(long.forecast.at(0, j(2.0)).distance(truth) < 1e-5);
        // No foresight: straight on at 1 m/s along x.
        let straight = blind.forecast.at(0, j(2.0));
        assert!(
            straight.distance(Point2::new(7.2, 1.0)) < 1e-4,
            "{straight:?}"
        );
        // Half a second: the truth to 0.7 s, then on along x.
        assert!(half.forecast.at(0, j(0.5)).distance(positions[4 + j(0.5)]) < 1e-5);
        let on = half.forecast.at(0, j(2.0));
        assert!(on.distance(Point2::new(7.2, 1.0)) < 1e-4, "{on:?}");
        // After the turn, no foresight predicts the new course.
        blind.forecast(&w, 14);
        let after = blind.forecast.at(0, j(1.0));
        assert!(
            after.distance(Point2::new(6.0, 1.4 + 1.0)) < 1e-3,
            "{after:?}"
        );
        assert_eq!(blind.name(), "clairvoyant-tau0");
    }

    #[test]
    fn with_no_foresight_it_still_steps_aside_from_a_straight_walker() {
        let (gap, goal) = drive_with(head_on(), Some(0.0));
        assert!(goal);
        assert!(gap >= MARGIN * 0.5, "{gap}");
    }

    #[test]
    fn with_no_crowd_it_drives_to_the_goal() {
        let w = world(CrowdFuture {
            dt: 0.1,
            substeps: 1,
            radii: vec![],
            positions: vec![],
        });
        let (_, goal) = drive(w);
        assert!(goal);
    }

    #[test]
    fn without_a_future_it_refuses_to_start() {
        let mut p = Clairvoyant::new(&RobotConfig::default(), 0.1);
        let map = EpisodeMap {
            width: 4.0,
            height: 4.0,
            obstacles: vec![],
            start: Pose2::new(1.0, 1.0, 0.0),
            goal: Point2::new(3.0, 3.0),
        };
        assert!(matches!(
            p.reset(&EpisodeStart::new(&map, 0.05)),
            Err(PlanError::NoFuture)
        ));
    }
}
