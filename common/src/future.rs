//! The true future of a crowd that does not react to the robot.
//!
//! A blind crowd (`pedestrians.robot_visible = false`) walks the same way
//! whatever the robot does, once its random stream is its own: its whole
//! future on a seed is fixed. The simulator replays it
//! (`sim_proc::env::Env::crowd_future`) for the clairvoyant reference
//! planner, which plans against it to bound how many collisions a room
//! makes unavoidable. Nothing a deployable planner sees comes from here.

use crate::kinematics::Point2;
use crate::map::EpisodeMap;

/// Every pedestrian's position at every sub-step boundary, from the
/// episode's first step on.
#[derive(Debug, Clone, PartialEq)]
pub struct CrowdFuture {
    /// The control period, s.
    pub dt: f32,
    /// Sub-steps per step (the crowd's integration; at least 1).
    pub substeps: usize,
    /// Each pedestrian's radius, m.
    pub radii: Vec<f32>,
    /// Row `j` holds the pedestrians' positions `j * dt / substeps`
    /// seconds after the first step began: `radii.len()` entries per row,
    /// `steps * substeps + 1` rows.
    pub positions: Vec<Point2>,
}

impl CrowdFuture {
    #[inline]
    pub fn pedestrians(&self) -> usize {
        self.radii.len()
    }

    /// The rows held.
    #[inline]
    pub fn rows(&self) -> usize {
        self.positions
            .len()
            .checked_div(self.radii.len())
            .unwrap_or(0)
    }

    /// The positions at sub-step row `j`, or the last row held past its
    /// end (the pedestrians then stand where the replay stopped).
    #[inline]
    pub fn row(&self, j: usize) -> &[Point2] {
        let n = self.radii.len();
        let rows = self.rows();
        if rows == 0 {
            return &[];
        }
        let j = j.min(rows - 1);
        &self.positions[j * n..(j + 1) * n]
    }
}

/// What the clairvoyant planner is given at an episode's start: the exact
/// static map and the crowd's future.
#[derive(Debug, Clone, PartialEq)]
pub struct WorldFuture {
    pub map: EpisodeMap,
    pub crowd: CrowdFuture,
    /// Within this distance of the goal, m, the episode ends as reached.
    pub goal_tolerance: f32,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_past_the_end_repeat_the_last() {
        let f = CrowdFuture {
            dt: 0.1,
            substeps: 2,
            radii: vec![0.25, 0.3],
            positions: (0..6).map(|k| Point2::new(k as f32, 0.0)).collect(),
        };
        assert_eq!(f.rows(), 3);
        assert_eq!(f.row(1), &[Point2::new(2.0, 0.0), Point2::new(3.0, 0.0)]);
        assert_eq!(f.row(9), f.row(2));
    }
}
