//! Where each walker will go: pedestrian predictors behind one trait
//! ([`Predictor`]), and the histories they read ([`Histories`]).
//!
//! A predictor takes one walker as the robot knows it (its tracked
//! position, velocity and recent past, [`Walker`]) and gives a few
//! possible futures ([`Mode`]: positions one control period apart, with a
//! probability; the probabilities sum to 1). Three are built in:
//!
//! - [`ConstantVelocity`]: one future, straight on at the velocity now
//!   (what the DWA family and the bound at `tau = 0` assume).
//! - [`TurnFan`]: a fan of turns (0, +-45, +-90 and 180 degrees by
//!   default), each settling on its new heading within
//!   [`TurnFan::settle_s`] at the speed now, weighted by how often walkers
//!   took each; a future that runs into the static map within its first
//!   [`TurnFan::wall_s`] is dropped and the others share its weight
//!   (walkers round walls and obstacles, they do not walk into them).
//! - [`Learned`]: a small network trained on the simulator's own crowds
//!   (training seeds only; `launch predictor-train`) from the walker's
//!   tracked history and the static map around it ([`features`]): a few
//!   futures with their probabilities.
//!
//! Where walkers turn is the information a constant-velocity prediction
//! lacks: at a waypoint, round an obstacle, before a wall. The
//! trajectory-prediction literature measures a predictor by its average
//! and final displacement errors (ADE, FDE) of the most likely future and
//! the best of the set (minADE, minFDE), and by how often the set covers
//! the true future (`launch predictor-bench`).

use std::collections::VecDeque;

use common::graph::PedestrianObs;
use common::grid::OccupancyGrid;
use common::kinematics::Point2;
use common::nets::{PlainMlp, PredictorHeader, WeightsError};

/// Past positions a history keeps, one per control period.
pub const HISTORY: usize = 17;

/// The layout of [`features`]: bump when it changes (a predictor file
/// records the one it was trained on).
pub const FEATURES_VERSION: u32 = 2;

/// Past positions the features read: every second period back to 1.6 s.
const LAGS: [usize; 8] = [2, 4, 6, 8, 10, 12, 14, 16];

/// Rays over the static map the features read, evenly round the walker.
const RAYS: usize = 16;

/// How far a ray looks, m.
const RAY_RANGE: f32 = 4.0;

/// The ray march's step, m.
const RAY_STEP: f32 = 0.1;

/// The robot is described as at most this far from a walker, m.
const ROBOT_RANGE: f32 = 5.0;

/// Feature values per walker.
pub const FEATURES: usize = 2 * LAGS.len() + 2 + RAYS + 5;

/// A walker as a predictor sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct Walker {
    pub position: Point2,
    pub velocity: Point2,
    pub radius: f32,
    /// Its positions one control period apart, oldest first, ending with
    /// `position`; at most [`HISTORY`], fewer for a young track.
    pub history: Vec<Point2>,
    /// The robot that watches it, where known: walkers that see a robot
    /// step aside, so where it is and how it moves are part of the
    /// walker's situation.
    pub robot: Option<Robot>,
}

/// The robot as a walker's situation holds it, world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Robot {
    pub position: Point2,
    pub velocity: Point2,
}

impl Robot {
    /// The robot at `pose` driving at `twist`.
    pub fn at(pose: common::kinematics::Pose2, twist: common::kinematics::Twist) -> Self {
        let (s, c) = pose.theta.sin_cos();
        Self {
            position: pose.position(),
            velocity: Point2::new(twist.v * c, twist.v * s),
        }
    }
}

impl Walker {
    /// A walker seen once: no past.
    pub fn new(position: Point2, velocity: Point2, radius: f32) -> Self {
        Self {
            position,
            velocity,
            radius,
            history: vec![position],
            robot: None,
        }
    }

    /// The position `lag` periods ago, or where its velocity puts it then
    /// for a track younger than that.
    pub fn past(&self, lag: usize, dt: f32) -> Point2 {
        let n = self.history.len();
        if lag < n {
            self.history[n - 1 - lag]
        } else {
            let oldest = self.history.first().copied().unwrap_or(self.position);
            let more = (lag + 1 - n.max(1)) as f32 * dt;
            Point2::new(
                oldest.x - self.velocity.x * more,
                oldest.y - self.velocity.y * more,
            )
        }
    }

    /// Its heading: the velocity's direction, or the last second's
    /// displacement for a walker nearly at rest, or +x.
    pub fn heading(&self, dt: f32) -> f32 {
        let v = self.velocity;
        if v.x.hypot(v.y) > 0.1 {
            return v.y.atan2(v.x);
        }
        let back = self.past(10, dt);
        let d = Point2::new(self.position.x - back.x, self.position.y - back.y);
        if d.x.hypot(d.y) > 0.05 {
            d.y.atan2(d.x)
        } else {
            0.0
        }
    }
}

/// One possible future of a walker.
#[derive(Debug, Clone, PartialEq)]
pub struct Mode {
    /// Its probability.
    pub weight: f32,
    /// Positions one control period apart, from one period after now.
    pub path: Vec<Point2>,
}

/// A predictor of walkers' futures.
pub trait Predictor: std::fmt::Debug {
    /// A copy of it, boxed (planners that hold one are cloned).
    fn boxed(&self) -> Box<dyn Predictor + Send>;

    /// A short name for tables, e.g. `"cv"`.
    fn name(&self) -> &'static str;

    /// A new episode on `map` (the static map as a map server gives it).
    fn reset(&mut self, _map: &OccupancyGrid) {}

    /// `walker`'s possible futures over `steps` periods of `dt`, into
    /// `out` (cleared first): at least one, probabilities summing to 1.
    fn predict(&self, walker: &Walker, steps: usize, dt: f32, out: &mut Vec<Mode>);
}

pub use common::planner_config::PredictorName;

impl Clone for Box<dyn Predictor + Send> {
    fn clone(&self) -> Self {
        self.boxed()
    }
}

/// Straight lines at the velocity now.
#[derive(Debug, Clone, Copy, Default)]
pub struct ConstantVelocity;

impl Predictor for ConstantVelocity {
    fn boxed(&self) -> Box<dyn Predictor + Send> {
        Box::new(*self)
    }

    fn name(&self) -> &'static str {
        "cv"
    }

    fn predict(&self, walker: &Walker, steps: usize, dt: f32, out: &mut Vec<Mode>) {
        let (p, v) = (walker.position, walker.velocity);
        out.clear();
        out.push(Mode {
            weight: 1.0,
            path: (1..=steps)
                .map(|k| {
                    let t = k as f32 * dt;
                    Point2::new(p.x + v.x * t, p.y + v.y * t)
                })
                .collect(),
        });
    }
}

/// A fan of turns; see the module's documentation.
#[derive(Debug, Clone)]
pub struct TurnFan {
    /// Each turn (rad, relative to the heading now) and its prior weight.
    pub turns: Vec<(f32, f32)>,
    /// Seconds a turn takes to settle on its new heading.
    pub settle_s: f32,
    /// A future that meets the static map this soon is dropped, s.
    pub wall_s: f32,
    /// Walkers slower than this, m/s, are predicted standing.
    pub min_speed: f32,
    /// Cells where a walker's centre cannot be (the map inflated by a
    /// walker's radius); none before the first reset.
    blocked: Option<OccupancyGrid>,
}

impl Default for TurnFan {
    /// The default fan: straight on most likely, then the half and
    /// quarter turns, then turning back.
    fn default() -> Self {
        let d = std::f32::consts::PI / 180.0;
        Self {
            turns: vec![
                (0.0, 0.6),
                (45.0 * d, 0.08),
                (-45.0 * d, 0.08),
                (90.0 * d, 0.08),
                (-90.0 * d, 0.08),
                (180.0 * d, 0.08),
            ],
            settle_s: 0.5,
            wall_s: 1.5,
            min_speed: 0.2,
            blocked: None,
        }
    }
}

/// The static map inflated by most of a walker's body: where its centre
/// does not go.
const WALKER_RADIUS: f32 = 0.15;

/// Whether `p` lies off `grid` or in an occupied cell.
fn blocked_at(grid: &OccupancyGrid, p: Point2) -> bool {
    grid.cell_of(p).is_none_or(|(c, r)| !grid.is_free(c, r))
}

impl Predictor for TurnFan {
    fn boxed(&self) -> Box<dyn Predictor + Send> {
        Box::new(self.clone())
    }

    fn name(&self) -> &'static str {
        "fan"
    }

    fn reset(&mut self, map: &OccupancyGrid) {
        self.blocked = Some(map.inflated(WALKER_RADIUS));
    }

    fn predict(&self, walker: &Walker, steps: usize, dt: f32, out: &mut Vec<Mode>) {
        let speed = walker.velocity.x.hypot(walker.velocity.y);
        if speed < self.min_speed || self.turns.is_empty() {
            return ConstantVelocity.predict(walker, steps, dt, out);
        }
        out.clear();
        let heading = walker.heading(dt);
        let settle = self.settle_s.max(dt);
        let wall = (self.wall_s / dt).round() as usize;
        // A walker already within the inflated map (brushing a wall) is
        // held to it only once it has left it.
        let blocked = self
            .blocked
            .as_ref()
            .filter(|g| !blocked_at(g, walker.position));
        for &(turn, weight) in &self.turns {
            let (mut p, mut path) = (walker.position, Vec::with_capacity(steps));
            let mut dropped = false;
            for k in 1..=steps {
                // The heading at the middle of the period: the turn
                // spread evenly over the settling time.
                let t = (k as f32 - 0.5) * dt;
                let theta = heading + turn * (t / settle).min(1.0);
                let next = Point2::new(
                    p.x + speed * dt * theta.cos(),
                    p.y + speed * dt * theta.sin(),
                );
                if blocked.is_some_and(|g| blocked_at(g, next)) {
                    if k <= wall {
                        dropped = true;
                        break;
                    }
                    // Stopped by the wall it reaches late.
                } else {
                    p = next;
                }
                path.push(p);
            }
            if !dropped {
                out.push(Mode { weight, path });
            }
        }
        let total: f32 = out.iter().map(|m| m.weight).sum();
        if out.is_empty() || total.is_nan() || total <= 0.0 {
            return ConstantVelocity.predict(walker, steps, dt, out);
        }
        out.iter_mut().for_each(|m| m.weight /= total);
    }
}

/// A walker's features for [`Learned`], in its own frame (x along its
/// heading): its past positions at [`LAGS`] periods back, relative to now
/// (metres); its speed (m/s); the share of its track's history that is
/// real (1 for a track [`HISTORY`] periods old); and the free distance
/// along [`RAYS`] rays round it over `map` (static obstacles, to
/// [`RAY_RANGE`], as a share of it); then whether the robot is known, its
/// position relative to the walker (brought within [`ROBOT_RANGE`]) and
/// its velocity.
pub fn features(walker: &Walker, map: Option<&OccupancyGrid>, dt: f32, out: &mut [f32]) {
    assert_eq!(out.len(), FEATURES, "feature length");
    let heading = walker.heading(dt);
    let (s, c) = heading.sin_cos();
    let p = walker.position;
    let local = |q: Point2| {
        let (dx, dy) = (q.x - p.x, q.y - p.y);
        (c * dx + s * dy, -s * dx + c * dy)
    };
    for (j, &lag) in LAGS.iter().enumerate() {
        let (x, y) = local(walker.past(lag, dt));
        out[2 * j] = x;
        out[2 * j + 1] = y;
    }
    let n = 2 * LAGS.len();
    out[n] = walker.velocity.x.hypot(walker.velocity.y);
    out[n + 1] = walker.history.len().min(HISTORY) as f32 / HISTORY as f32;
    for r in 0..RAYS {
        let angle = heading + std::f32::consts::TAU * r as f32 / RAYS as f32;
        let (rs, rc) = angle.sin_cos();
        let mut free = RAY_RANGE;
        if let Some(map) = map {
            let mut d = RAY_STEP;
            while d <= RAY_RANGE {
                if blocked_at(map, Point2::new(p.x + rc * d, p.y + rs * d)) {
                    free = d - RAY_STEP;
                    break;
                }
                d += RAY_STEP;
            }
        }
        out[n + 2 + r] = free / RAY_RANGE;
    }
    let o = n + 2 + RAYS;
    match walker.robot {
        Some(robot) if robot.position.is_finite() && robot.velocity.is_finite() => {
            let (x, y) = local(robot.position);
            let d = x.hypot(y);
            let k = if d > ROBOT_RANGE {
                ROBOT_RANGE / d
            } else {
                1.0
            };
            let v = robot.velocity;
            out[o..o + 5].copy_from_slice(&[
                1.0,
                k * x,
                k * y,
                c * v.x + s * v.y,
                -s * v.x + c * v.y,
            ]);
        }
        _ => out[o..o + 5].copy_from_slice(&[0.0, ROBOT_RANGE, 0.0, 0.0, 0.0]),
    }
}

/// A predictor file that could not be used.
#[derive(Debug, thiserror::Error)]
pub enum PredictorError {
    #[error(transparent)]
    Weights(#[from] WeightsError),
    #[error(
        "a predictor of {found} features; this build computes {FEATURES} (layout {FEATURES_VERSION})"
    )]
    Features { found: usize },
    #[error("a predictor of feature layout {found}; this build computes layout {FEATURES_VERSION}")]
    Layout { found: u32 },
    #[error("the learned predictor needs a predictor file (launch predictor-train writes one)")]
    Missing,
    #[error("reading {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
}

/// The predictor trained on the simulator's crowds; see the module's
/// documentation.
#[derive(Debug, Clone)]
pub struct Learned {
    header: PredictorHeader,
    net: PlainMlp,
    map: Option<OccupancyGrid>,
}

/// The learned predictor shipped in `weights/`, built into the binary
/// (`launch predictor-train --out weights/predictor.bin` made it).
pub fn shipped_predictor() -> &'static [u8] {
    include_bytes!("../../weights/predictor.bin")
}

impl Learned {
    /// The shipped predictor.
    pub fn shipped() -> Result<Self, PredictorError> {
        Self::from_bytes(shipped_predictor())
    }

    /// A predictor from a predictor file's bytes (`launch
    /// predictor-train` writes them).
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, PredictorError> {
        let (header, net) = common::nets::predictor_from_bytes(bytes)?;
        if header.features != FEATURES_VERSION {
            return Err(PredictorError::Layout {
                found: header.features,
            });
        }
        if header.inputs != FEATURES {
            return Err(PredictorError::Features {
                found: header.inputs,
            });
        }
        Ok(Self {
            net: PlainMlp::from_predictor(&net),
            header,
            map: None,
        })
    }

    pub fn from_file(path: &std::path::Path) -> Result<Self, PredictorError> {
        let bytes = std::fs::read(path).map_err(|source| PredictorError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_bytes(&bytes)
    }

    pub fn header(&self) -> &PredictorHeader {
        &self.header
    }

    /// The network's raw outputs for rows of [`features`].
    pub fn outputs(&self, x: &[f32], rows: usize) -> Vec<f32> {
        let mut out = Vec::new();
        self.net.forward(x, rows, &mut out);
        out
    }
}

/// The futures of one walker from the network's `outputs` (a row), in the
/// world frame at periods of `dt`: each future's points, `point_s` apart,
/// joined by straight lines from the walker's position and continued
/// beyond the last at the last segment's velocity; probabilities by the
/// softmax of the logits.
pub fn decode(
    header: &PredictorHeader,
    outputs: &[f32],
    walker: &Walker,
    steps: usize,
    dt: f32,
    out: &mut Vec<Mode>,
) {
    let (k, n) = (header.modes, header.points);
    out.clear();
    let heading = walker.heading(dt);
    let (s, c) = heading.sin_cos();
    let p = walker.position;
    let world = |x: f32, y: f32| Point2::new(p.x + c * x - s * y, p.y + s * x + c * y);
    let logits = &outputs[2 * k * n..2 * k * n + k];
    let top = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let exp: Vec<f32> = logits.iter().map(|l| (l - top).exp()).collect();
    let total: f32 = exp.iter().sum();
    for m in 0..k {
        let pts = &outputs[2 * n * m..2 * n * (m + 1)];
        let at = |j: usize| -> (f32, f32) {
            if j == 0 {
                (0.0, 0.0)
            } else {
                (pts[2 * (j - 1)], pts[2 * (j - 1) + 1])
            }
        };
        let path = (1..=steps)
            .map(|step| {
                let t = step as f32 * dt / header.point_s;
                let j = (t.floor() as usize).min(n - 1);
                let f = t - j as f32;
                let (a, b) = (at(j), at(j + 1));
                let (x, y) = (a.0 + (b.0 - a.0) * f, a.1 + (b.1 - a.1) * f);
                world(x, y)
            })
            .collect();
        out.push(Mode {
            weight: if total > 0.0 && total.is_finite() {
                exp[m] / total
            } else {
                1.0 / k as f32
            },
            path,
        });
    }
    if out.iter().any(|m| m.path.iter().any(|q| !q.is_finite())) {
        ConstantVelocity.predict(walker, steps, dt, out);
    }
}

impl Predictor for Learned {
    fn boxed(&self) -> Box<dyn Predictor + Send> {
        Box::new(self.clone())
    }

    fn name(&self) -> &'static str {
        "learned"
    }

    fn reset(&mut self, map: &OccupancyGrid) {
        self.map = Some(map.clone());
    }

    fn predict(&self, walker: &Walker, steps: usize, dt: f32, out: &mut Vec<Mode>) {
        let mut x = [0.0; FEATURES];
        features(walker, self.map.as_ref(), dt, &mut x);
        let y = self.outputs(&x, 1);
        decode(&self.header, &y, walker, steps, dt, out);
    }
}

/// A predictor by name: the learned one from the predictor file's bytes
/// `learned`.
pub fn by_name(
    name: PredictorName,
    learned: Option<&[u8]>,
) -> Result<Box<dyn Predictor + Send>, PredictorError> {
    Ok(match name {
        PredictorName::Cv => Box::new(ConstantVelocity),
        PredictorName::Fan => Box::new(TurnFan::default()),
        PredictorName::Learned => Box::new(Learned::from_bytes(
            learned.ok_or(PredictorError::Missing)?,
        )?),
    })
}

/// One walker's history under way.
#[derive(Debug, Clone)]
struct Track {
    positions: VecDeque<Point2>,
    velocity: Point2,
    radius: f32,
}

/// The walkers of an episode with their recent past: each step's list of
/// pedestrians (tracked or the simulator's) joined to the last step's,
/// nearest predicted position first within [`Histories::gate`] metres.
/// A walker missing from a step loses its history.
#[derive(Debug, Clone)]
pub struct Histories {
    tracks: Vec<Track>,
    /// The walkers of the last update.
    walkers: Vec<Walker>,
    dt: f32,
    /// How far a walker may be from where its last position and velocity
    /// put it and still be the same, m.
    pub gate: f32,
    /// (episode, step) of the last update.
    last: Option<(u64, u32)>,
}

impl Histories {
    pub fn new(dt: f32) -> Self {
        Self {
            tracks: Vec::new(),
            walkers: Vec::new(),
            dt,
            gate: 0.6,
            last: None,
        }
    }

    /// A new episode: every history dropped.
    pub fn reset(&mut self) {
        self.tracks.clear();
        self.walkers.clear();
        self.last = None;
    }

    /// Takes in one step's pedestrians (once per step: a second call for
    /// the same `(episode, step)` changes nothing) and returns the walkers
    /// with their histories, in the order of `pedestrians` (those not
    /// finite left out).
    pub fn update(&mut self, episode: u64, step: u32, pedestrians: &[PedestrianObs]) -> &[Walker] {
        if self.last == Some((episode, step)) {
            return &self.walkers;
        }
        let consecutive = matches!(self.last, Some((e, s)) if e == episode && s + 1 == step);
        self.last = Some((episode, step));
        let seen: Vec<&PedestrianObs> = pedestrians
            .iter()
            .filter(|p| p.position.is_finite() && p.velocity.is_finite() && p.radius.is_finite())
            .collect();
        let old = if consecutive {
            std::mem::take(&mut self.tracks)
        } else {
            Vec::new()
        };
        let mut pairs: Vec<(f32, usize, usize)> = Vec::new();
        for (ti, t) in old.iter().enumerate() {
            let last = t.positions.back().copied().unwrap_or_default();
            let ahead = Point2::new(
                last.x + t.velocity.x * self.dt,
                last.y + t.velocity.y * self.dt,
            );
            for (pi, p) in seen.iter().enumerate() {
                let d = ahead.distance(p.position);
                if d < self.gate {
                    pairs.push((d, ti, pi));
                }
            }
        }
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut owner: Vec<Option<usize>> = vec![None; seen.len()];
        let mut used = vec![false; old.len()];
        for (_, ti, pi) in pairs {
            if !used[ti] && owner[pi].is_none() {
                used[ti] = true;
                owner[pi] = Some(ti);
            }
        }
        let mut old: Vec<Option<Track>> = old.into_iter().map(Some).collect();
        self.tracks = seen
            .iter()
            .zip(&owner)
            .map(|(p, o)| {
                let mut positions = o
                    .and_then(|ti| old[ti].take())
                    .map_or_else(VecDeque::new, |t| t.positions);
                positions.push_back(p.position);
                while positions.len() > HISTORY {
                    positions.pop_front();
                }
                Track {
                    positions,
                    velocity: p.velocity,
                    radius: p.radius,
                }
            })
            .collect();
        self.walkers = self
            .tracks
            .iter()
            .map(|t| Walker {
                position: t.positions.back().copied().unwrap_or_default(),
                velocity: t.velocity,
                radius: t.radius,
                history: t.positions.iter().copied().collect(),
                robot: None,
            })
            .collect();
        &self.walkers
    }

    pub fn walkers(&self) -> &[Walker] {
        &self.walkers
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn walker(v: Point2) -> Walker {
        Walker::new(Point2::new(5.0, 5.0), v, 0.25)
    }

    #[test]
    fn constant_velocity_goes_straight_on() {
        let mut out = Vec::new();
        ConstantVelocity.predict(&walker(Point2::new(1.0, 0.5)), 20, 0.1, &mut out);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].weight, 1.0);
        let end = out[0].path[19];
        assert!(end.distance(Point2::new(7.0, 6.0)) < 1e-5, "{end:?}");
    }

    #[test]
    fn the_fan_turns_each_way_settles_and_sums_to_one() {
        let fan = TurnFan::default();
        let mut out = Vec::new();
        fan.predict(&walker(Point2::new(1.0, 0.0)), 30, 0.1, &mut out);
        assert_eq!(out.len(), 6);
        let total: f32 = out.iter().map(|m| m.weight).sum();
        assert!((total - 1.0).abs() < 1e-5);
        // Straight on: 3 m along x in 3 s.
        assert!(out[0].path[29].distance(Point2::new(8.0, 5.0)) < 1e-4);
        // The quarter turn to the left ends heading +y: its last second
        // moves along y only.
        let left = &out[3].path;
        let (a, b) = (left[19], left[29]);
        assert!(
            (b.x - a.x).abs() < 1e-4 && (b.y - a.y - 1.0).abs() < 1e-4,
            "{a:?} {b:?}"
        );
        // Turning back: behind where it started after 3 s.
        assert!(out[5].path[29].x < 5.0);
        // Every future walks at the speed now.
        for m in &out {
            let step = m.path[1].distance(m.path[0]);
            assert!((step - 0.1).abs() < 1e-4, "{step}");
        }
    }

    #[test]
    fn the_fan_drops_the_futures_that_walk_into_a_wall() {
        // A walker 0.6 m from the room's right wall, walking at it: it
        // must turn, so straight on and the half turns are gone.
        let mut map = OccupancyGrid::new(6.0, 6.0, 0.1);
        for r in 0..60 {
            for c in 0..60 {
                if c == 0 || r == 0 || c == 59 || r == 59 {
                    let i = map.index(c, r);
                    map.occupied[i] = true;
                }
            }
        }
        let mut fan = TurnFan::default();
        fan.reset(&map);
        let w = Walker::new(Point2::new(5.3, 3.0), Point2::new(1.0, 0.0), 0.25);
        let mut out = Vec::new();
        fan.predict(&w, 30, 0.1, &mut out);
        assert_eq!(
            out.len(),
            3,
            "{:?}",
            out.iter().map(|m| m.path[29]).collect::<Vec<_>>()
        );
        let total: f32 = out.iter().map(|m| m.weight).sum();
        assert!((total - 1.0).abs() < 1e-5);
        for m in &out {
            assert!(m.path.iter().all(|p| p.x < 5.8), "{:?}", m.path);
        }
        // A walker at rest: standing, one future.
        fan.predict(&walker(Point2::new(0.05, 0.0)), 10, 0.1, &mut out);
        assert_eq!(out.len(), 1);
    }

    #[test]
    fn histories_follow_each_walker_and_restart_after_a_gap() {
        let mut h = Histories::new(0.1);
        let ped = |x: f32, y: f32| PedestrianObs {
            position: Point2::new(x, y),
            velocity: Point2::new(1.0, 0.0),
            radius: 0.25,
        };
        for step in 0..20u32 {
            let x = 0.1 * step as f32;
            // The list's order changes from step to step.
            let list = if step % 2 == 0 {
                vec![ped(x, 0.0), ped(x, 2.0)]
            } else {
                vec![ped(x, 2.0), ped(x, 0.0)]
            };
            h.update(0, step, &list);
        }
        let w = h.walkers();
        assert_eq!(w.len(), 2);
        for w in w {
            assert_eq!(w.history.len(), HISTORY);
            // One walker's past only: the same y throughout.
            assert!(w.history.iter().all(|p| (p.y - w.position.y).abs() < 1e-6));
            assert!((w.past(10, 0.1).x - (w.position.x - 1.0)).abs() < 1e-5);
        }
        // A skipped step starts every history again.
        h.update(0, 25, &[ped(2.5, 0.0)]);
        assert_eq!(h.walkers()[0].history.len(), 1);
        // So does a new episode, and what is not finite is left out.
        h.update(1, 0, &[ped(f32::NAN, 0.0), ped(1.0, 1.0)]);
        assert_eq!(h.walkers().len(), 1);
        // A young track's past comes from its velocity.
        let young = &h.walkers()[0];
        assert!((young.past(5, 0.1).x - 0.5).abs() < 1e-5);
    }

    #[test]
    fn features_are_in_the_walkers_frame() {
        // The same walk, turned by 90 degrees, gives the same features.
        let mut map = OccupancyGrid::new(20.0, 20.0, 0.1);
        let walk = |turned: bool| {
            let mut w = Walker::new(Point2::new(10.0, 10.0), Point2::default(), 0.25);
            w.history = (0..HISTORY)
                .map(|k| {
                    let t = (k as f32 - (HISTORY - 1) as f32) * 0.1;
                    let (x, y) = (1.1 * t, 0.2 * t * t);
                    if turned {
                        Point2::new(10.0 - y, 10.0 + x)
                    } else {
                        Point2::new(10.0 + x, 10.0 + y)
                    }
                })
                .collect();
            w.velocity = if turned {
                Point2::new(0.0, 1.1)
            } else {
                Point2::new(1.1, 0.0)
            };
            w
        };
        let (mut a, mut b) = ([0.0; FEATURES], [0.0; FEATURES]);
        features(&walk(false), Some(&map), 0.1, &mut a);
        features(&walk(true), Some(&map), 0.1, &mut b);
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-4, "{a:?}\n{b:?}");
        }
        assert!((a[2 * LAGS.len()] - 1.1).abs() < 1e-6);
        // Every ray free in an empty map; a wall 1 m ahead shortens the
        // first ray to about 1 m.
        let rays = 2 * LAGS.len() + 2;
        assert!(a[rays..rays + RAYS].iter().all(|&r| r == 1.0));
        // No robot known.
        assert_eq!(a[rays + RAYS], 0.0);
        for r in 0..200 {
            let i = map.index(111, r);
            map.occupied[i] = true;
        }
        features(&walk(false), Some(&map), 0.1, &mut a);
        let ahead = a[rays] * RAY_RANGE;
        assert!((0.9..=1.2).contains(&ahead), "{ahead}");
    }
}
