//! `launch predictor-train` and `launch predictor-bench`, run as a user
//! runs them: a small predictor trained, the command it prints pasted,
//! the figures read back from JSON, a bad file refused by name, and the
//! trained predictor driving the search planner in `launch bench`.

use e2e_tests::{launch, scratch, text};

#[test]
fn a_trained_predictor_is_measured_and_drives_the_search_planner() {
    let dir = scratch("predict");
    let file = dir.join("p.bin");
    let o = launch(&[
        "predictor-train",
        "--scenario",
        "room-10x15-actors",
        "--episodes",
        "3",
        "--epochs",
        "2",
        "--hidden",
        "16",
        "--out",
        file.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let out = text(&o.stdout);
    // The command it prints, pasted as printed (one scenario: seconds).
    let hint = out
        .split("measure it on evaluation seeds: ")
        .nth(1)
        .unwrap_or_else(|| panic!("{out}"))
        .trim();
    assert_eq!(
        hint,
        format!(
            "launch predictor-bench --predictor {} --scenario room-10x15-actors",
            file.display()
        )
    );
    let json = dir.join("p.json");
    let mut pasted: Vec<&str> = hint.split(' ').skip(1).collect();
    // Pasted, on 3 of its 100 seeds (the figures are not what is tested).
    pasted.extend(["--json", json.to_str().unwrap(), "--episodes", "3"]);
    let o = launch(&pasted);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let table = text(&o.stdout);
    assert!(
        table.contains("| Predictor | Futures | ADE 1 s | FDE 1 s |"),
        "{table}"
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let rooms = v.as_array().unwrap();
    assert_eq!(rooms.len(), 1);
    assert_eq!(rooms[0]["scenario"], "room-10x15-actors");
    assert_eq!(rooms[0]["seeds"], serde_json::json!([40000, 40003]));
    let predictors = rooms[0]["predictors"].as_array().unwrap();
    let names: Vec<&str> = predictors
        .iter()
        .map(|p| p["predictor"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["cv", "fan", "learned"]);
    for p in predictors {
        let samples = p["samples"].as_u64().unwrap();
        assert!(samples > 100, "{p}");
        let h = p["horizons"].as_array().unwrap();
        assert_eq!(h.len(), 2);
        assert_eq!(h[0]["horizon_s"], 1.0);
        for at in h {
            let f = |k: &str| at[k].as_f64().unwrap();
            assert!(f("min_fde") <= f("fde") + 1e-6, "{at}");
            assert!((0.0..=1.0).contains(&f("coverage")), "{at}");
        }
    }
    // Every predictor on the same walkers.
    assert!(
        predictors
            .iter()
            .all(|p| p["samples"] == predictors[0]["samples"])
    );
    // The learned one has its six futures.
    assert_eq!(predictors[2]["modes"], 6.0);

    // The search planner on this predictor, through a planner settings
    // file.
    let settings = dir.join("planner.toml");
    std::fs::write(
        &settings,
        format!(
            "pedestrians = \"tracked\"\n[search]\npredictor_file = \"{}\"\n",
            file.display()
        ),
    )
    .unwrap();
    let o = launch(&[
        "bench",
        "--scenario",
        "room-10x15-actors",
        "--episodes",
        "1",
        "--planners",
        "search",
        "--no-floor",
        "--planner-config",
        settings.to_str().unwrap(),
        "--json",
        dir.join("b.json").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(text(&o.stdout).contains("| SEARCH (tracked) | "));
}

/// Runs `launch` with `args`, which must fail: its stderr.
fn refused(args: &[&str]) -> String {
    let o = launch(args);
    assert!(!o.status.success(), "{args:?} ran: {}", text(&o.stdout));
    text(&o.stderr)
}

#[test]
fn a_file_that_is_not_a_predictor_is_refused_by_name() {
    let dir = scratch("predict-bad");
    let bad = dir.join("not.bin");
    std::fs::write(&bad, b"td3-dwa policy 1\n3\nx=1").unwrap();
    let e = refused(&[
        "predictor-bench",
        "--scenario",
        "room-10x15-actors",
        "--episodes",
        "1",
        "--predictor",
        bad.to_str().unwrap(),
    ]);
    assert!(
        e.contains(bad.to_str().unwrap()) && e.contains("not a td3-dwa predictor file"),
        "{e}"
    );
    // The same file named by the planner settings: the planner says whose.
    let settings = dir.join("planner.toml");
    std::fs::write(
        &settings,
        format!("[search]\npredictor_file = \"{}\"\n", bad.display()),
    )
    .unwrap();
    let e = refused(&[
        "bench",
        "--scenario",
        "room-10x15",
        "--episodes",
        "1",
        "--planners",
        "search",
        "--planner-config",
        settings.to_str().unwrap(),
    ]);
    assert!(
        e.contains("planner `search`: its pedestrian predictor")
            && e.contains(bad.to_str().unwrap()),
        "{e}"
    );
    // The predictors that need no file run without one.
    let o = launch(&[
        "predictor-bench",
        "--scenario",
        "room-10x15-actors",
        "--episodes",
        "1",
        "--predictors",
        "cv,fan",
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(!text(&o.stdout).contains("| learned |"));
    // Bad counts, a seed range past u64 and a predictor file no listed
    // predictor reads are refused before any work.
    let max = u64::MAX.to_string();
    for (args, says) in [
        (
            &["predictor-bench", "--episodes", "0"][..],
            "--episodes must be at least 1",
        ),
        (
            &["predictor-bench", "--every", "0"],
            "--every must be at least 1",
        ),
        (
            &["predictor-train", "--modes", "0"],
            "--modes must lie in 1..=16",
        ),
        (
            &["predictor-bench", "--seed-start", &max],
            "--seed-start + --episodes overflows",
        ),
        (
            &[
                "predictor-bench",
                "--predictors",
                "cv",
                "--predictor",
                "x.bin",
            ],
            "--predictor x.bin names the learned predictor's file",
        ),
    ] {
        let e = refused(args);
        assert!(e.contains(says), "{args:?}: {e}");
    }
}
