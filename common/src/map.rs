//! An episode's static map as the processes exchange it: the room, the
//! obstacles' shapes and poses, the start and the goal. The simulator
//! sends it at each episode's start ([`crate::graph::MapHeader`] and a slice
//! of [`crate::graph::WireObstacle`]); planners rasterise it with
//! [`EpisodeMap::occupancy`], the same code in one process and in the
//! graph.
//!
//! The distances here are written out by hand (boxes, circles, convex
//! polygons), so that this crate needs no geometry library.

use crate::graph::{GRAPH_VERSION, MAX_POLYGON_VERTICES, MapHeader, WireObstacle};
use crate::grid::OccupancyGrid;
use crate::kinematics::{Point2, Pose2};

/// An obstacle's geometry in its own frame (centred on the origin).
#[derive(Debug, Clone, PartialEq)]
pub enum ObstacleShape {
    /// A rectangle with these half extents, rotated by the pose's angle.
    Box {
        half_extents: Point2,
    },
    Circle {
        radius: f32,
    },
    /// A convex polygon, vertices counter-clockwise.
    Polygon {
        vertices: Vec<Point2>,
    },
}

/// An obstacle placed in the room.
#[derive(Debug, Clone, PartialEq)]
pub struct MapObstacle {
    pub shape: ObstacleShape,
    pub pose: Pose2,
}

impl MapObstacle {
    /// Radius of a circle around the pose that contains the obstacle.
    pub fn bound_radius(&self) -> f32 {
        match &self.shape {
            ObstacleShape::Box { half_extents: h } => h.x.hypot(h.y),
            ObstacleShape::Circle { radius } => *radius,
            ObstacleShape::Polygon { vertices } => vertices
                .iter()
                .map(|v| v.x.hypot(v.y))
                .fold(0.0f32, f32::max),
        }
    }

    /// Distance from `p` (world frame) to the obstacle, 0 inside it.
    pub fn distance(&self, p: Point2) -> f32 {
        match &self.shape {
            ObstacleShape::Circle { radius } => {
                (self.pose.position().distance(p) - radius).max(0.0)
            }
            ObstacleShape::Box { half_extents: h } => {
                let l = self.pose.to_local(p);
                let dx = (l.x.abs() - h.x).max(0.0);
                let dy = (l.y.abs() - h.y).max(0.0);
                (dx * dx + dy * dy).sqrt()
            }
            ObstacleShape::Polygon { vertices } => {
                let l = self.pose.to_local(p);
                let n = vertices.len();
                let edges = (0..n).map(|i| (vertices[i], vertices[(i + 1) % n]));
                // Inside a counter-clockwise convex polygon: left of every
                // edge.
                let inside = edges
                    .clone()
                    .all(|(a, b)| (b.x - a.x) * (l.y - a.y) - (b.y - a.y) * (l.x - a.x) >= 0.0);
                if inside {
                    0.0
                } else {
                    edges
                        .map(|(a, b)| point_segment_distance(l, a, b))
                        .fold(f32::INFINITY, f32::min)
                }
            }
        }
    }
}

/// The static part of an episode: what a map server and the task give a
/// planner.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeMap {
    pub width: f32,
    pub height: f32,
    pub obstacles: Vec<MapObstacle>,
    pub start: Pose2,
    pub goal: Point2,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MapError {
    #[error("map message of graph version {got}, expected {GRAPH_VERSION}")]
    Version { got: u32 },
    #[error("map message: header says {header} obstacles, the payload has {payload}")]
    Count { header: u32, payload: usize },
    #[error("map message: obstacle {index} has unknown kind {kind}")]
    Kind { index: usize, kind: u32 },
    #[error(
        "obstacle {index}: a polygon of {vertices} vertices (the map message carries 3 to {MAX_POLYGON_VERTICES})"
    )]
    Vertices { index: usize, vertices: usize },
    #[error("map message: {what} is not finite or not positive")]
    Value { what: &'static str },
}

impl EpisodeMap {
    /// Distance from `p` to the nearest wall (negative outside the room).
    pub fn wall_distance(&self, p: Point2) -> f32 {
        p.x.min(self.width - p.x).min(p.y).min(self.height - p.y)
    }

    /// The planners' grid of the map: a cell is occupied when its centre
    /// lies within half a cell's diagonal of a wall or an obstacle, so a
    /// free cell is free everywhere for a point.
    pub fn occupancy(&self, resolution: f32) -> OccupancyGrid {
        self.occupancy_inflated(resolution, resolution * std::f32::consts::FRAC_1_SQRT_2)
    }

    /// A grid whose cells are occupied when their centre is closer than
    /// `inflate` to a wall or an obstacle.
    pub fn occupancy_inflated(&self, resolution: f32, inflate: f32) -> OccupancyGrid {
        let mut grid = OccupancyGrid::new(self.width, self.height, resolution);
        for row in 0..grid.rows {
            for col in 0..grid.cols {
                if self.wall_distance(grid.center(col, row)) < inflate {
                    let i = grid.index(col, row);
                    grid.occupied[i] = true;
                }
            }
        }
        for o in &self.obstacles {
            let (c, r) = (o.pose.position(), o.bound_radius() + inflate);
            let cell = |v: f32, n: usize| ((v / resolution).floor().max(0.0) as usize).min(n - 1);
            let lo = (cell(c.x - r, grid.cols), cell(c.y - r, grid.rows));
            let hi = (cell(c.x + r, grid.cols), cell(c.y + r, grid.rows));
            for row in lo.1..=hi.1 {
                for col in lo.0..=hi.0 {
                    let i = grid.index(col, row);
                    if !grid.occupied[i] && o.distance(grid.center(col, row)) < inflate {
                        grid.occupied[i] = true;
                    }
                }
            }
        }
        grid
    }

    /// The map on the wire, for the episode `header` names (its `episode`,
    /// `eval` and `eval_seed` are the caller's to fill).
    pub fn to_wire(&self) -> Result<(MapHeader, Vec<WireObstacle>), MapError> {
        let obstacles = self
            .obstacles
            .iter()
            .enumerate()
            .map(|(index, o)| {
                let mut w = WireObstacle {
                    pose: o.pose,
                    ..WireObstacle::default()
                };
                match &o.shape {
                    ObstacleShape::Box { half_extents } => {
                        w.kind = WireObstacle::BOX;
                        w.half_extents = *half_extents;
                    }
                    ObstacleShape::Circle { radius } => {
                        w.kind = WireObstacle::CIRCLE;
                        w.radius = *radius;
                    }
                    ObstacleShape::Polygon { vertices } => {
                        if !(3..=MAX_POLYGON_VERTICES).contains(&vertices.len()) {
                            return Err(MapError::Vertices {
                                index,
                                vertices: vertices.len(),
                            });
                        }
                        w.kind = WireObstacle::POLYGON;
                        w.vertex_count = vertices.len() as u32;
                        w.vertices[..vertices.len()].copy_from_slice(vertices);
                    }
                }
                Ok(w)
            })
            .collect::<Result<Vec<_>, _>>()?;
        let header = MapHeader {
            version: GRAPH_VERSION,
            eval: 0,
            episode: 0,
            eval_seed: 0,
            width: self.width,
            height: self.height,
            start: self.start,
            goal: self.goal,
            obstacle_count: obstacles.len() as u32,
        };
        Ok((header, obstacles))
    }

    /// The map from the wire; an error names what does not hold.
    pub fn from_wire(header: &MapHeader, obstacles: &[WireObstacle]) -> Result<Self, MapError> {
        if header.version != GRAPH_VERSION {
            return Err(MapError::Version {
                got: header.version,
            });
        }
        if header.obstacle_count as usize != obstacles.len() {
            return Err(MapError::Count {
                header: header.obstacle_count,
                payload: obstacles.len(),
            });
        }
        let positive = |v: f32, what| {
            if v.is_finite() && v > 0.0 {
                Ok(v)
            } else {
                Err(MapError::Value { what })
            }
        };
        let width = positive(header.width, "the room's width")?;
        let height = positive(header.height, "the room's height")?;
        let obstacles = obstacles
            .iter()
            .enumerate()
            .map(|(index, w)| {
                let shape = match w.kind {
                    WireObstacle::BOX => ObstacleShape::Box {
                        half_extents: w.half_extents,
                    },
                    WireObstacle::CIRCLE => ObstacleShape::Circle { radius: w.radius },
                    WireObstacle::POLYGON => {
                        let n = w.vertex_count as usize;
                        if !(3..=MAX_POLYGON_VERTICES).contains(&n) {
                            return Err(MapError::Vertices { index, vertices: n });
                        }
                        ObstacleShape::Polygon {
                            vertices: w.vertices[..n].to_vec(),
                        }
                    }
                    kind => return Err(MapError::Kind { index, kind }),
                };
                Ok(MapObstacle {
                    shape,
                    pose: w.pose,
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            width,
            height,
            obstacles,
            start: header.start,
            goal: header.goal,
        })
    }
}

/// Ray against a disc: the entry distance along the unit `dir`, 0 if
/// `origin` is inside, `None` if missed or beyond `max`.
pub fn ray_circle(
    origin: Point2,
    dir: Point2,
    center: Point2,
    radius: f32,
    max: f32,
) -> Option<f32> {
    let (ox, oy) = (origin.x - center.x, origin.y - center.y);
    let c = ox * ox + oy * oy - radius * radius;
    if c <= 0.0 {
        return Some(0.0);
    }
    let b = ox * dir.x + oy * dir.y;
    if b >= 0.0 {
        return None; // moving away and outside
    }
    let disc = b * b - c;
    if disc < 0.0 {
        return None;
    }
    let t = -b - disc.sqrt();
    (t <= max).then_some(t.max(0.0))
}

/// Distance from `p` to the segment `a`-`b`.
pub fn point_segment_distance(p: Point2, a: Point2, b: Point2) -> f32 {
    let (dx, dy) = (b.x - a.x, b.y - a.y);
    let len2 = dx * dx + dy * dy;
    let s = if len2 > 0.0 {
        (((p.x - a.x) * dx + (p.y - a.y) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let (x, y) = (a.x + s * dx - p.x, a.y + s * dy - p.y);
    (x * x + y * y).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map() -> EpisodeMap {
        EpisodeMap {
            width: 10.0,
            height: 15.0,
            obstacles: vec![
                MapObstacle {
                    shape: ObstacleShape::Box {
                        half_extents: Point2::new(1.0, 0.5),
                    },
                    pose: Pose2::new(3.0, 3.0, std::f32::consts::FRAC_PI_2),
                },
                MapObstacle {
                    shape: ObstacleShape::Circle { radius: 0.5 },
                    pose: Pose2::new(7.0, 7.0, 0.0),
                },
                MapObstacle {
                    shape: ObstacleShape::Polygon {
                        vertices: vec![
                            Point2::new(-1.0, -1.0),
                            Point2::new(1.0, -1.0),
                            Point2::new(0.0, 1.0),
                        ],
                    },
                    pose: Pose2::new(5.0, 11.0, 0.0),
                },
            ],
            start: Pose2::new(1.0, 1.0, 0.3),
            goal: Point2::new(9.0, 14.0),
        }
    }

    #[test]
    fn distances_to_each_shape() {
        let m = map();
        let [b, c, p] = [&m.obstacles[0], &m.obstacles[1], &m.obstacles[2]];
        // The box turned 90°: 1 m half extent along y now.
        assert!((b.distance(Point2::new(3.0, 5.0)) - 1.0).abs() < 1e-5);
        assert!((b.distance(Point2::new(4.5, 3.0)) - 1.0).abs() < 1e-5);
        assert_eq!(b.distance(Point2::new(3.2, 3.5)), 0.0);
        assert!((c.distance(Point2::new(7.0, 9.0)) - 1.5).abs() < 1e-6);
        assert_eq!(c.distance(Point2::new(7.1, 7.0)), 0.0);
        assert_eq!(p.distance(Point2::new(5.0, 10.5)), 0.0);
        assert!((p.distance(Point2::new(5.0, 9.0)) - 1.0).abs() < 1e-6);
        // Beyond the apex.
        assert!((p.distance(Point2::new(5.0, 13.0)) - 1.0).abs() < 1e-6);
        assert_eq!(m.wall_distance(Point2::new(2.0, 14.0)), 1.0);
    }

    #[test]
    fn the_grid_marks_what_is_near_walls_and_obstacles() {
        let m = map();
        let g = m.occupancy(0.1);
        let at = |x: f32, y: f32| g.occupied[g.index((x / 0.1) as usize, (y / 0.1) as usize)];
        assert!(at(0.01, 5.0) && at(7.0, 7.0) && at(3.0, 3.9) && at(5.0, 10.5));
        assert!(!at(1.0, 1.0) && !at(7.0, 7.7) && !at(3.0, 4.2));
    }

    #[test]
    fn the_map_crosses_the_wire_and_bad_messages_are_errors() {
        let m = map();
        let (h, o) = m.to_wire().unwrap();
        assert_eq!(EpisodeMap::from_wire(&h, &o).unwrap(), m);
        assert_eq!(
            EpisodeMap::from_wire(&h, &o[..2]),
            Err(MapError::Count {
                header: 3,
                payload: 2
            })
        );
        let mut bad = o.clone();
        bad[1].kind = 9;
        assert_eq!(
            EpisodeMap::from_wire(&h, &bad),
            Err(MapError::Kind { index: 1, kind: 9 })
        );
        bad = o.clone();
        bad[2].vertex_count = 40;
        let e = EpisodeMap::from_wire(&h, &bad).unwrap_err();
        assert!(e.to_string().contains("obstacle 2"), "{e}");
        let mut h2 = h;
        h2.width = f32::NAN;
        assert!(EpisodeMap::from_wire(&h2, &o).is_err());
        h2 = h;
        h2.version += 1;
        assert!(matches!(
            EpisodeMap::from_wire(&h2, &o),
            Err(MapError::Version { .. })
        ));
        let mut big = m.clone();
        big.obstacles[2].shape = ObstacleShape::Polygon {
            vertices: vec![Point2::default(); 9],
        };
        assert!(matches!(
            big.to_wire(),
            Err(MapError::Vertices { index: 2, .. })
        ));
    }
}
