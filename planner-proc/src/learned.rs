//! The learned planners: a trained policy (TD3's actor or the DQN) run on
//! the encoded observation, alone or fused with the DWA.
//!
//! - [`Policy`]: a policy file loaded for inference; `act` maps an encoded
//!   observation to an action in window coordinates.
//! - [`Policy::rollout`]: the fusion's trajectory (paper Section II.B, as
//!   docs/planners.md reads it). From the robot's pose and velocity, for each
//!   step of the DWA's horizon: move the scan's points into the predicted
//!   pose, encode them with the carrot the global path gives at that pose
//!   and the predicted velocity, ask the policy for an action, map it onto
//!   the dynamic window around the predicted velocity, and advance by the
//!   exact arc. The velocity changes from step to step as the policy
//!   decides, instead of staying at one sample of the window. The DWA then
//!   scores this trajectory with its own G next to its samples
//!   ([`crate::dwa::Dwa::with_policy`]): that is TD3-DWA, or DQN-DWA with
//!   the DQN.
//! - [`PolicyPlanner`]: the policy's action executed directly (pure TD3),
//!   for comparison.

use std::path::Path;

use common::config::RobotConfig;
use common::encoding::{action_to_twist, encode};
use common::graph::Observation;
use common::kinematics::{Point2, Pose2, Twist, VelocityLimits, integrate_arc};
use common::nets::{
    Critic, PlainMlp, PolicyHeader, PolicyKind, PolicyNet, WeightsError,
    policy_with_critic_from_bytes, tensor2,
};
use common::nets::{argmax_rows, join_rows, to_vec};
use common::planner_config::{PathConfig, PlannerConfig};

use crate::explore::Transition;
use crate::global::Route;
use crate::{EpisodeStart, PlanError, Planner};

/// How far beyond a listed pedestrian's radius a scan point still counts
/// as that pedestrian's, m: the LiDAR's range noise and a tracked
/// pedestrian's position error (see [`Policy::rollout`]).
pub const WALKER_MARGIN: f32 = 0.15;

/// A trained policy ready for inference on the CPU.
#[derive(Debug, Clone)]
pub struct Policy {
    pub header: PolicyHeader,
    net: PolicyNet,
    /// A TD3 critic sent along with the actor (the graph's weights), for
    /// the priorities of the actor's transitions.
    critic: Option<Critic>,
    /// The network and the critic in plain arrays: what runs
    /// ([`Policy::burn_outputs`] runs burn, for comparison).
    plain: PlainMlp,
    plain_critic: Option<PlainMlp>,
    device: burn::tensor::Device,
    state: Vec<f32>,
    /// The scan's points that are not on a listed pedestrian, world frame:
    /// walls and obstacles, frozen along a rollout.
    points: Vec<Point2>,
    /// The scan's points on a listed pedestrian (its index, the point,
    /// world frame): they move with it along a rollout.
    walker_points: Vec<(usize, Point2)>,
    /// The observed pedestrians, world frame: position and velocity (for
    /// an encoding that holds them).
    pedestrians: Vec<(Point2, Point2)>,
    /// Whether [`Policy::rollout`] moves the scan points on a listed
    /// pedestrian with it (`dwa.moving_walkers`); off, they stay frozen
    /// with the rest of the scan.
    pub moving_walkers: bool,
    /// Them as the pose being encoded sees them.
    seen: Vec<(Point2, Point2)>,
    /// The encoded observation itself (the rollout's first state), for
    /// [`Policy::values`].
    now: Vec<f32>,
}

impl Policy {
    /// A TD3 policy that always answers `action` (zero last layer, the
    /// action's atanh as its bias): a fixed baseline, and a policy whose
    /// choices tests can predict.
    pub fn constant_bytes(action: [f32; 2]) -> Vec<u8> {
        Self::constant_bytes_for(action, common::encoding::EncodingConfig::default())
    }

    /// [`Policy::constant_bytes`] for the observation encoding `enc`.
    pub fn constant_bytes_for(action: [f32; 2], enc: common::encoding::EncodingConfig) -> Vec<u8> {
        let (header, actor) = Self::constant_actor(action, enc);
        let actor = common::nets::module_to_bytes(&actor).expect("a fresh network encodes");
        common::nets::policy_to_bytes(&header, &actor).expect("its header encodes")
    }

    /// The header and the actor of [`Policy::constant_bytes_for`].
    fn constant_actor(
        action: [f32; 2],
        enc: common::encoding::EncodingConfig,
    ) -> (PolicyHeader, common::nets::Actor) {
        let dev = burn::tensor::Device::flex();
        let mut actor = common::nets::seeded_init(&dev, Some(0), || {
            common::nets::materialize(common::nets::Actor::new(enc.dims(), 8, &dev))
        });
        actor.l3.weight =
            burn::module::Param::from_tensor(burn::tensor::Tensor::zeros([8, 2], &dev));
        let bias = action.map(|a| a.clamp(-0.999, 0.999).atanh());
        actor.l3.bias = Some(burn::module::Param::from_tensor(
            burn::tensor::Tensor::from_data(
                burn::tensor::TensorData::new(bias.to_vec(), [2]),
                &dev,
            ),
        ));
        let header = PolicyHeader {
            kind: PolicyKind::Td3,
            obs_dim: enc.dims(),
            hidden: 8,
            actions: None,
            encoding: enc,
            provenance: "test".into(),
        };
        (header, actor)
    }

    /// [`Policy::constant_bytes`], loaded.
    pub fn constant(action: [f32; 2]) -> Policy {
        Self::from_bytes(&Self::constant_bytes(action)).expect("its own bytes load")
    }

    pub fn from_bytes(bytes: &[u8]) -> Result<Self, WeightsError> {
        let (header, net, critic) = policy_with_critic_from_bytes(bytes)?;
        let plain = match &net {
            PolicyNet::Td3(actor) => PlainMlp::from_actor(actor),
            PolicyNet::Dqn(q, _) => PlainMlp::from_qnet(q),
        };
        if plain.inputs() != header.encoding.dims() || plain.inputs() != header.obs_dim {
            return Err(WeightsError::new(format!(
                "the network takes {} inputs, but its header says obs_dim {} and its encoding gives {}",
                plain.inputs(),
                header.obs_dim,
                header.encoding.dims()
            )));
        }
        if let Some(c) = &critic
            && c.l1.weight.val().dims()[0] != plain.inputs() + common::nets::ACT_DIM
        {
            return Err(WeightsError::new(
                "the critic does not take the actor's observation and action",
            ));
        }
        Ok(Self {
            plain,
            plain_critic: critic.as_ref().map(PlainMlp::from_critic),
            state: vec![0.0; header.encoding.dims()],
            header,
            net,
            critic,
            device: burn::tensor::Device::flex(),
            points: Vec::new(),
            walker_points: Vec::new(),
            pedestrians: Vec::new(),
            moving_walkers: false,
            seen: Vec::new(),
            now: Vec::new(),
        })
    }

    /// Reads a policy file; the error names the file.
    pub fn from_file(path: &Path) -> Result<Self, WeightsError> {
        let bytes = std::fs::read(path)
            .map_err(|e| WeightsError::new(format!("reading {}: {e}", path.display())))?;
        Self::from_bytes(&bytes).map_err(|e| WeightsError::new(format!("{}: {e}", path.display())))
    }

    pub fn kind(&self) -> PolicyKind {
        self.header.kind
    }

    /// The TD errors of `batch` under this policy, `r + discount Q(s',
    /// pi(s')) - Q(s, a)`, with the TD3 critic it carries (none without
    /// one) or the DQN's own Q values (as Ape-X's actors do: their online
    /// copy, no target networks). Their magnitudes are the transitions'
    /// initial priorities.
    pub fn td_errors(&self, batch: &[Transition]) -> Option<Vec<f32>> {
        let n = batch.len();
        let d = self.header.obs_dim;
        if n == 0
            || batch
                .iter()
                .any(|t| t.state.len() != d || t.next.len() != d)
        {
            return None;
        }
        let flat = |f: fn(&Transition) -> &[f32]| -> Vec<f32> {
            batch.iter().flat_map(|t| f(t).iter().copied()).collect()
        };
        let (s, next) = (flat(|t| &t.state), flat(|t| &t.next));
        let (mut q, mut q_next) = (Vec::new(), Vec::new());
        match (&self.net, &self.plain_critic) {
            (PolicyNet::Td3(_), Some(critic)) => {
                let mut a_next = Vec::new();
                self.plain.forward(&next, n, &mut a_next);
                let a: Vec<f32> = batch.iter().flat_map(|t| t.action).collect();
                let mut x = Vec::new();
                join_rows(&s, d, &a, 2, &mut x);
                critic.forward(&x, n, &mut q);
                join_rows(&next, d, &a_next, 2, &mut x);
                critic.forward(&x, n, &mut q_next);
            }
            (PolicyNet::Td3(_), None) => return None,
            (PolicyNet::Dqn(_, grid), _) => {
                let k = grid.len();
                let (mut qs, mut qn) = (Vec::new(), Vec::new());
                self.plain.forward(&s, n, &mut qs);
                self.plain.forward(&next, n, &mut qn);
                q = batch
                    .iter()
                    .enumerate()
                    .map(|(i, t)| qs[i * k + grid.index(t.action)])
                    .collect();
                q_next = qn
                    .chunks(k)
                    .map(|row| row.iter().copied().fold(f32::NEG_INFINITY, f32::max))
                    .collect();
            }
        }
        Some(
            batch
                .iter()
                .zip(q.iter().zip(&q_next))
                .map(|(t, (q, qn))| t.reward + t.discount * qn - q)
                .collect(),
        )
    }

    /// The network's raw outputs for `rows` encoded states (row-major):
    /// the TD3 actor's actions (after tanh) or the DQN's Q values, one row
    /// each, as [`Policy::act`] computes them.
    pub fn outputs(&self, states: &[f32], rows: usize) -> Vec<f32> {
        let mut out = Vec::new();
        self.plain.forward(states, rows, &mut out);
        out
    }

    /// The networks this policy holds, by role: `actor` (TD3) or `q`
    /// (DQN), and `critic` where a TD3 critic came along.
    pub fn networks(&self) -> Vec<(&'static str, &PlainMlp)> {
        let main = match self.net {
            PolicyNet::Td3(_) => "actor",
            PolicyNet::Dqn(..) => "q",
        };
        let mut v = vec![(main, &self.plain)];
        v.extend(self.plain_critic.as_ref().map(|c| ("critic", c)));
        v
    }

    /// Whether [`Policy::values`] can answer: a TD3 policy that carries
    /// its critic (the graph's weights), or a DQN.
    pub fn has_values(&self) -> bool {
        matches!(self.net, PolicyNet::Dqn(..)) || self.plain_critic.is_some()
    }

    /// The learned values of `actions` (window coordinates) in the state
    /// the last [`Policy::rollout`] started from: the TD3 critic's Q(s, a),
    /// or the DQN's Q of the grid action nearest each. `None` without a
    /// critic or before a rollout.
    pub fn values(&self, actions: &[[f32; 2]]) -> Option<Vec<f32>> {
        let d = self.header.obs_dim;
        if self.now.len() != d {
            return None;
        }
        let n = actions.len();
        match (&self.net, &self.plain_critic) {
            (PolicyNet::Td3(_), Some(critic)) => {
                let states: Vec<f32> = (0..n).flat_map(|_| self.now.iter().copied()).collect();
                let a: Vec<f32> = actions.iter().flatten().copied().collect();
                let (mut x, mut q) = (Vec::new(), Vec::new());
                join_rows(&states, d, &a, 2, &mut x);
                critic.forward(&x, n, &mut q);
                Some(q)
            }
            (PolicyNet::Td3(_), None) => None,
            (PolicyNet::Dqn(_, grid), _) => {
                let mut q = Vec::new();
                self.plain.forward(&self.now, 1, &mut q);
                Some(actions.iter().map(|&a| q[grid.index(a)]).collect())
            }
        }
    }

    /// The action for an encoded observation, in window coordinates.
    pub fn act(&self, state: &[f32]) -> [f32; 2] {
        let mut out = Vec::with_capacity(self.plain.outputs());
        self.plain.forward(state, 1, &mut out);
        match &self.net {
            PolicyNet::Td3(_) => [out[0], out[1]],
            PolicyNet::Dqn(_, grid) => grid.action(argmax_rows(&out, out.len())[0]),
        }
    }

    /// The network's raw outputs for the `rows` encoded states in `states`
    /// through burn, which trains it, and through the plain arrays
    /// [`Policy::act`] runs; with the TD3 critic's, on the states with
    /// `actions`, where the policy carries one. For tests and benchmarks.
    pub fn burn_and_plain(
        &self,
        states: &[f32],
        actions: &[f32],
        rows: usize,
    ) -> [(Vec<f32>, Vec<f32>); 2] {
        let d = self.header.obs_dim;
        let x = tensor2(states, rows, d, &self.device);
        let burn = match &self.net {
            PolicyNet::Td3(actor) => to_vec(actor.forward(x.clone())),
            PolicyNet::Dqn(q, _) => to_vec(q.forward(x.clone())),
        };
        let mut plain = Vec::new();
        self.plain.forward(states, rows, &mut plain);
        let critic = match (&self.critic, &self.plain_critic) {
            (Some(c), Some(p)) => {
                let a = tensor2(actions, rows, 2, &self.device);
                let mut joined = Vec::new();
                join_rows(states, d, actions, 2, &mut joined);
                let mut out = Vec::new();
                p.forward(&joined, rows, &mut out);
                (to_vec(c.forward(x, a)), out)
            }
            _ => (Vec::new(), Vec::new()),
        };
        [(burn, plain), critic]
    }

    /// Takes in `obs`'s scan points and pedestrians (world frame). With
    /// `moving_walkers` and an encoding that lists pedestrians, a scan point within a listed
    /// pedestrian's radius plus [`WALKER_MARGIN`] of its centre is that
    /// pedestrian's: along a rollout it moves with it, so that each
    /// pedestrian appears once at every step, in the scan and in the list
    /// at the same place, as the training observations show it (a frozen
    /// scan would leave a phantom where it stood at t = 0).
    fn observe(&mut self, obs: &Observation) {
        self.points.clear();
        self.walker_points.clear();
        self.pedestrians.clear();
        let listed = obs.pedestrians();
        if self.header.encoding.pedestrians > 0 {
            self.pedestrians
                .extend(listed.iter().map(|p| (p.position, p.velocity)));
        }
        for p in obs.scan.points().map(|p| obs.pose.to_world(p)) {
            let on = (self.moving_walkers && !self.pedestrians.is_empty())
                .then(|| {
                    listed
                        .iter()
                        .enumerate()
                        .map(|(j, q)| (j, p.distance(q.position) - q.radius.max(0.0)))
                        .filter(|&(_, gap)| gap <= WALKER_MARGIN)
                        .min_by(|a, b| a.1.total_cmp(&b.1))
                })
                .flatten();
            match on {
                Some((j, _)) => self.walker_points.push((j, p)),
                None => self.points.push(p),
            }
        }
    }

    /// The command the policy gives at `pose` (world frame) moving at
    /// `velocity`, `ahead` seconds after the observation: seeing its
    /// points (world frame) where they were and its pedestrians moved on
    /// at their velocities, steering for `carrot` (world frame), with the
    /// window of `control_dt`.
    #[allow(clippy::too_many_arguments)]
    fn command_at(
        &mut self,
        limits: &VelocityLimits,
        range_max: f32,
        pose: Pose2,
        velocity: Twist,
        carrot: Point2,
        control_dt: f32,
        ahead: f32,
    ) -> Twist {
        let mut state = std::mem::take(&mut self.state);
        let (s, c) = pose.theta.sin_cos();
        self.seen.clear();
        self.seen.extend(self.pedestrians.iter().map(|(p, v)| {
            let at = Point2::new(p.x + v.x * ahead, p.y + v.y * ahead);
            (
                pose.to_local(at),
                Point2::new(c * v.x + s * v.y, -s * v.x + c * v.y),
            )
        }));
        let pedestrians = &self.pedestrians;
        let moved = self.walker_points.iter().map(|&(j, p)| {
            let v = pedestrians[j].1;
            Point2::new(p.x + v.x * ahead, p.y + v.y * ahead)
        });
        encode(
            &self.header.encoding,
            limits,
            self.points
                .iter()
                .copied()
                .chain(moved)
                .map(|p| pose.to_local(p)),
            range_max,
            velocity,
            pose.to_local(carrot),
            &self.seen,
            &mut state,
        );
        let a = self.act(&state);
        self.state = state;
        action_to_twist(a, &limits.window(velocity, control_dt))
    }

    /// The policy's trajectory over `steps` steps of `step_s` from the
    /// observed pose and velocity: the commands and the poses after each,
    /// in the robot frame. `carrot` gives the carrot for a world position
    /// (the global path's, as in training).
    #[allow(clippy::too_many_arguments)]
    pub fn rollout(
        &mut self,
        obs: &Observation,
        limits: &VelocityLimits,
        carrot: impl Fn(Point2) -> Point2,
        control_dt: f32,
        step_s: f32,
        steps: usize,
        commands: &mut Vec<Twist>,
        poses: &mut Vec<Pose2>,
    ) {
        commands.clear();
        poses.clear();
        self.observe(obs);
        let mut world = obs.pose;
        let mut velocity = if obs.velocity.is_finite() {
            obs.velocity
        } else {
            Twist::default()
        };
        for k in 0..steps {
            let t = self.command_at(
                limits,
                obs.scan.range_max,
                world,
                velocity,
                carrot(world.position()),
                control_dt,
                k as f32 * step_s,
            );
            if k == 0 {
                self.now.clone_from(&self.state);
            }
            world = integrate_arc(world, t, step_s);
            velocity = t;
            commands.push(t);
            let local = obs.pose.to_local(world.position());
            poses.push(Pose2::new(
                local.x,
                local.y,
                common::kinematics::wrap_angle(world.theta - obs.pose.theta),
            ));
        }
    }
}

/// The policy's action executed directly: pure TD3 (or pure DQN).
#[derive(Debug, Clone)]
pub struct PolicyPlanner {
    pub policy: Policy,
    pub path_cfg: PathConfig,
    pub radius: f32,
    pub limits: VelocityLimits,
    pub control_dt: f32,
    route: Option<Route>,
}

impl PolicyPlanner {
    pub fn new(robot: &RobotConfig, control_dt: f32, cfg: &PlannerConfig, policy: Policy) -> Self {
        Self {
            policy,
            path_cfg: cfg.path.clone(),
            radius: robot.radius,
            limits: robot.limits(),
            control_dt,
            route: None,
        }
    }
}

impl Planner for PolicyPlanner {
    fn name(&self) -> &str {
        self.policy.kind().as_str()
    }

    fn reset(&mut self, episode: &EpisodeStart) -> Result<(), PlanError> {
        self.route = None;
        self.route = Some(Route::for_episode(episode, self.radius, &self.path_cfg)?);
        Ok(())
    }

    fn plan(&mut self, obs: &Observation) -> Twist {
        let carrot = self
            .route
            .as_ref()
            .map_or(obs.goal, |r| r.carrot(obs.pose.position()));
        self.policy.observe(obs);
        let velocity = if obs.velocity.is_finite() {
            obs.velocity
        } else {
            Twist::default()
        };
        self.policy.command_at(
            &self.limits,
            obs.scan.range_max,
            obs.pose,
            velocity,
            carrot,
            self.control_dt,
            0.0,
        )
    }
    fn route(&self) -> Option<&Route> {
        self.route.as_ref()
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::dwa::Dwa;
    use crate::testing::{corridor, obs};
    use crate::{CandidateKind, Deliberation};
    use common::encoding::EncodingConfig;
    use common::nets::{Actor, Critic, materialize, module_to_bytes, policy_to_bytes, seeded_init};

    pub fn constant_policy(action: [f32; 2]) -> Policy {
        Policy::constant(action)
    }

    #[test]
    fn the_rollout_moves_the_pedestrians_it_encodes() {
        let enc = EncodingConfig {
            pedestrians: 1,
            ..EncodingConfig::default()
        };
        let mut policy = Policy::from_bytes(&Policy::constant_bytes_for([0.5, 0.0], enc)).unwrap();
        let mut o = obs(Twist::new(0.5, 0.0), Point2::new(6.0, 0.0), &corridor(3.0));
        o.pedestrian_count = 1;
        o.pedestrians[0].position = Point2::new(3.0, -1.0);
        o.pedestrians[0].velocity = Point2::new(0.0, 0.5);
        o.pedestrians[0].radius = 0.25;
        let (mut commands, mut poses) = (Vec::new(), Vec::new());
        let steps = 10;
        policy.rollout(
            &o,
            &robot().limits(),
            |_| Point2::new(6.0, 0.0),
            0.1,
            0.1,
            steps,
            &mut commands,
            &mut poses,
        );
        // The last command was asked at the pose after 9 steps, the
        // pedestrian 0.9 s on: 0.45 m further along +y, in that pose's frame.
        let at = poses[steps - 2];
        let expected = at.to_local(Point2::new(3.0, -1.0 + 0.5 * 0.9));
        let (p, v) = policy.seen[0];
        assert!(p.distance(expected) < 1e-4, "{p:?} vs {expected:?}");
        assert!(v.distance(Point2::new(0.0, 0.5)) < 0.05, "{v:?}");
        // The state it saw carries them: present, at that place.
        let tail = &policy.state[41..];
        assert_eq!(tail[4], 1.0);
        assert!((tail[0] - expected.x / 5.0).abs() < 1e-4);
    }

    /// Along the rollout a walker appears once per step: its scan points
    /// move with its listed track, and the place it stood at t = 0 reads
    /// as what lies behind it (here nothing within range), not as a
    /// second, frozen walker.
    #[test]
    fn a_walker_appears_once_at_every_step_of_the_rollout() {
        let enc = EncodingConfig {
            pedestrians: 1,
            ..EncodingConfig::default()
        };
        // Standing still: the lowest speed of the window around rest.
        let mut policy =
            Policy::from_bytes(&Policy::constant_bytes_for([-1.0, 0.0], enc.clone())).unwrap();
        policy.moving_walkers = true;
        let (c, r, v) = (Point2::new(2.0, -1.2), 0.25f32, Point2::new(0.0, 1.5));
        let walker = move |a: f32| {
            let d = Point2::new(a.cos(), a.sin());
            let b = d.x * c.x + d.y * c.y;
            let disc = b * b - (c.x * c.x + c.y * c.y - r * r);
            (disc >= 0.0 && b > 0.0).then(|| b - disc.sqrt())
        };
        let wall = corridor(3.0);
        let scene = move |a: f32| walker(a).map_or(wall(a), |t| t.min(wall(a)));
        let mut o = obs(Twist::default(), Point2::new(6.0, 0.0), &scene);
        o.pedestrian_count = 1;
        o.pedestrians[0].position = c;
        o.pedestrians[0].velocity = v;
        o.pedestrians[0].radius = r;
        let sector = |p: Point2| {
            let width = std::f32::consts::TAU / enc.sectors as f32;
            ((p.y.atan2(p.x) + std::f32::consts::PI) / width) as usize
        };
        let (mut commands, mut poses) = (Vec::new(), Vec::new());
        let mut checked = 0;
        for steps in 1..=10usize {
            policy.rollout(
                &o,
                &robot().limits(),
                |_| Point2::new(6.0, 0.0),
                0.1,
                0.1,
                steps,
                &mut commands,
                &mut poses,
            );
            // The last command was asked at this pose, this far ahead.
            let at = if steps == 1 {
                Pose2::default()
            } else {
                poses[steps - 2]
            };
            assert!(
                at.position().distance(Point2::default()) < 1e-3,
                "standing: {at:?}"
            );
            let ahead = (steps - 1) as f32 * 0.1;
            let moved = at.to_local(Point2::new(c.x + v.x * ahead, c.y + v.y * ahead));
            let stood = at.to_local(c);
            let state = &policy.state;
            let near = (moved.distance(Point2::default()) - r) / enc.scan_range;
            assert!(
                (state[sector(moved)] - near).abs() < 0.05,
                "step {steps}: {} where the walker is, want {near}",
                state[sector(moved)]
            );
            if sector(moved) >= sector(stood) + 2 {
                assert_eq!(
                    state[sector(stood)],
                    1.0,
                    "step {steps}: a phantom where the walker stood"
                );
                checked += 1;
            }
        }
        assert!(checked >= 3, "{checked}");
        // Off (the default), the scan stays as observed: the phantom.
        policy.moving_walkers = false;
        policy.rollout(
            &o,
            &robot().limits(),
            |_| Point2::new(6.0, 0.0),
            0.1,
            0.1,
            10,
            &mut commands,
            &mut poses,
        );
        let stood = poses[8].to_local(c);
        assert!(
            policy.state[sector(stood)] < 0.8,
            "{}",
            policy.state[sector(stood)]
        );
    }

    fn robot() -> RobotConfig {
        RobotConfig::default()
    }

    fn transitions(d: usize) -> Vec<Transition> {
        (0..5)
            .map(|i| {
                let x = |k: usize| ((i * 31 + k * 7) % 13) as f32 / 13.0;
                Transition {
                    state: (0..d).map(x).collect(),
                    action: [x(d) * 2.0 - 1.0, x(d + 1) * 2.0 - 1.0],
                    reward: i as f32 * 0.5 - 1.0,
                    next: (0..d).map(|k| x(k + 3)).collect(),
                    discount: if i == 4 { 0.0 } else { 0.97 },
                }
            })
            .collect()
    }

    #[test]
    fn td_errors_use_the_critic_sent_along_with_the_actor() {
        let dev = burn::tensor::Device::flex();
        let enc = EncodingConfig::default();
        let d = enc.dims();
        let actor = seeded_init(&dev, Some(1), || materialize(Actor::new(d, 8, &dev)));
        let critic = seeded_init(&dev, Some(2), || materialize(Critic::new(d, 8, &dev)));
        let header = PolicyHeader {
            kind: PolicyKind::Td3,
            obs_dim: d,
            hidden: 8,
            actions: None,
            encoding: enc,
            provenance: "test".into(),
        };
        let a = module_to_bytes(&actor).unwrap();
        let c = module_to_bytes(&critic).unwrap();
        let batch = transitions(d);
        // Without a critic there is nothing to compute them with.
        let plain = Policy::from_bytes(&policy_to_bytes(&header, &a).unwrap()).unwrap();
        assert!(plain.td_errors(&batch).is_none());
        let p = Policy::from_bytes(
            &common::nets::policy_with_critic_to_bytes(&header, &a, Some(&c)).unwrap(),
        )
        .unwrap();
        let td = p.td_errors(&batch).unwrap();
        for (t, e) in batch.iter().zip(&td) {
            let row = |v: &[f32], k| tensor2(v, 1, k, &dev);
            let q = to_vec(critic.forward(row(&t.state, d), row(&t.action, 2)))[0];
            let a_next = actor.forward(row(&t.next, d));
            let q_next = to_vec(critic.forward(row(&t.next, d), a_next))[0];
            let want = t.reward + t.discount * q_next - q;
            assert!((e - want).abs() < 1e-5, "{e} against {want}");
        }
    }

    #[test]
    fn td_errors_of_a_dqn_take_the_best_next_action() {
        let dev = burn::tensor::Device::flex();
        let enc = EncodingConfig::default();
        let d = enc.dims();
        let grid = common::encoding::ActionGrid { n_v: 3, n_w: 3 };
        let net = seeded_init(&dev, Some(3), || {
            materialize(common::nets::QNet::new(d, 8, grid.len(), &dev))
        });
        let header = PolicyHeader {
            kind: PolicyKind::Dqn,
            obs_dim: d,
            hidden: 8,
            actions: Some(grid),
            encoding: enc,
            provenance: "test".into(),
        };
        let p =
            Policy::from_bytes(&policy_to_bytes(&header, &module_to_bytes(&net).unwrap()).unwrap())
                .unwrap();
        let mut batch = transitions(d);
        for t in &mut batch {
            t.action = grid.action(grid.index(t.action));
        }
        let td = p.td_errors(&batch).unwrap();
        for (t, e) in batch.iter().zip(&td) {
            let q = to_vec(net.forward(tensor2(&t.state, 1, d, &dev)));
            let qn = to_vec(net.forward(tensor2(&t.next, 1, d, &dev)));
            let best = qn.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let want = t.reward + t.discount * best - q[grid.index(t.action)];
            assert!((e - want).abs() < 1e-5, "{e} against {want}");
        }
    }

    #[test]
    fn the_trajectory_changes_velocity_step_by_step_within_the_window() {
        let mut p = constant_policy([1.0, 1.0]);
        let o = obs(Twist::new(0.2, 0.0), Point2::new(5.0, 0.0), &corridor(3.0));
        let limits = robot().limits();
        let (mut cmds, mut poses) = (vec![], vec![]);
        p.rollout(&o, &limits, |_| o.goal, 0.1, 0.1, 20, &mut cmds, &mut poses);
        assert_eq!((cmds.len(), poses.len()), (20, 20));
        // Full acceleration every step: 0.45, 0.7, 0.95, 1.2, then v_max.
        let v: Vec<f32> = cmds.iter().map(|t| t.v).collect();
        for (k, want) in [0.45, 0.7, 0.95, 1.2, 1.2].into_iter().enumerate() {
            assert!((v[k] - want).abs() < 1e-3, "{v:?}");
        }
        assert!((cmds[0].w - 0.32).abs() < 1e-3 && (cmds[5].w - 1.57).abs() < 1e-3);
        let mut prev = o.velocity;
        let mut pose = Pose2::default();
        for (t, q) in cmds.iter().zip(&poses) {
            assert!(limits.window(prev, 0.1).contains(*t), "{t:?} from {prev:?}");
            pose = integrate_arc(pose, *t, 0.1);
            assert!((pose.x - q.x).abs() < 1e-4 && (pose.y - q.y).abs() < 1e-4);
            prev = *t;
        }
    }

    #[test]
    fn the_learned_trajectory_competes_under_g() {
        // Cruising down a clear corridor, a policy that holds the speed and
        // goes straight proposes the best trajectory there is.
        let mut p = Dwa::with_policy(
            &robot(),
            0.1,
            &PlannerConfig::default(),
            constant_policy([1.0, 0.0]),
        );
        assert_eq!(p.name(), "td3-dwa");
        let mut d = Deliberation::default();
        let o = obs(Twist::new(1.2, 0.0), Point2::new(9.0, 0.0), &corridor(1.5));
        let cmd = p.plan_explained(&o, &mut d);
        assert_eq!(d.candidates.len(), 401);
        let learned: Vec<_> = d
            .candidates
            .iter()
            .enumerate()
            .filter(|(_, c)| c.kind == CandidateKind::Learned)
            .collect();
        assert_eq!(learned.len(), 1);
        let (i, c) = learned[0];
        assert!(c.admissible && c.poses.len() == 20);
        let min = d
            .candidates
            .iter()
            .map(|c| c.cost)
            .fold(f32::INFINITY, f32::min);
        assert_eq!(d.candidates[d.chosen.unwrap()].cost, min);
        assert!(c.cost <= min + 1e-6, "learned {} vs best {min}", c.cost);
        assert_eq!(d.chosen, Some(i));
        assert_eq!(cmd, c.twist);
    }

    /// A slow policy loses to the samples under plain G; with
    /// `learned_bonus` above G's whole range it is executed while it is
    /// admissible, and still not when it is not.
    #[test]
    fn the_learned_bonus_prefers_an_admissible_learned_trajectory() {
        let o = obs(Twist::new(0.6, 0.0), Point2::new(9.0, 0.0), &corridor(1.5));
        let with = |bonus: f32| {
            let mut cfg = PlannerConfig::default();
            cfg.dwa.learned_bonus = bonus;
            Dwa::with_policy(&robot(), 0.1, &cfg, constant_policy([-0.8, 0.6]))
        };
        let mut plain = with(0.0);
        let mut d = Deliberation::default();
        plain.plan_explained(&o, &mut d);
        assert_eq!(d.candidates[d.chosen.unwrap()].kind, CandidateKind::Sampled);
        assert_eq!(plain.learned_chosen(), Some(false));

        let mut biased = with(3.0);
        let cmd = biased.plan_explained(&o, &mut d);
        let chosen = &d.candidates[d.chosen.unwrap()];
        assert_eq!(chosen.kind, CandidateKind::Learned);
        assert_eq!(cmd, chosen.twist);
        assert_eq!(biased.learned_chosen(), Some(true));

        // Into a wall 1 m ahead at full speed: not admissible, bonus or not.
        let wall = |a: f32| {
            let c = a.cos();
            if c > 1e-3 { (1.0 / c).min(10.0) } else { 10.0 }
        };
        let mut cfg = PlannerConfig::default();
        cfg.dwa.learned_bonus = 3.0;
        let mut p = Dwa::with_policy(&robot(), 0.1, &cfg, constant_policy([1.0, 0.0]));
        p.plan_explained(
            &obs(Twist::new(0.3, 0.0), Point2::new(5.0, 0.0), &wall),
            &mut d,
        );
        assert_eq!(d.candidates[d.chosen.unwrap()].kind, CandidateKind::Sampled);
    }

    /// A TD3 policy of constant action `action` whose critic says
    /// Q(s, a) = 1 - a[0]: the slower the better, whatever the state.
    pub(crate) fn policy_valuing_slowness(action: [f32; 2]) -> Policy {
        use burn::module::Param;
        use burn::tensor::{Tensor, TensorData};
        let dev = burn::tensor::Device::flex();
        let enc = EncodingConfig::default();
        let d = enc.dims();
        let h = 8;
        let mut critic = seeded_init(&dev, Some(3), || materialize(Critic::new(d, h, &dev)));
        let matrix = |rows: usize, cols: usize, at: &[(usize, usize, f32)]| {
            let mut w = vec![0.0f32; rows * cols];
            for &(r, c, x) in at {
                w[r * cols + c] = x;
            }
            Param::from_tensor(Tensor::from_data(TensorData::new(w, [rows, cols]), &dev))
        };
        let vector = |n: usize, first: f32| {
            let mut b = vec![0.0f32; n];
            b[0] = first;
            Param::from_tensor(Tensor::from_data(TensorData::new(b, [n]), &dev))
        };
        // Hidden unit 0 = relu(1 - a[0]), carried through; the rest zero.
        critic.l1.weight = matrix(d + 2, h, &[(d, 0, -1.0)]);
        critic.l1.bias = Some(vector(h, 1.0));
        critic.l2.weight = matrix(h, h, &[(0, 0, 1.0)]);
        critic.l2.bias = Some(vector(h, 0.0));
        critic.l3.weight = matrix(h, 1, &[(0, 0, 1.0)]);
        critic.l3.bias = Some(vector(1, 0.0));
        let (header, actor) = Policy::constant_actor(action, enc);
        let actor = module_to_bytes(&actor).unwrap();
        let critic = module_to_bytes(&critic).unwrap();
        Policy::from_bytes(
            &common::nets::policy_with_critic_to_bytes(&header, &actor, Some(&critic)).unwrap(),
        )
        .unwrap()
    }

    /// Value-aware fusion: with a heavy `value_weight` the candidate of
    /// the highest learned value among the cheapest ones under G is
    /// executed; without a critic, or with weight 0, G's choice stands.
    #[test]
    fn value_aware_fusion_takes_the_candidate_the_critic_values_most() {
        // An open corridor, the goal ahead: G drives on as fast as it can.
        let o = obs(Twist::new(0.4, 0.0), Point2::new(6.0, 0.0), &corridor(3.0));
        let with = |weight: f32, policy: Policy| {
            let mut cfg = PlannerConfig::default();
            cfg.dwa.value_weight = weight;
            cfg.dwa.value_candidates = 1000;
            Dwa::with_policy(&robot(), 0.1, &cfg, policy)
        };
        let p = policy_valuing_slowness([-0.5, 0.0]);
        assert_eq!(p.values(&[[0.0, 0.0]]), None, "before a rollout");
        let mut d = Deliberation::default();
        let g = with(0.0, p.clone()).plan_explained(&o, &mut d);
        let slowest = d
            .candidates
            .iter()
            .filter(|c| c.admissible)
            .map(|c| c.twist.v)
            .fold(f32::INFINITY, f32::min);
        assert!(
            g.v > slowest + 0.1,
            "G alone does not take the slowest: {g:?}"
        );
        let valued = with(100.0, p).plan_explained(&o, &mut d);
        assert!(
            (valued.v - slowest).abs() < 1e-6,
            "{valued:?}, slowest {slowest}"
        );
        // A TD3 policy without its critic: G's choice.
        let plain = with(100.0, Policy::constant([-0.5, 0.0])).plan_explained(&o, &mut d);
        assert_eq!(plain, g);
    }

    #[test]
    fn a_learned_trajectory_into_a_wall_is_not_admissible() {
        // A wall 1 m ahead; the policy insists on full speed straight on.
        let wall = |a: f32| {
            let c = a.cos();
            if c > 1e-3 { (1.0 / c).min(10.0) } else { 10.0 }
        };
        let mut p = Dwa::with_policy(
            &robot(),
            0.1,
            &PlannerConfig::default(),
            constant_policy([1.0, 0.0]),
        );
        let mut d = Deliberation::default();
        let cmd = p.plan_explained(
            &obs(Twist::new(0.3, 0.0), Point2::new(5.0, 0.0), &wall),
            &mut d,
        );
        let c = d
            .candidates
            .iter()
            .find(|c| c.kind == CandidateKind::Learned)
            .unwrap();
        assert!(!c.admissible && c.cost.is_infinite());
        let chosen = &d.candidates[d.chosen.unwrap()];
        assert_eq!(chosen.kind, CandidateKind::Sampled);
        assert_eq!(cmd, chosen.twist);
        assert!(chosen.poses.iter().all(|q| 1.0 - q.x >= 0.25 - 1e-4));
    }

    #[test]
    fn a_constant_trajectory_scores_as_the_sample() {
        // The same constant command, as a sample and as a trajectory,
        // measures the same.
        let mut p = Dwa::new(&robot(), 0.1, &PlannerConfig::default());
        let o = obs(Twist::new(0.6, 0.3), Point2::new(4.0, 2.0), &corridor(1.2));
        let now = p.sense(&o);
        let mut path = vec![];
        p.path_ahead(&o, &mut path);
        for t in [
            Twist::new(0.6, 0.3),
            Twist::new(0.8, -0.5),
            Twist::new(0.0, 1.0),
        ] {
            let s = p.evaluate_sample(t, now, &path);
            let mut poses = vec![];
            p.rollout(t, |q| poses.push(q));
            let tr = p.evaluate_trajectory(&vec![t; poses.len()], &poses, now, &path);
            assert_eq!(s.admissible, tr.admissible, "{t:?}");
            assert!((s.min_clearance - tr.min_clearance).abs() < 1e-4, "{t:?}");
            assert!((s.heading - tr.heading).abs() < 1e-4, "{t:?} {s:?} {tr:?}");
            assert!(
                (s.free_length - tr.free_length).abs() <= 0.1 + 1e-4,
                "{t:?} {s:?} {tr:?}"
            );
            assert!((s.speed - tr.speed).abs() < 1e-6);
        }
    }

    #[test]
    fn pure_td3_executes_the_action_in_the_window() {
        let mut p = PolicyPlanner::new(
            &robot(),
            0.1,
            &PlannerConfig::default(),
            constant_policy([1.0, -1.0]),
        );
        assert_eq!(p.name(), "td3");
        let cmd = p.plan(&obs(
            Twist::new(0.5, 0.0),
            Point2::new(3.0, 0.0),
            &corridor(2.0),
        ));
        assert!(
            (cmd.v - 0.75).abs() < 1e-3 && (cmd.w + 0.32).abs() < 1e-3,
            "{cmd:?}"
        );
        let cmd = p.plan(&obs(
            Twist::new(f32::NAN, 0.0),
            Point2::new(3.0, 0.0),
            &corridor(2.0),
        ));
        assert!(cmd.is_finite() && cmd.v <= 0.25 + 1e-6);
    }

    /// The plain arrays the planners and actors run give burn's outputs
    /// bit for bit (the same `gemm` call, then elementwise bias, ReLU and
    /// tanh), so switching them changed no planner's choice: for both
    /// shipped policies and a graph's 128-wide actor with its critic, at
    /// one observation and at an actor's batch of 32.
    #[test]
    fn the_plain_forward_pass_is_burns_bit_for_bit() {
        let dev = burn::tensor::Device::flex();
        let enc = EncodingConfig::default();
        let d = enc.dims();
        let actor = seeded_init(&dev, Some(4), || materialize(Actor::new(d, 128, &dev)));
        let critic = seeded_init(&dev, Some(5), || materialize(Critic::new(d, 128, &dev)));
        let header = PolicyHeader {
            kind: PolicyKind::Td3,
            obs_dim: d,
            hidden: 128,
            actions: None,
            encoding: enc,
            provenance: "test".into(),
        };
        let graph = common::nets::policy_with_critic_to_bytes(
            &header,
            &module_to_bytes(&actor).unwrap(),
            Some(&module_to_bytes(&critic).unwrap()),
        )
        .unwrap();
        let policies = [
            Policy::from_bytes(include_bytes!("../../weights/td3.policy")).unwrap(),
            Policy::from_bytes(include_bytes!("../../weights/dqn.policy")).unwrap(),
            Policy::from_bytes(&graph).unwrap(),
        ];
        let mut seed = 12345u64;
        let mut uniform = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed % 20_001) as f32 / 10_000.0 - 1.0
        };
        let mut compared = 0;
        for p in &policies {
            let d = p.header.obs_dim;
            for rows in [1, 32] {
                for _ in 0..20 {
                    let states: Vec<f32> = (0..rows * d).map(|_| uniform()).collect();
                    let actions: Vec<f32> = (0..rows * 2).map(|_| uniform()).collect();
                    for (burn, plain) in p.burn_and_plain(&states, &actions, rows) {
                        assert_eq!(burn.len(), plain.len());
                        for (b, q) in burn.iter().zip(&plain) {
                            assert_eq!(b.to_bits(), q.to_bits(), "{b} against {q}");
                        }
                        compared += burn.len();
                    }
                }
            }
        }
        // The actors', the DQN's and the critic's outputs were all there.
        assert!(compared > 20 * 33 * (2 + 2 + 25 + 1), "{compared}");
    }

    #[test]
    fn a_damaged_policy_file_is_an_error_naming_it() {
        let e = Policy::from_file(Path::new("/nonexistent/td3.policy")).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/td3.policy"));
        assert!(Policy::from_bytes(b"td3-dwa policy 1\n3\nabc").is_err());
    }
}
