//! Pedestrians: the social force model of Helbing & Molnar (1995), or a
//! constant-velocity model that bounces off the walls for simple tests.
//!
//! Social force, per pedestrian `a` with desired speed `v0_a` towards its
//! waypoint along `e_a`:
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
//! Speeds are capped at `max_speed_factor * v0_a`. After each step a
//! pedestrian pushed into a wall or obstacle is moved back to its surface.

use common::config::{PedestrianConfig, PedestrianModel, SocialForceConfig};
use common::kinematics::Point2;
use rand_chacha::ChaCha8Rng;

use crate::scenario::{PedestrianSpawn, free_point};
use crate::world::StaticMap;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pedestrian {
    pub position: Point2,
    pub velocity: Point2,
    pub radius: f32,
    pub desired_speed: f32,
    pub waypoint: Point2,
    /// Seconds since the current waypoint was chosen.
    pub waypoint_age: f32,
}

/// Another agent the pedestrians react to (the robot).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Agent {
    pub position: Point2,
    pub velocity: Point2,
}

#[derive(Debug, Clone)]
pub struct Crowd {
    pub pedestrians: Vec<Pedestrian>,
    cfg: PedestrianConfig,
    forces: Vec<Point2>,
}

fn add(a: Point2, b: Point2) -> Point2 {
    Point2::new(a.x + b.x, a.y + b.y)
}

fn scale(a: Point2, k: f32) -> Point2 {
    Point2::new(a.x * k, a.y * k)
}

fn norm(a: Point2) -> f32 {
    a.x.hypot(a.y)
}

impl Crowd {
    pub fn new(cfg: &PedestrianConfig, spawns: &[PedestrianSpawn]) -> Self {
        Self {
            pedestrians: spawns
                .iter()
                .map(|s| Pedestrian {
                    position: s.position,
                    velocity: s.velocity,
                    radius: cfg.radius,
                    desired_speed: s.desired_speed,
                    waypoint: s.waypoint,
                    waypoint_age: 0.0,
                })
                .collect(),
            cfg: cfg.clone(),
            forces: Vec::with_capacity(spawns.len()),
        }
    }

    /// Advances every pedestrian by `dt`. `robot` is the robot as another
    /// agent; it is ignored when `yield_to_robot` is off.
    pub fn step(&mut self, map: &StaticMap, robot: Option<Agent>, dt: f32, rng: &mut ChaCha8Rng) {
        match self.cfg.model {
            PedestrianModel::ConstantVelocity => self.step_constant(map, dt),
            PedestrianModel::SocialForce => {
                let robot = robot.filter(|_| self.cfg.yield_to_robot);
                self.step_social(map, robot, dt, rng);
            }
        }
    }

    fn step_constant(&mut self, map: &StaticMap, dt: f32) {
        for p in &mut self.pedestrians {
            p.position = add(p.position, scale(p.velocity, dt));
            let r = p.radius;
            bounce(&mut p.position.x, &mut p.velocity.x, r, map.width - r);
            bounce(&mut p.position.y, &mut p.velocity.y, r, map.height - r);
        }
    }

    fn step_social(
        &mut self,
        map: &StaticMap,
        robot: Option<Agent>,
        dt: f32,
        rng: &mut ChaCha8Rng,
    ) {
        let s = &self.cfg.social;
        let cos_fov = s.fov_half_angle_deg.to_radians().cos();
        let obstacle_range = (10.0 * s.r).min(s.cutoff);
        self.forces.clear();
        for (a, pa) in self.pedestrians.iter().enumerate() {
            let to_wp = Point2::new(pa.waypoint.x - pa.position.x, pa.waypoint.y - pa.position.y);
            let dist = norm(to_wp);
            let e = if dist > 1e-6 {
                scale(to_wp, 1.0 / dist)
            } else {
                Point2::default()
            };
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
                .map(|(_, pb)| Agent {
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
            let walls = [
                (p.x, Point2::new(1.0, 0.0)),
                (map.width - p.x, Point2::new(-1.0, 0.0)),
                (p.y, Point2::new(0.0, 1.0)),
                (map.height - p.y, Point2::new(0.0, -1.0)),
            ];
            for (d, n) in walls {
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

        let cfg = &self.cfg;
        for (p, f) in self.pedestrians.iter_mut().zip(&self.forces) {
            let mut v = add(p.velocity, scale(*f, dt));
            let cap = cfg.max_speed_factor * p.desired_speed;
            let speed = norm(v);
            if speed > cap {
                v = scale(v, cap / speed);
            }
            p.velocity = v;
            let before = p.position;
            p.position = add(p.position, scale(v, dt));
            resolve_penetration(map, p, before);
            p.waypoint_age += dt;
            if p.position.distance(p.waypoint) < cfg.waypoint_tolerance
                || p.waypoint_age > cfg.waypoint_timeout_s
            {
                if let Some(w) = free_point(map, p.radius + 0.05, rng, 100) {
                    p.waypoint = w;
                }
                p.waypoint_age = 0.0;
            }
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

fn bounce(x: &mut f32, v: &mut f32, lo: f32, hi: f32) {
    if *x < lo {
        *x = (2.0 * lo - *x).min(hi);
        *v = v.abs();
    } else if *x > hi {
        *x = (2.0 * hi - *x).max(lo);
        *v = -v.abs();
    }
}

/// Moves a pedestrian that overlaps a wall or an obstacle back out, and
/// removes the part of its velocity that points inwards. Pushes from one
/// obstacle can land in another (or in a wall): a few rounds settle it,
/// and a pedestrian still wedged goes back to `before` and stops.
fn resolve_penetration(map: &StaticMap, p: &mut Pedestrian, before: Point2) {
    let r = p.radius;
    for _ in 0..4 {
        p.position.x = p.position.x.clamp(r, map.width - r);
        p.position.y = p.position.y.clamp(r, map.height - r);
        let Some((i, d)) = map.nearest_obstacle(p.position, r) else {
            return;
        };
        if d >= r {
            return;
        }
        let o = &map.obstacles()[i];
        // Outward normal: from the surface point, or (inside) from the
        // centre, or (at the centre) any direction.
        let q = o.closest_point(p.position);
        let c = o.center();
        let mut n = Point2::new(p.position.x - q.x, p.position.y - q.y);
        if d <= 1e-6 {
            n = Point2::new(p.position.x - c.x, p.position.y - c.y);
        }
        if norm(n) < 1e-6 {
            n = Point2::new(1.0, 0.0);
        }
        let n = scale(n, 1.0 / norm(n));
        let base = if d <= 1e-6 { p.position } else { q };
        let mut pos = add(base, scale(n, r + 1e-3));
        let mut k = 0;
        while o.distance(pos) < r && k < 40 {
            pos = add(pos, scale(n, 0.05));
            k += 1;
        }
        p.position = pos;
        let vn = p.velocity.x * n.x + p.velocity.y * n.y;
        if vn < 0.0 {
            p.velocity = Point2::new(p.velocity.x - vn * n.x, p.velocity.y - vn * n.y);
        }
    }
    if map.distance(p.position) < r {
        p.position = before;
        p.velocity = Point2::default();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::config::ScenarioConfig;
    use rand::SeedableRng;

    fn spawn(pos: Point2, wp: Point2) -> PedestrianSpawn {
        PedestrianSpawn {
            position: pos,
            velocity: Point2::default(),
            desired_speed: 1.2,
            waypoint: wp,
        }
    }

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

    #[test]
    fn a_pedestrian_pushed_towards_a_wall_and_an_obstacle_ends_up_clear() {
        use crate::world::{Obstacle, ObstacleShape};
        use common::kinematics::Pose2;
        // A circle 0.3 m from the west wall: a 0.25 m pedestrian fits
        // nowhere in between.
        let map = StaticMap::new(
            10.0,
            10.0,
            vec![
                Obstacle::new(
                    ObstacleShape::Circle { radius: 0.5 },
                    Pose2::new(0.8, 5.0, 0.0),
                )
                .unwrap(),
            ],
        );
        for start in [
            Point2::new(0.8, 5.0),
            Point2::new(0.2, 5.0),
            Point2::new(1.1, 5.1),
        ] {
            let mut p = Pedestrian {
                position: start,
                velocity: Point2::new(-1.0, 0.0),
                radius: 0.25,
                desired_speed: 1.0,
                waypoint: Point2::default(),
                waypoint_age: 0.0,
            };
            resolve_penetration(&map, &mut p, Point2::new(2.0, 5.0));
            assert!(
                map.distance(p.position) >= p.radius - 1e-4,
                "{start:?} -> {p:?}"
            );
        }
    }

    #[test]
    fn walks_to_its_waypoint_at_its_desired_speed() {
        let cfg = ScenarioConfig::room_10x15();
        let map = StaticMap::new(10.0, 15.0, vec![]);
        let mut crowd = Crowd::new(
            &cfg.pedestrians,
            &[spawn(Point2::new(2.0, 7.5), Point2::new(8.0, 7.5))],
        );
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        for _ in 0..30 {
            crowd.step(&map, None, 0.1, &mut rng);
        }
        let p = crowd.pedestrians[0];
        assert!((p.velocity.x - 1.2).abs() < 0.05, "{p:?}");
        assert!(p.velocity.y.abs() < 1e-3);
        assert!(p.position.x > 4.5 && p.position.x < 6.0, "{p:?}");
    }

    #[test]
    fn gives_way_to_the_robot_only_when_told() {
        let mut cfg = ScenarioConfig::room_10x15().pedestrians;
        let map = StaticMap::new(10.0, 15.0, vec![]);
        let robot = Agent {
            position: Point2::new(5.0, 7.5),
            velocity: Point2::default(),
        };
        let run = |cfg: &PedestrianConfig| {
            let mut crowd = Crowd::new(
                cfg,
                &[spawn(Point2::new(2.0, 7.45), Point2::new(8.0, 7.45))],
            );
            let mut rng = ChaCha8Rng::seed_from_u64(0);
            let mut closest = f32::MAX;
            for _ in 0..60 {
                crowd.step(&map, Some(robot), 0.1, &mut rng);
                closest = closest.min(crowd.pedestrians[0].position.distance(robot.position));
            }
            closest
        };
        let yielding = run(&cfg);
        cfg.yield_to_robot = false;
        let ignoring = run(&cfg);
        // Walking straight at a standing robot: ignoring it, the pedestrian
        // walks through its centre; yielding, it swerves (the paper's
        // V0 = 2.1, sigma = 0.3 make that a mild swerve, not a wide berth).
        assert!(ignoring < 0.1, "{ignoring}");
        assert!(yielding > ignoring + 0.1, "{yielding} vs {ignoring}");
    }

    #[test]
    fn stays_out_of_obstacles() {
        use crate::world::{Obstacle, ObstacleShape};
        use common::kinematics::Pose2;
        let cfg = ScenarioConfig::room_10x15();
        let map = StaticMap::new(
            10.0,
            15.0,
            vec![
                Obstacle::new(
                    ObstacleShape::Circle { radius: 1.0 },
                    Pose2::new(5.0, 7.5, 0.0),
                )
                .unwrap(),
            ],
        );
        let mut crowd = Crowd::new(
            &cfg.pedestrians,
            &[spawn(Point2::new(2.0, 7.5), Point2::new(8.0, 7.5))],
        );
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        for _ in 0..200 {
            crowd.step(&map, None, 0.1, &mut rng);
            let p = crowd.pedestrians[0];
            assert!(map.distance(p.position) >= p.radius - 1e-3, "{p:?}");
        }
    }

    #[test]
    fn constant_velocity_bounces_off_walls() {
        let mut cfg = ScenarioConfig::room_10x15().pedestrians;
        cfg.model = PedestrianModel::ConstantVelocity;
        let map = StaticMap::new(10.0, 15.0, vec![]);
        let mut s = spawn(Point2::new(9.0, 7.5), Point2::default());
        s.velocity = Point2::new(1.0, 0.0);
        let mut crowd = Crowd::new(&cfg, &[s]);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        for _ in 0..10 {
            crowd.step(&map, None, 0.1, &mut rng);
        }
        let p = crowd.pedestrians[0];
        assert_eq!(p.velocity, Point2::new(-1.0, 0.0));
        assert!(p.position.x <= 10.0 - p.radius);
        assert!((p.position.x - (2.0 * 9.75 - 10.0)).abs() < 1e-4, "{p:?}");
    }
}
