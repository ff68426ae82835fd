//! The observation as a learned policy sees it, and the policy's action as
//! a velocity: one set of functions, used by training and inference alike.
//!
//! Observation: `[s_0 .. s_{k-1}, d, sin b, cos b, v / v_max, w / w_max]`,
//! the obstacle points min-pooled by distance into `k` equal angular
//! sectors of the full turn (sector 0 starts straight behind, -pi),
//! clipped to `scan_range` and divided by it (1 means "nothing that
//! near"; the near field, where avoiding happens, keeps its resolution
//! instead of being squeezed by a 10 m sensor range); the carrot's
//! distance over `distance_scale`, clipped to 1, and its bearing `b` as sine
//! and cosine; the velocity over its limits. The points are those of the
//! scan in the frame of the pose being encoded, so the same function
//! encodes the current pose and any pose predicted along a horizon (the
//! scan's points moved into it).
//!
//! With `pedestrians = k > 0`, the `k` nearest pedestrians follow, nearest
//! first: position (x, y) over `distance_scale` clipped to [-1, 1],
//! velocity over `v_max`, and 1 for a pedestrian present (0, with zeros,
//! for a missing one), all in the frame of the pose being encoded. The
//! default, 0, is the paper's observation. `order = "ttc"` lists them
//! soonest to collide first instead, and `relative` gives their
//! velocities relative to the robot's ([`PedestrianOrder`]).
//!
//! Action: `a` in `[-1, 1]^2` spans the dynamic window, `-1` its lower
//! edge and `1` its upper, so every action is feasible.

use crate::{check, field};
use serde::{Deserialize, Serialize};

use crate::kinematics::{DynamicWindow, Point2, Twist, VelocityLimits};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EncodingConfig {
    /// Angular sectors the scan is min-pooled into. Default 36.
    pub sectors: usize,
    /// Sector distances are clipped to this and divided by it (or by the
    /// sensor's range where that is shorter), m. Default 3.
    pub scan_range: f32,
    /// Carrot distances are divided by this and clipped to 1, m. Default 5.
    pub distance_scale: f32,
    /// The nearest pedestrians in the observation (five numbers each).
    /// Default 0 (none: the paper's observation).
    pub pedestrians: usize,
    /// Which `pedestrians` are listed, and in what order. Default
    /// `distance`.
    pub order: PedestrianOrder,
    /// Pedestrian velocities relative to the robot's (the pedestrian's
    /// velocity less the robot's forward velocity, in the robot's frame)
    /// rather than over the ground. Default false.
    pub relative: bool,
}

/// How the pedestrians of an observation are chosen and ordered.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PedestrianOrder {
    /// Nearest first, by centre distance.
    #[default]
    Distance,
    /// Soonest first by time to collision, each pedestrian a disc of
    /// [`TTC_RADII`] around the robot, on the two's current velocities
    /// (the robot driving straight on); those that never touch follow,
    /// nearest first. The time to collision is what people react to
    /// (Karamouzas, Skinner & Guy 2014, "Universal power law governing
    /// pedestrian interactions"), where distance lists a walker that
    /// leaves before one that closes in.
    Ttc,
}

/// The robot's and a pedestrian's radii together, as the `ttc` order
/// assumes them (the benchmark's 0.2 m robot and a 0.3 m pedestrian), m.
pub const TTC_RADII: f32 = 0.5;

impl Default for EncodingConfig {
    fn default() -> Self {
        Self {
            sectors: 36,
            scan_range: 3.0,
            distance_scale: 5.0,
            pedestrians: 0,
            order: PedestrianOrder::Distance,
            relative: false,
        }
    }
}

/// The most sectors an encoding may pool the scan into.
pub const MAX_SECTORS: usize = 360;

/// An encoding setting out of its range: the field, its value, and what
/// is asked of it.
pub type BadEncoding = crate::check::Bad;

impl EncodingConfig {
    /// Length of an encoded observation.
    pub fn dims(&self) -> usize {
        self.sectors.max(1) + 5 + 5 * self.pedestrians
    }

    /// Checks the sizes and scales before anything is sized from them
    /// (a policy file's header is untrusted input): sectors in
    /// 1..=[`MAX_SECTORS`], pedestrians at most
    /// [`crate::graph::MAX_PEDESTRIANS`] (what an observation carries), and
    /// finite positive scales.
    pub fn check(&self) -> Result<(), BadEncoding> {
        check::count(field!("encoding", self.sectors), 1, MAX_SECTORS)?;
        check::count(
            field!("encoding", self.pedestrians),
            0,
            crate::graph::MAX_PEDESTRIANS,
        )?;
        check::positive(field!("encoding", self.scan_range))?;
        check::positive(field!("encoding", self.distance_scale))?;
        Ok(())
    }
}

/// The fastest a walker's velocity in an observation can be, m/s: well
/// above any walking or running person (sprinters peak near 12 m/s, the
/// crowd models here cap walkers near 1.7 m/s) and above a tracker's
/// noisy estimate, so a bound built on it refuses only what no person,
/// simulated or tracked, produces.
pub const WALKER_SPEED_BOUND: f32 = 10.0;

impl EncodingConfig {
    /// The range `(lo, hi)` of every component of an encoded observation
    /// for a robot of top speed `v_max` (m/s): sector distances, the
    /// carrot's distance and a walker's presence in [0, 1], bearings and
    /// walker positions in [-1, 1], the robot's own velocities over their
    /// limits within [-4, 4] (their limits may be the planner's, below
    /// the robot's), a walker's velocity within [`WALKER_SPEED_BOUND`]
    /// plus the robot's top speed (relative velocities), over `v_max`.
    /// Untrusted transitions are checked against these.
    pub fn component_ranges(&self, v_max: f32) -> Vec<(f32, f32)> {
        let k = self.sectors.max(1);
        let walker = (WALKER_SPEED_BOUND + v_max) / v_max;
        let mut out = vec![(0.0, 1.0); k];
        out.extend([
            (0.0, 1.0),
            (-1.0, 1.0),
            (-1.0, 1.0),
            (-4.0, 4.0),
            (-4.0, 4.0),
        ]);
        for _ in 0..self.pedestrians {
            out.extend([
                (-1.0, 1.0),
                (-1.0, 1.0),
                (-walker, walker),
                (-walker, walker),
                (0.0, 1.0),
            ]);
        }
        out
    }
}

/// Writes the encoding into `out` (of length [`EncodingConfig::dims`]).
/// `points`, `carrot` and `pedestrians` (position, velocity) are in the
/// frame of the pose being encoded; `range_max` is the sensor's range.
#[allow(clippy::too_many_arguments)]
pub fn encode(
    cfg: &EncodingConfig,
    limits: &VelocityLimits,
    points: impl Iterator<Item = Point2>,
    range_max: f32,
    velocity: Twist,
    carrot: Point2,
    pedestrians: &[(Point2, Point2)],
    out: &mut [f32],
) {
    assert_eq!(out.len(), cfg.dims(), "encoding length");
    let k = cfg.sectors.max(1);
    let scale = match (range_max > 0.0, cfg.scan_range > 0.0) {
        (true, true) => range_max.min(cfg.scan_range),
        (true, false) => range_max,
        (false, true) => cfg.scan_range,
        (false, false) => 1.0,
    };
    out[..k].iter_mut().for_each(|s| *s = 1.0);
    let width = std::f32::consts::TAU / k as f32;
    for p in points {
        let d = p.x.hypot(p.y);
        if !d.is_finite() {
            continue;
        }
        let a = p.y.atan2(p.x) + std::f32::consts::PI;
        let s = ((a / width) as usize).min(k - 1);
        out[s] = out[s].min((d / scale).clamp(0.0, 1.0));
    }
    let d = carrot.x.hypot(carrot.y);
    let b = carrot.y.atan2(carrot.x);
    out[k] = (d / cfg.distance_scale).min(1.0);
    out[k + 1] = b.sin();
    out[k + 2] = b.cos();
    out[k + 3] = velocity.v / limits.v_max;
    out[k + 4] = velocity.w / limits.w_max;
    if cfg.pedestrians > 0 {
        // (position, velocity as listed, sort key)
        let own = Point2::new(velocity.v, 0.0);
        let mut near: Vec<(Point2, Point2, (f32, f32))> = pedestrians
            .iter()
            .filter(|(p, v)| p.is_finite() && v.is_finite())
            .map(|&(p, v)| {
                let rel = Point2::new(v.x - own.x, v.y - own.y);
                let d = p.x.hypot(p.y);
                let key = match cfg.order {
                    PedestrianOrder::Distance => (0.0, d),
                    PedestrianOrder::Ttc => {
                        let t = crate::kinematics::time_to_collision(p, rel, TTC_RADII);
                        if t.is_finite() {
                            (t, d)
                        } else {
                            (f32::INFINITY, d)
                        }
                    }
                };
                (p, if cfg.relative { rel } else { v }, key)
            })
            .collect();
        near.sort_by(|a, b| a.2.0.total_cmp(&b.2.0).then(a.2.1.total_cmp(&b.2.1)));
        let tail = &mut out[k + 5..];
        tail.iter_mut().for_each(|x| *x = 0.0);
        let unit = |x: f32| (x / cfg.distance_scale).clamp(-1.0, 1.0);
        for (slot, (p, v, _)) in tail.chunks_mut(5).zip(near) {
            slot.copy_from_slice(&[
                unit(p.x),
                unit(p.y),
                v.x / limits.v_max,
                v.y / limits.v_max,
                1.0,
            ]);
        }
    }
}

/// The velocity an action in `[-1, 1]^2` stands for in `window`
/// (out-of-range components, infinities included, are clamped to the
/// edges; NaN goes to the middle).
pub fn action_to_twist(action: [f32; 2], window: &DynamicWindow) -> Twist {
    let unit = |a: f32| {
        if a.is_nan() {
            0.5
        } else {
            0.5 * (a.clamp(-1.0, 1.0) + 1.0)
        }
    };
    Twist::new(
        window.v_min + unit(action[0]) * (window.v_max - window.v_min),
        window.w_min + unit(action[1]) * (window.w_max - window.w_min),
    )
}

/// The action that stands for `twist` in `window` (the inverse of
/// [`action_to_twist`]; a degenerate window maps to 0).
pub fn twist_to_action(twist: Twist, window: &DynamicWindow) -> [f32; 2] {
    let a = |x: f32, lo: f32, hi: f32| {
        if hi > lo {
            (2.0 * (x - lo) / (hi - lo) - 1.0).clamp(-1.0, 1.0)
        } else {
            0.0
        }
    };
    [
        a(twist.v, window.v_min, window.v_max),
        a(twist.w, window.w_min, window.w_max),
    ]
}

/// A discrete action set: an `n_v x n_w` grid over the window, the same
/// points as the DWA's `n_v x n_w` velocity samples (v-major: index
/// `i * n_w + j` is the i-th speed and the j-th turn rate).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActionGrid {
    pub n_v: usize,
    pub n_w: usize,
}

impl Default for ActionGrid {
    /// 5 speeds x 7 turn rates.
    fn default() -> Self {
        Self { n_v: 5, n_w: 7 }
    }
}

impl ActionGrid {
    pub fn len(&self) -> usize {
        self.n_v * self.n_w
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The window coordinates of action `index`.
    pub fn action(&self, index: usize) -> [f32; 2] {
        let coord = |k: usize, n: usize| {
            if n <= 1 {
                0.0
            } else {
                -1.0 + 2.0 * k as f32 / (n - 1) as f32
            }
        };
        [
            coord(index / self.n_w.max(1), self.n_v),
            coord(index % self.n_w.max(1), self.n_w),
        ]
    }

    /// The index of the grid point nearest `action`.
    pub fn index(&self, action: [f32; 2]) -> usize {
        let k = |a: f32, n: usize| {
            if n <= 1 || a.is_nan() {
                0
            } else {
                (((a.clamp(-1.0, 1.0) + 1.0) * 0.5 * (n - 1) as f32).round() as usize).min(n - 1)
            }
        };
        k(action[0], self.n_v) * self.n_w + k(action[1], self.n_w)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The default robot's: 1.2 m/s, 1.57 rad/s, 2.5 m/s^2, 3.2 rad/s^2.
    fn limits() -> VelocityLimits {
        crate::config::RobotConfig::default().limits()
    }

    /// `order = "ttc"` lists first the walker that closes in, however far,
    /// then those that never touch by distance; `relative` takes the
    /// robot's forward velocity off theirs.
    #[test]
    fn the_ttc_order_lists_the_walker_closing_in_first() {
        let peds = [
            // 1 m to the left, walking away: never touches.
            (Point2::new(0.0, 1.0), Point2::new(0.0, 1.0)),
            // 3 m ahead, walking at the robot: touches in 2.5 / 2 s.
            (Point2::new(3.0, 0.0), Point2::new(-1.0, 0.0)),
            // 2 m behind, standing: the robot drives away from it.
            (Point2::new(-2.0, 0.0), Point2::new(0.0, 0.0)),
        ];
        let run = |order, relative| {
            let cfg = EncodingConfig {
                pedestrians: 3,
                order,
                relative,
                ..EncodingConfig::default()
            };
            let mut out = vec![9.0; cfg.dims()];
            encode(
                &cfg,
                &limits(),
                std::iter::empty(),
                10.0,
                Twist::new(1.0, 0.0),
                Point2::new(1.0, 0.0),
                &peds,
                &mut out,
            );
            out[41..].to_vec()
        };
        let by_distance = run(PedestrianOrder::Distance, false);
        assert_eq!(&by_distance[..2], &[0.0, 0.2]);
        assert_eq!(&by_distance[5..7], &[-0.4, 0.0]);
        let by_ttc = run(PedestrianOrder::Ttc, false);
        assert_eq!(&by_ttc[..5], &[0.6, 0.0, -1.0 / 1.2, 0.0, 1.0]);
        assert_eq!(&by_ttc[5..7], &[0.0, 0.2]);
        assert_eq!(&by_ttc[10..12], &[-0.4, 0.0]);
        let relative = run(PedestrianOrder::Ttc, true);
        assert_eq!(&relative[2..4], &[-2.0 / 1.2, 0.0]);
        // The one standing behind closes at the robot's speed, backwards.
        assert_eq!(&relative[12..14], &[-1.0 / 1.2, 0.0]);
        // The header's TOML reads back, and an older one (no order, no
        // relative) means the distance order over the ground.
        let cfg = EncodingConfig {
            pedestrians: 4,
            order: PedestrianOrder::Ttc,
            relative: true,
            ..EncodingConfig::default()
        };
        let text = toml::to_string(&cfg).unwrap();
        assert!(text.contains("order = \"ttc\""), "{text}");
        assert_eq!(toml::from_str::<EncodingConfig>(&text).unwrap(), cfg);
        let old: EncodingConfig = toml::from_str("pedestrians = 4").unwrap();
        assert_eq!(
            (old.order, old.relative),
            (PedestrianOrder::Distance, false)
        );
    }

    #[test]
    fn the_nearest_pedestrians_follow_nearest_first_and_missing_ones_are_zeros() {
        let cfg = EncodingConfig {
            pedestrians: 3,
            ..EncodingConfig::default()
        };
        assert_eq!(cfg.dims(), 36 + 5 + 15);
        let peds = [
            (Point2::new(4.0, -3.0), Point2::new(0.0, 1.2)), // 5 m
            (Point2::new(1.0, 0.5), Point2::new(-0.6, 0.0)), // 1.1 m
            (Point2::new(f32::NAN, 0.0), Point2::new(0.0, 0.0)),
        ];
        let mut out = vec![9.0; cfg.dims()];
        encode(
            &cfg,
            &limits(),
            std::iter::empty(),
            10.0,
            Twist::new(0.0, 0.0),
            Point2::new(1.0, 0.0),
            &peds,
            &mut out,
        );
        let tail = &out[41..];
        assert_eq!(&tail[..5], &[0.2, 0.1, -0.5, 0.0, 1.0]);
        assert_eq!(&tail[5..10], &[0.8, -0.6, 0.0, 1.0, 1.0]);
        // The third is not a number: left out, its slot zeros.
        assert_eq!(&tail[10..], &[0.0; 5]);
        // Without the setting, the paper's observation.
        let plain = EncodingConfig::default();
        let mut short = vec![0.0; plain.dims()];
        encode(
            &plain,
            &limits(),
            std::iter::empty(),
            10.0,
            Twist::new(0.0, 0.0),
            Point2::new(1.0, 0.0),
            &peds,
            &mut short,
        );
        assert_eq!(&short[..], &out[..41]);
    }

    #[test]
    fn pools_sectors_and_places_the_carrot() {
        let cfg = EncodingConfig {
            sectors: 4,
            scan_range: 20.0,
            distance_scale: 5.0,
            pedestrians: 0,
            ..EncodingConfig::default()
        };
        // Sectors: [-pi, -pi/2) behind-right, [-pi/2, 0) front-right,
        // [0, pi/2) front-left, [pi/2, pi) behind-left.
        let points = [
            Point2::new(-5.0, -0.1), // behind, right: 0.5
            Point2::new(2.0, 0.5),   // front left: 0.206
            Point2::new(3.0, 3.0),   // front left, farther
            Point2::new(f32::NAN, 1.0),
        ];
        let mut out = vec![0.0; cfg.dims()];
        encode(
            &cfg,
            &limits(),
            points.into_iter(),
            10.0,
            Twist::new(0.6, -1.57),
            Point2::new(0.0, 2.0),
            &[],
            &mut out,
        );
        assert!((out[0] - 0.50009996).abs() < 1e-5, "{out:?}");
        assert_eq!(out[1], 1.0);
        assert!((out[2] - 0.2061553).abs() < 1e-5, "{out:?}");
        assert_eq!(out[3], 1.0);
        // The carrot 2 m to the left.
        assert!((out[4] - 0.4).abs() < 1e-6);
        assert!((out[5] - 1.0).abs() < 1e-6 && out[6].abs() < 1e-6);
        assert_eq!((out[7], out[8]), (0.5, -1.0));
        // Clipped at 3 m: the point 5 m behind reads as nothing near, the
        // one at 2.06 m as 0.687.
        let near = EncodingConfig {
            scan_range: 3.0,
            ..cfg
        };
        encode(
            &near,
            &limits(),
            points.into_iter(),
            10.0,
            Twist::new(0.6, -1.57),
            Point2::new(0.0, 2.0),
            &[],
            &mut out,
        );
        assert_eq!(out[0], 1.0);
        assert!((out[2] - 2.0615528 / 3.0).abs() < 1e-5, "{out:?}");
    }

    #[test]
    fn the_action_grid_is_the_dwa_samples_and_inverts() {
        let g = ActionGrid::default();
        assert_eq!(g.len(), 35);
        let w = limits().window(Twist::new(0.5, 0.2), 0.1);
        for i in 0..g.len() {
            assert_eq!(g.index(g.action(i)), i);
        }
        assert_eq!(g.action(0), [-1.0, -1.0]);
        assert_eq!(g.action(34), [1.0, 1.0]);
        // Index 3 * 7 + 3: the fourth of five speeds, the middle turn rate.
        let t = action_to_twist(g.action(24), &w);
        assert!((t.v - (w.v_min + 0.75 * (w.v_max - w.v_min))).abs() < 1e-6);
        assert!((t.w - 0.5 * (w.w_min + w.w_max)).abs() < 1e-6);
        assert_eq!(g.index([0.9, -0.95]), 4 * 7);
        assert_eq!(g.index([f32::NAN, 7.0]), 6);
    }

    #[test]
    fn actions_span_the_window_and_invert() {
        let w = limits().window(Twist::new(0.5, 0.0), 0.1);
        assert_eq!(
            action_to_twist([-1.0, -1.0], &w),
            Twist::new(w.v_min, w.w_min)
        );
        assert_eq!(
            action_to_twist([1.0, 1.0], &w),
            Twist::new(w.v_max, w.w_max)
        );
        assert_eq!(
            action_to_twist([5.0, f32::NAN], &w),
            Twist::new(w.v_max, 0.5 * (w.w_min + w.w_max))
        );
        assert_eq!(
            action_to_twist([f32::NEG_INFINITY, f32::INFINITY], &w),
            Twist::new(w.v_min, w.w_max)
        );
        for a in [[-0.5f32, 0.25], [0.9, -0.9], [0.0, 0.0]] {
            let back = twist_to_action(action_to_twist(a, &w), &w);
            assert!(
                (back[0] - a[0]).abs() < 1e-5 && (back[1] - a[1]).abs() < 1e-5,
                "{a:?} {back:?}"
            );
            assert!(w.contains(action_to_twist(a, &w)));
        }
    }
}
