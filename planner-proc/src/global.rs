//! The global path: A* on the inflated occupancy grid of the static map,
//! and the carrot a local planner follows at a lookahead along it.

use common::grid::OccupancyGrid;
use common::kinematics::Point2;
use std::cmp::Ordering;
use std::collections::BinaryHeap;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PathError {
    #[error("start ({x:.2}, {y:.2}) is off the map or inside an inflated obstacle")]
    BlockedStart { x: f32, y: f32 },
    #[error("goal ({x:.2}, {y:.2}) is off the map or inside an inflated obstacle")]
    BlockedGoal { x: f32, y: f32 },
    #[error("no path from start to goal on the inflated static map")]
    Unreachable,
}

/// A polyline from the start to the goal through free cell centres.
#[derive(Debug, Clone, PartialEq)]
pub struct GlobalPath {
    pub points: Vec<Point2>,
}

#[derive(Clone, Copy, PartialEq)]
struct Open {
    f: f32,
    g: f32,
    cell: usize,
}

impl Eq for Open {}

impl Ord for Open {
    fn cmp(&self, other: &Self) -> Ordering {
        // Smallest f first; ties broken by largest g (deeper first), then by
        // cell index, so the search is deterministic.
        other
            .f
            .total_cmp(&self.f)
            .then(self.g.total_cmp(&other.g))
            .then(other.cell.cmp(&self.cell))
    }
}

impl PartialOrd for Open {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

/// The cells one move from `cell` (index) and the moves' lengths in
/// cells: the 8 neighbours that are free, a diagonal only when both cells
/// beside it are free too (a move never cuts an occupied corner).
pub fn moves(grid: &OccupancyGrid, cell: usize) -> impl Iterator<Item = (usize, f32)> + '_ {
    let (c, r) = ((cell % grid.cols) as i64, (cell / grid.cols) as i64);
    let free = move |c: i64, r: i64| {
        c >= 0
            && r >= 0
            && (c as usize) < grid.cols
            && (r as usize) < grid.rows
            && grid.is_free(c as usize, r as usize)
    };
    [
        (-1, 0),
        (1, 0),
        (0, -1),
        (0, 1),
        (-1, -1),
        (-1, 1),
        (1, -1),
        (1, 1),
    ]
    .into_iter()
    .filter(move |&(dc, dr)| {
        let diagonal = dc != 0 && dr != 0;
        free(c + dc, r + dr) && (!diagonal || (free(c + dc, r) && free(c, r + dr)))
    })
    .map(move |(dc, dr)| {
        let i = grid.index((c + dc) as usize, (r + dr) as usize);
        (
            i,
            if dc != 0 && dr != 0 {
                std::f32::consts::SQRT_2
            } else {
                1.0
            },
        )
    })
}

/// Shortest 8-connected path of free cells from `start` to `goal` (A* with
/// the octile heuristic; a diagonal move needs both side cells free, so the
/// path never cuts an occupied corner). The returned points run from
/// `start` through the cell centres to `goal`.
pub fn astar(grid: &OccupancyGrid, start: Point2, goal: Point2) -> Result<GlobalPath, PathError> {
    let s = grid
        .cell_of(start)
        .filter(|&(c, r)| grid.is_free(c, r))
        .ok_or(PathError::BlockedStart {
            x: start.x,
            y: start.y,
        })?;
    let g = grid
        .cell_of(goal)
        .filter(|&(c, r)| grid.is_free(c, r))
        .ok_or(PathError::BlockedGoal {
            x: goal.x,
            y: goal.y,
        })?;
    let n = grid.occupied.len();
    let (si, gi) = (grid.index(s.0, s.1), grid.index(g.0, g.1));
    let h = |i: usize| {
        let (c, r) = (i % grid.cols, i / grid.cols);
        let dx = (c as f32 - g.0 as f32).abs();
        let dy = (r as f32 - g.1 as f32).abs();
        dx.max(dy) + (std::f32::consts::SQRT_2 - 1.0) * dx.min(dy)
    };
    let mut cost = vec![f32::INFINITY; n];
    let mut parent = vec![usize::MAX; n];
    let mut closed = vec![false; n];
    let mut open = BinaryHeap::new();
    cost[si] = 0.0;
    open.push(Open {
        f: h(si),
        g: 0.0,
        cell: si,
    });
    while let Some(Open { g: gc, cell, .. }) = open.pop() {
        if closed[cell] {
            continue;
        }
        closed[cell] = true;
        if cell == gi {
            break;
        }
        for (ni, step) in moves(grid, cell) {
            let ng = gc + step;
            if ng < cost[ni] {
                cost[ni] = ng;
                parent[ni] = cell;
                open.push(Open {
                    f: ng + h(ni),
                    g: ng,
                    cell: ni,
                });
            }
        }
    }
    if !closed[gi] {
        return Err(PathError::Unreachable);
    }
    let mut cells = vec![gi];
    while let Some(&last) = cells.last() {
        if last == si {
            break;
        }
        cells.push(parent[last]);
    }
    cells.reverse();
    let mut points = Vec::with_capacity(cells.len() + 2);
    points.push(start);
    // The cell centres between the start's cell and the goal's (none when
    // they share a cell).
    let inner = if cells.len() > 2 {
        &cells[1..cells.len() - 1]
    } else {
        &[][..]
    };
    points.extend(
        inner
            .iter()
            .map(|&i| grid.center(i % grid.cols, i / grid.cols)),
    );
    points.push(goal);
    Ok(GlobalPath { points })
}

impl GlobalPath {
    /// Total length, metres.
    pub fn length(&self) -> f32 {
        self.points.windows(2).map(|w| w[0].distance(w[1])).sum()
    }

    /// The point on the path nearest to `p`: segment index and fraction.
    fn nearest(&self, p: Point2) -> (usize, f32) {
        let mut best = (f32::INFINITY, 0usize, 0.0f32);
        for (i, w) in self.points.windows(2).enumerate() {
            let (a, b) = (w[0], w[1]);
            let (dx, dy) = (b.x - a.x, b.y - a.y);
            let len2 = dx * dx + dy * dy;
            let t = if len2 > 0.0 {
                (((p.x - a.x) * dx + (p.y - a.y) * dy) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let d = Point2::new(a.x + t * dx, a.y + t * dy).distance(p);
            if d < best.0 {
                best = (d, i, t);
            }
        }
        (best.1, best.2)
    }

    /// Points every `spacing` metres along the path, from the path point
    /// nearest to `p` for `length` metres (or to the goal).
    pub fn resample(&self, p: Point2, length: f32, spacing: f32, out: &mut Vec<Point2>) {
        out.clear();
        if self.points.len() < 2 {
            out.extend(self.points.first().copied());
            return;
        }
        let (mut i, t) = self.nearest(p);
        let (a, b) = (self.points[i], self.points[i + 1]);
        let mut from = Point2::new(a.x + t * (b.x - a.x), a.y + t * (b.y - a.y));
        out.push(from);
        let mut walked = 0.0;
        let mut to_next = spacing;
        while walked < length && i + 1 < self.points.len() {
            let to = self.points[i + 1];
            let seg = from.distance(to);
            if seg >= to_next {
                let k = to_next / seg;
                from = Point2::new(from.x + k * (to.x - from.x), from.y + k * (to.y - from.y));
                walked += to_next;
                to_next = spacing;
                out.push(from);
            } else {
                to_next -= seg;
                walked += seg;
                from = to;
                i += 1;
            }
        }
        if i + 1 >= self.points.len() && out.last() != self.points.last() {
            out.extend(self.points.last().copied());
        }
    }

    /// The point `lookahead` metres along the path beyond the path point
    /// nearest to `p` (the goal when the rest is shorter).
    pub fn carrot(&self, p: Point2, lookahead: f32) -> Point2 {
        let Some(&last) = self.points.last() else {
            return p;
        };
        let (mut i, t) = self.nearest(p);
        let mut left = lookahead;
        let mut from = {
            let (a, b) = (
                self.points[i],
                self.points.get(i + 1).copied().unwrap_or(last),
            );
            Point2::new(a.x + t * (b.x - a.x), a.y + t * (b.y - a.y))
        };
        while i + 1 < self.points.len() {
            let to = self.points[i + 1];
            let seg = from.distance(to);
            if seg >= left {
                let k = left / seg;
                return Point2::new(from.x + k * (to.x - from.x), from.y + k * (to.y - from.y));
            }
            left -= seg;
            from = to;
            i += 1;
        }
        last
    }
}

/// The global path of an episode and how to follow it.
#[derive(Debug, Clone)]
pub struct Route {
    pub path: GlobalPath,
    pub lookahead: f32,
    /// The inflation the path was found with, m.
    pub inflation: f32,
}

impl Route {
    /// A* on `map` inflated by `radius + margin`, or by `radius` alone when
    /// the margin closes every way.
    pub fn plan(
        map: &OccupancyGrid,
        start: Point2,
        goal: Point2,
        radius: f32,
        margin: f32,
        lookahead: f32,
    ) -> Result<Self, PathError> {
        let mut last = PathError::Unreachable;
        for inflation in [radius + margin, radius] {
            match astar(&map.inflated(inflation), start, goal) {
                Ok(path) => {
                    return Ok(Self {
                        path,
                        lookahead,
                        inflation,
                    });
                }
                Err(e) => last = e,
            }
        }
        Err(last)
    }

    pub fn carrot(&self, p: Point2) -> Point2 {
        self.path.carrot(p, self.lookahead)
    }

    /// The route of an episode for a robot of `radius`, with `cfg`'s margin
    /// and lookahead.
    pub fn for_episode(
        episode: &crate::EpisodeStart,
        radius: f32,
        cfg: &common::planner_config::PathConfig,
    ) -> Result<Self, PathError> {
        Self::plan(
            &episode.map,
            episode.start.position(),
            episode.goal,
            radius,
            cfg.margin,
            cfg.lookahead,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(rows: &[&str]) -> OccupancyGrid {
        // Rows given top (largest y) first, '#' occupied.
        let mut g = OccupancyGrid::new(rows[0].len() as f32, rows.len() as f32, 1.0);
        for (k, row) in rows.iter().enumerate() {
            let r = rows.len() - 1 - k;
            for (c, ch) in row.chars().enumerate() {
                let i = g.index(c, r);
                g.occupied[i] = ch == '#';
            }
        }
        g
    }

    fn cell(c: usize, r: usize) -> Point2 {
        Point2::new(c as f32 + 0.5, r as f32 + 0.5)
    }

    #[test]
    fn straight_and_diagonal_shortest_paths() {
        let g = grid(&[".....", ".....", "....."]);
        let p = astar(&g, cell(0, 1), cell(4, 1)).unwrap();
        assert!((p.length() - 4.0).abs() < 1e-5);
        let p = astar(&g, cell(0, 0), cell(2, 2)).unwrap();
        assert!((p.length() - 2.0 * std::f32::consts::SQRT_2).abs() < 1e-5);
    }

    #[test]
    fn goes_around_a_wall_by_the_shortest_side() {
        let g = grid(&[
            ".......", //
            "...#...", //
            "...#...", //
            "...#...", //
            ".......", //
            ".......", //
        ]);
        // Around an end of a 3-cell wall without cutting its corners: one
        // diagonal, two straight moves past the end, and the same mirrored.
        let p = astar(&g, cell(1, 3), cell(5, 3)).unwrap();
        let want = 4.0 + 2.0 * std::f32::consts::SQRT_2;
        assert!((p.length() - want).abs() < 1e-4, "{}", p.length());
        assert!((p.length() - dijkstra(&g, (1, 3), (5, 3))).abs() < 1e-4);
        for q in &p.points {
            let (c, r) = g.cell_of(*q).unwrap();
            assert!(g.is_free(c, r));
        }
    }

    #[test]
    fn reports_an_unreachable_goal_and_blocked_ends() {
        let g = grid(&["..#..", "..#..", "..#.."]);
        assert_eq!(
            astar(&g, cell(0, 0), cell(4, 0)),
            Err(PathError::Unreachable)
        );
        assert!(matches!(
            astar(&g, cell(2, 0), cell(4, 0)),
            Err(PathError::BlockedStart { .. })
        ));
        assert!(matches!(
            astar(&g, cell(0, 0), cell(9, 0)),
            Err(PathError::BlockedGoal { .. })
        ));
    }

    #[test]
    fn start_and_goal_in_one_cell_or_next_to_each_other() {
        let g = grid(&["....", "...."]);
        let p = astar(&g, Point2::new(0.4, 0.4), Point2::new(0.6, 0.6)).unwrap();
        assert_eq!(p.points, vec![Point2::new(0.4, 0.4), Point2::new(0.6, 0.6)]);
        let p = astar(&g, cell(0, 0), cell(1, 0)).unwrap();
        assert_eq!(p.points, vec![cell(0, 0), cell(1, 0)]);
        // The carrot of a two-point path and of a one-point path.
        assert_eq!(p.carrot(cell(0, 0), 0.5), Point2::new(1.0, 0.5));
        let one = GlobalPath {
            points: vec![cell(2, 1)],
        };
        assert_eq!(one.carrot(cell(0, 0), 1.0), cell(2, 1));
        let mut pts = vec![];
        one.resample(cell(0, 0), 1.0, 0.1, &mut pts);
        assert_eq!(pts, vec![cell(2, 1)]);
    }

    #[test]
    fn route_falls_back_to_the_bare_radius() {
        // A 0.5 m gap: open for a 0.2 m disc, closed with a 0.1 m margin.
        let mut g = OccupancyGrid::new(4.0, 3.0, 0.1);
        for row in 0..g.rows {
            let y = g.center(0, row).y;
            if !(1.25..=1.75).contains(&y) {
                for col in 19..21 {
                    let i = g.index(col, row);
                    g.occupied[i] = true;
                }
            }
        }
        let r = Route::plan(
            &g,
            Point2::new(0.5, 1.5),
            Point2::new(3.5, 1.5),
            0.2,
            0.1,
            1.0,
        )
        .unwrap();
        assert_eq!(r.inflation, 0.2);
        let wide = Route::plan(
            &g,
            Point2::new(0.5, 1.5),
            Point2::new(3.5, 1.5),
            0.1,
            0.05,
            1.0,
        )
        .unwrap();
        assert!((wide.inflation - 0.15).abs() < 1e-6);
        assert!(
            Route::plan(
                &g,
                Point2::new(0.5, 1.5),
                Point2::new(3.5, 1.5),
                0.35,
                0.1,
                1.0
            )
            .is_err()
        );
    }

    #[test]
    fn never_cuts_an_occupied_corner() {
        let g = grid(&["..", "#."]);
        // From (0,1) to (1,0): the diagonal would cut the occupied (0,0).
        let p = astar(&g, cell(0, 1), cell(1, 0)).unwrap();
        assert!((p.length() - 2.0).abs() < 1e-5, "{:?}", p.points);
    }

    #[test]
    fn matches_dijkstra_on_random_grids() {
        let mut state = 12345u64;
        let mut rand = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for _ in 0..200 {
            let mut g = OccupancyGrid::new(12.0, 9.0, 1.0);
            for o in g.occupied.iter_mut() {
                *o = rand() % 100 < 30;
            }
            let (a, b) = ((0, 0), (11, 8));
            let ia = g.index(a.0, a.1);
            let ib = g.index(b.0, b.1);
            g.occupied[ia] = false;
            g.occupied[ib] = false;
            let want = dijkstra(&g, a, b);
            match astar(&g, cell(a.0, a.1), cell(b.0, b.1)) {
                Ok(p) => assert!((p.length() - want).abs() < 1e-3, "{} vs {want}", p.length()),
                Err(PathError::Unreachable) => assert!(want.is_infinite()),
                Err(e) => panic!("{e}"),
            }
        }
    }

    #[test]
    fn carrot_walks_along_the_path() {
        let path = GlobalPath {
            points: vec![
                Point2::new(0.0, 0.0),
                Point2::new(4.0, 0.0),
                Point2::new(4.0, 4.0),
            ],
        };
        assert_eq!(
            path.carrot(Point2::new(1.0, 0.5), 2.0),
            Point2::new(3.0, 0.0)
        );
        assert_eq!(
            path.carrot(Point2::new(3.5, 0.0), 2.0),
            Point2::new(4.0, 1.5)
        );
        assert_eq!(
            path.carrot(Point2::new(4.0, 3.0), 5.0),
            Point2::new(4.0, 4.0)
        );
    }

    /// Plain Dijkstra with the same move rules, for reference.
    fn dijkstra(g: &OccupancyGrid, a: (usize, usize), b: (usize, usize)) -> f32 {
        let n = g.occupied.len();
        let mut d = vec![f32::INFINITY; n];
        let mut done = vec![false; n];
        d[g.index(a.0, a.1)] = 0.0;
        while let Some(u) = (0..n)
            .filter(|&i| !done[i] && d[i].is_finite())
            .min_by(|&i, &j| d[i].total_cmp(&d[j]))
        {
            done[u] = true;
            for (v, step) in moves(g, u) {
                let w = d[u] + step;
                if w < d[v] {
                    d[v] = w;
                }
            }
        }
        d[g.index(b.0, b.1)]
    }
}
