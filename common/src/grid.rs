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
}
