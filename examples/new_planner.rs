//! A new planner in one file, run on the benchmark beside DWA.
//!
//! ```sh
//! cargo run --release -p td3dwa-examples --example new_planner              # 100 test episodes of room-10x15
//! cargo run --release -p td3dwa-examples --example new_planner -- 20 crowd-10x15
//! ```
//!
//! `PotentialField` is Khatib's artificial potential field (Khatib 1986,
//! "Real-time obstacle avoidance for manipulators and mobile robots"):
//! the goal pulls, every LiDAR return within an influence distance
//! pushes, and the robot heads along the sum. No map, no global path, no
//! prediction of the pedestrians; it stalls in local minima, which is
//! what the table shows against DWA. Any type that implements
//! `planner_proc::Planner` runs the same way; the table printed is `launch
//! bench`'s, with its paired test against DWA on the same seeds (the
//! scenario's test seeds, which no tuning touched). To put a planner into
//! `launch bench` itself, give it a `planner_proc::PlannerName` and a
//! line in `planner_proc::by_name`.

use common::config::ScenarioConfig;
use common::graph::Observation;
use common::kinematics::{Twist, wrap_angle};
use common::planner_config::PlannerConfig;
use launch::cmd::bench::{Role, table_rows, tables, test_seeds};
use launch::eval::{Batch, available_jobs, evaluate_parallel};
use planner_proc::{EpisodeStart, PlanError, Planner, PlannerName};

/// The goal's pull plus the scan's push, in the robot's frame.
struct PotentialField {
    v_max: f32,
    w_max: f32,
    radius: f32,
    /// Returns farther than this from the robot's surface push nothing, m.
    influence: f32,
    /// The push's gain against the goal's unit pull.
    k_rep: f32,
}

impl PotentialField {
    fn new(robot: &common::config::RobotConfig) -> Self {
        Self {
            v_max: robot.v_max,
            w_max: robot.w_max,
            radius: robot.radius,
            influence: 1.0,
            k_rep: 0.02,
        }
    }
}

impl Planner for PotentialField {
    fn name(&self) -> &str {
        "potential-field"
    }

    fn reset(&mut self, _episode: &EpisodeStart) -> Result<(), PlanError> {
        Ok(())
    }

    fn plan(&mut self, obs: &Observation) -> Twist {
        // The goal in the robot's frame pulls with unit force.
        let (dx, dy) = (obs.goal.x - obs.pose.x, obs.goal.y - obs.pose.y);
        let goal_dist = dx.hypot(dy).max(1e-6);
        let bearing = wrap_angle(dy.atan2(dx) - obs.pose.theta);
        let (mut fx, mut fy) = (bearing.cos(), bearing.sin());
        // Each return within the influence distance pushes away, by
        // Khatib's gradient of (1/d - 1/d0)^2 / 2, d the gap to the surface.
        let mut nearest = f32::INFINITY;
        for (i, &r) in obs.scan.ranges().iter().enumerate() {
            let d = (r - self.radius).max(0.02);
            nearest = nearest.min(d);
            if d < self.influence {
                let push = self.k_rep * (1.0 / d - 1.0 / self.influence) / (d * d);
                let a = obs.scan.angle(i);
                fx -= push * a.cos();
                fy -= push * a.sin();
            }
        }
        let heading = fy.atan2(fx);
        // Slow near anything and while turning; stop at the goal.
        let room = ((nearest - 0.1) / 0.6).clamp(0.0, 1.0);
        let facing = heading.cos().max(0.0);
        Twist {
            v: self.v_max * room * facing * (goal_dist / 0.5).min(1.0),
            w: (2.0 * heading).clamp(-self.w_max, self.w_max),
        }
    }
}

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let episodes: u64 = match args.next() {
        Some(n) => n
            .parse()
            .map_err(|_| anyhow::anyhow!("episodes: expected a count, found {n:?}"))?,
        None => 100,
    };
    let scenario = args.next().unwrap_or_else(|| "room-10x15".into());
    let cfg = ScenarioConfig::resolve(&scenario)?;
    let pcfg = PlannerConfig::default();
    let seeds = test_seeds(&cfg, None, Some(episodes))?;
    let batch = Batch {
        cfg: &cfg,
        seeds: &seeds,
        runs: 2,
        map_resolution: pcfg.path.resolution,
        record: false,
        jobs: available_jobs(),
    };
    // Run 0 is the new planner, run 1 DWA; each thread makes its own.
    let results = evaluate_parallel(
        &batch,
        |run| -> anyhow::Result<Box<dyn Planner>> {
            Ok(match run {
                0 => Box::new(PotentialField::new(&cfg.robot)),
                _ => planner_proc::by_name(
                    PlannerName::Dwa,
                    &cfg.robot,
                    cfg.episode.dt,
                    &pcfg,
                    None,
                )?,
            })
        },
        |_, _, _| Ok(()),
    )?;
    let rows = table_rows(
        &cfg.name,
        &[
            ("potential-field".into(), Role::Planner),
            ("dwa".into(), Role::Planner),
        ],
        &results,
        batch.threads(),
        &[(1, PlannerName::Dwa)],
    );
    print!("{}", tables(&rows, &[PlannerName::Dwa]));
    Ok(())
}
