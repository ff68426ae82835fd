//! Episodes: the world stepped one command at a time, with outcomes,
//! rewards, observations and per-episode metrics.
//!
//! A step moves the robot along its arc, then the crowd (in its own
//! sub-steps, seeing the robot where it is at each), then looks for the
//! closest approach within the step: the robot's arc, cut into chords
//! that turn by at most [`MAX_CHORD_TURN`], against each pedestrian's
//! straight sub-step segments and against the static shapes. A grazing
//! contact between two step ends is a collision.

use common::config::ScenarioConfig;
use common::graph::{GRAPH_VERSION, MAX_PEDESTRIANS, Observation, Outcome, PedestrianObs};
use common::kinematics::{Point2, Twist};
use common::mixture::Mixture;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::crowd::Pedestrian;
use crate::crowd::{Crowd, RobotMotion};
use crate::lidar::Lidar;
use crate::reward::{StepFacts, reward};
use crate::robot::{CommandError, Robot};
use crate::scenario::{Layout, Scenario, ScenarioError, free_point};

/// The seed of an episode's crowd stream (the pedestrians' waypoints and
/// the perturbation of their forces): not the stream that drew its goal
/// and pedestrians.
fn crowd_seed(episode_seed: u64) -> u64 {
    crate::scenario::derive_seed(crate::scenario::SeedDomain::Stream, episode_seed, 0)
}

/// The entry of `mixture` that training episode `episode` draws: one per
/// block of episodes that share a layout.
fn mixture_entry(mixture: &Mixture, episode: u64) -> usize {
    let first = mixture.first();
    let block = episode / first.episode.start_change_every.max(1) as u64;
    mixture.pick(crate::scenario::derive_seed(
        crate::scenario::SeedDomain::Mixture,
        first.seeds.train,
        block,
    ))
}

/// The seed of an episode's sensor stream (range noise, dropout), apart
/// from the crowd's: how the robot scans never changes how a crowd that
/// does not see it walks, so two planners on a seed meet the same crowd.
fn sensor_seed(episode_seed: u64) -> u64 {
    crate::scenario::derive_seed(crate::scenario::SeedDomain::Stream, episode_seed, 1)
}

/// Where episodes come from.
#[derive(Debug, Clone, PartialEq)]
pub enum Mode {
    /// Endless training episodes from the training seed domain; the layout
    /// and start pose change every `episode.start_change_every` episodes,
    /// the goal and pedestrians every episode.
    Train,
    /// One episode per evaluation seed, in order; `reset` past the last
    /// seed wraps around.
    Eval(Vec<u64>),
}

impl Mode {
    /// The evaluation seed of episode `episode` (the list's entries in
    /// turn; without a list, the episode number itself).
    pub fn eval_seed(&self, episode: u64) -> Option<u64> {
        match self {
            Mode::Train => None,
            Mode::Eval(seeds) if seeds.is_empty() => Some(episode),
            Mode::Eval(seeds) => Some(seeds[(episode % seeds.len() as u64) as usize]),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum StepError {
    #[error(transparent)]
    Command(#[from] CommandError),
    #[error("episode {episode} is over ({outcome}); reset before stepping")]
    EpisodeOver { episode: u64, outcome: &'static str },
}

/// A robot slower than this, m/s, is at rest.
pub const AT_REST: f32 = 0.05;

/// A collision is passive (a pedestrian walked into the robot) when the
/// robot had been at rest for at least this long before it, s: a robot
/// that brakes into a blind walker's path at the last moment is not.
pub const PASSIVE_REST_S: f32 = 1.0;

/// In a crowd that does not see the robot, no pedestrian may start within
/// this surface gap of the robot, m, ...
pub const START_GAP: f32 = 1.0;

/// ... or on a straight course that, at its desired speed, touches the
/// robot's disc within this many seconds of the first step. From rest
/// the robot needs 0.48 s to reach full speed and about 0.6 s to move its
/// own width: a contact sooner than this is one no planner could avoid.
pub const START_THREAT_S: f32 = 1.5;

/// The surface gap to a pedestrian within which the robot is in its
/// intimate space, m (HuNavSim, after Hall's proxemics).
pub const INTIMATE_GAP: f32 = 0.45;

/// The collision check cuts the robot's arc into chords that turn by at
/// most this, rad: a chord then strays from the arc by at most
/// `v/w (1 - cos(0.02))`, 0.15 mm at the robot's limits.
pub const MAX_CHORD_TURN: f32 = 0.04;

/// Closer to anything than this, m, the static part of the collision check
/// measures along the chords; farther, the ends of the step suffice.
const NEAR: f32 = 0.25;

/// Whether pedestrian `q` threatens a robot of radius `r` standing at
/// `robot` at the first step: within [`START_GAP`] of it, or on a straight
/// course (along its velocity, or where it heads when standing) that at
/// its desired speed touches it within [`START_THREAT_S`].
fn threatens(q: &Pedestrian, robot: Point2, r: f32) -> bool {
    let contact = r + q.radius;
    let d = q.position.distance(robot);
    if d - contact < START_GAP {
        return true;
    }
    let speed = q.velocity.x.hypot(q.velocity.y);
    let dir = if speed > 0.1 {
        Point2::new(q.velocity.x / speed, q.velocity.y / speed)
    } else {
        q.heading()
    };
    let reach = q.desired_speed.max(speed) * START_THREAT_S;
    let end = Point2::new(q.position.x + dir.x * reach, q.position.y + dir.y * reach);
    common::map::point_segment_distance(robot, q.position, end) < contact
}

/// What one episode did.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct EpisodeMetrics {
    pub episode: u64,
    pub outcome: Outcome,
    pub steps: u32,
    pub time_s: f32,
    pub path_length_m: f32,
    /// Smallest gap between the robot's disc and anything, m.
    pub min_clearance_m: f32,
    pub clamped_commands: u32,
    pub return_: f32,
    /// The clearance at the start pose, m.
    pub start_clearance_m: f32,
    /// The evaluation seed, for an evaluation episode.
    pub eval_seed: Option<u64>,
    /// Mean magnitude of the linear jerk of the applied velocity, m/s^3
    /// (0 before the second step).
    pub jerk: f32,
    /// A collision, with a pedestrian (not a wall or an obstacle).
    pub pedestrian_collision: bool,
    /// A collision with the robot at rest (slower than [`AT_REST`]) for
    /// at least [`PASSIVE_REST_S`] before it.
    pub passive_collision: bool,
    /// Smallest surface gap between the robot and a pedestrian, m
    /// (infinite without pedestrians).
    pub min_pedestrian_gap_m: f32,
    /// Steps on which the robot came within [`INTIMATE_GAP`] of a
    /// pedestrian.
    pub intimate_steps: u32,
}

/// The closest approaches of one step.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Sweep {
    /// To anything, m: the step's clearance.
    clearance: f32,
    /// Surface gap to the nearest pedestrian, m.
    pedestrian_gap: f32,
    /// Distance from the robot's centre to walls and obstacles at the
    /// step's end.
    static_end: f32,
}

/// The result of one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    pub reward: f32,
    pub outcome: Outcome,
    /// The velocity actually applied (after clamping).
    pub applied: Twist,
}

/// Time spent in each part of a step, summed over steps.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Profile {
    pub steps: u64,
    pub resets: u64,
    pub robot: Duration,
    pub pedestrians: Duration,
    pub collisions: Duration,
    pub lidar: Duration,
    pub reset: Duration,
}

/// One environment: a scenario being driven through an episode.
#[derive(Debug, Clone)]
pub struct Env {
    /// The current episode's scenario (with a mixture, its entry's).
    cfg: ScenarioConfig,
    /// Training on several scenarios: one drawn per block of episodes.
    mixture: Option<Arc<Mixture>>,
    /// The mixture's entry of the current episode.
    entry: usize,
    mode: Mode,
    layout: Option<Layout>,
    scenario: Scenario,
    robot: Robot,
    crowd: Crowd,
    lidar: Lidar,
    /// The crowd's random stream and the sensor's: separate, each from
    /// the episode seed.
    crowd_rng: ChaCha8Rng,
    sensor_rng: ChaCha8Rng,
    ranges: Vec<f32>,
    /// Episodes started so far (the current one is `episode`).
    episode: u64,
    step: u32,
    outcome: Outcome,
    last_reward: f32,
    goal_distance: f32,
    metrics: EpisodeMetrics,
    /// The applied linear velocity and acceleration of the last step, and
    /// the sum of the jerk's magnitude so far.
    jerk: (f32, f32, f32),
    /// Seconds the robot has been at rest (it stood through the warm-up).
    rest_s: f32,
    /// Distance from the robot's centre to walls and obstacles now.
    static_distance: f32,
    /// The robot's positions along the last step's chords.
    chords: Vec<Point2>,
    profile: Option<Profile>,
}

impl Env {
    /// An environment with its first episode ready.
    pub fn new(cfg: ScenarioConfig, mode: Mode) -> Result<Self, ScenarioError> {
        Self::starting_at(cfg, mode, 0)
    }

    /// An environment with episode `episode` of the mode's sequence ready,
    /// the same episode a fresh one reaches after `episode` resets (how a
    /// resumed training run continues where it stopped).
    pub fn starting_at(
        cfg: ScenarioConfig,
        mode: Mode,
        episode: u64,
    ) -> Result<Self, ScenarioError> {
        Self::build(cfg, None, mode, episode)
    }

    /// A training environment on a mixture of scenarios, at episode
    /// `episode`: each block of `episode.start_change_every` episodes (the
    /// episodes that share a layout) draws an entry by its weight, keyed
    /// by the first entry's training seed base and the block, so a
    /// resumed run draws what the uninterrupted one would have.
    pub fn mixed(mixture: Mixture, episode: u64) -> Result<Self, ScenarioError> {
        let entry = mixture_entry(&mixture, episode);
        let cfg = mixture.get(entry).clone();
        Self::build(cfg, Some(Arc::new(mixture)), Mode::Train, episode)
    }

    fn build(
        cfg: ScenarioConfig,
        mixture: Option<Arc<Mixture>>,
        mode: Mode,
        episode: u64,
    ) -> Result<Self, ScenarioError> {
        let (layout, scenario) = Self::draw(&cfg, &mode, episode, None)?;
        let entry = mixture.as_deref().map_or(0, |m| mixture_entry(m, episode));
        let robot = Robot::new(&cfg.robot, scenario.start);
        let crowd = Crowd::new(&cfg.pedestrians, &scenario.pedestrians);
        let mut env = Self {
            lidar: Lidar::new(&cfg.lidar),
            ranges: vec![0.0; cfg.lidar.beams],
            crowd_rng: ChaCha8Rng::seed_from_u64(crowd_seed(scenario.episode_seed)),
            sensor_rng: ChaCha8Rng::seed_from_u64(sensor_seed(scenario.episode_seed)),
            cfg,
            mixture,
            entry,
            mode,
            layout,
            scenario,
            robot,
            crowd,
            episode,
            step: 0,
            outcome: Outcome::Running,
            last_reward: 0.0,
            goal_distance: 0.0,
            metrics: EpisodeMetrics::empty(episode),
            jerk: (0.0, 0.0, 0.0),
            rest_s: 0.0,
            static_distance: f32::INFINITY,
            chords: Vec::new(),
            profile: None,
        };
        env.warm_up();
        env.clear_start();
        env.begin();
        Ok(env)
    }

    /// An evaluation environment for a single seed.
    pub fn eval(cfg: ScenarioConfig, seed: u64) -> Result<Self, ScenarioError> {
        Self::new(cfg, Mode::Eval(vec![seed]))
    }

    /// The scenario of episode `episode` of `mode`'s sequence, as an
    /// environment would draw it, without stepping one there (the graph's
    /// actors get each episode's map from the simulator instead; see
    /// `Slot::map_message`).
    pub fn scenario_of(
        cfg: &ScenarioConfig,
        mode: &Mode,
        episode: u64,
    ) -> Result<Scenario, ScenarioError> {
        Self::draw(cfg, mode, episode, None).map(|(_, s)| s)
    }

    pub fn mode(&self) -> &Mode {
        &self.mode
    }

    /// The mixture this environment trains on, if any.
    pub fn mixture(&self) -> Option<&Mixture> {
        self.mixture.as_deref()
    }

    /// The mixture's entry of the current episode (0 without one).
    pub fn entry(&self) -> usize {
        self.entry
    }

    fn draw(
        cfg: &ScenarioConfig,
        mode: &Mode,
        episode: u64,
        layout: Option<&Layout>,
    ) -> Result<(Option<Layout>, Scenario), ScenarioError> {
        match mode {
            Mode::Eval(_) => {
                let seed = mode.eval_seed(episode).unwrap_or(episode);
                Ok((None, Scenario::eval(cfg, seed)?))
            }
            Mode::Train => {
                let (layout, scenario) = Scenario::train(cfg, cfg.seeds.train, episode, layout)?;
                Ok((Some(layout), scenario))
            }
        }
    }

    /// Starts the next episode of the mode's sequence.
    pub fn reset(&mut self) -> Result<(), ScenarioError> {
        let t0 = self.profile.is_some().then(Instant::now);
        let next = self.episode + 1;
        if let Some(m) = &self.mixture {
            let entry = mixture_entry(m, next);
            if entry != self.entry {
                // Another scenario: its own layout, sensor and crowd.
                self.entry = entry;
                self.cfg = m.get(entry).clone();
                self.layout = None;
                self.lidar = Lidar::new(&self.cfg.lidar);
                self.ranges = vec![0.0; self.cfg.lidar.beams];
            }
        }
        let (layout, scenario) = Self::draw(&self.cfg, &self.mode, next, self.layout.as_ref())?;
        self.layout = layout;
        self.scenario = scenario;
        self.episode = next;
        self.robot = Robot::new(&self.cfg.robot, self.scenario.start);
        self.crowd = Crowd::new(&self.cfg.pedestrians, &self.scenario.pedestrians);
        self.crowd_rng = ChaCha8Rng::seed_from_u64(crowd_seed(self.scenario.episode_seed));
        self.sensor_rng = ChaCha8Rng::seed_from_u64(sensor_seed(self.scenario.episode_seed));
        self.warm_up();
        self.clear_start();
        self.begin();
        if let (Some(p), Some(t0)) = (&mut self.profile, t0) {
            p.resets += 1;
            p.reset += t0.elapsed();
        }
        Ok(())
    }

    /// The crowd walks for `pedestrians.warmup_s` before the first step,
    /// the robot standing at its start, seen as it will be in the episode:
    /// a crowd that does not see the robot never did (no handover at the
    /// first step).
    fn warm_up(&mut self) {
        let dt = self.cfg.episode.dt;
        let steps = (self.cfg.pedestrians.warmup_s / dt).round() as u32;
        let robot = RobotMotion::standing(self.robot.pose, self.robot.radius);
        let seen = self.cfg.pedestrians.robot_visible.then_some(robot);
        for _ in 0..steps {
            self.crowd
                .step(&self.scenario.map, seen, dt, &mut self.crowd_rng);
        }
    }

    /// Where the crowd does not see the robot, a pedestrian that threatens
    /// it at the first step ([`threatens`]) is re-drawn: at a free point
    /// at least `start_clearance` from the robot and clear of the others,
    /// standing, bound for a new waypoint (then checked again, at most 100
    /// draws each). A seen robot needs none of this: the crowd has walked
    /// round it through the warm-up.
    fn clear_start(&mut self) {
        if self.cfg.pedestrians.robot_visible {
            return;
        }
        let robot = self.robot.pose.position();
        let r = self.robot.radius;
        let away = self.cfg.pedestrians.start_clearance;
        let map = &self.scenario.map;
        for i in 0..self.crowd.pedestrians.len() {
            for _ in 0..100 {
                if !threatens(&self.crowd.pedestrians[i], robot, r) {
                    break;
                }
                let q = self.crowd.pedestrians[i];
                let clearance = q.radius + 0.05;
                let Some(p) = free_point(map, clearance, &mut self.crowd_rng, 100) else {
                    break;
                };
                let free =
                    p.distance(robot) - r >= away
                        && self.crowd.pedestrians.iter().enumerate().all(|(j, o)| {
                            j == i || p.distance(o.position) > q.radius + o.radius + 0.1
                        });
                if !free {
                    continue;
                }
                let w = free_point(map, clearance, &mut self.crowd_rng, 100).unwrap_or(p);
                self.crowd.respawn(i, p, w);
            }
        }
    }

    /// The true future of a crowd that does not see the robot: the crowd
    /// replayed from now for `steps` steps on a copy of its own random
    /// stream, every sub-step kept. `None` where the crowd sees the robot
    /// (its future then depends on the robot's).
    pub fn crowd_future(&self, steps: u32) -> Option<common::future::CrowdFuture> {
        if self.cfg.pedestrians.robot_visible {
            return None;
        }
        let dt = self.cfg.episode.dt;
        let mut crowd = self.crowd.clone();
        let mut rng = self.crowd_rng.clone();
        let mut positions: Vec<Point2> = crowd.pedestrians.iter().map(|p| p.position).collect();
        let mut substeps = 1;
        for _ in 0..steps {
            crowd.step(&self.scenario.map, None, dt, &mut rng);
            substeps = crowd.substeps().max(1);
            for k in 1..=substeps {
                positions.extend((0..crowd.pedestrians.len()).map(|i| crowd.trail(k, i)));
            }
        }
        Some(common::future::CrowdFuture {
            dt,
            substeps,
            radii: crowd.pedestrians.iter().map(|p| p.radius).collect(),
            positions,
        })
    }

    fn begin(&mut self) {
        self.step = 0;
        self.outcome = Outcome::Running;
        self.last_reward = 0.0;
        self.goal_distance = self.robot.pose.position().distance(self.scenario.goal);
        let clearance = self.clearance();
        self.metrics = EpisodeMetrics::empty(self.episode);
        self.metrics.min_clearance_m = clearance;
        self.metrics.start_clearance_m = clearance;
        self.metrics.eval_seed = self.mode.eval_seed(self.episode);
        self.metrics.min_pedestrian_gap_m = self.pedestrian_gap();
        self.jerk = (0.0, 0.0, 0.0);
        self.rest_s = self.cfg.pedestrians.warmup_s;
        self.static_distance = self.scenario.map.distance(self.robot.pose.position());
        self.lidar.scan(
            &self.scenario.map,
            &self.crowd.pedestrians,
            self.robot.pose,
            &mut self.sensor_rng,
            &mut self.ranges,
        );
    }

    /// Turns timing of each part of a step on (for benchmarks).
    pub fn enable_profile(&mut self) {
        self.profile = Some(Profile::default());
    }

    pub fn profile(&self) -> Option<&Profile> {
        self.profile.as_ref()
    }

    /// Applies `cmd` for one step `dt`: robot, then pedestrians, then the
    /// collision, goal and timeout checks, the reward, and a new scan.
    pub fn step(&mut self, cmd: Twist) -> Result<StepOutcome, StepError> {
        if self.outcome.is_terminal() {
            return Err(StepError::EpisodeOver {
                episode: self.episode,
                outcome: self.outcome.as_str(),
            });
        }
        let dt = self.cfg.episode.dt;
        let profiling = self.profile.is_some();
        let mut t = profiling.then(Instant::now);
        let mut lap = |slot: fn(&mut Profile) -> &mut Duration, profile: &mut Option<Profile>| {
            if let (Some(p), Some(t0)) = (profile.as_mut(), t.as_mut()) {
                let now = Instant::now();
                *slot(p) += now - *t0;
                *t0 = now;
            }
        };

        let start = self.robot.pose;
        let start_v = self.robot.twist.v;
        let before = start.position();
        let applied = self.robot.apply(cmd, dt)?;
        self.step += 1;
        lap(|p| &mut p.robot, &mut self.profile);

        let pose = self.robot.pose;
        let motion = RobotMotion {
            start,
            twist: applied,
            radius: self.robot.radius,
        };
        let seen = self.cfg.pedestrians.robot_visible.then_some(motion);
        self.crowd
            .step(&self.scenario.map, seen, dt, &mut self.crowd_rng);
        lap(|p| &mut p.pedestrians, &mut self.profile);

        let sweep = self.sweep(&motion, dt);
        self.static_distance = sweep.static_end;
        let clearance = sweep.clearance;
        let d = pose.position().distance(self.scenario.goal);
        self.outcome = if clearance <= 0.0 {
            Outcome::Collision
        } else if d <= self.cfg.episode.goal_tolerance {
            Outcome::Goal
        } else if self.step >= self.cfg.episode.max_steps {
            Outcome::Timeout
        } else {
            Outcome::Running
        };
        lap(|p| &mut p.collisions, &mut self.profile);

        let ttc = if self.cfg.reward.ttc != 0.0 {
            self.time_to_collision()
        } else {
            f32::INFINITY
        };
        let r = reward(
            &self.cfg.reward,
            &StepFacts {
                d_prev: self.goal_distance,
                d_now: d,
                clearance,
                pedestrian_gap: sweep.pedestrian_gap,
                ttc,
                outcome: self.outcome,
            },
        );
        self.goal_distance = d;
        self.last_reward = r;
        let m = &mut self.metrics;
        m.steps = self.step;
        m.time_s = self.step as f32 * dt;
        m.path_length_m += before.distance(pose.position());
        m.min_clearance_m = m.min_clearance_m.min(clearance);
        m.min_pedestrian_gap_m = m.min_pedestrian_gap_m.min(sweep.pedestrian_gap);
        m.intimate_steps += (sweep.pedestrian_gap < INTIMATE_GAP) as u32;
        // At rest through the whole step, and for long enough before it.
        let resting = applied.v.abs() < AT_REST && start_v.abs() < AT_REST;
        if self.outcome == Outcome::Collision {
            m.pedestrian_collision = sweep.pedestrian_gap <= 0.0;
            m.passive_collision = resting && self.rest_s >= PASSIVE_REST_S;
        }
        self.rest_s = if resting { self.rest_s + dt } else { 0.0 };
        m.clamped_commands = self.robot.clamped;
        m.outcome = self.outcome;
        m.return_ += r;
        // Jerk by finite differences of the applied linear velocity; the
        // robot starts at rest.
        let (v_prev, a_prev, sum) = &mut self.jerk;
        let a = (applied.v - *v_prev) / dt;
        if self.step > 1 {
            *sum += ((a - *a_prev) / dt).abs();
            m.jerk = *sum / (self.step - 1) as f32;
        }
        (*v_prev, *a_prev) = (applied.v, a);

        self.lidar.scan(
            &self.scenario.map,
            &self.crowd.pedestrians,
            pose,
            &mut self.sensor_rng,
            &mut self.ranges,
        );
        lap(|p| &mut p.lidar, &mut self.profile);
        if let Some(p) = &mut self.profile {
            p.steps += 1;
        }
        Ok(StepOutcome {
            reward: r,
            outcome: self.outcome,
            applied,
        })
    }

    /// Gap between the robot's disc and the nearest wall, obstacle or
    /// pedestrian now; zero or less means they touch.
    pub fn clearance(&self) -> f32 {
        let p = self.robot.pose.position();
        (self.scenario.map.distance(p) - self.robot.radius).min(self.pedestrian_gap())
    }

    /// Surface gap between the robot and the nearest pedestrian now.
    /// The smallest time to collision between the robot and a pedestrian,
    /// both moving on at their current velocities (the robot along its
    /// heading at its applied linear velocity), s.
    pub fn time_to_collision(&self) -> f32 {
        let pose = self.robot.pose;
        let v = self.robot.twist.v;
        let robot_v = Point2::new(v * pose.theta.cos(), v * pose.theta.sin());
        let p = pose.position();
        self.crowd
            .pedestrians
            .iter()
            .map(|q| {
                common::kinematics::time_to_collision(
                    Point2::new(q.position.x - p.x, q.position.y - p.y),
                    Point2::new(q.velocity.x - robot_v.x, q.velocity.y - robot_v.y),
                    self.robot.radius + q.radius,
                )
            })
            .fold(f32::INFINITY, f32::min)
    }

    fn pedestrian_gap(&self) -> f32 {
        let p = self.robot.pose.position();
        let r = self.robot.radius;
        self.crowd
            .pedestrians
            .iter()
            .map(|q| q.position.distance(p) - r - q.radius)
            .fold(f32::INFINITY, f32::min)
    }

    /// The closest approaches during the step the robot just made along
    /// `motion`, the crowd along its trail.
    fn sweep(&mut self, motion: &RobotMotion, dt: f32) -> Sweep {
        let r = self.robot.radius;
        let map = &self.scenario.map;
        let per_substep = ((motion.twist.w * dt).abs() / MAX_CHORD_TURN)
            .ceil()
            .max(1.0) as usize;
        let substeps = self.crowd.substeps().max(1);
        let pieces = substeps * per_substep;
        let chords = &mut self.chords;
        chords.clear();
        chords.extend((0..=pieces).map(|k| motion.pose(dt * k as f32 / pieces as f32).position()));
        let travel = motion.twist.v.abs() * dt;

        // Walls and obstacles: along the chords only when near.
        let static_end = map.distance(chords[pieces]);
        let mut static_gap = self.static_distance.min(static_end) - r;
        if static_gap < travel + NEAR {
            let max = r + travel + NEAR;
            for w in chords.windows(2) {
                static_gap = static_gap.min(map.segment_distance(w[0], w[1], max) - r);
            }
        }

        // Pedestrians: the robot's chords against each one's sub-step
        // segments, both moving linearly over a piece; the ends suffice
        // for one too far to be reached within the step.
        let mut pedestrian_gap = f32::INFINITY;
        for (i, q) in self.crowd.pedestrians.iter().enumerate() {
            let contact = r + q.radius;
            let (p0, p1) = (self.crowd.trail(0, i), self.crowd.trail(substeps, i));
            let ends = (chords[0].distance(p0)).min(chords[pieces].distance(p1)) - contact;
            let reach = travel + p0.distance(p1) * 1.5 + NEAR;
            if ends > reach {
                pedestrian_gap = pedestrian_gap.min(ends);
                continue;
            }
            let ped_at = |k: usize| {
                let (s, f) = (
                    k / per_substep,
                    (k % per_substep) as f32 / per_substep as f32,
                );
                let p0 = self.crowd.trail(s, i);
                if f == 0.0 {
                    return p0;
                }
                let p1 = self.crowd.trail(s + 1, i);
                Point2::new(p0.x + f * (p1.x - p0.x), p0.y + f * (p1.y - p0.y))
            };
            let rel = |k: usize| {
                let (a, p) = (chords[k], ped_at(k));
                Point2::new(a.x - p.x, a.y - p.y)
            };
            let mut rel0 = rel(0);
            for k in 1..=pieces {
                let rel1 = rel(k);
                pedestrian_gap = pedestrian_gap.min(closest_approach(rel0, rel1) - contact);
                rel0 = rel1;
            }
        }
        Sweep {
            clearance: static_gap.min(pedestrian_gap),
            pedestrian_gap,
            static_end,
        }
    }

    /// Writes the current observation into `obs` (in place: the simulator
    /// process writes straight into shared memory).
    pub fn observe(&self, obs: &mut Observation) {
        obs.version = GRAPH_VERSION;
        obs.outcome = self.outcome.code();
        obs.episode = self.episode;
        obs.step = self.step;
        obs.reward = self.last_reward;
        obs.eval_seed = self.metrics.eval_seed.unwrap_or(0);
        obs.eval = self.metrics.eval_seed.is_some() as u32;
        obs.pose = self.robot.pose;
        obs.velocity = self.robot.twist;
        obs.goal = self.scenario.goal;
        obs.scan.angle_min = self.lidar.angle_min;
        obs.scan.angle_increment = self.lidar.angle_increment;
        obs.scan.range_max = self.lidar.range_max;
        obs.scan.len = self.ranges.len() as u32;
        obs.scan.ranges[..self.ranges.len()].copy_from_slice(&self.ranges);
        // The pedestrians the LiDAR sees: those some beam ends on. That
        // accounts for range, field of view, and occlusion by obstacles and
        // by other pedestrians, as the sensor itself does.
        let mut seen = [false; MAX_PEDESTRIANS];
        for &h in self.lidar.pedestrian_hits() {
            if let Some(s) = seen.get_mut(h as usize) {
                *s = true;
            }
        }
        let mut n = 0;
        for (j, p) in self
            .crowd
            .pedestrians
            .iter()
            .enumerate()
            .take(MAX_PEDESTRIANS)
        {
            if seen[j] {
                obs.pedestrians[n] = PedestrianObs {
                    position: p.position,
                    velocity: p.velocity,
                    radius: p.radius,
                };
                n += 1;
            }
        }
        obs.pedestrian_count = n as u32;
    }

    /// The current observation as a fresh value.
    pub fn observation(&self) -> Observation {
        let mut obs = Observation::empty();
        self.observe(&mut obs);
        obs
    }

    pub fn config(&self) -> &ScenarioConfig {
        &self.cfg
    }

    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    pub fn robot(&self) -> &Robot {
        &self.robot
    }

    pub fn crowd(&self) -> &Crowd {
        &self.crowd
    }

    pub fn ranges(&self) -> &[f32] {
        &self.ranges
    }

    pub fn lidar(&self) -> &Lidar {
        &self.lidar
    }

    pub fn outcome(&self) -> Outcome {
        self.outcome
    }

    pub fn episode(&self) -> u64 {
        self.episode
    }

    pub fn step_count(&self) -> u32 {
        self.step
    }

    pub fn metrics(&self) -> &EpisodeMetrics {
        &self.metrics
    }
}

/// The smallest norm of `a + s (b - a)` for s in [0, 1]: how near two
/// points come whose difference moves linearly from `a` to `b`.
fn closest_approach(a: Point2, b: Point2) -> f32 {
    let d = Point2::new(b.x - a.x, b.y - a.y);
    let len2 = d.x * d.x + d.y * d.y;
    let s = if len2 > 0.0 {
        (-(a.x * d.x + a.y * d.y) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let (x, y) = (a.x + s * d.x, a.y + s * d.y);
    (x * x + y * y).sqrt()
}

impl EpisodeMetrics {
    fn empty(episode: u64) -> Self {
        Self {
            episode,
            outcome: Outcome::Running,
            steps: 0,
            time_s: 0.0,
            path_length_m: 0.0,
            min_clearance_m: f32::INFINITY,
            clamped_commands: 0,
            return_: 0.0,
            start_clearance_m: f32::INFINITY,
            eval_seed: None,
            jerk: 0.0,
            pedestrian_collision: false,
            passive_collision: false,
            min_pedestrian_gap_m: f32::INFINITY,
            intimate_steps: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::{Obstacle, ObstacleShape, StaticMap};
    use common::config::PedestrianModel;
    use common::kinematics::{Pose2, integrate_arc};

    /// A controller that needs nothing but the observation: turn to the
    /// goal, drive when roughly facing it.
    fn seek(obs: &Observation) -> Twist {
        let g = obs.pose.to_local(obs.goal);
        let bearing = g.y.atan2(g.x);
        Twist::new(if bearing.abs() < 0.5 { 1.2 } else { 0.1 }, 2.0 * bearing)
    }

    fn empty_room_env() -> Env {
        let mut cfg = ScenarioConfig::room_10x15();
        cfg.obstacles.count = 0;
        cfg.pedestrians.count = 0;
        Env::eval(cfg, 1).unwrap()
    }

    /// Puts the robot at `pose` in a room with the given obstacles.
    fn place(env: &mut Env, obstacles: Vec<Obstacle>, pose: Pose2) {
        env.scenario.map = StaticMap::new(10.0, 15.0, obstacles);
        env.robot.pose = pose;
        env.begin();
    }

    #[test]
    fn starting_at_an_episode_is_that_many_resets() {
        let cfg = ScenarioConfig::room_10x15();
        let mut a = Env::new(cfg.clone(), Mode::Train).unwrap();
        for _ in 0..23 {
            a.reset().unwrap();
        }
        let b = Env::starting_at(cfg, Mode::Train, 23).unwrap();
        assert_eq!(b.episode(), 23);
        assert_eq!(a.scenario().start, b.scenario().start);
        assert_eq!(a.scenario().goal, b.scenario().goal);
        assert_eq!(a.ranges(), b.ranges());
        assert_eq!(b.metrics().episode, 23);
    }

    #[test]
    fn reaches_the_goal_in_an_empty_room() {
        let mut env = empty_room_env();
        while !env.outcome().is_terminal() {
            let cmd = seek(&env.observation());
            env.step(cmd).unwrap();
        }
        let m = env.metrics();
        assert_eq!(m.outcome, Outcome::Goal, "{m:?}");
        let straight = env
            .scenario()
            .start
            .position()
            .distance(env.scenario().goal);
        assert!(
            m.path_length_m >= straight - 0.31 && m.path_length_m < straight + 2.0,
            "{m:?}"
        );
        assert!(m.return_ > 10.0);
        assert!(matches!(
            env.step(Twist::default()),
            Err(StepError::EpisodeOver { .. })
        ));
    }

    #[test]
    fn collision_exactly_at_contact_and_not_before() {
        let mut env = empty_room_env();
        let wall = Obstacle::new(
            ObstacleShape::Box {
                half_extents: Point2::new(0.5, 5.0),
            },
            Pose2::new(5.5, 7.5, 0.0),
        )
        .unwrap();
        // Exactly representable numbers: face at x = 5.0, radius 0.25,
        // steps of 0.125 m.
        env.cfg.episode.dt = 0.125;
        env.robot.radius = 0.25;
        place(&mut env, vec![wall.clone()], Pose2::new(4.5, 7.5, 0.0));
        env.robot.twist = Twist::new(1.0, 0.0);
        env.step(Twist::new(1.0, 0.0)).unwrap();
        assert_eq!(env.outcome(), Outcome::Running);
        assert_eq!(env.clearance(), 0.125);
        // The next step brings the disc's edge exactly onto the face.
        let out = env.step(Twist::new(1.0, 0.0)).unwrap();
        assert_eq!(env.robot().pose.x, 4.75);
        assert_eq!(env.clearance(), 0.0);
        assert_eq!(out.outcome, Outcome::Collision);
        assert!(out.reward < -9.0);

        // A hair before contact is no collision.
        place(&mut env, vec![wall], Pose2::new(4.7499, 7.5, 0.0));
        env.robot.twist = Twist::default();
        let out = env.step(Twist::new(0.0, 0.0)).unwrap();
        assert_eq!(out.outcome, Outcome::Running, "{}", env.clearance());
    }

    #[test]
    fn walls_and_pedestrians_collide_too() {
        let mut env = empty_room_env();
        place(
            &mut env,
            vec![],
            Pose2::new(0.25, 7.5, std::f32::consts::PI),
        );
        env.robot.twist = Twist::new(1.0, 0.0);
        let out = env.step(Twist::new(1.0, 0.0)).unwrap();
        assert_eq!(out.outcome, Outcome::Collision);

        let mut cfg = ScenarioConfig::room_10x15();
        cfg.obstacles.count = 0;
        cfg.pedestrians.count = 1;
        cfg.pedestrians.model = PedestrianModel::ConstantVelocity;
        let mut env = Env::eval(cfg, 1).unwrap();
        let p = env.robot.pose.position();
        // 0.46 m apart, 0.45 m of radii: clear now, touching after the
        // pedestrian's 0.02 m step towards the robot.
        env.crowd.pedestrians[0].position = Point2::new(p.x + 0.46, p.y);
        env.crowd.pedestrians[0].velocity = Point2::new(-0.2, 0.0);
        assert!(env.clearance() > 0.0);
        let out = env.step(Twist::default()).unwrap();
        assert_eq!(out.outcome, Outcome::Collision);
    }

    /// An environment with one pedestrian of `model` and the robot at
    /// `pose`, driving at `v` already; no obstacles.
    fn one_pedestrian(model: PedestrianModel, visible: bool, pose: Pose2, v: f32) -> Env {
        let mut cfg = ScenarioConfig::room_10x15();
        cfg.obstacles.count = 0;
        cfg.pedestrians.count = 1;
        cfg.pedestrians.model = model;
        cfg.pedestrians.robot_visible = visible;
        let mut env = Env::eval(cfg, 1).unwrap();
        place(&mut env, vec![], pose);
        env.robot.twist = Twist::new(v, 0.0);
        env
    }

    /// Sets the pedestrian walking from `from` at `speed` straight to `to`.
    fn walk(env: &mut Env, from: Point2, speed: f32, to: Point2) {
        let p = &mut env.crowd.pedestrians[0];
        let d = from.distance(to);
        p.position = from;
        p.velocity = Point2::new((to.x - from.x) / d * speed, (to.y - from.y) / d * speed);
        p.desired_speed = speed;
        p.waypoint = to;
        p.via = to;
    }

    #[test]
    fn a_pedestrian_grazed_between_two_steps_is_a_collision() {
        // The robot at 1.2 m/s and a pedestrian at 1.3 m/s pass 0.44 m
        // apart, centre to centre, against 0.45 m of radii: they touch
        // for 0.19 m of the 0.25 m they close in one step, midway.
        let mut env = one_pedestrian(
            PedestrianModel::ConstantVelocity,
            true,
            Pose2::new(3.0, 7.5, 0.0),
            1.2,
        );
        env.crowd.pedestrians[0].position = Point2::new(3.125, 7.94);
        env.crowd.pedestrians[0].velocity = Point2::new(-1.3, 0.0);
        assert!(env.clearance() > 0.0);
        let out = env.step(Twist::new(1.2, 0.0)).unwrap();
        // Both ends of the step are clear: checked only there, it would
        // have been missed.
        assert!(env.clearance() > 0.005, "{}", env.clearance());
        assert_eq!(out.outcome, Outcome::Collision);
        let m = env.metrics();
        assert!(m.pedestrian_collision && !m.passive_collision, "{m:?}");
        assert!((m.min_clearance_m + 0.01).abs() < 1e-3, "{m:?}");
    }

    #[test]
    fn a_corner_grazed_between_two_steps_is_a_collision() {
        // A box turned 45 degrees, its lowest corner 0.198 m above the
        // line the robot (radius 0.2) drives along; the robot passes
        // under it in one step.
        let d = 0.3 * std::f32::consts::SQRT_2;
        let corner = Obstacle::new(
            ObstacleShape::Box {
                half_extents: Point2::new(0.3, 0.3),
            },
            Pose2::new(5.0, 7.698 + d, std::f32::consts::FRAC_PI_4),
        )
        .unwrap();
        let mut env = empty_room_env();
        place(&mut env, vec![corner], Pose2::new(4.94, 7.5, 0.0));
        env.robot.twist = Twist::new(1.2, 0.0);
        assert!(env.clearance() > 0.0);
        let out = env.step(Twist::new(1.2, 0.0)).unwrap();
        assert!(env.clearance() > 0.005, "{}", env.clearance());
        assert_eq!(out.outcome, Outcome::Collision);
        assert!(!env.metrics().pedestrian_collision);
        assert!((env.metrics().min_clearance_m + 0.002).abs() < 1e-3);
    }

    #[test]
    fn collisions_on_a_turn_follow_the_arc() {
        // Turning hard past a pedestrian standing where the chord between
        // the step's ends would pass, but the arc bulges into it.
        let mut env = one_pedestrian(
            PedestrianModel::ConstantVelocity,
            true,
            Pose2::new(5.0, 7.5, 0.0),
            1.2,
        );
        env.robot.twist = Twist::new(1.2, 1.57);
        let arc_mid = integrate_arc(env.robot.pose, env.robot.twist, 0.05);
        let end = integrate_arc(env.robot.pose, env.robot.twist, 0.1);
        let chord_mid = Point2::new(0.5 * (5.0 + end.x), 0.5 * (7.5 + end.y));
        // Outward from the turn's centre, just beyond contact with the
        // chord's midpoint but within it of the arc's.
        let out = Point2::new(arc_mid.x - chord_mid.x, arc_mid.y - chord_mid.y);
        let bulge = out.x.hypot(out.y);
        assert!(bulge > 1e-3, "{bulge}");
        let u = Point2::new(out.x / bulge, out.y / bulge);
        let at = 0.45 + 0.5 * bulge;
        env.crowd.pedestrians[0].position =
            Point2::new(chord_mid.x + at * u.x, chord_mid.y + at * u.y);
        env.crowd.pedestrians[0].velocity = Point2::default();
        env.begin();
        let out = env.step(Twist::new(1.2, 1.57)).unwrap();
        assert_eq!(out.outcome, Outcome::Collision, "{:?}", env.metrics());
    }

    #[test]
    fn a_pedestrian_walking_into_a_robot_at_rest_is_a_passive_collision() {
        // The robot unseen (CrowdNav's invisible robot).
        let mut env = one_pedestrian(
            PedestrianModel::PowerLaw,
            false,
            Pose2::new(5.0, 7.5, 0.0),
            0.0,
        );
        walk(&mut env, Point2::new(6.5, 7.5), 1.3, Point2::new(2.0, 7.5));
        env.begin();
        while !env.outcome().is_terminal() {
            env.step(Twist::default()).unwrap();
        }
        let m = env.metrics();
        assert_eq!(m.outcome, Outcome::Collision, "{m:?}");
        assert!(m.pedestrian_collision && m.passive_collision, "{m:?}");
        assert!(m.steps < 20, "{m:?}");
    }

    #[test]
    fn time_near_pedestrians_is_counted() {
        // A pedestrian walks past the standing, visible robot.
        let mut env = one_pedestrian(
            PedestrianModel::PowerLaw,
            true,
            Pose2::new(5.0, 7.5, 0.0),
            0.0,
        );
        walk(&mut env, Point2::new(8.0, 7.9), 1.2, Point2::new(1.0, 7.9));
        env.begin();
        for _ in 0..60 {
            env.step(Twist::default()).unwrap();
        }
        let m = env.metrics();
        assert_eq!(m.outcome, Outcome::Running);
        assert!(
            m.min_pedestrian_gap_m > 0.0 && m.min_pedestrian_gap_m < INTIMATE_GAP,
            "{m:?}"
        );
        assert!(m.intimate_steps > 0 && m.intimate_steps < 30, "{m:?}");
    }

    #[test]
    fn the_crowd_is_mid_stride_when_the_episode_starts() {
        let cfg = ScenarioConfig::room_10x15();
        let env = Env::eval(cfg.clone(), 4).unwrap();
        let spawned = &env.scenario().pedestrians;
        let walking = env
            .crowd()
            .pedestrians
            .iter()
            .zip(spawned)
            .filter(|(p, s)| {
                p.position.distance(s.position) > 1.0 && p.velocity.x.hypot(p.velocity.y) > 0.5
            })
            .count();
        assert!(
            walking >= spawned.len() / 2,
            "{walking} of {} walking",
            spawned.len()
        );
        // Without the warm-up they start where they were drawn.
        let mut still = cfg;
        still.pedestrians.warmup_s = 0.0;
        let env = Env::eval(still, 4).unwrap();
        for (p, s) in env
            .crowd()
            .pedestrians
            .iter()
            .zip(&env.scenario().pedestrians)
        {
            assert_eq!(p.position, s.position);
        }
    }

    /// Seeds of `cfg` on which a robot standing still is touched within
    /// the first `steps` steps.
    fn touched_standing(cfg: &ScenarioConfig, seeds: std::ops::Range<u64>, steps: u32) -> Vec<u64> {
        seeds
            .filter(|&seed| {
                let mut env = Env::eval(cfg.clone(), seed).unwrap();
                (0..steps).any(|_| {
                    env.step(Twist::default()).unwrap();
                    env.outcome() == Outcome::Collision
                })
            })
            .collect()
    }

    #[test]
    fn a_blind_crowd_never_starts_on_the_robot() {
        for name in common::config::PRESETS {
            let cfg = ScenarioConfig::preset(name).unwrap();
            if cfg.pedestrians.robot_visible {
                continue;
            }
            let touched = touched_standing(&cfg, 0..1000, 10);
            assert!(touched.len() <= 2, "{name}: touched on seeds {touched:?}");
            // Nobody starts within the gap, or on a course onto the robot.
            for seed in 0..50 {
                let env = Env::eval(cfg.clone(), seed).unwrap();
                let robot = env.robot().pose.position();
                for q in &env.crowd().pedestrians {
                    assert!(
                        !threatens(q, robot, env.robot().radius),
                        "{name} {seed}: {q:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn a_blind_crowd_is_blind_through_the_warm_up() {
        // The same crowd with the robot seen and unseen from the start:
        // the warm-up differs (no handover to a blindness it never had).
        let mut cfg = ScenarioConfig::preset("room-10x15-blind").unwrap();
        cfg.pedestrians.start_clearance = 0.0;
        let blind = Env::eval(cfg.clone(), 3).unwrap();
        cfg.pedestrians.robot_visible = true;
        let seen = Env::eval(cfg, 3).unwrap();
        let mut replay = blind.clone();
        replay.crowd = Crowd::new(&replay.cfg.pedestrians, &replay.scenario.pedestrians);
        replay.crowd_rng = ChaCha8Rng::seed_from_u64(crowd_seed(replay.scenario.episode_seed));
        let dt = replay.cfg.episode.dt;
        for _ in 0..(replay.cfg.pedestrians.warmup_s / dt).round() as u32 {
            replay
                .crowd
                .step(&replay.scenario.map, None, dt, &mut replay.crowd_rng);
        }
        replay.clear_start();
        assert_eq!(replay.crowd.pedestrians, blind.crowd.pedestrians);
        assert_ne!(seen.crowd.pedestrians, blind.crowd.pedestrians);
    }

    #[test]
    fn two_drivers_meet_the_same_blind_crowd_despite_sensor_noise() {
        let mut cfg = ScenarioConfig::preset("room-10x15-blind").unwrap();
        cfg.lidar.noise_std = 0.03;
        cfg.lidar.dropout = 0.1;
        let crowd_of = |drive: &dyn Fn(&Observation) -> Twist| {
            let mut env = Env::eval(cfg.clone(), 21).unwrap();
            let mut out = vec![];
            while !env.outcome().is_terminal() {
                out.push(
                    env.crowd
                        .pedestrians
                        .iter()
                        .map(|p| (p.position.x.to_bits(), p.position.y.to_bits()))
                        .collect::<Vec<_>>(),
                );
                let cmd = drive(&env.observation());
                env.step(cmd).unwrap();
            }
            out
        };
        let seeking = crowd_of(&seek);
        let spinning = crowd_of(&|_| Twist::new(0.3, 1.5));
        let n = seeking.len().min(spinning.len());
        assert!(n > 10, "{n}");
        assert_eq!(seeking[..n], spinning[..n]);
        // The replayed future is that crowd too.
        let env = Env::eval(cfg.clone(), 21).unwrap();
        let future = env.crowd_future(n as u32).unwrap();
        for (k, row) in seeking[..n].iter().enumerate() {
            let at = future.row(k * future.substeps);
            let bits: Vec<_> = at.iter().map(|p| (p.x.to_bits(), p.y.to_bits())).collect();
            assert_eq!(&bits, row, "step {k}");
        }
        // A seen crowd has no future to replay.
        cfg.pedestrians.robot_visible = true;
        assert!(Env::eval(cfg, 21).unwrap().crowd_future(5).is_none());
    }

    /// With the time-to-collision term on, a robot standing in a blind
    /// walker's path is charged seconds before contact, and one beside the
    /// path is not.
    #[test]
    fn standing_in_a_walkers_path_costs_before_contact() {
        let reward_of_standing = |y: f32, ttc: f32| {
            let mut env = one_pedestrian(
                PedestrianModel::PowerLaw,
                false,
                Pose2::new(5.0, 7.5, 0.0),
                0.0,
            );
            env.cfg.reward.ttc = ttc;
            // 3 m away, walking at 1.2 m/s along y = `y`.
            walk(&mut env, Point2::new(8.0, y), 1.2, Point2::new(1.0, y));
            env.begin();
            let out = env.step(Twist::default()).unwrap();
            assert_eq!(out.outcome, Outcome::Running);
            (out.reward, env.time_to_collision())
        };
        let (in_path, tau) = reward_of_standing(7.5, -0.3);
        assert!(tau > 1.0 && tau < 2.5, "{tau}");
        let (beside, tau_beside) = reward_of_standing(9.5, -0.3);
        assert_eq!(tau_beside, f32::INFINITY);
        let (off, _) = reward_of_standing(7.5, 0.0);
        let time = ScenarioConfig::room_10x15().reward.time;
        assert!((beside - time).abs() < 1e-5, "{beside}");
        assert!((off - time).abs() < 1e-5, "{off}");
        let want = time - 0.3 * (1.0 - tau / 3.0);
        assert!((in_path - want).abs() < 0.02, "{in_path} vs {want}");
        assert!(in_path < time - 0.05, "{in_path}");
    }

    #[test]
    fn a_collision_is_passive_only_after_a_second_at_rest() {
        // The robot stops in a blind walker's path just before contact.
        let mut env = one_pedestrian(
            PedestrianModel::PowerLaw,
            false,
            Pose2::new(5.0, 7.5, 0.0),
            0.3,
        );
        walk(&mut env, Point2::new(6.6, 7.5), 1.3, Point2::new(2.0, 7.5));
        env.begin();
        while !env.outcome().is_terminal() {
            env.step(Twist::default()).unwrap();
        }
        let m = env.metrics();
        assert_eq!(m.outcome, Outcome::Collision, "{m:?}");
        assert!(m.steps < 10, "{m:?}");
        assert!(m.pedestrian_collision && !m.passive_collision, "{m:?}");
    }

    #[test]
    fn nan_command_is_rejected_and_state_kept() {
        let mut env = empty_room_env();
        let before = env.observation();
        assert!(matches!(
            env.step(Twist::new(f32::NAN, 0.0)),
            Err(StepError::Command(_))
        ));
        assert_eq!(env.observation(), before);
    }

    #[test]
    fn times_out() {
        let mut cfg = ScenarioConfig::room_10x15();
        cfg.episode.max_steps = 5;
        let mut env = Env::eval(cfg, 3).unwrap();
        for _ in 0..4 {
            assert_eq!(
                env.step(Twist::default()).unwrap().outcome,
                Outcome::Running
            );
        }
        assert_eq!(
            env.step(Twist::default()).unwrap().outcome,
            Outcome::Timeout
        );
        assert_eq!(env.metrics().steps, 5);
        assert!((env.metrics().time_s - 0.5).abs() < 1e-6);
    }

    fn run_episode(env: &mut Env) -> Vec<Observation> {
        let mut out = vec![env.observation()];
        while !env.outcome().is_terminal() {
            let cmd = seek(out.last().unwrap());
            env.step(cmd).unwrap();
            out.push(env.observation());
        }
        out
    }

    fn bits(obs: &Observation) -> Vec<u32> {
        let mut v = vec![
            obs.pose.x.to_bits(),
            obs.pose.y.to_bits(),
            obs.pose.theta.to_bits(),
            obs.reward.to_bits(),
        ];
        v.extend(obs.scan.ranges().iter().map(|r| r.to_bits()));
        v.extend(
            obs.pedestrians()
                .iter()
                .flat_map(|p| [p.position.x.to_bits(), p.position.y.to_bits()]),
        );
        v
    }

    #[test]
    fn same_seed_same_episode_bit_for_bit() {
        let mut cfg = ScenarioConfig::room_10x15();
        cfg.lidar.noise_std = 0.02;
        cfg.lidar.dropout = 0.05;
        let a = run_episode(&mut Env::eval(cfg.clone(), 11).unwrap());
        let b = run_episode(&mut Env::eval(cfg.clone(), 11).unwrap());
        assert_eq!(a.len(), b.len());
        assert!(a.len() > 10);
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(bits(x), bits(y));
        }
        let c = run_episode(&mut Env::eval(cfg, 12).unwrap());
        assert_ne!(bits(&a[0]), bits(&c[0]));
    }

    #[test]
    fn training_changes_the_start_every_block() {
        let mut cfg = ScenarioConfig::room_10x15();
        cfg.episode.start_change_every = 3;
        let mut env = Env::new(cfg, Mode::Train).unwrap();
        let mut starts = vec![];
        let mut goals = vec![];
        for _ in 0..7 {
            starts.push(env.scenario().start);
            goals.push(env.scenario().goal);
            env.reset().unwrap();
        }
        assert_eq!(starts[0], starts[1]);
        assert_eq!(starts[1], starts[2]);
        assert_ne!(starts[2], starts[3]);
        assert_eq!(starts[3], starts[5]);
        assert_ne!(starts[5], starts[6]);
        assert_ne!(goals[0], goals[1]);
    }

    #[test]
    fn a_mixture_draws_its_scenarios_by_block_and_resumes_where_it_stopped() {
        use common::mixture::MixtureEntry;
        let entries = [
            MixtureEntry {
                name: "room-10x15".into(),
                weight: 1.0,
            },
            MixtureEntry {
                name: "room-25x25-actors".into(),
                weight: 1.0,
            },
        ];
        let mut m = Mixture::resolve(&entries, None, "test").unwrap();
        m = m.map(|c| {
            let mut c = c.clone();
            c.episode.start_change_every = 2;
            c
        });
        let mut env = Env::mixed(m.clone(), 0).unwrap();
        let mut names = Vec::new();
        let mut starts = Vec::new();
        for _ in 0..40 {
            names.push(env.config().name.clone());
            starts.push(env.scenario().start);
            // The room is the entry's: the 25 x 25 m one's starts can lie
            // beyond 10 x 15.
            assert_eq!(
                env.scenario().map.width,
                env.config().room.width,
                "{}",
                env.config().name
            );
            env.reset().unwrap();
        }
        // A block of two episodes shares its entry; both entries appear.
        for pair in names.chunks(2) {
            assert_eq!(pair[0], pair[1]);
        }
        let tens = names.iter().filter(|n| *n == "room-10x15").count();
        assert!((8..=32).contains(&tens), "{names:?}");
        // Resumed at episode 13: what the uninterrupted run met there.
        let mut resumed = Env::mixed(m, 13).unwrap();
        for e in 13..20 {
            assert_eq!(resumed.config().name, names[e], "episode {e}");
            assert_eq!(resumed.scenario().start, starts[e], "episode {e}");
            resumed.reset().unwrap();
        }
    }

    #[test]
    fn eval_mode_walks_its_seed_list() {
        let cfg = ScenarioConfig::room_10x15();
        let mut env = Env::new(cfg.clone(), Mode::Eval(vec![5, 9])).unwrap();
        let first = env.scenario().start;
        env.reset().unwrap();
        assert_eq!(env.scenario().start, Scenario::eval(&cfg, 9).unwrap().start);
        env.reset().unwrap();
        assert_eq!(env.scenario().start, first);
        assert_eq!(env.episode(), 2);
    }

    #[test]
    fn pedestrians_behind_obstacles_are_hidden() {
        let mut cfg = ScenarioConfig::room_10x15();
        cfg.obstacles.count = 0;
        cfg.pedestrians.count = 2;
        let mut env = Env::eval(cfg, 1).unwrap();
        let wall = Obstacle::new(
            ObstacleShape::Box {
                half_extents: Point2::new(0.2, 1.0),
            },
            Pose2::new(5.0, 7.5, 0.0),
        )
        .unwrap();
        place(&mut env, vec![wall], Pose2::new(3.0, 7.5, 0.0));
        env.crowd.pedestrians[0].position = Point2::new(7.0, 7.5); // behind
        env.crowd.pedestrians[1].position = Point2::new(3.0, 10.0); // in view
        env.begin(); // rescan with the pedestrians where they now are
        let obs = env.observation();
        assert_eq!(obs.pedestrian_count, 1);
        assert_eq!(obs.pedestrians()[0].position, Point2::new(3.0, 10.0));

        // One pedestrian wholly behind another is hidden too.
        env.crowd.pedestrians[0].position = Point2::new(3.0, 12.0);
        env.begin();
        assert_eq!(env.observation().pedestrian_count, 1);

        // A 90-degree LiDAR facing +x does not see the one at +y.
        env.cfg.lidar.fov_deg = 90.0;
        env.lidar = Lidar::new(&env.cfg.lidar);
        env.crowd.pedestrians[0].position = Point2::new(4.5, 7.0); // ahead, before the wall
        env.begin();
        let obs = env.observation();
        assert_eq!(obs.pedestrian_count, 1);
        assert_eq!(obs.pedestrians()[0].position, Point2::new(4.5, 7.0));
    }
}
