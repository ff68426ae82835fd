//! A way to look: a scenario and an episode drawn as a list of shapes in
//! world metres, written out as SVG text or rasterised to PNG (tiny-skia).
//!
//! What is drawn: the walls, the obstacles, the start (green ring) and goal
//! (green cross), each pedestrian's trail and its disc at the chosen step,
//! the robot's path and its disc with a heading tick, and the LiDAR rays
//! with their hit points at the chosen step.

use common::kinematics::{Point2, Pose2};
use std::fmt::Write;

use crate::env::Env;
use crate::scenario::Scenario;

/// One step of an episode, as far as drawing needs it.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub robot: Pose2,
    pub pedestrians: Vec<Point2>,
    pub ranges: Vec<f32>,
}

/// An episode to draw: its scenario and frames from step 0.
#[derive(Debug, Clone)]
pub struct Trace {
    pub scenario: Scenario,
    pub robot_radius: f32,
    pub pedestrian_radius: f32,
    pub angle_min: f32,
    pub angle_increment: f32,
    pub range_max: f32,
    pub frames: Vec<Frame>,
}

impl Trace {
    /// A trace of `env`'s current episode with its current state as the
    /// first frame.
    pub fn start(env: &Env) -> Self {
        let mut t = Self {
            scenario: env.scenario().clone(),
            robot_radius: env.robot().radius,
            pedestrian_radius: env.config().pedestrians.radius,
            angle_min: env.lidar().angle_min,
            angle_increment: env.lidar().angle_increment,
            range_max: env.lidar().range_max,
            frames: Vec::new(),
        };
        t.push(env);
        t
    }

    /// Appends `env`'s current state.
    pub fn push(&mut self, env: &Env) {
        self.frames.push(Frame {
            robot: env.robot().pose,
            pedestrians: env.crowd().pedestrians.iter().map(|p| p.position).collect(),
            ranges: env.ranges().to_vec(),
        });
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rgba(pub u8, pub u8, pub u8, pub u8);

#[derive(Debug, Clone, PartialEq)]
pub enum Item {
    /// A polyline (or polygon when `closed`), optionally filled.
    Path {
        points: Vec<Point2>,
        closed: bool,
        fill: Option<Rgba>,
        stroke: Option<(Rgba, f32)>,
    },
    Circle {
        center: Point2,
        radius: f32,
        fill: Option<Rgba>,
        stroke: Option<(Rgba, f32)>,
    },
}

/// Shapes in world metres over `[0, width] x [0, height]` plus a margin.
#[derive(Debug, Clone, Default)]
pub struct Drawing {
    pub width: f32,
    pub height: f32,
    pub margin: f32,
    pub title: String,
    pub items: Vec<Item>,
}

#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("image of {0} x {1} pixels is too large or empty; lower the scale")]
    Size(u32, u32),
    #[error("PNG encoding failed: {0}")]
    Png(String),
}

const WALL: Rgba = Rgba(40, 40, 40, 255);
const OBSTACLE: Rgba = Rgba(120, 120, 130, 255);
const PEDESTRIAN: Rgba = Rgba(230, 120, 20, 255);
const TRAIL: Rgba = Rgba(230, 120, 20, 110);
const ROBOT: Rgba = Rgba(30, 90, 200, 255);
const PATH: Rgba = Rgba(30, 90, 200, 200);
const RAY: Rgba = Rgba(220, 30, 30, 45);
const HIT: Rgba = Rgba(220, 30, 30, 220);
const GOAL: Rgba = Rgba(20, 150, 60, 255);

/// The scenario and the trace, with pedestrians, robot and rays as at
/// `step` (clamped to the last frame).
pub fn draw(trace: &Trace, step: usize) -> Drawing {
    let s = &trace.scenario;
    let mut d = Drawing {
        width: s.map.width,
        height: s.map.height,
        margin: 0.3,
        title: format!("{}, {}, step {}", s.name, s.label, step),
        items: Vec::new(),
    };
    let (w, h) = (s.map.width, s.map.height);
    d.items.push(Item::Path {
        points: vec![
            Point2::new(0.0, 0.0),
            Point2::new(w, 0.0),
            Point2::new(w, h),
            Point2::new(0.0, h),
        ],
        closed: true,
        fill: Some(Rgba(250, 250, 250, 255)),
        stroke: Some((WALL, 0.08)),
    });
    for o in s.map.obstacles() {
        d.items.push(Item::Path {
            points: o.outline(),
            closed: true,
            fill: Some(OBSTACLE),
            stroke: None,
        });
    }
    let goal = s.goal;
    for (a, b) in [(-1.0, -1.0), (-1.0, 1.0)] {
        d.items.push(Item::Path {
            points: vec![
                Point2::new(goal.x + 0.25 * a, goal.y + 0.25 * b),
                Point2::new(goal.x - 0.25 * a, goal.y - 0.25 * b),
            ],
            closed: false,
            fill: None,
            stroke: Some((GOAL, 0.07)),
        });
    }
    d.items.push(Item::Circle {
        center: s.start.position(),
        radius: trace.robot_radius + 0.1,
        fill: None,
        stroke: Some((GOAL, 0.05)),
    });
    if trace.frames.is_empty() {
        return d;
    }
    let k = step.min(trace.frames.len() - 1);
    let frame = &trace.frames[k];

    // Rays first, so everything else sits on top.
    let origin = frame.robot.position();
    for (i, &r) in frame.ranges.iter().enumerate() {
        let a = frame.robot.theta + trace.angle_min + i as f32 * trace.angle_increment;
        let end = Point2::new(origin.x + r * a.cos(), origin.y + r * a.sin());
        d.items.push(Item::Path {
            points: vec![origin, end],
            closed: false,
            fill: None,
            stroke: Some((RAY, 0.015)),
        });
        if r < trace.range_max {
            d.items.push(Item::Circle {
                center: end,
                radius: 0.035,
                fill: Some(HIT),
                stroke: None,
            });
        }
    }
    let peds = frame.pedestrians.len();
    for j in 0..peds {
        let trail: Vec<Point2> = trace
            .frames
            .iter()
            .filter_map(|f| f.pedestrians.get(j).copied())
            .collect();
        d.items.push(Item::Path {
            points: trail,
            closed: false,
            fill: None,
            stroke: Some((TRAIL, 0.04)),
        });
        d.items.push(Item::Circle {
            center: frame.pedestrians[j],
            radius: trace.pedestrian_radius,
            fill: Some(PEDESTRIAN),
            stroke: Some((Rgba(120, 60, 10, 255), 0.03)),
        });
    }
    d.items.push(Item::Path {
        points: trace.frames.iter().map(|f| f.robot.position()).collect(),
        closed: false,
        fill: None,
        stroke: Some((PATH, 0.05)),
    });
    let pose = frame.robot;
    d.items.push(Item::Circle {
        center: origin,
        radius: trace.robot_radius,
        fill: Some(ROBOT),
        stroke: None,
    });
    d.items.push(Item::Path {
        points: vec![
            origin,
            pose.to_world(Point2::new(trace.robot_radius * 1.8, 0.0)),
        ],
        closed: false,
        fill: None,
        stroke: Some((Rgba(255, 255, 255, 255), 0.05)),
    });
    d
}

fn xml_escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn css(c: Rgba) -> String {
    format!("rgba({},{},{},{:.3})", c.0, c.1, c.2, c.3 as f32 / 255.0)
}

impl Drawing {
    /// Pixel size at `px_per_m`.
    pub fn size_px(&self, px_per_m: f32) -> (u32, u32) {
        (
            ((self.width + 2.0 * self.margin) * px_per_m).ceil() as u32,
            ((self.height + 2.0 * self.margin) * px_per_m).ceil() as u32,
        )
    }

    /// SVG text; world y points up, so the group flips it.
    pub fn to_svg(&self, px_per_m: f32) -> String {
        let (wp, hp) = self.size_px(px_per_m);
        let mut s = String::new();
        let _ = writeln!(
            s,
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{wp}" height="{hp}" viewBox="0 0 {wp} {hp}">"#
        );
        let _ = writeln!(s, "<title>{}</title>", xml_escape(&self.title));
        let _ = writeln!(s, r#"<rect width="100%" height="100%" fill="white"/>"#);
        let m = self.margin;
        let _ = writeln!(
            s,
            r#"<g transform="translate({:.3} {:.3}) scale({px_per_m} {})">"#,
            m * px_per_m,
            (self.height + m) * px_per_m,
            -px_per_m
        );
        let paint = |fill: &Option<Rgba>, stroke: &Option<(Rgba, f32)>| {
            let f = fill.map_or("none".to_string(), css);
            match stroke {
                Some((c, w)) => format!(
                    r#"fill="{f}" stroke="{}" stroke-width="{w}" stroke-linejoin="round" stroke-linecap="round""#,
                    css(*c)
                ),
                None => format!(r#"fill="{f}""#),
            }
        };
        for item in &self.items {
            match item {
                Item::Path {
                    points,
                    closed,
                    fill,
                    stroke,
                } => {
                    if points.len() < 2 {
                        continue;
                    }
                    let pts: Vec<String> = points
                        .iter()
                        .map(|p| format!("{:.3},{:.3}", p.x, p.y))
                        .collect();
                    let tag = if *closed { "polygon" } else { "polyline" };
                    let fill = if *closed { *fill } else { None };
                    let _ = writeln!(
                        s,
                        r#"<{tag} points="{}" {}/>"#,
                        pts.join(" "),
                        paint(&fill, stroke)
                    );
                }
                Item::Circle {
                    center,
                    radius,
                    fill,
                    stroke,
                } => {
                    let _ = writeln!(
                        s,
                        r#"<circle cx="{:.3}" cy="{:.3}" r="{:.3}" {}/>"#,
                        center.x,
                        center.y,
                        radius,
                        paint(fill, stroke)
                    );
                }
            }
        }
        s.push_str("</g>\n</svg>\n");
        s
    }

    /// A PNG image.
    pub fn to_png(&self, px_per_m: f32) -> Result<Vec<u8>, RenderError> {
        self.raster(px_per_m)?
            .encode_png()
            .map_err(|e| RenderError::Png(e.to_string()))
    }

    /// The image as rows of RGB pixels, the top row first (what a
    /// Gymnasium environment's `render()` returns, as an H x W x 3 array).
    pub fn to_rgb(&self, px_per_m: f32) -> Result<Rgb, RenderError> {
        let pixmap = self.raster(px_per_m)?;
        // The canvas is filled opaque white before anything is drawn, so
        // every pixel is opaque and its premultiplied colour is its colour.
        let pixels = pixmap
            .data()
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect();
        Ok(Rgb {
            width: pixmap.width(),
            height: pixmap.height(),
            pixels,
        })
    }

    /// The drawing rasterised, on opaque white.
    fn raster(&self, px_per_m: f32) -> Result<tiny_skia::Pixmap, RenderError> {
        use tiny_skia::{Color, FillRule, Paint, PathBuilder, Pixmap, Stroke, Transform};
        let (wp, hp) = self.size_px(px_per_m);
        if wp == 0 || hp == 0 || (wp as u64) * (hp as u64) > 64_000_000 {
            return Err(RenderError::Size(wp, hp));
        }
        let mut pixmap = Pixmap::new(wp, hp).ok_or(RenderError::Size(wp, hp))?;
        pixmap.fill(Color::WHITE);
        let m = self.margin;
        let tf = Transform::from_row(
            px_per_m,
            0.0,
            0.0,
            -px_per_m,
            m * px_per_m,
            (self.height + m) * px_per_m,
        );
        let paint = |c: Rgba| {
            let mut p = Paint::default();
            p.set_color_rgba8(c.0, c.1, c.2, c.3);
            p.anti_alias = true;
            p
        };
        let draw = |pixmap: &mut Pixmap,
                    path: &tiny_skia::Path,
                    fill: Option<Rgba>,
                    stroke: Option<(Rgba, f32)>| {
            if let Some(c) = fill {
                pixmap.fill_path(path, &paint(c), FillRule::Winding, tf, None);
            }
            if let Some((c, w)) = stroke {
                let st = Stroke {
                    width: w,
                    line_cap: tiny_skia::LineCap::Round,
                    line_join: tiny_skia::LineJoin::Round,
                    ..Stroke::default()
                };
                pixmap.stroke_path(path, &paint(c), &st, tf, None);
            }
        };
        for item in &self.items {
            match item {
                Item::Path {
                    points,
                    closed,
                    fill,
                    stroke,
                } => {
                    if points.len() < 2 {
                        continue;
                    }
                    let mut pb = PathBuilder::new();
                    pb.move_to(points[0].x, points[0].y);
                    for p in &points[1..] {
                        pb.line_to(p.x, p.y);
                    }
                    if *closed {
                        pb.close();
                    }
                    if let Some(path) = pb.finish() {
                        draw(
                            &mut pixmap,
                            &path,
                            if *closed { *fill } else { None },
                            *stroke,
                        );
                    }
                }
                Item::Circle {
                    center,
                    radius,
                    fill,
                    stroke,
                } => {
                    if let Some(path) = PathBuilder::from_circle(center.x, center.y, *radius) {
                        draw(&mut pixmap, &path, *fill, *stroke);
                    }
                }
            }
        }
        Ok(pixmap)
    }
}

/// An image as rows of RGB pixels, the top row first: `pixels` holds
/// `height * width * 3` bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rgb {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<u8>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Env;
    use common::config::ScenarioConfig;
    use common::kinematics::Twist;

    fn trace() -> Trace {
        let mut env = Env::eval(ScenarioConfig::room_10x15(), 4).unwrap();
        let mut t = Trace::start(&env);
        for _ in 0..20 {
            if env
                .step(Twist::new(0.5, 0.3))
                .unwrap()
                .outcome
                .is_terminal()
            {
                break;
            }
            t.push(&env);
        }
        t
    }

    #[test]
    fn drawing_holds_the_world() {
        let t = trace();
        let d = draw(&t, 10);
        let n_obstacles = t.scenario.map.obstacles().len();
        let circles = d
            .items
            .iter()
            .filter(|i| matches!(i, Item::Circle { .. }))
            .count();
        // Start ring, robot, every pedestrian, and the hit points.
        assert!(circles >= 2 + 10);
        let paths = d
            .items
            .iter()
            .filter(|i| matches!(i, Item::Path { .. }))
            .count();
        // Room, obstacles, goal cross, 360 rays, 10 trails, robot path, heading.
        assert_eq!(paths, 1 + n_obstacles + 2 + 360 + 10 + 1 + 1);
    }

    #[test]
    fn png_shows_obstacles_in_their_colour() {
        let t = trace();
        let d = draw(&t, 0);
        let png = d.to_png(20.0).unwrap();
        assert_eq!(&png[1..4], b"PNG");
        let img = tiny_skia::Pixmap::decode_png(&png).unwrap();
        let (w, h) = d.size_px(20.0);
        assert_eq!((img.width(), img.height()), (w, h));
        // The centre pixel of every obstacle is obstacle-grey (a faint
        // ray may cross it).
        let mut checked = 0;
        for o in t.scenario.map.obstacles() {
            let c = o.center();
            let (px, py) = (
                ((c.x + d.margin) * 20.0) as u32,
                ((d.height + d.margin - c.y) * 20.0) as u32,
            );
            let p = img.pixel(px, py).unwrap();
            let grey = (p.green() as i32 - OBSTACLE.1 as i32).abs() < 30
                && (p.blue() as i32 - OBSTACLE.2 as i32).abs() < 30;
            assert!(grey, "pixel {px},{py} = {p:?}");
            checked += 1;
        }
        assert_eq!(checked, 20);
        // And a pixel just outside the room's wall is white.
        assert_eq!(img.pixel(1, 1).unwrap().red(), 255);
    }

    #[test]
    fn rgb_rows_are_the_png_s_pixels_top_row_first() {
        let t = trace();
        let d = draw(&t, 5);
        let rgb = d.to_rgb(20.0).unwrap();
        let img = tiny_skia::Pixmap::decode_png(&d.to_png(20.0).unwrap()).unwrap();
        assert_eq!((rgb.width, rgb.height), d.size_px(20.0));
        assert_eq!(rgb.pixels.len(), (rgb.width * rgb.height * 3) as usize);
        for (i, p) in img.pixels().iter().enumerate() {
            assert_eq!(p.alpha(), 255, "pixel {i} is not opaque");
            assert_eq!(
                &rgb.pixels[3 * i..3 * i + 3],
                &[p.red(), p.green(), p.blue()],
                "pixel {i}"
            );
        }
        // The robot, drawn at step 5, is in the image; an empty one is
        // refused.
        assert!(
            rgb.pixels
                .chunks(3)
                .any(|p| p == [ROBOT.0, ROBOT.1, ROBOT.2])
        );
        assert!(matches!(d.to_rgb(0.0), Err(RenderError::Size(..))));
    }

    #[test]
    fn svg_is_well_formed_enough() {
        let d = draw(&trace(), 5);
        let svg = d.to_svg(30.0);
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert!(
            svg.contains("<title>room-10x15, eval seed 4, step 5</title>"),
            "{}",
            &svg[..300]
        );
        let mut named = draw(&trace(), 5);
        named.title = "a<b & \"c\"".into();
        assert!(
            named
                .to_svg(10.0)
                .contains("<title>a&lt;b &amp; &quot;c&quot;</title>")
        );
        assert_eq!(
            svg.matches("<polygon").count(),
            1 + trace().scenario.map.obstacles().len()
        );
    }
}
