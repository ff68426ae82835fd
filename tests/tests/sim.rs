//! The simulator's commands, run as a user runs them.

use e2e_tests::{launch, scratch, text};

#[test]
fn render_writes_a_png_of_the_episode() {
    let dir = scratch("render-png");
    let out = dir.join("ep.png");
    let o = launch(&[
        "render",
        "--scenario",
        "room-10x15",
        "--seed",
        "3",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let stdout = text(&o.stdout);
    assert!(
        stdout.contains("wrote") && stdout.contains("20 obstacles, 10 pedestrians"),
        "{stdout}"
    );
    assert!(stdout.contains("episode (gap):"), "{stdout}");
    let png = std::fs::read(&out).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    // Width and height in the IHDR chunk: 40 px/m over 10.6 x 15.6 m.
    let w = u32::from_be_bytes(png[16..20].try_into().unwrap());
    let h = u32::from_be_bytes(png[20..24].try_into().unwrap());
    assert_eq!((w, h), (424, 624));
    // Nothing but the image is left in the folder (the write was atomic).
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
}

#[test]
fn render_writes_svg_and_same_seed_same_picture() {
    let dir = scratch("render-svg");
    let a = dir.join("a.svg");
    let b = dir.join("b.svg");
    for p in [&a, &b] {
        let o = launch(&[
            "render",
            "--scenario",
            "room-25x25",
            "--seed",
            "5",
            "--step",
            "10",
            "--out",
            p.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", text(&o.stderr));
    }
    let (a, b) = (
        std::fs::read_to_string(a).unwrap(),
        std::fs::read_to_string(b).unwrap(),
    );
    assert!(a.starts_with("<svg") && a.contains("<circle"));
    assert_eq!(a, b);
}

#[test]
fn bad_input_is_a_clear_error_not_a_panic() {
    let dir = scratch("bad-input");
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "[pedestrians]\ncount = \"many\"\n").unwrap();
    let o = launch(&["render", "--scenario", bad.to_str().unwrap()]);
    assert!(!o.status.success());
    let err = text(&o.stderr);
    assert!(
        err.contains("bad.toml") && err.contains("pedestrians.count"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");

    let o = launch(&["render", "--scenario", "room-9x9"]);
    assert!(!o.status.success());
    assert!(text(&o.stderr).contains("unknown scenario preset `room-9x9`"));

    let o = launch(&["render", "--out", dir.join("x.jpg").to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(text(&o.stderr).contains(".png or .svg"));

    let o = launch(&["sim-bench", "--steps", "0"]);
    assert!(!o.status.success());
    assert!(text(&o.stderr).contains("--steps"));
}

#[test]
fn a_scenario_file_makes_a_new_test_set() {
    let dir = scratch("scenario-file");
    let f = dir.join("sparse.toml");
    std::fs::write(
        &f,
        "preset = \"room-25x25\"\n[obstacles]\ncount = 5\n[pedestrians]\ncount = 3\n",
    )
    .unwrap();
    let o = launch(&[
        "render",
        "--scenario",
        f.to_str().unwrap(),
        "--no-episode",
        "--out",
        dir.join("s.png").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(
        text(&o.stdout).contains("sparse seed 0"),
        "{}",
        text(&o.stdout)
    );
    assert!(text(&o.stdout).contains("5 obstacles, 3 pedestrians"));
}

#[test]
fn sim_bench_prints_each_crowd_and_their_ratio() {
    let o = launch(&["sim-bench", "--steps", "300", "--runs", "1"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let stdout = text(&o.stdout);
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 6, "{stdout}");
    for (k, name) in ["room-10x15", "room-25x25"].iter().enumerate() {
        let rate = |model: &str, line: &str| -> f64 {
            line.strip_prefix(&format!("{name} model={model} env_steps_per_s="))
                .unwrap_or_else(|| panic!("unexpected line {line:?}"))
                .parse()
                .unwrap()
        };
        let new = rate("power-law", lines[3 * k]);
        let old = rate("social-force-1995", lines[3 * k + 1]);
        assert!(new > 0.0 && old > 0.0);
        let ratio: f64 = lines[3 * k + 2]
            .strip_prefix(&format!("{name} power-law/social-force-1995="))
            .unwrap_or_else(|| panic!("unexpected line {:?}", lines[3 * k + 2]))
            .parse()
            .unwrap();
        assert!((ratio - new / old).abs() < 2e-3, "{ratio} vs {new}/{old}");
    }
    assert!(text(&o.stderr).contains("lidar"));
    let o = launch(&["sim-bench", "--models", "teleport", "--steps", "10"]);
    assert!(!o.status.success());
    assert!(text(&o.stderr).contains("power-law"), "{}", text(&o.stderr));
}
