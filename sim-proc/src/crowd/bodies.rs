//! Forces between bodies: discs with radii that touch.
//!
//! - Helbing, Farkas & Vicsek (2000), "Simulating dynamical features of
//!   escape panic", Nature 407, 487-490: a repulsion on the surface gap,
//!   and on contact a body force against the overlap and a sliding
//!   friction against the tangential velocity ([`hfv_pair`],
//!   [`hfv_static`]).
//! - Karamouzas, Skinner & Guy (2014), "Universal power law governing
//!   pedestrian interactions", Phys. Rev. Lett. 113, 238701: an
//!   anticipatory force from the time to collision ([`power_law_pair`]).
//!
//! Every function returns an acceleration (force per unit mass), m/s^2.

use common::config::{BodyForceConfig, PowerLawConfig};
use common::kinematics::Point2;

use super::{dot, norm, scale, sub};

/// A disc as the forces see it: a pedestrian, or the robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Disc {
    pub position: Point2,
    pub velocity: Point2,
    pub radius: f32,
}

/// The sliding friction's rate, capped so that one sub-step of `h`
/// seconds removes at most half the tangential velocity: the paper's
/// kappa is stiff, and an explicit step past the cap would reverse the
/// sliding instead of braking it.
fn friction_rate(b: &BodyForceConfig, overlap: f32, h: f32) -> f32 {
    (b.kappa / b.mass * overlap).min(0.5 / h)
}

/// The contact terms alone (body force and sliding friction) on `i` from
/// `j`, with `n` the unit normal from `j` to `i` and `overlap` > 0.
fn contact_terms(
    i: &Disc,
    j: &Disc,
    n: Point2,
    overlap: f32,
    b: &BodyForceConfig,
    h: f32,
) -> Point2 {
    let t = Point2::new(-n.y, n.x);
    let dvt = dot(sub(j.velocity, i.velocity), t);
    let normal = b.k / b.mass * overlap;
    let slide = friction_rate(b, overlap, h) * dvt;
    Point2::new(normal * n.x + slide * t.x, normal * n.y + slide * t.y)
}

/// The unit normal from `j` to `i` and the surface gap (negative when the
/// discs overlap); `None` when the centres coincide.
fn normal_and_gap(i: &Disc, j: &Disc) -> Option<(Point2, f32)> {
    let dx = sub(i.position, j.position);
    let d = norm(dx);
    (d > 1e-9).then(|| (scale(dx, 1.0 / d), d - i.radius - j.radius))
}

/// Helbing, Farkas & Vicsek's force on `i` from `j`:
/// `(A exp(-gap / B) + k g(-gap)) n + kappa g(-gap) (v_j - v_i).t t`, per
/// unit mass; the repulsion is dropped beyond `cutoff` of surface gap.
pub fn hfv_pair(i: &Disc, j: &Disc, b: &BodyForceConfig, h: f32) -> Point2 {
    let Some((n, gap)) = normal_and_gap(i, j) else {
        return Point2::default();
    };
    let mut f = Point2::default();
    if gap < b.cutoff {
        f = scale(n, b.a / b.mass * (-gap / b.b).exp());
    }
    if gap < 0.0 {
        let c = contact_terms(i, j, n, -gap, b, h);
        f = Point2::new(f.x + c.x, f.y + c.y);
    }
    f
}

/// The contact terms of [`hfv_pair`] alone: nothing while the discs do
/// not touch. The power-law model's bodies push this way.
pub fn contact_pair(i: &Disc, j: &Disc, b: &BodyForceConfig, h: f32) -> Point2 {
    match normal_and_gap(i, j) {
        Some((n, gap)) if gap < 0.0 => contact_terms(i, j, n, -gap, b, h),
        _ => Point2::default(),
    }
}

/// Helbing, Farkas & Vicsek's wall force on `i`, for a wall or obstacle
/// whose surface is `d` from `i`'s centre along the unit normal `n`
/// (pointing from the surface to `i`):
/// `(A exp((r - d) / B) + k g(r - d)) n - kappa g(r - d) (v.t) t`.
pub fn hfv_static(i: &Disc, n: Point2, d: f32, b: &BodyForceConfig, h: f32) -> Point2 {
    let gap = d - i.radius;
    if gap >= b.cutoff {
        return Point2::default();
    }
    let mut mag = b.a / b.mass * (-gap / b.b).exp();
    let mut f = Point2::default();
    if gap < 0.0 {
        let overlap = -gap;
        mag += b.k / b.mass * overlap;
        let t = Point2::new(-n.y, n.x);
        f = scale(t, -friction_rate(b, overlap, h) * dot(i.velocity, t));
    }
    Point2::new(f.x + mag * n.x, f.y + mag * n.y)
}

/// Karamouzas, Skinner & Guy's avoidance acceleration of `i` from `j`:
/// minus the gradient of `E = k / tau^2 exp(-tau / tau0)` in the relative
/// position, where `tau` is when the two discs, moving on at their
/// velocities, would first touch. Nothing when they are not on a
/// collision course or already touch (the contact terms act then); capped
/// at `max_force`.
///
/// With `x = x_i - x_j`, `v = v_i - v_j`, `r = r_i + r_j`, `a = v.v`,
/// `b = x.v`, `c = x.x - r^2`, `D = b^2 - a c`: `tau = (-b - sqrt D) / a`,
/// `grad tau = -(v + (b v - a x) / sqrt D) / a`, and the force is
/// `k exp(-tau/tau0) (2/tau + 1/tau0) / tau^2 * grad tau`.
pub fn power_law_pair(i: &Disc, j: &Disc, p: &PowerLawConfig) -> Point2 {
    let x = sub(i.position, j.position);
    let v = sub(i.velocity, j.velocity);
    let r = i.radius + j.radius;
    let c = dot(x, x) - r * r;
    let b = dot(x, v);
    let a = dot(v, v);
    if c <= 0.0 || b >= 0.0 || a < 1e-9 {
        return Point2::default();
    }
    let disc = b * b - a * c;
    if disc <= 0.0 {
        return Point2::default();
    }
    let root = disc.sqrt();
    let tau = (-b - root) / a;
    if tau.is_nan() || tau <= 0.0 {
        return Point2::default();
    }
    let scale_e = p.k * (-tau / p.tau0).exp() * (2.0 / tau + 1.0 / p.tau0) / (tau * tau);
    // grad tau, times -1: (v + (b v - a x) / sqrt D) / a.
    let g = Point2::new(
        (v.x + (b * v.x - a * x.x) / root) / a,
        (v.y + (b * v.y - a * x.y) / root) / a,
    );
    let f = scale(g, -scale_e);
    let m = norm(f);
    if m > p.max_force {
        scale(f, p.max_force / m)
    } else {
        f
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn disc(x: f32, y: f32, vx: f32, vy: f32) -> Disc {
        Disc {
            position: Point2::new(x, y),
            velocity: Point2::new(vx, vy),
            radius: 0.25,
        }
    }

    #[test]
    fn hfv_repulsion_acts_on_the_surface_gap() {
        let b = BodyForceConfig::default();
        // Surface gap 0.1 m: A/m exp(-0.1/B), pointing from j to i.
        let f = hfv_pair(
            &disc(0.6, 0.0, 0.0, 0.0),
            &disc(0.0, 0.0, 0.0, 0.0),
            &b,
            0.02,
        );
        assert!(
            (f.x - 2000.0 / 80.0 * (-0.1f32 / 0.08).exp()).abs() < 1e-4,
            "{f:?}"
        );
        assert!(f.y.abs() < 1e-6);
        // The larger radii of a robot push from farther: same centres,
        // smaller gap, stronger force.
        let mut big = disc(0.0, 0.0, 0.0, 0.0);
        big.radius = 0.3;
        let g = hfv_pair(&disc(0.6, 0.0, 0.0, 0.0), &big, &b, 0.02);
        assert!(g.x > f.x);
        // Beyond the cutoff, nothing.
        let far = hfv_pair(
            &disc(2.0, 0.0, 0.0, 0.0),
            &disc(0.0, 0.0, 0.0, 0.0),
            &b,
            0.02,
        );
        assert_eq!(far, Point2::default());
    }

    #[test]
    fn contact_pushes_out_and_brakes_sliding() {
        let b = BodyForceConfig::default();
        // Overlapping by 0.02 m, i sliding past j in +y.
        let i = disc(0.48, 0.0, 0.0, 1.0);
        let j = disc(0.0, 0.0, 0.0, 0.0);
        let f = contact_pair(&i, &j, &b, 0.02);
        assert!((f.x - b.k / b.mass * 0.02).abs() < 1e-2, "{f:?}");
        // Friction against i's sliding: kappa/m * 0.02 = 60 /s, within
        // the cap of 0.5 / 0.02 = 25 /s, so 25 m/s^2 against 1 m/s.
        assert!((f.y + 25.0).abs() < 1e-3, "{f:?}");
        // Apart, no contact force.
        assert_eq!(
            contact_pair(&disc(0.6, 0.0, 0.0, 1.0), &j, &b, 0.02),
            Point2::default()
        );
        // Forces are equal and opposite.
        let back = contact_pair(&j, &i, &b, 0.02);
        assert!((back.x + f.x).abs() < 1e-3 && (back.y + f.y).abs() < 1e-3);
    }

    #[test]
    fn power_law_brakes_and_turns_away_from_a_collision_course() {
        let p = PowerLawConfig::default();
        let still = disc(0.0, 0.0, 0.0, 0.0);
        // Head on at 1.3 m/s from 2 m: pushed back along the line.
        let f = power_law_pair(&disc(-2.0, 0.0, 1.3, 0.0), &still, &p);
        assert!(f.x < 0.0 && f.y.abs() < 1e-6, "{f:?}");
        // The same with a small offset: pushed away sideways as well.
        let g = power_law_pair(&disc(-2.0, 0.1, 1.3, 0.0), &still, &p);
        assert!(g.x < 0.0 && g.y > 0.0, "{g:?}");
        // Nearer is stronger, up to the cap.
        let near = power_law_pair(&disc(-1.0, 0.0, 1.3, 0.0), &still, &p);
        assert!(near.x < f.x);
        let touching = power_law_pair(&disc(-0.51, 0.0, 1.3, 0.0), &still, &p);
        assert!((norm(touching) - p.max_force).abs() < 1e-4);
        // Walking away, or passing wide, or not moving: nothing.
        for d in [
            disc(-2.0, 0.0, -1.3, 0.0),
            disc(-2.0, 0.6, 1.3, 0.0),
            disc(-2.0, 0.0, 0.0, 0.0),
        ] {
            assert_eq!(power_law_pair(&d, &still, &p), Point2::default(), "{d:?}");
        }
    }

    #[test]
    fn power_law_force_is_minus_the_energy_gradient() {
        // Finite differences of E(tau(x)) against the closed form.
        let p = PowerLawConfig {
            max_force: 1e9,
            ..PowerLawConfig::default()
        };
        let j = disc(0.0, 0.0, -0.2, 0.1);
        let energy = |x: f32, y: f32| -> f64 {
            let (x, y, vx, vy) = (x as f64, y as f64, 1.2 - (-0.2), 0.3 - 0.1);
            let r = 0.5f64;
            let (a, b, c) = (vx * vx + vy * vy, x * vx + y * vy, x * x + y * y - r * r);
            let tau = (-b - (b * b - a * c).sqrt()) / a;
            p.k as f64 / (tau * tau) * (-tau / p.tau0 as f64).exp()
        };
        let (x, y) = (-1.5f32, 0.2f32);
        let f = power_law_pair(&disc(x, y, 1.2, 0.3), &j, &p);
        let eps = 1e-4f32;
        let gx = (energy(x + eps, y) - energy(x - eps, y)) / (2.0 * eps as f64);
        let gy = (energy(x, y + eps) - energy(x, y - eps)) / (2.0 * eps as f64);
        assert!(
            (f.x as f64 + gx).abs() < 1e-2 * gx.abs().max(1.0),
            "{f:?} vs {gx}"
        );
        assert!(
            (f.y as f64 + gy).abs() < 1e-2 * gy.abs().max(1.0),
            "{f:?} vs {gy}"
        );
    }

    #[test]
    fn walls_push_on_the_gap_and_brake_sliding_on_contact() {
        let b = BodyForceConfig::default();
        let n = Point2::new(1.0, 0.0);
        let apart = hfv_static(&disc(0.35, 0.0, 0.0, 1.0), n, 0.35, &b, 0.02);
        assert!((apart.x - 25.0 * (-0.1f32 / 0.08).exp()).abs() < 1e-4 && apart.y == 0.0);
        let touching = hfv_static(&disc(0.24, 0.0, 0.0, 1.0), n, 0.24, &b, 0.02);
        assert!(
            touching.x > 25.0 + 1500.0 * 0.0099 && touching.y < 0.0,
            "{touching:?}"
        );
    }
}
