//! Helbing & Molnar (1995), "Social force model for pedestrian dynamics",
//! Phys. Rev. E 51, 4282: point agents with an elliptic repulsion. Kept as
//! `social-force-1995`, the crowd of the earlier tables.
//!
//! Per pedestrian `a` with desired speed `v0_a` towards its waypoint
//! along `e_a`:
//!
//! ```text
//! f_a = (v0_a e_a - v_a) / tau                       driving term
//!     + sum_b w(e_a, f_ab) f_ab                      other agents
//!     + sum_B (U0 / R) exp(-d_aB / R) n_aB           walls and obstacles
//! f_ab = -grad V0 exp(-b / sigma),  2b = sqrt((|r| + |r - s e_b|)^2 - s^2),
//!        r = x_a - x_b, s = |v_b| step_time
//! w = 1 inside the field of view (half-angle phi), behind_weight outside.
//! ```
//!
//! The radii enter nothing but the collision check: a pedestrian walking
//! at a robot that stands still comes to rest inside the contact distance.

use common::config::SocialForceConfig;
use common::kinematics::Point2;

use super::{Crowd, add, norm, scale};
use crate::world::StaticMap;

/// The other agent as this model sees it: a point with a velocity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointAgent {
    pub position: Point2,
    pub velocity: Point2,
}

impl Crowd {
    /// The 1995 forces on every pedestrian, into `self.forces`.
    pub(super) fn forces_1995(&mut self, map: &StaticMap, robot: Option<PointAgent>) {
        let s = &self.cfg.social;
        let cos_fov = s.fov_half_angle_deg.to_radians().cos();
        let obstacle_range = (10.0 * s.r).min(s.cutoff);
        self.forces.clear();
        for (a, pa) in self.pedestrians.iter().enumerate() {
            let e = pa.heading();
            let mut f = scale(
                Point2::new(
                    pa.desired_speed * e.x - pa.velocity.x,
                    pa.desired_speed * e.y - pa.velocity.y,
                ),
                1.0 / s.relaxation_time,
            );
            let others = self
                .pedestrians
                .iter()
                .enumerate()
                .filter(|(b, _)| *b != a)
                .map(|(_, pb)| PointAgent {
                    position: pb.position,
                    velocity: pb.velocity,
                })
                .chain(robot);
            for b in others {
                let r = Point2::new(pa.position.x - b.position.x, pa.position.y - b.position.y);
                if norm(r) > s.cutoff {
                    continue;
                }
                f = add(f, weighted_repulsion(e, r, b.velocity, s, cos_fov));
            }
            // Walls.
            let p = pa.position;
            for (d, n) in super::walls(map, p) {
                if d < obstacle_range {
                    f = add(f, scale(n, s.u0 / s.r * (-d.max(0.0) / s.r).exp()));
                }
            }
            // Obstacles near enough to matter, through the hierarchy.
            let reach = obstacle_range;
            map.for_each_obstacle_in(
                Point2::new(p.x - reach, p.y - reach),
                Point2::new(p.x + reach, p.y + reach),
                |o| {
                    let q = o.closest_point(p);
                    let away = Point2::new(p.x - q.x, p.y - q.y);
                    let d = norm(away);
                    if d > 1e-6 && d < obstacle_range {
                        f = add(f, scale(away, s.u0 / s.r * (-d / s.r).exp() / d));
                    } else if d <= 1e-6 {
                        // Inside: push out from the obstacle's centre.
                        let c = o.center();
                        let out = Point2::new(p.x - c.x, p.y - c.y);
                        let n = norm(out).max(1e-6);
                        f = add(f, scale(out, s.u0 / s.r / n));
                    }
                },
            );
            self.forces.push(f);
        }
    }
}

/// The elliptic repulsion of Helbing & Molnar: minus the gradient of
/// `V0 exp(-b / sigma)` with respect to `r = x_a - x_b`.
pub fn repulsion(r: Point2, v_b: Point2, v0: f32, sigma: f32, step_time: f32) -> Point2 {
    let rn = norm(r);
    if rn < 1e-6 {
        return Point2::default();
    }
    let speed = norm(v_b);
    let s = speed * step_time;
    let e_b = if speed > 1e-6 {
        scale(v_b, 1.0 / speed)
    } else {
        Point2::default()
    };
    let rp = Point2::new(r.x - s * e_b.x, r.y - s * e_b.y);
    let rpn = norm(rp).max(1e-6);
    let sum = rn + rpn;
    let b = 0.5 * (sum * sum - s * s).max(1e-12).sqrt();
    let grad_scale = sum / (4.0 * b.max(1e-6));
    let g = Point2::new(
        grad_scale * (r.x / rn + rp.x / rpn),
        grad_scale * (r.y / rn + rp.y / rpn),
    );
    scale(g, v0 / sigma * (-b / sigma).exp())
}

/// [`repulsion`] weighted by the field of view: full strength when the
/// other agent lies within `acos(cos_fov)` of the walking direction `e`,
/// `behind_weight` otherwise.
pub fn weighted_repulsion(
    e: Point2,
    r: Point2,
    v_b: Point2,
    s: &SocialForceConfig,
    cos_fov: f32,
) -> Point2 {
    let fab = repulsion(r, v_b, s.v0, s.sigma, s.step_time);
    // -fab points towards the other agent.
    let seen = -(e.x * fab.x + e.y * fab.y) >= norm(fab) * cos_fov;
    scale(fab, if seen { 1.0 } else { s.behind_weight })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn repulsion_points_away_and_decays() {
        let near = repulsion(Point2::new(0.5, 0.0), Point2::default(), 2.1, 0.3, 0.4);
        let far = repulsion(Point2::new(1.5, 0.0), Point2::default(), 2.1, 0.3, 0.4);
        assert!(near.x > 0.0 && near.y.abs() < 1e-6);
        assert!(near.x > 10.0 * far.x);
        // Static other: b = |r|, force = V0/sigma exp(-|r|/sigma).
        assert!((near.x - 2.1 / 0.3 * (-0.5f32 / 0.3).exp()).abs() < 1e-4);
        // An agent walking towards us pushes harder than one walking away.
        let towards = repulsion(Point2::new(1.0, 0.0), Point2::new(1.0, 0.0), 2.1, 0.3, 0.4);
        let away = repulsion(Point2::new(1.0, 0.0), Point2::new(-1.0, 0.0), 2.1, 0.3, 0.4);
        assert!(towards.x > away.x);
    }

    #[test]
    fn agents_behind_push_at_half_strength() {
        let s = SocialForceConfig::default();
        let cos_fov = s.fov_half_angle_deg.to_radians().cos();
        let e = Point2::new(1.0, 0.0);
        // The other agent 0.8 m ahead (r = x_a - x_b points back) and 0.8 m behind.
        let ahead = weighted_repulsion(e, Point2::new(-0.8, 0.0), Point2::default(), &s, cos_fov);
        let behind = weighted_repulsion(e, Point2::new(0.8, 0.0), Point2::default(), &s, cos_fov);
        assert!(ahead.x < 0.0 && behind.x > 0.0);
        assert!(
            (behind.x / -ahead.x - 0.5).abs() < 1e-5,
            "{ahead:?} {behind:?}"
        );
        // 90 degrees to the side is within the 100-degree half-angle.
        let side = weighted_repulsion(e, Point2::new(0.0, -0.8), Point2::default(), &s, cos_fov);
        assert!((norm(side) - norm(ahead)).abs() < 1e-5);
    }
}
