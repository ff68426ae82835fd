//! The recording in Foxglove's own schemas, so that Foxglove's 3D panel
//! draws the episode without a converter: the `foxglove` crate's message
//! types and descriptors, encoded as protobuf. These topics are written
//! beside the project's own (`/episode`, `/step`, `/result`) and derived
//! from them; [`super::Recording::from_mcap`] reads only the project's.
//!
//! | topic | schema | messages |
//! |---|---|---|
//! | `/tf` | `foxglove.FrameTransform` | one per step: `world` to `base_link`, the robot's pose |
//! | `/scan` | `foxglove.LaserScan` | one per step, in `base_link` |
//! | `/scene` | `foxglove.SceneUpdate` | first the room's walls, the obstacles and the goal (kept for the whole episode); then one per step: the robot's disc (in `base_link`), the pedestrians, the candidate trajectories, the chosen one (its own entity, `chosen`), the carrot |
//! | `/path/global` | `foxglove.PosesInFrame` | one, at time 0: the route |
//! | `/path/driven` | `foxglove.PosesInFrame` | the poses driven so far, once per simulated second and at the last step |
//! | `/predictions` | `foxglove.SceneUpdate` | one per step of a planner that predicts walkers' futures (the search planners): each future as a line from the walker, as opaque as it is likely |
//!
//! Two things are drawn more sparsely than `/step` stores them, to keep a
//! file near the size of the project's own topics: of a DWA's sampled
//! candidates the [`SAMPLES_DRAWN`] cheapest admissible ones (the viewer
//! draws all), and the driven path once a second rather than each step.
//! Heights are for looks only: the world is planar.

use foxglove::Encode;
use foxglove::messages::{
    Color, CubePrimitive, CylinderPrimitive, Duration, FrameTransform, LaserScan, LinePrimitive,
    Point3, Pose, PosesInFrame, Quaternion, SceneEntity, SceneUpdate, SpherePrimitive, Timestamp,
    TriangleListPrimitive, Vector3, line_primitive,
};

use super::{Recording, ShapeRecord, StepRecord};
use common::kinematics::{Point2, Pose2, Twist, integrate_arc};

/// The fixed frame.
pub const WORLD: &str = "world";
/// The robot's frame (the LiDAR sits at its centre).
pub const BASE: &str = "base_link";
/// Of a step's sampled candidates, how many of the cheapest admissible
/// ones are drawn (the chosen one always is).
pub const SAMPLES_DRAWN: usize = 30;
/// A drawn sample keeps every this many of its poses, and its last (the
/// chosen one keeps all).
pub const SAMPLE_POSE_STRIDE: usize = 4;

/// A Foxglove topic: its name and the schema its messages follow.
pub struct FoxTopic {
    pub topic: &'static str,
    pub schema: foxglove::Schema,
}

/// The topics, in the order [`messages`] indexes them.
pub fn topics() -> Vec<FoxTopic> {
    fn t<T: Encode>(topic: &'static str) -> FoxTopic {
        FoxTopic {
            topic,
            schema: T::get_schema().expect("foxglove's built-in types carry their schemas"),
        }
    }
    vec![
        t::<FrameTransform>("/tf"),
        t::<LaserScan>("/scan"),
        t::<SceneUpdate>("/scene"),
        t::<PosesInFrame>("/path/global"),
        t::<PosesInFrame>("/path/driven"),
        t::<SceneUpdate>("/predictions"),
    ]
}

const TF: usize = 0;
const SCAN: usize = 1;
const SCENE: usize = 2;
const GLOBAL: usize = 3;
const DRIVEN: usize = 4;
const PREDICTIONS: usize = 5;

/// One message: an index into [`topics`], its time (ns) and its bytes.
pub struct FoxMessage {
    pub topic: usize,
    pub t_ns: u64,
    pub data: Vec<u8>,
}

/// Simulated seconds as nanoseconds.
pub fn ns(t: f32) -> u64 {
    (t.max(0.0) as f64 * 1e9) as u64
}

fn stamp(t_ns: u64) -> Option<Timestamp> {
    Some(Timestamp::new(
        (t_ns / 1_000_000_000) as u32,
        (t_ns % 1_000_000_000) as u32,
    ))
}

fn encode<T: Encode>(m: &T) -> Vec<u8> {
    let mut buf = Vec::with_capacity(m.encoded_len().unwrap_or(64));
    // Encoding into a growing Vec cannot run out of room.
    m.encode(&mut buf).expect("a Vec grows as needed");
    buf
}

fn v3(x: f64, y: f64, z: f64) -> Option<Vector3> {
    Some(Vector3 { x, y, z })
}

/// The rotation by `theta` about z.
pub fn yaw(theta: f32) -> Option<Quaternion> {
    let h = 0.5 * theta as f64;
    Some(Quaternion {
        x: 0.0,
        y: 0.0,
        z: h.sin(),
        w: h.cos(),
    })
}

fn pose(x: f32, y: f32, z: f64, theta: f32) -> Option<Pose> {
    Some(Pose {
        position: v3(x as f64, y as f64, z),
        orientation: yaw(theta),
    })
}

fn rgba(r: f64, g: f64, b: f64, a: f64) -> Option<Color> {
    Some(Color { r, g, b, a })
}

fn p3(x: f32, y: f32, z: f64) -> Point3 {
    Point3 {
        x: x as f64,
        y: y as f64,
        z,
    }
}

fn line(
    kind: line_primitive::Type,
    points: Vec<Point3>,
    thickness: f64,
    color: Option<Color>,
) -> LinePrimitive {
    LinePrimitive {
        r#type: kind as i32,
        pose: pose(0.0, 0.0, 0.0, 0.0),
        thickness,
        scale_invariant: false,
        points,
        color,
        colors: Vec::new(),
        indices: Vec::new(),
    }
}

fn entity(id: &str, frame: &str, t_ns: u64) -> SceneEntity {
    SceneEntity {
        timestamp: stamp(t_ns),
        frame_id: frame.to_string(),
        id: id.to_string(),
        // Zero: kept until replaced by an entity of the same id.
        lifetime: Some(Duration::new(0, 0)),
        frame_locked: frame == BASE,
        ..Default::default()
    }
}

/// Obstacle and wall height, m (for looks).
const OBSTACLE_H: f64 = 0.5;
/// A pedestrian's height, m (for looks).
const PEDESTRIAN_H: f64 = 1.7;

fn static_scene(rec: &Recording) -> SceneUpdate {
    let info = &rec.info;
    let [w, h] = info.room;
    let mut room = entity("room", WORLD, 0);
    room.lines.push(line(
        line_primitive::Type::LineLoop,
        vec![
            p3(0.0, 0.0, 0.0),
            p3(w, 0.0, 0.0),
            p3(w, h, 0.0),
            p3(0.0, h, 0.0),
        ],
        0.05,
        rgba(0.2, 0.2, 0.2, 1.0),
    ));
    let grey = rgba(0.45, 0.45, 0.5, 1.0);
    let mut obstacles = entity("obstacles", WORLD, 0);
    for o in &info.obstacles {
        match o {
            ShapeRecord::Box {
                pose: p,
                half_extents,
            } => obstacles.cubes.push(CubePrimitive {
                pose: pose(p.x, p.y, 0.5 * OBSTACLE_H, p.theta),
                size: v3(
                    2.0 * half_extents.x as f64,
                    2.0 * half_extents.y as f64,
                    OBSTACLE_H,
                ),
                color: grey,
            }),
            ShapeRecord::Circle { pose: p, radius } => {
                obstacles.cylinders.push(CylinderPrimitive {
                    pose: pose(p.x, p.y, 0.5 * OBSTACLE_H, 0.0),
                    size: v3(2.0 * *radius as f64, 2.0 * *radius as f64, OBSTACLE_H),
                    bottom_scale: 1.0,
                    top_scale: 1.0,
                    color: grey,
                })
            }
            ShapeRecord::Polygon { pose: p, vertices } => {
                let world: Vec<Point2> = vertices.iter().map(|&v| p.to_world(v)).collect();
                // A convex polygon as a fan of triangles, at the top.
                let mut tri = TriangleListPrimitive {
                    pose: pose(0.0, 0.0, 0.0, 0.0),
                    color: grey,
                    ..Default::default()
                };
                for i in 1..world.len().saturating_sub(1) {
                    for v in [world[0], world[i], world[i + 1]] {
                        tri.points.push(p3(v.x, v.y, OBSTACLE_H));
                    }
                }
                obstacles.triangles.push(tri);
                obstacles.lines.push(line(
                    line_primitive::Type::LineLoop,
                    world.iter().map(|v| p3(v.x, v.y, 0.0)).collect(),
                    0.03,
                    grey,
                ));
            }
        }
    }
    let mut goal = entity("goal", WORLD, 0);
    goal.cylinders.push(CylinderPrimitive {
        pose: pose(info.goal.x, info.goal.y, 0.01, 0.0),
        size: v3(
            2.0 * info.goal_tolerance as f64,
            2.0 * info.goal_tolerance as f64,
            0.02,
        ),
        bottom_scale: 1.0,
        top_scale: 1.0,
        color: rgba(0.1, 0.7, 0.2, 0.6),
    });
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![room, obstacles, goal],
    }
}

/// The poses of a constant-velocity candidate from `from`, `n` of them
/// `dt` apart, as the planner rolled it out (and as the viewer draws it).
fn arc(from: Pose2, v: f32, w: f32, dt: f32, n: u32) -> Vec<Point2> {
    let mut p = from;
    (0..n)
        .map(|_| {
            p = integrate_arc(p, Twist::new(v, w), dt);
            p.position()
        })
        .collect()
}

/// Green for the cheapest, red for the dearest.
fn cost_color(c: f32, lo: f32, hi: f32) -> Option<Color> {
    let s = if hi > lo {
        ((c - lo) / (hi - lo)) as f64
    } else {
        0.0
    };
    rgba(s, 1.0 - 0.6 * s, 0.1, 0.7)
}

fn step_scene(rec: &Recording, s: &StepRecord, t_ns: u64) -> SceneUpdate {
    let info = &rec.info;
    let mut robot = entity("robot", BASE, t_ns);
    let d = 2.0 * info.robot_radius as f64;
    robot.cylinders.push(CylinderPrimitive {
        pose: pose(0.0, 0.0, 0.15, 0.0),
        size: v3(d, d, 0.3),
        bottom_scale: 1.0,
        top_scale: 1.0,
        color: rgba(0.1, 0.35, 0.9, 0.9),
    });
    robot.lines.push(line(
        line_primitive::Type::LineStrip,
        vec![p3(0.0, 0.0, 0.31), p3(info.robot_radius, 0.0, 0.31)],
        0.03,
        rgba(1.0, 1.0, 1.0, 1.0),
    ));

    let mut people = entity("pedestrians", WORLD, t_ns);
    for p in &s.pedestrians {
        let d = 2.0 * p.r as f64;
        people.cylinders.push(CylinderPrimitive {
            pose: pose(p.x, p.y, 0.5 * PEDESTRIAN_H, 0.0),
            size: v3(d, d, PEDESTRIAN_H),
            bottom_scale: 1.0,
            top_scale: 1.0,
            color: if p.seen {
                rgba(0.95, 0.45, 0.1, 0.9)
            } else {
                rgba(0.6, 0.6, 0.6, 0.5)
            },
        });
    }

    // On the floor (z = 0 is not even stored).
    let points = |pts: &mut dyn Iterator<Item = Point2>| -> Vec<Point3> {
        std::iter::once(p3(s.pose.x, s.pose.y, 0.0))
            .chain(pts.map(|p| p3(p.x, p.y, 0.0)))
            .collect()
    };
    let sampled = |i: usize, stride: usize| {
        let (v, w, _) = s.samples[i];
        let poses = arc(s.pose, v, w, info.rollout_step_s, s.sample_poses);
        let n = poses.len();
        let mut kept = poses
            .into_iter()
            .enumerate()
            .filter(|(k, _)| (k + 1) % stride == 0 || k + 1 == n)
            .map(|(_, p)| p);
        points(&mut kept)
    };
    let kept = |i: usize| {
        let t = &s.trajectories[i];
        points(&mut t.poses.iter().map(|&[x, y]| Point2::new(x, y)))
    };
    let mut candidates = entity("candidates", WORLD, t_ns);
    let mut cheap: Vec<(usize, f32)> = s
        .samples
        .iter()
        .enumerate()
        .filter_map(|(i, &(_, _, c))| c.map(|c| (i, c)))
        .collect();
    cheap.sort_by(|a, b| a.1.total_cmp(&b.1));
    cheap.truncate(SAMPLES_DRAWN);
    let (lo, hi) = (
        cheap.first().map_or(0.0, |c| c.1),
        cheap.last().map_or(0.0, |c| c.1),
    );
    for &(i, c) in &cheap {
        candidates.lines.push(line(
            line_primitive::Type::LineStrip,
            sampled(i, SAMPLE_POSE_STRIDE),
            0.01,
            cost_color(c, lo, hi),
        ));
    }
    for (i, t) in s.trajectories.iter().enumerate() {
        let color = if t.kind == "learned" {
            rgba(0.84, 0.0, 0.98, 1.0)
        } else {
            rgba(1.0, 0.6, 0.0, 1.0)
        };
        candidates
            .lines
            .push(line(line_primitive::Type::LineStrip, kept(i), 0.03, color));
    }
    let mut chosen = entity("chosen", WORLD, t_ns);
    if let Some(c) = s.chosen.map(|c| c as usize) {
        let (pts, kind) = if c < s.samples.len() {
            (sampled(c, 1), "sampled")
        } else {
            let t = c - s.samples.len();
            (kept(t), s.trajectories[t].kind.as_str())
        };
        chosen.lines.push(line(
            line_primitive::Type::LineStrip,
            pts,
            0.05,
            rgba(0.05, 0.05, 0.05, 1.0),
        ));
        chosen.metadata.push(foxglove::messages::KeyValuePair {
            key: "kind".into(),
            value: kind.into(),
        });
    }
    let mut carrot = entity("carrot", WORLD, t_ns);
    if let Some(c) = s.carrot {
        carrot.spheres.push(SpherePrimitive {
            pose: pose(c.x, c.y, 0.05, 0.0),
            size: v3(0.1, 0.1, 0.1),
            color: rgba(1.0, 0.44, 0.0, 1.0),
        });
    }
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![robot, people, candidates, chosen, carrot],
    }
}

/// The step's predicted futures: a line each, from the walker, as opaque
/// as it is likely.
fn predictions_scene(s: &StepRecord, t_ns: u64) -> SceneUpdate {
    let mut futures = entity("predictions", WORLD, t_ns);
    for p in &s.predictions {
        futures.lines.push(line(
            line_primitive::Type::LineStrip,
            p.points.iter().map(|&[x, y]| p3(x, y, 0.02)).collect(),
            0.03,
            rgba(0.55, 0.1, 0.85, (0.15 + 0.85 * p.weight as f64).min(1.0)),
        ));
    }
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![futures],
    }
}

fn poses_in_world(t_ns: u64, poses: impl Iterator<Item = (f32, f32, f32)>) -> PosesInFrame {
    PosesInFrame {
        timestamp: stamp(t_ns),
        frame_id: WORLD.to_string(),
        poses: poses.filter_map(|(x, y, th)| pose(x, y, 0.0, th)).collect(),
    }
}

/// The Foxglove messages of `rec`, in time order.
pub fn messages(rec: &Recording) -> Vec<FoxMessage> {
    let info = &rec.info;
    let mut out = Vec::with_capacity(3 + 4 * rec.steps.len());
    let mut put = |topic, t_ns, data| out.push(FoxMessage { topic, t_ns, data });
    put(SCENE, 0, encode(&static_scene(rec)));
    // The route's headings: along each segment.
    let route = info.route.windows(2).map(|w| {
        let th = (w[1].y - w[0].y).atan2(w[1].x - w[0].x);
        (w[0].x, w[0].y, th)
    });
    let last = info.route.last().map(|p| {
        let th = if info.route.len() > 1 {
            let a = info.route[info.route.len() - 2];
            (p.y - a.y).atan2(p.x - a.x)
        } else {
            0.0
        };
        (p.x, p.y, th)
    });
    put(GLOBAL, 0, encode(&poses_in_world(0, route.chain(last))));
    let every = ((1.0 / info.dt.max(1e-3)).round() as usize).max(1);
    let n = info.scan_angle_increment as f64;
    let predicts = rec.steps.iter().any(|s| !s.predictions.is_empty());
    for (k, s) in rec.steps.iter().enumerate() {
        let t_ns = ns(s.t);
        put(
            TF,
            t_ns,
            encode(&FrameTransform {
                timestamp: stamp(t_ns),
                parent_frame_id: WORLD.into(),
                child_frame_id: BASE.into(),
                translation: v3(s.pose.x as f64, s.pose.y as f64, 0.0),
                rotation: yaw(s.pose.theta),
            }),
        );
        let beams = s.ranges.len().saturating_sub(1) as f64;
        put(
            SCAN,
            t_ns,
            encode(&LaserScan {
                timestamp: stamp(t_ns),
                frame_id: BASE.into(),
                pose: pose(0.0, 0.0, 0.2, 0.0),
                start_angle: info.scan_angle_min as f64,
                end_angle: info.scan_angle_min as f64 + n * beams,
                ranges: s.ranges.iter().map(|&r| r as f64).collect(),
                intensities: Vec::new(),
            }),
        );
        put(SCENE, t_ns, encode(&step_scene(rec, s, t_ns)));
        if predicts {
            put(PREDICTIONS, t_ns, encode(&predictions_scene(s, t_ns)));
        }
        if k % every == 0 || k + 1 == rec.steps.len() {
            let driven = rec.steps[..=k]
                .iter()
                .map(|p| (p.pose.x, p.pose.y, p.pose.theta));
            put(DRIVEN, t_ns, encode(&poses_in_world(t_ns, driven)));
        }
    }
    out
}
