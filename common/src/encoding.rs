//! The observation as a learned policy sees it: one function, used by
//! training and inference alike.
//!
//! `[s_0 .. s_{k-1}, d, sin b, cos b, v / v_max, w / w_max]`: the scan
//! min-pooled into `k` equal angular sectors and divided by the range
//! maximum (so 1 is "nothing there"); the carrot's distance over
//! `distance_scale`, clipped to 1, and its bearing `b` in the robot frame as
//! sine and cosine; the current velocity over its limits.

use serde::{Deserialize, Serialize};

use crate::kinematics::{Point2, Pose2, Twist, VelocityLimits};
use crate::msg::Scan;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EncodingConfig {
    /// Angular sectors the scan is min-pooled into. Default 36.
    pub sectors: usize,
    /// Carrot distances are divided by this and clipped to 1, m. Default 5.
    pub distance_scale: f32,
}

impl Default for EncodingConfig {
    fn default() -> Self {
        Self {
            sectors: 36,
            distance_scale: 5.0,
        }
    }
}

impl EncodingConfig {
    /// Length of an encoded observation.
    pub fn dims(&self) -> usize {
        self.sectors + 5
    }
}

/// Writes the encoding of (`scan`, `pose`, `velocity`, `carrot`) into
/// `out` (of length [`EncodingConfig::dims`]). `pose` may be a predicted
/// pose with the scan's points already moved into it: the encoding only
/// reads the scan as given.
pub fn encode(
    cfg: &EncodingConfig,
    limits: &VelocityLimits,
    scan: &Scan,
    pose: Pose2,
    velocity: Twist,
    carrot: Point2,
    out: &mut [f32],
) {
    assert_eq!(out.len(), cfg.dims(), "encoding length");
    let k = cfg.sectors.max(1);
    let ranges = scan.ranges();
    let range_max = if scan.range_max > 0.0 {
        scan.range_max
    } else {
        1.0
    };
    out[..k].iter_mut().for_each(|s| *s = 1.0);
    let n = ranges.len();
    for (i, &r) in ranges.iter().enumerate() {
        // Beams are spread evenly over the field of view; sector by index.
        let s = (i * k / n.max(1)).min(k - 1);
        let v = if r.is_finite() {
            (r / range_max).clamp(0.0, 1.0)
        } else {
            1.0
        };
        out[s] = out[s].min(v);
    }
    let local = pose.to_local(carrot);
    let d = local.x.hypot(local.y);
    let b = local.y.atan2(local.x);
    out[k] = (d / cfg.distance_scale).min(1.0);
    out[k + 1] = b.sin();
    out[k + 2] = b.cos();
    out[k + 3] = velocity.v / limits.v_max;
    out[k + 4] = velocity.w / limits.w_max;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> VelocityLimits {
        VelocityLimits {
            v_max: 1.2,
            w_max: 1.57,
            acc_v: 2.5,
            acc_w: 3.2,
        }
    }

    #[test]
    fn pools_sectors_and_places_the_carrot() {
        let cfg = EncodingConfig {
            sectors: 4,
            distance_scale: 5.0,
        };
        let mut scan = Scan::empty();
        scan.len = 8;
        scan.range_max = 10.0;
        scan.ranges[..8].copy_from_slice(&[10.0, 5.0, 10.0, 10.0, 2.0, 8.0, 10.0, f32::NAN]);
        let mut out = vec![0.0; cfg.dims()];
        let pose = Pose2::new(1.0, 1.0, std::f32::consts::FRAC_PI_2);
        encode(
            &cfg,
            &limits(),
            &scan,
            pose,
            Twist::new(0.6, -1.57),
            Point2::new(1.0, 3.0),
            &mut out,
        );
        assert_eq!(&out[..4], &[0.5, 1.0, 0.2, 1.0]);
        // The carrot 2 m straight ahead.
        assert!((out[4] - 0.4).abs() < 1e-6);
        assert!(out[5].abs() < 1e-6 && (out[6] - 1.0).abs() < 1e-6);
        assert_eq!((out[7], out[8]), (0.5, -1.0));
    }
}
