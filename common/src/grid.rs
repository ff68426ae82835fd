//! An occupancy grid of the static map, as a map server would hand it to a
//! planner, and a breadth-first reachability search over it.

use crate::kinematics::Point2;
use std::collections::VecDeque;

/// Row-major cells over `[0, cols*resolution] x [0, rows*resolution]`;
/// `true` is occupied. Cell `(c, r)` covers x in `[c, c+1) * resolution`.
#[derive(Debug, Clone, PartialEq)]
pub struct OccupancyGrid {
    pub resolution: f32,
    pub cols: usize,
    pub rows: usize,
    pub occupied: Vec<bool>,
}

impl OccupancyGrid {
    /// An empty grid covering `width x height` metres.
    pub fn new(width: f32, height: f32, resolution: f32) -> Self {
        let cols = (width / resolution).ceil().max(1.0) as usize;
        let rows = (height / resolution).ceil().max(1.0) as usize;
        Self {
            resolution,
            cols,
            rows,
            occupied: vec![false; cols * rows],
        }
    }

    pub fn index(&self, col: usize, row: usize) -> usize {
        row * self.cols + col
    }

    /// The cell holding `p`, if it lies on the grid.
    pub fn cell_of(&self, p: Point2) -> Option<(usize, usize)> {
        let (c, r) = (p.x / self.resolution, p.y / self.resolution);
        (c >= 0.0 && r >= 0.0 && (c as usize) < self.cols && (r as usize) < self.rows)
            .then_some((c as usize, r as usize))
    }

    pub fn center(&self, col: usize, row: usize) -> Point2 {
        Point2::new(
            (col as f32 + 0.5) * self.resolution,
            (row as f32 + 0.5) * self.resolution,
        )
    }

    pub fn is_free(&self, col: usize, row: usize) -> bool {
        !self.occupied[self.index(col, row)]
    }

    /// The free cells that a 4-connected path of free cells joins to the
    /// cell of `from`, as a mask over `occupied`'s indices; `None` if `from`
    /// is off the grid or occupied.
    pub fn reachable_from(&self, from: Point2) -> Option<Vec<bool>> {
        let start = self.cell_of(from).filter(|&(c, r)| self.is_free(c, r))?;
        let mut seen = vec![false; self.occupied.len()];
        let mut queue = VecDeque::from([start]);
        seen[self.index(start.0, start.1)] = true;
        while let Some((c, r)) = queue.pop_front() {
            let neighbours = [
                (c.wrapping_sub(1), r),
                (c + 1, r),
                (c, r.wrapping_sub(1)),
                (c, r + 1),
            ];
            for (nc, nr) in neighbours {
                if nc < self.cols && nr < self.rows {
                    let i = self.index(nc, nr);
                    if !seen[i] && !self.occupied[i] {
                        seen[i] = true;
                        queue.push_back((nc, nr));
                    }
                }
            }
        }
        Some(seen)
    }

    /// Whether a 4-connected path of free cells joins the cells of `a` and
    /// `b`. False if either is off the grid or occupied.
    pub fn reachable(&self, a: Point2, b: Point2) -> bool {
        let Some(goal) = self.cell_of(b) else {
            return false;
        };
        self.reachable_from(a)
            .is_some_and(|mask| mask[self.index(goal.0, goal.1)])
    }
}

impl OccupancyGrid {
    /// A copy with every cell whose centre lies within `radius` of an
    /// occupied cell's centre, or of the grid's border (the room's walls),
    /// marked occupied: the configuration space of a disc of that radius.
    pub fn inflated(&self, radius: f32) -> OccupancyGrid {
        let mut out = self.clone();
        let res = self.resolution;
        let k = (radius / res).ceil() as i64;
        let r2 = (radius / res) * (radius / res);
        for row in 0..self.rows {
            for col in 0..self.cols {
                let c = self.center(col, row);
                let wall =
                    c.x.min(c.y)
                        .min(self.cols as f32 * res - c.x)
                        .min(self.rows as f32 * res - c.y);
                if wall < radius {
                    let i = self.index(col, row);
                    out.occupied[i] = true;
                }
            }
        }
        // Stamp a disc around each occupied cell that borders a free one
        // (interior cells are covered by their border's discs).
        for row in 0..self.rows {
            for col in 0..self.cols {
                if !self.occupied[self.index(col, row)] {
                    continue;
                }
                let border = [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)]
                    .iter()
                    .any(|(dc, dr)| {
                        let (nc, nr) = (col as i64 + dc, row as i64 + dr);
                        nc >= 0
                            && nr >= 0
                            && (nc as usize) < self.cols
                            && (nr as usize) < self.rows
                            && !self.occupied[self.index(nc as usize, nr as usize)]
                    });
                if !border {
                    continue;
                }
                for dr in -k..=k {
                    for dc in -k..=k {
                        if (dc * dc + dr * dr) as f32 > r2 {
                            continue;
                        }
                        let (nc, nr) = (col as i64 + dc, row as i64 + dr);
                        if nc >= 0
                            && nr >= 0
                            && (nc as usize) < self.cols
                            && (nr as usize) < self.rows
                        {
                            let i = self.index(nc as usize, nr as usize);
                            out.occupied[i] = true;
                        }
                    }
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wall_with_gap_and_without() {
        let mut g = OccupancyGrid::new(5.0, 5.0, 1.0);
        for r in 0..5 {
            if r != 3 {
                let i = g.index(2, r);
                g.occupied[i] = true;
            }
        }
        let (a, b) = (Point2::new(0.5, 0.5), Point2::new(4.5, 0.5));
        assert!(g.reachable(a, b));
        let i = g.index(2, 3);
        g.occupied[i] = true;
        assert!(!g.reachable(a, b));
        assert!(!g.reachable(a, Point2::new(7.0, 0.5)));
        assert!(!g.reachable(a, Point2::new(2.5, 0.5)));
    }

    #[test]
    fn inflation_grows_obstacles_and_walls() {
        let mut g = OccupancyGrid::new(2.0, 2.0, 0.1);
        let i = g.index(10, 10);
        g.occupied[i] = true;
        let f = g.inflated(0.25);
        // Centre (1.05, 1.05); cells within 0.25 m of it are occupied.
        assert!(!f.is_free(12, 10) && !f.is_free(10, 8) && !f.is_free(12, 11));
        assert!(f.is_free(13, 10) && f.is_free(10, 6));
        // The walls: the outer 2 rings (centres 0.05 and 0.15 from the edge).
        assert!(!f.is_free(0, 5) && !f.is_free(1, 5) && !f.is_free(5, 19));
        assert!(f.is_free(3, 5));
        assert!(g.is_free(0, 5), "the original is unchanged");
    }
}
