//! `launch bench`, run as a user runs it.

use e2e_tests::{launch, scratch, text};

#[test]
fn bench_prints_the_table_and_writes_json_and_csv() {
    let dir = scratch("bench");
    let (json, csv) = (dir.join("b.json"), dir.join("b.csv"));
    let o = launch(&[
        "bench",
        "--episodes",
        "3",
        "--planners",
        "dwa,gap",
        "--json",
        json.to_str().unwrap(),
        "--csv",
        csv.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let stdout = text(&o.stdout);
    assert!(
        stdout.contains("| Method | Collision | Avg. Time (s) | Avg. Path Length (m) |"),
        "{stdout}"
    );
    assert_eq!(stdout.matches("| DWA | ").count(), 2, "{stdout}");
    assert!(stdout.contains("room-10x15") && stdout.contains("room-25x25"));

    let rows: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), 4);
    for r in rows {
        for field in [
            "scenario",
            "planner",
            "episodes",
            "collisions",
            "successes",
            "timeouts",
            "avg_time_s",
            "avg_path_m",
            "min_clearance_m",
            "plan_ms_mean",
            "plan_ms_p99",
        ] {
            assert!(r.get(field).is_some(), "missing {field} in {r}");
        }
        let n = |f: &str| r[f].as_u64().unwrap();
        assert_eq!(n("episodes"), 3);
        assert_eq!(
            n("collisions") + n("successes") + n("timeouts") + n("no_path"),
            3
        );
    }
    let csv = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(csv.lines().count(), 5);
    assert!(csv.starts_with("scenario,planner,episodes,collisions,successes"));
}

#[test]
fn bench_runs_every_planner_out_of_the_box() {
    // The default planners, the learned ones on the shipped weights.
    let dir = scratch("bench-all");
    let o = launch(&[
        "bench",
        "--scenario",
        "room-25x25",
        "--episodes",
        "1",
        "--json",
        dir.join("b.json").to_str().unwrap(),
        "--csv",
        dir.join("b.csv").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let out = text(&o.stdout);
    for name in ["DWA", "TEB", "DQN-DWA", "TD3-DWA", "TD3"] {
        assert!(
            out.contains(&format!("| {name} | ")),
            "{name} missing: {out}"
        );
    }
}

#[test]
fn bench_is_deterministic_by_seed() {
    let dir = scratch("bench-det");
    let mut outs = vec![];
    for k in 0..2 {
        let json = dir.join(format!("{k}.json"));
        let o = launch(&[
            "bench",
            "--scenario",
            "room-10x15",
            "--episodes",
            "4",
            "--seed-start",
            "500",
            "--planners",
            "dwa",
            "--json",
            json.to_str().unwrap(),
            "--csv",
            dir.join(format!("{k}.csv")).to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", text(&o.stderr));
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        let r = &v[0];
        outs.push((
            r["collisions"].clone(),
            r["successes"].clone(),
            r["avg_path_m"].clone(),
        ));
    }
    assert_eq!(outs[0], outs[1]);
}

#[test]
fn bench_rejects_unknown_planners_and_bad_configs() {
    let o = launch(&["bench", "--planners", "dwa,magic"]);
    assert!(!o.status.success());
    assert!(text(&o.stderr).contains("unknown planner `magic`"));
    let dir = scratch("bench-bad");
    let f = dir.join("p.toml");
    std::fs::write(&f, "[dwa]\nn_v = 0\n").unwrap();
    let o = launch(&["bench", "--planner-config", f.to_str().unwrap()]);
    assert!(!o.status.success());
    let e = text(&o.stderr);
    assert!(e.contains("dwa.n_v") && e.contains("p.toml"), "{e}");
}

#[test]
fn bench_takes_its_episodes_from_the_scenarios_seed_list() {
    let dir = scratch("bench-seeds");
    let f = dir.join("three.toml");
    std::fs::write(&f, "preset = \"room-25x25\"\n[seeds]\neval = [3, 14, 15]\n").unwrap();
    let json = dir.join("o.json");
    let o = launch(&[
        "bench",
        "--scenario",
        f.to_str().unwrap(),
        "--planners",
        "dwa",
        "--json",
        json.to_str().unwrap(),
        "--csv",
        dir.join("o.csv").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(v[0]["episodes"], 3);
    assert_eq!(v[0]["scenario"], "three");
    let o = launch(&[
        "bench",
        "--scenario",
        f.to_str().unwrap(),
        "--episodes",
        "4",
    ]);
    assert!(!o.status.success());
    assert!(text(&o.stderr).contains("has 3 evaluation seeds"));
}
