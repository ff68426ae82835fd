//! A symmetric banded matrix and its Cholesky solve, for the TEB's normal
//! equations.
//!
//! Every TEB factor touches poses at most two apart, so with each pose's
//! coordinates next to its time interval the Gauss-Newton matrix `J^T J` is
//! banded with a half-bandwidth of about ten. A dense Cholesky costs
//! `m^3 / 3` for `m` unknowns (about 4 per pose); the banded one costs
//! `m b^2`, some twenty times less for a band of 30 poses (Golub and Van
//! Loan, *Matrix Computations*, 4th ed., Algorithm 4.3.5).

/// A symmetric `m x m` matrix with `A[i][j] = 0` wherever `|i - j| > b`,
/// stored by the rows of its lower band: row `i` holds columns `i - b ..= i`
/// contiguously (entries left of column 0 unused).
#[derive(Debug, Clone, Default)]
pub struct SymBanded {
    m: usize,
    b: usize,
    a: Vec<f64>,
}

impl SymBanded {
    /// The zero matrix, `m x m` with half-bandwidth `b`.
    pub fn zeros(m: usize, b: usize) -> Self {
        Self {
            m,
            b,
            a: vec![0.0; m * (b + 1)],
        }
    }

    fn at(&self, i: usize, j: usize) -> usize {
        assert!(
            j <= i && i - j <= self.b && i < self.m,
            "({i}, {j}) outside the band of {}",
            self.b
        );
        i * (self.b + 1) + (j + self.b - i)
    }

    /// Adds `v` to `A[i][j]` (and so to `A[j][i]`); `|i - j|` must be
    /// within the band.
    pub fn add(&mut self, i: usize, j: usize, v: f64) {
        let (i, j) = if j <= i { (i, j) } else { (j, i) };
        let k = self.at(i, j);
        self.a[k] += v;
    }

    pub fn diagonal(&self, i: usize) -> f64 {
        self.a[self.at(i, i)]
    }

    /// Solves `(A + D) x = rhs` with `D` the diagonal `damping(i, A[i][i])`,
    /// by a banded Cholesky factorisation in `work` (reused between calls).
    /// `None` where `A + D` is not positive definite.
    pub fn solve_damped(
        &self,
        damping: impl Fn(f64) -> f64,
        rhs: &[f64],
        work: &mut Vec<f64>,
    ) -> Option<Vec<f64>> {
        let (m, b) = (self.m, self.b);
        assert_eq!(rhs.len(), m, "right-hand side of the wrong length");
        work.clear();
        work.extend_from_slice(&self.a);
        let w = b + 1;
        for i in 0..m {
            let d = self.at(i, i);
            work[d] += damping(self.a[d]);
        }
        // L row by row: L[i][j] = (A[i][j] - sum_k L[i][k] L[j][k]) / L[j][j]
        // over k from the band's start to j - 1.
        for i in 0..m {
            let lo = i.saturating_sub(b);
            for j in lo..=i {
                let k0 = lo.max(j.saturating_sub(b));
                let mut s = work[i * w + (j + b - i)];
                for k in k0..j {
                    s -= work[i * w + (k + b - i)] * work[j * w + (k + b - j)];
                }
                if j == i {
                    if !(s > 0.0 && s.is_finite()) {
                        return None;
                    }
                    work[i * w + b] = s.sqrt();
                } else {
                    work[i * w + (j + b - i)] = s / work[j * w + b];
                }
            }
        }
        // L y = rhs, then L^T x = y.
        let mut x = rhs.to_vec();
        for i in 0..m {
            let lo = i.saturating_sub(b);
            let mut s = x[i];
            for k in lo..i {
                s -= work[i * w + (k + b - i)] * x[k];
            }
            x[i] = s / work[i * w + b];
        }
        for i in (0..m).rev() {
            let mut s = x[i];
            for k in i + 1..m.min(i + b + 1) {
                s -= work[k * w + (i + b - k)] * x[k];
            }
            x[i] = s / work[i * w + b];
        }
        x.iter().all(|v| v.is_finite()).then_some(x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};

    /// A random banded `J^T J + I`, as the TEB builds it.
    fn random(m: usize, b: usize, seed: u64) -> (SymBanded, DMatrix<f64>) {
        let mut s = seed;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        };
        let mut dense = DMatrix::<f64>::zeros(m, m);
        let mut band = SymBanded::zeros(m, b);
        for _ in 0..3 * m {
            // One factor: a row of J over at most b + 1 consecutive columns.
            let start = ((next() + 1.0) * 0.5 * m as f64) as usize % m;
            let cols: Vec<usize> = (start..(start + b + 1).min(m)).collect();
            let row: Vec<f64> = cols.iter().map(|_| next()).collect();
            for (a, &ca) in cols.iter().enumerate() {
                for (c, &cb) in cols.iter().enumerate() {
                    dense[(ca, cb)] += row[a] * row[c];
                    if cb <= ca {
                        band.add(ca, cb, row[a] * row[c]);
                    }
                }
            }
        }
        for i in 0..m {
            dense[(i, i)] += 1.0;
            band.add(i, i, 1.0);
        }
        (band, dense)
    }

    #[test]
    fn solves_as_the_dense_cholesky_does() {
        for (m, b, seed) in [
            (1usize, 0usize, 1u64),
            (5, 2, 2),
            (40, 10, 3),
            (117, 11, 4),
            (8, 20, 5),
        ] {
            let b = b.min(m.saturating_sub(1));
            let (band, dense) = random(m, b, seed);
            let rhs: Vec<f64> = (0..m).map(|i| (i as f64 * 0.7).sin()).collect();
            let mut work = Vec::new();
            let x = band
                .solve_damped(|d| 1e-3 * d, &rhs, &mut work)
                .expect("positive definite");
            let mut damped = dense.clone();
            for i in 0..m {
                damped[(i, i)] += 1e-3 * dense[(i, i)];
            }
            let want = damped
                .cholesky()
                .expect("positive definite")
                .solve(&DVector::from_vec(rhs.clone()));
            for i in 0..m {
                assert!(
                    (x[i] - want[i]).abs() < 1e-9 * (1.0 + want[i].abs()),
                    "m {m} b {b}: x[{i}] = {} against {}",
                    x[i],
                    want[i]
                );
            }
            assert!((band.diagonal(0) - dense[(0, 0)]).abs() < 1e-12);
        }
    }

    #[test]
    fn refuses_a_matrix_that_is_not_positive_definite() {
        let mut a = SymBanded::zeros(3, 1);
        a.add(0, 0, 1.0);
        a.add(1, 0, 2.0);
        a.add(1, 1, 1.0);
        a.add(2, 2, 1.0);
        let mut work = Vec::new();
        assert!(
            a.solve_damped(|_| 0.0, &[1.0, 1.0, 1.0], &mut work)
                .is_none()
        );
        // Damped enough, it is.
        assert!(
            a.solve_damped(|_| 4.0, &[1.0, 1.0, 1.0], &mut work)
                .is_some()
        );
        let nan = SymBanded::zeros(2, 1);
        assert!(
            nan.solve_damped(|_| f64::NAN, &[1.0, 1.0], &mut work)
                .is_none()
        );
    }
}
