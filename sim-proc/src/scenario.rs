//! Scenario generation from a seed: obstacles, a start and a goal joined by
//! a collision-free path, and the pedestrians' starting states.

use common::config::ScenarioConfig;
use common::grid::OccupancyGrid;
use common::kinematics::{Point2, Pose2};
use common::map::EpisodeMap;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f32::consts::{PI, TAU};

use crate::world::{Obstacle, ObstacleShape, StaticMap};

/// Seed domains: a training layout and an evaluation layout never share a
/// random stream, whatever their numbers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SeedDomain {
    Train = 1,
    Eval = 2,
    /// An episode's own stream, derived from its episode seed.
    Stream = 3,
    /// Which entry of a training mixture a block of episodes draws.
    Mixture = 4,
}

#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error(
        "scenario `{scenario}` ({seed}): no valid layout after {attempts} attempts: {reason} \
         (fewer or smaller obstacles, a larger room or a smaller min_start_goal_distance may help)"
    )]
    Infeasible {
        scenario: String,
        /// Which seed, as the caller knows it, e.g. "eval seed 7".
        seed: String,
        attempts: u32,
        reason: String,
    },
}

/// Where a pedestrian starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PedestrianSpawn {
    pub position: Point2,
    /// Initial velocity (the constant-velocity model keeps it).
    pub velocity: Point2,
    pub desired_speed: f32,
    pub waypoint: Point2,
}

/// A room layout with a start pose: what training keeps for
/// `start_change_every` episodes.
#[derive(Debug, Clone)]
pub struct Layout {
    pub seed: u64,
    pub map: StaticMap,
    pub start: Pose2,
    /// Grid cells that make valid goals for this start: free with the
    /// margin, far enough, and reachable.
    goal_cells: Vec<Point2>,
}

/// Everything an episode starts from.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub name: String,
    /// Which episode this is, as the user counts: "eval seed 7" or
    /// "training seed 0, episode 12".
    pub label: String,
    pub layout_seed: u64,
    pub episode_seed: u64,
    pub map: StaticMap,
    pub start: Pose2,
    pub goal: Point2,
    pub pedestrians: Vec<PedestrianSpawn>,
}

/// A seed mixed from a domain and two numbers (splitmix64 rounds).
pub fn derive_seed(domain: SeedDomain, a: u64, b: u64) -> u64 {
    fn mix(mut z: u64) -> u64 {
        z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    mix(mix(mix(domain as u64) ^ a) ^ b)
}

impl ScenarioError {
    fn with_seed(self, label: String) -> Self {
        match self {
            Self::Infeasible {
                scenario,
                attempts,
                reason,
                ..
            } => Self::Infeasible {
                scenario,
                seed: label,
                attempts,
                reason,
            },
        }
    }
}

impl Scenario {
    /// The episode's static map as a planner is given it.
    pub fn episode_map(&self) -> EpisodeMap {
        self.map.episode_map(self.start, self.goal)
    }
    /// The evaluation scenario for `seed`.
    pub fn eval(cfg: &ScenarioConfig, seed: u64) -> Result<Self, ScenarioError> {
        let layout_seed = derive_seed(SeedDomain::Eval, seed, 0);
        let label = || format!("eval seed {seed}");
        let layout = Layout::generate(cfg, layout_seed).map_err(|e| e.with_seed(label()))?;
        let mut s = layout
            .episode(cfg, derive_seed(SeedDomain::Eval, seed, 1))
            .map_err(|e| e.with_seed(label()))?;
        s.label = label();
        Ok(s)
    }

    /// Training episode `episode` (counted from 0) from the training seed
    /// base `base`, on `layout` (drawn for the episode's block when `None`).
    pub fn train(
        cfg: &ScenarioConfig,
        base: u64,
        episode: u64,
        layout: Option<&Layout>,
    ) -> Result<(Layout, Self), ScenarioError> {
        let every = cfg.episode.start_change_every as u64;
        let block = episode / every;
        let label = || format!("training seed {base}, episode {episode}");
        let layout = match layout {
            Some(l) if !episode.is_multiple_of(every) => l.clone(),
            _ => Layout::generate(cfg, derive_seed(SeedDomain::Train, base, 2 * block))
                .map_err(|e| e.with_seed(label()))?,
        };
        let mut scenario = layout
            .episode(cfg, derive_seed(SeedDomain::Train, base, 2 * episode + 1))
            .map_err(|e| e.with_seed(label()))?;
        scenario.label = label();
        Ok((layout, scenario))
    }
}

impl Layout {
    /// Draws obstacles and a start pose until the start has at least one
    /// valid goal, at most `episode.max_attempts` times.
    pub fn generate(cfg: &ScenarioConfig, seed: u64) -> Result<Self, ScenarioError> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let attempts = cfg.episode.max_attempts;
        let mut reason = String::new();
        for _ in 0..attempts {
            let map = StaticMap::new(
                cfg.room.width,
                cfg.room.height,
                draw_obstacles(cfg, &mut rng),
            );
            let clearance = cfg.robot.radius + cfg.episode.free_margin;
            // Inflate by half a cell diagonal more than the radius, so a path
            // through free cell centres is free for the disc everywhere.
            let res = cfg.episode.grid_resolution;
            let grid = occupancy(
                &map,
                res,
                cfg.robot.radius + res * std::f32::consts::FRAC_1_SQRT_2,
            );
            let mut found = None;
            for _ in 0..20 {
                let Some(start) = free_point(&map, clearance, &mut rng, 200) else {
                    reason = "no free start position".into();
                    continue;
                };
                let goals = goal_cells(
                    &map,
                    &grid,
                    start,
                    clearance,
                    cfg.episode.min_start_goal_distance,
                );
                if goals.is_empty() {
                    reason = format!(
                        "no reachable goal at least {} m from the start",
                        cfg.episode.min_start_goal_distance
                    );
                    continue;
                }
                found = Some((start, goals));
                break;
            }
            if let Some((start, goal_cells)) = found {
                let theta = rng.random_range(-PI..PI);
                return Ok(Self {
                    seed,
                    map,
                    start: Pose2::new(start.x, start.y, theta),
                    goal_cells,
                });
            }
        }
        Err(ScenarioError::Infeasible {
            scenario: cfg.name.clone(),
            seed: format!("layout seed {seed}"),
            attempts,
            reason,
        })
    }

    /// An episode on this layout: a goal and the pedestrians, from `seed`.
    pub fn episode(&self, cfg: &ScenarioConfig, seed: u64) -> Result<Scenario, ScenarioError> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let goal = self.goal_cells[rng.random_range(0..self.goal_cells.len())];
        let pedestrians = spawn_pedestrians(cfg, &self.map, self.start.position(), &mut rng)
            .ok_or_else(|| ScenarioError::Infeasible {
                scenario: cfg.name.clone(),
                seed: format!("episode seed {seed}"),
                attempts: 1,
                reason: format!("no room for {} pedestrians", cfg.pedestrians.count),
            })?;
        Ok(Scenario {
            name: cfg.name.clone(),
            label: format!("episode seed {seed}"),
            layout_seed: self.seed,
            episode_seed: seed,
            map: self.map.clone(),
            start: self.start,
            goal,
            pedestrians,
        })
    }
}

/// The static map rasterised: a cell is occupied when its centre is closer
/// than `inflate` to a wall or an obstacle.
pub fn occupancy(map: &StaticMap, resolution: f32, inflate: f32) -> OccupancyGrid {
    map.episode_map(Pose2::default(), Point2::default())
        .occupancy_inflated(resolution, inflate)
}

/// Cell centres reachable from `start` that make valid goals.
fn goal_cells(
    map: &StaticMap,
    grid: &OccupancyGrid,
    start: Point2,
    clearance: f32,
    min_dist: f32,
) -> Vec<Point2> {
    let Some(mask) = grid.reachable_from(start) else {
        return Vec::new();
    };
    (0..grid.rows)
        .flat_map(|r| (0..grid.cols).map(move |c| (c, r)))
        .filter(|&(c, r)| mask[grid.index(c, r)])
        .map(|(c, r)| grid.center(c, r))
        .filter(|p| p.distance(start) >= min_dist && map.distance(*p) > clearance)
        .collect()
}

fn draw_obstacles(cfg: &ScenarioConfig, rng: &mut ChaCha8Rng) -> Vec<Obstacle> {
    let o = &cfg.obstacles;
    let total = o.weight_box + o.weight_circle + o.weight_polygon;
    let mut placed: Vec<Obstacle> = Vec::with_capacity(o.count);
    for _ in 0..o.count {
        let size = |rng: &mut ChaCha8Rng| {
            if o.size_max > o.size_min {
                rng.random_range(o.size_min..=o.size_max)
            } else {
                o.size_min
            }
        };
        let pick = rng.random_range(0.0..total.max(f32::MIN_POSITIVE));
        let shape = if pick < o.weight_box {
            ObstacleShape::Box {
                half_extents: Point2::new(0.5 * size(rng), 0.5 * size(rng)),
            }
        } else if pick < o.weight_box + o.weight_circle {
            ObstacleShape::Circle {
                radius: 0.5 * size(rng),
            }
        } else {
            // Vertices on a circle, in angular order: always convex.
            let n = rng.random_range(5..=8usize);
            let r = 0.5 * size(rng);
            let step = TAU / n as f32;
            let vertices = (0..n)
                .map(|i| {
                    let a = (i as f32 + rng.random_range(-0.3..0.3)) * step;
                    Point2::new(r * a.cos(), r * a.sin())
                })
                .collect();
            ObstacleShape::Polygon { vertices }
        };
        // parry2d refuses degenerate polygons (only possible for tiny
        // sizes); such an obstacle becomes a disc. The local shape does not
        // depend on the pose, so the `expect`s below hold.
        let shape = if Obstacle::new(shape.clone(), Pose2::default()).is_some() {
            shape
        } else {
            ObstacleShape::Circle {
                radius: 0.5 * o.size_min,
            }
        };
        // Keep inside the room; avoid overlapping earlier obstacles when a
        // few tries allow it.
        let mut best = None;
        for _ in 0..20 {
            let theta = rng.random_range(0.0..PI);
            let probe =
                Obstacle::new(shape.clone(), Pose2::new(0.0, 0.0, theta)).expect("convex shape");
            let br = probe
                .bound_radius()
                .min(0.5 * cfg.room.width.min(cfg.room.height) - 1e-3);
            let x = rng.random_range(br..=(cfg.room.width - br).max(br));
            let y = rng.random_range(br..=(cfg.room.height - br).max(br));
            let candidate =
                Obstacle::new(shape.clone(), Pose2::new(x, y, theta)).expect("convex shape");
            let overlaps = placed.iter().any(|p| {
                p.center().distance(candidate.center())
                    < p.bound_radius() + candidate.bound_radius()
            });
            best = Some(candidate);
            if !overlaps {
                break;
            }
        }
        placed.extend(best);
    }
    placed
}

/// A uniformly drawn point whose clearance to walls and obstacles exceeds
/// `clearance`.
pub fn free_point(
    map: &StaticMap,
    clearance: f32,
    rng: &mut ChaCha8Rng,
    tries: u32,
) -> Option<Point2> {
    if map.width <= 2.0 * clearance || map.height <= 2.0 * clearance {
        return None;
    }
    (0..tries).find_map(|_| {
        let p = Point2::new(
            rng.random_range(clearance..map.width - clearance),
            rng.random_range(clearance..map.height - clearance),
        );
        map.disc_is_free(p, clearance).then_some(p)
    })
}

fn spawn_pedestrians(
    cfg: &ScenarioConfig,
    map: &StaticMap,
    robot: Point2,
    rng: &mut ChaCha8Rng,
) -> Option<Vec<PedestrianSpawn>> {
    let p = &cfg.pedestrians;
    let clearance = p.radius + 0.05;
    let mut out: Vec<PedestrianSpawn> = Vec::with_capacity(p.count);
    for _ in 0..p.count {
        let position = (0..500).find_map(|_| {
            let q = free_point(map, clearance, rng, 1)?;
            let ok = q.distance(robot) >= p.start_clearance + cfg.robot.radius
                && out
                    .iter()
                    .all(|o| o.position.distance(q) > 2.0 * p.radius + 0.1);
            ok.then_some(q)
        })?;
        let desired_speed = if p.speed_max > p.speed_min {
            rng.random_range(p.speed_min..=p.speed_max)
        } else {
            p.speed_min
        };
        let waypoint = free_point(map, clearance, rng, 500)?;
        let heading = rng.random_range(-PI..PI);
        out.push(PedestrianSpawn {
            position,
            velocity: Point2::new(desired_speed * heading.cos(), desired_speed * heading.sin()),
            desired_speed,
            waypoint,
        });
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Checks what every generated scenario must satisfy.
    fn check(cfg: &ScenarioConfig, s: &Scenario) {
        let r = cfg.robot.radius;
        let margin = r + cfg.episode.free_margin;
        let (w, h) = (cfg.room.width, cfg.room.height);
        for o in s.map.obstacles() {
            for p in o.outline() {
                assert!(
                    p.x >= -1e-3 && p.x <= w + 1e-3 && p.y >= -1e-3 && p.y <= h + 1e-3,
                    "obstacle outside: {o:?}"
                );
            }
        }
        assert!(s.map.contains(s.start.position()) && s.map.contains(s.goal));
        assert!(
            s.map.distance(s.start.position()) > margin,
            "start not free"
        );
        assert!(s.map.distance(s.goal) > margin, "goal not free");
        assert!(s.start.position().distance(s.goal) >= cfg.episode.min_start_goal_distance);
        // The path the generator's grid promises, checked in continuous
        // space: a breadth-first path of cell centres from start to goal,
        // sampled every 2 cm, keeps the disc clear of everything static.
        let res = cfg.episode.grid_resolution;
        let grid = occupancy(&s.map, res, r + res * std::f32::consts::FRAC_1_SQRT_2);
        let path = bfs_path(&grid, s.start.position(), s.goal).expect("no path from start to goal");
        for w in path.windows(2) {
            let n = (w[0].distance(w[1]) / 0.02).ceil().max(1.0) as usize;
            for k in 0..=n {
                let t = k as f32 / n as f32;
                let p = Point2::new(
                    w[0].x + t * (w[1].x - w[0].x),
                    w[0].y + t * (w[1].y - w[0].y),
                );
                assert!(
                    s.map.distance(p) > r,
                    "path point {p:?} is not free for the disc"
                );
            }
        }
        assert_eq!(s.pedestrians.len(), cfg.pedestrians.count);
        for p in &s.pedestrians {
            assert!(s.map.contains(p.position) && s.map.contains(p.waypoint));
            assert!(s.map.distance(p.position) > cfg.pedestrians.radius);
            // Clear of the robot's start by the configured distance.
            let d = p.position.distance(s.start.position()) - cfg.robot.radius;
            assert!(d >= cfg.pedestrians.start_clearance, "{d}");
        }
    }

    /// Start, the cell centres of a 4-connected breadth-first path, goal.
    fn bfs_path(grid: &OccupancyGrid, a: Point2, b: Point2) -> Option<Vec<Point2>> {
        let (s, g) = (grid.cell_of(a)?, grid.cell_of(b)?);
        let mut parent = vec![usize::MAX; grid.occupied.len()];
        let (si, gi) = (grid.index(s.0, s.1), grid.index(g.0, g.1));
        parent[si] = si;
        let mut queue = std::collections::VecDeque::from([si]);
        while let Some(i) = queue.pop_front() {
            if i == gi {
                break;
            }
            let (c, r) = (i % grid.cols, i / grid.cols);
            for (nc, nr) in [
                (c.wrapping_sub(1), r),
                (c + 1, r),
                (c, r.wrapping_sub(1)),
                (c, r + 1),
            ] {
                if nc < grid.cols && nr < grid.rows {
                    let j = grid.index(nc, nr);
                    if parent[j] == usize::MAX && !grid.occupied[j] {
                        parent[j] = i;
                        queue.push_back(j);
                    }
                }
            }
        }
        if parent[gi] == usize::MAX {
            return None;
        }
        let mut cells = vec![gi];
        while *cells.last()? != si {
            cells.push(parent[*cells.last()?]);
        }
        let mut pts = vec![a];
        pts.extend(
            cells
                .iter()
                .rev()
                .map(|&i| grid.center(i % grid.cols, i / grid.cols)),
        );
        pts.push(b);
        Some(pts)
    }

    #[test]
    fn a_thousand_scenarios_of_each_room_are_valid_and_distinct() {
        // (The -blind presets draw the same scenarios.)
        for name in common::config::PAPER_PRESETS {
            let cfg = ScenarioConfig::preset(name).unwrap();
            let mut seen = std::collections::HashSet::new();
            for seed in 0..1000 {
                let s = Scenario::eval(&cfg, seed).unwrap_or_else(|e| panic!("{e}"));
                assert_eq!(s.map.obstacles().len(), cfg.obstacles.count);
                check(&cfg, &s);
                let key = [s.start.x, s.start.y, s.goal.x, s.goal.y].map(f32::to_bits);
                assert!(seen.insert(key), "seed {seed} repeats an episode");
            }
        }
    }

    #[test]
    fn same_seed_same_world() {
        let cfg = ScenarioConfig::room_10x15();
        let (a, b) = (
            Scenario::eval(&cfg, 17).unwrap(),
            Scenario::eval(&cfg, 17).unwrap(),
        );
        assert_eq!(a.start, b.start);
        assert_eq!(a.goal, b.goal);
        assert_eq!(a.pedestrians, b.pedestrians);
        for (x, y) in a.map.obstacles().iter().zip(b.map.obstacles()) {
            assert_eq!(x.shape, y.shape);
            assert_eq!(x.pose, y.pose);
        }
        let c = Scenario::eval(&cfg, 18).unwrap();
        assert_ne!(a.start, c.start);
    }

    #[test]
    fn training_and_eval_domains_differ() {
        assert_ne!(
            derive_seed(SeedDomain::Train, 5, 0),
            derive_seed(SeedDomain::Eval, 5, 0)
        );
    }

    #[test]
    fn impossible_configuration_is_an_error_not_a_hang() {
        let mut cfg = ScenarioConfig::room_10x15();
        cfg.episode.min_start_goal_distance = 30.0; // longer than the diagonal
        cfg.episode.max_attempts = 3;
        let e = Scenario::eval(&cfg, 0).unwrap_err().to_string();
        assert!(
            e.contains("no reachable goal") && e.contains("3 attempts"),
            "{e}"
        );

        let mut cfg = ScenarioConfig::room_10x15();
        cfg.obstacles.count = 400;
        cfg.obstacles.size_min = 1.4;
        cfg.episode.max_attempts = 2;
        let e = Scenario::eval(&cfg, 0).unwrap_err().to_string();
        assert!(
            e.contains("eval seed 0") && e.contains("2 attempts") && e.contains("no free start"),
            "{e}"
        );
    }

    #[test]
    fn a_wall_of_obstacles_blocks_the_path() {
        // A room split by a full-height box: start and goal on opposite
        // sides can never be joined.
        let map = StaticMap::new(
            10.0,
            4.0,
            vec![
                Obstacle::new(
                    ObstacleShape::Box {
                        half_extents: Point2::new(0.2, 2.0),
                    },
                    Pose2::new(5.0, 2.0, 0.0),
                )
                .unwrap(),
            ],
        );
        let grid = occupancy(&map, 0.1, 0.3);
        assert!(!grid.reachable(Point2::new(1.0, 2.0), Point2::new(9.0, 2.0)));
        assert!(grid.reachable(Point2::new(1.0, 2.0), Point2::new(1.0, 3.0)));
        let goals = goal_cells(&map, &grid, Point2::new(1.0, 2.0), 0.5, 3.0);
        assert!(goals.iter().all(|g| g.x < 5.0));
        assert!(!goals.is_empty());
    }
}
