//! The reward. The paper does not give one; this is ours, with every weight
//! in [`RewardConfig`]:
//!
//! ```text
//! r = progress * (d_prev - d_now)                      progress toward the goal
//!   + time                                             every step (negative)
//!   + proximity * max(0, 1 - clearance / proximity_distance)   near obstacles
//!   + discomfort * max(0, 1 - gap / discomfort_distance)      near pedestrians
//!   + goal       if the goal was reached
//!   + collision  if the robot collided
//! ```
//!
//! `d` is the straight-line distance from the robot's centre to the goal;
//! `clearance` is the gap between the robot's disc and the nearest wall,
//! obstacle or pedestrian; `gap` the smallest surface gap to a pedestrian.
//! The discomfort term is a social-navigation reward after Chen et al.,
//! "Crowd-Robot Interaction" (ICRA 2019), which penalises entering a
//! discomfort distance around each person; ours is 0.45 m, the intimate
//! space of Hall's proxemics, and grows linearly towards contact.

use common::config::RewardConfig;
use common::msg::Outcome;

pub fn reward(
    cfg: &RewardConfig,
    d_prev: f32,
    d_now: f32,
    clearance: f32,
    pedestrian_gap: f32,
    outcome: Outcome,
) -> f32 {
    let mut r = cfg.progress * (d_prev - d_now) + cfg.time;
    r += cfg.proximity * ramp(clearance, cfg.proximity_distance);
    r += cfg.discomfort * ramp(pedestrian_gap, cfg.discomfort_distance);
    match outcome {
        Outcome::Goal => r + cfg.goal,
        Outcome::Collision => r + cfg.collision,
        Outcome::Running | Outcome::Timeout => r,
    }
}

/// 1 at contact, falling linearly to 0 at `distance` and beyond; 0 when
/// the term is switched off with a distance of 0.
fn ramp(gap: f32, distance: f32) -> f32 {
    if distance > 0.0 {
        (1.0 - gap.max(0.0) / distance).max(0.0)
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn terms() {
        let c = RewardConfig::default();
        let far = f32::INFINITY;
        let free = reward(&c, 5.0, 4.9, 2.0, far, Outcome::Running);
        assert!((free - (0.1 - 0.01)).abs() < 1e-6);
        let near = reward(&c, 5.0, 4.9, 0.25, far, Outcome::Running);
        assert!((near - (0.1 - 0.01 - 0.05)).abs() < 1e-6);
        assert!(reward(&c, 0.4, 0.2, 1.0, far, Outcome::Goal) > 10.0);
        assert!(reward(&c, 1.0, 1.0, 0.0, far, Outcome::Collision) < -10.0);
        assert!(reward(&c, 1.0, 1.1, 1.0, far, Outcome::Running) < 0.0);
    }

    #[test]
    fn discomfort_inside_the_intimate_space_only() {
        let c = RewardConfig::default();
        let base = reward(&c, 5.0, 4.9, 2.0, f32::INFINITY, Outcome::Running);
        // At 0.45 m and beyond nothing; halfway in, half the weight; at
        // contact the whole weight. The clearance is held at 2 m so that
        // only the pedestrian term moves.
        let at_edge = reward(&c, 5.0, 4.9, 2.0, 0.45, Outcome::Running);
        assert!((at_edge - base).abs() < 1e-6);
        let half = reward(&c, 5.0, 4.9, 2.0, 0.225, Outcome::Running);
        assert!((half - (base - 0.1)).abs() < 1e-6, "{half} {base}");
        let touching = reward(&c, 5.0, 4.9, 2.0, 0.0, Outcome::Running);
        assert!((touching - (base - 0.2)).abs() < 1e-6);
        let off = RewardConfig {
            discomfort_distance: 0.0,
            ..c
        };
        assert_eq!(reward(&off, 5.0, 4.9, 2.0, 0.0, Outcome::Running), base);
    }
}
