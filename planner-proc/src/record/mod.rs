//! Episode recordings: what the robot, the pedestrians, the LiDAR and the
//! planner did at every step, as an MCAP file that Foxglove opens and the
//! replay viewer (`launch view`) draws.
//!
//! An MCAP file of format [`FORMAT`] has the project's three JSON topics
//! (schema encoding `jsonschema`, message encoding `json`), which this
//! module and the viewer read:
//!
//! | topic | messages | content |
//! |---|---|---|
//! | `/episode` | one, first | [`EpisodeInfo`]: the room, obstacles, start, goal, global path, scan geometry |
//! | `/step` | one per step | [`StepRecord`]: pose, velocity, command, reward, pedestrians, scan, carrot, candidates, the walkers' predicted futures |
//! | `/result` | one, last | [`ResultRecord`]: outcome and metrics |
//!
//! Beside them, the same episode in Foxglove's own schemas (protobuf), so
//! that Foxglove's 3D panel draws it: `/tf`, `/scan`, `/scene`,
//! `/path/global`, `/path/driven` and `/predictions` ([`foxglove_topics`]). They are
//! derived from the others and not read back.
//!
//! Messages are stamped with the simulated time in nanoseconds, and
//! written in time order. The file
//! is unchunked and uncompressed, so a reader needs no decompressor.
//! Lengths are rounded to the millimetre and costs to 1e-3 before they are
//! stored; a recording read back equals the one written.
//!
//! A sampled DWA candidate is stored as its command and cost: its
//! poses are the exact arc of that constant (v, w) from the step's pose,
//! [`EpisodeInfo::rollout_step_s`] apart (the viewer draws them so). A
//! learned or band candidate keeps its poses.
//!
//! This module builds and reads bytes; writing files is the caller's.

pub mod foxglove_topics;

use common::kinematics::{Point2, Pose2, Twist};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::Cursor;

use crate::{CandidateKind, Deliberation};
use common::config::ScenarioConfig;
use common::graph::Observation;
use common::map::{EpisodeMap, ObstacleShape};

/// The recording format's version, in [`EpisodeInfo::format`]: 2 added
/// the Foxglove topics ([`foxglove_topics`]); 1 had only the project's.
pub const FORMAT: u32 = 2;

/// The oldest format this build still reads (their project topics are
/// the same).
pub const FIRST_FORMAT: u32 = 1;

/// MCAP's profile field: ours is no registered profile.
const PROFILE: &str = "td3-dwa";

/// A whole episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Recording {
    pub info: EpisodeInfo,
    pub steps: Vec<StepRecord>,
    pub result: ResultRecord,
}

/// A static obstacle, world frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum ShapeRecord {
    /// A rectangle with these half extents rotated by `pose.theta`.
    Box {
        pose: Pose2,
        half_extents: Point2,
    },
    Circle {
        pose: Pose2,
        radius: f32,
    },
    /// A convex polygon, vertices in the obstacle's frame.
    Polygon {
        pose: Pose2,
        vertices: Vec<Point2>,
    },
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeInfo {
    pub format: u32,
    pub scenario: String,
    pub planner: String,
    /// The evaluation seed, or the training episode's number.
    pub seed: u64,
    /// An evaluation episode (its seed in `seed`) or a training one.
    pub mode: common::graph::SlotMode,
    /// Who recorded it: "bench", "actor 3", ...
    pub source: String,
    pub dt: f32,
    /// Room size (width, height), m; walls on its border.
    pub room: [f32; 2],
    pub obstacles: Vec<ShapeRecord>,
    pub robot_radius: f32,
    pub start: Pose2,
    pub goal: Point2,
    pub goal_tolerance: f32,
    /// LiDAR beams: angle of the first, the increment, and the range.
    pub scan_angle_min: f32,
    pub scan_angle_increment: f32,
    pub scan_range_max: f32,
    /// The global path the planner follows (empty without one).
    pub route: Vec<Point2>,
    /// Seconds between the poses of a sampled candidate.
    pub rollout_step_s: f32,
    /// Whether every pedestrian is recorded (a simulator's view) or only
    /// those the robot saw (an actor's view).
    pub all_pedestrians: bool,
}

/// A pedestrian at a step: position, radius, and whether the robot saw it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PedestrianRecord {
    pub x: f32,
    pub y: f32,
    pub r: f32,
    pub seen: bool,
}

/// A learned or band candidate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryRecord {
    /// "learned" or "band".
    pub kind: String,
    pub v: f32,
    pub w: f32,
    /// `None` when not admissible.
    pub cost: Option<f32>,
    /// [x, y] world frame.
    pub poses: Vec<[f32; 2]>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    pub step: u32,
    pub t: f32,
    pub pose: Pose2,
    pub velocity: Twist,
    /// The command sent at this step; none at the final state.
    pub cmd: Option<Twist>,
    /// The reward the command earned (0 at the final state).
    pub reward: f32,
    pub pedestrians: Vec<PedestrianRecord>,
    /// LiDAR ranges, m.
    pub ranges: Vec<f32>,
    pub carrot: Option<Point2>,
    /// The sampled candidates as [v, w, cost] (cost null when not
    /// admissible), each `sample_poses` poses long.
    pub samples: Vec<(f32, f32, Option<f32>)>,
    pub sample_poses: u32,
    /// The learned and band candidates.
    pub trajectories: Vec<TrajectoryRecord>,
    /// The chosen candidate: an index into `samples`, or past them into
    /// `trajectories`.
    pub chosen: Option<u32>,
    /// Planning time of this step, ms.
    pub plan_ms: f32,
    /// The walkers' predicted futures the planner weighed (the search
    /// planners; empty for the others and in older recordings).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub predictions: Vec<PredictionRecord>,
}

/// One predicted future of a walker, as recorded: the first
/// [`PREDICTION_S`] of it, a point every [`PREDICTION_EVERY`] control
/// periods, and only futures of probability [`PREDICTION_MIN`] or more.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PredictionRecord {
    pub weight: f32,
    /// [x, y] world frame, from where the walker is now.
    pub points: Vec<[f32; 2]>,
}

/// How far ahead a recorded prediction reaches, s.
pub const PREDICTION_S: f32 = 2.0;
/// A recorded prediction keeps every this many of its points.
pub const PREDICTION_EVERY: usize = 2;
/// Futures less likely than this are not recorded.
pub const PREDICTION_MIN: f32 = 0.05;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResultRecord {
    /// goal, collision, timeout or no-path.
    pub outcome: String,
    pub steps: u32,
    pub time_s: f32,
    pub path_m: f32,
    pub min_clearance_m: f32,
    pub jerk: f32,
    pub return_: f32,
}

/// Rounds to the millimetre (or 1e-3 of whatever unit).
pub fn q(x: f32) -> f32 {
    if x.is_finite() {
        (x * 1000.0).round() / 1000.0
    } else {
        x
    }
}

fn qp(p: Pose2) -> Pose2 {
    Pose2::new(q(p.x), q(p.y), q(p.theta))
}

impl StepRecord {
    /// A step from what the robot was at and what the planner considered.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        step: u32,
        t: f32,
        pose: Pose2,
        velocity: Twist,
        pedestrians: Vec<PedestrianRecord>,
        ranges: &[f32],
        deliberation: &Deliberation,
        plan_ms: f32,
    ) -> Self {
        let cost = |c: &crate::Candidate| (c.admissible && c.cost.is_finite()).then(|| q(c.cost));
        let (mut samples, mut trajectories) = (Vec::new(), Vec::new());
        let mut sample_poses = 0;
        // Samples first, then the rest: the chosen index follows.
        let mut order = Vec::with_capacity(deliberation.candidates.len());
        for (i, c) in deliberation.candidates.iter().enumerate() {
            if c.kind == CandidateKind::Sampled {
                order.push(i);
                sample_poses = c.poses.len() as u32;
                samples.push((q(c.twist.v), q(c.twist.w), cost(c)));
            }
        }
        for (i, c) in deliberation.candidates.iter().enumerate() {
            if c.kind != CandidateKind::Sampled {
                order.push(i);
                trajectories.push(TrajectoryRecord {
                    kind: match c.kind {
                        CandidateKind::Learned => "learned",
                        _ => "band",
                    }
                    .into(),
                    v: q(c.twist.v),
                    w: q(c.twist.w),
                    cost: cost(c),
                    poses: c.poses.iter().map(|p| [q(p.x), q(p.y)]).collect(),
                });
            }
        }
        let chosen = deliberation
            .chosen
            .and_then(|c| order.iter().position(|&i| i == c))
            .map(|i| i as u32);
        Self {
            step,
            t: q(t),
            pose: qp(pose),
            velocity: Twist::new(q(velocity.v), q(velocity.w)),
            cmd: None,
            reward: 0.0,
            pedestrians: pedestrians
                .into_iter()
                .map(|p| PedestrianRecord {
                    x: q(p.x),
                    y: q(p.y),
                    r: q(p.r),
                    seen: p.seen,
                })
                .collect(),
            ranges: ranges.iter().map(|&r| q(r)).collect(),
            carrot: deliberation.carrot.map(|c| Point2::new(q(c.x), q(c.y))),
            samples,
            sample_poses,
            trajectories,
            chosen,
            plan_ms: q(plan_ms),
            predictions: deliberation
                .predictions
                .iter()
                .filter(|p| p.weight >= PREDICTION_MIN)
                .map(|p| {
                    let reach = (PREDICTION_S / deliberation.step_s.max(1e-3)).round() as usize;
                    PredictionRecord {
                        weight: q(p.weight),
                        points: p
                            .points
                            .iter()
                            .take(reach + 1)
                            .step_by(PREDICTION_EVERY)
                            .map(|c| [q(c.x), q(c.y)])
                            .collect(),
                    }
                })
                .collect(),
        }
    }
}

impl EpisodeInfo {
    /// The static part of an episode of `map` under `cfg`, driven by
    /// `planner` along `route`, with the geometry of `scan`.
    /// [`EpisodeInfo::source`] is left for the caller to name.
    pub fn new(
        cfg: &ScenarioConfig,
        map: &EpisodeMap,
        planner: &str,
        route: Option<&crate::global::Route>,
        scan: &common::graph::Scan,
        seed: u64,
        mode: common::graph::SlotMode,
    ) -> Self {
        let obstacles = map
            .obstacles
            .iter()
            .map(|o| {
                let pose = qp(o.pose);
                match &o.shape {
                    ObstacleShape::Box { half_extents } => ShapeRecord::Box {
                        pose,
                        half_extents: Point2::new(q(half_extents.x), q(half_extents.y)),
                    },
                    ObstacleShape::Circle { radius } => ShapeRecord::Circle {
                        pose,
                        radius: q(*radius),
                    },
                    ObstacleShape::Polygon { vertices } => ShapeRecord::Polygon {
                        pose,
                        vertices: vertices
                            .iter()
                            .map(|v| Point2::new(q(v.x), q(v.y)))
                            .collect(),
                    },
                }
            })
            .collect();
        Self {
            format: FORMAT,
            scenario: cfg.name.clone(),
            planner: planner.to_string(),
            seed,
            mode,
            source: String::new(),
            dt: cfg.episode.dt,
            room: [map.width, map.height],
            obstacles,
            robot_radius: cfg.robot.radius,
            start: qp(map.start),
            goal: Point2::new(q(map.goal.x), q(map.goal.y)),
            goal_tolerance: cfg.episode.goal_tolerance,
            scan_angle_min: scan.angle_min,
            scan_angle_increment: scan.angle_increment,
            scan_range_max: scan.range_max,
            route: route.map_or_else(Vec::new, |r| {
                r.path
                    .points
                    .iter()
                    .map(|p| Point2::new(q(p.x), q(p.y)))
                    .collect()
            }),
            rollout_step_s: 0.0,
            all_pedestrians: true,
        }
    }
}

impl ResultRecord {
    /// The result the simulator of a process graph reported.
    pub fn from_summary(s: &common::graph::EpisodeSummary) -> Self {
        Self {
            outcome: common::graph::Outcome::from_code(s.outcome)
                .map_or("unknown", |o| o.as_str())
                .to_string(),
            steps: s.steps,
            time_s: q(s.time_s),
            path_m: q(s.path_m),
            min_clearance_m: q(s.min_clearance_m),
            jerk: q(s.jerk),
            return_: q(s.return_),
        }
    }
}

/// Builds the recording of an episode seen through observations only (an
/// actor of the process graph): the pedestrians are those the robot saw,
/// and each command's reward arrives with the next observation.
#[derive(Debug, Clone)]
pub struct Recorder {
    rec: Recording,
    pending: Option<StepRecord>,
    dt: f32,
}

impl Recorder {
    pub fn new(mut info: EpisodeInfo) -> Self {
        info.all_pedestrians = false;
        let dt = info.dt;
        Self {
            rec: Recording {
                info,
                steps: Vec::new(),
                result: ResultRecord {
                    outcome: "running".into(),
                    steps: 0,
                    time_s: 0.0,
                    path_m: 0.0,
                    min_clearance_m: 0.0,
                    jerk: 0.0,
                    return_: 0.0,
                },
            },
            pending: None,
            dt,
        }
    }

    fn at(&mut self, obs: &Observation, d: &Deliberation, plan_ms: f32) -> StepRecord {
        if let Some(mut p) = self.pending.take() {
            p.reward = q(obs.reward);
            self.rec.steps.push(p);
        }
        let pedestrians = obs
            .pedestrians()
            .iter()
            .map(|p| PedestrianRecord {
                x: p.position.x,
                y: p.position.y,
                r: p.radius,
                seen: true,
            })
            .collect();
        StepRecord::new(
            obs.step,
            obs.step as f32 * self.dt,
            obs.pose,
            obs.velocity,
            pedestrians,
            obs.scan.ranges(),
            d,
            plan_ms,
        )
    }

    /// The robot at `obs`, what the planner considered, and the command
    /// it sent.
    pub fn step(&mut self, obs: &Observation, d: &Deliberation, cmd: Twist, plan_ms: f32) {
        if self.rec.info.rollout_step_s == 0.0 {
            self.rec.info.rollout_step_s = d.step_s;
        }
        let mut s = self.at(obs, d, plan_ms);
        s.cmd = Some(Twist::new(q(cmd.v), q(cmd.w)));
        self.pending = Some(s);
    }

    /// The recording, ended by the terminal observation `last`, with the
    /// simulator's `result`.
    pub fn finish(mut self, last: &Observation, result: ResultRecord) -> Recording {
        let end = self.at(last, &Deliberation::default(), 0.0);
        self.rec.steps.push(end);
        self.rec.result = result;
        self.rec
    }
}

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("not an MCAP recording: {0}")]
    Mcap(#[from] mcap::McapError),
    #[error("topic {topic}: {source}")]
    Json {
        topic: String,
        source: serde_json::Error,
    },
    #[error("recording format {found}, this build reads {FIRST_FORMAT} to {FORMAT}")]
    Format { found: u32 },
    #[error("no {0} message: not a td3-dwa recording")]
    Missing(&'static str),
}

/// A JSON schema that names the message type (Foxglove shows the fields
/// whatever the schema says; the viewer reads this module's types).
fn schema(title: &str) -> Vec<u8> {
    format!(r#"{{"title":"td3dwa.{title}","type":"object"}}"#).into_bytes()
}

/// A topic of a recording: its name, its schema and how its messages are
/// encoded. [`topics`] lists them; the MCAP file and the live server
/// (`launch view --live`) both declare them from here.
#[derive(Debug, Clone, PartialEq)]
pub struct Topic {
    pub topic: &'static str,
    pub schema_name: String,
    /// `jsonschema` or `protobuf`.
    pub schema_encoding: String,
    pub schema: Vec<u8>,
    /// `json` or `protobuf`.
    pub message_encoding: &'static str,
}

/// The project's topics (`/episode`, `/step`, `/result`), then the
/// Foxglove ones in [`foxglove_topics::topics`]' order; a
/// [`TimedMessage::topic`] indexes this list.
pub fn topics() -> Vec<Topic> {
    let own = |topic, title| Topic {
        topic,
        schema_name: format!("td3dwa.{title}"),
        schema_encoding: "jsonschema".into(),
        schema: schema(title),
        message_encoding: "json",
    };
    let mut out = vec![
        own("/episode", "Episode"),
        own("/step", "Step"),
        own("/result", "Result"),
    ];
    out.extend(foxglove_topics::topics().into_iter().map(|t| Topic {
        topic: t.topic,
        schema_name: t.schema.name,
        schema_encoding: t.schema.encoding,
        schema: t.schema.data.into_owned(),
        message_encoding: "protobuf",
    }));
    out
}

/// Where [`topics`] puts the project's own.
const EPISODE: usize = 0;
const STEP: usize = 1;
const RESULT: usize = 2;
/// The first Foxglove topic's index in [`topics`].
const FOXGLOVE: usize = 3;

/// One message of a recording: its simulated time (ns), an index into
/// [`topics`], and its bytes.
#[derive(Debug, Clone, PartialEq)]
pub struct TimedMessage {
    pub t_ns: u64,
    pub topic: usize,
    pub data: Vec<u8>,
}

impl Recording {
    /// Every message of the recording, in time order (a stable sort keeps
    /// each step's own before its Foxglove ones): what
    /// [`Recording::to_mcap`] writes and the live server sends.
    pub fn timeline(&self) -> Result<Vec<TimedMessage>, RecordError> {
        let m = |t_ns, topic, data| TimedMessage { t_ns, topic, data };
        let mut all = Vec::with_capacity(4 * self.steps.len() + 8);
        all.push(m(0, EPISODE, json("/episode", &self.info)?));
        for s in &self.steps {
            all.push(m(foxglove_topics::ns(s.t), STEP, json("/step", s)?));
        }
        let end = self.steps.last().map_or(0, |s| foxglove_topics::ns(s.t));
        all.push(m(end, RESULT, json("/result", &self.result)?));
        for f in foxglove_topics::messages(self) {
            all.push(m(f.t_ns, FOXGLOVE + f.topic, f.data));
        }
        all.sort_by_key(|m| m.t_ns);
        Ok(all)
    }

    /// The recording as MCAP bytes: [`topics`] and
    /// [`Recording::timeline`].
    pub fn to_mcap(&self) -> Result<Vec<u8>, RecordError> {
        let mut w = mcap::WriteOptions::new()
            .compression(None)
            .use_chunks(false)
            .profile(PROFILE)
            .library(concat!("td3-dwa ", env!("CARGO_PKG_VERSION")))
            .create(Cursor::new(Vec::new()))?;
        let none = BTreeMap::new();
        let mut channels = Vec::new();
        for t in topics() {
            let s = w.add_schema(&t.schema_name, &t.schema_encoding, &t.schema)?;
            channels.push(w.add_channel(s, t.topic, t.message_encoding, &none)?);
        }
        for (seq, m) in self.timeline()?.into_iter().enumerate() {
            w.write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: channels[m.topic],
                    sequence: seq as u32 + 1,
                    log_time: m.t_ns,
                    publish_time: m.t_ns,
                },
                &m.data,
            )?;
        }
        w.finish()?;
        Ok(w.into_inner().into_inner())
    }

    /// Reads a recording written by [`Recording::to_mcap`].
    pub fn from_mcap(bytes: &[u8]) -> Result<Self, RecordError> {
        let (mut info, mut result, mut steps) = (None, None, Vec::new());
        for m in mcap::MessageStream::new(bytes)? {
            let m = m?;
            let topic = m.channel.topic.as_str();
            let err = |source| RecordError::Json {
                topic: topic.to_string(),
                source,
            };
            match topic {
                "/episode" => {
                    let i: EpisodeInfo = serde_json::from_slice(&m.data).map_err(err)?;
                    if !(FIRST_FORMAT..=FORMAT).contains(&i.format) {
                        return Err(RecordError::Format { found: i.format });
                    }
                    info = Some(i);
                }
                "/step" => steps.push(serde_json::from_slice(&m.data).map_err(err)?),
                "/result" => result = Some(serde_json::from_slice(&m.data).map_err(err)?),
                _ => {}
            }
        }
        Ok(Self {
            info: info.ok_or(RecordError::Missing("/episode"))?,
            steps,
            result: result.ok_or(RecordError::Missing("/result"))?,
        })
    }
}

fn json<T: Serialize>(topic: &str, v: &T) -> Result<Vec<u8>, RecordError> {
    serde_json::to_vec(v).map_err(|source| RecordError::Json {
        topic: topic.to_string(),
        source,
    })
}
