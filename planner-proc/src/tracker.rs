//! Pedestrians estimated from the scans alone, as a robot with a 2D LiDAR
//! must: the points the static map does not explain are split into
//! clusters, each cluster becomes a disc centre, and a constant-velocity
//! Kalman filter per track (Bar-Shalom, Li & Kirubarajan, *Estimation with
//! Applications to Tracking and Navigation*, 2001, ch. 6: the white-noise
//! acceleration model) estimates its position and velocity. Measurements
//! go to tracks greedily, nearest predicted position first, within a gate.
//!
//! - A point is static when the map's occupancy grid has an occupied cell
//!   within `static_margin` of it (walls and obstacles, inflated).
//! - Consecutive beams whose end points lie closer than `cluster_gap` join
//!   one cluster; a cluster wider than `max_width` is not a person.
//! - A disc's nearest point lies one radius before its centre along the
//!   beam, so the centre is put at the cluster's nearest range plus
//!   `radius`, along the cluster's mean bearing.
//! - A track is reported once it has `confirm` hits, and dropped after
//!   `max_misses` steps without one (a pedestrian hidden a moment keeps its
//!   track, moved on by its velocity).
//!
//! Pedestrians within `static_margin` of a wall or obstacle are not seen:
//! their points read as static. The planners then keep them in the scan's
//! distance field, as any obstacle.

use common::graph::{Observation, PedestrianObs};
use common::grid::OccupancyGrid;
use common::kinematics::{Point2, Twist};
pub use common::planner_config::TrackerConfig;

use crate::{Deliberation, EpisodeStart, PlanError, Planner};

/// One axis of the constant-velocity filter: position and velocity with
/// their 2 x 2 covariance (the axes are independent in this model).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Axis {
    x: f32,
    v: f32,
    /// Covariance [[pxx, pxv], [pxv, pvv]].
    p: [f32; 3],
}

impl Axis {
    fn new(x: f32, sd: f32) -> Self {
        // Velocity unknown: a person walks up to about 1.5 m/s.
        Self {
            x,
            v: 0.0,
            p: [sd * sd, 0.0, 1.5 * 1.5],
        }
    }

    fn predict(&mut self, dt: f32, q: f32) {
        let [pxx, pxv, pvv] = self.p;
        self.x += self.v * dt;
        self.p = [
            pxx + 2.0 * dt * pxv + dt * dt * pvv + q * dt.powi(3) / 3.0,
            pxv + dt * pvv + q * dt * dt / 2.0,
            pvv + q * dt,
        ];
    }

    fn update(&mut self, z: f32, r: f32) {
        let [pxx, pxv, pvv] = self.p;
        let s = pxx + r;
        let (kx, kv) = (pxx / s, pxv / s);
        let y = z - self.x;
        self.x += kx * y;
        self.v += kv * y;
        self.p = [(1.0 - kx) * pxx, (1.0 - kx) * pxv, pvv - kv * pxv];
    }
}

#[derive(Debug, Clone, PartialEq)]
struct Track {
    x: Axis,
    y: Axis,
    hits: u32,
    misses: u32,
}

impl Track {
    fn position(&self) -> Point2 {
        Point2::new(self.x.x, self.y.x)
    }
}

/// Pedestrians tracked over an episode's scans.
#[derive(Debug, Clone)]
pub struct Tracker {
    cfg: TrackerConfig,
    /// Cells within `static_margin` of the static map.
    near_static: Option<OccupancyGrid>,
    tracks: Vec<Track>,
    /// (episode, step) of the last scan taken.
    last: Option<(u64, u32)>,
    dt: f32,
}

impl Tracker {
    /// A tracker for a robot whose scans come every `dt` seconds.
    pub fn new(cfg: TrackerConfig, dt: f32) -> Self {
        Self {
            cfg,
            near_static: None,
            tracks: Vec::new(),
            last: None,
            dt,
        }
    }

    /// A new episode on `map`: every track dropped.
    pub fn reset(&mut self, map: &OccupancyGrid) {
        self.near_static = Some(map.inflated(self.cfg.static_margin));
        self.tracks.clear();
        self.last = None;
    }

    fn is_static(&self, p: Point2) -> bool {
        match &self.near_static {
            Some(g) => g.cell_of(p).is_none_or(|(c, r)| !g.is_free(c, r)),
            None => false,
        }
    }

    /// Disc centres measured in `obs`'s scan, world frame.
    pub fn measure(&self, obs: &Observation) -> Vec<Point2> {
        let scan = &obs.scan;
        let origin = obs.pose.position();
        // (beam, range, world point) of the points the map does not explain.
        let free: Vec<(usize, f32, Point2)> = scan
            .ranges()
            .iter()
            .enumerate()
            .filter(|(_, r)| **r < scan.range_max)
            .map(|(i, &r)| {
                let (s, c) = scan.angle(i).sin_cos();
                (i, r, obs.pose.to_world(Point2::new(r * c, r * s)))
            })
            .filter(|(_, _, p)| !self.is_static(*p))
            .collect();
        let mut clusters: Vec<Vec<(usize, f32, Point2)>> = Vec::new();
        for b in free {
            match clusters.last_mut() {
                Some(c)
                    if c.last().is_some_and(|a| {
                        a.0 + 1 == b.0 && a.2.distance(b.2) < self.cfg.cluster_gap
                    }) =>
                {
                    c.push(b)
                }
                _ => clusters.push(vec![b]),
            }
        }
        // A full circle of beams: the last cluster may go on in the first.
        let full = (scan.angle_increment * scan.len as f32 - std::f32::consts::TAU).abs() < 1e-3;
        if full && clusters.len() > 1 {
            let (first, last) = (
                &clusters[0][0],
                clusters[clusters.len() - 1].last().copied(),
            );
            if let Some(last) = last
                && last.0 + 1 == scan.len as usize
                && first.0 == 0
                && last.2.distance(first.2) < self.cfg.cluster_gap
            {
                let tail = clusters.pop().unwrap_or_default();
                clusters[0].splice(0..0, tail);
            }
        }
        clusters
            .into_iter()
            .filter(|c| c.len() >= 2)
            .filter(|c| c[0].2.distance(c[c.len() - 1].2) <= self.cfg.max_width)
            .map(|c| {
                let nearest = c.iter().map(|b| b.1).fold(f32::INFINITY, f32::min);
                let (sx, sy) = c.iter().fold((0.0, 0.0), |(x, y), b| {
                    let d = Point2::new(b.2.x - origin.x, b.2.y - origin.y);
                    let n = (d.x * d.x + d.y * d.y).sqrt().max(1e-6);
                    (x + d.x / n, y + d.y / n)
                });
                let n = (sx * sx + sy * sy).sqrt().max(1e-6);
                let reach = nearest + self.cfg.radius;
                Point2::new(origin.x + sx / n * reach, origin.y + sy / n * reach)
            })
            .collect()
    }

    /// Takes `obs`'s scan (once per step) and returns the confirmed tracks.
    pub fn update(&mut self, obs: &Observation) -> Vec<PedestrianObs> {
        let now = (obs.episode, obs.step);
        if self.last != Some(now) {
            let steps = match self.last {
                Some((e, s)) if e == obs.episode && obs.step > s => obs.step - s,
                _ => 1,
            };
            self.last = Some(now);
            let dt = self.dt * steps as f32;
            for t in &mut self.tracks {
                t.x.predict(dt, self.cfg.accel_noise);
                t.y.predict(dt, self.cfg.accel_noise);
            }
            self.associate(self.measure(obs));
        }
        self.confirmed()
    }

    /// Greedy nearest-first assignment of measurements to tracks.
    fn associate(&mut self, measured: Vec<Point2>) {
        let mut pairs: Vec<(f32, usize, usize)> = Vec::new();
        for (ti, t) in self.tracks.iter().enumerate() {
            for (mi, m) in measured.iter().enumerate() {
                let d = t.position().distance(*m);
                if d < self.cfg.gate {
                    pairs.push((d, ti, mi));
                }
            }
        }
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        let (mut track_used, mut measure_used) =
            (vec![false; self.tracks.len()], vec![false; measured.len()]);
        let r = self.cfg.measurement_sd * self.cfg.measurement_sd;
        for (_, ti, mi) in pairs {
            if track_used[ti] || measure_used[mi] {
                continue;
            }
            (track_used[ti], measure_used[mi]) = (true, true);
            let t = &mut self.tracks[ti];
            t.x.update(measured[mi].x, r);
            t.y.update(measured[mi].y, r);
            t.hits += 1;
            t.misses = 0;
        }
        for (t, used) in self.tracks.iter_mut().zip(&track_used) {
            if !used {
                t.misses += 1;
            }
        }
        let max_misses = self.cfg.max_misses;
        self.tracks.retain(|t| t.misses <= max_misses);
        let sd = self.cfg.measurement_sd;
        for (m, used) in measured.iter().zip(measure_used) {
            if !used {
                self.tracks.push(Track {
                    x: Axis::new(m.x, sd),
                    y: Axis::new(m.y, sd),
                    hits: 1,
                    misses: 0,
                });
            }
        }
    }

    /// The tracks with enough hits, as the observation's pedestrians are.
    pub fn confirmed(&self) -> Vec<PedestrianObs> {
        self.tracks
            .iter()
            .filter(|t| t.hits >= self.cfg.confirm)
            .map(|t| PedestrianObs {
                position: t.position(),
                velocity: Point2::new(t.x.v, t.y.v),
                radius: self.cfg.radius,
            })
            .collect()
    }

    /// `obs` as a planner sees it with tracked pedestrians: its list of
    /// pedestrians replaced by the tracks. (The planners then leave the
    /// points the tracks explain out of their static distance field; see
    /// [`crate::static_points`].)
    pub fn observe(&mut self, obs: &Observation) -> Observation {
        let tracks = self.update(obs);
        let mut out = *obs;
        let n = tracks.len().min(common::graph::MAX_PEDESTRIANS);
        out.pedestrian_count = n as u32;
        out.pedestrians[..n].copy_from_slice(&tracks[..n]);
        out
    }
}

/// A planner that takes its pedestrians from a [`Tracker`] instead of the
/// simulator (`pedestrians = "tracked"`).
pub struct Tracked {
    inner: Box<dyn Planner>,
    tracker: Tracker,
}

impl Tracked {
    pub fn new(inner: Box<dyn Planner>, cfg: TrackerConfig, dt: f32) -> Self {
        Self {
            inner,
            tracker: Tracker::new(cfg, dt),
        }
    }
}

impl Planner for Tracked {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn reset(&mut self, episode: &EpisodeStart) -> Result<(), PlanError> {
        self.tracker.reset(&episode.map);
        self.inner.reset(episode)
    }

    fn plan(&mut self, obs: &Observation) -> Twist {
        let seen = self.tracker.observe(obs);
        self.inner.plan(&seen)
    }

    fn plan_explained(&mut self, obs: &Observation, deliberation: &mut Deliberation) -> Twist {
        let seen = self.tracker.observe(obs);
        self.inner.plan_explained(&seen, deliberation)
    }

    fn route(&self) -> Option<&crate::global::Route> {
        self.inner.route()
    }

    fn learned_chosen(&self) -> Option<bool> {
        self.inner.learned_chosen()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::graph::Scan;
    use common::kinematics::Pose2;
    use common::map::ray_circle;

    const ROOM: (f32, f32) = (10.0, 15.0);

    /// A 360-beam scan from `pose` of the room's walls and `discs`.
    fn scan(pose: Pose2, discs: &[(Point2, f32)]) -> Scan {
        let mut s = Scan::empty();
        s.len = 360;
        s.angle_min = -std::f32::consts::PI;
        s.angle_increment = std::f32::consts::TAU / 360.0;
        s.range_max = 10.0;
        for i in 0..360 {
            let a = pose.theta + s.angle(i);
            let d = Point2::new(a.cos(), a.sin());
            let o = pose.position();
            let mut r = s.range_max;
            for (t, lo, hi) in [(d.x, -o.x, ROOM.0 - o.x), (d.y, -o.y, ROOM.1 - o.y)] {
                if t > 1e-6 {
                    r = r.min(hi / t);
                } else if t < -1e-6 {
                    r = r.min(lo / t);
                }
            }
            for &(c, rad) in discs {
                if let Some(h) = ray_circle(o, d, c, rad, r) {
                    r = r.min(h);
                }
            }
            s.ranges[i] = r;
        }
        s
    }

    fn obs(step: u32, pose: Pose2, discs: &[(Point2, f32)]) -> Observation {
        let mut o = Observation::empty();
        o.step = step;
        o.pose = pose;
        o.scan = scan(pose, discs);
        o
    }

    fn room_grid() -> OccupancyGrid {
        common::map::EpisodeMap {
            width: ROOM.0,
            height: ROOM.1,
            obstacles: vec![],
            start: Pose2::default(),
            goal: Point2::default(),
        }
        .occupancy(0.1)
    }

    #[test]
    fn two_walkers_are_tracked_with_their_velocities() {
        let mut t = Tracker::new(TrackerConfig::default(), 0.1);
        t.reset(&room_grid());
        let robot = Pose2::new(5.0, 3.0, 0.7);
        let (va, vb) = (Point2::new(0.0, 1.2), Point2::new(-1.0, 0.3));
        let mut got = Vec::new();
        for k in 0..30 {
            let s = k as f32 * 0.1;
            let a = Point2::new(3.0 + va.x * s, 5.0 + va.y * s);
            let b = Point2::new(8.0 + vb.x * s, 8.0 + vb.y * s);
            got = t.update(&obs(k, robot, &[(a, 0.25), (b, 0.25)]));
            if k == 0 {
                assert!(got.is_empty(), "one hit does not confirm a track");
            }
        }
        assert_eq!(got.len(), 2, "{got:?}");
        let s = 2.9;
        for (p0, v) in [(Point2::new(3.0, 5.0), va), (Point2::new(8.0, 8.0), vb)] {
            let truth = Point2::new(p0.x + v.x * s, p0.y + v.y * s);
            let est = got
                .iter()
                .min_by(|a, b| {
                    a.position
                        .distance(truth)
                        .total_cmp(&b.position.distance(truth))
                })
                .unwrap();
            assert!(est.position.distance(truth) < 0.1, "{est:?} vs {truth:?}");
            assert!(est.velocity.distance(v) < 0.15, "{est:?} vs {v:?}");
        }
    }

    #[test]
    fn walls_are_not_pedestrians_and_a_hidden_walker_keeps_its_track_a_while() {
        let cfg = TrackerConfig::default();
        let mut t = Tracker::new(cfg.clone(), 0.1);
        t.reset(&room_grid());
        let robot = Pose2::new(5.0, 7.5, 0.0);
        // Only walls: nothing is tracked.
        for k in 0..5 {
            assert!(t.update(&obs(k, robot, &[])).is_empty());
        }
        // A walker, then gone from view for a few steps (as behind another
        // person), then gone for good.
        let p = Point2::new(7.0, 7.5);
        for k in 5..10 {
            t.update(&obs(k, robot, &[(p, 0.25)]));
        }
        for k in 10..10 + cfg.max_misses {
            assert_eq!(t.update(&obs(k, robot, &[])).len(), 1);
        }
        assert!(t.update(&obs(10 + cfg.max_misses, robot, &[])).is_empty());
    }

    #[test]
    fn the_planners_view_holds_the_tracks_and_not_their_points() {
        let mut t = Tracker::new(TrackerConfig::default(), 0.1);
        t.reset(&room_grid());
        let robot = Pose2::new(5.0, 7.5, 0.0);
        let p = Point2::new(6.5, 7.5);
        let mut seen = Observation::empty();
        for k in 0..3 {
            seen = t.observe(&obs(k, robot, &[(p, 0.25)]));
        }
        assert_eq!(seen.pedestrian_count, 1);
        assert!(seen.pedestrians[0].position.distance(p) < 0.1);
        // The points on the walker leave the static points; the walls stay.
        let all = seen.scan.points().count();
        let kept: Vec<Point2> =
            crate::static_points(&seen, common::planner_config::PedestrianSource::Tracked)
                .collect();
        assert!(
            kept.len() < all && all - kept.len() >= 5,
            "{} of {all}",
            kept.len()
        );
        assert!(kept.iter().all(|q| robot.to_world(*q).distance(p) > 0.3));
        assert_eq!(
            crate::static_points(&seen, common::planner_config::PedestrianSource::Oracle).count(),
            all
        );
        // Asked again for the same step, the tracker does not move on.
        let again = t.observe(&obs(2, robot, &[(p, 0.25)]));
        assert_eq!(again.pedestrians[0], seen.pedestrians[0]);
    }
}
