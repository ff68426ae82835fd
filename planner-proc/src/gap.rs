//! A reactive gap follower: among the beam directions that are clear for
//! the robot's width up to a lookahead, head for the one closest to the
//! goal; slow down as the way ahead narrows; turn in place when boxed in.

use common::config::RobotConfig;
use common::graph::Observation;
use common::kinematics::{Twist, wrap_angle};

use crate::{EpisodeStart, PlanError, Planner};

#[derive(Debug, Clone)]
pub struct GapFollower {
    pub v_max: f32,
    pub w_max: f32,
    /// Half the corridor width a heading must have clear, m.
    pub half_width: f32,
    /// How far ahead a heading must be clear, m.
    pub lookahead: f32,
    /// Turn-rate gain on the heading error, 1/s.
    pub k_turn: f32,
}

impl GapFollower {
    pub fn new(robot: &RobotConfig) -> Self {
        Self {
            v_max: robot.v_max,
            w_max: robot.w_max,
            half_width: robot.radius + 0.15,
            lookahead: 1.5,
            k_turn: 2.0,
        }
    }

    /// Whether a straight corridor of `half_width` along `angle` (robot
    /// frame) is free of scan points up to `depth`.
    fn clear(&self, obs: &Observation, angle: f32, depth: f32) -> bool {
        let (s, c) = angle.sin_cos();
        obs.scan.points().all(|p| {
            let along = p.x * c + p.y * s;
            let across = (-p.x * s + p.y * c).abs();
            along < 0.0 || along > depth || across > self.half_width
        })
    }
}

impl Planner for GapFollower {
    fn name(&self) -> &str {
        "gap"
    }

    /// The gap follower steers for the goal itself and needs no map.
    fn reset(&mut self, _episode: &EpisodeStart) -> Result<(), PlanError> {
        Ok(())
    }

    fn plan(&mut self, obs: &Observation) -> Twist {
        let goal = obs.pose.to_local(obs.goal);
        let goal_dist = goal.x.hypot(goal.y);
        let goal_bearing = goal.y.atan2(goal.x);
        let depth = self.lookahead.min(goal_dist);
        // Candidate headings: every 10 degrees, tried nearest the goal first.
        let mut best = None;
        for k in 0..36 {
            let offset =
                (k as f32 / 2.0).ceil() * 10f32.to_radians() * if k % 2 == 0 { 1.0 } else { -1.0 };
            let heading = wrap_angle(goal_bearing + offset);
            if self.clear(obs, heading, depth) {
                best = Some(heading);
                break;
            }
        }
        match best {
            Some(h) => {
                let w = (self.k_turn * h).clamp(-self.w_max, self.w_max);
                let facing = h.cos().max(0.0).powi(2);
                let v = self.v_max * facing * (goal_dist / 1.0).min(1.0);
                Twist::new(v, w)
            }
            // Boxed in: turn in place, left by convention.
            None => Twist::new(0.0, self.w_max),
        }
    }
}
