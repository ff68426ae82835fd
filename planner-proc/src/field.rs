//! A distance field over the scan's points, built once per planning cycle:
//! the exact Euclidean distance transform of Felzenszwalb & Huttenlocher
//! (2012) on a grid centred on the robot, so a rollout pose's clearance is
//! one lookup instead of a pass over every scan point.
//!
//! [`PointIndex`] answers the exact question a penalty needs, "the nearest
//! point within r": points bucketed in a uniform grid of cell r, so a query
//! reads the 3 x 3 cells around it (TEB's obstacle residuals, evaluated
//! many times per cycle by finite differences, need exact distances with
//! a gradient, which a grid lookup does not have).

use common::kinematics::Point2;

/// Squared distances in cells stand in for "no point" with this.
const FAR: f32 = 1e12;

#[derive(Debug, Clone)]
pub struct DistanceField {
    resolution: f32,
    half_extent: f32,
    n: usize,
    /// Distance in metres from each cell centre to the nearest seeded cell
    /// centre; row-major, x fastest.
    dist: Vec<f32>,
    scratch_f: Vec<f32>,
    scratch_d: Vec<f32>,
    scratch_v: Vec<usize>,
    scratch_z: Vec<f32>,
}

impl DistanceField {
    /// A field over `[-half_extent, half_extent]^2` (robot frame).
    pub fn new(half_extent: f32, resolution: f32) -> Self {
        let n = ((2.0 * half_extent / resolution).ceil() as usize).max(1);
        Self {
            resolution,
            half_extent,
            n,
            dist: vec![f32::INFINITY; n * n],
            scratch_f: vec![0.0; n],
            scratch_d: vec![0.0; n],
            scratch_v: vec![0; n],
            scratch_z: vec![0.0; n + 1],
        }
    }

    fn cell(&self, p: Point2) -> Option<(usize, usize)> {
        let cx = (p.x + self.half_extent) / self.resolution;
        let cy = (p.y + self.half_extent) / self.resolution;
        (cx >= 0.0 && cy >= 0.0 && (cx as usize) < self.n && (cy as usize) < self.n)
            .then_some((cx as usize, cy as usize))
    }

    /// Rebuilds the field from `points` (robot frame); points off the grid
    /// are ignored. With no point on the grid every distance is infinite.
    pub fn build(&mut self, points: impl Iterator<Item = Point2>) {
        let n = self.n;
        let mut d2 = std::mem::take(&mut self.dist);
        d2.iter_mut().for_each(|d| *d = FAR);
        let mut any = false;
        for p in points {
            if let Some((x, y)) = self.cell(p) {
                d2[y * n + x] = 0.0;
                any = true;
            }
        }
        if !any {
            d2.iter_mut().for_each(|d| *d = f32::INFINITY);
            self.dist = d2;
            return;
        }
        // Columns first: on a binary image the transform's first pass is
        // the squared distance to the nearest seed of the column, found
        // exactly by one sweep down and one up, a whole row at a time
        // (cache-friendly, no parabolas). Only seeds hold 0 throughout.
        let seed = &mut self.scratch_v;
        seed.iter_mut().for_each(|s| *s = usize::MAX);
        for y in 0..n {
            for (cell, s) in d2[y * n..(y + 1) * n].iter_mut().zip(seed.iter_mut()) {
                if *cell == 0.0 {
                    *s = y;
                } else if *s != usize::MAX {
                    let d = (y - *s) as f32;
                    *cell = d * d;
                }
            }
        }
        seed.iter_mut().for_each(|s| *s = usize::MAX);
        for y in (0..n).rev() {
            for (cell, s) in d2[y * n..(y + 1) * n].iter_mut().zip(seed.iter_mut()) {
                if *cell == 0.0 {
                    *s = y;
                } else if *s != usize::MAX {
                    let d = (*s - y) as f32;
                    *cell = cell.min(d * d);
                }
            }
        }
        // Then rows, by the lower envelope of parabolas.
        for y in 0..n {
            self.scratch_f.copy_from_slice(&d2[y * n..(y + 1) * n]);
            edt_1d(
                &self.scratch_f,
                &mut self.scratch_d,
                &mut self.scratch_v,
                &mut self.scratch_z,
            );
            d2[y * n..(y + 1) * n].copy_from_slice(&self.scratch_d);
        }
        let res = self.resolution;
        d2.iter_mut().for_each(|d| *d = d.sqrt() * res);
        self.dist = d2;
    }

    /// Distance from `p` to the nearest scan point, to within one cell
    /// diagonal (both the point and `p` snap to cell centres); infinite off
    /// the grid.
    pub fn distance(&self, p: Point2) -> f32 {
        self.cell(p)
            .map_or(f32::INFINITY, |(x, y)| self.dist[y * self.n + x])
    }
}

/// Points bucketed by a grid of cell `reach`: exact nearest distances
/// within `reach`.
#[derive(Debug, Clone, Default)]
pub struct PointIndex {
    reach: f64,
    /// Cell of each bucket, sorted, and the start of its points in `points`.
    cells: Vec<((i32, i32), usize)>,
    points: Vec<(f64, f64)>,
    /// Where the buckets' bounding box is small (as it is for a scan
    /// around the robot): its lowest cell, width, height, and for every
    /// cell of it the range of its points, so a query reads nine entries
    /// instead of searching nine times.
    dense: Option<Dense>,
}

#[derive(Debug, Clone)]
struct Dense {
    origin: (i32, i32),
    width: i32,
    height: i32,
    /// Start of each cell's points, row-major, and one past the last.
    starts: Vec<u32>,
}

/// Largest bounding box, in cells, kept as a dense table (beside the
/// minimum of 16 cells a point).
const DENSE_CELLS: usize = 1 << 14;

impl PointIndex {
    /// An index of `points` for queries up to `reach` (> 0) away.
    pub fn new(points: impl Iterator<Item = Point2>, reach: f64) -> Self {
        let reach = reach.max(1e-3);
        let key = |x: f64, y: f64| ((x / reach).floor() as i32, (y / reach).floor() as i32);
        let mut keyed: Vec<((i32, i32), (f64, f64))> = points
            .filter(|p| p.x.is_finite() && p.y.is_finite())
            .map(|p| {
                let (x, y) = (p.x as f64, p.y as f64);
                (key(x, y), (x, y))
            })
            .collect();
        // Row-major (y, then x), as the dense table is laid out.
        keyed.sort_by_key(|k| (k.0.1, k.0.0));
        let mut cells: Vec<((i32, i32), usize)> = Vec::new();
        for (i, (c, _)) in keyed.iter().enumerate() {
            if cells.last().is_none_or(|l| l.0 != *c) {
                cells.push((*c, i));
            }
        }
        let dense = Self::dense(&cells, keyed.len());
        Self {
            reach,
            cells,
            points: keyed.into_iter().map(|k| k.1).collect(),
            dense,
        }
    }

    fn dense(cells: &[((i32, i32), usize)], points: usize) -> Option<Dense> {
        let (x0, x1) = cells.iter().fold((i32::MAX, i32::MIN), |(lo, hi), c| {
            (lo.min(c.0.0), hi.max(c.0.0))
        });
        let (y0, y1) = (cells.first()?.0.1, cells.last()?.0.1);
        let (width, height) = (x1 as i64 - x0 as i64 + 1, y1 as i64 - y0 as i64 + 1);
        let size = width * height;
        if size > DENSE_CELLS.max(16 * points) as i64 || points >= u32::MAX as usize {
            return None;
        }
        let (width, height) = (width as i32, height as i32);
        let mut starts = vec![0u32; size as usize + 1];
        // Each cell starts where the next non-empty cell at or after it
        // does; fill from the back.
        let mut next = points as u32;
        let mut c = cells.len();
        for k in (0..size as usize).rev() {
            let (x, y) = (x0 + (k as i32 % width), y0 + (k as i32 / width));
            if c > 0 && cells[c - 1].0 == (x, y) {
                c -= 1;
                next = cells[c].1 as u32;
            }
            starts[k] = next;
        }
        starts[size as usize] = points as u32;
        Some(Dense {
            origin: (x0, y0),
            width,
            height,
            starts,
        })
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The points of cell `c`.
    fn bucket(&self, c: (i32, i32)) -> &[(f64, f64)] {
        if let Some(d) = &self.dense {
            let x = c.0 as i64 - d.origin.0 as i64;
            let y = c.1 as i64 - d.origin.1 as i64;
            if x < 0 || y < 0 || x >= d.width as i64 || y >= d.height as i64 {
                return &[];
            }
            let k = (y * d.width as i64 + x) as usize;
            return &self.points[d.starts[k] as usize..d.starts[k + 1] as usize];
        }
        let Ok(k) = self
            .cells
            .binary_search_by_key(&(c.1, c.0), |e| (e.0.1, e.0.0))
        else {
            return &[];
        };
        let end = self.cells.get(k + 1).map_or(self.points.len(), |e| e.1);
        &self.points[self.cells[k].1..end]
    }

    /// Distance from (x, y) to the nearest point if it is within the
    /// index's reach, else infinite.
    pub fn nearest_within(&self, x: f64, y: f64) -> f64 {
        if !(x.is_finite() && y.is_finite()) {
            return f64::INFINITY;
        }
        let (cx, cy) = (
            (x / self.reach).floor() as i32,
            (y / self.reach).floor() as i32,
        );
        // Squared distances inside, one root at the end (hypot is slow).
        let mut best = f64::INFINITY;
        for dy in -1..=1 {
            for dx in -1..=1 {
                for &(px, py) in self.bucket((cx.saturating_add(dx), cy.saturating_add(dy))) {
                    let (ex, ey) = (x - px, y - py);
                    best = best.min(ex * ex + ey * ey);
                }
            }
        }
        let best = best.sqrt();
        if best <= self.reach {
            best
        } else {
            f64::INFINITY
        }
    }
}

/// The 1D squared distance transform of `f` into `d` (lower envelope of
/// parabolas rooted at each cell).
fn edt_1d(f: &[f32], d: &mut [f32], v: &mut [usize], z: &mut [f32]) {
    let n = f.len();
    let mut k = 0usize;
    v[0] = 0;
    z[0] = f32::NEG_INFINITY;
    z[1] = f32::INFINITY;
    for q in 1..n {
        let fq = f[q] + (q * q) as f32;
        let meet = |p: usize| (fq - (f[p] + (p * p) as f32)) / (2.0 * (q - p) as f32);
        // z[0] is -inf, so this stops at k = 0 at the latest.
        let mut s = meet(v[k]);
        while s <= z[k] {
            k -= 1;
            s = meet(v[k]);
        }
        k += 1;
        v[k] = q;
        z[k] = s;
        z[k + 1] = f32::INFINITY;
    }
    k = 0;
    for (q, out) in d.iter_mut().enumerate().take(n) {
        while z[k + 1] < q as f32 {
            k += 1;
        }
        let p = v[k];
        let dq = q as f32 - p as f32;
        *out = dq * dq + f[p];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_brute_force_within_a_cell() {
        let mut state = 99u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state % 10_000) as f32 / 10_000.0
        };
        let mut field = DistanceField::new(3.0, 0.05);
        for _ in 0..5 {
            let pts: Vec<Point2> = (0..60)
                .map(|_| Point2::new(6.0 * next() - 3.0, 6.0 * next() - 3.0))
                .collect();
            field.build(pts.iter().copied());
            for _ in 0..300 {
                let q = Point2::new(5.8 * next() - 2.9, 5.8 * next() - 2.9);
                let want = pts
                    .iter()
                    .map(|p| p.distance(q))
                    .fold(f32::INFINITY, f32::min);
                let got = field.distance(q);
                // Both the seed and the query snap to cell centres.
                assert!(
                    (got - want).abs() <= 0.05 * std::f32::consts::SQRT_2 + 1e-4,
                    "{got} vs {want}"
                );
            }
        }
    }

    #[test]
    fn the_index_is_exact_within_its_reach() {
        let mut state = 7u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state % 10_000) as f64 / 10_000.0
        };
        // Compact (the dense table) and, with two points far out, spread
        // over a box too large for it (the sorted search).
        for spread in [false, true] {
            let mut pts: Vec<Point2> = (0..200)
                .map(|_| Point2::new((8.0 * next() - 4.0) as f32, (8.0 * next() - 4.0) as f32))
                .collect();
            if spread {
                pts.extend([Point2::new(-3000.0, 2000.0), Point2::new(5000.0, -4000.0)]);
            }
            let index = PointIndex::new(pts.iter().copied(), 0.4);
            assert_eq!(index.len(), pts.len());
            assert_eq!(index.dense.is_none(), spread);
            let (mut near, mut far) = (0, 0);
            for q in 0..2002 {
                let (x, y) = match q {
                    2000 => (-3000.1, 2000.2),
                    2001 => (5000.3, -4000.0),
                    _ => (9.0 * next() - 4.5, 9.0 * next() - 4.5),
                };
                let want = pts
                    .iter()
                    .map(|p| (x - p.x as f64).hypot(y - p.y as f64))
                    .fold(f64::INFINITY, f64::min);
                let got = index.nearest_within(x, y);
                if want <= 0.4 {
                    assert!((got - want).abs() < 1e-6, "{got} vs {want}");
                    near += 1;
                } else {
                    assert!(got.is_infinite(), "{got} vs {want}");
                    far += 1;
                }
            }
            assert!(near > 100 && far > 100, "{near} {far}");
            assert!(index.nearest_within(f64::NAN, 0.0).is_infinite());
            assert!(index.nearest_within(1e30, -1e30).is_infinite());
        }
        let empty = PointIndex::new(std::iter::empty(), 0.4);
        assert!(empty.is_empty() && empty.nearest_within(0.0, 0.0).is_infinite());
    }

    #[test]
    fn empty_and_off_grid() {
        let mut field = DistanceField::new(1.0, 0.1);
        field.build(std::iter::empty());
        assert!(field.distance(Point2::new(0.0, 0.0)).is_infinite());
        field.build([Point2::new(0.55, 0.05)].into_iter());
        assert!((field.distance(Point2::new(0.05, 0.05)) - 0.5).abs() < 1e-5);
        assert!(field.distance(Point2::new(5.0, 0.0)).is_infinite());
    }
}
