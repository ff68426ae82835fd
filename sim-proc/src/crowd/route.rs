//! Routes round the furniture: pedestrians walk to a waypoint through via
//! points beside the obstacles that block the straight line, as people
//! plan a detour round a table before they reach it (crowd simulators give
//! their agents such routes from a roadmap or a navigation mesh; the
//! forces then only steer among the others).
//!
//! The route is found once per waypoint: while an obstacle lies within the
//! walker's radius plus a margin of the line to the target, a via point
//! goes beside the first such obstacle, on the side that keeps the walk
//! clearer and shorter. At most [`MAX_VIAS`] of them; past that the
//! forces cope (and a waypoint not reached in time is given up).

use common::kinematics::Point2;

use super::{add, norm, scale, sub};
use crate::world::{Obstacle, StaticMap};

/// Via points in one route, at most.
pub const MAX_VIAS: usize = 4;

/// Beyond the walker's radius, the clearance a route keeps, m.
pub const MARGIN: f32 = 0.15;

/// The obstacle nearest `from` among those within `clear` of the segment
/// `from`-`to`.
fn first_blocker(map: &StaticMap, from: Point2, to: Point2, clear: f32) -> Option<&Obstacle> {
    let d = sub(to, from);
    let len = norm(d).max(1e-6);
    let dir = scale(d, 1.0 / len);
    let mut best: Option<(f32, &Obstacle)> = None;
    map.for_each_obstacle_index_in(
        Point2::new(from.x.min(to.x) - clear, from.y.min(to.y) - clear),
        Point2::new(from.x.max(to.x) + clear, from.y.max(to.y) + clear),
        |i| {
            let o = &map.obstacles()[i as usize];
            if o.segment_distance(from, to) < clear {
                let along = (o.center().x - from.x) * dir.x + (o.center().y - from.y) * dir.y;
                if best.is_none_or(|(a, _)| along < a) {
                    best = Some((along, o));
                }
            }
        },
    );
    best.map(|(_, o)| o)
}

/// The route from `from` to `to` for a disc of radius `r`, into `out`:
/// via points, then `to`.
pub fn plan(map: &StaticMap, from: Point2, to: Point2, r: f32, out: &mut Vec<Point2>) {
    out.clear();
    let clear = r + MARGIN;
    let mut at = from;
    for _ in 0..MAX_VIAS {
        let Some(o) = first_blocker(map, at, to, clear) else {
            break;
        };
        let d = sub(to, at);
        let len = norm(d);
        if len < 1e-3 {
            break;
        }
        let side = Point2::new(-d.y / len, d.x / len);
        let reach = o.bound_radius() + clear + 0.05;
        let c = o.center();
        // Each side's via point, judged by the clearance of the walk to it
        // and on, then by length.
        let judge = |v: Point2| {
            let free = map.distance(v) - r;
            let walk = map.segment_distance(at, v, clear) - r;
            let length = norm(sub(v, at)) + norm(sub(to, v));
            (free.min(walk), length)
        };
        let (a, b) = (add(c, scale(side, reach)), sub(c, scale(side, reach)));
        let (ja, jb) = (judge(a), judge(b));
        let (v, (clearance, _)) = match (ja.0 > 0.0, jb.0 > 0.0) {
            (true, false) => (a, ja),
            (false, true) => (b, jb),
            _ if ja.1 <= jb.1 => (a, ja),
            _ => (b, jb),
        };
        if clearance <= 0.0 {
            break; // boxed in: walk straight, the forces cope
        }
        out.push(v);
        at = v;
    }
    out.push(to);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::ObstacleShape;
    use common::kinematics::Pose2;

    fn clear_walk(map: &StaticMap, from: Point2, route: &[Point2], r: f32) -> f32 {
        let mut at = from;
        let mut worst = f32::INFINITY;
        for &p in route {
            worst = worst.min(map.segment_distance(at, p, 1.0) - r);
            at = p;
        }
        worst
    }

    #[test]
    fn a_clear_line_is_the_route() {
        let map = StaticMap::new(10.0, 10.0, vec![]);
        let mut out = Vec::new();
        plan(
            &map,
            Point2::new(1.0, 1.0),
            Point2::new(9.0, 9.0),
            0.25,
            &mut out,
        );
        assert_eq!(out, [Point2::new(9.0, 9.0)]);
    }

    #[test]
    fn goes_round_the_obstacles_in_the_way() {
        let box_at = |x: f32, y: f32| {
            Obstacle::new(
                ObstacleShape::Box {
                    half_extents: Point2::new(0.4, 0.7),
                },
                Pose2::new(x, y, 0.3),
            )
            .unwrap()
        };
        let map = StaticMap::new(12.0, 10.0, vec![box_at(4.0, 5.0), box_at(8.0, 5.2)]);
        let (from, to) = (Point2::new(1.0, 5.0), Point2::new(11.0, 5.0));
        let mut out = Vec::new();
        plan(&map, from, to, 0.25, &mut out);
        assert!(out.len() >= 3, "{out:?}");
        assert_eq!(*out.last().unwrap(), to);
        assert!(clear_walk(&map, from, &out, 0.25) > 0.0, "{out:?}");
    }
}
