//! Pedestrian prediction measured as the trajectory-prediction literature
//! measures it, on the walkers a robot actually tracks.
//!
//! [`collect`] drives episodes with DWA on tracked pedestrians (the
//! planner's own tracker over the scans) and keeps, every few steps, each
//! tracked walker with its history ([`planner_proc::predict::Histories`])
//! and the true future of the pedestrian it tracks (the simulator's, the
//! nearest within [`MATCH_M`]; a track with none is a false one, counted
//! and left out). [`score`] holds a predictor to those futures:
//!
//! - ADE and FDE: the average and final displacement of the most likely
//!   future from the truth over the first 1 s and 2 s;
//! - minADE and minFDE: the same for the best future of the set (the
//!   standard best-of-K figures);
//! - coverage: the share of true futures that some predicted future ends
//!   within [`COVER_M`] of (1 less the "miss rate" of the driving
//!   benchmarks);
//! - each also over the walkers whose true course turns more than 30
//!   degrees within the 2 s (where a constant-velocity prediction fails).
//!
//! The same samples train the learned predictor ([`training_rows`]).

use common::config::ScenarioConfig;
use common::grid::OccupancyGrid;
use common::kinematics::Point2;
use common::planner_config::{PedestrianSource, PlannerConfig};
use planner_proc::Planner;
use planner_proc::predict::{FEATURES, Histories, Mode, Predictor, Walker, features};
use planner_proc::tracker::Tracker;
use sim_proc::env::{Env, Mode as EnvMode};

/// A tracked walker is the pedestrian nearest it within this, m.
pub const MATCH_M: f32 = 0.5;

/// A predicted future covers the truth when it ends this close, m.
pub const COVER_M: f32 = 0.5;

/// A true course that turns more than this within the horizon, rad,
/// counts as turning (30 degrees).
const TURN: f32 = std::f32::consts::PI / 6.0;

/// The horizons scored, in control periods of 0.1 s: 1 s and 2 s.
pub const HORIZONS: [usize; 2] = [10, 20];

/// One tracked walker at one step, and where it really went.
#[derive(Debug, Clone)]
pub struct Sample {
    pub walker: Walker,
    /// The true positions of the pedestrian it tracks, one per period
    /// after now, [`Collection::steps`] of them.
    pub future: Vec<Point2>,
    /// Its true course turned more than 30 degrees within the horizon.
    pub turning: bool,
}

/// One episode's samples, with the static map they were taken on.
#[derive(Debug, Clone)]
pub struct EpisodeSamples {
    pub map: OccupancyGrid,
    pub samples: Vec<Sample>,
}

/// Samples of several episodes.
#[derive(Debug, Clone, Default)]
pub struct Collection {
    pub episodes: Vec<EpisodeSamples>,
    /// Periods of true future per sample.
    pub steps: usize,
    pub dt: f32,
    /// Tracks that matched no pedestrian (false tracks), left out.
    pub unmatched: usize,
    /// Walkers whose true future ran past the episode's end, left out.
    pub cut_short: usize,
}

impl Collection {
    pub fn samples(&self) -> usize {
        self.episodes.iter().map(|e| e.samples.len()).sum()
    }

    pub fn turning(&self) -> usize {
        self.episodes
            .iter()
            .flat_map(|e| &e.samples)
            .filter(|s| s.turning)
            .count()
    }

    fn append(&mut self, other: Collection) {
        self.episodes.extend(other.episodes);
        self.unmatched += other.unmatched;
        self.cut_short += other.cut_short;
    }
}

/// Which episodes to collect from.
#[derive(Debug, Clone)]
pub enum Episodes {
    /// Training episodes `first..first + count` (the training seed domain:
    /// no evaluation seed among them).
    Train { first: u64, count: u64 },
    /// These evaluation seeds.
    Eval(Vec<u64>),
}

impl Episodes {
    fn list(&self) -> Vec<(bool, u64)> {
        match self {
            Episodes::Train { first, count } => {
                (*first..first + count).map(|e| (true, e)).collect()
            }
            Episodes::Eval(seeds) => seeds.iter().map(|&s| (false, s)).collect(),
        }
    }
}

/// The heading of travel from `a` to `b`.
fn bearing(a: Point2, b: Point2) -> f32 {
    (b.y - a.y).atan2(b.x - a.x)
}

/// Whether a course (now, then `future`) turns more than [`TURN`]: the
/// direction of its first 0.5 s against that of any later 0.5 s.
fn turns(now: Point2, future: &[Point2]) -> bool {
    let k = 5.min(future.len());
    if k == 0 || now.distance(future[k - 1]) < 0.2 {
        return false;
    }
    let first = bearing(now, future[k - 1]);
    future.windows(k).skip(k).any(|w| {
        w[0].distance(w[k - 1]) > 0.2
            && common::kinematics::wrap_angle(bearing(w[0], w[k - 1]) - first).abs() > TURN
    })
}

/// One episode: the samples of every `every`th step.
fn episode(
    cfg: &ScenarioConfig,
    (train, id): (bool, u64),
    pcfg: &PlannerConfig,
    steps: usize,
    every: usize,
) -> anyhow::Result<Collection> {
    let mut env = if train {
        Env::starting_at(cfg.clone(), EnvMode::Train, id)?
    } else {
        Env::eval(cfg.clone(), id)?
    };
    let dt = cfg.episode.dt;
    let map = env.scenario().episode_map();
    let start = planner_proc::EpisodeStart::new(&map, pcfg.path.resolution);
    let mut driver = planner_proc::dwa::Dwa::new(&cfg.robot, dt, pcfg);
    let mut tracker = Tracker::new(pcfg.tracker.clone(), dt);
    tracker.reset(&start.map);
    let mut histories = Histories::new(dt);
    let mut out = Collection {
        steps,
        dt,
        ..Collection::default()
    };
    if driver.reset(&start).is_err() {
        return Ok(out);
    }
    // Per step: the tracked walkers, and every pedestrian's true position.
    let mut seen: Vec<Vec<Walker>> = Vec::new();
    let mut truth: Vec<Vec<Point2>> = Vec::new();
    while !env.outcome().is_terminal() {
        let obs = env.observation();
        let tracked = tracker.observe(&obs);
        let robot = planner_proc::predict::Robot::at(obs.pose, obs.velocity);
        let walkers = histories.update(obs.episode, obs.step, tracked.pedestrians());
        seen.push(
            walkers
                .iter()
                .map(|w| Walker {
                    robot: Some(robot),
                    ..w.clone()
                })
                .collect(),
        );
        truth.push(env.crowd().pedestrians.iter().map(|p| p.position).collect());
        let cmd = driver.plan(&tracked);
        env.step(cmd)?;
    }
    truth.push(env.crowd().pedestrians.iter().map(|p| p.position).collect());
    let mut samples = Vec::new();
    for (t, walkers) in seen.iter().enumerate().step_by(every.max(1)) {
        for w in walkers {
            let nearest = truth[t]
                .iter()
                .enumerate()
                .map(|(i, p)| (i, p.distance(w.position)))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            let Some((i, _)) = nearest.filter(|&(_, d)| d <= MATCH_M) else {
                out.unmatched += 1;
                continue;
            };
            if t + steps >= truth.len() {
                out.cut_short += 1;
                continue;
            }
            let future: Vec<Point2> = (1..=steps).map(|k| truth[t + k][i]).collect();
            samples.push(Sample {
                turning: turns(truth[t][i], &future),
                walker: w.clone(),
                future,
            });
        }
    }
    out.episodes.push(EpisodeSamples {
        map: start.map,
        samples,
    });
    Ok(out)
}

/// Samples from `episodes` of `cfg`, on `jobs` threads (the result does
/// not depend on how many): each tracked walker of every `every`th step,
/// with `steps` periods of true future.
pub fn collect(
    cfg: &ScenarioConfig,
    episodes: &Episodes,
    steps: usize,
    every: usize,
    jobs: usize,
) -> anyhow::Result<Collection> {
    let pcfg = PlannerConfig {
        pedestrians: PedestrianSource::Tracked,
        ..PlannerConfig::default()
    };
    let list = episodes.list();
    let jobs = jobs.clamp(1, list.len().max(1));
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<anyhow::Result<Vec<(usize, Collection)>>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..jobs)
            .map(|_| {
                let (next, list, pcfg) = (&next, &list, &pcfg);
                s.spawn(move || {
                    let mut mine = Vec::new();
                    loop {
                        let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        let Some(&e) = list.get(k) else {
                            return Ok(mine);
                        };
                        mine.push((k, episode(cfg, e, pcfg, steps, every)?));
                    }
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(anyhow::anyhow!("a collecting thread panicked")))
            })
            .collect()
    });
    let mut parts: Vec<(usize, Collection)> = Vec::new();
    for r in results {
        parts.extend(r?);
    }
    parts.sort_by_key(|(k, _)| *k);
    let mut all = Collection {
        steps,
        dt: cfg.episode.dt,
        ..Collection::default()
    };
    for (_, c) in parts {
        all.append(c);
    }
    Ok(all)
}

/// A predictor's figures at one horizon, metres (coverage: a share).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct AtHorizon {
    pub horizon_s: f32,
    pub ade: f32,
    pub fde: f32,
    pub min_ade: f32,
    pub min_fde: f32,
    pub coverage: f32,
    /// The same over the turning walkers.
    pub turning_fde: f32,
    pub turning_min_fde: f32,
    pub turning_coverage: f32,
}

/// A predictor held to a [`Collection`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Scores {
    pub predictor: String,
    pub samples: usize,
    pub turning: usize,
    /// Futures per walker, on average.
    pub modes: f32,
    pub horizons: Vec<AtHorizon>,
}

#[derive(Default, Clone, Copy)]
struct Sums {
    n: usize,
    ade: f64,
    fde: f64,
    min_ade: f64,
    min_fde: f64,
    covered: usize,
}

impl Sums {
    fn add(&mut self, modes: &[Mode], truth: &[Point2], h: usize) {
        let errors = |m: &Mode| {
            let ade: f32 = (0..h).map(|k| m.path[k].distance(truth[k])).sum::<f32>() / h as f32;
            (ade, m.path[h - 1].distance(truth[h - 1]))
        };
        let likely = modes
            .iter()
            .max_by(|a, b| a.weight.total_cmp(&b.weight))
            .map_or((f32::NAN, f32::NAN), errors);
        let (min_ade, min_fde) = modes
            .iter()
            .map(errors)
            .fold((f32::INFINITY, f32::INFINITY), |(a, f), (x, y)| {
                (a.min(x), f.min(y))
            });
        self.n += 1;
        self.ade += likely.0 as f64;
        self.fde += likely.1 as f64;
        self.min_ade += min_ade as f64;
        self.min_fde += min_fde as f64;
        self.covered += usize::from(min_fde <= COVER_M);
    }

    fn mean(&self, x: f64) -> f32 {
        if self.n == 0 {
            f32::NAN
        } else {
            (x / self.n as f64) as f32
        }
    }
}

/// `predictor` on every sample of `data`.
pub fn score(predictor: &mut dyn Predictor, data: &Collection) -> Scores {
    let mut all = [Sums::default(); HORIZONS.len()];
    let mut turning = [Sums::default(); HORIZONS.len()];
    let (mut modes, mut count) = (Vec::new(), 0usize);
    let mut total_modes = 0usize;
    for ep in &data.episodes {
        predictor.reset(&ep.map);
        for s in &ep.samples {
            predictor.predict(&s.walker, data.steps, data.dt, &mut modes);
            total_modes += modes.len();
            count += 1;
            for (j, &h) in HORIZONS.iter().enumerate() {
                let h = h.min(data.steps);
                all[j].add(&modes, &s.future, h);
                if s.turning {
                    turning[j].add(&modes, &s.future, h);
                }
            }
        }
    }
    Scores {
        predictor: predictor.name().to_string(),
        samples: count,
        turning: turning[0].n,
        modes: if count == 0 {
            f32::NAN
        } else {
            total_modes as f32 / count as f32
        },
        horizons: HORIZONS
            .iter()
            .enumerate()
            .map(|(j, &h)| {
                let (a, t) = (&all[j], &turning[j]);
                AtHorizon {
                    horizon_s: h.min(data.steps) as f32 * data.dt,
                    ade: a.mean(a.ade),
                    fde: a.mean(a.fde),
                    min_ade: a.mean(a.min_ade),
                    min_fde: a.mean(a.min_fde),
                    coverage: a.mean(a.covered as f64),
                    turning_fde: t.mean(t.fde),
                    turning_min_fde: t.mean(t.min_fde),
                    turning_coverage: t.mean(t.covered as f64),
                }
            })
            .collect(),
    }
}

/// The learned predictor's training rows from `data`: each sample's
/// [`features`], and its true future at every `every`th period (`points`
/// of them), in the walker's frame.
pub fn training_rows(data: &Collection, every: usize, points: usize) -> (Vec<f32>, Vec<f32>) {
    let (mut x, mut y) = (Vec::new(), Vec::new());
    let mut f = [0.0; FEATURES];
    for ep in &data.episodes {
        for s in &ep.samples {
            if s.future.len() < every * points {
                continue;
            }
            features(&s.walker, Some(&ep.map), data.dt, &mut f);
            x.extend_from_slice(&f);
            let heading = s.walker.heading(data.dt);
            let (sn, c) = heading.sin_cos();
            let p = s.walker.position;
            for k in 1..=points {
                let q = s.future[k * every - 1];
                let (dx, dy) = (q.x - p.x, q.y - p.y);
                y.extend([c * dx + sn * dy, -sn * dx + c * dy]);
            }
        }
    }
    (x, y)
}

#[cfg(test)]
mod tests {
    use super::*;
    use planner_proc::predict::{ConstantVelocity, TurnFan};

    #[test]
    fn a_course_turns_when_its_later_direction_departs_from_its_first() {
        let straight: Vec<Point2> = (1..=20).map(|k| Point2::new(0.1 * k as f32, 0.0)).collect();
        assert!(!turns(Point2::default(), &straight));
        let corner: Vec<Point2> = (1..=20)
            .map(|k| {
                if k <= 10 {
                    Point2::new(0.1 * k as f32, 0.0)
                } else {
                    Point2::new(1.0, 0.1 * (k - 10) as f32)
                }
            })
            .collect();
        assert!(turns(Point2::default(), &corner));
        // Standing still is not turning.
        assert!(!turns(Point2::default(), &[Point2::default(); 20]));
    }

    /// Samples of two episodes of the actors room: every walker matched or
    /// counted, futures as long as asked, and the fan's best-of-K never
    /// worse than its most likely future (nor than a single future's at
    /// coverage, on the same samples).
    #[test]
    fn samples_come_from_tracked_walkers_and_score_by_the_standard_figures() {
        let cfg = ScenarioConfig::resolve("room-10x15-actors").unwrap();
        let data = collect(&cfg, &Episodes::Eval(vec![9000, 9001]), 20, 5, 2).unwrap();
        assert_eq!(data.episodes.len(), 2);
        assert!(data.samples() > 20, "{}", data.samples());
        for s in data.episodes.iter().flat_map(|e| &e.samples) {
            assert_eq!(s.future.len(), 20);
            assert!(!s.walker.history.is_empty());
        }
        // The same with one job.
        let one = collect(&cfg, &Episodes::Eval(vec![9000, 9001]), 20, 5, 1).unwrap();
        assert_eq!(one.samples(), data.samples());
        let cv = score(&mut ConstantVelocity, &data);
        let fan = score(&mut TurnFan::default(), &data);
        assert_eq!(cv.samples, data.samples());
        assert_eq!(cv.modes, 1.0);
        for (c, f) in cv.horizons.iter().zip(&fan.horizons) {
            assert_eq!(c.ade, c.min_ade);
            assert!(f.min_fde <= f.fde + 1e-6 && f.min_ade <= f.ade + 1e-6);
            assert!(c.fde > 0.0 && c.fde < 2.0, "{c:?}");
        }
        // 2 s out is further off than 1 s.
        assert!(cv.horizons[1].fde > cv.horizons[0].fde);
        let (x, y) = training_rows(&data, 2, 10);
        assert_eq!(x.len() / FEATURES, y.len() / 20);
        assert_eq!(x.len() / FEATURES, data.samples());
    }
}
