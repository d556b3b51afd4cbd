//! `dataflow check` runs what `dataflow run` runs before it starts anything: every built-in
//! operator's config is parsed, validated and the operator constructed, and an error points at
//! the offending value's line:col. One bad config is one error, not a cascade over its consumers.

use crate::{product_binary, run, text, tmp};

/// One bad config per product operator: (operator, the `config:` block, where the error points,
/// what it says). The bad value is on the block's last line, or before the wiring that the
/// operator's required inputs need.
const BAD_CONFIGS: &[(&str, &str, &str, &str)] = &[
    ("arrow-renderer", "      layout:\n        length_m: -1\n", "6:19", "at `layout.length_m`: must be finite and > 0"),
    ("backproject", "      floor_tolerance_m: -1\n", "5:26", "at `floor_tolerance_m`: must be finite and >= 0"),
    ("coarse-navigation", "      reach_m: -1\n", "5:16", "at `reach_m`: must be finite and > 0"),
    (
        "coarse-to-fine-sampler",
        "      sampler:\n        r_star: -1\n",
        "6:17",
        "at `sampler.r_star`: must be finite and >= 0",
    ),
    ("episode-executor", "      episodes: []\n", "5:17", "at `episodes`: is empty"),
    ("fixed-distance-placement", "      r_star: -1\n", "5:15", "at `r_star`: must be finite and > 0"),
    ("ik-reachability", "      model:\n        max_joint_step: -1\n", "6:25", "at `model.max_joint_step`: must be > 0"),
    ("ik-validator", "      max_joint_step: -1\n", "5:23", "at `max_joint_step`: must be > 0"),
    ("keypoint-clusterer", "      cluster:\n        k: 0\n", "6:12", "at `cluster.k`: must be >= 1"),
    ("local-map", "      clearance_m: -1\n", "5:20", "at `clearance_m`: must be finite and >= 0"),
    ("manipulation-oracle", "      validator:\n        max_joint_step: -1\n", "6:25", "at `validator.max_joint_step`"),
    ("pivot-sampler", "      pivot:\n        rounds: 0\n", "6:17", "at `pivot.rounds`: must be >= 1"),
    // Found only by construction (the file is read), and still by `check`.
    // Its required input bound (to an external node's declared output), so that the config's
    // error is the only one.
    (
        "recorded-sensors",
        "      recording: no-such.mcap\n    inputs: {command: cmd/sim_command}\n  - id: cmd\n    path: /bin/true\n    outputs: [sim_command: SimCommand]\n",
        "5:18",
        "at `recording`: cannot read no-such.mcap",
    ),
    (
        "ros2-bag-sensors",
        "      bag: recordings/ros2/open_cabinet_t0_320x180\n      pair_tolerance_ms: -1\n",
        "6:26",
        "at `pair_tolerance_ms`: -1: expected a non-negative number of milliseconds",
    ),
    ("ros2-bridge", "      connect: []\n", "5:16", "at `connect`: is empty: give the robot's Zenoh endpoint"),
    ("round-heatmap", "      size_px: 0\n", "5:16", "at `size_px`: must be in 32..=4096"),
    // `http.url` is not in the file: the error points at the config that lacks it.
    ("segmentation", "      backend: http\n", "5:7", "at `http.url`: required"),
    ("vlm-ranker", "      backend: openai\n      openai:\n        model: ''\n", "7:16", "at `openai.model`: is empty"),
];

#[test]
fn every_operator_s_config_errors_are_found_by_check_at_their_line_and_column() {
    let listed = std::process::Command::new(product_binary()).arg("operators").output().unwrap();
    let operators: Vec<String> =
        String::from_utf8_lossy(&listed.stdout).lines().filter(|l| !l.starts_with(' ')).map(String::from).collect();
    let covered: Vec<&str> = BAD_CONFIGS.iter().map(|c| c.0).collect();
    assert_eq!(operators, covered, "every product operator has a bad-config case here");
    for (operator, config, line_col, message) in BAD_CONFIGS {
        let file = tmp(&format!("bad-{operator}.yml"));
        std::fs::write(&file, format!("nodes:\n  - id: n\n    operator: {operator}\n    config:\n{config}")).unwrap();
        let path = file.to_str().unwrap();
        for command in ["check", "run"] {
            let o = run(&[command, path]);
            let out = text(&o);
            assert_eq!(o.status.code(), Some(2), "{command} {operator}: {out}");
            let expected = format!("{path}:{line_col}: error: bad config for operator `{operator}` {message}");
            assert!(out.contains(&expected), "{command} {operator}: expected `{expected}` in:\n{out}");
            assert!(out.contains("1 error(s); nothing was started"), "{command} {operator}: {out}");
        }
    }
}

#[test]
fn a_bad_config_is_one_error_not_one_per_consumer() {
    let main = crate::repo().join("dataflow.yml");
    let o = run(&["check", main.to_str().unwrap(), "--set", "sampler.sampler.r_star=-1"]);
    let out = text(&o);
    assert_eq!(o.status.code(), Some(2), "{out}");
    let errors: Vec<&str> = out.lines().filter(|l| l.contains(": error: ")).collect();
    assert_eq!(errors.len(), 1, "{out}");
    assert!(
        errors[0].contains("`coarse-to-fine-sampler` at `sampler.r_star`: must be finite and >= 0, got -1"),
        "{out}"
    );
    // An unknown operator, too, is reported once, without its consumers.
    let o = run(&["check", main.to_str().unwrap(), "--set", "sampler.sampler.nonesuch=1"]);
    let errors = text(&o).lines().filter(|l| l.contains(": error: ")).count();
    assert_eq!(errors, 1, "{}", text(&o));
}
