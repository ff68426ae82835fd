//! A training mixture: several scenarios with weights, one drawn for each
//! block of training episodes (the episodes that share a layout, the
//! paper's 20). A training file names it as `[[scenario]]` entries:
//!
//! ```toml
//! [[scenario]]
//! name = "room-10x15"             # a preset, or a scenario file
//! weight = 2.0
//! [[scenario]]
//! name = "../scenarios/corridor-4x20.toml"   # relative to the training file
//! ```
//!
//! Every entry drives the same robot with the same sensor geometry at the
//! same control period (the policy's input and the actors' dynamic window
//! are built from them); noise, rooms, crowds and rewards may differ.

use crate::config::{ConfigError, ScenarioConfig};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The most entries a mixture may have.
pub const MAX_ENTRIES: usize = 64;

/// One entry as a training file writes it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MixtureEntry {
    /// A preset name, or a scenario TOML file (a relative path is read
    /// from the training file's folder).
    pub name: String,
    /// Relative weight: the chance of this entry is its weight over the
    /// sum. Default 1.
    #[serde(default = "one")]
    pub weight: f64,
}

fn one() -> f64 {
    1.0
}

/// A resolved mixture: the scenarios and their weights, checked.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mixture {
    entries: Vec<Weighted>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Weighted {
    weight: f64,
    scenario: ScenarioConfig,
}

impl Mixture {
    /// The mixture of one scenario.
    pub fn single(scenario: ScenarioConfig) -> Self {
        Self {
            entries: vec![Weighted {
                weight: 1.0,
                scenario,
            }],
        }
    }

    /// Reads each entry's scenario (relative files from `base`, the
    /// training file's folder) and checks the whole; `origin` (the
    /// training file) labels the errors.
    pub fn resolve(
        entries: &[MixtureEntry],
        base: Option<&Path>,
        origin: &str,
    ) -> Result<Self, ConfigError> {
        let mut out = Vec::with_capacity(entries.len());
        for e in entries {
            let relative = base
                .map(|b| b.join(&e.name))
                .filter(|p| !Path::new(&e.name).is_absolute() && p.exists());
            let scenario = match relative {
                Some(p) => ScenarioConfig::from_file(&p)?,
                None => ScenarioConfig::resolve(&e.name)?,
            };
            out.push(Weighted {
                weight: e.weight,
                scenario,
            });
        }
        let m = Self { entries: out };
        m.validate(origin)?;
        Ok(m)
    }

    /// Checks the weights, each scenario, and that every entry drives the
    /// first one's robot, sensor geometry and control period.
    pub fn validate(&self, origin: &str) -> Result<(), ConfigError> {
        let bad = |field, value: String, reason: String| ConfigError::Invalid {
            origin: origin.to_string(),
            field,
            value,
            reason,
        };
        if !(1..=MAX_ENTRIES).contains(&self.entries.len()) {
            return Err(bad(
                "scenario",
                format!("{} entries", self.entries.len()),
                format!("a mixture has 1..={MAX_ENTRIES} entries"),
            ));
        }
        let first = &self.entries[0].scenario;
        for e in &self.entries {
            let s = &e.scenario;
            if !(e.weight.is_finite() && e.weight > 0.0) {
                return Err(bad(
                    "scenario.weight",
                    format!("{} (entry {})", e.weight, s.name),
                    "must be a finite number > 0".into(),
                ));
            }
            s.validate()?;
            let differs = |what: &'static str, same: bool| {
                if same {
                    Ok(())
                } else {
                    Err(bad(
                        what,
                        s.name.clone(),
                        format!(
                            "every entry of a mixture needs the first one's ({}); {} differs",
                            first.name, s.name
                        ),
                    ))
                }
            };
            differs("robot", s.robot == first.robot)?;
            differs("episode.dt", s.episode.dt == first.episode.dt)?;
            differs(
                "episode.start_change_every",
                s.episode.start_change_every == first.episode.start_change_every,
            )?;
            differs(
                "lidar (beams, fov_deg, range_max)",
                (s.lidar.beams, s.lidar.fov_deg, s.lidar.range_max)
                    == (
                        first.lidar.beams,
                        first.lidar.fov_deg,
                        first.lidar.range_max,
                    ),
            )?;
        }
        Ok(())
    }

    /// The scenarios, in the order the file lists them.
    pub fn scenarios(&self) -> impl Iterator<Item = &ScenarioConfig> {
        self.entries.iter().map(|e| &e.scenario)
    }

    /// The entries' weights, in the same order.
    pub fn weights(&self) -> impl Iterator<Item = f64> + '_ {
        self.entries.iter().map(|e| e.weight)
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Entry `i`'s scenario.
    pub fn get(&self, i: usize) -> &ScenarioConfig {
        &self.entries[i].scenario
    }

    /// The first entry: what fixes the robot, the sensor and the period.
    pub fn first(&self) -> &ScenarioConfig {
        &self.entries[0].scenario
    }

    /// Every entry's scenario, changed by `f` (e.g. a slot's own training
    /// seeds).
    pub fn map(&self, f: impl Fn(&ScenarioConfig) -> ScenarioConfig) -> Self {
        Self {
            entries: self
                .entries
                .iter()
                .map(|e| Weighted {
                    weight: e.weight,
                    scenario: f(&e.scenario),
                })
                .collect(),
        }
    }

    /// The entry that `key` (uniform over u64, e.g. a hash) draws: entry
    /// i with probability weight_i / sum.
    pub fn pick(&self, key: u64) -> usize {
        if self.entries.len() == 1 {
            return 0;
        }
        let total: f64 = self.weights().sum();
        // 53 bits of the key, uniform in [0, 1).
        let u = (key >> 11) as f64 / (1u64 << 53) as f64 * total;
        let mut acc = 0.0;
        for (i, w) in self.weights().enumerate() {
            acc += w;
            if u < acc {
                return i;
            }
        }
        self.entries.len() - 1
    }

    /// A one-line description: `name (weight), ...`.
    pub fn describe(&self) -> String {
        if self.entries.len() == 1 {
            return self.first().name.clone();
        }
        let parts: Vec<String> = self
            .entries
            .iter()
            .map(|e| format!("{} ({})", e.scenario.name, e.weight))
            .collect();
        format!("mixture of {}", parts.join(", "))
    }

    /// A short label: the scenario's name, or `mixture of N`.
    pub fn label(&self) -> String {
        match self.entries.len() {
            1 => self.first().name.clone(),
            n => format!("mixture of {n}"),
        }
    }

    /// The names and weights, to compare two runs' mixtures.
    pub fn signature(&self) -> Vec<(String, f64)> {
        self.entries
            .iter()
            .map(|e| (e.scenario.name.clone(), e.weight))
            .collect()
    }

    /// The mixture as TOML (what `sim-proc --mixture` reads back).
    pub fn to_toml(&self) -> Result<String, toml::ser::Error> {
        toml::to_string(self)
    }

    /// Reads [`Mixture::to_toml`]'s text back, checked; `path` labels
    /// errors.
    pub fn from_toml_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let m: Self = toml::from_str(&text).map_err(|e| ConfigError::Parse {
            path: path.to_path_buf(),
            field: "mixture".into(),
            message: e.message().to_string(),
        })?;
        m.validate(&path.display().to_string())?;
        Ok(m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(name: &str, weight: f64) -> MixtureEntry {
        MixtureEntry {
            name: name.into(),
            weight,
        }
    }

    #[test]
    fn entries_are_drawn_by_their_weights() {
        let m = Mixture::resolve(
            &[entry("room-10x15", 3.0), entry("room-10x15-actors", 1.0)],
            None,
            "test",
        )
        .unwrap();
        let n = 40_000u64;
        let mut counts = [0u64; 2];
        for i in 0..n {
            // Spread keys as a hash would.
            let key = i.wrapping_mul(0x9E37_79B9_7F4A_7C15);
            counts[m.pick(key)] += 1;
        }
        let share = counts[0] as f64 / n as f64;
        assert!((share - 0.75).abs() < 0.02, "{counts:?}");
        assert_eq!(m.pick(0), 0);
        assert_eq!(m.pick(u64::MAX), 1);
        assert!(
            m.describe().contains("room-10x15-actors (1)"),
            "{}",
            m.describe()
        );
    }

    #[test]
    fn a_mixture_of_different_robots_or_bad_weights_is_refused() {
        let err = Mixture::resolve(&[entry("room-10x15", 0.0)], None, "mix.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("mix.toml") && err.contains("weight"), "{err}");
        let err = Mixture::resolve(&[entry("room-10x15", f64::NAN)], None, "mix.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("weight"), "{err}");
        let err = Mixture::resolve(&[], None, "mix.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("entries"), "{err}");
        // Another robot: named, with both scenarios.
        let mut a = Mixture::single(ScenarioConfig::room_10x15());
        let mut other = ScenarioConfig::room_25x25();
        other.robot.radius += 0.1;
        a.entries.push(Weighted {
            weight: 1.0,
            scenario: other,
        });
        let err = a.validate("mix.toml").unwrap_err().to_string();
        assert!(
            err.contains("robot") && err.contains("room-10x15") && err.contains("room-25x25"),
            "{err}"
        );
        let err = Mixture::resolve(&[entry("no-such-room", 1.0)], None, "mix.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("no-such-room"), "{err}");
    }

    #[test]
    fn a_mixture_reads_back_from_its_toml() {
        let m = Mixture::resolve(
            &[entry("room-25x25-actors", 0.5), entry("room-10x15", 2.0)],
            None,
            "test",
        )
        .unwrap();
        let dir = std::env::temp_dir().join(format!("td3dwa-mixture-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("mixture.toml");
        std::fs::write(&f, m.to_toml().unwrap()).unwrap();
        assert_eq!(Mixture::from_toml_file(&f).unwrap(), m);
        std::fs::write(&f, "entries = 3\n").unwrap();
        let err = Mixture::from_toml_file(&f).unwrap_err().to_string();
        assert!(err.contains("mixture.toml"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
