//! `launch train`, run as a user runs it: files, resumption, Ctrl-C, bad
//! input, and the trained policy in `launch bench`.

use e2e_tests::{Spawned, launch, scratch, text, wait_for};
use std::path::Path;

/// A training config small enough for a test.
fn small_config(dir: &Path) -> String {
    let f = dir.join("small.toml");
    std::fs::write(
        &f,
        "warmup = 50\nbatch = 16\ncapacity = 10000\n[td3]\nhidden = 16\n[dqn]\nhidden = 16\n",
    )
    .unwrap();
    f.to_str().unwrap().to_string()
}

fn log_episodes(run: &Path) -> Vec<u64> {
    let log = std::fs::read_to_string(run.join("log.csv")).unwrap();
    assert!(log.starts_with(
        "episode,steps,return,outcome,epsilon,critic_loss,actor_loss,updates,updates_per_s\n"
    ));
    log.lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect()
}

#[test]
fn train_writes_its_files_resumes_and_feeds_bench() {
    let dir = scratch("train");
    let cfg = small_config(&dir);
    let runs = dir.join("runs");
    let args = |extra: &[&str]| {
        let mut a = vec![
            "train",
            "--config",
            &cfg,
            "--runs",
            runs.to_str().unwrap(),
            "--run",
            "t",
            "--checkpoint-every",
            "2",
        ];
        a.extend_from_slice(extra);
        a.iter().map(|s| s.to_string()).collect::<Vec<_>>()
    };
    let run = |extra: &[&str]| {
        let a = args(extra);
        launch(&a.iter().map(String::as_str).collect::<Vec<_>>())
    };
    let o = run(&["--episodes", "4", "--record-every", "3"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let t = runs.join("t");
    for f in ["checkpoint.bin", "policy.bin", "log.csv", "plot.svg"] {
        assert!(t.join(f).is_file(), "{f} missing");
    }
    assert_eq!(log_episodes(&t), vec![0, 1, 2, 3]);
    // Episodes 0 and 3 were recorded, as they went.
    let mut recs: Vec<String> = std::fs::read_dir(t.join("recordings"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    recs.sort();
    assert_eq!(recs, ["episode000000-td3.mcap", "episode000003-td3.mcap"]);
    let log = std::fs::read_to_string(t.join("log.csv")).unwrap();
    let row3: Vec<&str> = log.lines().nth(4).unwrap().split(',').collect();
    let r = planner_proc::record::Recording::from_mcap(
        &std::fs::read(t.join("recordings/episode000003-td3.mcap")).unwrap(),
    )
    .unwrap();
    assert_eq!((r.info.seed, r.info.mode.as_str()), (3, "train"));
    assert_eq!(r.result.steps.to_string(), row3[1]);
    assert_eq!(r.result.outcome, row3[3]);
    assert_eq!(r.steps.len() as u32, r.result.steps + 1);
    assert!(r.info.all_pedestrians);
    assert!(
        std::fs::read_to_string(t.join("plot.svg"))
            .unwrap()
            .contains("<polyline")
    );
    let ck = std::fs::read(t.join("checkpoint.bin")).unwrap();
    assert!(ck.starts_with(b"td3-dwa checkpoint 1\n"));
    assert!(text(&ck).contains("episodes_done = 4"));

    // The same run again without --resume would overwrite it: refused.
    let o = run(&["--episodes", "4"]);
    assert!(!o.status.success());
    assert!(text(&o.stderr).contains("--resume"), "{}", text(&o.stderr));

    // Resumed, it continues at episode 4.
    let o = run(&["--resume", "--episodes", "6"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(text(&o.stderr).contains("resuming"), "{}", text(&o.stderr));
    assert_eq!(log_episodes(&t), vec![0, 1, 2, 3, 4, 5]);

    // Resumed on another scenario: refused, naming both, unless told.
    let o = run(&["--resume", "--episodes", "7", "--scenario", "room-25x25"]);
    assert!(!o.status.success());
    let err = text(&o.stderr);
    assert!(
        err.contains("room-10x15")
            && err.contains("room-25x25")
            && err.contains("--change-scenario"),
        "{err}"
    );
    let o = run(&[
        "--resume",
        "--episodes",
        "7",
        "--scenario",
        "room-25x25",
        "--change-scenario",
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert_eq!(log_episodes(&t), vec![0, 1, 2, 3, 4, 5, 6]);
    let ck = std::fs::read(t.join("checkpoint.bin")).unwrap();
    assert!(text(&ck).contains("name = \"room-25x25\""));

    // The run's policy drives the learned planners.
    let o = launch(&[
        "bench",
        "--scenario",
        "room-10x15",
        "--episodes",
        "2",
        "--planners",
        "td3-dwa,td3",
        "--weights",
        t.to_str().unwrap(),
        "--json",
        dir.join("b.json").to_str().unwrap(),
        "--csv",
        dir.join("b.csv").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let out = text(&o.stdout);
    assert!(
        out.contains("| TD3-DWA | ") && out.contains("| TD3 | "),
        "{out}"
    );
    // A TD3 policy is not a DQN.
    let o = launch(&[
        "bench",
        "--episodes",
        "1",
        "--planners",
        "dqn-dwa",
        "--weights",
        t.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(
        text(&o.stderr).contains("td3 policy"),
        "{}",
        text(&o.stderr)
    );
}

/// With `--eval-every`, the policy is scored on held-out seeds as it
/// trains: `eval.csv` holds the scores, `policy.bin` is the best by the
/// stated rule, `policy-last.bin` the last, and a resumed run keeps the
/// best.
#[test]
fn held_out_evaluation_keeps_the_best_policy() {
    let dir = scratch("train-eval");
    let cfg = small_config(&dir);
    let runs = dir.join("runs");
    let run = |extra: &[&str]| {
        let mut a = vec![
            "train",
            "--config",
            &cfg,
            "--runs",
            runs.to_str().unwrap(),
            "--run",
            "e",
            "--eval-every",
            "10",
            "--eval-seeds",
            "8000..8003",
        ];
        a.extend_from_slice(extra);
        launch(&a)
    };
    let o = run(&["--episodes", "6"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let t = runs.join("e");
    let read_rows = || -> Vec<Vec<String>> {
        let text = std::fs::read_to_string(t.join("eval.csv")).unwrap();
        let mut lines = text.lines();
        assert_eq!(
            lines.next(),
            Some("episode,updates,episodes,goals,collisions,score")
        );
        lines
            .map(|l| l.split(',').map(String::from).collect())
            .collect()
    };
    let rows = read_rows();
    assert!(!rows.is_empty(), "no held-out evaluation");
    for r in &rows {
        assert_eq!(r[2], "3", "{r:?}");
        let (g, c): (i32, i32) = (r[3].parse().unwrap(), r[4].parse().unwrap());
        let score: f64 = r[5].parse().unwrap();
        assert!((score - (g - c) as f64 / 3.0).abs() < 1e-9, "{r:?}");
    }
    // policy.bin is the best row's policy; the last one is beside it.
    let best = rows
        .iter()
        .map(|r| r[5].parse::<f64>().unwrap())
        .fold(f64::NEG_INFINITY, f64::max);
    let policy = std::fs::read(t.join("policy.bin")).unwrap();
    assert!(
        text(&policy).contains(&format!("best held-out score {best:.3}")),
        "{}",
        text(&policy[..400.min(policy.len())])
    );
    assert!(t.join("policy-last.bin").is_file());
    assert!(text(&std::fs::read(t.join("checkpoint.bin")).unwrap()).contains("[best]"));
    // Resumed, it goes on with its rows and its best.
    let o = run(&["--resume", "--episodes", "9"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let more = read_rows();
    assert!(more.len() >= rows.len());
    assert_eq!(more[..rows.len()], rows[..]);
}

#[test]
fn ctrl_c_stops_training_after_a_final_checkpoint() {
    let dir = scratch("train-ctrlc");
    let cfg = small_config(&dir);
    let runs = dir.join("runs");
    let child = Spawned::start(
        "launch",
        &[
            "train",
            "--algorithm",
            "dqn",
            "--config",
            &cfg,
            "--runs",
            runs.to_str().unwrap(),
            "--run",
            "c",
            "--checkpoint-every",
            "100000",
            "--checkpoint-secs",
            "0",
            "--record-every",
            "1",
        ],
    );
    // Once an episode has ended (its recording is written), interrupt.
    let first = runs.join("c").join("recordings/episode000000-dqn.mcap");
    wait_for(
        "the first episode's recording",
        || first.is_file().then_some(()),
        || child.stderr(),
    );
    child.signal("-INT");
    let (status, _, err) = child.finish();
    assert!(status.success(), "{err}");
    assert!(err.contains("stopped at episode"), "{err}");
    let episodes = log_episodes(&runs.join("c"));
    assert!(!episodes.is_empty());
    let ck = text(&std::fs::read(runs.join("c").join("checkpoint.bin")).unwrap());
    assert!(
        ck.contains(&format!("episodes_done = {}", episodes.len())),
        "{ck:.400}"
    );
    assert!(ck.contains("algorithm = \"dqn\""));
    // No temporary files are left behind.
    for e in std::fs::read_dir(runs.join("c")).unwrap() {
        let name = e.unwrap().file_name();
        assert!(!name.to_string_lossy().contains(".tmp"), "{name:?}");
    }
}

#[test]
fn a_wall_clock_budget_stops_training_at_an_episode_end_and_saves() {
    let dir = scratch("train-seconds");
    let cfg = small_config(&dir);
    let runs = dir.join("runs");
    let t0 = std::time::Instant::now();
    let o = launch(&[
        "train",
        "--config",
        &cfg,
        "--runs",
        runs.to_str().unwrap(),
        "--run",
        "s",
        "--seconds",
        "2",
        "--episodes",
        "1000000",
    ]);
    let err = text(&o.stderr);
    assert!(o.status.success(), "{err}");
    // It trained for its budget (a bound from below only: a loaded machine
    // may take longer for the episode it finishes).
    assert!(t0.elapsed().as_secs_f64() >= 2.0, "{err}");
    assert!(
        err.contains("after the 2 s of --seconds") && err.contains("--resume"),
        "{err}"
    );
    let run = runs.join("s");
    let episodes = log_episodes(&run);
    assert!(!episodes.is_empty() && episodes.len() < 1_000_000);
    let ck = text(&std::fs::read(run.join("checkpoint.bin")).unwrap());
    assert!(
        ck.contains(&format!("episodes_done = {}", episodes.len())),
        "{ck:.400}"
    );
    assert!(run.join("policy.bin").is_file());

    for (bad, says) in [
        (
            &["--seconds", "0"][..],
            "\"0\" is not a positive number of seconds",
        ),
        (
            &["--seconds", "soon"][..],
            "\"soon\" is not a positive number",
        ),
        (
            &["--seconds", "inf"][..],
            "\"inf\" is not a positive number",
        ),
        (
            &["--seconds", "5", "--actors", "2"][..],
            "'--seconds <SECONDS>' cannot be used with '--actors <ACTORS>'",
        ),
    ] {
        let mut a = vec!["train", "--runs", runs.to_str().unwrap(), "--run", "bad"];
        a.extend_from_slice(bad);
        let o = launch(&a);
        let e = text(&o.stderr);
        assert!(!o.status.success() && e.contains(says), "{bad:?}: {e}");
    }
    assert!(!runs.join("bad").exists());
}

#[test]
fn bad_training_input_is_an_error_naming_it() {
    let dir = scratch("train-bad");
    let f = dir.join("bad.toml");
    std::fs::write(&f, "warmup = 50\nbatchh = 16\n").unwrap();
    let o = launch(&[
        "train",
        "--config",
        f.to_str().unwrap(),
        "--runs",
        dir.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let e = text(&o.stderr);
    assert!(e.contains("bad.toml") && e.contains("batchh"), "{e}");

    std::fs::write(&f, "[td3]\ntau = 2.0\n").unwrap();
    let o = launch(&[
        "train",
        "--config",
        f.to_str().unwrap(),
        "--runs",
        dir.to_str().unwrap(),
    ]);
    let e = text(&o.stderr);
    assert!(
        !o.status.success() && e.contains("td3.tau") && e.contains('2'),
        "{e}"
    );

    let o = launch(&[
        "train",
        "--algorithm",
        "ppo",
        "--runs",
        dir.to_str().unwrap(),
    ]);
    assert!(!o.status.success() && text(&o.stderr).contains("ppo"));

    // A damaged checkpoint is reported with its path, not a panic.
    let run = dir.join("broken");
    std::fs::create_dir_all(&run).unwrap();
    std::fs::write(
        run.join("checkpoint.bin"),
        b"td3-dwa checkpoint 1\n99999\nshort",
    )
    .unwrap();
    let o = launch(&[
        "train",
        "--runs",
        dir.to_str().unwrap(),
        "--run",
        "broken",
        "--resume",
    ]);
    let e = text(&o.stderr);
    assert!(
        !o.status.success() && e.contains("checkpoint.bin") && !e.contains("panicked"),
        "{e}"
    );
}
