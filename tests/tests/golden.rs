//! The benchmark pinned: the outcome and length of the first 10 test
//! episodes of DWA and TD3-DWA (on the shipped weights) in both rooms, as
//! `tests/golden/bench-10.json` records them. A change to the simulator or
//! the planners that moves any of them fails here; if the change is
//! meant, regenerate the file and review its diff:
//!
//! ```text
//! TD3DWA_UPDATE_GOLDEN=1 cargo test --release -p e2e-tests --test golden
//! ```

use common::config::ScenarioConfig;
use common::planner_config::PlannerConfig;
use launch::eval::evaluate;
use planner_proc::PlannerName;
use planner_proc::learned::Policy;
use serde_json::{Value, json};
use std::path::Path;

const GOLDEN: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/golden/bench-10.json");

/// (scenario, planner) -> [[outcome, steps], ...] over seeds 0..10.
fn measure() -> Value {
    let weights = Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights/td3.policy");
    let pcfg = PlannerConfig::default();
    let mut out = serde_json::Map::new();
    for room in common::config::PAPER_PRESETS {
        let cfg = ScenarioConfig::preset(room).unwrap();
        let seeds: Vec<u64> = cfg.seeds.eval_seeds().into_iter().take(10).collect();
        let mut planners = serde_json::Map::new();
        for name in [PlannerName::Dwa, PlannerName::Td3Dwa] {
            let policy = name
                .policy_kind()
                .map(|_| Policy::from_file(&weights).unwrap());
            let mut planner =
                planner_proc::by_name(name, &cfg.robot, cfg.episode.dt, &pcfg, policy).unwrap();
            let (_, results) = evaluate(
                &cfg,
                &seeds,
                planner.as_mut(),
                pcfg.path.resolution,
                false,
                |_, _| {},
            )
            .unwrap();
            let rows: Vec<Value> = results
                .iter()
                .map(|r| json!([serde_json::to_value(r.outcome).unwrap(), r.steps]))
                .collect();
            planners.insert(name.to_string(), Value::Array(rows));
        }
        out.insert(room.into(), Value::Object(planners));
    }
    Value::Object(out)
}

#[test]
fn the_first_ten_test_episodes_are_as_recorded() {
    let now = measure();
    if std::env::var("TD3DWA_UPDATE_GOLDEN").is_ok_and(|v| v == "1") {
        let text = serde_json::to_string_pretty(&now).unwrap() + "\n";
        common::container::write_atomic(Path::new(GOLDEN), text.as_bytes()).unwrap();
        eprintln!("wrote {GOLDEN}");
        return;
    }
    let recorded: Value = serde_json::from_str(
        &std::fs::read_to_string(GOLDEN).unwrap_or_else(|e| panic!("{GOLDEN}: {e}")),
    )
    .unwrap_or_else(|e| panic!("{GOLDEN}: {e}"));
    let mut drift = Vec::new();
    for (room, planners) in now.as_object().unwrap() {
        for (planner, rows) in planners.as_object().unwrap() {
            let was = &recorded[room][planner];
            for (seed, row) in rows.as_array().unwrap().iter().enumerate() {
                if was.get(seed) != Some(row) {
                    drift.push(format!(
                        "{room} {planner} seed {seed}: recorded {}, now {row}",
                        was.get(seed).map_or("nothing".into(), Value::to_string)
                    ));
                }
            }
        }
    }
    assert!(
        drift.is_empty(),
        "the benchmark moved:\n{}\nIf the change is meant, regenerate {GOLDEN} \
         (TD3DWA_UPDATE_GOLDEN=1 cargo test --release -p e2e-tests --test golden) and review \
         its diff. (TD3-DWA alone moving on another CPU may be its policy's matrix kernels \
         rounding differently there.)",
        drift.join("\n")
    );
}
