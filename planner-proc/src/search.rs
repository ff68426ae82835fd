//! The search over control laws that the clairvoyant bound runs
//! ([`crate::clairvoyant`]), over any forecast of the crowd: the bound's
//! (the crowd's true future, or that future known only `tau` seconds ahead
//! and constant velocity beyond) and the hedging planner's (each walker's
//! predicted futures with their probabilities, [`crate::hedge`]).
//!
//! Every control period:
//! - candidates are multi-phase control laws over [`Settings::horizon_s`]:
//!   a prefix of commands (the last cycle's best shifted by one period, or
//!   one the caller proposes, such as a learned policy's trajectory), or a
//!   fixed target `(v, w)` from a grid over the robot's whole limits
//!   (braking and hard acceleration included, not one period's window)
//!   held for one of a few durations; then a pursuit of the static
//!   navigation function's descent (a cost-to-go on a grid, Dijkstra from
//!   the goal) at one of three speed caps (full, half, standing). The
//!   last cycle's best is always among them, so a plan that stayed clear
//!   is kept unless a better one appears ([`Settings::commitment_s`]).
//! - each candidate is rolled out through the robot model (every command
//!   through the dynamic window, as the simulator applies it) and checked
//!   at every one of the forecast's sub-steps: against each forecast agent
//!   (the closest approach of the relative motion over the sub-step) and
//!   against the static world (a lower bound of the distance), with
//!   [`Settings::margin`] to spare.
//! - a contact with the static world, or with an agent the forecast is
//!   certain of, ends the rollout; a contact with an uncertain agent (one
//!   of a walker's possible futures) adds its probability to the
//!   candidate's risk, discounted by how far ahead it lies, once per agent.
//! - the chosen candidate is the one that stays clear longest (all of the
//!   horizon, or to the goal), then the cheapest: the time driven, the
//!   navigation function's time to go from where it ends, a small penalty
//!   for passing agents closer than [`Settings::comfort_gap`], and
//!   [`Settings::risk_weight`] seconds per unit of risk.
//! - where the best still ends within the horizon (or carries more risk
//!   than [`Settings::escape_risk`]), a wider random search of
//!   piecewise-constant targets runs (deterministic: seeded by the step).

use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::sync::Arc;

use common::grid::OccupancyGrid;
use common::kinematics::{Point2, Pose2, Twist, VelocityLimits, integrate_arc, wrap_angle};
use common::map::{EpisodeMap, point_segment_distance};

/// The most agents one forecast holds (a rollout keeps one bit each).
pub const MAX_AGENTS: usize = 256;

/// The most sub-steps per control period a forecast may have.
pub const MAX_SUBSTEPS: usize = 16;

/// The pursuit heads for the point this many cells down the navigation
/// function's descent, at the bound's 5 cm cells (scaled for others).
const LOOKAHEAD_M: f32 = 0.6;

/// The fewest points of a period's arc checked against the static world.
const STATIC_SUBSTEPS: usize = 4;

/// Distances beyond this are stored as this, m: only near ones matter.
const FAR: f32 = 1.0;

/// How the search weighs its candidates; the defaults are the bound's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settings {
    /// How far ahead each candidate is rolled out, s.
    pub horizon_s: f32,
    /// The clearance every check keeps beyond contact, m.
    pub margin: f32,
    /// A new candidate replaces the last cycle's plan only when it is
    /// cheaper by this much, s.
    pub commitment_s: f32,
    /// Passing an agent closer than this surface gap, m, costs a little.
    pub comfort_gap: f32,
    /// Random candidates tried when the regular ones fall short.
    pub escape_samples: usize,
    /// Seconds of cost per unit of risk (a contact with an uncertain
    /// agent, weighted by its probability and discounted).
    pub risk_weight: f32,
    /// A contact `t` seconds ahead counts `exp(-t / risk_decay_s)` of its
    /// probability.
    pub risk_decay_s: f32,
    /// The escape search also runs when the best candidate's risk exceeds
    /// this.
    pub escape_risk: f32,
    /// Score a rollout by the best estimate of its time to the goal along
    /// the second half of it (at each pose: the time to it, the navigation
    /// function's length at full speed from there and the time to reach
    /// full speed, the least of them) instead of at its end: a
    /// pursuit at full speed may overrun the turn into a gap and end
    /// farther from the goal than one that started later, and then waiting
    /// wins every cycle. `false`: at the end (the bound's search).
    pub best_along: bool,
    /// Where the cycle starts closer to the statics than `margin`, the
    /// static checks keep the clearance there less [`HERE_SLACK`]
    /// instead, so a candidate that does not close in stays clear.
    /// `false`: the margin always (the bound's search).
    pub margin_from_here: bool,
}

/// What [`Settings::margin_from_here`] gives up of the clearance now, m.
pub const HERE_SLACK: f32 = 0.002;

impl Default for Settings {
    fn default() -> Self {
        Self {
            horizon_s: 4.0,
            margin: 0.03,
            commitment_s: 1.0,
            comfort_gap: 0.25,
            escape_samples: 600,
            risk_weight: 0.0,
            risk_decay_s: 1.0,
            escape_risk: f32::INFINITY,
            best_along: false,
            margin_from_here: false,
        }
    }
}

/// Where the agents of the crowd will be, as one planning cycle sees it:
/// for each agent (a walker, or one of a walker's possible futures), a
/// position at every sub-step of the horizon, its radius, its probability
/// and whether the forecast is certain of it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Forecast {
    /// Sub-steps per control period (at least 1).
    substeps: usize,
    /// Positions per agent: the horizon's sub-steps and its start.
    rows: usize,
    radii: Vec<f32>,
    weights: Vec<f32>,
    certain: Vec<bool>,
    /// Agent-major: agent `i`'s position at sub-step `j` is at
    /// `i * rows + j`.
    positions: Vec<Point2>,
}

impl Forecast {
    /// An empty forecast of `periods` control periods of `substeps`
    /// sub-steps each (clamped to 1..=[`MAX_SUBSTEPS`]).
    pub fn clear(&mut self, periods: usize, substeps: usize) {
        self.substeps = substeps.clamp(1, MAX_SUBSTEPS);
        self.rows = periods * self.substeps + 1;
        self.radii.clear();
        self.weights.clear();
        self.certain.clear();
        self.positions.clear();
    }

    pub fn substeps(&self) -> usize {
        self.substeps
    }

    /// Positions each agent needs: one per sub-step and the start.
    pub fn rows(&self) -> usize {
        self.rows
    }

    pub fn agents(&self) -> usize {
        self.radii.len()
    }

    pub fn is_full(&self) -> bool {
        self.agents() >= MAX_AGENTS
    }

    /// Adds an agent of `radius` at `positions` (exactly [`Forecast::rows`]
    /// of them; the last repeats if fewer come, a missing agent is
    /// skipped), with probability `weight`; `certain` agents end a
    /// rollout on contact. Returns whether it was added (not past
    /// [`MAX_AGENTS`], positions finite).
    pub fn push(
        &mut self,
        radius: f32,
        weight: f32,
        certain: bool,
        positions: impl IntoIterator<Item = Point2>,
    ) -> bool {
        if self.is_full() || !radius.is_finite() || !weight.is_finite() {
            return false;
        }
        let start = self.positions.len();
        self.positions.extend(positions.into_iter().take(self.rows));
        let got = self.positions.len() - start;
        let finite = self.positions[start..].iter().all(|p| p.is_finite());
        if got == 0 || !finite {
            self.positions.truncate(start);
            return false;
        }
        let last = self.positions[start + got - 1];
        self.positions
            .extend(std::iter::repeat_n(last, self.rows - got));
        self.radii.push(radius.max(0.0));
        self.weights.push(weight.max(0.0));
        self.certain.push(certain);
        true
    }

    /// Agent `i`'s position at sub-step `j` of the horizon.
    #[inline]
    pub fn at(&self, i: usize, j: usize) -> Point2 {
        self.positions[i * self.rows + j.min(self.rows - 1)]
    }

    pub fn radius(&self, i: usize) -> f32 {
        self.radii[i]
    }

    pub fn weight(&self, i: usize) -> f32 {
        self.weights[i]
    }

    pub fn is_certain(&self, i: usize) -> bool {
        self.certain[i]
    }

    /// Agent `i`'s whole forecast path.
    pub fn path(&self, i: usize) -> &[Point2] {
        &self.positions[i * self.rows..(i + 1) * self.rows]
    }
}

/// A lower bound of the distance from a world point to the static world
/// (walls, obstacles, whatever else the planner takes as fixed), and how
/// much it may understate it.
pub trait Statics {
    fn clearance(&self, p: Point2) -> f32;
    /// The bound may understate the true distance by at most this, m.
    fn slack(&self) -> f32;
}

/// A static map on a grid: a lower bound of the distance to walls and
/// obstacles, the cost-to-go to the goal over the cells the robot fits in,
/// and the pursuit's carrot from each cell.
#[derive(Debug, Clone, Default)]
pub struct NavGrid {
    cell: f32,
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

impl NavGrid {
    fn empty(width: f32, height: f32, cell: f32, goal: Point2) -> Self {
        let cols = (width / cell).ceil().max(1.0) as usize;
        let rows = (height / cell).ceil().max(1.0) as usize;
        Self {
            cell,
            cols,
            rows,
            distance: vec![FAR; cols * rows],
            cost: vec![f32::INFINITY; cols * rows],
            carrot: vec![goal; cols * rows],
            goal,
        }
    }

    fn index(&self, p: Point2) -> Option<usize> {
        let (c, r) = ((p.x / self.cell).floor(), (p.y / self.cell).floor());
        (c >= 0.0 && r >= 0.0 && (c as usize) < self.cols && (r as usize) < self.rows)
            .then(|| r as usize * self.cols + c as usize)
    }

    fn center(&self, i: usize) -> Point2 {
        Point2::new(
            ((i % self.cols) as f32 + 0.5) * self.cell,
            ((i / self.cols) as f32 + 0.5) * self.cell,
        )
    }

    /// The lower bound of the distance to walls and obstacles at `p`
    /// (negative off the grid).
    pub fn distance(&self, p: Point2) -> f32 {
        self.index(p).map_or(-1.0, |i| self.distance[i])
    }

    /// The path length to the goal from `p`'s cell, m.
    pub fn cost(&self, p: Point2) -> f32 {
        self.index(p).map_or(f32::INFINITY, |i| self.cost[i])
    }

    /// Where the pursuit heads from `p`.
    pub fn carrot(&self, p: Point2) -> Point2 {
        self.index(p).map_or(self.goal, |i| self.carrot[i])
    }

    pub fn goal(&self) -> Point2 {
        self.goal
    }

    /// The exact map on a grid of `cell` metres (the bound's), for a robot
    /// of `radius`.
    pub fn from_map(map: &EpisodeMap, radius: f32, cell: f32, margin: f32) -> Self {
        let mut g = Self::empty(map.width, map.height, cell, map.goal);
        // The distance is 1-Lipschitz: its value at a cell's centre less
        // half the cell's diagonal bounds it over the whole cell.
        let slack = cell * std::f32::consts::FRAC_1_SQRT_2;
        for i in 0..g.cols * g.rows {
            let d = map.wall_distance(g.center(i));
            g.distance[i] = g.distance[i].min(d - slack);
        }
        for o in &map.obstacles {
            let (c, reach) = (o.pose.position(), o.bound_radius() + FAR + cell);
            let span = |v: f32, n: usize| {
                let lo = ((v - reach) / cell).floor().max(0.0) as usize;
                let hi = (((v + reach) / cell).ceil().max(0.0) as usize).min(n);
                lo..hi
            };
            for r in span(c.y, g.rows) {
                for col in span(c.x, g.cols) {
                    let i = r * g.cols + col;
                    let d = o.distance(g.center(i)) - slack;
                    if d < g.distance[i] {
                        g.distance[i] = d;
                    }
                }
            }
        }
        g.navigation(radius, margin);
        g
    }

    /// The map as a map server gives it, an occupancy grid, for a robot of
    /// `radius` heading for `goal`: each cell's bound is the distance to
    /// the nearest occupied cell's centre less a cell's diagonal (every
    /// wall or obstacle point lies within half a diagonal of an occupied
    /// centre, every point of the cell within half a diagonal of its own).
    pub fn from_occupancy(map: &OccupancyGrid, goal: Point2, radius: f32, margin: f32) -> Self {
        let cell = map.resolution;
        let (width, height) = (map.cols as f32 * cell, map.rows as f32 * cell);
        let mut g = Self::empty(width, height, cell, goal);
        // The field's lower corner on the map's origin, so that its cells
        // are the grid's.
        let half = 0.5 * map.cols.max(map.rows) as f32 * cell;
        let offset = Point2::new(half, half);
        let mut field = crate::field::DistanceField::new(half, cell);
        field.build(
            (0..map.rows)
                .flat_map(|r| (0..map.cols).map(move |c| (c, r)))
                .filter(|&(c, r)| !map.is_free(c, r))
                .map(|(c, r)| {
                    let p = map.center(c, r);
                    Point2::new(p.x - offset.x, p.y - offset.y)
                }),
        );
        let diagonal = cell * std::f32::consts::SQRT_2;
        for i in 0..g.cols * g.rows {
            let p = g.center(i);
            let d = field.distance(Point2::new(p.x - offset.x, p.y - offset.y));
            // Walls bound the map even where the grid leaves them out.
            let wall = p.x.min(width - p.x).min(p.y).min(height - p.y);
            g.distance[i] = (d - diagonal).min(wall - 0.5 * diagonal).min(FAR);
        }
        g.navigation(radius, margin);
        g
    }

    /// Dijkstra from the goal over the cells the robot fits in, then each
    /// cell's carrot down the descent.
    fn navigation(&mut self, radius: f32, margin: f32) {
        // At the cell's centre (the bound plus its slack): the robot's
        // centre may pass through any cell whose centre it fits at.
        let slack = self.cell * std::f32::consts::FRAC_1_SQRT_2;
        let fits = |g: &NavGrid, i: usize| g.distance[i] + slack > radius + 0.01;
        // Cells where the rollouts may refuse the robot (the lower bound
        // not clear by the margin) cost ten times their length: a descent
        // through a gap the rollouts refuse leads the pursuit into it and
        // holds it there, so the gap is taken only when no detour is
        // shorter.
        let tight = |g: &NavGrid, i: usize| g.distance[i] - radius < margin;
        let Some(goal) = self.index(self.goal) else {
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
                    self.cell * std::f32::consts::SQRT_2
                } else {
                    self.cell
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
        let lookahead = ((LOOKAHEAD_M / self.cell).round() as usize).max(1);
        for i in 0..self.cost.len() {
            let mut k = i;
            for _ in 0..lookahead {
                if next[k] == usize::MAX {
                    break;
                }
                k = next[k];
            }
            self.carrot[i] = if k == goal { self.goal } else { self.center(k) };
        }
    }
}

impl Statics for NavGrid {
    fn clearance(&self, p: Point2) -> f32 {
        self.distance(p)
    }

    fn slack(&self) -> f32 {
        // The bound is a cell's value less half its diagonal: within the
        // cell it may understate by a whole diagonal.
        self.cell * std::f32::consts::SQRT_2
    }
}

/// One candidate's control law: `prefix` commands first, then a fixed
/// target for `hold` periods, then the pursuit at speeds up to `cap`.
#[derive(Debug, Clone, Copy)]
pub struct Law<'a> {
    pub prefix: &'a [Twist],
    pub target: Twist,
    pub hold: usize,
    pub cap: f32,
}

impl<'a> Law<'a> {
    /// `prefix`, then the pursuit at up to `cap`.
    pub fn prefixed(prefix: &'a [Twist], cap: f32) -> Self {
        Self {
            prefix,
            target: Twist::default(),
            hold: 0,
            cap,
        }
    }
}

/// What every rollout of one planning cycle starts from.
pub struct Cycle<'a> {
    pub forecast: &'a Forecast,
    pub statics: &'a dyn Statics,
    pub pose: Pose2,
    pub twist: Twist,
    /// Within this distance of the goal, m, the episode ends as reached.
    pub goal_tolerance: f32,
    /// The clearance the static checks keep this cycle, m
    /// ([`Settings::margin_from_here`]).
    pub static_margin: f32,
    /// Per period of the horizon, the agents worth checking
    /// ([`Search::nearby`]).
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
    /// The discounted probability of the uncertain agents met so far.
    risk: f32,
    /// The agents met so far, one bit each.
    met: [u64; MAX_AGENTS / 64],
    /// With [`Settings::best_along`]: the least time to the goal estimated
    /// from the poses so far, s.
    eta: f32,
}

impl Roll {
    fn start(cycle: &Cycle) -> Self {
        Self {
            k: 0,
            pose: cycle.pose,
            twist: cycle.twist,
            penalty: 0.0,
            risk: 0.0,
            met: [0; MAX_AGENTS / 64],
            eta: f32::INFINITY,
        }
    }
}

/// How a candidate fared.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Score {
    /// Periods it stays clear (the horizon's count and one more when it
    /// stays clear throughout or reaches the goal).
    pub clear: usize,
    /// Estimated time to the goal with the comfort penalty and the risk's
    /// cost, s.
    pub cost: f32,
    /// The discounted probability of the uncertain agents it meets.
    pub risk: f32,
}

impl Score {
    pub fn better_than(&self, other: &Score) -> bool {
        self.clear > other.clear || (self.clear == other.clear && self.cost < other.cost)
    }
}

/// Which kind of law a cycle chose.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Chosen {
    /// The last cycle's plan, one period on.
    Kept,
    /// The pursuit alone.
    Pursuit,
    /// A target of the grid, then the pursuit.
    Grid,
    /// One of the caller's prefixes (its index).
    Proposed(usize),
    /// A random escape.
    Escape,
}

/// A cycle's result: the command, what was chosen, its score and the
/// commands of its whole horizon.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    pub command: Twist,
    pub chosen: Chosen,
    pub score: Score,
    pub commands: Vec<Twist>,
}

/// The search; see the module's documentation.
#[derive(Debug, Clone)]
pub struct Search {
    pub settings: Settings,
    limits: VelocityLimits,
    radius: f32,
    dt: f32,
    nav: Arc<NavGrid>,
    /// The best candidate's commands from the last cycle.
    plan: Vec<Twist>,
    /// Its pursuit speed cap.
    plan_cap: f32,
}

impl Search {
    pub fn new(settings: Settings, limits: VelocityLimits, radius: f32, dt: f32) -> Self {
        Self {
            settings,
            limits,
            radius,
            dt,
            nav: Arc::new(NavGrid::default()),
            plan: Vec::new(),
            plan_cap: limits.v_max,
        }
    }

    /// A new episode on `nav`: the last plan dropped.
    pub fn reset(&mut self, nav: NavGrid) {
        self.nav = Arc::new(nav);
        self.plan.clear();
        self.plan_cap = self.limits.v_max;
    }

    /// The navigation grid (shared: a cycle may check against it while
    /// the search decides).
    pub fn nav(&self) -> Arc<NavGrid> {
        self.nav.clone()
    }

    pub fn radius(&self) -> f32 {
        self.radius
    }

    pub fn limits(&self) -> VelocityLimits {
        self.limits
    }

    pub fn dt(&self) -> f32 {
        self.dt
    }

    /// Control periods in the horizon.
    pub fn horizon(&self) -> usize {
        (self.settings.horizon_s / self.dt).round().max(1.0) as usize
    }

    /// A cycle from `pose` moving at `twist` against `forecast` and
    /// `statics`.
    pub fn cycle<'a>(
        &self,
        forecast: &'a Forecast,
        statics: &'a dyn Statics,
        pose: Pose2,
        twist: Twist,
        goal_tolerance: f32,
    ) -> Cycle<'a> {
        let margin = self.settings.margin;
        let static_margin = if self.settings.margin_from_here {
            let here = statics.clearance(pose.position()) - self.radius;
            margin.min((here - HERE_SLACK).max(0.0))
        } else {
            margin
        };
        Cycle {
            static_margin,
            nearby: self.nearby(forecast, pose),
            forecast,
            statics,
            pose,
            twist,
            goal_tolerance,
        }
    }

    /// For each period of the horizon, the agents some candidate from
    /// `pose` could come within a metre of (beyond contact) at the
    /// period's start. The robot is then at most `v_max` times the elapsed
    /// time from `pose`; an agent farther than that and a metre and a
    /// period's closing (robot and walker each well under half a metre a
    /// period) can neither touch it within the period nor pass closer than
    /// the comfort gap, so leaving it out of every rollout changes no
    /// score.
    fn nearby(&self, forecast: &Forecast, pose: Pose2) -> Vec<Vec<usize>> {
        let s = forecast.substeps();
        (0..self.horizon())
            .map(|k| {
                let reach = self.limits.v_max * k as f32 * self.dt + 1.0;
                (0..forecast.agents())
                    .filter(|&i| {
                        pose.position().distance(forecast.at(i, k * s))
                            - (self.radius + forecast.radius(i))
                            <= reach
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
        let carrot = self.nav.carrot(pose.position());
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
    pub fn rollout(&self, cycle: &Cycle, law: Law, mut out: Option<&mut Vec<Twist>>) -> Score {
        let mut roll = Roll::start(cycle);
        while roll.k < self.horizon() {
            let cmd = self.command(&law, &roll);
            if let Some(score) = self.advance(cycle, &mut roll, cmd, out.as_deref_mut()) {
                return score;
            }
        }
        self.finish(&roll)
    }

    /// The grid's laws for one `target`: each hold of `holds` (ascending)
    /// and each cap of `caps`, scored in that order by `each`. They share
    /// the target's periods up to their hold, rolled out once: the same
    /// scores as a [`Search::rollout`] of each, with a third fewer
    /// periods simulated.
    pub(crate) fn rollout_holds(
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
                    self.finish(&roll)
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
        let k = roll.k;
        let (pose, twist) = (roll.pose, roll.twist);
        let forecast = cycle.forecast;
        let s = forecast.substeps();
        let h = self.dt / s as f32;
        let r = self.radius;
        let margin = self.settings.margin;
        let applied = self.limits.window(twist, self.dt).clamp(cmd);
        if let Some(o) = out {
            o.push(applied);
        }
        let row0 = k * s;
        let end = integrate_arc(pose, applied, self.dt);
        let contact_at = Some(Score {
            clear: k,
            cost: f32::INFINITY,
            risk: roll.risk,
        });
        // The period's sub-step positions, worked out only when something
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
        // Within a period the robot moves at most |v| dt: where the bound
        // at the period's start clears that, its slack and the margin, no
        // sub-step can touch.
        let statics = cycle.statics;
        let travel = applied.v.abs() * self.dt;
        let static_margin = cycle.static_margin;
        if statics.clearance(pose.position()) - r < static_margin + travel + statics.slack() {
            // At the forecast's sub-steps, and at least every quarter
            // period: a period's arc is up to 12 cm long.
            let n = s.max(STATIC_SUBSTEPS);
            let hit = (1..=n).any(|m| {
                let p = integrate_arc(pose, applied, m as f32 * self.dt / n as f32).position();
                statics.clearance(p) - r < static_margin
            });
            if hit {
                return contact_at;
            }
        }
        let comfort = self.settings.comfort_gap;
        // The worst of the agents' weighted comfort penalties this period.
        let mut discomfort: f32 = 0.0;
        for &i in &cycle.nearby[k] {
            let contact = r + forecast.radius(i);
            // More than a metre apart at the period's start, they are more
            // than half a metre apart at its end (each moves well under a
            // quarter): no contact, and a gap wider than the comfort gap.
            if pose.position().distance(forecast.at(i, row0)) - contact > 1.0 {
                continue;
            }
            let (word, bit) = (i / 64, 1u64 << (i % 64));
            if roll.met[word] & bit != 0 {
                continue;
            }
            positions(&mut at);
            let mut gap_min = f32::INFINITY;
            for m in 1..=s {
                let (a, b) = (forecast.at(i, row0 + m - 1), forecast.at(i, row0 + m));
                let rel0 = Point2::new(at[m - 1].x - a.x, at[m - 1].y - a.y);
                let rel1 = Point2::new(at[m].x - b.x, at[m].y - b.y);
                let d = point_segment_distance(Point2::default(), rel0, rel1) - contact;
                if d < margin {
                    if forecast.is_certain(i) {
                        return contact_at;
                    }
                    let ahead = (k as f32 + m as f32 / s as f32) * self.dt;
                    roll.risk +=
                        forecast.weight(i) * (-ahead / self.settings.risk_decay_s.max(1e-3)).exp();
                    roll.met[word] |= bit;
                    gap_min = f32::INFINITY;
                    break;
                }
                gap_min = gap_min.min(d);
            }
            if gap_min < comfort {
                discomfort = discomfort.max(forecast.weight(i).min(1.0) * (comfort - gap_min));
            }
        }
        roll.k += 1;
        roll.pose = end;
        roll.twist = applied;
        if self.settings.best_along && 2 * roll.k >= self.horizon() {
            roll.eta = roll.eta.min(self.eta(roll));
        }
        if discomfort > 0.0 {
            roll.penalty += 2.0 * discomfort / comfort * self.dt;
        }
        (end.position().distance(self.nav.goal()) <= cycle.goal_tolerance).then(|| Score {
            clear: self.horizon() + 1,
            cost: roll.k as f32 * self.dt + roll.penalty + self.risk_cost(roll.risk),
            risk: roll.risk,
        })
    }

    fn risk_cost(&self, risk: f32) -> f32 {
        if risk > 0.0 {
            self.settings.risk_weight * risk
        } else {
            0.0
        }
    }

    /// The score of a rollout clear through the horizon: the time driven,
    /// the navigation function's time to go from where it ends, the
    /// comfort penalty and the risk's cost.
    fn finish(&self, roll: &Roll) -> Score {
        let horizon = self.horizon();
        let v_max = self.limits.v_max.max(1e-3);
        let eta = if self.settings.best_along {
            roll.eta.min(self.eta(roll))
        } else {
            horizon as f32 * self.dt + self.to_go(roll.pose) / v_max
        };
        Score {
            clear: horizon + 1,
            cost: eta + roll.penalty + self.risk_cost(roll.risk),
            risk: roll.risk,
        }
    }

    /// The time to the goal estimated from where `roll` is now: the time
    /// so far, the navigation function's length at full speed, and the
    /// time to reach full speed from the speed now.
    fn eta(&self, roll: &Roll) -> f32 {
        let l = &self.limits;
        let v_max = l.v_max.max(1e-3);
        roll.k as f32 * self.dt
            + self.to_go(roll.pose) / v_max
            + (v_max - roll.twist.v).max(0.0) / l.acc_v.max(1e-3)
    }

    /// The navigation function's path length to the goal from `pose`, m.
    fn to_go(&self, pose: Pose2) -> f32 {
        let to_go = self.nav.cost(pose.position());
        if to_go.is_finite() {
            to_go
        } else {
            // Off the navigation function (squeezed against an obstacle):
            // the straight line, and a second per metre more.
            2.0 * pose.position().distance(self.nav.goal())
        }
    }

    /// The cycle's search: the last plan shifted, the pursuit, the grid
    /// of targets, each of `proposed` (a prefix of commands, then the
    /// pursuit at its cap), and where they fall short the escape; the
    /// best one's first command, and its plan kept for the next cycle.
    /// `step` seeds the escape's random targets.
    pub fn decide(&mut self, cycle: &Cycle, proposed: &[Law], step: u64) -> Decision {
        self.decide_valued(cycle, proposed, step, None)
    }

    /// [`Search::decide`], and with `value` the finalists ranked again by
    /// a learned value of their first command ([`Value`]).
    pub fn decide_valued(
        &mut self,
        cycle: &Cycle,
        proposed: &[Law],
        step: u64,
        value: Option<Value>,
    ) -> Decision {
        let l = self.limits;
        let holds = [3, 8, 15, 25];
        let caps = [l.v_max, 0.5 * l.v_max, 0.0];
        let mut best: Option<(Score, Law, Chosen)> = None;
        // Every candidate, for the value's second ranking.
        let mut all: Option<Vec<(Score, Law, Chosen)>> = value.as_ref().map(|_| Vec::new());
        fn consider<'a>(
            score: Score,
            law: Law<'a>,
            chosen: Chosen,
            best: &mut Option<(Score, Law<'a>, Chosen)>,
            all: &mut Option<Vec<(Score, Law<'a>, Chosen)>>,
        ) {
            if let Some(all) = all {
                all.push((score, law, chosen));
            }
            if best.as_ref().is_none_or(|(b, _, _)| score.better_than(b)) {
                *best = Some((score, law, chosen));
            }
        }
        // The last cycle's plan, one period on.
        let shifted: Vec<Twist> = self.plan.iter().skip(1).copied().collect();
        if !shifted.is_empty() {
            let law = Law::prefixed(&shifted, self.plan_cap);
            let mut score = self.rollout(cycle, law, None);
            // Commitment: another candidate must be better by a margin,
            // or two near-equal ones alternate and the robot dithers.
            score.cost -= self.settings.commitment_s;
            consider(score, law, Chosen::Kept, &mut best, &mut all);
        }
        for &cap in &caps {
            let law = Law::prefixed(&[], cap);
            consider(
                self.rollout(cycle, law, None),
                law,
                Chosen::Pursuit,
                &mut best,
                &mut all,
            );
        }
        for iv in 0..5 {
            let v = l.v_max * iv as f32 / 4.0;
            for iw in 0..9 {
                let w = l.w_max * (iw as f32 - 4.0) / 4.0;
                let target = Twist::new(v, w);
                self.rollout_holds(cycle, target, &holds, &caps, |score, hold, cap| {
                    let law = Law {
                        prefix: &[],
                        target,
                        hold,
                        cap,
                    };
                    consider(score, law, Chosen::Grid, &mut best, &mut all);
                });
            }
        }
        for (j, law) in proposed.iter().enumerate() {
            consider(
                self.rollout(cycle, *law, None),
                *law,
                Chosen::Proposed(j),
                &mut best,
                &mut all,
            );
        }
        // Cornered within the horizon, or at risk: a wider, random search
        // of piecewise-constant targets (deterministic: seeded by the
        // step).
        let mut escape: Vec<Twist> = Vec::new();
        if best.is_some_and(|(b, _, _)| {
            b.clear <= self.horizon() || b.risk > self.settings.escape_risk
        }) {
            let mut state = 0x9E37_79B9_7F4A_7C15u64 ^ step.wrapping_mul(0xBF58_476D_1CE4_E5B9);
            let mut uniform = || {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                (state >> 40) as f32 / (1u64 << 24) as f32
            };
            let mut buf = Vec::with_capacity(self.horizon());
            let mut found: Option<(Score, f32)> = None;
            for _ in 0..self.settings.escape_samples {
                buf.clear();
                while buf.len() < self.horizon() {
                    let target = Twist::new(l.v_max * uniform(), l.w_max * (2.0 * uniform() - 1.0));
                    let len = 3 + (uniform() * 12.0) as usize;
                    buf.extend(std::iter::repeat_n(target, len));
                }
                buf.truncate(self.horizon());
                let cap = if uniform() < 0.5 { 0.0 } else { l.v_max };
                let score = self.rollout(cycle, Law::prefixed(&buf, cap), None);
                let current = found.map_or(best.map(|b| b.0), |f| Some(f.0));
                if current.is_none_or(|b| score.better_than(&b)) {
                    found = Some((score, cap));
                    escape.clone_from(&buf);
                }
            }
            if let Some((score, cap)) = found {
                best = Some((score, Law::prefixed(&escape, cap), Chosen::Escape));
                if let Some(all) = all.as_mut() {
                    all.push((score, Law::prefixed(&escape, cap), Chosen::Escape));
                }
            }
        }
        if let (Some(v), Some(all), Some(b)) = (value, all, best) {
            best = Some(self.revalue(cycle, v, all, b));
        }
        let Some((score, law, chosen)) = best else {
            return Decision {
                command: Twist::default(),
                chosen: Chosen::Pursuit,
                score: Score {
                    clear: 0,
                    cost: f32::INFINITY,
                    risk: 0.0,
                },
                commands: Vec::new(),
            };
        };
        let mut commands = Vec::with_capacity(self.horizon());
        self.rollout(cycle, law, Some(&mut commands));
        self.plan_cap = law.cap;
        self.plan.clone_from(&commands);
        Decision {
            command: commands.first().copied().unwrap_or_default(),
            chosen,
            score,
            commands,
        }
    }

    /// The finalists (as clear as `best`, the `value.candidates` cheapest)
    /// ranked again: each pays `value.weight` seconds times how far its
    /// first command's value falls below the best of theirs, min-max
    /// normalised over them. Where the values cannot be had (or are not
    /// finite), `best` stands.
    fn revalue<'a>(
        &self,
        cycle: &Cycle,
        value: Value,
        mut all: Vec<(Score, Law<'a>, Chosen)>,
        best: (Score, Law<'a>, Chosen),
    ) -> (Score, Law<'a>, Chosen) {
        all.retain(|(s, _, _)| s.clear == best.0.clear && s.cost.is_finite());
        all.sort_by(|a, b| a.0.cost.total_cmp(&b.0.cost));
        all.truncate(value.candidates);
        if all.len() < 2 || value.weight <= 0.0 {
            return best;
        }
        let window = self.limits.window(cycle.twist, self.dt);
        let start = Roll::start(cycle);
        let first: Vec<Twist> = all
            .iter()
            .map(|(_, law, _)| window.clamp(self.command(law, &start)))
            .collect();
        let Some(q) = (value.of)(&first).filter(|q| q.len() == first.len()) else {
            return best;
        };
        if !q.iter().all(|x| x.is_finite()) {
            return best;
        }
        let (lo, hi) = q
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &x| {
                (lo.min(x), hi.max(x))
            });
        let span = (hi - lo).max(1e-6);
        let priced = |i: usize| all[i].0.cost + value.weight * (hi - q[i]) / span;
        let i = (0..all.len())
            .min_by(|&a, &b| priced(a).total_cmp(&priced(b)))
            .unwrap_or(0);
        all[i]
    }
}

/// A learned value for [`Search::decide_valued`]: the values of first
/// commands (the critic's Q(s, a) of each in the policy's window
/// coordinates, say), their weight in seconds, and how many of the
/// cheapest candidates are ranked again.
pub struct Value<'v> {
    pub weight: f32,
    pub candidates: usize,
    pub of: ValueOf<'v>,
}

/// The values of first commands, `None` where there are none.
pub type ValueOf<'v> = &'v mut dyn FnMut(&[Twist]) -> Option<Vec<f32>>;

#[cfg(test)]
mod tests {
    use super::*;

    /// A static world given by its exact clearance (no slack).
    struct Exact(fn(Point2) -> f32);

    impl Statics for Exact {
        fn clearance(&self, p: Point2) -> f32 {
            (self.0)(p)
        }
        fn slack(&self) -> f32 {
            0.0
        }
    }

    /// A search of `settings` over `nav` (the default robot, 0.2 m, 0.1
    /// s), and an empty forecast over its horizon.
    fn searching(settings: Settings, nav: &NavGrid) -> (Search, Forecast) {
        let limits = common::config::RobotConfig::default().limits();
        let mut search = Search::new(settings, limits, 0.2, 0.1);
        search.reset(nav.clone());
        let mut forecast = Forecast::default();
        forecast.clear(search.horizon(), 1);
        (search, forecast)
    }

    #[test]
    fn a_forecast_pads_short_paths_and_refuses_what_it_cannot_hold() {
        let mut f = Forecast::default();
        f.clear(2, 2);
        assert_eq!(f.rows(), 5);
        assert!(f.push(
            0.3,
            1.0,
            true,
            [Point2::new(1.0, 0.0), Point2::new(2.0, 0.0)]
        ));
        assert_eq!(f.at(0, 4), Point2::new(2.0, 0.0));
        assert!(!f.push(0.3, 1.0, true, [Point2::new(f32::NAN, 0.0)]));
        assert!(!f.push(0.3, 1.0, true, std::iter::empty()));
        assert!(!f.push(f32::NAN, 1.0, true, [Point2::default()]));
        assert_eq!(f.agents(), 1);
        for _ in 1..MAX_AGENTS {
            assert!(f.push(0.3, 0.5, false, [Point2::default()]));
        }
        assert!(f.is_full());
        assert!(!f.push(0.3, 0.5, false, [Point2::default()]));
    }

    /// A robot already inside the margin of a wall: with
    /// `margin_from_here`, driving along the wall (closing in on nothing)
    /// stays clear; without it every candidate is in contact at once.
    #[test]
    fn inside_the_margin_only_closing_in_counts_with_margin_from_here() {
        let map = EpisodeMap {
            width: 6.0,
            height: 4.0,
            obstacles: vec![],
            start: Pose2::new(1.0, 0.23, 0.0),
            goal: Point2::new(5.0, 0.5),
        };
        let nav = NavGrid::from_map(&map, 0.2, 0.05, 0.05);
        let along = [Twist::new(0.3, 0.0); 40];
        let towards = [Twist::new(0.3, -0.3); 40];
        let mut scores = Vec::new();
        for from_here in [false, true] {
            let settings = Settings {
                margin: 0.05,
                margin_from_here: from_here,
                ..Settings::default()
            };
            let (search, forecast) = searching(settings, &nav);
            // The wall at y = 0, exactly.
            let wall = Exact(|p| p.y);
            let cycle = search.cycle(&forecast, &wall, map.start, Twist::default(), 0.2);
            let clear = |prefix: &[Twist]| {
                search
                    .rollout(&cycle, Law::prefixed(prefix, 0.0), None)
                    .clear
            };
            scores.push((clear(&along), clear(&towards)));
        }
        let (without, with) = (scores[0], scores[1]);
        assert_eq!(without, (0, 0), "inside the margin, all in contact");
        assert!(with.0 > 10, "along the wall: {with:?}");
        assert!(with.1 < with.0, "into the wall: {with:?}");
    }

    /// A map with one box, and a robot of 0.2 m: the occupancy grid's
    /// bound never exceeds the exact distance, and both navigation
    /// functions lead round the box.
    /// The critic's second ranking moves the choice among finalists as
    /// clear as the best, towards the first command it values, and never
    /// to a less clear one; without values (or with a weight of 0) the
    /// choice is [`Search::decide`]'s.
    #[test]
    fn a_learned_value_reranks_only_the_finalists() {
        // An open room, the goal 4 m ahead: many candidates stay clear.
        let map = EpisodeMap {
            width: 8.0,
            height: 6.0,
            obstacles: vec![],
            start: Pose2::new(2.0, 3.0, 0.0),
            goal: Point2::new(6.0, 3.0),
        };
        let nav = NavGrid::from_map(&map, 0.2, 0.05, 0.05);
        let decide = |value: Option<(f32, ValueOf)>| {
            let (mut search, forecast) = searching(Settings::default(), &nav);
            let start = Twist::new(0.3, 0.0);
            let cycle = search.cycle(&forecast, &Exact(|_| 10.0), map.start, start, 0.2);
            let value = value.map(|(weight, of)| Value {
                weight,
                candidates: 16,
                of,
            });
            search.decide_valued(&cycle, &[], 0, value)
        };
        let plain = decide(None);
        // A value that prefers turning left over everything else.
        let mut left = |first: &[Twist]| Some(first.iter().map(|c| c.w).collect());
        let turned = decide(Some((100.0, &mut left)));
        assert!(
            turned.command.w > plain.command.w,
            "{:?} against {:?}",
            turned.command,
            plain.command
        );
        assert_eq!(turned.score.clear, plain.score.clear);
        let mut left = |first: &[Twist]| Some(first.iter().map(|c| c.w).collect());
        assert_eq!(decide(Some((0.0, &mut left))), plain, "no weight");
        let mut none = |_: &[Twist]| None;
        assert_eq!(decide(Some((100.0, &mut none))), plain, "no values");
        let mut nan = |first: &[Twist]| Some(vec![f32::NAN; first.len()]);
        assert_eq!(decide(Some((100.0, &mut nan))), plain, "not finite");
        let mut short = |_: &[Twist]| Some(vec![1.0]);
        assert_eq!(decide(Some((100.0, &mut short))), plain, "too few");

        // A wall 0.6 m ahead: whatever the value, no candidate that meets
        // it earlier than the best is taken.
        let (mut search, forecast) = searching(Settings::default(), &nav);
        let wall = Exact(|p| 2.6 - p.x);
        let cycle = search.cycle(&forecast, &wall, map.start, Twist::new(0.5, 0.0), 0.2);
        let best = search.clone().decide(&cycle, &[], 0);
        // Full speed ahead is what this value wants most.
        let mut ahead = |first: &[Twist]| Some(first.iter().map(|c| c.v).collect());
        let v = Value {
            weight: 1000.0,
            candidates: 1000,
            of: &mut ahead,
        };
        let valued = search.decide_valued(&cycle, &[], 0, Some(v));
        assert_eq!(valued.score.clear, best.score.clear, "{valued:?}");
    }

    #[test]
    fn the_occupancy_grids_bound_stays_below_the_true_distance() {
        use common::map::{MapObstacle, ObstacleShape};
        let map = EpisodeMap {
            width: 6.0,
            height: 4.0,
            obstacles: vec![MapObstacle {
                pose: Pose2::new(3.0, 2.0, 0.4),
                shape: ObstacleShape::Box {
                    half_extents: Point2::new(0.5, 0.8),
                },
            }],
            start: Pose2::new(1.0, 2.0, 0.0),
            goal: Point2::new(5.0, 2.0),
        };
        let occupancy = map.occupancy(0.1);
        let grid = NavGrid::from_occupancy(&occupancy, map.goal, 0.2, 0.03);
        let exact = NavGrid::from_map(&map, 0.2, 0.05, 0.03);
        let mut below = 0;
        for i in 0..60 {
            for j in 0..40 {
                let p = Point2::new(0.05 + 0.1 * i as f32, 0.05 + 0.1 * j as f32);
                let truth = map
                    .obstacles
                    .iter()
                    .map(|o| o.distance(p))
                    .fold(map.wall_distance(p), f32::min);
                let bound = grid.clearance(p);
                assert!(bound <= truth + 1e-4, "{p:?}: {bound} > {truth}");
                if truth < FAR {
                    assert!(
                        truth - bound <= 2.0 * grid.slack() + 1e-3,
                        "{p:?}: {bound} vs {truth}"
                    );
                    below += 1;
                }
            }
        }
        assert!(below > 100);
        for g in [&grid, &exact] {
            let c = g.cost(map.start.position());
            // Round the box: longer than the straight line's 4 m.
            assert!(c.is_finite() && c > 4.05 && c < 6.0, "{c}");
        }
    }
}
