//! The process graph, run as a user runs it: `launch train --actors N`
//! starts `sim-proc`, `learner-proc` and N `planner-proc` actors over
//! iceoryx2.

use e2e_tests::{launch, scratch, text};

/// The weights versions an actor's log reports on stopping.
fn final_weights_version(log: &str) -> u64 {
    let tail = log
        .lines()
        .find(|l| l.contains(": stopped") || l.contains(" stopped after"))
        .unwrap_or_else(|| panic!("no stop line in {log}"));
    let at = tail.find("weights version ").expect("a version") + "weights version ".len();
    tail[at..]
        .split(|c: char| !c.is_ascii_digit())
        .next()
        .unwrap()
        .parse()
        .unwrap()
}

#[test]
fn a_training_graph_advances_the_weights_and_its_actors_load_them() {
    let dir = scratch("graph");
    let cfg = dir.join("small.toml");
    std::fs::write(
        &cfg,
        "warmup = 200\nbatch = 32\ncapacity = 20000\n[td3]\nhidden = 16\n",
    )
    .unwrap();
    let run = format!("e2e-graph-{}", std::process::id());
    let runs = dir.join("runs");
    let o = launch(&[
        "train",
        "--actors",
        "2",
        "--episodes",
        "60",
        "--config",
        cfg.to_str().unwrap(),
        "--runs",
        runs.to_str().unwrap(),
        "--run",
        &run,
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let err = text(&o.stderr);
    assert!(err.contains("episodes 60/60"), "{err}");
    let d = runs.join(&run);
    let learner = std::fs::read_to_string(d.join("learner.log")).unwrap();
    assert!(learner.contains("stopped at"), "{learner}");
    let published = final_weights_version(&learner);
    assert!(published > 1, "{learner}");
    for i in 0..2 {
        let log = std::fs::read_to_string(d.join(format!("actor{i}.log"))).unwrap();
        let loaded = final_weights_version(&log);
        assert!(loaded > 1 && loaded <= published, "actor {i}: {log}");
    }
    // The learner's checkpoint and policy were written on stop, and the
    // policy drives the learned planners.
    assert!(
        std::fs::read(d.join("learner.bin"))
            .unwrap()
            .starts_with(b"td3-dwa learner 1\n")
    );
    let o = launch(&[
        "bench",
        "--scenario",
        "room-10x15",
        "--episodes",
        "1",
        "--planners",
        "td3-dwa",
        "--weights",
        d.to_str().unwrap(),
        "--json",
        dir.join("b.json").to_str().unwrap(),
        "--csv",
        dir.join("b.csv").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    // No process of the run is left.
    let ps = std::process::Command::new("pgrep")
        .args(["-f", &format!("--run {run}")])
        .output()
        .unwrap();
    assert!(
        text(&ps.stdout).trim().is_empty(),
        "left running: {}",
        text(&ps.stdout)
    );
}
