//! The Dynamic Window Approach, paper Section II.A.
//!
//! Each cycle: the dynamic window around the current velocity (eqs. 2-3,
//! within the absolute limits); an `n_v x n_w` grid of (v, w) samples in
//! it; each sample rolled out with eq. (1) over the prediction horizon in
//! the robot frame; a rollout that comes within the robot's radius plus a
//! safety margin of a scan point, or could not stop before one, is
//! dropped; the rest are scored with
//!
//! ```text
//! G(v, w) = alpha * dist + beta * heading + gamma * vel      (lower is better)
//! dist    = 1 - min(free arc length, dist_cap) / dist_cap      (Fox et al.:
//!           how far the sample's arc, extended beyond the horizon, runs
//!           before it meets an obstacle; turning in place never does)
//! heading = |bearing of the carrot seen from the rollout's poses| / pi,
//!           averaged over poses every 0.5 s and the last one; for each, the
//!           carrot lies along the global path as far beyond the robot as the
//!           rollout has travelled plus the lookahead (so a rollout that
//!           loops back is not rewarded for ending up facing the path)
//! vel     = (v_max - v) / v_max
//! ```
//!
//! each term normalised to [0, 1] over the admissible candidates (min-max:
//! our reading of the paper's sigma). The best candidate's (v, w) is the command.
//!
//! Beyond the paper: the pedestrians in the observation are predicted at
//! constant velocity over `pedestrian_horizon_s`, and a rollout whose pose
//! at time t comes within the radius plus `pedestrian_margin` of a
//! pedestrian's predicted position at t is not admissible either (set the
//! horizon to 0 for the paper's scan-only check). Without it a robot
//! stopped in front of a walking pedestrian counts as safe, and most of
//! DWA's collisions on the benchmark were pedestrians walking into a
//! robot standing still (docs/planners.md has the figures).
//!
//! With `braking` (off by default), the check towards pedestrians is
//! instead the stopping manoeuvre's: one control period of the candidate,
//! then the hardest braking along its arc, then standing where it stops,
//! must keep clear of each predicted pedestrian until the prediction ends,
//! its disc grown by `pedestrian_growth` per second ahead (the
//! prediction's uncertainty). A robot that can still stop in time may
//! drive on; one standing in a walking pedestrian's way may not stand.
//! Stop, brake-and-turn and full-speed-away candidates join the samples.
//!
//! In either mode `delta` (default 0) weighs a pedestrian term in G (the
//! smallest predicted gap along the rollout, normalised as `dist` is),
//! `horizon_growth` (default 0) grows the predicted discs per second
//! ahead, and `value_weight` (default 0) ranks the cheapest candidates
//! again by the learned value of their first command (value-aware fusion,
//! for a planner with a policy that has values).
//!
//! With no admissible candidate, the one that keeps clear of the scan and
//! stays farthest from the predicted pedestrians is taken; with none clear
//! of the scan either, the robot stops as fast as the window allows and
//! turns in place away from the nearest scan point.
//!
//! Clearances come from a [`DistanceField`] built over the scan once per
//! cycle, so a rollout pose costs one lookup.

use common::config::RobotConfig;
use common::graph::Observation;
use common::kinematics::{DynamicWindow, Point2, Pose2, Twist, VelocityLimits, wrap_angle};
use common::planner_config::{DwaConfig, PathConfig, PedestrianSource, PlannerConfig};

use crate::field::DistanceField;
use crate::global::Route;
use crate::learned::Policy;
use crate::predict::{Histories, Mode, Predictor};
use crate::{Candidate, CandidateKind, Deliberation, EpisodeStart, PlanError, Planner};
use common::nets::PolicyKind;

/// A trajectory to be scored: its first command, its mean speed, and what
/// its rollout found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scored {
    pub twist: Twist,
    /// Mean linear speed over the rollout, m/s.
    pub speed: f32,
    /// Smallest clearance (distance to a scan point minus the radius).
    pub min_clearance: f32,
    /// Smallest gap to a predicted pedestrian along the rollout
    /// (infinite without pedestrians or prediction).
    pub pedestrian_clearance: f32,
    /// Whether it keeps the margin to the scan (admissible also needs the
    /// margin to the predicted pedestrians).
    pub clear_of_scan: bool,
    /// How far the trajectory's path runs before it meets an obstacle,
    /// capped at `dist_cap`, m.
    pub free_length: f32,
    /// Mean heading error along the rollout, in [0, 1].
    pub heading: f32,
    /// The last pose of the horizon (robot frame).
    pub last: Pose2,
    pub admissible: bool,
    pub cost: f32,
}

/// The poses after each of `steps` equal steps along an arc from the
/// origin heading +x: `length` of arc and `turn` radians per step (exact,
/// in chord form; the chord direction is advanced by a rotation, so there
/// is no trigonometry per step).
pub fn arc_steps(length: f32, turn: f32, steps: usize) -> impl Iterator<Item = Pose2> {
    let half = 0.5 * turn;
    let chord = length
        * if half.abs() < 1e-3 {
            1.0 - half * half / 6.0
        } else {
            half.sin() / half
        };
    let (rc, rs) = (turn.cos(), turn.sin());
    let mut state = (0.0f32, 0.0f32, half.cos(), half.sin());
    (1..=steps).map(move |k| {
        let (x, y, dx, dy) = state;
        let (x, y) = (x + chord * dx, y + chord * dy);
        state = (x, y, dx * rc - dy * rs, dx * rs + dy * rc);
        Pose2::new(x, y, k as f32 * turn)
    })
}

#[derive(Debug, Clone)]
pub struct Dwa {
    pub cfg: DwaConfig,
    pub path_cfg: PathConfig,
    /// Where the pedestrians come from: with tracked ones, their points
    /// leave the distance field.
    pub pedestrian_source: PedestrianSource,
    pub radius: f32,
    pub limits: VelocityLimits,
    /// The control period the window is computed for, s.
    pub control_dt: f32,
    field: DistanceField,
    /// How much the field may overstate a distance, m.
    field_error: f32,
    route: Option<Route>,
    scored: Vec<Scored>,
    poses: Vec<Pose2>,
    /// The path ahead in the robot frame, every `PATH_SPACING` metres.
    local_path: Vec<Point2>,
    /// TD3-DWA / DQN-DWA: the policy whose trajectory joins the samples.
    policy: Option<Policy>,
    /// The observed pedestrians in the robot frame: position, velocity,
    /// radius plus the robot's.
    pedestrians: Vec<(Point2, Point2, f32)>,
    /// The smallest gap to a pedestrian now.
    pedestrian_now: f32,
    /// With a predictor other than constant velocity
    /// (`[dwa] predictor`): it, the walkers' histories, and each possible
    /// future kept (robot frame, a point per rollout step from now; the
    /// radius plus the robot's).
    predictor: Option<(Box<dyn Predictor + Send>, Histories)>,
    futures: Vec<(Vec<Point2>, f32)>,
    modes: Vec<Mode>,
    learned_commands: Vec<Twist>,
    learned_poses: Vec<Pose2>,
    /// The last cycle chose the learned candidate.
    chose_learned: bool,
}

/// Spacing of the local path the heading term measures against, m.
const PATH_SPACING: f32 = 0.1;

/// The heading term looks at every this many rollout poses (and the last).
const HEADING_EVERY: usize = 5;

impl Dwa {
    pub fn new(robot: &RobotConfig, control_dt: f32, cfg: &PlannerConfig) -> Self {
        let reach = robot.v_max * cfg.dwa.horizon_s.max(robot.v_max / robot.acc_v);
        let half = reach.max(cfg.dwa.dist_cap) + robot.radius + 0.5;
        Self {
            cfg: cfg.dwa.clone(),
            path_cfg: cfg.path.clone(),
            pedestrian_source: cfg.pedestrians,
            radius: robot.radius,
            limits: robot.limits(),
            control_dt,
            field: DistanceField::new(half, cfg.dwa.field_resolution),
            field_error: cfg.dwa.field_resolution * std::f32::consts::SQRT_2,
            route: None,
            scored: Vec::new(),
            poses: Vec::new(),
            local_path: Vec::new(),
            policy: None,
            pedestrians: Vec::new(),
            pedestrian_now: f32::INFINITY,
            predictor: None,
            futures: Vec::new(),
            modes: Vec::new(),
            learned_commands: Vec::new(),
            learned_poses: Vec::new(),
            chose_learned: false,
        }
    }

    /// TD3-DWA (with a TD3 policy) or DQN-DWA (with a DQN): each cycle the
    /// policy's trajectory over the horizon ([`Policy::rollout`]) is scored
    /// with G next to the samples, and wins when it is cheapest.
    pub fn with_policy(
        robot: &RobotConfig,
        control_dt: f32,
        cfg: &PlannerConfig,
        policy: Policy,
    ) -> Self {
        Self {
            policy: Some(policy),
            ..Self::new(robot, control_dt, cfg)
        }
    }

    /// The same planner checking its rollouts against `predictor`'s
    /// possible futures instead of constant velocity (`[dwa] predictor`).
    pub fn predicting(mut self, predictor: Box<dyn Predictor + Send>) -> Self {
        self.predictor = Some((predictor, Histories::new(self.control_dt)));
        self
    }

    pub fn policy(&self) -> Option<&Policy> {
        self.policy.as_ref()
    }

    /// The carrot in the world frame: along the global path when there is
    /// one, else the goal.
    pub fn carrot(&self, obs: &Observation) -> Point2 {
        self.route
            .as_ref()
            .map_or(obs.goal, |r| r.carrot(obs.pose.position()))
    }

    pub fn route(&self) -> Option<&Route> {
        self.route.as_ref()
    }

    /// The global path ahead of the robot (or the straight line to the
    /// goal without one) in the robot frame, far enough for any rollout's
    /// last pose plus the lookahead.
    pub fn path_ahead(&self, obs: &Observation, out: &mut Vec<Point2>) {
        let reach = self.limits.v_max * self.cfg.horizon_s + self.path_cfg.lookahead + 1.0;
        match &self.route {
            Some(r) => r
                .path
                .resample(obs.pose.position(), reach, PATH_SPACING, out),
            None => {
                let g = obs.pose.to_local(obs.goal);
                let len = g.x.hypot(g.y).min(reach);
                let n = (len / PATH_SPACING).ceil().max(1.0) as usize;
                let scale = len / g.x.hypot(g.y).max(1e-6);
                out.clear();
                out.extend((0..=n).map(|i| {
                    let k = scale * i as f32 / n as f32;
                    obs.pose.to_world(Point2::new(k * g.x, k * g.y))
                }));
            }
        }
        for p in out.iter_mut() {
            *p = obs.pose.to_local(*p);
        }
    }

    /// Rebuilds the distance field from `obs`'s scan and takes in its
    /// pedestrians; returns the robot's current clearance.
    pub fn sense(&mut self, obs: &Observation) -> f32 {
        self.field
            .build(crate::static_points(obs, self.pedestrian_source));
        self.pedestrians.clear();
        if self.cfg.pedestrian_horizon_s > 0.0 {
            let (s, c) = obs.pose.theta.sin_cos();
            let rotate = |v: Point2| Point2::new(c * v.x + s * v.y, -s * v.x + c * v.y);
            self.pedestrians.extend(
                obs.pedestrians()
                    .iter()
                    .filter(|p| p.position.is_finite() && p.velocity.is_finite())
                    .map(|p| {
                        (
                            obs.pose.to_local(p.position),
                            rotate(p.velocity),
                            p.radius.max(0.0) + self.radius,
                        )
                    }),
            );
        }
        self.futures.clear();
        if let Some((predictor, histories)) = self.predictor.as_mut()
            && self.cfg.pedestrian_horizon_s > 0.0
        {
            let dt = self.cfg.step_s;
            let steps = (self.cfg.pedestrian_horizon_s / dt).ceil() as usize;
            let robot = crate::predict::Robot::at(obs.pose, obs.velocity);
            let walkers = histories.update(obs.episode, obs.step, obs.pedestrians());
            for w in walkers {
                let w = crate::predict::Walker {
                    robot: Some(robot),
                    ..w.clone()
                };
                predictor.predict(&w, steps, dt, &mut self.modes);
                // The most likely future is kept whatever its weight, so no
                // walker drops out of the check.
                let likeliest = (0..self.modes.len())
                    .max_by(|&a, &b| self.modes[a].weight.total_cmp(&self.modes[b].weight));
                for (k, m) in self.modes.iter().enumerate() {
                    if m.weight >= self.cfg.predictor_min_weight || Some(k) == likeliest {
                        let path = std::iter::once(w.position)
                            .chain(m.path.iter().copied())
                            .map(|q| obs.pose.to_local(q))
                            .collect();
                        self.futures.push((path, w.radius.max(0.0) + self.radius));
                    }
                }
            }
        }
        self.pedestrian_now = self.pedestrian_clearance(Point2::new(0.0, 0.0), 0.0);
        self.clearance(Point2::new(0.0, 0.0))
    }

    /// The smallest gap between the robot at `p` (robot frame) and the
    /// pedestrians predicted `t` seconds ahead; infinite past the
    /// prediction horizon.
    pub fn pedestrian_clearance(&self, p: Point2, t: f32) -> f32 {
        if t > self.cfg.pedestrian_horizon_s {
            return f32::INFINITY;
        }
        if self.predictor.is_some() {
            // Between the futures' points, the straight line.
            let f = (t / self.cfg.step_s).max(0.0);
            let (k, frac) = (f.floor() as usize, f.fract());
            return self
                .futures
                .iter()
                .map(|(path, r)| {
                    let a = path[k.min(path.len() - 1)];
                    let b = path[(k + 1).min(path.len() - 1)];
                    let (qx, qy) = (a.x + (b.x - a.x) * frac, a.y + (b.y - a.y) * frac);
                    let (dx, dy) = (p.x - qx, p.y - qy);
                    (dx * dx + dy * dy).sqrt() - r
                })
                .fold(f32::INFINITY, f32::min);
        }
        self.pedestrians
            .iter()
            .map(|(q, u, r)| {
                // sqrt, not hypot: glibc's hypotf is several times slower
                // and these are far from overflow.
                let (dx, dy) = (p.x - q.x - u.x * t, p.y - q.y - u.y * t);
                (dx * dx + dy * dy).sqrt() - r
            })
            .fold(f32::INFINITY, f32::min)
    }

    /// [`Dwa::pedestrian_clearance`] less the prediction's uncertainty
    /// (`horizon_growth` per second ahead): what the check over the
    /// horizon and G's pedestrian term see.
    fn predicted_gap(&self, p: Point2, t: f32) -> f32 {
        self.pedestrian_clearance(p, t) - self.cfg.horizon_growth * t
    }

    /// The gap to the predicted pedestrians below which a rollout is
    /// dropped, relaxed like [`Dwa::limit`] when the robot is already
    /// inside it.
    fn pedestrian_limit(&self) -> f32 {
        self.cfg
            .pedestrian_margin
            .min(self.pedestrian_now - 0.002)
            .max(0.0)
    }

    /// Whether holding `t` for one control period and then braking as hard
    /// as the limits allow, along its arc, and then standing, keeps clear
    /// of every predicted pedestrian over the prediction horizon, each disc
    /// grown by `pedestrian_growth` per second ahead (the `braking`
    /// admissibility).
    pub fn stops_clear(&self, t: Twist) -> bool {
        if self.pedestrians.is_empty() {
            return true;
        }
        let dt = self.cfg.step_s;
        let hold = (self.control_dt / dt).round().max(1.0) as usize;
        let limit = self.pedestrian_limit();
        let (mut v, mut w) = (t.v.max(0.0), t.w);
        let mut pose = Pose2::default();
        // Until the prediction ends: moving, then at rest where it stopped
        // (turning in place moves no point of the disc).
        let steps = (self.cfg.pedestrian_horizon_s / dt).ceil() as usize;
        for k in 1..=steps.max(hold) {
            if k > hold {
                v = (v - self.limits.acc_v * dt).max(0.0);
                w = w.signum() * (w.abs() - self.limits.acc_w * dt).max(0.0);
            }
            if v > 0.0
                && let Some(step) = arc_steps(v * dt, w * dt, 1).next()
            {
                pose = pose.compose(step);
            }
            let time = k as f32 * dt;
            let grown = self.pedestrian_clearance(pose.position(), time)
                - self.cfg.pedestrian_growth * time;
            if grown <= limit {
                return false;
            }
        }
        true
    }

    /// Whether `first` (a candidate's first command) may be taken towards
    /// the pedestrians, whose smallest predicted gap along the candidate is
    /// `pedestrian_clearance`.
    fn pedestrians_allow(&self, first: Twist, pedestrian_clearance: f32) -> bool {
        if self.cfg.braking {
            self.stops_clear(first)
        } else {
            pedestrian_clearance > self.pedestrian_limit()
        }
    }

    /// The `braking` mode's extra candidates: stop, brake and turn either
    /// way, and full speed turning away from the nearest pedestrian.
    fn extra_candidates(&self, window: &DynamicWindow) -> Vec<Twist> {
        if !self.cfg.braking {
            return Vec::new();
        }
        let straight = 0.0f32.clamp(window.w_min, window.w_max);
        let mut out = vec![
            Twist::new(window.v_min, straight),
            Twist::new(window.v_min, window.w_min),
            Twist::new(window.v_min, window.w_max),
        ];
        let nearest = self
            .pedestrians
            .iter()
            .min_by(|a, b| (a.0.x.hypot(a.0.y) - a.2).total_cmp(&(b.0.x.hypot(b.0.y) - b.2)));
        if let Some((q, _, _)) = nearest {
            let away = if q.y > 0.0 {
                window.w_min
            } else {
                window.w_max
            };
            out.push(Twist::new(window.v_max, away));
        }
        out
    }

    /// The velocity samples of the window, v-major.
    pub fn samples(&self, window: &DynamicWindow) -> impl Iterator<Item = Twist> + use<> {
        let window = *window;
        let lerp = |lo: f32, hi: f32, i: usize, n: usize| {
            if n <= 1 {
                0.5 * (lo + hi)
            } else {
                lo + (hi - lo) * i as f32 / (n - 1) as f32
            }
        };
        let (nv, nw) = (self.cfg.n_v, self.cfg.n_w);
        (0..nv).flat_map(move |i| {
            (0..nw).map(move |j| {
                Twist::new(
                    lerp(window.v_min, window.v_max, i, nv),
                    lerp(window.w_min, window.w_max, j, nw),
                )
            })
        })
    }

    /// Rolls a constant (v, w) out from the robot-frame origin over the
    /// horizon (longer if stopping from v takes longer), calling `visit`
    /// on each pose after the first step.
    pub fn rollout(&self, t: Twist, mut visit: impl FnMut(Pose2)) {
        let dt = self.cfg.step_s;
        let time = self.cfg.horizon_s.max(t.v / self.limits.acc_v);
        let steps = (time / dt).ceil() as usize;
        arc_steps(t.v * dt, t.w * dt, steps).for_each(&mut visit);
    }

    /// The clearance limit below which a rollout is dropped, given the
    /// robot's clearance now: the safety margin, relaxed when the robot is
    /// already inside it so that moving away stays allowed.
    fn limit(&self, now: f32) -> f32 {
        self.cfg.safety_margin.min(now - 0.002).max(0.0)
    }

    /// Clearance of a robot-frame point: the field's distance less the
    /// radius and less the field's own error (up to one cell diagonal), so
    /// the margins hold for the true distance.
    fn clearance(&self, p: Point2) -> f32 {
        self.field.distance(p) - self.radius - self.field_error
    }

    /// How far the arc of curvature w / v runs from the origin before its
    /// clearance drops to `limit`, up to `dist_cap`.
    fn free_length(&self, t: Twist, limit: f32) -> f32 {
        let cap = self.cfg.dist_cap;
        if t.v.abs() < 1e-3 {
            return cap;
        }
        let ds = 0.1f32;
        let steps = (cap / ds).ceil() as usize;
        arc_steps(ds, t.w / t.v * ds, steps)
            .position(|p| self.clearance(p.position()) <= limit)
            .map_or(cap, |k| k as f32 * ds)
    }

    /// Rolls out and checks one constant sample.
    pub fn evaluate_sample(&self, t: Twist, now: f32, path: &[Point2]) -> Scored {
        let limit = self.limit(now);
        let horizon_steps = (self.cfg.horizon_s / self.cfg.step_s).ceil() as usize;
        let mut min_clearance = f32::INFINITY;
        let mut pedestrian_clearance = f32::INFINITY;
        let mut last = Pose2::default();
        let (mut heading, mut looks) = (0.0f32, 0u32);
        let mut k = 0;
        self.rollout(t, |p| {
            k += 1;
            min_clearance = min_clearance.min(self.clearance(p.position()));
            pedestrian_clearance = pedestrian_clearance
                .min(self.predicted_gap(p.position(), k as f32 * self.cfg.step_s));
            if k <= horizon_steps && (k % HEADING_EVERY == 0 || k == horizon_steps) {
                heading += self.heading_error(path, p, t.v.abs() * k as f32 * self.cfg.step_s);
                looks += 1;
            }
            if k == horizon_steps {
                last = p;
            }
        });
        Scored {
            twist: t,
            speed: t.v,
            min_clearance,
            pedestrian_clearance,
            clear_of_scan: min_clearance > limit,
            free_length: self.free_length(t, limit),
            heading: if looks > 0 {
                heading / looks as f32
            } else {
                0.0
            },
            last,
            admissible: min_clearance > limit && self.pedestrians_allow(t, pedestrian_clearance),
            cost: f32::INFINITY,
        }
    }

    /// How far (as a fraction of a half-turn) `pose` faces away from the
    /// carrot for a robot that has travelled `travelled` metres: the path
    /// point that far plus the lookahead along `path`.
    pub fn heading_error(&self, path: &[Point2], pose: Pose2, travelled: f32) -> f32 {
        let Some(&end) = path.last() else {
            return 0.0;
        };
        let along = ((travelled + self.path_cfg.lookahead) / PATH_SPACING).round() as usize;
        let target = path.get(along).copied().unwrap_or(end);
        let (dx, dy) = (target.x - pose.x, target.y - pose.y);
        if dx * dx + dy * dy < 0.1 * 0.1 {
            0.0
        } else {
            wrap_angle(dy.atan2(dx) - pose.theta).abs() / std::f32::consts::PI
        }
    }

    /// Checks and measures a trajectory whose command changes step by step
    /// (`commands[k]` held for one `step_s`, ending at `poses[k]`, robot
    /// frame), as [`Dwa::evaluate_sample`] does a constant one: clearance
    /// along it (and beyond the horizon while its last command could not
    /// yet stop), the free length along it and then along its last
    /// command's arc, and the heading error at the same poses.
    pub fn evaluate_trajectory(
        &self,
        commands: &[Twist],
        poses: &[Pose2],
        now: f32,
        path: &[Point2],
    ) -> Scored {
        let limit = self.limit(now);
        let (dt, cap) = (self.cfg.step_s, self.cfg.dist_cap);
        let n = commands.len().min(poses.len());
        let (mut min_clearance, mut heading, mut looks) = (f32::INFINITY, 0.0f32, 0u32);
        let mut pedestrian_clearance = f32::INFINITY;
        let (mut travelled, mut free) = (0.0f32, None);
        for (k, (t, p)) in commands.iter().zip(poses).take(n).enumerate() {
            let c = self.clearance(p.position());
            min_clearance = min_clearance.min(c);
            pedestrian_clearance =
                pedestrian_clearance.min(self.predicted_gap(p.position(), (k + 1) as f32 * dt));
            if free.is_none() && c <= limit {
                free = Some(travelled);
            }
            travelled += t.v.abs() * dt;
            if (k + 1) % HEADING_EVERY == 0 || k + 1 == n {
                heading += self.heading_error(path, *p, travelled);
                looks += 1;
            }
        }
        let (last_t, last_p) = match (commands[..n].last(), poses[..n].last()) {
            (Some(t), Some(p)) => (*t, *p),
            _ => (Twist::default(), Pose2::default()),
        };
        // While stopping from the last speed takes longer than the horizon,
        // the last command's arc continues (as a sample's rollout does).
        let extra = ((last_t.v / self.limits.acc_v - self.cfg.horizon_s) / dt).ceil();
        if extra > 0.0 {
            for (k, q) in arc_steps(last_t.v * dt, last_t.w * dt, extra as usize).enumerate() {
                let q = last_p.compose(q).position();
                min_clearance = min_clearance.min(self.clearance(q));
                pedestrian_clearance =
                    pedestrian_clearance.min(self.predicted_gap(q, (n + k + 1) as f32 * dt));
            }
        }
        let free_length = match free {
            Some(f) => f.min(cap),
            None if travelled >= cap || last_t.v.abs() < 1e-3 => cap,
            None => {
                let ds = 0.1f32;
                let steps = ((cap - travelled) / ds).ceil() as usize;
                arc_steps(ds, last_t.w / last_t.v * ds, steps)
                    .position(|q| self.clearance(last_p.compose(q).position()) <= limit)
                    .map_or(cap, |k| (travelled + k as f32 * ds).min(cap))
            }
        };
        Scored {
            twist: commands.first().copied().unwrap_or_default(),
            speed: if n > 0 {
                commands[..n].iter().map(|t| t.v).sum::<f32>() / n as f32
            } else {
                0.0
            },
            min_clearance,
            pedestrian_clearance,
            clear_of_scan: n > 0 && min_clearance > limit,
            free_length,
            heading: if looks > 0 {
                heading / looks as f32
            } else {
                0.0
            },
            last: last_p,
            admissible: n > 0
                && min_clearance > limit
                && self.pedestrians_allow(commands[0], pedestrian_clearance),
            cost: f32::INFINITY,
        }
    }

    /// Scores `candidates` in place under G, normalising each term over
    /// the admissible ones. Returns the index of the best.
    pub fn score(&self, candidates: &mut [Scored]) -> Option<usize> {
        let cap = self.cfg.dist_cap;
        let raw = |c: &Scored| {
            let dist = 1.0 - c.free_length.min(cap) / cap;
            let heading = c.heading;
            let vel = (self.limits.v_max - c.speed).max(0.0) / self.limits.v_max;
            let people = 1.0 - c.pedestrian_clearance.clamp(0.0, cap) / cap;
            (dist, heading, vel, people)
        };
        // Min-max normalisation over the admissible candidates puts the
        // terms on the same [0, 1] scale, so the weights mean what they
        // say.
        let mut lo = [f32::INFINITY; 4];
        let mut hi = [f32::NEG_INFINITY; 4];
        for c in candidates.iter().filter(|c| c.admissible) {
            let (d, h, v, p) = raw(c);
            for (k, x) in [d, h, v, p].into_iter().enumerate() {
                lo[k] = lo[k].min(x);
                hi[k] = hi[k].max(x);
            }
        }
        let norm = |k: usize, x: f32| {
            if hi[k] > lo[k] {
                (x - lo[k]) / (hi[k] - lo[k])
            } else {
                0.0
            }
        };
        let mut best: Option<(usize, f32)> = None;
        for (i, c) in candidates.iter_mut().enumerate() {
            if !c.admissible {
                c.cost = f32::INFINITY;
                continue;
            }
            let (d, h, v, p) = raw(c);
            c.cost = self.cfg.alpha * norm(0, d)
                + self.cfg.beta * norm(1, h)
                + self.cfg.gamma * norm(2, v);
            if self.cfg.delta > 0.0 {
                c.cost += self.cfg.delta * norm(3, p);
            }
            if best.is_none_or(|(_, b)| c.cost < b) {
                best = Some((i, c.cost));
            }
        }
        best.map(|(i, _)| i)
    }

    /// Stop as fast as the window allows and turn away from the nearest
    /// scan point.
    pub fn fallback(&self, obs: &Observation, window: &DynamicWindow) -> Twist {
        let nearest = obs
            .scan
            .ranges()
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(b.1))
            .map(|(i, _)| wrap_angle(obs.scan.angle(i)));
        let w = match nearest {
            Some(b) if b > 0.0 => window.w_min,
            Some(_) => window.w_max,
            None => 0.5 * (window.w_min + window.w_max),
        };
        Twist::new(window.v_min, w)
    }

    /// Value-aware fusion (`value_weight`): the cheapest
    /// `value_candidates` admissible candidates, their costs lowered by
    /// the weight times the learned value of their first command (min-max
    /// over them), and the cheapest of them then. `None` (G's choice
    /// stands) without a policy that has values or with fewer than two
    /// candidates to tell apart.
    fn value_choice(&self, scored: &mut [Scored], window: &DynamicWindow) -> Option<usize> {
        let policy = self.policy.as_ref().filter(|p| p.has_values())?;
        let mut top: Vec<usize> = (0..scored.len())
            .filter(|&i| scored[i].admissible)
            .collect();
        top.sort_by(|&a, &b| scored[a].cost.total_cmp(&scored[b].cost));
        top.truncate(self.cfg.value_candidates.max(1));
        if top.len() < 2 {
            return None;
        }
        let actions: Vec<[f32; 2]> = top
            .iter()
            .map(|&i| common::encoding::twist_to_action(scored[i].twist, window))
            .collect();
        let q = policy.values(&actions)?;
        let (lo, hi) = q
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), &x| {
                (l.min(x), h.max(x))
            });
        if !(lo.is_finite() && hi.is_finite() && hi > lo) {
            return None;
        }
        for (&i, &v) in top.iter().zip(&q) {
            scored[i].cost -= self.cfg.value_weight * (v - lo) / (hi - lo);
        }
        top.into_iter()
            .min_by(|&a, &b| scored[a].cost.total_cmp(&scored[b].cost))
    }

    /// The policy's trajectory, scored, when there is a policy.
    fn propose(&mut self, obs: &Observation, now: f32, path: &[Point2]) -> Option<Scored> {
        let mut policy = self.policy.take()?;
        let steps = (self.cfg.horizon_s / self.cfg.step_s).ceil() as usize;
        let (mut commands, mut poses) = (
            std::mem::take(&mut self.learned_commands),
            std::mem::take(&mut self.learned_poses),
        );
        let route = self.route.as_ref();
        policy.moving_walkers = self.cfg.moving_walkers;
        policy.rollout(
            obs,
            &self.limits,
            |p| route.map_or(obs.goal, |r| r.carrot(p)),
            self.control_dt,
            self.cfg.step_s,
            steps,
            &mut commands,
            &mut poses,
        );
        let scored = self.evaluate_trajectory(&commands, &poses, now, path);
        (self.learned_commands, self.learned_poses) = (commands, poses);
        self.policy = Some(policy);
        Some(scored)
    }

    fn cycle(&mut self, obs: &Observation, explain: Option<&mut Deliberation>) -> Twist {
        let now = self.sense(obs);
        // A velocity that is not a number gives no window: plan from rest.
        let velocity = if obs.velocity.is_finite() {
            obs.velocity
        } else {
            Twist::default()
        };
        let window = self.limits.window(velocity, self.control_dt);
        let carrot = self.carrot(obs);
        let mut path = std::mem::take(&mut self.local_path);
        self.path_ahead(obs, &mut path);
        let mut scored = std::mem::take(&mut self.scored);
        scored.clear();
        scored.extend(
            self.samples(&window)
                .chain(self.extra_candidates(&window))
                .map(|t| self.evaluate_sample(t, now, &path)),
        );
        let learned = self.propose(obs, now, &path).map(|s| {
            scored.push(s);
            scored.len() - 1
        });
        let mut best = self.score(&mut scored);
        if let Some(l) = learned
            && self.cfg.learned_bonus > 0.0
            && scored[l].admissible
        {
            scored[l].cost -= self.cfg.learned_bonus;
            if best.is_none_or(|b| scored[l].cost < scored[b].cost) {
                best = Some(l);
            }
        }
        if self.cfg.value_weight > 0.0
            && let Some(b) = self.value_choice(&mut scored, &window)
        {
            best = Some(b);
        }
        // Nothing admissible: the candidate clear of the scan that stays
        // farthest from the predicted pedestrians, if any.
        let escape = best.is_none().then(|| {
            scored
                .iter()
                .enumerate()
                .filter(|(_, s)| s.clear_of_scan)
                .max_by(|a, b| {
                    a.1.pedestrian_clearance
                        .total_cmp(&b.1.pedestrian_clearance)
                })
                .map(|(i, _)| i)
        });
        let best = best.or(escape.flatten());
        self.chose_learned = best.is_some() && best == learned;
        self.local_path = path;
        if let Some(d) = explain {
            d.carrot = Some(carrot);
            d.chosen = best;
            d.step_s = self.cfg.step_s;
            d.candidates.clear();
            for (i, s) in scored.iter().enumerate() {
                let mut poses = std::mem::take(&mut self.poses);
                poses.clear();
                let kind = if Some(i) == learned {
                    poses.extend(self.learned_poses.iter().map(|p| obs.pose.compose(*p)));
                    CandidateKind::Learned
                } else {
                    self.rollout(s.twist, |p| poses.push(obs.pose.compose(p)));
                    poses.truncate((self.cfg.horizon_s / self.cfg.step_s).ceil() as usize);
                    CandidateKind::Sampled
                };
                d.candidates.push(Candidate {
                    kind,
                    twist: s.twist,
                    poses: poses.clone(),
                    cost: s.cost,
                    admissible: s.admissible,
                });
                self.poses = poses;
            }
        }
        let cmd = match best {
            Some(i) => scored[i].twist,
            None => self.fallback(obs, &window),
        };
        self.scored = scored;
        cmd
    }
}

impl Planner for Dwa {
    fn name(&self) -> &str {
        match self.policy.as_ref().map(Policy::kind) {
            None => "dwa",
            Some(PolicyKind::Td3) => "td3-dwa",
            Some(PolicyKind::Dqn) => "dqn-dwa",
        }
    }

    fn reset(&mut self, episode: &EpisodeStart) -> Result<(), PlanError> {
        self.route = None;
        if let Some((predictor, histories)) = self.predictor.as_mut() {
            predictor.reset(&episode.map);
            histories.reset();
        }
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

    fn learned_chosen(&self) -> Option<bool> {
        self.policy.as_ref().map(|_| self.chose_learned)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dwa() -> Dwa {
        Dwa::new(&RobotConfig::default(), 0.1, &PlannerConfig::default())
    }

    use crate::testing::{corridor, obs};

    #[test]
    fn drives_straight_at_speed_in_a_clear_corridor() {
        let mut p = dwa();
        let mut v = Twist::new(1.2, 0.0);
        let c = corridor(1.0);
        for _ in 0..5 {
            let cmd = p.plan(&obs(v, Point2::new(8.0, 0.0), &c));
            assert!(cmd.v > 1.15, "{cmd:?}");
            assert!(cmd.w.abs() < 0.1, "{cmd:?}");
            v = cmd;
        }
    }

    #[test]
    fn turns_with_a_wall_ahead() {
        // A 2 m wall across the straight line to the goal (x = 3, y in
        // [2, 4]); the map has it, so the global path bends round one end.
        let mut map = common::grid::OccupancyGrid::new(8.0, 6.0, 0.1);
        for row in 20..40 {
            for col in 29..31 {
                let i = map.index(col, row);
                map.occupied[i] = true;
            }
        }
        let start = Pose2::new(1.0, 3.0, 0.0);
        let goal = Point2::new(7.0, 3.0);
        let mut p = dwa();
        p.reset(&EpisodeStart {
            map,
            start,
            goal,
            world: None,
        })
        .unwrap();
        let mut pose = start;
        let mut vel = Twist::new(0.8, 0.0);
        let mut turned = false;
        for _ in 0..150 {
            let here = pose;
            let wall = move |a: f32| {
                let (s, c) = (here.theta + a).sin_cos();
                if c.abs() <= 1e-6 {
                    return 10.0;
                }
                let t = (2.95 - here.x) / c;
                let y = here.y + t * s;
                if t >= 0.0 && (2.0..=4.0).contains(&y) {
                    t
                } else {
                    10.0
                }
            };
            let mut o = obs(vel, goal, &wall);
            o.pose = pose;
            let cmd = p.plan(&o);
            turned |= cmd.w.abs() > 0.3;
            pose = common::kinematics::integrate_arc(pose, cmd, 0.1);
            vel = cmd;
            let near_wall = pose.x > 2.95 - 0.2
                && pose.x < 3.15 + 0.2
                && pose.y > 2.0 - 0.2
                && pose.y < 4.0 + 0.2;
            assert!(!near_wall, "touched the wall at {pose:?}");
            if pose.position().distance(goal) < 0.3 {
                break;
            }
        }
        assert!(turned);
        assert!(
            pose.position().distance(goal) < 0.3,
            "went round the wall to the goal: {pose:?}"
        );
    }

    #[test]
    fn stops_when_it_cannot_avoid_an_obstacle() {
        let mut p = dwa();
        // Boxed in at 0.3 m all round, the nearest point a little to the
        // left: no sample stays clear.
        let cmd = p.plan(&obs(Twist::new(1.0, 0.0), Point2::new(5.0, 0.0), &|_| 0.3));
        let mut d = Deliberation::default();
        let cmd2 = p.plan_explained(
            &obs(Twist::new(1.0, 0.0), Point2::new(5.0, 0.0), &|_| 0.3),
            &mut d,
        );
        assert_eq!(cmd, cmd2);
        assert!(d.chosen.is_none() && d.candidates.iter().all(|c| !c.admissible));
        // Decelerate as hard as allowed: 1.0 - 2.5 * 0.1.
        assert!((cmd.v - 0.75).abs() < 1e-5, "{cmd:?}");
        // ... and turns away (right) from the nearest point on the left.
        assert!((cmd.w + 0.32).abs() < 1e-5, "{cmd:?}");
    }

    #[test]
    fn never_commands_beyond_the_acceleration_limits() {
        let mut p = dwa();
        // 2.5 m/s^2 and 3.2 rad/s^2 over 0.1 s, within [0, 1.2] x [-1.57, 1.57].
        for (v, w) in [
            (0.0, 0.0),
            (1.2, 1.57),
            (0.5, -1.0),
            (0.3, 0.2),
            (1.0, -1.57),
        ] {
            for wall in [corridor(0.6), corridor(3.0)] {
                for goal in [
                    Point2::new(3.0, 2.0),
                    Point2::new(-3.0, 0.0),
                    Point2::new(0.5, -4.0),
                ] {
                    let cmd = p.plan(&obs(Twist::new(v, w), goal, &wall));
                    assert!(
                        (cmd.v - v).abs() <= 0.25 + 1e-5 && (0.0..=1.2).contains(&cmd.v),
                        "{cmd:?} from {v}"
                    );
                    assert!(
                        (cmd.w - w).abs() <= 0.32 + 1e-5 && cmd.w.abs() <= 1.57 + 1e-6,
                        "{cmd:?} from {w}"
                    );
                }
            }
        }
        // A velocity that is not a number plans from rest.
        let cmd = p.plan(&obs(
            Twist::new(f32::NAN, 0.0),
            Point2::new(3.0, 0.0),
            &corridor(2.0),
        ));
        assert!(cmd.v <= 0.25 && cmd.w.abs() <= 0.32, "{cmd:?}");
    }

    #[test]
    fn keeps_the_safety_margin_to_the_true_distance() {
        // A wall 1 m ahead across the corridor: rollouts that end closer
        // than radius + margin to its true position are not chosen.
        let mut p = dwa();
        let wall = |a: f32| {
            let c = a.cos();
            if c > 1e-3 { (1.0 / c).min(10.0) } else { 10.0 }
        };
        let mut d = Deliberation::default();
        p.plan_explained(
            &obs(Twist::new(1.0, 0.0), Point2::new(5.0, 0.0), &wall),
            &mut d,
        );
        for c in d.candidates.iter().filter(|c| c.admissible) {
            for q in &c.poses {
                assert!(
                    1.0 - q.x >= 0.2 + 0.05 - 1e-4,
                    "{:?} reaches x = {}",
                    c.twist,
                    q.x
                );
            }
        }
    }

    /// Whether standing still (v = 0, no turn) was admissible.
    fn standing_admissible(d: &Deliberation) -> Option<bool> {
        d.candidates
            .iter()
            .find(|c| c.twist.v == 0.0 && c.twist.w.abs() < 0.1)
            .map(|c| c.admissible)
    }

    #[test]
    fn a_pedestrian_walking_at_the_robot_makes_standing_still_inadmissible() {
        // Standing at the origin, facing +x; a pedestrian 1.5 m to the right
        // walks straight at the robot at 1 m/s.
        let mut o = obs(Twist::new(0.0, 0.0), Point2::new(6.0, 0.0), &corridor(3.0));
        o.pedestrian_count = 1;
        o.pedestrians[0] = common::graph::PedestrianObs {
            position: Point2::new(0.0, -1.5),
            velocity: Point2::new(0.0, 1.0),
            radius: 0.3,
        };
        let mut p = dwa();
        let mut d = Deliberation::default();
        let cmd = p.plan_explained(&o, &mut d);
        assert_eq!(standing_admissible(&d), Some(false));
        assert!(cmd.v > 0.2, "moves out of the way: {cmd:?}");
        // Every admissible candidate keeps the margin to the pedestrian at
        // each pose's time.
        for c in d.candidates.iter().filter(|c| c.admissible) {
            for (k, q) in c.poses.iter().enumerate() {
                let ped = Point2::new(0.0, -1.5 + (k + 1) as f32 * 0.1);
                assert!(
                    q.position().distance(ped) - 0.5 >= 0.1 - 1e-4,
                    "{:?} at {k}",
                    c.twist
                );
            }
        }
        // The paper's scan-only check does not see it coming.
        let mut cfg = PlannerConfig::default();
        cfg.dwa.pedestrian_horizon_s = 0.0;
        let mut p = Dwa::new(&RobotConfig::default(), 0.1, &cfg);
        p.plan_explained(&o, &mut d);
        assert_eq!(standing_admissible(&d), Some(true));
    }

    #[test]
    fn horizon_growth_keeps_a_margin_that_widens_with_the_prediction() {
        // Standing at the origin; a pedestrian passes 0.75 m to the left at
        // 1 m/s, closest 1.5 s ahead with a 0.25 m gap (more than the
        // 0.1 m margin). Grown by 0.2 m per second ahead, it is 0.05 m
        // too close there: standing is no longer admissible.
        let mut o = obs(Twist::new(0.0, 0.0), Point2::new(6.0, 0.0), &corridor(3.0));
        o.pedestrian_count = 1;
        o.pedestrians[0] = common::graph::PedestrianObs {
            position: Point2::new(-1.5, 0.75),
            velocity: Point2::new(1.0, 0.0),
            radius: 0.3,
        };
        let mut d = Deliberation::default();
        dwa().plan_explained(&o, &mut d);
        assert_eq!(standing_admissible(&d), Some(true));
        let mut cfg = PlannerConfig::default();
        cfg.dwa.horizon_growth = 0.2;
        let mut p = Dwa::new(&RobotConfig::default(), 0.1, &cfg);
        p.plan_explained(&o, &mut d);
        assert_eq!(standing_admissible(&d), Some(false));
        for c in d.candidates.iter().filter(|c| c.admissible) {
            for (k, q) in c.poses.iter().enumerate() {
                let t = (k + 1) as f32 * 0.1;
                let ped = Point2::new(-1.5 + t, 0.75);
                assert!(
                    q.position().distance(ped) - 0.5 - 0.2 * t >= 0.1 - 1e-4,
                    "{:?} at {k}",
                    c.twist
                );
            }
        }
    }

    #[test]
    fn braking_admits_driving_on_where_the_robot_could_still_stop() {
        // Driving at 1 m/s along +x; a pedestrian 2.4 m ahead and 2 m to
        // the right crosses the robot's line in 2 s. Held at 1.2 m/s for
        // the whole horizon, going straight on meets it there; one period
        // and then the hardest braking stops 0.4 m on, far from it.
        let mut o = obs(Twist::new(1.0, 0.0), Point2::new(8.0, 0.0), &corridor(3.0));
        o.pedestrian_count = 1;
        o.pedestrians[0] = common::graph::PedestrianObs {
            position: Point2::new(2.4, -2.0),
            velocity: Point2::new(0.0, 1.0),
            radius: 0.25,
        };
        let fast = |d: &Deliberation| {
            d.candidates
                .iter()
                .filter(|c| c.twist.w.abs() < 0.1)
                .max_by(|a, b| a.twist.v.total_cmp(&b.twist.v))
                .map(|c| (c.twist.v, c.admissible))
                .unwrap()
        };
        let mut d = Deliberation::default();
        dwa().plan_explained(&o, &mut d);
        let (v, admissible) = fast(&d);
        assert!(v > 1.0 && !admissible, "the horizon check drops it");
        let mut cfg = PlannerConfig::default();
        cfg.dwa.braking = true;
        let mut p = Dwa::new(&RobotConfig::default(), 0.1, &cfg);
        p.plan_explained(&o, &mut d);
        assert!(fast(&d).1, "braking admits it");
        // The stop and brake-and-turn candidates are among them.
        let window = RobotConfig::default().limits().window(o.velocity, 0.1);
        assert!(
            d.candidates
                .iter()
                .any(|c| c.twist == Twist::new(window.v_min, 0.0))
        );
        // Driving at a pedestrian close ahead, walking at the robot, it
        // cannot stop in time.
        o.pedestrians[0].position = Point2::new(0.9, 0.0);
        o.pedestrians[0].velocity = Point2::new(-0.5, 0.0);
        p.plan_explained(&o, &mut d);
        assert!(!p.stops_clear(Twist::new(1.2, 0.0)));
    }

    #[test]
    fn rollout_matches_exact_integration() {
        let p = dwa();
        let t = Twist::new(1.0, 1.2);
        let mut poses = vec![];
        p.rollout(t, |q| poses.push(q));
        let mut exact = Pose2::default();
        for q in &poses {
            exact = common::kinematics::integrate_arc(exact, t, 0.1);
            assert!((q.x - exact.x).abs() < 1e-4 && (q.y - exact.y).abs() < 1e-4);
        }
        assert_eq!(poses.len(), 20);
    }

    #[test]
    fn deliberation_lists_every_sample_with_the_chosen_one_cheapest() {
        let mut p = dwa();
        let mut d = Deliberation::default();
        let cmd = p.plan_explained(
            &obs(Twist::new(0.5, 0.0), Point2::new(5.0, 1.0), &corridor(1.5)),
            &mut d,
        );
        assert_eq!(d.candidates.len(), 400);
        let i = d.chosen.unwrap();
        assert_eq!(d.candidates[i].twist, cmd);
        let min = d
            .candidates
            .iter()
            .map(|c| c.cost)
            .fold(f32::INFINITY, f32::min);
        assert_eq!(d.candidates[i].cost, min);
        assert!(d.candidates.iter().all(|c| c.poses.len() == 20));
    }

    #[test]
    fn a_predictor_of_turns_narrows_the_clearance_where_a_walker_may_turn() {
        use crate::predict::TurnFan;
        // A walker beside the robot's way, walking along it: straight on it
        // never comes near the robot's line; a fan of turns says it may.
        let mut o = crate::testing::obs(Twist::new(0.5, 0.0), Point2::new(8.0, 0.0), &|_| 10.0);
        o.pedestrian_count = 1;
        o.pedestrians[0].position = Point2::new(2.0, 1.0);
        o.pedestrians[0].velocity = Point2::new(1.0, 0.0);
        o.pedestrians[0].radius = 0.25;
        let mut cfg = PlannerConfig::default();
        // The default fan's turns are 8% likely each.
        cfg.dwa.predictor_min_weight = 0.05;
        let mut cv = Dwa::new(&RobotConfig::default(), 0.1, &cfg);
        let mut fan =
            Dwa::new(&RobotConfig::default(), 0.1, &cfg).predicting(Box::new(TurnFan::default()));
        cv.sense(&o);
        fan.sense(&o);
        let (p, t) = (Point2::new(3.0, 0.0), 1.0);
        let (a, b) = (
            cv.pedestrian_clearance(p, t),
            fan.pedestrian_clearance(p, t),
        );
        assert!((a - (1.0 - 0.45)).abs() < 1e-4, "{a}");
        assert!(b < a - 0.2, "{b} {a}");
        // Now, where every future starts, the same.
        let here = Point2::new(0.0, 0.0);
        assert!(
            (cv.pedestrian_clearance(here, 0.0) - fan.pedestrian_clearance(here, 0.0)).abs() < 1e-5
        );
    }
}
