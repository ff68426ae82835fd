//! The differential-drive robot's motion: the unicycle model of the paper's
//! eq. (1), integrated exactly over a step, and the velocity limits that
//! make a dynamic window (eqs. 2-3).

use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};

/// A planar pose in the world frame: metres and radians, `theta` in (-pi, pi].
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[repr(C)]
pub struct Pose2 {
    pub x: f32,
    pub y: f32,
    pub theta: f32,
}

/// A point in the world frame, metres.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[repr(C)]
pub struct Point2 {
    pub x: f32,
    pub y: f32,
}

/// Linear (`v`, m/s) and angular (`w`, rad/s) velocity of a unicycle.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[repr(C)]
pub struct Twist {
    pub v: f32,
    pub w: f32,
}

impl Pose2 {
    pub const fn new(x: f32, y: f32, theta: f32) -> Self {
        Self { x, y, theta }
    }

    pub fn position(&self) -> Point2 {
        Point2::new(self.x, self.y)
    }

    /// A world point expressed in this pose's frame (x ahead, y to the left).
    pub fn to_local(&self, p: Point2) -> Point2 {
        let (s, c) = self.theta.sin_cos();
        let (dx, dy) = (p.x - self.x, p.y - self.y);
        Point2::new(c * dx + s * dy, -s * dx + c * dy)
    }

    /// A pose given in this pose's frame, expressed in the world frame.
    pub fn compose(&self, p: Pose2) -> Pose2 {
        let w = self.to_world(p.position());
        Pose2::new(w.x, w.y, wrap_angle(self.theta + p.theta))
    }

    /// A point of this pose's frame expressed in the world frame.
    pub fn to_world(&self, p: Point2) -> Point2 {
        let (s, c) = self.theta.sin_cos();
        Point2::new(self.x + c * p.x - s * p.y, self.y + s * p.x + c * p.y)
    }
}

impl Point2 {
    pub fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite()
    }

    pub const fn new(x: f32, y: f32) -> Self {
        Self { x, y }
    }

    /// Euclidean distance (a plain square root: coordinates here are
    /// metres in a room, far from overflow, and `hypot` is several times
    /// slower).
    pub fn distance(&self, other: Point2) -> f32 {
        let (dx, dy) = (self.x - other.x, self.y - other.y);
        (dx * dx + dy * dy).sqrt()
    }
}

impl Twist {
    pub const fn new(v: f32, w: f32) -> Self {
        Self { v, w }
    }

    pub fn is_finite(&self) -> bool {
        self.v.is_finite() && self.w.is_finite()
    }
}

/// Seconds until two discs moving at constant velocities touch: `d` the
/// second's centre relative to the first's, `u` its velocity relative to
/// the first's, `radii` the sum of the radii. 0 when they overlap now,
/// infinite when they never touch (apart, parallel, or moving away).
pub fn time_to_collision(d: Point2, u: Point2, radii: f32) -> f32 {
    let c = d.x * d.x + d.y * d.y - radii * radii;
    if c <= 0.0 {
        return 0.0;
    }
    let a = u.x * u.x + u.y * u.y;
    let b = d.x * u.x + d.y * u.y;
    if a <= f32::EPSILON || b >= 0.0 {
        return f32::INFINITY;
    }
    let disc = b * b - a * c;
    if disc < 0.0 {
        return f32::INFINITY;
    }
    // The smaller root of a t^2 + 2 b t + c = 0, written without
    // cancellation: c / (-b + sqrt(disc)).
    c / (-b + disc.sqrt())
}

/// Wraps an angle into (-pi, pi].
pub fn wrap_angle(a: f32) -> f32 {
    use std::f32::consts::{PI, TAU};
    let r = (a + PI).rem_euclid(TAU) - PI;
    if r <= -PI { r + TAU } else { r }
}

/// `sin(u) / u`, accurate near zero.
fn sinc(u: f32) -> f32 {
    if u.abs() < 1e-3 {
        1.0 - u * u / 6.0
    } else {
        u.sin() / u
    }
}

/// Moves `pose` for `dt` seconds at the constant velocity `twist`: the exact
/// solution of eq. (1), an arc of radius v/w (a straight line when w = 0).
///
/// Written in chord form (`v dt sinc(w dt/2)` along the mean heading), which
/// is exact and has no cancellation when w is small.
pub fn integrate_arc(pose: Pose2, twist: Twist, dt: f32) -> Pose2 {
    let dtheta = twist.w * dt;
    let chord = twist.v * dt * sinc(0.5 * dtheta);
    let mid = pose.theta + 0.5 * dtheta;
    Pose2 {
        x: pose.x + chord * mid.cos(),
        y: pose.y + chord * mid.sin(),
        theta: wrap_angle(pose.theta + dtheta),
    }
}

/// The robot's velocity and acceleration limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VelocityLimits {
    /// Largest forward speed, m/s (the robot never drives backwards).
    pub v_max: f32,
    /// Largest turn rate magnitude, rad/s.
    pub w_max: f32,
    /// Largest linear acceleration magnitude, m/s^2.
    pub acc_v: f32,
    /// Largest angular acceleration magnitude, rad/s^2.
    pub acc_w: f32,
}

/// The velocities reachable within one step: eqs. (2)-(3) intersected with
/// [0, v_max] x [-w_max, w_max].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DynamicWindow {
    pub v_min: f32,
    pub v_max: f32,
    pub w_min: f32,
    pub w_max: f32,
}

impl DynamicWindow {
    pub fn contains(&self, t: Twist) -> bool {
        (self.v_min..=self.v_max).contains(&t.v) && (self.w_min..=self.w_max).contains(&t.w)
    }

    /// The nearest velocity inside the window.
    pub fn clamp(&self, t: Twist) -> Twist {
        Twist::new(
            t.v.clamp(self.v_min, self.v_max),
            t.w.clamp(self.w_min, self.w_max),
        )
    }
}

impl VelocityLimits {
    /// The window around `current`. If `current` itself lies outside the
    /// absolute limits, the window is the reachable part nearest to them.
    pub fn window(&self, current: Twist, dt: f32) -> DynamicWindow {
        let (dv, dw) = (self.acc_v * dt, self.acc_w * dt);
        let span = |now: f32, d: f32, lo: f32, hi: f32| {
            let (a, b) = ((now - d).max(lo), (now + d).min(hi));
            if a <= b {
                (a, b)
            } else {
                // Outside the limits by more than one step can fix: move as
                // far towards them as the acceleration allows.
                let edge = if now > hi { now - d } else { now + d };
                (edge, edge)
            }
        };
        let (v_min, v_max) = span(current.v, dv, 0.0, self.v_max);
        let (w_min, w_max) = span(current.w, dw, -self.w_max, self.w_max);
        DynamicWindow {
            v_min,
            v_max,
            w_min,
            w_max,
        }
    }
}

#[cfg(test)]
mod ttc_tests {
    use super::*;

    #[test]
    fn time_to_collision_of_two_discs() {
        let p = Point2::new;
        // Head on, 5 m apart, closing at 1 m/s, radii summing to 1 m.
        assert!((time_to_collision(p(5.0, 0.0), p(-1.0, 0.0), 1.0) - 4.0).abs() < 1e-5);
        // Grazing: they touch once, at t = 5.
        assert!((time_to_collision(p(5.0, 1.0), p(-1.0, 0.0), 1.0) - 5.0).abs() < 1e-3);
        // Passing 3 m apart, moving away, at rest relative to each other.
        assert_eq!(
            time_to_collision(p(0.0, 3.0), p(-1.0, 0.0), 1.0),
            f32::INFINITY
        );
        assert_eq!(
            time_to_collision(p(5.0, 0.0), p(1.0, 0.0), 1.0),
            f32::INFINITY
        );
        assert_eq!(
            time_to_collision(p(5.0, 0.0), p(0.0, 0.0), 1.0),
            f32::INFINITY
        );
        // Overlapping now.
        assert_eq!(time_to_collision(p(0.5, 0.0), p(1.0, 0.0), 1.0), 0.0);
        // Wherever it is finite, the discs touch then and not before.
        for i in 0..200 {
            let f = i as f32;
            let d = p(3.0 + (f * 0.37).sin() * 2.0, (f * 0.91).cos() * 2.0);
            let u = p(-1.0 - (f * 0.13).cos(), (f * 0.53).sin());
            let t = time_to_collision(d, u, 0.6);
            if t.is_finite() {
                let at = |t: f32| p(d.x + u.x * t, d.y + u.y * t).distance(p(0.0, 0.0));
                assert!((at(t) - 0.6).abs() < 1e-3, "{d:?} {u:?} {t}");
                assert!(at(t * 0.9) > 0.6 - 1e-4, "{d:?} {u:?} {t}");
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f32::consts::PI;

    /// The default robot's: 1.2 m/s, 1.57 rad/s, 2.5 m/s^2, 3.2 rad/s^2.
    fn limits() -> VelocityLimits {
        crate::config::RobotConfig::default().limits()
    }

    #[test]
    fn straight_line_when_not_turning() {
        let p = integrate_arc(Pose2::new(1.0, 2.0, PI / 2.0), Twist::new(1.0, 0.0), 0.5);
        assert!((p.x - 1.0).abs() < 1e-6);
        assert!((p.y - 2.5).abs() < 1e-6);
    }

    #[test]
    fn quarter_circle_matches_closed_form() {
        // v = 1, w = pi/2 for 1 s: a quarter of a circle of radius 2/pi
        // starting at the origin heading +x, ending at (r, r) heading +y.
        let r = 2.0 / PI;
        let p = integrate_arc(Pose2::default(), Twist::new(1.0, PI / 2.0), 1.0);
        assert!((p.x - r).abs() < 1e-5, "{p:?}");
        assert!((p.y - r).abs() < 1e-5, "{p:?}");
        assert!((p.theta - PI / 2.0).abs() < 1e-6);
    }

    #[test]
    fn turning_in_place_does_not_move() {
        let p = integrate_arc(Pose2::new(3.0, 4.0, 0.3), Twist::new(0.0, 1.5), 0.1);
        assert_eq!((p.x, p.y), (3.0, 4.0));
        assert!((p.theta - 0.45).abs() < 1e-6);
    }

    #[test]
    fn window_respects_acceleration_and_absolute_limits() {
        let w = limits().window(Twist::new(0.1, 1.5), 0.1);
        assert_eq!(w.v_min, 0.0);
        assert!((w.v_max - 0.35).abs() < 1e-6);
        assert!((w.w_min - 1.18).abs() < 1e-5);
        assert_eq!(w.w_max, 1.57);
    }

    #[test]
    fn window_outside_limits_moves_towards_them() {
        let w = limits().window(Twist::new(2.0, 0.0), 0.1);
        assert_eq!(w.v_min, w.v_max);
        assert!((w.v_max - 1.75).abs() < 1e-6);
    }

    #[test]
    fn wrap_angle_range() {
        assert_eq!(wrap_angle(PI), PI);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-6);
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-5);
        assert!((wrap_angle(0.5 - 4.0 * PI) - 0.5).abs() < 1e-5);
    }

    proptest! {
        /// The integrated pose lies on the closed-form arc: centre
        /// (x - r sin th, y + r cos th) at radius r = v/w, and the arc length
        /// equals v dt.
        #[test]
        fn arc_matches_closed_form(
            x in -10.0f32..10.0, y in -10.0f32..10.0, th in -3.1f32..3.1,
            v in 0.0f32..1.2, w in prop::sample::select(vec![-1.57f32, -0.7, -0.05, 0.05, 0.3, 1.0, 1.57]),
            dt in 0.01f32..0.5,
        ) {
            let p = integrate_arc(Pose2::new(x, y, th), Twist::new(v, w), dt);
            let (x, y, th) = (x as f64, y as f64, th as f64);
            let (v, w, dt) = (v as f64, w as f64, dt as f64);
            let r = v / w;
            let (cx, cy) = (x - r * th.sin(), y + r * th.cos());
            let ex = cx + r * (th + w * dt).sin();
            let ey = cy - r * (th + w * dt).cos();
            prop_assert!((p.x as f64 - ex).abs() < 1e-4, "x {} vs {}", p.x, ex);
            prop_assert!((p.y as f64 - ey).abs() < 1e-4, "y {} vs {}", p.y, ey);
            let dth = wrap_angle((p.theta as f64 - th - w * dt) as f32);
            prop_assert!(dth.abs() < 1e-4);
        }

        #[test]
        fn window_stays_in_limits_and_reach(v in 0.0f32..1.2, w in -1.57f32..1.57, dt in 0.01f32..0.5) {
            let l = limits();
            let win = l.window(Twist::new(v, w), dt);
            prop_assert!(win.v_min >= 0.0 && win.v_max <= l.v_max);
            prop_assert!(win.w_min >= -l.w_max && win.w_max <= l.w_max);
            prop_assert!(win.v_max - v <= l.acc_v * dt + 1e-5 && v - win.v_min <= l.acc_v * dt + 1e-5);
            prop_assert!(win.w_max - w <= l.acc_w * dt + 1e-5 && w - win.w_min <= l.acc_w * dt + 1e-5);
            prop_assert!(win.contains(Twist::new(v, w)));
        }
    }
}
