//! The Timed Elastic Band, after teb_local_planner (Rösmann et al.).
//!
//! A band of poses `p_0 .. p_{n-1}` and time intervals `dT_0 .. dT_{n-2}`
//! from the robot (fixed) to a carrot on the global path (fixed), optimised
//! each cycle by Levenberg-Marquardt over weighted squared penalties:
//!
//! - velocity: `v_i = |p_{i+1} - p_i| / dT_i` (signed by the heading) within
//!   `[0, v_max]`, `w_i = (th_{i+1} - th_i) / dT_i` within `±w_max`;
//! - acceleration between segments, and from the robot's current velocity
//!   into the first one, within `±acc_v`, `±acc_w`;
//! - non-holonomic kinematics: `(cos th_i + cos th_{i+1}) dy - (sin th_i +
//!   sin th_{i+1}) dx = 0` (the two poses lie on a common arc), and driving
//!   forward only;
//! - clearance to the nearest scan point at least `radius +
//!   min_obstacle_dist`;
//! - clearance to each detected pedestrian, predicted at constant velocity
//!   to the pose's time `t_i = sum dT_k`;
//! - time optimality (`dT_i` itself);
//! - following the path (distance from each pose to the global path).
//!
//! Penalties on bounds use teb's `penaltyBoundToInterval` with a small
//! epsilon. The band is resized automatically (a pose inserted where
//! `dT > dt_ref + hysteresis`, removed where `dT < dt_ref - hysteresis`)
//! and warm-started from the previous cycle. The first segment gives the
//! command.
//!
//! The solver is our own small Levenberg-Marquardt: each residual
//! depends on a handful of variables, its Jacobian block is taken by finite
//! differences on those alone, the normal equations are accumulated block
//! by block into a banded matrix (each pose's coordinates beside its time
//! interval) and solved by a banded Cholesky ([`crate::banded`]).

use common::config::RobotConfig;
use common::graph::Observation;
use common::kinematics::{Point2, Pose2, Twist, VelocityLimits, wrap_angle};
use common::planner_config::{PathConfig, PedestrianSource, PlannerConfig, TebConfig};

use crate::banded::SymBanded;
use crate::field::PointIndex;
use crate::global::Route;
use crate::{Candidate, CandidateKind, Deliberation, EpisodeStart, PlanError, Planner};

/// Penalty margin inside the bounds (teb's `penalty_epsilon`).
const EPSILON: f64 = 0.05;
/// Smallest time interval the optimiser may set, s.
const MIN_DT: f64 = 0.01;

#[derive(Debug, Clone)]
pub struct Teb {
    pub cfg: TebConfig,
    pub path_cfg: PathConfig,
    pub pedestrian_source: PedestrianSource,
    pub radius: f32,
    pub limits: VelocityLimits,
    pub control_dt: f32,
    route: Option<Route>,
    /// The bands in the world frame, kept between cycles, the one
    /// executed last first.
    bands: Vec<Band>,
    /// Cost after each accepted iteration of the last cycle, of the band
    /// executed.
    pub cost_history: Vec<f64>,
}

/// One timed elastic band, world frame.
#[derive(Debug, Clone, Default)]
struct Band {
    poses: Vec<Pose2>,
    dts: Vec<f32>,
    /// Its cost after this cycle's optimisation.
    cost: f64,
    history: Vec<f64>,
    /// Whether its first poses passed the feasibility check.
    feasible: bool,
}

/// Everything the residuals need that does not change within a cycle.
struct Problem<'a> {
    cfg: &'a TebConfig,
    radius: f64,
    limits: VelocityLimits,
    v_now: f64,
    w_now: f64,
    n: usize,
    /// Scan points near the band, robot frame, indexed for the nearest
    /// within the clearance the penalty asks for.
    points: &'a PointIndex,
    /// Pedestrians: position, velocity (robot frame), radius.
    peds: &'a [(Point2, Point2, f32)],
    /// The global path ahead, robot frame.
    path: &'a [Point2],
    /// Pose times at the start of the iteration.
    times: Vec<f64>,
}

#[derive(Debug, Clone, Copy)]
enum Factor {
    Velocity(usize),
    Acceleration(usize),
    StartAcceleration,
    Kinematics(usize),
    Obstacle(usize),
    /// Clearance of the midpoint of segment `i`, so a long segment cannot
    /// step over a thin obstacle.
    ObstacleMid(usize),
    Pedestrian(usize, usize),
    Time(usize),
    Path(usize),
}

impl Factor {
    /// Whether its residuals are penalties, zero inside their bounds and
    /// growing outside (`max(0, ..)`), so zero residuals have no gradient
    /// (the finite differences would find none but within 1e-6 of a
    /// bound).
    fn is_penalty(self) -> bool {
        match self {
            Factor::Velocity(_)
            | Factor::Acceleration(_)
            | Factor::StartAcceleration
            | Factor::Obstacle(_)
            | Factor::ObstacleMid(_)
            | Factor::Pedestrian(..) => true,
            Factor::Kinematics(_) | Factor::Time(_) | Factor::Path(_) => false,
        }
    }
}

/// Wraps an angle into (-pi, pi] in f64 (the f32 version would round the
/// finite-difference steps away).
fn wrap(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let r = (a + PI).rem_euclid(TAU) - PI;
    if r <= -PI { r + TAU } else { r }
}

fn bound(x: f64, lo: f64, hi: f64) -> f64 {
    if x < lo + EPSILON {
        lo + EPSILON - x
    } else if x > hi - EPSILON {
        x - hi + EPSILON
    } else {
        0.0
    }
}

impl Problem<'_> {
    fn pose(&self, x: &[f64], i: usize) -> (f64, f64, f64) {
        (x[3 * i], x[3 * i + 1], x[3 * i + 2])
    }

    fn dt(&self, x: &[f64], i: usize) -> f64 {
        x[3 * self.n + i].max(MIN_DT)
    }

    /// Signed linear and angular velocity of segment `i`.
    fn segment_velocity(&self, x: &[f64], i: usize) -> (f64, f64) {
        let (x0, y0, t0) = self.pose(x, i);
        let (x1, y1, t1) = self.pose(x, i + 1);
        let (dx, dy) = (x1 - x0, y1 - y0);
        let dt = self.dt(x, i);
        let forward = dx * t0.cos() + dy * t0.sin();
        // sqrt, not hypot: glibc's hypot is several times slower, and these
        // lengths are far from overflow.
        let v = (dx * dx + dy * dy)
            .sqrt()
            .copysign(if forward >= 0.0 { 1.0 } else { -1.0 })
            / dt;
        let w = wrap(t1 - t0) / dt;
        (v, w)
    }

    fn vars(&self, f: Factor, out: &mut Vec<usize>) {
        out.clear();
        let pose = |out: &mut Vec<usize>, i: usize| out.extend([3 * i, 3 * i + 1, 3 * i + 2]);
        let dt = |i: usize| 3 * self.n + i;
        match f {
            Factor::Velocity(i) | Factor::Kinematics(i) => {
                pose(out, i);
                pose(out, i + 1);
                out.push(dt(i));
            }
            Factor::Acceleration(i) => {
                pose(out, i);
                pose(out, i + 1);
                pose(out, i + 2);
                out.extend([dt(i), dt(i + 1)]);
            }
            Factor::StartAcceleration => {
                pose(out, 0);
                pose(out, 1);
                out.push(dt(0));
            }
            Factor::Obstacle(i) | Factor::Pedestrian(i, _) | Factor::Path(i) => {
                out.extend([3 * i, 3 * i + 1])
            }
            Factor::ObstacleMid(i) => out.extend([3 * i, 3 * i + 1, 3 * i + 3, 3 * i + 4]),
            Factor::Time(i) => out.push(dt(i)),
        }
    }

    /// The factor's weighted residuals.
    fn residuals(&self, f: Factor, x: &[f64], out: &mut Vec<f64>) {
        out.clear();
        let c = self.cfg;
        let w = |weight: f32| (weight as f64).sqrt();
        let l = &self.limits;
        match f {
            Factor::Velocity(i) => {
                let (v, om) = self.segment_velocity(x, i);
                out.push(w(c.weight_max_vel) * bound(v, -EPSILON, l.v_max as f64));
                out.push(w(c.weight_max_vel) * bound(om, -l.w_max as f64, l.w_max as f64));
            }
            Factor::Acceleration(i) => {
                let (v0, w0) = self.segment_velocity(x, i);
                let (v1, w1) = self.segment_velocity(x, i + 1);
                let t = 0.5 * (self.dt(x, i) + self.dt(x, i + 1));
                out.push(w(c.weight_acc) * bound((v1 - v0) / t, -l.acc_v as f64, l.acc_v as f64));
                out.push(w(c.weight_acc) * bound((w1 - w0) / t, -l.acc_w as f64, l.acc_w as f64));
            }
            Factor::StartAcceleration => {
                let (v0, w0) = self.segment_velocity(x, 0);
                let t = self.dt(x, 0);
                out.push(
                    w(c.weight_acc) * bound((v0 - self.v_now) / t, -l.acc_v as f64, l.acc_v as f64),
                );
                out.push(
                    w(c.weight_acc) * bound((w0 - self.w_now) / t, -l.acc_w as f64, l.acc_w as f64),
                );
            }
            Factor::Kinematics(i) => {
                let (x0, y0, t0) = self.pose(x, i);
                let (x1, y1, t1) = self.pose(x, i + 1);
                let (dx, dy) = (x1 - x0, y1 - y0);
                out.push(
                    w(c.weight_kinematics_nh)
                        * ((t0.cos() + t1.cos()) * dy - (t0.sin() + t1.sin()) * dx),
                );
                let forward = dx * t0.cos() + dy * t0.sin();
                out.push(w(c.weight_kinematics_forward) * (-forward).max(0.0));
            }
            Factor::Obstacle(_) | Factor::ObstacleMid(_) => {
                let (px, py) = match f {
                    Factor::Obstacle(i) => (x[3 * i], x[3 * i + 1]),
                    Factor::ObstacleMid(i) => (
                        0.5 * (x[3 * i] + x[3 * i + 3]),
                        0.5 * (x[3 * i + 1] + x[3 * i + 4]),
                    ),
                    _ => unreachable!("matched above"),
                };
                let d = self.points.nearest_within(px, py);
                let need = self.radius + c.min_obstacle_dist as f64;
                out.push(w(c.weight_obstacle) * (need - d).max(0.0));
            }
            Factor::Pedestrian(i, j) => {
                let (px, py, _) = self.pose(x, i);
                let (q, v, r) = self.peds[j];
                let t = self.times[i];
                let (qx, qy) = (q.x as f64 + v.x as f64 * t, q.y as f64 + v.y as f64 * t);
                let (ex, ey) = (px - qx, py - qy);
                let d = (ex * ex + ey * ey).sqrt();
                let need = self.radius + r as f64 + c.min_obstacle_dist as f64;
                out.push(w(c.weight_dynamic_obstacle) * (need - d).max(0.0));
            }
            Factor::Time(i) => out.push(w(c.weight_optimaltime) * self.dt(x, i)),
            Factor::Path(i) => {
                let (px, py, _) = self.pose(x, i);
                let d = self
                    .path
                    .iter()
                    .map(|q| {
                        let (ex, ey) = (px - q.x as f64, py - q.y as f64);
                        ex * ex + ey * ey
                    })
                    .fold(f64::INFINITY, f64::min)
                    .sqrt();
                out.push(w(c.weight_viapoint) * if d.is_finite() { d } else { 0.0 });
            }
        }
    }

    fn factors(&self) -> Vec<Factor> {
        let n = self.n;
        let mut f = Vec::with_capacity(8 * n);
        f.push(Factor::StartAcceleration);
        for i in 0..n - 1 {
            f.extend([
                Factor::Velocity(i),
                Factor::Kinematics(i),
                Factor::Time(i),
                Factor::ObstacleMid(i),
            ]);
        }
        for i in 0..n.saturating_sub(2) {
            f.push(Factor::Acceleration(i));
        }
        for i in 1..n - 1 {
            f.extend([Factor::Obstacle(i), Factor::Path(i)]);
            f.extend((0..self.peds.len()).map(|j| Factor::Pedestrian(i, j)));
        }
        f
    }

    fn cost(&self, factors: &[Factor], x: &[f64], buf: &mut Vec<f64>) -> f64 {
        factors
            .iter()
            .map(|&f| {
                self.residuals(f, x, buf);
                buf.iter().map(|r| r * r).sum::<f64>()
            })
            .sum()
    }
}

impl Teb {
    pub fn new(robot: &RobotConfig, control_dt: f32, cfg: &PlannerConfig) -> Self {
        Self {
            cfg: cfg.teb.clone(),
            path_cfg: cfg.path.clone(),
            pedestrian_source: cfg.pedestrians,
            radius: robot.radius,
            limits: robot.limits(),
            control_dt,
            route: None,
            bands: Vec::new(),
            cost_history: Vec::new(),
        }
    }

    /// The band executed last, world frame (empty before the first cycle
    /// and after a fallback).
    pub fn band(&self) -> (&[Pose2], &[f32]) {
        self.bands
            .first()
            .map_or((&[][..], &[][..]), |b| (&b.poses[..], &b.dts[..]))
    }

    /// How many bands, in distinct homotopy classes, the last cycle kept.
    pub fn bands(&self) -> usize {
        self.bands.len()
    }

    /// Where the band ends: on the global path (or towards the goal), with
    /// the path's direction there.
    fn band_goal(&self, obs: &Observation) -> Pose2 {
        let here = obs.pose.position();
        let (goal, before) = match &self.route {
            Some(r) => {
                let g = r.path.carrot(here, self.cfg.goal_lookahead);
                let b = r
                    .path
                    .carrot(here, (self.cfg.goal_lookahead - 0.3).max(0.0));
                (g, b)
            }
            None => (obs.goal, here),
        };
        let dir = if goal.distance(before) > 1e-3 {
            (goal.y - before.y).atan2(goal.x - before.x)
        } else {
            (goal.y - here.y).atan2(goal.x - here.x)
        };
        Pose2::new(goal.x, goal.y, dir)
    }

    /// A fresh band along the global path to `goal` (the straight line
    /// without a path), poses `0.6 v_max dt_ref` apart.
    fn init_band(&self, start: Pose2, goal: Pose2) -> Band {
        let mut along = Vec::new();
        if let Some(r) = &self.route {
            let length = self.cfg.goal_lookahead;
            r.path.resample(
                start.position(),
                length,
                0.6 * self.limits.v_max * self.cfg.dt_ref,
                &mut along,
            );
        }
        if along.len() >= 3 && along.len() <= self.cfg.max_samples {
            // Interior poses at the path points, each facing the next.
            let interior: Vec<Point2> = along[1..along.len() - 1].to_vec();
            return self.band_through(start, &interior, goal);
        }
        self.band_through(start, &[], goal)
    }

    /// A band from `start` through `via` (in order) to `goal` along straight
    /// segments, poses about `0.6 v_max dt_ref` apart, each interior one
    /// facing the next.
    fn band_through(&self, start: Pose2, via: &[Point2], goal: Pose2) -> Band {
        let step = 0.6 * self.limits.v_max * self.cfg.dt_ref;
        let mut corners = vec![start.position()];
        corners.extend_from_slice(via);
        corners.push(goal.position());
        let mut points = vec![start.position()];
        for w in corners.windows(2) {
            let d = w[0].distance(w[1]);
            let k = ((d / step).ceil() as usize).max(1);
            for j in 1..=k {
                let t = j as f32 / k as f32;
                points.push(Point2::new(
                    w[0].x + t * (w[1].x - w[0].x),
                    w[0].y + t * (w[1].y - w[0].y),
                ));
            }
        }
        points.dedup_by(|a, b| a.distance(*b) < 1e-4);
        // Within the sample limits: thin out evenly, or split the longest
        // segment until there are enough.
        while points.len() > self.cfg.max_samples.max(2) {
            let i = (1..points.len() - 1)
                .step_by(2)
                .next()
                .expect("more than two points");
            points.remove(i);
        }
        while points.len() < self.cfg.min_samples.max(2) {
            let (i, _) = points
                .windows(2)
                .enumerate()
                .max_by(|a, b| a.1[0].distance(a.1[1]).total_cmp(&b.1[0].distance(b.1[1])))
                .expect("two points");
            let (a, b) = (points[i], points[i + 1]);
            points.insert(i + 1, Point2::new(0.5 * (a.x + b.x), 0.5 * (a.y + b.y)));
        }
        let n = points.len();
        let mut poses = Vec::with_capacity(n);
        poses.push(start);
        for k in 1..n - 1 {
            let (a, b) = (points[k], points[k + 1]);
            poses.push(Pose2::new(a.x, a.y, (b.y - a.y).atan2(b.x - a.x)));
        }
        poses.push(goal);
        let dts = poses
            .windows(2)
            .map(|w| {
                (w[0].position().distance(w[1].position()) / (0.6 * self.limits.v_max))
                    .max(MIN_DT as f32)
            })
            .collect();
        Band {
            poses,
            dts,
            ..Band::default()
        }
    }

    /// Moves a previous band onto the robot's new pose and goal: drops the
    /// poses already passed and pins both ends. `false` when the band is
    /// broken or the goal has jumped, and it is to be dropped.
    fn warm_start(band: &mut Band, start: Pose2, goal: Pose2) -> bool {
        let broken = band
            .poses
            .iter()
            .any(|p| !(p.x.is_finite() && p.y.is_finite() && p.theta.is_finite()))
            || band.dts.iter().any(|d| !d.is_finite());
        let jumped = band
            .poses
            .last()
            .is_none_or(|g| g.position().distance(goal.position()) > 1.0);
        if band.poses.len() < 2 || broken || jumped {
            return false;
        }
        let here = start.position();
        let nearest = band
            .poses
            .iter()
            .enumerate()
            .min_by(|a, b| {
                a.1.position()
                    .distance(here)
                    .total_cmp(&b.1.position().distance(here))
            })
            .map_or(0, |(i, _)| i);
        let drop = nearest.min(band.poses.len() - 2);
        band.poses.drain(..drop);
        band.dts.drain(..drop);
        band.poses[0] = start;
        *band.poses.last_mut().expect("two poses") = goal;
        true
    }

    /// Inserts poses where intervals are long and removes them where short.
    fn resize(&self, band: &mut Band) {
        let (hi, lo) = (
            self.cfg.dt_ref + self.cfg.dt_hysteresis,
            self.cfg.dt_ref - self.cfg.dt_hysteresis,
        );
        let (poses, dts) = (&mut band.poses, &mut band.dts);
        for _ in 0..100 {
            let mut changed = false;
            let mut i = 0;
            while i < dts.len() {
                if dts[i] > hi && poses.len() < self.cfg.max_samples {
                    let (a, b) = (poses[i], poses[i + 1]);
                    let mid = Pose2::new(
                        0.5 * (a.x + b.x),
                        0.5 * (a.y + b.y),
                        a.theta + 0.5 * wrap_angle(b.theta - a.theta),
                    );
                    let half = 0.5 * dts[i];
                    poses.insert(i + 1, mid);
                    dts[i] = half;
                    dts.insert(i + 1, half);
                    changed = true;
                    i += 2;
                } else if dts[i] < lo && poses.len() > self.cfg.min_samples && i + 2 < poses.len() {
                    // Remove pose i + 1, merging its two intervals.
                    let merged = dts[i] + dts[i + 1];
                    poses.remove(i + 1);
                    dts.remove(i + 1);
                    dts[i] = merged;
                    changed = true;
                    i += 1;
                } else {
                    i += 1;
                }
            }
            if !changed {
                break;
            }
        }
    }

    /// The bands to optimise this cycle: last cycle's, warm-started, then
    /// a fresh one along the global path and one on either side of each
    /// obstacle near the way, each kept only if its homotopy class is new,
    /// at most `max_bands` (teb_local_planner's exploration of homotopy
    /// classes, with our simpler generator: a detour via-point beside each
    /// obstacle instead of a roadmap).
    fn candidate_bands(&mut self, frame: Pose2, goal: Pose2, obstacles: &[(Point2, f32)]) {
        let mut bands = std::mem::take(&mut self.bands);
        bands.retain_mut(|b| Self::warm_start(b, frame, goal));
        let max = self.cfg.max_bands.max(1);
        let mut fresh = vec![self.init_band(frame, goal)];
        // With every slot taken by a kept band no fresh one could join.
        if max > 1 && bands.len() < max {
            let (s, g) = (frame.position(), goal.position());
            let length = s.distance(g);
            if length > 1e-3 {
                let dir = Point2::new((g.x - s.x) / length, (g.y - s.y) / length);
                let normal = Point2::new(-dir.y, dir.x);
                let mut near: Vec<(f32, Point2, f32)> = obstacles
                    .iter()
                    .filter_map(|&(c, r)| {
                        let rel = Point2::new(c.x - s.x, c.y - s.y);
                        let along = rel.x * dir.x + rel.y * dir.y;
                        let side = rel.x * normal.x + rel.y * normal.y;
                        let reach = r + self.radius + self.cfg.min_obstacle_dist + 0.5;
                        (along > 0.0 && along < length && side.abs() < reach)
                            .then_some((along, c, r))
                    })
                    .collect();
                near.sort_by(|a, b| a.0.total_cmp(&b.0));
                for (_, c, r) in near {
                    let off = r + self.radius + self.cfg.min_obstacle_dist + 0.2;
                    for sign in [1.0f32, -1.0] {
                        let via =
                            Point2::new(c.x + sign * off * normal.x, c.y + sign * off * normal.y);
                        fresh.push(self.band_through(frame, &[via], goal));
                    }
                }
            }
        }
        for b in fresh {
            if bands.len() >= max {
                break;
            }
            if !bands.iter().any(|o| same_class(o, &b, obstacles)) {
                bands.push(b);
            }
        }
        if bands.is_empty() {
            bands.push(self.init_band(frame, goal));
        }
        self.bands = bands;
    }

    /// Whether the band's first `feasibility_poses` poses (and the points
    /// between them, every 5 cm) keep the robot's disc off every static
    /// point and off every pedestrian predicted to the pose's time, and
    /// its first segment within the velocity limits (teb_local_planner's
    /// `isTrajectoryFeasible`). Robot frame.
    fn feasible(&self, x: &[f64], p: &Problem) -> bool {
        let n = p.n;
        let last = self.cfg.feasibility_poses.clamp(1, n - 1);
        let (v, w) = p.segment_velocity(x, 0);
        let l = &self.limits;
        if !(v.is_finite() && w.is_finite())
            || v > l.v_max as f64 * 1.2 + 0.05
            || w.abs() > l.w_max as f64 * 1.2 + 0.05
        {
            return false;
        }
        let r = self.radius as f64;
        let mut t = 0.0;
        for i in 0..last {
            let (x0, y0, _) = p.pose(x, i);
            let (x1, y1, _) = p.pose(x, i + 1);
            let dt = p.dt(x, i);
            let k = (((x1 - x0).hypot(y1 - y0) / 0.05).ceil() as usize).max(1);
            for j in 0..=k {
                let f = j as f64 / k as f64;
                let (px, py) = (x0 + f * (x1 - x0), y0 + f * (y1 - y0));
                if p.points.nearest_within(px, py) <= r {
                    return false;
                }
                let ti = t + f * dt;
                for &(q, vq, rq) in p.peds {
                    let (qx, qy) = (q.x as f64 + vq.x as f64 * ti, q.y as f64 + vq.y as f64 * ti);
                    if (px - qx).hypot(py - qy) <= r + rq as f64 {
                        return false;
                    }
                }
            }
            t += dt;
        }
        true
    }

    /// One planning cycle: warm start and generate bands, resize and
    /// optimise each, check the cheapest for feasibility, command.
    fn cycle(&mut self, obs: &Observation, explain: Option<&mut Deliberation>) -> Twist {
        let finite = obs.pose.x.is_finite() && obs.pose.y.is_finite() && obs.pose.theta.is_finite();
        if !finite {
            // Nothing to plan from: stop, and start fresh bands next time.
            self.bands.clear();
            return Twist::default();
        }
        let velocity = if obs.velocity.is_finite() {
            obs.velocity
        } else {
            Twist::default()
        };
        let goal = self.band_goal(obs);
        let frame = obs.pose;
        let (s, c) = frame.theta.sin_cos();
        let peds: Vec<(Point2, Point2, f32)> = obs
            .pedestrians()
            .iter()
            .map(|p| {
                let v = p.velocity;
                (
                    frame.to_local(p.position),
                    Point2::new(c * v.x + s * v.y, -s * v.x + c * v.y),
                    p.radius,
                )
            })
            .collect();
        let reach = self.cfg.goal_lookahead + 1.0 + self.cfg.obstacle_influence;
        let points: Vec<Point2> = crate::static_points(obs, self.pedestrian_source)
            .filter(|p| p.x.hypot(p.y) <= reach)
            .collect();
        // What the homotopy classes are told apart by, world frame: each
        // pedestrian and each compact cluster of static points.
        let mut obstacles: Vec<(Point2, f32)> = obs
            .pedestrians()
            .iter()
            .map(|p| (p.position, p.radius))
            .collect();
        obstacles.extend(
            clusters(&points, 0.3, 1.5)
                .into_iter()
                .map(|(c, r)| (frame.to_world(c), r)),
        );
        self.candidate_bands(frame, goal, &obstacles);

        let index = PointIndex::new(
            points.iter().copied(),
            (self.radius + self.cfg.min_obstacle_dist) as f64,
        );
        let mut path = Vec::new();
        if let Some(r) = &self.route {
            r.path.resample(
                frame.position(),
                self.cfg.goal_lookahead + 1.0,
                0.1,
                &mut path,
            );
            for p in path.iter_mut() {
                *p = frame.to_local(*p);
            }
        }
        let mut bands = std::mem::take(&mut self.bands);
        let mut first = Vec::with_capacity(bands.len());
        for band in bands.iter_mut() {
            self.resize(band);
            let n = band.poses.len();
            let mut x: Vec<f64> = Vec::with_capacity(4 * n);
            for p in &band.poses {
                let q = frame.to_local(p.position());
                x.extend([
                    q.x as f64,
                    q.y as f64,
                    wrap_angle(p.theta - frame.theta) as f64,
                ]);
            }
            x.extend(band.dts.iter().map(|&d| d as f64));
            let mut problem = Problem {
                cfg: &self.cfg,
                radius: self.radius as f64,
                limits: self.limits,
                v_now: velocity.v as f64,
                w_now: velocity.w as f64,
                n,
                points: &index,
                peds: &peds,
                path: &path,
                times: Vec::new(),
            };
            band.history = optimise(&mut problem, &mut x, self.cfg.max_iterations);
            band.cost = band.history.last().copied().unwrap_or(f64::INFINITY);
            band.feasible = band.cost.is_finite() && self.feasible(&x, &problem);
            first.push(problem.segment_velocity(&x, 0));
            // Back to the world frame.
            for (i, p) in band.poses.iter_mut().enumerate() {
                let w = frame.to_world(Point2::new(x[3 * i] as f32, x[3 * i + 1] as f32));
                *p = Pose2::new(w.x, w.y, wrap_angle(frame.theta + x[3 * i + 2] as f32));
            }
            for (i, d) in band.dts.iter_mut().enumerate() {
                *d = x[3 * n + i].max(MIN_DT) as f32;
            }
        }
        // The cheapest feasible band, the one executed last (first in the
        // list) unless another is cheaper by the hysteresis.
        let mut chosen: Option<usize> = None;
        for (i, b) in bands.iter().enumerate() {
            if !b.feasible {
                continue;
            }
            chosen = match chosen {
                None => Some(i),
                Some(j) => {
                    let keep = if j == 0 {
                        bands[0].cost * self.cfg.selection_hysteresis as f64
                    } else {
                        bands[j].cost
                    };
                    Some(if b.cost < keep { i } else { j })
                }
            };
        }
        let window = self.limits.window(velocity, self.control_dt);
        let cmd = match chosen.map(|i| (i, first[i])) {
            Some((i, (v, w))) if v.is_finite() && w.is_finite() => {
                bands.swap(0, i);
                first.swap(0, i);
                window.clamp(Twist::new(v as f32, w as f32))
            }
            // No feasible band: brake as hard as the window allows, and
            // start from fresh bands next cycle.
            _ => window.clamp(Twist::default()),
        };
        self.cost_history = bands.first().map(|b| b.history.clone()).unwrap_or_default();
        if let Some(d) = explain {
            d.candidates.clear();
            d.candidates.extend(bands.iter().map(|b| Candidate {
                kind: CandidateKind::Band,
                twist: cmd,
                poses: b.poses.clone(),
                cost: b.cost as f32,
                admissible: b.feasible,
            }));
            d.chosen = chosen.map(|_| 0);
            d.carrot = Some(goal.position());
        }
        if chosen.is_some() {
            bands.truncate(self.cfg.max_bands.max(1));
            self.bands = bands;
        } else {
            self.bands.clear();
        }
        cmd
    }
}

/// Whether two bands with the same ends lie in one homotopy class with
/// respect to `obstacles` (world frame): the angle each sweeps around an
/// obstacle's centre differs by about 2 pi between classes and not at all
/// within one (the winding-number form of teb_local_planner's
/// H-signature).
fn same_class(a: &Band, b: &Band, obstacles: &[(Point2, f32)]) -> bool {
    obstacles
        .iter()
        .all(|&(c, _)| (swept(&a.poses, c) - swept(&b.poses, c)).abs() < std::f32::consts::PI)
}

/// The angle `poses` sweep around `c`.
fn swept(poses: &[Pose2], c: Point2) -> f32 {
    poses
        .windows(2)
        .map(|w| {
            let a = (w[0].y - c.y).atan2(w[0].x - c.x);
            let b = (w[1].y - c.y).atan2(w[1].x - c.x);
            wrap_angle(b - a)
        })
        .sum()
}

/// Compact clusters of `points` (in scan order): runs of points less than
/// `gap` apart, kept if no wider than `max_extent`; centre and radius.
fn clusters(points: &[Point2], gap: f32, max_extent: f32) -> Vec<(Point2, f32)> {
    let mut out = Vec::new();
    let mut start = 0;
    for i in 1..=points.len() {
        if i < points.len() && points[i].distance(points[i - 1]) < gap {
            continue;
        }
        let run = &points[start..i];
        start = i;
        if run.len() < 2 {
            continue;
        }
        let k = run.len() as f32;
        let c = Point2::new(
            run.iter().map(|p| p.x).sum::<f32>() / k,
            run.iter().map(|p| p.y).sum::<f32>() / k,
        );
        let r = run.iter().map(|p| p.distance(c)).fold(0.0f32, f32::max);
        if 2.0 * r <= max_extent {
            out.push((c, r));
        }
    }
    out
}

/// Levenberg-Marquardt on the free variables (all but the first and last
/// poses). Returns the cost before the first and after each accepted step.
fn optimise(p: &mut Problem, x: &mut [f64], iterations: usize) -> Vec<f64> {
    let n = p.n;
    // Free variables: interior poses and every interval, in time order
    // (dT_0, p_1, dT_1, p_2, .., p_{n-2}, dT_{n-2}) so that the normal
    // equations are banded.
    let mut free: Vec<usize> = Vec::with_capacity(4 * n);
    for i in 0..n - 1 {
        if i > 0 {
            free.extend([3 * i, 3 * i + 1, 3 * i + 2]);
        }
        free.push(3 * n + i);
    }
    let mut slot = vec![usize::MAX; x.len()];
    for (k, &v) in free.iter().enumerate() {
        slot[v] = k;
    }
    let m = free.len();
    let mut buf = Vec::new();
    let mut plus = Vec::new();
    let mut vars = Vec::new();
    let mut jac: Vec<f64> = Vec::new();
    let update_times = |p: &mut Problem, x: &[f64]| {
        p.times.clear();
        let mut t = 0.0;
        for i in 0..n {
            p.times.push(t);
            if i + 1 < n {
                t += x[3 * n + i].max(MIN_DT);
            }
        }
    };
    update_times(p, x);
    let factors = p.factors();
    // The half-bandwidth: the widest spread of one factor's free slots.
    let mut width = 0;
    for &f in &factors {
        p.vars(f, &mut vars);
        let slots = vars.iter().map(|&v| slot[v]).filter(|&k| k != usize::MAX);
        if let (Some(lo), Some(hi)) = (slots.clone().min(), slots.max()) {
            width = width.max(hi - lo);
        }
    }
    let mut cost = p.cost(&factors, x, &mut buf);
    let mut history = vec![cost];
    let mut lambda = 1e-3;
    let mut work = Vec::new();
    for _ in 0..iterations {
        let mut h = SymBanded::zeros(m, width);
        let mut g = vec![0.0; m];
        for &f in &factors {
            p.residuals(f, x, &mut buf);
            // A penalty at zero is flat: it adds nothing to the normal
            // equations (most obstacle, pedestrian and limit factors, most
            // of the time).
            if f.is_penalty() && buf.iter().all(|&r| r == 0.0) {
                continue;
            }
            p.vars(f, &mut vars);
            let rows = buf.len();
            jac.clear();
            jac.resize(rows * vars.len(), 0.0);
            for (c, &v) in vars.iter().enumerate() {
                if slot[v] == usize::MAX {
                    continue;
                }
                let step = 1e-6 * x[v].abs().max(1.0);
                let keep = x[v];
                x[v] = keep + step;
                p.residuals(f, x, &mut plus);
                x[v] = keep;
                for r in 0..rows {
                    jac[r * vars.len() + c] = (plus[r] - buf[r]) / step;
                }
            }
            for r in 0..rows {
                for (a, &va) in vars.iter().enumerate() {
                    let ka = slot[va];
                    let ja = jac[r * vars.len() + a];
                    if ka == usize::MAX || ja == 0.0 {
                        continue;
                    }
                    g[ka] += ja * buf[r];
                    for (b, &vb) in vars.iter().enumerate() {
                        let kb = slot[vb];
                        // The lower triangle only: the matrix is symmetric.
                        if kb <= ka {
                            h.add(ka, kb, ja * jac[r * vars.len() + b]);
                        }
                    }
                }
            }
        }
        let minus_g: Vec<f64> = g.iter().map(|v| -v).collect();
        let mut improved = false;
        for _ in 0..6 {
            let damping = |d: f64| lambda * d.max(1e-6) + 1e-9;
            let Some(delta) = h.solve_damped(damping, &minus_g, &mut work) else {
                lambda *= 10.0;
                continue;
            };
            let mut trial = x.to_vec();
            for (k, &v) in free.iter().enumerate() {
                trial[v] += delta[k];
                if v >= 3 * n {
                    trial[v] = trial[v].max(MIN_DT);
                }
            }
            let c = p.cost(&factors, &trial, &mut buf);
            if c.is_finite() && c < cost {
                x.copy_from_slice(&trial);
                cost = c;
                lambda = (lambda * 0.3).max(1e-7);
                improved = true;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
        history.push(cost);
        update_times(p, x);
        cost = p.cost(&factors, x, &mut buf);
        if history.len() > 2 && (history[history.len() - 2] - cost).abs() < 1e-9 * (1.0 + cost) {
            break;
        }
    }
    history
}

impl Planner for Teb {
    fn name(&self) -> &str {
        "teb"
    }

    fn reset(&mut self, episode: &EpisodeStart) -> Result<(), PlanError> {
        self.bands.clear();
        self.route = None;
        self.route = Some(Route::for_episode(episode, self.radius, &self.path_cfg)?);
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
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::graph::Scan;

    fn teb() -> Teb {
        Teb::new(&RobotConfig::default(), 0.1, &PlannerConfig::default())
    }

    /// The robot at (1, 2) heading +x, the goal 3 m ahead, and a post (a
    /// disc of radius 0.2) at `post`, seen by a 360-beam scan.
    fn obs(post: Option<Point2>) -> Observation {
        let mut o = Observation::empty();
        o.pose = Pose2::new(1.0, 2.0, 0.0);
        o.goal = Point2::new(4.0, 2.0);
        o.velocity = Twist::new(0.5, 0.0);
        o.scan = Scan::empty();
        o.scan.len = 360;
        o.scan.angle_min = -std::f32::consts::PI;
        o.scan.angle_increment = std::f32::consts::TAU / 360.0;
        o.scan.range_max = 10.0;
        for i in 0..360 {
            let (s, c) = o.scan.angle(i).sin_cos();
            let mut r = 10.0f32;
            if let Some(q) = post
                && let Some(t) =
                    common::map::ray_circle(o.pose.position(), Point2::new(c, s), q, 0.2, 10.0)
            {
                r = t;
            }
            o.scan.ranges[i] = r;
        }
        o
    }

    /// The static map of that scene: a 6 x 4 m room with the post in it.
    fn map(post: Option<Point2>) -> EpisodeStart {
        let mut grid = common::grid::OccupancyGrid::new(6.0, 4.0, 0.1);
        if let Some(q) = post {
            for row in 0..grid.rows {
                for col in 0..grid.cols {
                    if grid.center(col, row).distance(q) <= 0.2 + 0.07 {
                        let i = grid.index(col, row);
                        grid.occupied[i] = true;
                    }
                }
            }
        }
        EpisodeStart {
            map: grid,
            start: Pose2::new(1.0, 2.0, 0.0),
            goal: Point2::new(4.0, 2.0),
            world: None,
        }
    }

    fn velocities(t: &Teb) -> Vec<(f32, f32)> {
        let (p, d) = t.band();
        p.windows(2)
            .zip(d)
            .map(|(w, &dt)| {
                (
                    w[0].position().distance(w[1].position()) / dt,
                    wrap_angle(w[1].theta - w[0].theta) / dt,
                )
            })
            .collect()
    }

    #[test]
    fn band_respects_velocity_and_clearance_limits() {
        let mut t = teb();
        let post = Point2::new(2.5, 2.05);
        t.reset(&map(Some(post))).unwrap();
        let o = obs(Some(post));
        // The band is warm-started: over a few cycles (the robot held
        // still) it settles.
        let mut cmd = Twist::default();
        for _ in 0..20 {
            cmd = t.plan(&o);
        }
        let l = RobotConfig::default().limits();
        for (v, w) in velocities(&t) {
            assert!(
                v <= l.v_max + 0.05,
                "v {v}: {:?} {:?}",
                velocities(&t),
                t.band()
            );
            assert!(w.abs() <= l.w_max + 0.1, "w {w}");
        }
        // Every pose keeps the radius plus most of the minimum distance
        // from the post's surface.
        let need = 0.2 + 0.2 + 0.15 - 0.05;
        for p in t.band().0 {
            assert!(
                p.position().distance(post) >= need,
                "{p:?} too close to the post"
            );
        }
        assert!(cmd.v > 0.0 && cmd.v.is_finite() && cmd.w.is_finite());
        // The band ends at the carrot 3 m along the global path, which
        // bends round the post just short of the goal; so does the band.
        let (poses, _) = t.band();
        let end = *poses.last().unwrap();
        assert!(
            end.position().distance(t.band_goal(&o).position()) < 1e-4,
            "{end:?}"
        );
        assert!(end.position().distance(o.goal) < 0.6, "{end:?}");
        assert!(poses.iter().any(|p| (p.y - 2.0).abs() > 0.3));
    }

    #[test]
    fn cost_decreases_over_iterations() {
        let mut t = teb();

        t.plan(&obs(Some(Point2::new(1.5, 0.0))));
        let h = &t.cost_history;
        assert!(h.len() >= 3, "{h:?}");
        assert!(h.windows(2).all(|w| w[1] <= w[0]), "{h:?}");
        assert!(h.last().unwrap() < &(0.7 * h[0]), "{h:?}");
    }

    #[test]
    fn resizes_towards_dt_ref() {
        let t = teb();
        let mut b = t.init_band(Pose2::default(), Pose2::new(1.0, 0.0, 0.0));
        b.dts.iter_mut().for_each(|d| *d = 1.0);
        t.resize(&mut b);
        let (lo, hi) = (
            t.cfg.dt_ref - t.cfg.dt_hysteresis,
            t.cfg.dt_ref + t.cfg.dt_hysteresis,
        );
        assert!(b.dts.iter().all(|&d| d <= hi + 1e-6), "{:?}", b.dts);
        b.dts.iter_mut().for_each(|d| *d = 0.05);
        t.resize(&mut b);
        assert!(
            b.dts.iter().all(|&d| d >= lo - 1e-6) || b.poses.len() == t.cfg.min_samples,
            "{:?}",
            b.dts
        );
        assert_eq!(b.poses.len(), b.dts.len() + 1);
    }

    #[test]
    fn warm_start_keeps_the_band_and_drops_passed_poses() {
        let mut t = teb();
        let o = obs(None);
        t.plan(&o);
        let before = t.band().0.len();
        let mut o2 = o;
        o2.pose = Pose2::new(1.5, 2.0, 0.0);
        t.plan(&o2);
        let (poses, dts) = t.band();
        assert_eq!(poses[0], o2.pose);
        assert_eq!(poses.len(), dts.len() + 1);
        assert!(poses.len() <= before + 2);
        // Nothing of the old band is left behind the robot.
        assert!(poses[1..].iter().all(|p| p.x > o2.pose.x), "{poses:?}");
    }

    #[test]
    fn a_band_gone_wrong_is_rebuilt() {
        let mut t = teb();
        t.reset(&map(None)).unwrap();
        t.plan(&obs(None));
        t.bands[0].poses[2].x = f32::NAN;
        let cmd = t.plan(&obs(None));
        assert!(cmd.is_finite() && cmd.v > 0.5, "{cmd:?}");
        assert!(t.band().0.iter().all(|p| p.x.is_finite()));
    }

    /// A post straight ahead: bands pass it on both sides, in two
    /// homotopy classes, and the one executed is feasible.
    #[test]
    fn bands_in_distinct_homotopy_classes() {
        let mut t = teb();
        let post = Point2::new(2.5, 2.0);
        t.reset(&map(Some(post))).unwrap();
        let o = obs(Some(post));
        let mut d = Deliberation::default();
        for _ in 0..5 {
            t.plan_explained(&o, &mut d);
        }
        assert!(t.bands() >= 2, "{} bands", t.bands());
        let sides: Vec<f32> = t.bands.iter().map(|b| swept(&b.poses, post)).collect();
        assert!(
            sides.iter().any(|&a| a > 0.5) && sides.iter().any(|&a| a < -0.5),
            "one band left and one right of the post: {sides:?}"
        );
        assert_eq!(d.candidates.len(), t.bands());
        assert_eq!(d.chosen, Some(0));
        assert!(d.candidates[0].admissible);
        // With a single band allowed, only one is kept.
        let mut one = Teb::new(
            &RobotConfig::default(),
            0.1,
            &PlannerConfig {
                teb: TebConfig {
                    max_bands: 1,
                    ..TebConfig::default()
                },
                ..PlannerConfig::default()
            },
        );
        one.reset(&map(Some(post))).unwrap();
        one.plan(&o);
        assert_eq!(one.bands(), 1);
    }

    /// A pedestrian standing against the robot's front: no band can be
    /// feasible, and the robot brakes instead of following one.
    #[test]
    fn no_feasible_band_brakes() {
        let mut t = teb();
        t.reset(&map(None)).unwrap();
        let mut o = obs(None);
        o.pedestrians[0] = common::graph::PedestrianObs {
            position: Point2::new(1.45, 2.0),
            velocity: Point2::new(-0.5, 0.0),
            radius: 0.3,
        };
        o.pedestrian_count = 1;
        let mut d = Deliberation::default();
        let cmd = t.plan_explained(&o, &mut d);
        let window = RobotConfig::default().limits().window(o.velocity, 0.1);
        assert_eq!(cmd, window.clamp(Twist::default()), "{cmd:?}");
        assert!(cmd.v < o.velocity.v);
        assert!(d.candidates.iter().all(|c| !c.admissible));
        assert_eq!(d.chosen, None);
        assert_eq!(t.bands(), 0);
    }

    #[test]
    fn survives_observations_that_are_not_numbers() {
        let mut t = teb();
        t.reset(&map(None)).unwrap();
        let mut o = obs(None);
        o.pose.x = f32::NAN;
        assert_eq!(t.plan(&o), Twist::default());
        let mut o = obs(None);
        o.velocity = Twist::new(f32::NAN, f32::INFINITY);
        let cmd = t.plan(&o);
        assert!(cmd.is_finite() && cmd.v <= 0.25 + 1e-6, "{cmd:?}");
        // And plans normally afterwards.
        let cmd = t.plan(&obs(None));
        assert!(cmd.v > 0.5, "{cmd:?}");
        assert!(t.band().0.iter().all(|p| p.x.is_finite()));
    }
}
