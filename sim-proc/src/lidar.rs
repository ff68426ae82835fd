//! The 2D LiDAR: N beams over a field of view, cast against the walls, the
//! static obstacles and the pedestrians.
//!
//! A scan is computed shape by shape rather than beam by beam: the walls
//! first (a closed form per beam), then each obstacle the hierarchy finds
//! within range, tested exactly (parry2d ray casts, closed form for discs)
//! only against the beams that cross its bounding circle and are not
//! already blocked nearer. Each beam so touches only the shapes it points
//! at, and the result is the same as casting every beam through
//! [`StaticMap::cast_ray`] (a test checks this).

use common::config::LidarConfig;
use common::kinematics::{Point2, Pose2};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::crowd::Pedestrian;
use crate::world::{StaticMap, ray_circle};

#[derive(Debug, Clone)]
pub struct Lidar {
    pub range_max: f32,
    pub angle_min: f32,
    pub angle_increment: f32,
    /// True when the beams cover the full circle (indices wrap).
    full_circle: bool,
    noise: Option<Normal<f32>>,
    dropout: f32,
    /// Beam directions in the robot frame, (cos, sin).
    local_dirs: Vec<Point2>,
    /// Beam directions in the world frame for the current scan.
    dirs: Vec<Point2>,
    /// Per beam of the last scan, the pedestrian it hit, or `NO_HIT`.
    hits: Vec<u32>,
}

/// A beam that hit no pedestrian.
pub const NO_HIT: u32 = u32::MAX;

impl Lidar {
    pub fn new(cfg: &LidarConfig) -> Self {
        let n = cfg.beams.max(1);
        let fov = cfg.fov_deg.to_radians();
        let full_circle = cfg.fov_deg >= 360.0;
        let (angle_min, angle_increment) = if full_circle {
            (-std::f32::consts::PI, std::f32::consts::TAU / n as f32)
        } else if n == 1 {
            (0.0, 0.0)
        } else {
            (-0.5 * fov, fov / (n - 1) as f32)
        };
        let local_dirs = (0..n)
            .map(|i| {
                let (s, c) = (angle_min + i as f32 * angle_increment).sin_cos();
                Point2::new(c, s)
            })
            .collect();
        Self {
            range_max: cfg.range_max,
            angle_min,
            angle_increment,
            full_circle,
            noise: (cfg.noise_std > 0.0)
                .then(|| Normal::new(0.0, cfg.noise_std).expect("validated std")),
            dropout: cfg.dropout,
            local_dirs,
            dirs: Vec::with_capacity(n),
            hits: vec![NO_HIT; n],
        }
    }

    pub fn beams(&self) -> usize {
        self.local_dirs.len()
    }

    /// Per beam of the last scan, the index of the pedestrian it hit (the
    /// nearest thing on that beam), or [`NO_HIT`].
    pub fn pedestrian_hits(&self) -> &[u32] {
        &self.hits
    }

    /// The world direction of beam `i` in the last scan.
    pub fn dir(&self, i: usize) -> Point2 {
        self.dirs[i]
    }

    /// Scans from `pose` into `ranges` (one entry per beam); noise and
    /// dropout, if configured, are drawn from `rng`.
    pub fn scan(
        &mut self,
        map: &StaticMap,
        pedestrians: &[Pedestrian],
        pose: Pose2,
        rng: &mut ChaCha8Rng,
        ranges: &mut [f32],
    ) {
        let n = self.beams();
        assert_eq!(ranges.len(), n, "one range per beam");
        let origin = pose.position();
        let (s, c) = pose.theta.sin_cos();
        self.dirs.clear();
        self.dirs.extend(
            self.local_dirs
                .iter()
                .map(|d| Point2::new(c * d.x - s * d.y, s * d.x + c * d.y)),
        );
        for (r, d) in ranges.iter_mut().zip(&self.dirs) {
            *r = map.wall_ray(origin, *d, self.range_max);
        }
        let reach = self.range_max;
        let lo = Point2::new(origin.x - reach, origin.y - reach);
        let hi = Point2::new(origin.x + reach, origin.y + reach);
        let sweep = Sweep {
            origin,
            heading: pose.theta,
            angle_min: self.angle_min,
            angle_increment: self.angle_increment,
            full_circle: self.full_circle,
            range_max: self.range_max,
            dirs: &self.dirs,
        };
        map.for_each_obstacle_in(lo, hi, |o| {
            sweep.shape(
                ranges,
                o.center(),
                o.bound_radius(),
                |dir, max| o.cast_ray(origin, dir, max),
                |_| {},
            );
        });
        // Pedestrians last: a beam a pedestrian lowers ends on it.
        let hits = &mut self.hits;
        hits.iter_mut().for_each(|h| *h = NO_HIT);
        for (j, p) in pedestrians.iter().enumerate() {
            sweep.shape(
                ranges,
                p.position,
                p.radius,
                |dir, max| ray_circle(origin, dir, p.position, p.radius, max),
                |i| hits[i] = j as u32,
            );
        }
        if self.noise.is_some() || self.dropout > 0.0 {
            for (r, h) in ranges.iter_mut().zip(self.hits.iter_mut()) {
                if self.dropout > 0.0 && rng.random_bool(self.dropout as f64) {
                    *r = self.range_max;
                    *h = NO_HIT;
                } else if let Some(noise) = &self.noise
                    && *r < self.range_max
                {
                    // Noise on returns only: a beam that hit nothing still
                    // reads the maximum range.
                    *r = (*r + noise.sample(rng)).clamp(0.0, self.range_max);
                }
            }
        }
    }
}

struct Sweep<'a> {
    origin: Point2,
    heading: f32,
    angle_min: f32,
    angle_increment: f32,
    full_circle: bool,
    range_max: f32,
    dirs: &'a [Point2],
}

impl Sweep<'_> {
    /// Lowers `ranges` where beams hit the shape bounded by the circle
    /// (`center`, `radius`); `hit(dir, max)` is the exact test, and
    /// `lowered(i)` is told of each beam the shape lowered.
    fn shape(
        &self,
        ranges: &mut [f32],
        center: Point2,
        radius: f32,
        hit: impl Fn(Point2, f32) -> Option<f32>,
        mut lowered: impl FnMut(usize),
    ) {
        let n = ranges.len();
        let d = self.origin.distance(center);
        let near = d - radius;
        if near >= self.range_max {
            return;
        }
        let mut test = |i: usize| {
            if near < ranges[i]
                && let Some(t) = hit(self.dirs[i], ranges[i])
                && t < ranges[i]
            {
                ranges[i] = t;
                lowered(i);
            }
        };
        if d <= radius || self.angle_increment == 0.0 {
            (0..n).for_each(test);
            return;
        }
        // Beams whose angle lies within the circle's angular half-width
        // (a little wider, so rounding never drops a grazing beam).
        let half = (radius / d).asin() + 1e-3;
        let bearing = (center.y - self.origin.y).atan2(center.x - self.origin.x) - self.heading;
        let rel = common::kinematics::wrap_angle(bearing) - self.angle_min;
        let first = ((rel - half) / self.angle_increment).ceil() as i64;
        let last = ((rel + half) / self.angle_increment).floor() as i64;
        if self.full_circle {
            for k in first..=last {
                test(k.rem_euclid(n as i64) as usize);
            }
        } else {
            // The span may straddle the half-turn behind the robot, so look
            // for its beams one turn either side as well.
            let turn = std::f32::consts::TAU / self.angle_increment;
            for shift in [-turn, 0.0, turn] {
                let lo = (((rel - half) / self.angle_increment + shift).ceil() as i64).max(0);
                let hi = (((rel + half) / self.angle_increment + shift).floor() as i64)
                    .min(n as i64 - 1);
                for k in lo..=hi {
                    test(k as usize);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::Scenario;
    use crate::world::{Obstacle, ObstacleShape};
    use common::config::ScenarioConfig;
    use rand::SeedableRng;

    fn ped(x: f32, y: f32) -> Pedestrian {
        Pedestrian {
            position: Point2::new(x, y),
            velocity: Point2::default(),
            radius: 0.25,
            desired_speed: 1.0,
            waypoint: Point2::default(),
            via: Point2::default(),
            waypoint_age: 0.0,
        }
    }

    fn scan(lidar: &mut Lidar, map: &StaticMap, peds: &[Pedestrian], pose: Pose2) -> Vec<f32> {
        let mut r = vec![0.0; lidar.beams()];
        lidar.scan(map, peds, pose, &mut ChaCha8Rng::seed_from_u64(0), &mut r);
        r
    }

    #[test]
    fn beams_hit_walls_circle_and_pedestrian_at_known_ranges() {
        let cfg = LidarConfig {
            beams: 4,
            ..LidarConfig::default()
        };
        let mut lidar = Lidar::new(&cfg);
        // Beams at -180, -90, 0, 90 degrees from the heading (+x).
        let map = StaticMap::new(
            10.0,
            10.0,
            vec![
                Obstacle::new(
                    ObstacleShape::Circle { radius: 1.0 },
                    Pose2::new(6.0, 2.0, 0.0),
                )
                .unwrap(),
            ],
        );
        let r = scan(
            &mut lidar,
            &map,
            &[ped(2.0, 5.0)],
            Pose2::new(2.0, 2.0, 0.0),
        );
        assert!((r[0] - 2.0).abs() < 1e-5, "{r:?}"); // west wall
        assert!((r[1] - 2.0).abs() < 1e-5, "{r:?}"); // south wall
        assert!((r[2] - 3.0).abs() < 1e-5, "{r:?}"); // circle, 4 m away, radius 1
        assert!((r[3] - 2.75).abs() < 1e-5, "{r:?}"); // pedestrian, 3 m away
    }

    #[test]
    fn nothing_in_range_reports_the_maximum() {
        let cfg = LidarConfig {
            beams: 8,
            range_max: 1.0,
            ..LidarConfig::default()
        };
        let mut lidar = Lidar::new(&cfg);
        let map = StaticMap::new(10.0, 10.0, vec![]);
        let r = scan(&mut lidar, &map, &[], Pose2::new(5.0, 5.0, 0.3));
        assert!(r.iter().all(|&x| x == 1.0), "{r:?}");
    }

    #[test]
    fn partial_field_of_view_edges() {
        let cfg = LidarConfig {
            beams: 3,
            fov_deg: 180.0,
            ..LidarConfig::default()
        };
        let lidar = Lidar::new(&cfg);
        assert!((lidar.angle_min + std::f32::consts::FRAC_PI_2).abs() < 1e-6);
        assert!((lidar.angle_increment - std::f32::consts::FRAC_PI_2).abs() < 1e-6);
    }

    /// The shape-by-shape scan equals casting every beam on its own through
    /// the hierarchy, on generated scenarios from many poses.
    #[test]
    fn sweep_equals_beam_by_beam_casting() {
        for name in common::config::PRESETS {
            let cfg = ScenarioConfig::preset(name).unwrap();
            let mut lidar = Lidar::new(&cfg.lidar);
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            for seed in 0..20 {
                let s = Scenario::eval(&cfg, seed).unwrap();
                for k in 0..10 {
                    let pose = if k == 0 {
                        s.start
                    } else {
                        let p = crate::scenario::free_point(&s.map, 0.05, &mut rng, 100).unwrap();
                        Pose2::new(p.x, p.y, rng.random_range(-3.1..3.1))
                    };
                    let r = scan(&mut lidar, &s.map, &[], pose);
                    for (i, got) in r.iter().enumerate() {
                        let want =
                            s.map
                                .cast_ray(pose.position(), lidar.dir(i), cfg.lidar.range_max);
                        assert!(
                            (got - want).abs() < 1e-4,
                            "{name} seed {seed} beam {i}: {got} vs {want}"
                        );
                    }
                }
            }
        }
    }

    /// The same for partial fields of view (where an obstacle's span can
    /// straddle the half-turn behind the robot) and with pedestrians.
    #[test]
    fn sweep_equals_beam_by_beam_for_partial_views_and_pedestrians() {
        let base = ScenarioConfig::room_10x15();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for (fov, beams) in [
            (359.0, 359),
            (350.0, 700),
            (270.0, 270),
            (90.0, 31),
            (180.0, 1),
        ] {
            let mut lidar = Lidar::new(&LidarConfig {
                fov_deg: fov,
                beams,
                ..LidarConfig::default()
            });
            for seed in 0..15 {
                let s = Scenario::eval(&base, seed).unwrap();
                let peds: Vec<Pedestrian> = s
                    .pedestrians
                    .iter()
                    .map(|p| ped(p.position.x, p.position.y))
                    .collect();
                for _ in 0..8 {
                    let p = crate::scenario::free_point(&s.map, 0.05, &mut rng, 100).unwrap();
                    let pose = Pose2::new(p.x, p.y, rng.random_range(-3.1..3.1));
                    let r = scan(&mut lidar, &s.map, &peds, pose);
                    for (i, got) in r.iter().enumerate() {
                        let dir = lidar.dir(i);
                        let mut want = s.map.cast_ray(pose.position(), dir, 10.0);
                        for q in &peds {
                            if let Some(t) =
                                ray_circle(pose.position(), dir, q.position, q.radius, want)
                            {
                                want = want.min(t);
                            }
                        }
                        assert!(
                            (got - want).abs() < 1e-4,
                            "fov {fov} seed {seed} beam {i}: {got} vs {want}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn noise_and_dropout_are_seeded() {
        let cfg = LidarConfig {
            noise_std: 0.05,
            dropout: 0.1,
            ..LidarConfig::default()
        };
        let mut lidar = Lidar::new(&cfg);
        let map = StaticMap::new(10.0, 10.0, vec![]);
        let pose = Pose2::new(5.0, 5.0, 0.0);
        let mut a = vec![0.0; 360];
        let mut b = vec![0.0; 360];
        lidar.scan(&map, &[], pose, &mut ChaCha8Rng::seed_from_u64(9), &mut a);
        lidar.scan(&map, &[], pose, &mut ChaCha8Rng::seed_from_u64(9), &mut b);
        assert_eq!(a, b);
        let dropped = a.iter().filter(|&&x| x == 10.0).count();
        assert!((15..=60).contains(&dropped), "{dropped}");
        let noisy: Vec<f32> = a.iter().copied().filter(|&x| x < 10.0).collect();
        assert!(noisy.iter().any(|&x| (x - 5.0).abs() > 1e-3));
        // With a short range most beams hit nothing; noise leaves them at
        // the maximum.
        let mut short = Lidar::new(&LidarConfig {
            noise_std: 0.05,
            range_max: 2.0,
            ..LidarConfig::default()
        });
        let mut c = vec![0.0; 360];
        short.scan(&map, &[], pose, &mut ChaCha8Rng::seed_from_u64(9), &mut c);
        assert!(c.iter().all(|&x| x == 2.0), "{c:?}");
    }
}
