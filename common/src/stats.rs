//! The statistics the benchmark reports: a 95% Wilson interval for a rate,
//! and the exact McNemar test for two planners run on the same seeds.
//!
//! ```
//! use common::stats::{mcnemar_exact, wilson};
//!
//! let (lo, hi) = wilson(5, 100);
//! assert!(lo > 0.02 && hi < 0.12);
//! // 5 seeds where only one planner collided, 6 where only the other did:
//! // no evidence either way.
//! assert!(mcnemar_exact(5, 6) > 0.99);
//! ```

/// The `q`-quantile of `sorted` (ascending) by the nearest-rank method:
/// the ceil(q n)-th smallest value. None when it is empty.
pub fn nearest_rank<T: Copy>(sorted: &[T], q: f64) -> Option<T> {
    let n = sorted.len();
    (n > 0).then(|| sorted[((n as f64 * q).ceil() as usize).clamp(1, n) - 1])
}

/// The 97.5% quantile of the standard normal distribution.
pub const Z95: f64 = 1.959_963_984_540_054;

/// The 95% Wilson score interval for `k` successes in `n` trials (Wilson
/// 1927; Brown, Cai & DasGupta 2001 recommend it over the normal
/// approximation for small counts). `(0, 1)` for `n = 0`.
pub fn wilson(k: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let (k, n) = (k as f64, n as f64);
    let p = k / n;
    let z2 = Z95 * Z95;
    let denom = 1.0 + z2 / n;
    let centre = (p + z2 / (2.0 * n)) / denom;
    let half = Z95 * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt() / denom;
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// The two-sided exact McNemar test: the probability, under the
/// hypothesis that neither planner is better, of discordant seeds at
/// least as lopsided as `b` seeds where only the first had the event
/// against `c` where only the second had it. That is, twice the lower
/// binomial tail of min(b, c) in b + c fair coin flips, capped at 1.
pub fn mcnemar_exact(b: usize, c: usize) -> f64 {
    let n = b + c;
    if n == 0 {
        return 1.0;
    }
    let k = b.min(c);
    // log C(n, i) - n log 2, term by term, to stay finite for large n.
    let mut log_term = -(n as f64) * std::f64::consts::LN_2;
    let mut tail = 0.0;
    for i in 0..=k {
        tail += log_term.exp();
        log_term += ((n - i) as f64).ln() - ((i + 1) as f64).ln();
    }
    (2.0 * tail).min(1.0)
}

/// Holm's (1979) step-down adjustment of a family of p-values: the k-th
/// smallest of m is multiplied by m - k + 1, kept from falling below the
/// one before it, and capped at 1. Rejecting where the adjusted p is below
/// alpha keeps the chance of any false rejection in the family below
/// alpha. Returned in the order given.
pub fn holm(p: &[f64]) -> Vec<f64> {
    let m = p.len();
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by(|&a, &b| p[a].total_cmp(&p[b]));
    let mut out = vec![1.0; m];
    let mut running: f64 = 0.0;
    for (k, &i) in order.iter().enumerate() {
        running = running.max(((m - k) as f64 * p[i]).min(1.0));
        out[i] = running;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn holm_steps_down_and_keeps_the_order() {
        let adj = holm(&[0.04, 0.01, 0.03, 0.5]);
        // Sorted 0.01, 0.03, 0.04, 0.5: x4, x3, x2, x1, monotone.
        assert_eq!(adj, vec![0.09, 0.04, 0.09, 0.5]);
        assert_eq!(holm(&[]), Vec::<f64>::new());
        assert_eq!(holm(&[0.6, 0.7]), vec![1.0, 1.0]);
    }

    #[test]
    fn nearest_rank_picks_the_ceiling_rank() {
        let v: Vec<u32> = (1..=200).collect();
        assert_eq!(nearest_rank(&v, 0.5), Some(100));
        assert_eq!(nearest_rank(&v, 0.99), Some(198));
        assert_eq!(nearest_rank(&v, 0.0), Some(1));
        assert_eq!(nearest_rank(&v[..1], 0.99), Some(1));
        assert_eq!(nearest_rank::<u32>(&[], 0.5), None);
    }

    #[test]
    fn wilson_matches_published_values() {
        // Brown, Cai & DasGupta (2001) and any statistics package:
        // 0/10 -> [0, 0.2775], 5/10 -> [0.2366, 0.7634], 81/263 -> [0.2553, 0.3662].
        let close = |a: f64, b: f64| (a - b).abs() < 5e-4;
        let (lo, hi) = wilson(0, 10);
        assert!(close(lo, 0.0) && close(hi, 0.2775), "{lo} {hi}");
        let (lo, hi) = wilson(5, 10);
        assert!(close(lo, 0.2366) && close(hi, 0.7634), "{lo} {hi}");
        let (lo, hi) = wilson(81, 263);
        assert!(close(lo, 0.2553) && close(hi, 0.3662), "{lo} {hi}");
        assert_eq!(wilson(0, 0), (0.0, 1.0));
        let (lo, hi) = wilson(10, 10);
        assert!(close(hi, 1.0) && close(lo, 0.7225), "{lo} {hi}");
    }

    #[test]
    fn mcnemar_matches_the_binomial_tail() {
        // 1 against 9 discordant pairs: 2 (1 + 10) / 1024 = 0.021484375.
        assert!((mcnemar_exact(1, 9) - 0.021_484_375).abs() < 1e-12);
        assert_eq!(mcnemar_exact(9, 1), mcnemar_exact(1, 9));
        // Balanced or empty: no evidence.
        assert_eq!(mcnemar_exact(4, 4), 1.0);
        assert_eq!(mcnemar_exact(0, 0), 1.0);
        // 0 against 6: 2 / 64.
        assert!((mcnemar_exact(0, 6) - 2.0 / 64.0).abs() < 1e-12);
        // Large counts stay finite and sensible.
        let p = mcnemar_exact(400, 600);
        assert!(p > 0.0 && p < 1e-9, "{p}");
        assert!(mcnemar_exact(500, 510) > 0.7);
    }
}
