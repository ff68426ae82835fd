//! The differential-drive robot: a disc driven by (v, w) commands through
//! the acceleration and velocity limits, moved along exact arcs.

use common::config::RobotConfig;
use common::kinematics::{Pose2, Twist, VelocityLimits, integrate_arc};

#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum CommandError {
    #[error("command (v = {v}, w = {w}) is not finite; the robot's state is unchanged")]
    NotFinite { v: f32, w: f32 },
}

#[derive(Debug, Clone)]
pub struct Robot {
    pub pose: Pose2,
    pub twist: Twist,
    pub radius: f32,
    pub limits: VelocityLimits,
    /// Commands so far that had to be clamped into the limits.
    pub clamped: u32,
}

impl Robot {
    pub fn new(cfg: &RobotConfig, pose: Pose2) -> Self {
        Self {
            pose,
            twist: Twist::default(),
            radius: cfg.radius,
            limits: cfg.limits(),
            clamped: 0,
        }
    }

    /// Applies `cmd` for `dt` seconds: clamped into the dynamic window
    /// (counted when it had to be), then integrated exactly. A NaN or
    /// infinite command is rejected and leaves the state as it was.
    /// Returns the velocity actually applied.
    pub fn apply(&mut self, cmd: Twist, dt: f32) -> Result<Twist, CommandError> {
        if !cmd.is_finite() {
            return Err(CommandError::NotFinite { v: cmd.v, w: cmd.w });
        }
        let applied = self.limits.window(self.twist, dt).clamp(cmd);
        if applied != cmd {
            self.clamped += 1;
        }
        self.pose = integrate_arc(self.pose, applied, dt);
        self.twist = applied;
        Ok(applied)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn robot() -> Robot {
        Robot::new(&RobotConfig::default(), Pose2::new(1.0, 1.0, 0.0))
    }

    #[test]
    fn nan_and_infinite_commands_are_rejected() {
        let mut r = robot();
        for cmd in [
            Twist::new(f32::NAN, 0.0),
            Twist::new(0.5, f32::INFINITY),
            Twist::new(f32::NEG_INFINITY, f32::NAN),
        ] {
            assert!(matches!(
                r.apply(cmd, 0.1),
                Err(CommandError::NotFinite { .. })
            ));
        }
        assert_eq!(r.pose, Pose2::new(1.0, 1.0, 0.0));
        assert_eq!(r.twist, Twist::default());
        assert_eq!(r.clamped, 0);
    }

    #[test]
    fn commands_beyond_limits_are_clamped_and_counted() {
        let mut r = robot();
        // From rest, 2.5 m/s^2 allows 0.25 m/s after 0.1 s.
        let a = r.apply(Twist::new(1.0, 0.0), 0.1).unwrap();
        assert!((a.v - 0.25).abs() < 1e-6);
        assert_eq!(r.clamped, 1);
        // Within the window: not clamped.
        r.apply(Twist::new(0.4, 0.2), 0.1).unwrap();
        assert_eq!(r.clamped, 1);
        // Backwards is never allowed.
        let a = r.apply(Twist::new(-1.0, 0.0), 0.1).unwrap();
        assert!(a.v >= 0.0);
        assert_eq!(r.clamped, 2);
        for _ in 0..50 {
            r.apply(Twist::new(5.0, 5.0), 0.1).unwrap();
        }
        assert_eq!(r.twist, Twist::new(1.2, 1.57));
    }
}
