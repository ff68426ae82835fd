//! `launch bench`, run as a user runs it.

use e2e_tests::{launch, scratch, text};
use std::path::Path;

/// `launch bench ARGS` writing its JSON into `dir`; its stdout and the
/// JSON, read back.
fn bench_json(dir: &Path, args: &[&str]) -> (String, serde_json::Value) {
    let (json, csv) = (dir.join("b.json"), dir.join("b.csv"));
    let mut all = vec!["bench"];
    all.extend_from_slice(args);
    all.extend([
        "--json",
        json.to_str().unwrap(),
        "--csv",
        csv.to_str().unwrap(),
    ]);
    let o = launch(&all);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let v = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    (text(&o.stdout), v)
}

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
        stdout.contains(
            "| Method | Collision | pedestrian / static | active / passive | per min | Success | Timeout |"
        ),
        "{stdout}"
    );
    // The default: the actors rooms (Tables I and II) with the bound's
    // floor under each, then the visible room without one.
    assert_eq!(stdout.matches("| DWA | ").count(), 3, "{stdout}");
    assert_eq!(
        stdout.matches("| CLAIRVOYANT (bound) | ").count(),
        2,
        "{stdout}"
    );
    assert_eq!(
        stdout.matches("\nFloor: unavoidable at most ").count(),
        2,
        "{stdout}"
    );
    // Under each, the bounds of limited foresight, and their curve.
    for tau in ["0", "0.5", "1", "2"] {
        assert_eq!(
            stdout
                .matches(&format!("| BOUND (tau = {tau} s) | "))
                .count(),
            2,
            "{stdout}"
        );
    }
    assert_eq!(
        stdout
            .matches("\nForesight: the bound's collisions knowing")
            .count(),
        2,
        "{stdout}"
    );
    let (a, b, c) = (
        stdout.find("\nroom-10x15-actors\n").unwrap(),
        stdout.find("\nroom-25x25-actors\n").unwrap(),
        stdout.find("\nroom-10x15\n").unwrap(),
    );
    assert!(a < b && b < c, "{stdout}");
    assert!(!stdout[c..].contains("Floor"), "{stdout}");
    // Progress on stderr, as plain lines (stderr is not a terminal here):
    // a line per planner as it finishes, one per scenario at its end.
    let err = text(&o.stderr);
    for (room, rows) in [
        ("room-10x15-actors", 7),
        ("room-25x25-actors", 7),
        ("room-10x15", 2),
    ] {
        for planner in ["dwa", "gap"] {
            assert!(
                err.contains(&format!("{room}  {planner} 3/3  goal ")),
                "{err}"
            );
        }
        assert!(
            err.contains(&format!("{room}  {rows} planners x 3 episodes  goal ")),
            "{err}"
        );
    }

    let rows: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), 16);
    assert_eq!(
        rows.iter().filter(|r| r["bound"] == true).count(),
        2,
        "{rows:?}"
    );
    // The foresight rows: named by their tau, which the JSON carries.
    let foresight: Vec<(String, f64)> = rows
        .iter()
        .filter(|r| !r["foresight_s"].is_null())
        .map(|r| {
            (
                r["planner"].as_str().unwrap().to_string(),
                r["foresight_s"].as_f64().unwrap(),
            )
        })
        .collect();
    assert_eq!(foresight.len(), 8, "{rows:?}");
    for (label, tau) in &foresight {
        assert_eq!(label, &format!("bound (tau = {tau} s)"));
    }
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
            "collision_ci",
            "success_ci",
            "collisions_active",
            "collisions_passive",
            "intimate_share",
            "min_pedestrian_gap_m",
            "learned_share",
            "collisions_static",
            "collisions_per_min",
            "common_seeds",
            "avg_time_common_s",
            "avg_path_common_m",
            "beat_bound",
        ] {
            assert!(r.get(field).is_some(), "missing {field} in {r}");
        }
        let n = |f: &str| r[f].as_u64().unwrap();
        assert_eq!(n("episodes"), 3);
        assert_eq!(
            n("collisions") + n("successes") + n("timeouts") + n("no_path"),
            3
        );
        assert_eq!(
            n("collisions_active") + n("collisions_passive"),
            n("collisions")
        );
        assert_eq!(
            n("collisions_pedestrian") + n("collisions_static"),
            n("collisions")
        );
        assert!(n("common_seeds") <= n("successes"), "{r}");
        // Every planner and the full bound against DWA on the same seeds;
        // DWA alone not, nor the bounds of limited foresight (the floor's
        // curve, kept out of the table's Holm family).
        let paired = r
            .get("vs")
            .and_then(|v| v.as_array())
            .and_then(|v| v.first());
        assert_eq!(
            paired.is_some(),
            r["planner"] != "dwa" && r["foresight_s"].is_null(),
            "{r}"
        );
        if let Some(p) = paired {
            assert_eq!(p["against"], "dwa", "{r}");
            let p = p["collision_p"].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&p), "{r}");
        }
        let ci = r["success_ci"].as_array().unwrap();
        let rate = n("successes") as f64 / 3.0;
        assert!(ci[0].as_f64().unwrap() <= rate && rate <= ci[1].as_f64().unwrap());
    }
    let csv = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(csv.lines().count(), 17);
    assert!(
        csv.lines()
            .any(|l| l.contains(",bound (tau = 0.5 s),") && l.contains(",false,0.5,")),
        "{csv}"
    );
    assert!(csv.starts_with("scenario,planner,episodes,collisions,collision_ci_lo"));
}

#[test]
fn bench_writes_its_report_whole_or_into_a_marked_section() {
    let dir = scratch("bench-report");
    let args = |report: &str| {
        vec![
            "bench".to_string(),
            "--scenario".into(),
            "room-25x25-blind".into(),
            "--episodes".into(),
            "2".into(),
            "--planners".into(),
            "dwa,gap".into(),
            "--json".into(),
            dir.join("b.json").display().to_string(),
            "--csv".into(),
            dir.join("b.csv").display().to_string(),
            "--report".into(),
            report.to_string(),
        ]
    };
    let run = |report: &str| {
        let a = args(report);
        launch(&a.iter().map(String::as_str).collect::<Vec<_>>())
    };
    let whole = dir.join("r.md");
    let o = run(whole.to_str().unwrap());
    assert!(o.status.success(), "{}", text(&o.stderr));
    let md = std::fs::read_to_string(&whole).unwrap();
    assert!(
        md.starts_with("Produced by `launch bench --scenario room-25x25-blind"),
        "{md}"
    );
    assert!(
        md.contains("room-25x25-blind") && md.contains("| GAP | "),
        "{md}"
    );
    // The same tables as printed.
    let printed = text(&o.stdout);
    assert!(md.ends_with(&printed), "{md}\n---\n{printed}");

    let readme = dir.join("README.md");
    std::fs::write(
        &readme,
        "# x\n<!-- bench-report:blind -->\nold\n<!-- /bench-report:blind -->\nkept\n",
    )
    .unwrap();
    let spec = format!("{}#blind", readme.display());
    let o = run(&spec);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let text_now = std::fs::read_to_string(&readme).unwrap();
    assert!(text_now.starts_with("# x\n<!-- bench-report:blind -->\nProduced by"));
    assert!(
        text_now.ends_with("<!-- /bench-report:blind -->\nkept\n"),
        "{text_now}"
    );
    assert!(!text_now.contains("old"));
    // A section the file lacks is an error naming it; the file is kept.
    let o = run(&format!("{}#crowds", readme.display()));
    assert!(!o.status.success());
    assert!(
        text(&o.stderr).contains("bench-report:crowds"),
        "{}",
        text(&o.stderr)
    );
    assert_eq!(std::fs::read_to_string(&readme).unwrap(), text_now);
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
    for name in ["DWA", "TEB", "DQN-DWA", "TD3-DWA", "TD3", "SEARCH"] {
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
    let e = text(&o.stderr);
    assert!(
        e.contains("invalid value 'magic'")
            && e.contains("dwa, teb, dqn-dwa, td3-dwa, td3, dqn, search, td3-search, gap"),
        "{e}"
    );
    let o = launch(&["bench", "--jobs", "0"]);
    assert!(!o.status.success());
    assert!(
        text(&o.stderr).contains("--jobs must be at least 1"),
        "{}",
        text(&o.stderr)
    );
    // A foresight past the bound's horizon, below 0, or not a number.
    for (bad, says) in [
        (
            "5",
            "5 s: the foresight lies within 0 and the bound's horizon, 4 s",
        ),
        ("-1", "-1 s: the foresight lies within 0"),
        ("soon", "`soon` is not a number of seconds"),
        ("0.5,NaN", "NaN s: the foresight lies within 0"),
    ] {
        let o = launch(&["bench", "--foresight", bad]);
        assert!(!o.status.success());
        let e = text(&o.stderr);
        assert!(e.contains("--foresight") && e.contains(says), "{bad}: {e}");
    }
    let o = launch(&["bench", "--foresight", "1", "--no-foresight"]);
    assert!(!o.status.success());
    let e = text(&o.stderr);
    assert!(
        e.contains("--foresight") && e.contains("--no-foresight"),
        "{e}"
    );
    let dir = scratch("bench-bad");
    let f = dir.join("p.toml");
    std::fs::write(&f, "[dwa]\nn_v = 0\n").unwrap();
    let o = launch(&["bench", "--planner-config", f.to_str().unwrap()]);
    assert!(!o.status.success());
    let e = text(&o.stderr);
    assert!(e.contains("dwa.n_v") && e.contains("p.toml"), "{e}");
    // A scenario whose name is a path: the recordings would be written
    // outside the chosen folder, so it is refused before anything runs.
    let evil = dir.join("evil.toml");
    std::fs::write(&evil, "name = \"../../escaped\"\n").unwrap();
    let rec = dir.join("a").join("b");
    let o = launch(&[
        "bench",
        "--scenario",
        evil.to_str().unwrap(),
        "--planners",
        "dwa",
        "--episodes",
        "1",
        "--no-floor",
        "--record",
        rec.to_str().unwrap(),
        "--json",
        dir.join("b.json").to_str().unwrap(),
        "--csv",
        dir.join("b.csv").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let e = text(&o.stderr);
    assert!(
        e.contains("evil.toml") && e.contains("`name`") && e.contains("file names"),
        "{e}"
    );
    assert!(!dir.join("escaped-seed0-dwa.mcap").exists() && !rec.exists());
}

#[test]
fn bench_takes_its_episodes_from_the_scenarios_seed_list() {
    let dir = scratch("bench-seeds");
    let f = dir.join("three.toml");
    std::fs::write(&f, "preset = \"room-25x25\"\n[seeds]\neval = [3, 14, 15]\n").unwrap();
    let (_, v) = bench_json(
        &dir,
        &["--scenario", f.to_str().unwrap(), "--planners", "dwa"],
    );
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
    assert!(
        text(&o.stderr).contains("lists 3 evaluation seeds"),
        "{}",
        text(&o.stderr)
    );
}

#[test]
fn a_copied_binary_finds_the_shipped_weights() {
    // Away from the repository, run from another folder: the learned
    // planners still have their policies, built into the binary.
    let dir = scratch("bench-copied");
    let exe = dir.join("launch");
    std::fs::copy(e2e_tests::binary("launch"), &exe).unwrap();
    let o = std::process::Command::new(&exe)
        .current_dir(&dir)
        .args([
            "bench",
            "--scenario",
            "room-10x15",
            "--episodes",
            "2",
            "--planners",
            "td3-dwa,dqn-dwa",
            "--json",
            "b.json",
            "--csv",
            "b.csv",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o.stderr));
    let rows: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("b.json")).unwrap()).unwrap();
    assert_eq!(rows.as_array().unwrap().len(), 2);
    // --weights still overrides: a folder without policies is an error
    // that names the file.
    let o = std::process::Command::new(&exe)
        .current_dir(&dir)
        .args(["bench", "--planners", "td3-dwa", "--weights", "nowhere"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let e = text(&o.stderr);
    assert!(e.contains("td3 policy") && e.contains("nowhere"), "{e}");
}

#[test]
fn bench_runs_each_planner_with_each_pedestrian_source() {
    let dir = scratch("bench-sources");
    let (stdout, rows) = bench_json(
        &dir,
        &[
            "--scenario",
            "room-10x15",
            "--episodes",
            "2",
            "--planners",
            "dwa,td3-dwa",
            "--pedestrians",
            "oracle,tracked",
        ],
    );
    let names: Vec<&str> = rows
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["planner"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        [
            "dwa (oracle)",
            "dwa (tracked)",
            "td3-dwa (oracle)",
            "td3-dwa (tracked)"
        ]
    );
    assert!(stdout.contains("| TD3-DWA (tracked) |"), "{stdout}");
    let o = launch(&["bench", "--pedestrians", "psychic"]);
    assert!(!o.status.success());
    assert!(text(&o.stderr).contains("possible values: oracle, tracked"));
}

/// The JSON rows of a bench run, but the planning-time fields (which
/// depend on the machine and on what else ran meanwhile).
fn without_planning_times(rows: &serde_json::Value) -> Vec<serde_json::Value> {
    rows.as_array()
        .unwrap()
        .iter()
        .map(|r| {
            let mut r = r.as_object().unwrap().clone();
            for field in ["plan_ms_mean", "plan_ms_p99", "plan_jobs"] {
                assert!(r.remove(field).is_some(), "no {field} in {r:?}");
            }
            serde_json::Value::Object(r)
        })
        .collect()
}

#[test]
fn bench_results_do_not_depend_on_the_job_count() {
    // Every kind of planner, each with both pedestrian sources (the
    // tracker keeps state across steps), on seeds that one job runs in
    // order and three jobs deal among themselves: each thread's planners
    // then drive seeds that are not consecutive.
    let dir = scratch("bench-jobs");
    let run = |jobs: &str| {
        let sub = dir.join(format!("jobs{jobs}"));
        std::fs::create_dir_all(&sub).unwrap();
        bench_json(
            &sub,
            &[
                "--scenario",
                "room-10x15-blind",
                "--episodes",
                "4",
                "--planners",
                "dwa,teb,dqn-dwa,td3-dwa,td3,gap",
                "--pedestrians",
                "oracle,tracked",
                "--foresight",
                "0.5",
                "--jobs",
                jobs,
            ],
        )
    };
    let (one_table, one) = run("1");
    let (three_table, three) = run("3");
    // The planners with each source, the clairvoyant bound once and one
    // bound of limited foresight.
    assert_eq!(one.as_array().unwrap().len(), 14);
    let (a, b) = (without_planning_times(&one), without_planning_times(&three));
    for (a, b) in a.iter().zip(&b) {
        assert_eq!(a, b, "one job and three disagree");
    }
    assert_eq!(a.len(), b.len());
    for (rows, jobs) in [(&one, 1), (&three, 3)] {
        for r in rows.as_array().unwrap() {
            assert_eq!(r["plan_jobs"], jobs, "{r}");
        }
    }
    // The header says when planning times were measured beside others.
    assert!(
        one_table.contains("| Plan mean (ms) | Plan p99 (ms) |"),
        "{one_table}"
    );
    assert!(
        three_table.contains("| Plan mean (ms, 3 jobs) | Plan p99 (ms, 3 jobs) |"),
        "{three_table}"
    );
}

#[test]
fn bench_writes_only_the_outputs_it_is_asked_for() {
    let dir = scratch("bench-outputs");
    let run = |args: &[&str]| {
        let mut all = vec!["bench", "--scenario", "room-25x25", "--episodes", "1"];
        all.extend_from_slice(&["--planners", "gap"]);
        all.extend_from_slice(args);
        let o = std::process::Command::new(e2e_tests::binary("launch"))
            .current_dir(&dir)
            .args(&all)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", text(&o.stderr));
        text(&o.stderr)
    };
    let listing = || {
        let mut names: Vec<String> = walk(&dir)
            .into_iter()
            .map(|p| p.strip_prefix(&*dir).unwrap().display().to_string())
            .collect();
        names.sort();
        names
    };
    // --json alone: that file, and nothing under out/.
    let err = run(&["--json", "r.json"]);
    assert_eq!(listing(), ["r.json"]);
    assert_eq!(err.matches("wrote r.json").count(), 1, "{err}");
    assert!(!err.contains(".csv"), "{err}");
    std::fs::remove_file(dir.join("r.json")).unwrap();
    // --csv alone: that file.
    let err = run(&["--csv", "r.csv"]);
    assert_eq!(listing(), ["r.csv"]);
    assert_eq!(err.matches("wrote r.csv").count(), 1, "{err}");
    std::fs::remove_file(dir.join("r.csv")).unwrap();
    // Neither: both defaults, each named once.
    let err = run(&[]);
    assert_eq!(listing(), ["out/bench.csv", "out/bench.json"]);
    assert_eq!(err.matches("wrote out/bench.json").count(), 1, "{err}");
    assert_eq!(err.matches("wrote out/bench.csv").count(), 1, "{err}");
}

/// Every file under `dir`.
fn walk(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}
