//! The manipulation oracle against the simulator (issue 12): a small, fixed version of
//! `dataflow bench agreement` and `dataflow bench oracle`.

use crate::{output_within, repo, serial, text, tmp};

/// Runs graphs/oracle.yml on a fixed set of trials with agreement cases and a coarse search;
/// returns the report's records.
fn oracle_records(name: &str, episodes: &str, cases: u32) -> Vec<serde_json::Value> {
    let _guard = serial();
    let report = tmp(&format!("{name}.jsonl"));
    let _ = std::fs::remove_file(&report);
    let mut cmd = crate::dataflow();
    cmd.current_dir(repo()).args(["run", "graphs/oracle.yml"]);
    for set in [
        format!("oracle.episodes={episodes}"),
        format!("oracle.report_file={}", serde_json::to_string(&report.display().to_string()).unwrap()),
        format!("oracle.agreement.cases_per_step={cases}"),
        // A coarse search keeps the test short: the cases are what it checks.
        "oracle.search.spacing_m=0.1".into(),
        "oracle.search.yaw_offsets_deg=[-30, 0, 30]".into(),
        "oracle.search.coarse_first=false".into(),
    ] {
        cmd.arg("--set").arg(set);
    }
    let out = output_within(cmd, std::time::Duration::from_secs(600));
    assert!(out.status.success(), "{}", text(&out));
    std::fs::read_to_string(&report).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

/// Issue 12: on a fixed set of (task, trial, base, grasp) cases near the targets, every motion
/// the validator accepts executes in the simulator without collision, the scenes' reference
/// bases that the simulator executes without collision are accepted, and the oracle finds a
/// base that succeeds for every trial (a two-step task included).
#[test]
fn the_validator_agrees_with_the_simulator_on_a_fixed_set_of_cases() {
    let records = oracle_records(
        "agreement",
        "[{task: open_cabinet, trial: 0}, {task: throw_can, trial: 2}, {task: open_dishwasher, trial: 1}]",
        3,
    );
    let cases: Vec<&serde_json::Value> = records.iter().filter(|r| r["record"] == "case").collect();
    let trials: Vec<&serde_json::Value> = records.iter().filter(|r| r["record"] == "trial").collect();
    assert_eq!(trials.len(), 3, "{records:#?}");
    for t in &trials {
        assert_eq!(t["feasible"], true, "the oracle finds a base for {}: {t}", t["task"]);
    }
    let judged: Vec<&&serde_json::Value> = cases.iter().filter(|c| c["simulator"] != "base_refused").collect();
    assert!(judged.len() >= 10, "at least 10 judged cases: {cases:#?}");
    for c in &judged {
        if c["validator_accepts"] == true {
            assert_eq!(c["simulator"], "no_collision", "an accepted motion collides in the simulator: {c}");
        }
        if c["reference"] == true && c["simulator"] == "no_collision" {
            assert_eq!(c["validator_accepts"], true, "a reference base the simulator executes is refused: {c}");
        }
    }
    assert!(judged.iter().any(|c| c["reference"] == true), "the reference bases are cases too");
    assert!(
        judged.iter().any(|c| c["validator_accepts"] == true) && judged.iter().any(|c| c["step"] == 1),
        "{judged:#?}"
    );
}
