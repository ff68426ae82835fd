//! What a remote host's messages must pass before they buy anything:
//! the learner's own check of every transition ([`TransitionBounds`] of
//! the run's observation), and the fewest steps in which a goal can be
//! reached. The bridge runs it before it credits a host's ledger, so a
//! batch the learner would refuse buys no episode.

use super::TransitionBounds;
use crate::config::{RewardConfig, ScenarioConfig};
use crate::encoding::EncodingConfig;
use serde::Deserialize;

/// The part of a run's training settings (`train.toml`, all of
/// `learner_proc::train::TrainConfig` as the launcher writes it) that
/// bounds its transitions; the rest of the file is not read here.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct TransitionSettings {
    pub encoding: EncodingConfig,
    #[serde(default)]
    pub reward: Option<RewardConfig>,
    pub n_step: u32,
}

/// See the module's documentation.
#[derive(Debug, Clone, PartialEq)]
pub struct Admission {
    /// Floats of an observation.
    pub obs_dim: usize,
    pub bounds: TransitionBounds,
    /// A goal reported in fewer steps than this is refused: the nearest a
    /// start is to its goal, less the goal's tolerance, at full speed
    /// from the first step on.
    pub min_goal_steps: u32,
}

impl Admission {
    /// The admission of a run training with `t` on `scenario`.
    pub fn new(t: &TransitionSettings, scenario: &ScenarioConfig) -> Self {
        let e = &scenario.episode;
        let reach = (e.min_start_goal_distance - e.goal_tolerance).max(0.0);
        let per_step = scenario.robot.v_max * e.dt;
        let min_goal_steps = if per_step > 0.0 {
            // Rounded down, and one fewer: a bound, never an honest
            // episode's length.
            ((reach / per_step).floor() as u32).saturating_sub(1)
        } else {
            0
        };
        Self {
            obs_dim: t.encoding.dims(),
            bounds: TransitionBounds::new(&t.encoding, [scenario], t.reward.as_ref(), t.n_step),
            min_goal_steps,
        }
    }

    /// From the texts of `train.toml` and `scenario.toml`.
    pub fn from_texts(train: &str, scenario: &str) -> Result<Self, String> {
        let t: TransitionSettings =
            toml::from_str(train).map_err(|e| format!("train.toml: {e}"))?;
        t.encoding
            .check()
            .map_err(|b| format!("train.toml: {} = {}: {}", b.field, b.value, b.reason))?;
        let s = ScenarioConfig::from_toml_str(scenario, std::path::Path::new("scenario.toml"))
            .map_err(|e| e.to_string())?;
        Ok(Self::new(&t, &s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_goal_takes_at_least_the_distance_at_full_speed() {
        let room = ScenarioConfig::room_10x15();
        let t = TransitionSettings {
            encoding: EncodingConfig::default(),
            reward: None,
            n_step: 3,
        };
        let a = Admission::new(&t, &room);
        // 8 m less 0.3 m at 1 m/s... whatever the preset's robot: the
        // bound is below the straight run and above one step.
        let straight = (room.episode.min_start_goal_distance - room.episode.goal_tolerance)
            / (room.robot.v_max * room.episode.dt);
        assert!(
            a.min_goal_steps as f32 <= straight && a.min_goal_steps > 10,
            "{a:?}"
        );
        assert_eq!(a.obs_dim, EncodingConfig::default().dims());
        // From the texts the launcher writes (extra fields are not read).
        let text = format!(
            "episodes = 5\nn_step = 3\n[encoding]\n{}",
            toml::to_string(&EncodingConfig::default()).unwrap()
        );
        assert_eq!(Admission::from_texts(&text, &room.to_toml()).unwrap(), a);
        let e = Admission::from_texts("episodes = 5\n", &room.to_toml()).unwrap_err();
        assert!(e.contains("train.toml") && e.contains("encoding"), "{e}");
    }
}
