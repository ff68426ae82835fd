//! The static world: a closed rectangular room and parry2d obstacles kept
//! in a bounding volume hierarchy, so ray casts and distance queries visit
//! only the obstacles near the query.

use common::kinematics::{Point2, Pose2};
use common::map::{EpisodeMap, MapObstacle};
use parry2d::bounding_volume::Aabb;
use parry2d::math::{Pose, Vector};
use parry2d::partitioning::{Bvh, BvhBuildStrategy};
use parry2d::query::Ray;
use parry2d::shape::{Segment, SharedShape};

pub use common::map::{ObstacleShape, point_segment_distance, ray_circle};

/// A static obstacle placed in the room.
#[derive(Clone)]
pub struct Obstacle {
    pub shape: ObstacleShape,
    pub pose: Pose2,
    collider: SharedShape,
    iso: Pose,
    aabb: Aabb,
    /// Radius of a circle around `pose` that contains the obstacle.
    bound_radius: f32,
}

impl std::fmt::Debug for Obstacle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Obstacle")
            .field("shape", &self.shape)
            .field("pose", &self.pose)
            .finish()
    }
}

pub(crate) fn vec2(p: Point2) -> Vector {
    Vector::new(p.x, p.y)
}

pub(crate) fn point2(v: Vector) -> Point2 {
    Point2::new(v.x, v.y)
}

impl Obstacle {
    /// Builds the obstacle; `None` if a polygon is degenerate.
    pub fn new(shape: ObstacleShape, pose: Pose2) -> Option<Self> {
        let (collider, bound_radius) = match &shape {
            ObstacleShape::Box { half_extents: h } => {
                (SharedShape::cuboid(h.x, h.y), h.x.hypot(h.y))
            }
            ObstacleShape::Circle { radius } => (SharedShape::ball(*radius), *radius),
            ObstacleShape::Polygon { vertices } => {
                let pts = vertices.iter().copied().map(vec2).collect();
                let r = vertices
                    .iter()
                    .map(|v| v.x.hypot(v.y))
                    .fold(0.0f32, f32::max);
                (SharedShape::convex_polyline(pts)?, r)
            }
        };
        let iso = Pose::new(Vector::new(pose.x, pose.y), pose.theta);
        let aabb = collider.compute_aabb(&iso);
        Some(Self {
            shape,
            pose,
            collider,
            iso,
            aabb,
            bound_radius,
        })
    }

    pub fn center(&self) -> Point2 {
        self.pose.position()
    }

    pub fn bound_radius(&self) -> f32 {
        self.bound_radius
    }

    /// Distance from `p` to the obstacle, 0 inside it.
    pub fn distance(&self, p: Point2) -> f32 {
        match self.shape {
            ObstacleShape::Circle { radius } => (self.center().distance(p) - radius).max(0.0),
            _ => self.collider.distance_to_point(&self.iso, vec2(p), true),
        }
    }

    /// The closest point of the obstacle to `p` (`p` itself when inside).
    pub fn closest_point(&self, p: Point2) -> Point2 {
        point2(self.collider.project_point(&self.iso, vec2(p), true).point)
    }

    /// Distance along the unit direction `dir` from `origin` to the
    /// obstacle, if it is hit within `max`; 0 if `origin` is inside.
    pub fn cast_ray(&self, origin: Point2, dir: Point2, max: f32) -> Option<f32> {
        match self.shape {
            ObstacleShape::Circle { radius } => ray_circle(origin, dir, self.center(), radius, max),
            _ => self
                .collider
                .cast_ray(&self.iso, &Ray::new(vec2(origin), vec2(dir)), max, true),
        }
    }

    /// Distance from the segment `a`-`b` to the obstacle, 0 if they meet.
    pub fn segment_distance(&self, a: Point2, b: Point2) -> f32 {
        match self.shape {
            ObstacleShape::Circle { radius } => {
                (point_segment_distance(self.center(), a, b) - radius).max(0.0)
            }
            _ => {
                let seg = Segment::new(vec2(a), vec2(b));
                parry2d::query::distance(&Pose::IDENTITY, &seg, &self.iso, self.collider.as_ref())
                    .map_or_else(|_| self.distance(a).min(self.distance(b)), |d| d.distance)
            }
        }
    }

    /// The outline as world points (a circle as a 32-gon), for drawing.
    pub fn outline(&self) -> Vec<Point2> {
        let local: Vec<Point2> = match &self.shape {
            ObstacleShape::Box { half_extents: h } => vec![
                Point2::new(-h.x, -h.y),
                Point2::new(h.x, -h.y),
                Point2::new(h.x, h.y),
                Point2::new(-h.x, h.y),
            ],
            ObstacleShape::Circle { radius } => (0..32)
                .map(|i| {
                    let a = i as f32 * std::f32::consts::TAU / 32.0;
                    Point2::new(radius * a.cos(), radius * a.sin())
                })
                .collect(),
            ObstacleShape::Polygon { vertices } => vertices.clone(),
        };
        local.into_iter().map(|p| self.pose.to_world(p)).collect()
    }
}

/// The room and its static obstacles.
#[derive(Debug, Clone)]
pub struct StaticMap {
    pub width: f32,
    pub height: f32,
    obstacles: Vec<Obstacle>,
    bvh: Bvh,
}

impl StaticMap {
    /// The map as the processes exchange it, with an episode's start and
    /// goal.
    pub fn episode_map(&self, start: Pose2, goal: Point2) -> EpisodeMap {
        EpisodeMap {
            width: self.width,
            height: self.height,
            obstacles: self
                .obstacles
                .iter()
                .map(|o| MapObstacle {
                    shape: o.shape.clone(),
                    pose: o.pose,
                })
                .collect(),
            start,
            goal,
        }
    }

    pub fn new(width: f32, height: f32, obstacles: Vec<Obstacle>) -> Self {
        let aabbs: Vec<Aabb> = obstacles.iter().map(|o| o.aabb).collect();
        let bvh = Bvh::from_leaves(BvhBuildStrategy::Binned, &aabbs);
        Self {
            width,
            height,
            obstacles,
            bvh,
        }
    }

    pub fn obstacles(&self) -> &[Obstacle] {
        &self.obstacles
    }

    pub fn contains(&self, p: Point2) -> bool {
        (0.0..=self.width).contains(&p.x) && (0.0..=self.height).contains(&p.y)
    }

    /// Distance from `p` to the nearest wall (negative outside the room).
    pub fn wall_distance(&self, p: Point2) -> f32 {
        p.x.min(self.width - p.x).min(p.y).min(self.height - p.y)
    }

    /// Distance from `p` to the nearest obstacle, 0 inside one, or `max`
    /// if none is closer than `max`.
    pub fn obstacle_distance(&self, p: Point2, max: f32) -> f32 {
        self.nearest_obstacle(p, max)
            .map_or(max, |(_, d)| d.min(max))
    }

    /// The nearest obstacle to `p` within `max`: its index and distance
    /// (0 inside it).
    pub fn nearest_obstacle(&self, p: Point2, max: f32) -> Option<(usize, f32)> {
        self.bvh
            .project_point(vec2(p), max, |i, _| {
                let o = &self.obstacles[i as usize];
                Some(o.collider.project_point(&o.iso, vec2(p), true))
            })
            .map(|(i, (d, proj))| (i as usize, if proj.is_inside { 0.0 } else { d }))
    }

    /// Distance from `p` to the nearest wall or obstacle.
    pub fn distance(&self, p: Point2) -> f32 {
        let wall = self.wall_distance(p);
        if wall <= 0.0 {
            return wall;
        }
        self.obstacle_distance(p, wall)
    }

    /// Distance from the segment `a`-`b` (inside the room) to the nearest
    /// wall or obstacle; obstacles farther than `max` are not looked at,
    /// so the answer is exact when it is below `max`.
    pub fn segment_distance(&self, a: Point2, b: Point2, max: f32) -> f32 {
        // The room is convex: the wall distance is least at an end.
        let mut best = self.wall_distance(a).min(self.wall_distance(b));
        let reach = max.min(best);
        self.for_each_obstacle_in(
            Point2::new(a.x.min(b.x) - reach, a.y.min(b.y) - reach),
            Point2::new(a.x.max(b.x) + reach, a.y.max(b.y) + reach),
            |o| best = best.min(o.segment_distance(a, b)),
        );
        best
    }

    /// Whether a disc of radius `r` at `p` is clear of walls and obstacles.
    /// Touching counts as not free.
    pub fn disc_is_free(&self, p: Point2, r: f32) -> bool {
        self.distance(p) > r
    }

    /// Calls `f` for every obstacle whose bounding box meets `[lo, hi]`.
    pub fn for_each_obstacle_in(&self, lo: Point2, hi: Point2, mut f: impl FnMut(&Obstacle)) {
        self.for_each_obstacle_index_in(lo, hi, |i| f(&self.obstacles[i as usize]));
    }

    /// [`Self::for_each_obstacle_in`] with the obstacles' indices in
    /// [`Self::obstacles`].
    pub fn for_each_obstacle_index_in(&self, lo: Point2, hi: Point2, mut f: impl FnMut(u32)) {
        let aabb = Aabb::new(vec2(lo), vec2(hi));
        for i in self.bvh.intersect_aabb(&aabb) {
            f(i);
        }
    }

    /// Distance from `origin` (inside the room) along unit `dir` to the
    /// room's boundary, capped at `max`.
    pub fn wall_ray(&self, origin: Point2, dir: Point2, max: f32) -> f32 {
        let mut t = max;
        if dir.x > 0.0 {
            t = t.min((self.width - origin.x) / dir.x);
        } else if dir.x < 0.0 {
            t = t.min(-origin.x / dir.x);
        }
        if dir.y > 0.0 {
            t = t.min((self.height - origin.y) / dir.y);
        } else if dir.y < 0.0 {
            t = t.min(-origin.y / dir.y);
        }
        t.max(0.0)
    }

    /// Distance along unit `dir` to the first wall or obstacle, capped at
    /// `max`: one ray through the hierarchy.
    pub fn cast_ray(&self, origin: Point2, dir: Point2, max: f32) -> f32 {
        let wall = self.wall_ray(origin, dir, max);
        let ray = Ray::new(vec2(origin), vec2(dir));
        self.bvh
            .cast_ray(&ray, wall, |i, best| {
                self.obstacles[i as usize].cast_ray(origin, dir, best)
            })
            .map_or(wall, |(_, t)| t.min(wall))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map() -> StaticMap {
        StaticMap::new(
            10.0,
            6.0,
            vec![
                Obstacle::new(
                    ObstacleShape::Circle { radius: 0.5 },
                    Pose2::new(5.0, 3.0, 0.0),
                )
                .unwrap(),
                Obstacle::new(
                    ObstacleShape::Box {
                        half_extents: Point2::new(0.5, 0.25),
                    },
                    Pose2::new(2.0, 1.0, std::f32::consts::FRAC_PI_2),
                )
                .unwrap(),
            ],
        )
    }

    #[test]
    fn ray_hits_wall_at_known_distance() {
        let m = map();
        let d = m.cast_ray(Point2::new(1.0, 5.0), Point2::new(1.0, 0.0), 20.0);
        assert!((d - 9.0).abs() < 1e-5, "{d}");
        let d = m.cast_ray(Point2::new(1.0, 5.0), Point2::new(0.0, 1.0), 20.0);
        assert!((d - 1.0).abs() < 1e-5, "{d}");
        // Capped by the range.
        let d = m.cast_ray(Point2::new(1.0, 5.0), Point2::new(1.0, 0.0), 4.0);
        assert_eq!(d, 4.0);
    }

    #[test]
    fn ray_hits_circle_at_known_distance() {
        let m = map();
        let d = m.cast_ray(Point2::new(1.0, 3.0), Point2::new(1.0, 0.0), 20.0);
        assert!((d - 3.5).abs() < 1e-5, "{d}");
        // A diagonal ray at 45 degrees towards the centre.
        let s = std::f32::consts::FRAC_1_SQRT_2;
        let d = m.cast_ray(Point2::new(3.0, 1.0), Point2::new(s, s), 20.0);
        assert!((d - (8.0f32.sqrt() - 0.5)).abs() < 1e-4, "{d}");
    }

    #[test]
    fn ray_hits_rotated_box() {
        // The box is rotated 90 degrees: 0.25 half-width along x, 0.5 along y.
        let m = map();
        let d = m.cast_ray(Point2::new(0.5, 1.0), Point2::new(1.0, 0.0), 20.0);
        assert!((d - 1.25).abs() < 1e-5, "{d}");
        let d = m.cast_ray(Point2::new(2.0, 3.0), Point2::new(0.0, -1.0), 20.0);
        assert!((d - 1.5).abs() < 1e-5, "{d}");
    }

    #[test]
    fn distances() {
        let m = map();
        assert!((m.distance(Point2::new(5.0, 4.0)) - 0.5).abs() < 1e-6);
        assert!((m.distance(Point2::new(9.5, 5.0)) - 0.5).abs() < 1e-6);
        assert_eq!(m.distance(Point2::new(5.1, 3.0)), 0.0);
        assert!((m.obstacle_distance(Point2::new(2.0, 2.0), 10.0) - 0.5).abs() < 1e-5);
        assert_eq!(m.obstacle_distance(Point2::new(8.0, 1.0), 1.0), 1.0);
        assert_eq!(m.nearest_obstacle(Point2::new(5.0, 4.5), 5.0).unwrap().0, 0);
    }

    #[test]
    fn ray_circle_cases() {
        let c = Point2::new(0.0, 0.0);
        let x = Point2::new(1.0, 0.0);
        assert_eq!(
            ray_circle(Point2::new(-3.0, 0.0), x, c, 1.0, 10.0),
            Some(2.0)
        );
        assert_eq!(ray_circle(Point2::new(-3.0, 0.0), x, c, 1.0, 1.0), None);
        assert_eq!(ray_circle(Point2::new(3.0, 0.0), x, c, 1.0, 10.0), None);
        assert_eq!(
            ray_circle(Point2::new(0.5, 0.0), x, c, 1.0, 10.0),
            Some(0.0)
        );
        assert_eq!(ray_circle(Point2::new(-3.0, 1.5), x, c, 1.0, 10.0), None);
    }
}
