//! Pedestrians: discs walking between random free waypoints, under one of
//! four models ([`PedestrianModel`]):
//!
//! - `power-law` (the default): Helbing, Farkas & Vicsek (2000) with the
//!   anticipatory force of Karamouzas, Skinner & Guy (2014) from each
//!   pair's time to collision added ([`bodies`]);
//! - `social-force-2000`: Helbing, Farkas & Vicsek (2000), a repulsion on
//!   surface gaps with body and sliding-friction forces on contact;
//! - `social-force-1995`: Helbing & Molnar (1995), point agents
//!   ([`sf1995`]), the crowd of the earlier tables;
//! - `constant-velocity`: straight lines that bounce off the walls, for
//!   simple tests.
//!
//! The models with bodies walk [`route`]s round the obstacles to their
//! waypoints, see the robot (when it is visible) as a disc of its own
//! radius moving along its arc, and move in sub-steps of at most
//! `substep_s` (their contact forces are stiff); [`Crowd::trail`] keeps
//! every pedestrian's position at each sub-step, so that a contact between
//! two steps can be found. Speeds are capped at `max_speed_factor` times
//! the desired speed, and a pedestrian pushed into a wall or obstacle is
//! moved back to its surface.

pub mod bodies;
pub mod route;
pub mod sf1995;

use common::config::{PedestrianConfig, PedestrianModel, PowerLawConfig};
use common::kinematics::{Point2, Pose2, Twist, integrate_arc};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use crate::scenario::{PedestrianSpawn, free_point};
use crate::world::{ObstacleShape, StaticMap};
use bodies::Disc;
use sf1995::PointAgent;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pedestrian {
    pub position: Point2,
    pub velocity: Point2,
    pub radius: f32,
    pub desired_speed: f32,
    pub waypoint: Point2,
    /// Where it heads now: the next via point of its route to the
    /// waypoint, or the waypoint.
    pub via: Point2,
    /// Seconds since the current waypoint was chosen.
    pub waypoint_age: f32,
}

impl Pedestrian {
    /// The unit direction to where it heads (zero there).
    pub fn heading(&self) -> Point2 {
        let to_wp = sub(self.via, self.position);
        let dist = norm(to_wp);
        if dist > 1e-6 {
            scale(to_wp, 1.0 / dist)
        } else {
            Point2::default()
        }
    }

    fn disc(&self) -> Disc {
        Disc {
            position: self.position,
            velocity: self.velocity,
            radius: self.radius,
        }
    }
}

/// The robot over one step, as the crowd sees it: a disc that moves along
/// the arc of `twist` from `start`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotMotion {
    pub start: Pose2,
    pub twist: Twist,
    pub radius: f32,
}

impl RobotMotion {
    /// A robot that stands at `pose`.
    pub fn standing(pose: Pose2, radius: f32) -> Self {
        Self {
            start: pose,
            twist: Twist::default(),
            radius,
        }
    }

    /// Its pose `t` seconds into the step.
    pub fn pose(&self, t: f32) -> Pose2 {
        integrate_arc(self.start, self.twist, t)
    }

    /// Its disc `t` seconds into the step: position and velocity.
    pub fn disc(&self, t: f32) -> Disc {
        let p = self.pose(t);
        Disc {
            position: p.position(),
            velocity: Point2::new(self.twist.v * p.theta.cos(), self.twist.v * p.theta.sin()),
            radius: self.radius,
        }
    }
}

#[derive(Debug, Clone)]
pub struct Crowd {
    pub pedestrians: Vec<Pedestrian>,
    cfg: PedestrianConfig,
    forces: Vec<Point2>,
    /// Each pedestrian's position at the sub-step boundaries of the last
    /// step: `substeps + 1` rows of one position per pedestrian.
    trail: Vec<Point2>,
    substeps: usize,
    /// Per pedestrian, the surfaces of the obstacles near enough to push
    /// it this step.
    near: Vec<Vec<Surface>>,
    /// Per pedestrian, its surface gap to walls and obstacles at the last
    /// force evaluation of a model with bodies (those beyond the
    /// repulsion's cutoff not measured).
    static_gaps: Vec<f32>,
    /// Per pedestrian, the rest of its route (the waypoint last); empty
    /// until it is planned.
    routes: Vec<Vec<Point2>>,
    /// Per pedestrian, where it heads at this sub-step.
    headings: Vec<Point2>,
}

pub(crate) fn add(a: Point2, b: Point2) -> Point2 {
    Point2::new(a.x + b.x, a.y + b.y)
}

pub(crate) fn sub(a: Point2, b: Point2) -> Point2 {
    Point2::new(a.x - b.x, a.y - b.y)
}

pub(crate) fn scale(a: Point2, k: f32) -> Point2 {
    Point2::new(a.x * k, a.y * k)
}

pub(crate) fn dot(a: Point2, b: Point2) -> f32 {
    a.x * b.x + a.y * b.y
}

pub(crate) fn norm(a: Point2) -> f32 {
    (a.x * a.x + a.y * a.y).sqrt()
}

impl Crowd {
    pub fn new(cfg: &PedestrianConfig, spawns: &[PedestrianSpawn]) -> Self {
        let pedestrians: Vec<Pedestrian> = spawns
            .iter()
            .map(|s| Pedestrian {
                position: s.position,
                velocity: s.velocity,
                radius: cfg.radius,
                desired_speed: s.desired_speed,
                waypoint: s.waypoint,
                via: s.waypoint,
                waypoint_age: 0.0,
            })
            .collect();
        let trail = pedestrians.iter().map(|p| p.position).collect();
        Self {
            near: vec![Vec::new(); pedestrians.len()],
            routes: vec![Vec::new(); pedestrians.len()],
            static_gaps: Vec::with_capacity(pedestrians.len()),
            headings: Vec::with_capacity(pedestrians.len()),
            pedestrians,
            cfg: cfg.clone(),
            forces: Vec::with_capacity(spawns.len()),
            trail,
            substeps: 0,
        }
    }

    /// Advances every pedestrian by `dt`. `robot` is the robot as they see
    /// it, or `None` when they do not (the caller decides visibility).
    pub fn step(
        &mut self,
        map: &StaticMap,
        robot: Option<RobotMotion>,
        dt: f32,
        rng: &mut ChaCha8Rng,
    ) {
        self.trail.clear();
        self.trail
            .extend(self.pedestrians.iter().map(|p| p.position));
        match self.cfg.model {
            PedestrianModel::ConstantVelocity => {
                self.step_constant(map, dt);
                self.substeps = 1;
            }
            PedestrianModel::SocialForce1995 => {
                // The robot as the 1995 model saw it: a point where the
                // step leaves it.
                let point = robot.map(|r| {
                    let d = r.disc(dt);
                    PointAgent {
                        position: d.position,
                        velocity: d.velocity,
                    }
                });
                self.forces_1995(map, point);
                self.integrate(map, dt, false);
                self.substeps = 1;
            }
            PedestrianModel::PowerLaw | PedestrianModel::SocialForce2000 => {
                self.plan_missing_routes(map);
                let n = (dt / self.cfg.substep_s).ceil().max(1.0) as usize;
                let h = dt / n as f32;
                self.find_near_obstacles(map, dt);
                for k in 0..n {
                    let robot = robot.map(|r| r.disc(k as f32 * h));
                    self.forces_bodies(map, robot, h, rng);
                    self.integrate(map, h, true);
                }
                self.substeps = n;
            }
        }
        self.next_waypoints(map, dt, rng);
    }

    /// Puts pedestrian `i` at `position`, standing, bound for `waypoint`
    /// (its route planned afresh at the next step).
    pub fn respawn(&mut self, i: usize, position: Point2, waypoint: Point2) {
        let p = &mut self.pedestrians[i];
        p.position = position;
        p.velocity = Point2::default();
        p.waypoint = waypoint;
        p.via = waypoint;
        p.waypoint_age = 0.0;
        if let Some(r) = self.routes.get_mut(i) {
            r.clear();
        }
    }

    /// The sub-steps of the last step (1 for the models without bodies).
    pub fn substeps(&self) -> usize {
        self.substeps
    }

    /// Pedestrian `i`'s position at sub-step boundary `k` of the last step
    /// (0: where the step began; `substeps()`: where it ended). Before any
    /// step, the start.
    pub fn trail(&self, k: usize, i: usize) -> Point2 {
        let n = self.pedestrians.len();
        self.trail
            .get(k * n + i)
            .copied()
            .unwrap_or(self.pedestrians[i].position)
    }

    fn step_constant(&mut self, map: &StaticMap, dt: f32) {
        for p in &mut self.pedestrians {
            p.position = add(p.position, scale(p.velocity, dt));
            let r = p.radius;
            bounce(&mut p.position.x, &mut p.velocity.x, r, map.width - r);
            bounce(&mut p.position.y, &mut p.velocity.y, r, map.height - r);
        }
        self.trail
            .extend(self.pedestrians.iter().map(|p| p.position));
    }

    /// Routes for the pedestrians that have none yet (a new crowd).
    fn plan_missing_routes(&mut self, map: &StaticMap) {
        self.routes.resize(self.pedestrians.len(), Vec::new());
        for (p, r) in self.pedestrians.iter_mut().zip(&mut self.routes) {
            if r.is_empty() {
                route::plan(map, p.position, p.waypoint, p.radius, r);
                p.via = r[0];
            }
        }
    }

    /// The obstacles that can push each pedestrian during a step of `dt`.
    /// A circle is measured exactly at every sub-step; another (convex)
    /// shape by its supporting line at the point nearest the pedestrian at
    /// the step's start, which spares an exact projection per sub-step.
    /// The shape lies wholly beyond that line, so the distance to it is
    /// never over-estimated: exact along a face, and past a corner within
    /// the step a little short (the push a little strong, and the check
    /// for penetration a little early).
    fn find_near_obstacles(&mut self, map: &StaticMap, dt: f32) {
        let b = &self.cfg.body;
        self.near.resize(self.pedestrians.len(), Vec::new());
        for (p, near) in self.pedestrians.iter().zip(&mut self.near) {
            near.clear();
            let reach = p.radius + b.cutoff + self.cfg.max_speed_factor * p.desired_speed * dt;
            let c = p.position;
            map.for_each_obstacle_in(
                Point2::new(c.x - reach, c.y - reach),
                Point2::new(c.x + reach, c.y + reach),
                |o| {
                    if c.distance(o.center()) - o.bound_radius() >= reach {
                        return;
                    }
                    near.push(match o.shape {
                        ObstacleShape::Circle { radius } => Surface::Circle {
                            centre: o.center(),
                            radius,
                        },
                        _ => {
                            let q = o.closest_point(c);
                            let away = sub(c, q);
                            let d = norm(away);
                            let normal = if d > 1e-6 {
                                scale(away, 1.0 / d)
                            } else {
                                // Inside: out from the centre.
                                let out = sub(c, o.center());
                                scale(out, 1.0 / norm(out).max(1e-6))
                            };
                            Surface::Plane { point: q, normal }
                        }
                    });
                },
            );
        }
    }

    /// The forces of the models with bodies, into `self.forces`, for a
    /// sub-step of `h`.
    fn forces_bodies(
        &mut self,
        map: &StaticMap,
        robot: Option<Disc>,
        h: f32,
        rng: &mut ChaCha8Rng,
    ) {
        let cfg = &self.cfg;
        let b = &cfg.body;
        let power_law = cfg.model == PedestrianModel::PowerLaw;
        let reach = match power_law {
            true => cfg.power_law.sight,
            false => b.cutoff + 2.0 * cfg.radius,
        };
        self.forces.clear();
        self.static_gaps.clear();
        self.headings.clear();
        self.headings
            .extend(self.pedestrians.iter().map(Pedestrian::heading));
        // Driving, noise, walls and obstacles.
        for ((p, near), &e) in self.pedestrians.iter().zip(&self.near).zip(&self.headings) {
            let mut f = scale(
                sub(scale(e, p.desired_speed), p.velocity),
                1.0 / b.relaxation_time,
            );
            if cfg.noise > 0.0 {
                f.x += rng.random_range(-cfg.noise..=cfg.noise);
                f.y += rng.random_range(-cfg.noise..=cfg.noise);
            }
            let me = p.disc();
            let c = p.position;
            let walls = walls(map, c);
            for (d, n) in walls {
                f = add(f, bodies::hfv_static(&me, n, d, b, h));
            }
            let mut gap = walls.iter().map(|w| w.0).fold(f32::INFINITY, f32::min) - p.radius;
            for s in near {
                let (n, d) = s.normal_and_distance(c);
                gap = gap.min(d - p.radius);
                f = add(f, bodies::hfv_static(&me, n, d, b, h));
            }
            self.static_gaps.push(gap);
            if let Some(r) = &robot {
                f = add(f, pair(power_law, (&me, Some(e)), (r, None), cfg, h).0);
            }
            self.forces.push(f);
        }
        // Pairs, each once.
        let n = self.pedestrians.len();
        for i in 0..n {
            let (a, ea) = (self.pedestrians[i].disc(), self.headings[i]);
            for j in i + 1..n {
                let (bj, eb) = (self.pedestrians[j].disc(), self.headings[j]);
                let dx = sub(a.position, bj.position);
                if dot(dx, dx) > reach * reach {
                    continue;
                }
                let (fi, fj) = pair(power_law, (&a, Some(ea)), (&bj, Some(eb)), cfg, h);
                self.forces[i] = add(self.forces[i], fi);
                self.forces[j] = add(self.forces[j], fj);
            }
        }
    }

    /// Semi-implicit Euler over `h` with the forces in `self.forces`, the
    /// speed cap, and the static geometry kept out. With `near`, only the
    /// obstacles in `self.near` can be touched (the models with bodies
    /// find them for the whole step).
    fn integrate(&mut self, map: &StaticMap, h: f32, near: bool) {
        let cfg = &self.cfg;
        for (i, (p, f)) in self.pedestrians.iter_mut().zip(&self.forces).enumerate() {
            let mut v = add(p.velocity, scale(*f, h));
            let cap = cfg.max_speed_factor * p.desired_speed;
            let speed = norm(v);
            if speed > cap {
                v = scale(v, cap / speed);
            }
            p.velocity = v;
            let before = p.position;
            p.position = add(p.position, scale(v, h));
            // The static gap shrinks by at most the distance moved.
            let touching = !near || self.static_gaps[i] < norm(v) * h + 1e-4;
            if touching {
                resolve_penetration(map, p, before);
            }
        }
        self.trail
            .extend(self.pedestrians.iter().map(|p| p.position));
    }

    /// On to the next via point on reaching one; a new waypoint (and
    /// route) on arrival, or when the old one is too old (the pedestrian
    /// may be stuck).
    fn next_waypoints(&mut self, map: &StaticMap, dt: f32, rng: &mut ChaCha8Rng) {
        if self.cfg.model == PedestrianModel::ConstantVelocity {
            return;
        }
        let routed = self.cfg.model.has_bodies();
        let cfg = &self.cfg;
        for (i, p) in self.pedestrians.iter_mut().enumerate() {
            p.waypoint_age += dt;
            let mut route = self.routes.get_mut(i).filter(|_| routed);
            if let Some(r) = route.as_deref_mut()
                && r.len() > 1
                && p.position.distance(r[0]) < cfg.waypoint_tolerance
            {
                r.remove(0);
                p.via = r[0];
            }
            if p.position.distance(p.waypoint) < cfg.waypoint_tolerance
                || p.waypoint_age > cfg.waypoint_timeout_s
            {
                if let Some(w) = free_point(map, p.radius + 0.05, rng, 100) {
                    p.waypoint = w;
                }
                p.waypoint_age = 0.0;
                p.via = p.waypoint;
                if let Some(r) = route {
                    route::plan(map, p.position, p.waypoint, p.radius, r);
                    p.via = r[0];
                }
            }
        }
    }
}

/// An obstacle's surface as the forces of one step see it.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Surface {
    Circle {
        centre: Point2,
        radius: f32,
    },
    /// The tangent line through `point`, `normal` pointing out.
    Plane {
        point: Point2,
        normal: Point2,
    },
}

impl Surface {
    /// The unit normal towards `p` and the distance of `p` from the
    /// surface (at most 0 inside).
    fn normal_and_distance(&self, p: Point2) -> (Point2, f32) {
        match *self {
            Surface::Circle { centre, radius } => {
                let away = sub(p, centre);
                let d = norm(away).max(1e-6);
                (scale(away, 1.0 / d), d - radius)
            }
            Surface::Plane { point, normal } => (normal, dot(sub(p, point), normal)),
        }
    }
}

/// The interaction of two discs in a model with bodies: Helbing, Farkas &
/// Vicsek's force, with the power law's anticipation added.
///
/// Returns the force on `i` and the force on `j`: Helbing, Farkas &
/// Vicsek's are equal and opposite; the anticipation of each is weighted
/// by whether it sees the other ([`seen`], `e_i` and `e_j` the directions
/// they walk in; `None` for the robot, which sees all round).
fn pair(
    power_law: bool,
    (i, e_i): (&Disc, Option<Point2>),
    (j, e_j): (&Disc, Option<Point2>),
    cfg: &PedestrianConfig,
    h: f32,
) -> (Point2, Point2) {
    let dx = sub(i.position, j.position);
    let near = cfg.body.cutoff + i.radius + j.radius;
    let f = if dot(dx, dx) < near * near {
        bodies::hfv_pair(i, j, &cfg.body, h)
    } else {
        Point2::default()
    };
    let (mut fi, mut fj) = (f, scale(f, -1.0));
    if power_law {
        let a = bodies::power_law_pair(i, j, &cfg.power_law);
        if a != Point2::default() {
            let p = &cfg.power_law;
            let w = |e: Option<Point2>, towards: Point2| {
                e.map_or(1.0, |e| {
                    if seen(p, e, towards) {
                        1.0
                    } else {
                        p.behind_weight
                    }
                })
            };
            fi = add(fi, scale(a, w(e_i, scale(dx, -1.0))));
            fj = sub(fj, scale(a, w(e_j, dx)));
        }
    }
    (fi, fj)
}

/// Whether a pedestrian walking along `e` sees what lies along `towards`:
/// within `fov_half_angle_deg` of its way (Helbing & Molnar 1995 give
/// people a field of view of 200 degrees).
/// The room's four walls as seen from `c`: the distance to each and its
/// inward normal.
fn walls(map: &StaticMap, c: Point2) -> [(f32, Point2); 4] {
    [
        (c.x, Point2::new(1.0, 0.0)),
        (map.width - c.x, Point2::new(-1.0, 0.0)),
        (c.y, Point2::new(0.0, 1.0)),
        (map.height - c.y, Point2::new(0.0, -1.0)),
    ]
}

fn seen(p: &PowerLawConfig, e: Point2, towards: Point2) -> bool {
    let cos_fov = p.fov_half_angle_deg.to_radians().cos();
    let d = dot(e, towards);
    // Within the angle: d >= |towards| cos(fov), compared squared.
    match (d >= 0.0, cos_fov >= 0.0) {
        (true, true) => d * d >= dot(towards, towards) * cos_fov * cos_fov,
        (true, false) => true,
        (false, true) => false,
        (false, false) => d * d <= dot(towards, towards) * cos_fov * cos_fov,
    }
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
    use crate::world::{Obstacle, ObstacleShape};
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

    fn config(model: PedestrianModel) -> PedestrianConfig {
        PedestrianConfig {
            model,
            ..ScenarioConfig::room_10x15().pedestrians
        }
    }

    const WALKING: [PedestrianModel; 3] = [
        PedestrianModel::PowerLaw,
        PedestrianModel::SocialForce2000,
        PedestrianModel::SocialForce1995,
    ];

    #[test]
    fn a_pedestrian_pushed_towards_a_wall_and_an_obstacle_ends_up_clear() {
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
                via: Point2::default(),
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
        let map = StaticMap::new(10.0, 15.0, vec![]);
        for model in WALKING {
            let mut crowd = Crowd::new(
                &config(model),
                &[spawn(Point2::new(2.0, 7.5), Point2::new(8.0, 7.5))],
            );
            let mut rng = ChaCha8Rng::seed_from_u64(0);
            for _ in 0..30 {
                crowd.step(&map, None, 0.1, &mut rng);
            }
            let p = crowd.pedestrians[0];
            // The perturbation of the models with bodies jitters it a little.
            assert!((p.velocity.x - 1.2).abs() < 0.15, "{model:?}: {p:?}");
            assert!(p.velocity.y.abs() < 0.15, "{model:?}: {p:?}");
            assert!(p.position.x > 4.5 && p.position.x < 6.0, "{model:?}: {p:?}");
        }
    }

    /// A pedestrian walking at `speed` straight at a robot standing at the
    /// room's centre, from `angle` off the robot's heading, 4 m away, its
    /// waypoint 4 m beyond the robot. Returns the smallest surface gap
    /// over 10 s and whether it got past the robot.
    fn walk_at_standing_robot(
        model: PedestrianModel,
        angle_deg: f32,
        speed: f32,
        visible: bool,
        seed: u64,
    ) -> (f32, bool) {
        let map = StaticMap::new(10.0, 15.0, vec![]);
        let robot = RobotMotion::standing(Pose2::new(5.0, 7.5, 0.0), 0.2);
        let (s, c) = angle_deg.to_radians().sin_cos();
        let from = Point2::new(5.0 + 4.0 * c, 7.5 + 4.0 * s);
        let to = Point2::new(5.0 - 4.0 * c, 7.5 - 4.0 * s);
        let mut sp = spawn(from, to);
        sp.desired_speed = speed;
        sp.velocity = Point2::new(-speed * c, -speed * s);
        let mut cfg = config(model);
        cfg.robot_visible = visible;
        let mut crowd = Crowd::new(&cfg, &[sp]);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let centre = robot.start.position();
        let mut closest = f32::INFINITY;
        let mut past = false;
        for _ in 0..100 {
            crowd.step(&map, visible.then_some(robot), 0.1, &mut rng);
            for k in 0..=crowd.substeps() {
                closest = closest.min(crowd.trail(k, 0).distance(centre) - 0.45);
            }
            // Beyond the robot, on the far side of the line through it
            // across the walk.
            let p = crowd.pedestrians[0].position;
            past |= (p.x - centre.x) * c + (p.y - centre.y) * s < -1.0;
        }
        (closest, past)
    }

    /// Both models with bodies, 10 seeds per case; `-- --nocapture` prints
    /// the table that docs/world.md's choice of default quotes. The default
    /// must keep clear (a surface gap above 0.05 m) and get past.
    #[test]
    fn a_pedestrian_never_walks_into_a_robot_standing_still() {
        eprintln!(
            "model, approach, speed: smallest gap over 10 seeds (m), mean, seeds that got past"
        );
        for model in [PedestrianModel::PowerLaw, PedestrianModel::SocialForce2000] {
            for angle in [0.0, 45.0, 90.0] {
                for speed in [1.0, 1.3] {
                    let runs: Vec<(f32, bool)> = (0..10)
                        .map(|seed| walk_at_standing_robot(model, angle, speed, true, seed))
                        .collect();
                    let least = runs.iter().map(|r| r.0).fold(f32::INFINITY, f32::min);
                    let mean = runs.iter().map(|r| r.0).sum::<f32>() / 10.0;
                    let past = runs.iter().filter(|r| r.1).count();
                    eprintln!(
                        "{}, {angle} deg, {speed} m/s: {least:.3}, {mean:.3}, {past}/10",
                        model.as_str()
                    );
                    if model == PedestrianModel::PowerLaw {
                        let case = format!("{angle} deg, {speed} m/s");
                        assert!(least > 0.05, "{case}: gap {least}");
                        // And it goes round: people do not wait for a
                        // robot to move.
                        assert_eq!(past, 10, "{case}: stuck before the robot");
                    }
                }
            }
        }
    }

    #[test]
    fn an_invisible_robot_is_walked_into() {
        for model in [PedestrianModel::PowerLaw, PedestrianModel::SocialForce2000] {
            for angle in [0.0, 45.0, 90.0] {
                let (gap, _) = walk_at_standing_robot(model, angle, 1.3, false, 0);
                assert!(gap < 0.0, "{model:?} {angle} deg: gap {gap}");
            }
        }
    }

    #[test]
    fn the_1995_crowd_walks_into_a_standing_robot_it_sees() {
        // The quirk the bodies fix: point agents stop inside the contact
        // distance.
        let (gap, _) = walk_at_standing_robot(PedestrianModel::SocialForce1995, 0.0, 1.3, true, 0);
        assert!(gap < 0.0, "gap {gap}");
    }

    #[test]
    fn a_crowd_of_twenty_never_overlaps() {
        let mut scenario_cfg = ScenarioConfig::room_10x15();
        scenario_cfg.pedestrians.count = 20;
        let s = crate::scenario::Scenario::eval(&scenario_cfg, 3).unwrap();
        let mut crowd = Crowd::new(&scenario_cfg.pedestrians, &s.pedestrians);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let robot = RobotMotion::standing(s.start, scenario_cfg.robot.radius);
        let mut worst = f32::INFINITY;
        for _ in 0..10_000 {
            crowd.step(&s.map, Some(robot), 0.1, &mut rng);
            let p = &crowd.pedestrians;
            for i in 0..p.len() {
                assert!(
                    s.map.distance(p[i].position) >= p[i].radius - 1e-3,
                    "{:?}",
                    p[i]
                );
                for j in i + 1..p.len() {
                    let gap = p[i].position.distance(p[j].position) - p[i].radius - p[j].radius;
                    worst = worst.min(gap);
                }
            }
        }
        assert!(worst > -0.05, "two pedestrians overlapped by {}", -worst);
    }

    /// Counts the waypoints pedestrian 0 reaches (not those it gave up on)
    /// in `steps` steps.
    fn waypoints_reached(crowd: &mut Crowd, map: &StaticMap, steps: usize, seed: u64) -> usize {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut reached = 0;
        for _ in 0..steps {
            let before = crowd.pedestrians[0].waypoint;
            crowd.step(map, None, 0.1, &mut rng);
            let p = crowd.pedestrians[0];
            if p.waypoint != before && p.position.distance(before) < 0.6 {
                reached += 1;
            }
        }
        reached
    }

    #[test]
    fn walks_round_an_obstacle_to_its_waypoints() {
        for model in [PedestrianModel::PowerLaw, PedestrianModel::SocialForce2000] {
            for shape in [
                ObstacleShape::Circle { radius: 0.6 },
                ObstacleShape::Box {
                    half_extents: Point2::new(0.4, 0.6),
                },
            ] {
                let map = StaticMap::new(
                    10.0,
                    15.0,
                    vec![Obstacle::new(shape.clone(), Pose2::new(5.0, 7.5, 0.0)).unwrap()],
                );
                // The obstacle lies on the straight line to the waypoint.
                let mut crowd = Crowd::new(
                    &config(model),
                    &[spawn(Point2::new(2.0, 7.5), Point2::new(8.0, 7.5))],
                );
                let mut rng = ChaCha8Rng::seed_from_u64(1);
                let mut first = None;
                for k in 0..200 {
                    crowd.step(&map, None, 0.1, &mut rng);
                    let p = crowd.pedestrians[0];
                    assert!(map.distance(p.position) >= p.radius - 1e-3, "{p:?}");
                    if p.waypoint != Point2::new(8.0, 7.5) {
                        first = Some(k);
                        break;
                    }
                }
                let first = first.unwrap_or(usize::MAX);
                assert!(
                    first < 150,
                    "{model:?} {shape:?}: the waypoint behind the obstacle took {first} steps"
                );
                // And on from there, waypoint after waypoint.
                let n = waypoints_reached(&mut crowd, &map, 1000, 2);
                assert!(n >= 5, "{model:?} {shape:?}: {n} waypoints in 100 s");
            }
        }
    }

    #[test]
    fn stays_out_of_obstacles() {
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
        for model in WALKING {
            let mut crowd = Crowd::new(
                &config(model),
                &[spawn(Point2::new(2.0, 7.5), Point2::new(8.0, 7.5))],
            );
            let mut rng = ChaCha8Rng::seed_from_u64(0);
            for _ in 0..200 {
                crowd.step(&map, None, 0.1, &mut rng);
                let p = crowd.pedestrians[0];
                assert!(
                    map.distance(p.position) >= p.radius - 1e-3,
                    "{model:?} {p:?}"
                );
            }
        }
    }

    #[test]
    fn what_comes_from_behind_is_anticipated_at_half_strength() {
        let cfg = config(PedestrianModel::PowerLaw);
        let d = |x: f32, vx: f32| Disc {
            position: Point2::new(x, 0.0),
            velocity: Point2::new(vx, 0.0),
            radius: 0.25,
        };
        // j closes on i from behind (-x) at 1 m/s more than i walks.
        let (i, j) = (d(0.0, 1.0), d(-2.0, 2.0));
        let (ahead, back) = (Point2::new(1.0, 0.0), Point2::new(-1.0, 0.0));
        let unseen = pair(true, (&i, Some(ahead)), (&j, Some(ahead)), &cfg, 0.02);
        let seen_by_i = pair(true, (&i, Some(back)), (&j, Some(ahead)), &cfg, 0.02);
        assert!(seen_by_i.0.x > 0.0, "{seen_by_i:?}");
        assert!(
            (unseen.0.x / seen_by_i.0.x - 0.5).abs() < 1e-5,
            "{unseen:?} {seen_by_i:?}"
        );
        // j sees i ahead of it: full strength, opposite.
        assert!((unseen.1.x + seen_by_i.0.x).abs() < 1e-5, "{unseen:?}");
        // The robot (no direction) sees all round.
        let robot = pair(true, (&i, Some(back)), (&j, None), &cfg, 0.02);
        assert_eq!(robot, seen_by_i);
    }

    #[test]
    fn the_trail_holds_each_sub_step() {
        let map = StaticMap::new(10.0, 15.0, vec![]);
        let mut crowd = Crowd::new(
            &config(PedestrianModel::PowerLaw),
            &[spawn(Point2::new(2.0, 7.5), Point2::new(8.0, 7.5))],
        );
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let start = crowd.pedestrians[0].position;
        crowd.step(&map, None, 0.1, &mut rng);
        // 0.1 s in sub-steps of at most 0.025 s.
        assert_eq!(crowd.substeps(), 4);
        assert_eq!(crowd.trail(0, 0), start);
        assert_eq!(crowd.trail(4, 0), crowd.pedestrians[0].position);
        // Moving on, each sub-step a little farther.
        let xs: Vec<f32> = (0..=4).map(|k| crowd.trail(k, 0).x).collect();
        assert!(xs.windows(2).all(|w| w[1] > w[0]), "{xs:?}");
    }

    #[test]
    fn constant_velocity_bounces_off_walls() {
        let cfg = config(PedestrianModel::ConstantVelocity);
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
