//! The reward. The paper does not give one; this is ours, with every weight
//! in [`RewardConfig`]:
//!
//! ```text
//! r = progress * (d_prev - d_now)                      progress toward the goal
//!   + time                                             every step (negative)
//!   + proximity * max(0, 1 - clearance / proximity_distance)   near obstacles
//!   + discomfort * max(0, 1 - gap / discomfort_distance)      near pedestrians
//!   + ttc * max(0, 1 - tau / ttc_horizon_s)             on a collision course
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
//!
//! `tau` is the smallest time to collision with a pedestrian, robot and
//! pedestrians moving on at their current velocities: the quantity that
//! Karamouzas, Skinner & Guy (PRL 2014) found pedestrians' interactions to
//! depend on, with a horizon of about 3 s. Unlike the distance terms it
//! speaks seconds before contact, and it charges a robot that stands in a
//! walker's path (the walker's velocity alone closes the gap). Off (0) by
//! default; a training file's `[reward]` switches it on.

use common::config::RewardConfig;
use common::graph::Outcome;

/// What a step's reward is computed from.
#[derive(Debug, Clone, Copy)]
pub struct StepFacts {
    /// Distance to the goal before and after the step, m.
    pub d_prev: f32,
    pub d_now: f32,
    /// The smallest gap to anything during the step, m.
    pub clearance: f32,
    /// The smallest surface gap to a pedestrian during the step, m.
    pub pedestrian_gap: f32,
    /// The smallest time to collision with a pedestrian at the step's
    /// end, s (infinite: none on a collision course).
    pub ttc: f32,
    pub outcome: Outcome,
}

pub fn reward(cfg: &RewardConfig, f: &StepFacts) -> f32 {
    let mut r = cfg.progress * (f.d_prev - f.d_now) + cfg.time;
    r += cfg.proximity * ramp(f.clearance, cfg.proximity_distance);
    r += cfg.discomfort * ramp(f.pedestrian_gap, cfg.discomfort_distance);
    r += cfg.ttc * ramp(f.ttc, cfg.ttc_horizon_s);
    let outcome = f.outcome;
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

    /// The reward of a step with these facts and no collision course.
    fn reward(
        c: &RewardConfig,
        d_prev: f32,
        d_now: f32,
        clearance: f32,
        pedestrian_gap: f32,
        outcome: Outcome,
    ) -> f32 {
        super::reward(
            c,
            &StepFacts {
                d_prev,
                d_now,
                clearance,
                pedestrian_gap,
                ttc: f32::INFINITY,
                outcome,
            },
        )
    }

    #[test]
    fn the_ttc_term_ramps_up_inside_its_horizon() {
        let c = RewardConfig {
            ttc: -0.3,
            ..RewardConfig::default()
        };
        let at = |ttc| {
            super::reward(
                &c,
                &StepFacts {
                    d_prev: 5.0,
                    d_now: 5.0,
                    clearance: 2.0,
                    pedestrian_gap: 2.0,
                    ttc,
                    outcome: Outcome::Running,
                },
            )
        };
        let base = at(f32::INFINITY);
        assert!((base - c.time).abs() < 1e-6);
        assert_eq!(at(3.0), base);
        assert!((at(1.5) - (base - 0.15)).abs() < 1e-6);
        assert!((at(0.0) - (base - 0.3)).abs() < 1e-6);
        // Off by default.
        let off = RewardConfig::default();
        assert_eq!(off.ttc, 0.0);
    }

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
