//! The simulator as a library: one evaluation episode of a scenario,
//! driven by a few lines of control, without any process or planner
//! crate.
//!
//! ```sh
//! cargo run --release -p td3dwa-examples --example simulator                  # room-10x15, seed 0
//! cargo run --release -p td3dwa-examples --example simulator -- crowd-10x15 7
//! ```
//!
//! `Env::eval(scenario, seed)` builds the seed's layout, crowd and start;
//! `Env::step(twist)` moves the robot (within its velocity and
//! acceleration limits), then the pedestrians, checks for contact, the goal
//! and the time limit, and scans; `Env::observation()` is what a planner
//! sees; `Env::metrics()` is what the benchmark scores.
//!
//! The control below only reacts to the scan in front: it often stops
//! short and times out where a planner with a path would not (seed 4 of
//! room-10x15 reaches the goal, seed 0 does not). It is here to show the
//! simulator's interface, not to drive well.

use common::graph::Outcome;
use common::kinematics::{Twist, wrap_angle};
use sim_proc::env::Env;

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let scenario = args.next().unwrap_or_else(|| "room-10x15".into());
    let seed: u64 = match args.next() {
        Some(s) => s
            .parse()
            .map_err(|_| anyhow::anyhow!("seed: expected an integer, found {s:?}"))?,
        None => 0,
    };
    let cfg = common::config::ScenarioConfig::resolve(&scenario)?;
    let (v_max, w_max) = (cfg.robot.v_max, cfg.robot.w_max);
    let steps_per_s = (1.0 / cfg.episode.dt).round() as u32;
    let mut env = Env::eval(cfg, seed)?;
    let obs = env.observation();
    println!(
        "{scenario}, seed {seed}: start ({:.2}, {:.2}), goal ({:.2}, {:.2}), {} pedestrians in sight, {} beams",
        obs.pose.x, obs.pose.y, obs.goal.x, obs.goal.y, obs.pedestrian_count, obs.scan.len
    );
    let mut outcome = Outcome::Running;
    while outcome == Outcome::Running {
        let obs = env.observation();
        // Turn towards the goal and drive while it is roughly ahead and
        // the nearest return in front is more than 0.8 m off (and nothing
        // on either side is within 0.4 m); when
        // blocked, turn towards the side with more room.
        let (dx, dy) = (obs.goal.x - obs.pose.x, obs.goal.y - obs.pose.y);
        let bearing = wrap_angle(dy.atan2(dx) - obs.pose.theta);
        // The nearest return between two bearings (the robot's frame).
        let within = |lo: f32, hi: f32| {
            (0..obs.scan.len as usize)
                .filter(|&i| (lo..hi).contains(&wrap_angle(obs.scan.angle(i))))
                .map(|i| obs.scan.ranges[i])
                .fold(f32::INFINITY, f32::min)
        };
        let front = within(-0.4, 0.4);
        let (v, w) = if front > 0.8 && within(-1.6, 1.6) > 0.4 {
            let v = if bearing.abs() < 0.5 {
                v_max * (front / 2.0).min(1.0)
            } else {
                0.0
            };
            (v, 1.5 * bearing)
        } else if within(0.4, 1.6) > within(-1.6, -0.4) {
            (0.0, w_max)
        } else {
            (0.0, -w_max)
        };
        let step = env.step(Twist {
            v,
            w: w.clamp(-w_max, w_max),
        })?;
        outcome = step.outcome;
        let obs = env.observation();
        if obs.step % steps_per_s == 0 || outcome != Outcome::Running {
            println!(
                "t {:5.1} s  pose ({:5.2}, {:5.2}, {:5.2})  v {:4.2}  front {:5.2} m  reward {:6.3}",
                obs.step as f32 / steps_per_s as f32,
                obs.pose.x,
                obs.pose.y,
                obs.pose.theta,
                step.applied.v,
                front,
                step.reward
            );
        }
    }
    let m = env.metrics();
    println!(
        "outcome {} after {} steps ({:.1} s): path {:.2} m, smallest clearance {:.2} m, return {:.2}{}",
        m.outcome.as_str(),
        m.steps,
        m.time_s,
        m.path_length_m,
        m.min_clearance_m,
        m.return_,
        if m.pedestrian_collision {
            ", hit a pedestrian"
        } else {
            ""
        }
    );
    Ok(())
}
