//! The paper's method end to end: `graphs/ours-small.yml` (the default graph's pipeline on one
//! short episode at 320x180) runs to completion by itself, prints its trial line, saves the
//! step's Affordance RGB / Obstacle Map+ PNGs, and the recording holds the main edges.

use serde_json::json;

use crate::{check_mcap, repo, run, serial, text, tmp};

#[test]
fn method_graph_runs_one_episode_end_to_end_and_records_the_main_edges() {
    let _turn = serial();
    crate::venv_python();
    let rec = tmp("ours-small.mcap");
    let out_dir = repo().join("out/small");
    let _ = std::fs::remove_dir_all(&out_dir);
    let graph = repo().join("graphs/ours-small.yml");
    let o = run(&["run", graph.to_str().unwrap(), "--record", rec.to_str().unwrap()]);
    let all = text(&o);
    assert!(o.status.success(), "{all}");
    // Exactly one trial line, with a verdict; the simulated VLM is named.
    let lines: Vec<&str> = all.lines().filter(|l| l.starts_with("[executor] TASK ")).collect();
    assert_eq!(lines.len(), 1, "{all}");
    let line = lines[0];
    assert!(line.contains("TASK open_cabinet trial 0 | step 0 cabinet: base ("), "{line}");
    assert!(line.contains("| SUCCESS") || line.contains("| FAIL: "), "{line}");
    assert!(line.contains("[vlm: simulated]"), "the simulated VLM answered: {line}");
    // The images the VLM saw, as PNG files.
    let png = |name: &str| {
        let bytes = std::fs::read(out_dir.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"), "{name} is not a PNG");
    };
    png("open_cabinet_trial0_step0_affordance_rgb.png");
    png("open_cabinet_trial0_step0_obstacle_map_plus_round1.png");
    png("open_cabinet_trial0_step0_obstacle_map_plus_round4.png");
    // The main edges, in the recording (read by the official Python reader).
    let summary = check_mcap(
        &rec,
        json!({
            "/sim/task": {"count": 1, "schema": "Task"},
            "/executor/report": {"count": 1, "schema": "TrialReport"},
            "/executor/segmentation": {"count": 1},
            "/segmentation/mask": {"count": 1},
            "/backproject/footprint": {"count": 1},
            "/renderer/affordance_rgb": {"count": 1},
            "/renderer/obstacle_map_plus": {"count": 4},
            "/sampler/candidates": {"count": 4},
            "/vlm/candidate_ranking": {"count": 4},
            "/sampler/placement": {"count": 1, "schema": "BasePlacement"},
            "/navigation/plan": {"count": 1},
        }),
    );
    let counts = &summary["counts"];
    for topic in [
        "/sim/outcome",
        "/executor/sim_command",
        "/vlm/direction",
        "/vlm/affordance_point",
        "/local_map/x_free",
        "/keypoints/keypoints",
    ] {
        assert!(counts[topic].as_u64().unwrap_or(0) >= 1, "{topic} missing: {summary}");
    }
    // Every edge of the graph is in the recording, with at least one message.
    let plan = dataflow_runtime::plan::load(&graph, &dataflow::registry()).unwrap();
    let mut edges = 0;
    for node in &plan.nodes {
        for input in &node.inputs {
            let topic = format!("/{}/{}", input.producer, input.output);
            assert!(
                counts[&topic].as_u64().unwrap_or(0) >= 1,
                "edge {topic} -> {}/{} has no recorded message: {summary}",
                node.id,
                input.name
            );
            edges += 1;
        }
    }
    assert!(edges >= 69, "{edges} edges");
    // The trial's report in the recording is the line that was printed.
    let msgs = dataflow_recording::read_messages(&rec).unwrap();
    let report: serde_json::Value =
        msgs.iter().find(|m| m.topic == "/executor/report").map(|m| serde_json::from_slice(&m.body).unwrap()).unwrap();
    assert_eq!(format!("[executor] {}", report["line"].as_str().unwrap()), line);
    // IK ran when the placement was accepted by the simulator.
    if report["success"] == true {
        assert!(counts["/ik/result"].as_u64().unwrap_or(0) == 1, "{summary}");
    }
}
