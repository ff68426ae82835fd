//! The crates form layers: the simulator, the planners and the learner
//! each build on `common` alone, and the simulator builds without burn.
//! What wires them together lives in `launch`. (`workspace-hack`, which
//! every crate depends on, holds no code: it only fixes each
//! dependency's features; see its Cargo.toml.)

use std::process::Command;

/// The workspace crates and registry crates in `cargo tree -p PACKAGE`
/// (normal, build and dev dependencies).
fn tree(package: &str) -> Vec<String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let o = Command::new(cargo)
        .args(["tree", "--offline", "--prefix", "none", "-p", package])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("running cargo tree");
    assert!(
        o.status.success(),
        "cargo tree -p {package}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let mut names: Vec<String> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .filter_map(|l| l.split_whitespace().next())
        .map(String::from)
        .collect();
    names.sort();
    names.dedup();
    names
}

const WORKSPACE: [&str; 6] = [
    "common",
    "sim-proc",
    "planner-proc",
    "learner-proc",
    "launch",
    "e2e-tests",
];

#[test]
fn the_libraries_depend_on_common_only() {
    for package in ["sim-proc", "planner-proc", "learner-proc"] {
        let ours: Vec<String> = tree(package)
            .into_iter()
            .filter(|n| WORKSPACE.contains(&n.as_str()) && n != package)
            .collect();
        assert_eq!(ours, ["common"], "{package} depends on {ours:?}");
    }
}

#[test]
fn the_simulator_builds_without_burn() {
    let burn: Vec<String> = tree("sim-proc")
        .into_iter()
        .filter(|n| n.starts_with("burn"))
        .collect();
    assert!(burn.is_empty(), "sim-proc builds {burn:?}");
    // The planners do use it: the check can see burn where it is.
    assert!(tree("planner-proc").iter().any(|n| n == "burn"));
}
