//! A training run's records: `log.csv` (one row per episode), `eval.csv`
//! (one row per held-out evaluation) and `plot.svg`, written by the
//! one-process trainer and by the graph's launcher alike, and read back
//! when a run resumes.

use crate::trainer::{EpisodeLog, HeldOut};
use anyhow::Context;
use common::graph::Outcome;
use std::path::Path;

/// A row of `log.csv`.
pub struct Row {
    pub log: EpisodeLog,
    pub updates_per_s: f64,
}

/// A line of `log.csv` as the csv crate writes and reads it: the fields
/// in column order, named as the header names them.
#[derive(Debug, PartialEq, serde::Serialize, serde::Deserialize)]
struct LogRecord {
    episode: u64,
    steps: u32,
    #[serde(rename = "return")]
    return_: f32,
    outcome: Outcome,
    epsilon: f32,
    critic_loss: f32,
    actor_loss: f32,
    updates: u64,
    #[serde(serialize_with = "one_decimal")]
    updates_per_s: f64,
}

/// A rate written with one decimal, as the log has always had it.
fn one_decimal<S: serde::Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
    s.collect_str(&format_args!("{v:.1}"))
}

impl From<&Row> for LogRecord {
    fn from(r: &Row) -> Self {
        let l = &r.log;
        Self {
            episode: l.episode,
            steps: l.steps,
            return_: l.return_,
            outcome: l.outcome,
            epsilon: l.epsilon,
            critic_loss: l.critic_loss,
            actor_loss: l.actor_loss,
            updates: l.updates,
            updates_per_s: r.updates_per_s,
        }
    }
}

impl From<LogRecord> for Row {
    fn from(r: LogRecord) -> Self {
        Self {
            log: EpisodeLog {
                episode: r.episode,
                steps: r.steps,
                return_: r.return_,
                outcome: r.outcome,
                epsilon: r.epsilon,
                critic_loss: r.critic_loss,
                actor_loss: r.actor_loss,
                updates: r.updates,
            },
            updates_per_s: r.updates_per_s,
        }
    }
}

/// The text of `log.csv`: the header, then one line per row (no rows:
/// an empty file).
pub fn log_csv(rows: &[Row]) -> anyhow::Result<Vec<u8>> {
    let mut w = csv::Writer::from_writer(Vec::new());
    for r in rows {
        w.serialize(LogRecord::from(r))
            .context("encoding log.csv")?;
    }
    w.into_inner().context("encoding log.csv")
}

/// The rows of an existing log before episode `upto` (a resumed run
/// rewrites the log from its checkpoint on).
pub fn read_log(path: &Path, upto: u64) -> anyhow::Result<Vec<Row>> {
    let Ok(bytes) = std::fs::read(path) else {
        return Ok(Vec::new());
    };
    let mut rows = Vec::new();
    for record in csv::Reader::from_reader(bytes.as_slice()).deserialize::<LogRecord>() {
        let record = record.with_context(|| format!("{}: not a log row", path.display()))?;
        if record.episode >= upto {
            break;
        }
        rows.push(record.into());
    }
    Ok(rows)
}

/// The text of `eval.csv`: one row per held-out evaluation.
pub fn eval_csv(rows: &[HeldOut]) -> anyhow::Result<Vec<u8>> {
    let mut w = csv::Writer::from_writer(Vec::new());
    for r in rows {
        w.serialize(EvalRecord::from(r))
            .context("encoding eval.csv")?;
    }
    w.into_inner().context("encoding eval.csv")
}

/// A line of `eval.csv`.
#[derive(Debug, PartialEq, serde::Serialize, serde::Deserialize)]
struct EvalRecord {
    episode: u64,
    updates: u64,
    episodes: u32,
    goals: u32,
    collisions: u32,
    score: f64,
}

impl From<&HeldOut> for EvalRecord {
    fn from(h: &HeldOut) -> Self {
        Self {
            episode: h.episode,
            updates: h.updates,
            episodes: h.episodes,
            goals: h.goals,
            collisions: h.collisions,
            score: h.score(),
        }
    }
}

/// The rows of an existing `eval.csv` before episode `upto`.
pub fn read_eval_log(path: &Path, upto: u64) -> anyhow::Result<Vec<HeldOut>> {
    // Absent, or empty (saved before the first evaluation): no rows.
    let bytes = match std::fs::read(path) {
        Ok(b) if !b.is_empty() => b,
        _ => return Ok(Vec::new()),
    };
    let mut rows = Vec::new();
    let mut reader = csv::Reader::from_reader(bytes.as_slice());
    let want = [
        "episode",
        "updates",
        "episodes",
        "goals",
        "collisions",
        "score",
    ];
    let header = reader.headers().ok().cloned().unwrap_or_default();
    anyhow::ensure!(
        header.iter().eq(want),
        "{}: not an evaluation log (its header is {:?}, not {})",
        path.display(),
        header.iter().collect::<Vec<_>>(),
        want.join(",")
    );
    for record in reader.deserialize::<EvalRecord>() {
        let r = record.with_context(|| format!("{}: not an evaluation row", path.display()))?;
        if r.episode > upto {
            break;
        }
        anyhow::ensure!(
            r.goals + r.collisions <= r.episodes,
            "{}: row at episode {}: {} goals and {} collisions in {} episodes",
            path.display(),
            r.episode,
            r.goals,
            r.collisions,
            r.episodes
        );
        rows.push(HeldOut {
            episode: r.episode,
            updates: r.updates,
            episodes: r.episodes,
            goals: r.goals,
            collisions: r.collisions,
        });
    }
    Ok(rows)
}

/// An SVG chart of the success and collision rates (rolling over `window`
/// episodes) and epsilon, against the episode.
pub fn plot(rows: &[Row], held_out: &[HeldOut], window: usize) -> String {
    let (w, h, m) = (720.0f64, 360.0f64, 40.0f64);
    let n = rows.len().max(2) as f64;
    let x = |i: usize| m + (w - 2.0 * m) * i as f64 / (n - 1.0);
    let y = |v: f64| h - m - (h - 2.0 * m) * v.clamp(0.0, 1.0);
    let mut series: [Vec<(f64, f64)>; 3] = Default::default();
    for i in 0..rows.len() {
        let (s, c) = rates(&rows[..=i], window);
        series[0].push((x(i), y(s)));
        series[1].push((x(i), y(c)));
        series[2].push((x(i), y(rows[i].log.epsilon as f64)));
    }
    let mut svg = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" \
         font-family=\"sans-serif\" font-size=\"12\">\n\
         <rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n\
         <text x=\"{m}\" y=\"20\">rates over the last {window} training episodes</text>\n"
    );
    for k in 0..=4 {
        let v = k as f64 / 4.0;
        svg += &format!(
            "<line x1=\"{m}\" x2=\"{}\" y1=\"{y0:.1}\" y2=\"{y0:.1}\" stroke=\"#ddd\"/>\
             <text x=\"8\" y=\"{y1:.1}\">{v:.2}</text>\n",
            w - m,
            y0 = y(v),
            y1 = y(v) + 4.0
        );
    }
    svg += &format!(
        "<text x=\"{}\" y=\"{}\" text-anchor=\"end\">episode {}</text>\n",
        w - m,
        h - 12.0,
        rows.last().map_or(0, |r| r.log.episode + 1)
    );
    for (k, (pts, (color, label))) in series
        .iter()
        .zip([
            ("#2a7", "success"),
            ("#d33", "collision"),
            ("#999", "epsilon"),
        ])
        .enumerate()
    {
        let path: Vec<String> = pts.iter().map(|(a, b)| format!("{a:.1},{b:.1}")).collect();
        svg += &format!(
            "<polyline fill=\"none\" stroke=\"{color}\" stroke-width=\"1.5\" points=\"{}\"/>\n\
             <text x=\"{}\" y=\"20\" fill=\"{color}\">{label}</text>\n",
            path.join(" "),
            w - m - 200.0 + 70.0 * k as f64
        );
    }
    // Held-out evaluations: a dot at the episode each was taken after.
    for h in held_out {
        let i = rows
            .iter()
            .position(|r| r.log.episode + 1 >= h.episode)
            .unwrap_or(rows.len().saturating_sub(1));
        for (v, color) in [(h.success(), "#2a7"), (h.collision(), "#d33")] {
            svg += &format!(
                "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"3.5\" fill=\"white\" stroke=\"{color}\" stroke-width=\"2\"/>\n",
                x(i),
                y(v)
            );
        }
    }
    if !held_out.is_empty() {
        svg += &format!(
            "<text x=\"{m}\" y=\"{}\">circles: held-out success and collision rates</text>\n",
            h - 12.0
        );
    }
    svg + "</svg>\n"
}

/// Success and collision rates over the last `window` rows.
pub fn rates(rows: &[Row], window: usize) -> (f64, f64) {
    let tail = &rows[rows.len().saturating_sub(window)..];
    let n = tail.len().max(1) as f64;
    let count = |o| tail.iter().filter(|r| r.log.outcome == o).count() as f64 / n;
    (count(Outcome::Goal), count(Outcome::Collision))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// log.csv reads back into the rows it was written from, under the
    /// header that the viewer's page and the tests read.
    #[test]
    fn the_log_reads_back_under_its_header() {
        let row = |episode, outcome, losses, updates_per_s| Row {
            log: EpisodeLog {
                episode,
                steps: 12 + episode as u32,
                return_: -3.5,
                outcome,
                epsilon: 0.95,
                critic_loss: losses,
                actor_loss: -losses,
                updates: 200 * episode,
            },
            updates_per_s,
        };
        let rows = [
            row(0, Outcome::Collision, f32::NAN, 0.0),
            row(1, Outcome::Goal, 0.125, 1234.56),
        ];
        let bytes = log_csv(&rows).unwrap();
        let text = String::from_utf8(bytes.clone()).unwrap();
        assert_eq!(
            text.lines().collect::<Vec<_>>(),
            [
                "episode,steps,return,outcome,epsilon,critic_loss,actor_loss,updates,updates_per_s",
                "0,12,-3.5,collision,0.95,NaN,NaN,0,0.0",
                "1,13,-3.5,goal,0.95,0.125,-0.125,200,1234.6",
            ]
        );
        let mut reader = csv::Reader::from_reader(bytes.as_slice());
        let back: Vec<LogRecord> = reader.deserialize().collect::<Result<_, _>>().unwrap();
        let mut want: Vec<LogRecord> = rows.iter().map(LogRecord::from).collect();
        want[1].updates_per_s = 1234.6; // as written, with one decimal
        // NaN is not equal to itself: compared as printed.
        assert_eq!(format!("{back:?}"), format!("{want:?}"));

        // A resumed run keeps the rows before its checkpoint.
        let dir = std::env::temp_dir().join(format!("td3dwa-train-log-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("log.csv");
        std::fs::write(&path, &bytes).unwrap();
        let kept = read_log(&path, 1).unwrap();
        assert_eq!(kept.len(), 1);
        assert_eq!(kept[0].log.outcome, Outcome::Collision);
        std::fs::write(&path, "episode,steps\n0,12\n").unwrap();
        let err = read_log(&path, 1).err().unwrap();
        assert!(format!("{err:#}").contains("not a log row"), "{err:#}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// A damaged `eval.csv` on resume is an error naming the file, and a
    /// row with more outcomes than episodes is refused.
    #[test]
    fn a_damaged_eval_log_is_an_error_naming_it() {
        let dir = std::env::temp_dir().join(format!("td3dwa-train-eval-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("eval.csv");
        let row = HeldOut {
            episode: 4,
            updates: 40,
            episodes: 3,
            goals: 2,
            collisions: 1,
        };
        std::fs::write(&path, eval_csv(&[row]).unwrap()).unwrap();
        assert_eq!(read_eval_log(&path, 4).unwrap(), [row]);
        assert!(read_eval_log(&path, 3).unwrap().is_empty());
        // Saved before the first evaluation: empty, no rows.
        std::fs::write(&path, eval_csv(&[]).unwrap()).unwrap();
        assert!(read_eval_log(&path, 10).unwrap().is_empty());
        for garbage in [
            "episode,updates\n1,2\n",
            "episode,updates,episodes,goals,collisions,score\n4,40,3,3,3,0\n",
            "\u{0}\u{ff}garbage",
        ] {
            std::fs::write(&path, garbage).unwrap();
            let err = format!("{:#}", read_eval_log(&path, 10).unwrap_err());
            assert!(err.contains("eval.csv"), "{garbage:?}: {err}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
