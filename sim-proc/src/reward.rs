//! The reward. The paper does not give one; this is ours, with every weight
//! in [`RewardConfig`]:
//!
//! ```text
//! r = progress * (d_prev - d_now)                      progress toward the goal
//!   + time                                             every step (negative)
//!   + proximity * max(0, 1 - clearance / proximity_distance)   near obstacles
//!   + goal       if the goal was reached
//!   + collision  if the robot collided
//! ```
//!
//! `d` is the straight-line distance from the robot's centre to the goal;
//! `clearance` is the gap between the robot's disc and the nearest wall,
//! obstacle or pedestrian.

use common::config::RewardConfig;
use common::msg::Outcome;

pub fn reward(
    cfg: &RewardConfig,
    d_prev: f32,
    d_now: f32,
    clearance: f32,
    outcome: Outcome,
) -> f32 {
    let mut r = cfg.progress * (d_prev - d_now) + cfg.time;
    if cfg.proximity_distance > 0.0 {
        r += cfg.proximity * (1.0 - clearance.max(0.0) / cfg.proximity_distance).max(0.0);
    }
    match outcome {
        Outcome::Goal => r + cfg.goal,
        Outcome::Collision => r + cfg.collision,
        Outcome::Running | Outcome::Timeout => r,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn terms() {
        let c = RewardConfig::default();
        let free = reward(&c, 5.0, 4.9, 2.0, Outcome::Running);
        assert!((free - (0.1 - 0.01)).abs() < 1e-6);
        let near = reward(&c, 5.0, 4.9, 0.25, Outcome::Running);
        assert!((near - (0.1 - 0.01 - 0.05)).abs() < 1e-6);
        assert!(reward(&c, 0.4, 0.2, 1.0, Outcome::Goal) > 10.0);
        assert!(reward(&c, 1.0, 1.0, 0.0, Outcome::Collision) < -10.0);
        assert!(reward(&c, 1.0, 1.1, 1.0, Outcome::Running) < 0.0);
    }
}
