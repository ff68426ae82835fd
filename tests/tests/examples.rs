//! The runnable examples in `examples/`, run as a newcomer runs them: each
//! does what its doc comment says.

use e2e_tests::{Spawned, left_running, scratch, start_graph, text, wait_for};
use std::process::Command;

fn example(name: &str, args: &[&str]) -> (bool, String, String) {
    let o = Command::new(e2e_tests::binary(&format!("examples/{name}")))
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("running example {name}: {e}"));
    (o.status.success(), text(&o.stdout), text(&o.stderr))
}

/// The table row of `label` in a `launch bench` table.
fn row<'a>(out: &'a str, label: &str) -> Vec<&'a str> {
    let line = out
        .lines()
        .find(|l| l.starts_with(&format!("| {label} |")))
        .unwrap_or_else(|| panic!("no {label} row in\n{out}"));
    line.split('|').map(str::trim).collect()
}

#[test]
fn the_new_planner_example_prints_a_bench_table_beside_dwa() {
    let (ok, out, err) = example("new_planner", &["3"]);
    assert!(ok, "{err}");
    assert!(out.contains("vs DWA: collisions p (Holm)"), "{out}");
    let new = row(&out, "POTENTIAL-FIELD");
    let dwa = row(&out, "DWA");
    // Three episodes each: the collision and success cells count to 3.
    for r in [&new, &dwa] {
        assert!(r[2].contains("/3 (") && r[6].contains("/3 ("), "{r:?}");
    }
    // The paired test is against DWA on the same seeds; DWA's own row has
    // none.
    assert!(new[new.len() - 2].contains(';'), "{new:?}");
    assert_eq!(dwa[dwa.len() - 2], "-");
    // An argument that is not a count is a clear error.
    let (ok, _, err) = example("new_planner", &["three"]);
    assert!(
        !ok && err.contains("episodes: expected a count, found \"three\""),
        "{err}"
    );
}

#[test]
fn the_simulator_example_drives_one_episode_to_its_end() {
    let (ok, out, err) = example("simulator", &["room-10x15", "4"]);
    assert!(ok, "{err}");
    let lines: Vec<&str> = out.lines().collect();
    assert!(lines[0].starts_with("room-10x15, seed 4: start ("), "{out}");
    let last = lines.last().unwrap();
    let outcome = last
        .strip_prefix("outcome ")
        .and_then(|l| l.split_whitespace().next())
        .unwrap_or_else(|| panic!("no outcome line in\n{out}"));
    assert!(
        ["goal", "collision", "timeout"].contains(&outcome),
        "{last}"
    );
    // The robot moved: a trace line a second, and a path behind it.
    assert!(
        lines.iter().filter(|l| l.starts_with("t ")).count() >= 2,
        "{out}"
    );
    let path: f32 = last
        .split("path ")
        .nth(1)
        .and_then(|p| p.split(' ').next())
        .and_then(|p| p.parse().ok())
        .unwrap_or_else(|| panic!("no path in {last}"));
    assert!(path > 0.5, "{last}");
    let (ok, _, err) = example("simulator", &["no-such-room"]);
    assert!(!ok && err.contains("no-such-room"), "{err}");
}

#[test]
fn the_attach_actor_example_drives_a_slot_of_a_running_graph_and_leaves() {
    let dir = scratch("example-attach");
    let run = format!("e2e-example-{}", std::process::id());
    let graph = start_graph(&dir, &run, "1", "100000000", &["--max-actors", "2"]);
    let sim_log = dir.join("runs").join(&run).join("sim.log");
    wait_for(
        "the simulator serving",
        || {
            e2e_tests::read(&sim_log)
                .contains("serving 1 slot(s)")
                .then_some(())
        },
        || e2e_tests::read(&sim_log),
    );
    let actor = Spawned::start("examples/attach_actor", &[&run, "2", "room-10x15"]);
    actor.wait_for_stdout("attached to slot 1 of run");
    let (status, out, err) = actor.finish();
    assert!(status.success(), "{out}\n{err}");
    let ended: Vec<&str> = out
        .lines()
        .filter(|l| l.starts_with("episode ") && l.contains(" after "))
        .collect();
    assert_eq!(ended.len(), 2, "{out}");
    assert!(out.contains("left slot 1 after 2 episodes"), "{out}");
    // Its slot is freed once it has gone.
    wait_for(
        "the example's slot freed",
        || {
            e2e_tests::read(&sim_log)
                .contains("slot 1: its actor left; freed")
                .then_some(())
        },
        || e2e_tests::read(&sim_log),
    );
    graph.signal("-INT");
    let (status, _, err) = graph.finish();
    assert!(status.success(), "{err}");
    assert!(left_running(&run).is_empty(), "{}", left_running(&run));
}
