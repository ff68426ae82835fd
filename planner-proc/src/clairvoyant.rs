//! The clairvoyant reference: a bound, not a planner to deploy.
//!
//! Where the pedestrians do not see the robot, their whole future on a seed
//! is fixed, and the simulator can replay it ([`common::future`]). This
//! planner is handed that future and the exact static map, and searches
//! the robot's controls against them: whatever it still collides with, no
//! planner driving the same robot could have avoided *by this search*,
//! so its collision count per room is an estimate from above of the
//! unavoidable ones (the floor printed beside the benchmark's tables).
//!
//! It drives the same robot as every other planner: each command goes
//! through the dynamic window of the robot's limits (as the simulator
//! applies it) and is integrated along the same arcs, once per control
//! period. It sees no more than the world's future: the map, the goal, and
//! where each pedestrian will be at each of the crowd's sub-steps.
//!
//! The search, every control period:
//! - candidates are two-phase control laws over a horizon of
//!   [`HORIZON_S`]: first a fixed target `(v, w)` from a grid over the
//!   robot's limits, held for one of a few durations; then a pursuit of
//!   the static navigation function's descent (a cost-to-go over the
//!   exact map, Dijkstra on a 5 cm grid) at one of three speed caps
//!   (full, half, standing). The previous cycle's best, shifted by one
//!   period, is always among them, so a plan that stayed clear of the
//!   known future is kept unless a better one appears.
//! - each candidate is rolled out through the robot model and checked at
//!   every one of the crowd's sub-steps: against each pedestrian (the
//!   closest approach of the relative motion over the sub-step) and
//!   against the static map (a lower bound of the distance), with
//!   [`MARGIN`] to spare for the simulator's finer checks;
//! - the chosen candidate is the one that stays clear longest (all of the
//!   horizon, or to the goal), then the one with the least estimated time
//!   to the goal, with a small penalty for passing pedestrians closer than
//!   [`COMFORT_GAP`].

use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::sync::Arc;

use common::config::RobotConfig;
use common::future::WorldFuture;
use common::graph::Observation;
use common::kinematics::{Point2, Pose2, Twist, VelocityLimits, integrate_arc, wrap_angle};
use common::map::point_segment_distance;

use crate::{EpisodeStart, PlanError, Planner};

/// How far ahead each candidate is rolled out, s.
pub const HORIZON_S: f32 = 4.0;

/// The clearance every check keeps beyond contact, m: the simulator
/// measures the robot's arc in finer chords than the sub-steps here.
pub const MARGIN: f32 = 0.03;

/// A new candidate replaces the last cycle's plan only when its estimated
/// time to the goal is shorter by this much, s.
pub const COMMITMENT_S: f32 = 1.0;

/// Random candidates tried when every regular one collides within the
/// horizon.
const ESCAPE_SAMPLES: usize = 600;

/// Passing a pedestrian closer than this surface gap, m, costs a little.
pub const COMFORT_GAP: f32 = 0.25;

/// The most crowd sub-steps per control period the search follows (more
/// are rejected at reset).
const MAX_SUBSTEPS: usize = 16;

/// The static grid's cell, m.
const CELL: f32 = 0.05;

/// Distances beyond this are stored as this, m: only near ones matter.
const FAR: f32 = 1.0;

/// The pursuit heads for the point this many cells down the navigation
/// function's descent.
const LOOKAHEAD_CELLS: usize = 12;

/// The reference planner; see the module's documentation.
pub struct Clairvoyant {
    limits: VelocityLimits,
    radius: f32,
    dt: f32,
    world: Option<Arc<WorldFuture>>,
    grid: Grid,
    /// The best candidate's commands from the last cycle.
    plan: Vec<Twist>,
    /// Its pursuit speed cap.
    plan_cap: f32,
}

/// The exact map on a grid: a lower bound of the distance to walls and
/// obstacles, the cost-to-go to the goal, and the pursuit's carrot.
#[derive(Debug, Default)]
struct Grid {
    cols: usize,
    rows: usize,
    /// A lower bound of the distance from anywhere in the cell to the
    /// nearest wall or obstacle, at most [`FAR`].
    distance: Vec<f32>,
    /// Path length from the cell to the goal, m (infinite where the robot
    /// does not fit or cannot reach).
    cost: Vec<f32>,
    /// Where the pursuit heads from the cell.
    carrot: Vec<Point2>,
    goal: Point2,
}

impl Grid {
    fn cell(&self, p: Point2) -> Option<usize> {
        let (c, r) = ((p.x / CELL).floor(), (p.y / CELL).floor());
        (c >= 0.0 && r >= 0.0 && (c as usize) < self.cols && (r as usize) < self.rows)
            .then(|| r as usize * self.cols + c as usize)
    }

    fn center(&self, i: usize) -> Point2 {
        Point2::new(
            ((i % self.cols) as f32 + 0.5) * CELL,
            ((i / self.cols) as f32 + 0.5) * CELL,
        )
    }

    fn distance(&self, p: Point2) -> f32 {
        self.cell(p).map_or(-1.0, |i| self.distance[i])
    }

    fn cost(&self, p: Point2) -> f32 {
        self.cell(p).map_or(f32::INFINITY, |i| self.cost[i])
    }

    fn build(world: &WorldFuture, radius: f32) -> Self {
        let map = &world.map;
        let cols = (map.width / CELL).ceil().max(1.0) as usize;
        let rows = (map.height / CELL).ceil().max(1.0) as usize;
        let mut g = Grid {
            cols,
            rows,
            distance: vec![FAR; cols * rows],
            cost: vec![f32::INFINITY; cols * rows],
            carrot: vec![map.goal; cols * rows],
            goal: map.goal,
        };
        // The distance is 1-Lipschitz: its value at a cell's centre less
        // half the cell's diagonal bounds it over the whole cell.
        let slack = CELL * std::f32::consts::FRAC_1_SQRT_2;
        for i in 0..cols * rows {
            let d = map.wall_distance(g.center(i));
            g.distance[i] = g.distance[i].min(d - slack);
        }
        for o in &map.obstacles {
            let (c, reach) = (o.pose.position(), o.bound_radius() + FAR + CELL);
            let span = |v: f32, n: usize| {
                let lo = ((v - reach) / CELL).floor().max(0.0) as usize;
                let hi = (((v + reach) / CELL).ceil().max(0.0) as usize).min(n);
                lo..hi
            };
            for r in span(c.y, rows) {
                for col in span(c.x, cols) {
                    let i = r * cols + col;
                    let d = o.distance(g.center(i)) - slack;
                    if d < g.distance[i] {
                        g.distance[i] = d;
                    }
                }
            }
        }
        g.navigation(radius);
        g
    }

    /// Dijkstra from the goal over the cells the robot fits in, then each
    /// cell's carrot down the descent.
    fn navigation(&mut self, radius: f32) {
        // At the cell's centre (the bound plus its slack): the robot's
        // centre may pass through any cell whose centre it fits at.
        let slack = CELL * std::f32::consts::FRAC_1_SQRT_2;
        let fits = |g: &Grid, i: usize| g.distance[i] + slack > radius + 0.01;
        // Cells where the rollouts may refuse the robot (the lower bound
        // not clear by the margin) cost ten times their length: a descent
        // through a gap the rollouts refuse leads the pursuit into it and
        // holds it there, so the gap is taken only when no detour is
        // shorter.
        let tight = |g: &Grid, i: usize| g.distance[i] - radius < MARGIN;
        let Some(goal) = self.cell(self.goal) else {
            return;
        };
        let mut heap = BinaryHeap::new();
        self.cost[goal] = 0.0;
        heap.push(Reverse((0u32, goal)));
        let (cols, rows) = (self.cols as i64, self.rows as i64);
        let mut next = vec![usize::MAX; self.cost.len()];
        while let Some(Reverse((bits, i))) = heap.pop() {
            let d = f32::from_bits(bits);
            if d > self.cost[i] {
                continue;
            }
            let (c, r) = ((i as i64) % cols, (i as i64) / cols);
            for (dc, dr) in [
                (-1, 0),
                (1, 0),
                (0, -1),
                (0, 1),
                (-1, -1),
                (-1, 1),
                (1, -1),
                (1, 1),
            ] {
                let (nc, nr) = (c + dc, r + dr);
                if nc < 0 || nr < 0 || nc >= cols || nr >= rows {
                    continue;
                }
                let j = (nr * cols + nc) as usize;
                if !fits(self, j) {
                    continue;
                }
                let step = if dc != 0 && dr != 0 {
                    CELL * std::f32::consts::SQRT_2
                } else {
                    CELL
                } * if tight(self, j) { 10.0 } else { 1.0 };
                let nd = d + step;
                if nd < self.cost[j] {
                    self.cost[j] = nd;
                    next[j] = i;
                    // Non-negative floats order as their bits.
                    heap.push(Reverse((nd.to_bits(), j)));
                }
            }
        }
        for i in 0..self.cost.len() {
            let mut k = i;
            for _ in 0..LOOKAHEAD_CELLS {
                if next[k] == usize::MAX {
                    break;
                }
                k = next[k];
            }
            self.carrot[i] = if k == goal { self.goal } else { self.center(k) };
        }
    }
}

/// One candidate's control law: `prefix` commands first, then a fixed
/// target for `hold` periods, then the pursuit at speeds up to `cap`.
#[derive(Debug, Clone, Copy)]
struct Law<'a> {
    prefix: &'a [Twist],
    target: Twist,
    hold: usize,
    cap: f32,
}

/// What every rollout of one planning cycle starts from.
struct Cycle<'a> {
    world: &'a WorldFuture,
    /// The episode's step now.
    step: usize,
    pose: Pose2,
    twist: Twist,
    /// Per step of the horizon, the pedestrians worth checking
    /// ([`Clairvoyant::nearby`]).
    nearby: Vec<Vec<usize>>,
}

/// A rollout under way: its state after `k` periods.
#[derive(Debug, Clone, Copy)]
struct Roll {
    k: usize,
    pose: Pose2,
    twist: Twist,
    /// The comfort penalty so far, s.
    penalty: f32,
}

impl Roll {
    fn start(cycle: &Cycle) -> Self {
        Self {
            k: 0,
            pose: cycle.pose,
            twist: cycle.twist,
            penalty: 0.0,
        }
    }
}

/// How a candidate fared.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Score {
    /// Periods it stays clear (the horizon's count and one more when it
    /// stays clear throughout or reaches the goal).
    clear: usize,
    /// Estimated time to the goal with the comfort penalty, s.
    cost: f32,
}

impl Score {
    fn better_than(&self, other: &Score) -> bool {
        self.clear > other.clear || (self.clear == other.clear && self.cost < other.cost)
    }
}

impl Clairvoyant {
    pub fn new(robot: &RobotConfig, dt: f32) -> Self {
        Self {
            limits: robot.limits(),
            radius: robot.radius,
            dt,
            world: None,
            grid: Grid::default(),
            plan: Vec::new(),
            plan_cap: robot.v_max,
        }
    }

    fn horizon(&self) -> usize {
        (HORIZON_S / self.dt).round().max(1.0) as usize
    }

    /// For each step of the horizon, the pedestrians some candidate from
    /// `pose` could come within a metre of (beyond contact) at the step's
    /// start. The robot is then at most `v_max` times the elapsed time from
    /// `pose`; a pedestrian farther than that and a metre and a step's
    /// closing (robot and pedestrian each well under half a metre a
    /// period) can neither touch it within the step nor pass closer than
    /// [`COMFORT_GAP`], so leaving it out of every rollout changes no
    /// score.
    fn nearby(&self, world: &WorldFuture, step: usize, pose: Pose2) -> Vec<Vec<usize>> {
        let crowd = &world.crowd;
        let s = crowd.substeps.max(1);
        (0..self.horizon())
            .map(|k| {
                let reach = self.limits.v_max * k as f32 * self.dt + 1.0;
                let row = crowd.row((step + k) * s);
                (0..crowd.pedestrians())
                    .filter(|&i| {
                        pose.position().distance(row[i]) - (self.radius + crowd.radii[i]) <= reach
                    })
                    .collect()
            })
            .collect()
    }

    /// The pursuit's command from `pose`, turning at `w` now, at speeds
    /// up to `cap`. With the carrot nearly behind, it keeps turning the
    /// way it turns (else the bearing's sign flips about pi and it
    /// dithers).
    fn pursue(&self, pose: Pose2, w: f32, cap: f32) -> Twist {
        let carrot = self
            .grid
            .cell(pose.position())
            .map_or(self.grid.goal, |i| self.grid.carrot[i]);
        let to = Point2::new(carrot.x - pose.x, carrot.y - pose.y);
        let mut bearing = wrap_angle(to.y.atan2(to.x) - pose.theta);
        if bearing.abs() > 2.5 && w * bearing < 0.0 {
            bearing -= std::f32::consts::TAU.copysign(bearing);
        }
        let v = cap * bearing.cos().max(0.0).powi(2);
        Twist::new(
            v,
            (2.5 * bearing).clamp(-self.limits.w_max, self.limits.w_max),
        )
    }

    /// The command `law` gives after `roll.k` periods.
    fn command(&self, law: &Law, roll: &Roll) -> Twist {
        let k = roll.k;
        if k < law.prefix.len() {
            law.prefix[k]
        } else if k < law.prefix.len() + law.hold {
            law.target
        } else {
            self.pursue(roll.pose, roll.twist.w, law.cap)
        }
    }

    /// Rolls `law` out from the cycle's pose and velocity; with `out`,
    /// keeps the commands applied.
    fn rollout(&self, cycle: &Cycle, law: Law, mut out: Option<&mut Vec<Twist>>) -> Score {
        let mut roll = Roll::start(cycle);
        while roll.k < self.horizon() {
            let cmd = self.command(&law, &roll);
            if let Some(score) = self.advance(cycle, &mut roll, cmd, out.as_deref_mut()) {
                return score;
            }
        }
        self.finish(cycle, &roll)
    }

    /// The grid's laws for one `target`: each hold of `holds` (ascending)
    /// and each cap of `caps`, scored in that order by `each`. They share
    /// the target's periods up to their hold, rolled out once: the same
    /// scores as a [`Clairvoyant::rollout`] of each, with a third fewer
    /// periods simulated.
    fn rollout_holds(
        &self,
        cycle: &Cycle,
        target: Twist,
        holds: &[usize],
        caps: &[f32],
        mut each: impl FnMut(Score, usize, f32),
    ) {
        let horizon = self.horizon();
        let mut shared = Roll::start(cycle);
        // Where the target alone ends the rollout (a contact or the goal).
        let mut ended: Option<Score> = None;
        for &hold in holds {
            while ended.is_none() && shared.k < hold.min(horizon) {
                ended = self.advance(cycle, &mut shared, target, None);
            }
            for &cap in caps {
                let score = ended.unwrap_or_else(|| {
                    let mut roll = shared;
                    while roll.k < horizon {
                        let cmd = self.pursue(roll.pose, roll.twist.w, cap);
                        if let Some(score) = self.advance(cycle, &mut roll, cmd, None) {
                            return score;
                        }
                    }
                    self.finish(cycle, &roll)
                });
                each(score, hold, cap);
            }
        }
    }

    /// One period of a rollout under `cmd` (through the dynamic window,
    /// kept in `out`): the final score where it ends the rollout, with a
    /// contact or at the goal.
    fn advance(
        &self,
        cycle: &Cycle,
        roll: &mut Roll,
        cmd: Twist,
        out: Option<&mut Vec<Twist>>,
    ) -> Option<Score> {
        let (world, k) = (cycle.world, roll.k);
        let (pose, twist) = (roll.pose, roll.twist);
        let crowd = &world.crowd;
        let s = crowd.substeps.max(1);
        let h = self.dt / s as f32;
        let r = self.radius;
        let applied = self.limits.window(twist, self.dt).clamp(cmd);
        if let Some(o) = out {
            o.push(applied);
        }
        let row0 = (cycle.step + k) * s;
        let end = integrate_arc(pose, applied, self.dt);
        let contact_at = Some(Score {
            clear: k,
            cost: f32::INFINITY,
        });
        // The step's sub-step positions, worked out only when something
        // is near enough to matter.
        let mut at: [Point2; MAX_SUBSTEPS + 1] = [Point2::default(); MAX_SUBSTEPS + 1];
        let mut known = false;
        let mut positions = |at: &mut [Point2; MAX_SUBSTEPS + 1]| {
            if !known {
                at[0] = pose.position();
                for (m, a) in at.iter_mut().enumerate().take(s + 1).skip(1) {
                    *a = integrate_arc(pose, applied, m as f32 * h).position();
                }
                known = true;
            }
        };
        // Within a step the robot moves at most v_max dt, a pedestrian
        // far less than a metre.
        let travel = applied.v.abs() * self.dt;
        if self.grid.distance(pose.position()) - r < MARGIN + travel + CELL {
            positions(&mut at);
            if at[1..=s]
                .iter()
                .any(|&p| self.grid.distance(p) - r < MARGIN)
            {
                return contact_at;
            }
        }
        let mut gap_min = f32::INFINITY;
        let first = crowd.row(row0);
        for &i in &cycle.nearby[k] {
            let contact = r + crowd.radii[i];
            // More than a metre apart at the period's start, they are more
            // than half a metre apart at its end (each moves well under a
            // quarter): no contact, and a gap wider than COMFORT_GAP.
            if pose.position().distance(first[i]) - contact > 1.0 {
                continue;
            }
            positions(&mut at);
            for m in 1..=s {
                let (a, b) = (crowd.row(row0 + m - 1)[i], crowd.row(row0 + m)[i]);
                let rel0 = Point2::new(at[m - 1].x - a.x, at[m - 1].y - a.y);
                let rel1 = Point2::new(at[m].x - b.x, at[m].y - b.y);
                let d = point_segment_distance(Point2::default(), rel0, rel1) - contact;
                if d < MARGIN {
                    return contact_at;
                }
                gap_min = gap_min.min(d);
            }
        }
        roll.k += 1;
        roll.pose = end;
        roll.twist = applied;
        if gap_min < COMFORT_GAP {
            roll.penalty += 2.0 * (COMFORT_GAP - gap_min) / COMFORT_GAP * self.dt;
        }
        (end.position().distance(world.map.goal) <= world.goal_tolerance).then_some(Score {
            clear: self.horizon() + 1,
            cost: roll.k as f32 * self.dt + roll.penalty,
        })
    }

    /// The score of a rollout clear through the horizon: the time driven,
    /// the navigation function's time to go from where it ends, and the
    /// comfort penalty.
    fn finish(&self, cycle: &Cycle, roll: &Roll) -> Score {
        let world = cycle.world;
        let horizon = self.horizon();
        let v_max = self.limits.v_max.max(1e-3);
        let pose = roll.pose;
        let to_go = self.grid.cost(pose.position());
        let to_go = if to_go.is_finite() {
            to_go
        } else {
            // Off the navigation function (squeezed against an obstacle):
            // the straight line, and a second per metre more.
            2.0 * pose.position().distance(world.map.goal)
        };
        Score {
            clear: horizon + 1,
            cost: horizon as f32 * self.dt + to_go / v_max + roll.penalty,
        }
    }
}

impl Planner for Clairvoyant {
    fn name(&self) -> &str {
        "clairvoyant"
    }

    fn wants_future(&self) -> bool {
        true
    }

    fn reset(&mut self, episode: &EpisodeStart) -> Result<(), PlanError> {
        let world = episode
            .world
            .clone()
            .filter(|w| (1..=MAX_SUBSTEPS).contains(&w.crowd.substeps))
            .ok_or(PlanError::NoFuture)?;
        self.grid = Grid::build(&world, self.radius);
        self.world = Some(world);
        self.plan.clear();
        Ok(())
    }

    fn plan(&mut self, obs: &Observation) -> Twist {
        let Some(world) = self.world.clone() else {
            return Twist::default();
        };
        let step = obs.step as usize;
        let (pose, twist) = (obs.pose, obs.velocity);
        let l = self.limits;
        let holds = [3, 8, 15, 25];
        let caps = [l.v_max, 0.5 * l.v_max, 0.0];
        let cycle = Cycle {
            world: &world,
            step,
            pose,
            twist,
            nearby: self.nearby(&world, step, pose),
        };
        let mut best: Option<(Score, Law)> = None;
        fn consider<'a>(score: Score, law: Law<'a>, best: &mut Option<(Score, Law<'a>)>) {
            if best.as_ref().is_none_or(|(b, _)| score.better_than(b)) {
                *best = Some((score, law));
            }
        }
        // The last cycle's plan, one period on.
        let shifted: Vec<Twist> = self.plan.iter().skip(1).copied().collect();
        if !shifted.is_empty() {
            let law = Law {
                prefix: &shifted,
                target: Twist::default(),
                hold: 0,
                cap: self.plan_cap,
            };
            let mut score = self.rollout(&cycle, law, None);
            // Commitment: another candidate must be better by a margin,
            // or two near-equal ones alternate and the robot dithers.
            score.cost -= COMMITMENT_S;
            consider(score, law, &mut best);
        }
        for &cap in &caps {
            let law = Law {
                prefix: &[],
                target: Twist::default(),
                hold: 0,
                cap,
            };
            consider(self.rollout(&cycle, law, None), law, &mut best);
        }
        for iv in 0..5 {
            let v = l.v_max * iv as f32 / 4.0;
            for iw in 0..9 {
                let w = l.w_max * (iw as f32 - 4.0) / 4.0;
                let target = Twist::new(v, w);
                self.rollout_holds(&cycle, target, &holds, &caps, |score, hold, cap| {
                    let law = Law {
                        prefix: &[],
                        target,
                        hold,
                        cap,
                    };
                    consider(score, law, &mut best);
                });
            }
        }
        // Cornered within the horizon: a wider, random search of
        // piecewise-constant targets (deterministic: seeded by the step).
        let mut escape: Vec<Twist> = Vec::new();
        if best.is_some_and(|(b, _)| b.clear <= self.horizon()) {
            let mut state =
                0x9E37_79B9_7F4A_7C15u64 ^ (step as u64).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            let mut uniform = || {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                (state >> 40) as f32 / (1u64 << 24) as f32
            };
            let mut buf = Vec::with_capacity(self.horizon());
            let mut found: Option<(Score, f32)> = None;
            for _ in 0..ESCAPE_SAMPLES {
                buf.clear();
                while buf.len() < self.horizon() {
                    let target = Twist::new(l.v_max * uniform(), l.w_max * (2.0 * uniform() - 1.0));
                    let len = 3 + (uniform() * 12.0) as usize;
                    buf.extend(std::iter::repeat_n(target, len));
                }
                buf.truncate(self.horizon());
                let cap = if uniform() < 0.5 { 0.0 } else { l.v_max };
                let law = Law {
                    prefix: &buf,
                    target: Twist::default(),
                    hold: 0,
                    cap,
                };
                let score = self.rollout(&cycle, law, None);
                let current = found.map_or(best.map(|b| b.0), |f| Some(f.0));
                if current.is_none_or(|b| score.better_than(&b)) {
                    found = Some((score, cap));
                    escape.clone_from(&buf);
                }
            }
            if let Some((score, cap)) = found {
                best = Some((
                    score,
                    Law {
                        prefix: &escape,
                        target: Twist::default(),
                        hold: 0,
                        cap,
                    },
                ));
            }
        }
        let Some((_, law)) = best else {
            return Twist::default();
        };
        let mut commands = Vec::with_capacity(self.horizon());
        self.rollout(&cycle, law, Some(&mut commands));
        self.plan_cap = law.cap;
        let first = commands.first().copied().unwrap_or_default();
        self.plan = commands;
        first
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::future::CrowdFuture;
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
        let robot = RobotConfig::default();
        let mut p = Clairvoyant::new(&robot, 0.1);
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

    #[test]
    fn it_steps_aside_from_a_walker_it_knows_is_coming() {
        // A pedestrian walks straight down the robot's line towards it at
        // 1.3 m/s; a robot that drove straight would meet it head on.
        let rows = 400;
        let positions = (0..=rows)
            .map(|j| Point2::new(9.5 - 1.3 * 0.05 * j as f32, 3.0))
            .collect();
        let w = world(CrowdFuture {
            dt: 0.1,
            substeps: 2,
            radii: vec![0.25],
            positions,
        });
        let (gap, goal) = drive(w);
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
        let (mut ended_early, mut goals, mut compared) = (0, 0, 0);
        for (step, pose, twist) in [
            (0, map.start, Twist::default()),
            (7, Pose2::new(1.4, 2.9, 0.3), Twist::new(0.8, 0.2)),
            (15, Pose2::new(2.0, 3.3, -0.4), Twist::new(1.2, -0.5)),
        ] {
            let cycle = Cycle {
                world: &w,
                step,
                pose,
                twist,
                nearby: p.nearby(&w, step, pose),
            };
            for iv in 0..5 {
                for iw in 0..9 {
                    let target = Twist::new(
                        robot.v_max * iv as f32 / 4.0,
                        robot.w_max * (iw as f32 - 4.0) / 4.0,
                    );
                    p.rollout_holds(&cycle, target, &holds, &caps, |shared, hold, cap| {
                        let law = Law {
                            prefix: &[],
                            target,
                            hold,
                            cap,
                        };
                        let own = p.rollout(&cycle, law, None);
                        assert_eq!(shared, own, "target {target:?} hold {hold} cap {cap}");
                        compared += 1;
                        ended_early += usize::from(own.clear <= hold);
                        goals += usize::from(own.cost.is_finite() && own.cost < 4.0);
                    });
                }
            }
        }
        assert_eq!(compared, 3 * 45 * 12);
        // Both ways of ending inside the target's periods were met.
        assert!(ended_early > 0 && goals > 0, "{ended_early} {goals}");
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
