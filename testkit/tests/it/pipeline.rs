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

/// `run --view`: a Foxglove WebSocket client (`tests/python/live_view_client.py`, over the
/// `websockets` package) connects while the method's graph runs, sees the channel list
/// advertised with their schemas, subscribes, and receives the camera images and the 3-D
/// scene's updates as they are published; the server closes when the run ends. With
/// `--view-wait` the graph starts once the client has subscribed, and the view carries every
/// message of the recording's JSON channels (made beside it with `--record`), no binary one.
#[test]
fn live_view_serves_the_run_over_the_foxglove_websocket_protocol() {
    use std::io::BufRead;
    let _turn = serial();
    crate::venv_python();
    let rec = tmp("ours-small-live.mcap");
    let graph = repo().join("graphs/ours-small.yml");
    let mut cmd = crate::dataflow();
    cmd.args([
        "run",
        graph.to_str().unwrap(),
        "--view",
        "127.0.0.1:0",
        "--view-wait",
        "--record",
        rec.to_str().unwrap(),
    ])
    .current_dir(repo())
    .stdout(std::process::Stdio::null())
    .stderr(std::process::Stdio::piped());
    let mut child = cmd.spawn().unwrap();
    // Drain its stderr (node logs) in a thread; the first "live view at" line gives the URL.
    let stderr = child.stderr.take().unwrap();
    let (url_tx, url_rx) = std::sync::mpsc::channel();
    let log = std::thread::spawn(move || {
        let mut all = String::new();
        for line in std::io::BufReader::new(stderr).lines().map_while(Result::ok) {
            if let Some(at) = line.find("live view at ws://") {
                let url = line[at + "live view at ".len()..].split_whitespace().next().unwrap().to_string();
                let _ = url_tx.send(url);
            }
            all.push_str(&line);
            all.push('\n');
        }
        all
    });
    let url = url_rx.recv_timeout(std::time::Duration::from_secs(60));
    let Ok(url) = url else {
        let _ = child.kill();
        panic!("no live view address printed: {}", log.join().unwrap());
    };
    assert!(url.starts_with("ws://127.0.0.1:"), "{url}");
    let mut client = std::process::Command::new(crate::venv_python());
    client.arg(repo().join("tests/python/live_view_client.py")).arg(&url).args(["--timeout", "120"]);
    let seen = crate::output_within(client, crate::RUN_LIMIT);
    let status = child.wait().unwrap();
    let logs = log.join().unwrap();
    assert!(status.success(), "{logs}");
    assert!(seen.status.success(), "client: {}", text(&seen));
    let v: serde_json::Value = serde_json::from_slice(&seen.stdout).unwrap();
    assert_eq!(v["errors"], json!([]), "{v}");
    // The server says which run it serves.
    let info = &v["server"]["metadata"];
    assert_eq!(info["seed"], "0", "{v}");
    assert_eq!(info["graph"].as_str().unwrap(), graph.to_str().unwrap(), "{v}");
    assert!(info["run_id"].as_str().is_some_and(|r| !r.is_empty()), "{v}");
    // Advertised with their schemas: images, the 3-D scene, transforms, a domain channel.
    let channels = v["channels"].as_object().unwrap();
    for (topic, schema) in [
        ("/sim/rgb/foxglove", "foxglove.RawImage"),
        ("/sim/camera_info/foxglove_tf", "foxglove.FrameTransforms"),
        ("/sampler/candidates/foxglove", "foxglove.SceneUpdate"),
        ("/renderer/arrows/foxglove", "foxglove.SceneUpdate"),
        ("/sampler/placement/foxglove", "foxglove.SceneUpdate"),
        ("/executor/report", "TrialReport"),
    ] {
        assert_eq!(channels[topic]["schema"], schema, "{topic}: {v}");
        assert_eq!(channels[topic]["encoding"], "json", "{topic}: {v}");
        assert!(channels[topic]["schema_bytes"].as_u64().unwrap() > 0, "{topic} has no schema: {v}");
    }
    // Received while the run went on.
    let received = &v["received"];
    for topic in
        ["/sim/rgb/foxglove", "/sampler/candidates/foxglove", "/sampler/placement/foxglove", "/executor/report"]
    {
        assert!(received[topic].as_u64().unwrap_or(0) >= 1, "{topic} not received: {v}");
    }
    assert!(v["first"]["/sim/rgb/foxglove"]["encoding"] == "rgb8", "{v}");
    assert!(v["first"]["/sampler/candidates/foxglove"]["entities"][0]["spheres"].as_array().is_some(), "{v}");
    assert!(v["times"].as_u64().unwrap() >= 1, "no time broadcast: {v}");
    // The same channels as the recording's JSON ones; its binary channels are not served.
    let summary = check_mcap(&rec, json!({}));
    let recorded: std::collections::BTreeMap<String, (String, u64)> = summary["encodings"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(t, e)| (t.clone(), (e.as_str().unwrap().to_string(), summary["counts"][t].as_u64().unwrap())))
        .collect();
    for (topic, (encoding, count)) in &recorded {
        if encoding == "json" {
            assert!(channels.contains_key(topic), "{topic} recorded, not served: {v}");
            // Advertised at the start, subscribed before the graph started (--view-wait): the
            // viewer got every message.
            assert_eq!(received[topic].as_u64().unwrap_or(0), *count, "{topic}: served != recorded: {v}");
        } else {
            assert!(!channels.contains_key(topic), "binary {topic} served: {v}");
        }
    }
    // Served and not recorded: advertised from the plan, never published in this run.
    for topic in channels.keys().filter(|t| !recorded.contains_key(*t)) {
        assert_eq!(received[topic].as_u64().unwrap_or(0), 0, "{topic}: served, not recorded: {v}");
    }
}

/// The method on a ROS 2 robot's log: a rosbag2 written by the Python `rosbags` package (its CDR
/// serialiser and rosbag2 writer; `tests/python/recording_to_rosbag2.py`) from the bridge's
/// frames of a reference recording, with TIAGo's topic names and a tf tree (map -> odom ->
/// base_footprint -> torso_lift_link -> camera), read by `ros2-bag-sensors`
/// (`graphs/ours-ros2-bag.yml`, the simulator judging): the same trial line as that recording's.
/// The bag the graph ships with is byte for byte the one the script makes.
#[test]
fn a_rosbag2_of_the_bridge_frames_gives_the_recorded_trial_line() {
    let _turn = serial();
    let rec = repo().join("recordings/open_cabinet_t0_320x180.mcap");
    let bag = tmp("ros2").join("open_cabinet_t0_320x180");
    let _ = std::fs::remove_dir_all(&bag);
    std::fs::create_dir_all(bag.parent().unwrap()).unwrap();
    let o = std::process::Command::new(crate::venv_python())
        .arg(repo().join("tests/python/recording_to_rosbag2.py"))
        .arg(&rec)
        .arg(&bag)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let made: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(made["observations"], 4, "{made}");
    // The checked-in bag of the graph is what the script makes.
    let shipped = repo().join("recordings/ros2/open_cabinet_t0_320x180");
    for file in ["open_cabinet_t0_320x180.mcap", "metadata.yaml"] {
        assert!(std::fs::read(bag.join(file)).unwrap() == std::fs::read(shipped.join(file)).unwrap(), "{file} differs");
    }
    let graph = repo().join("graphs/ours-ros2-bag.yml");
    let set_bag = format!("robot.bag={}", bag.display());
    let o = run(&["run", graph.to_str().unwrap(), "--set", &set_bag, "--set", "executor.output_dir=out/ros2-test"]);
    assert!(o.status.success(), "{}", text(&o));
    let lines = printed_trial_lines(&o);
    assert_eq!(lines, recorded_trial_lines(&rec));
}

/// The live bridge (`graphs/ros2-robot.yml`, operator `ros2-bridge`) against a ROS 2 robot as
/// rmw_zenoh puts it on Zenoh: a Python process (`tests/python/fake_ros2_robot.py`, eclipse-zenoh
/// and `rosbags`) publishes a reference recording's frames as CDR under rmw_zenoh's key
/// expressions (Jazzy's RIHS01 hashes) and shows the next view when a goal or a trajectory comes.
/// The run prints the recording's trial line, and what the robot received decodes with `rosbags`:
/// two base goals in `map`, the arm's seven joints and the torso's on their controllers' topics,
/// stamped during the run, each with rmw_zenoh's 32-byte attachment, and the trial's outcome.
/// A run of `graphs/ros2-robot.yml` against the Python robot (`tests/python/fake_ros2_robot.py`
/// with `robot_args`; `/tf_static` and the map transient-local), with `sets`: the run's output,
/// whether the robot got the trial's outcome (with its stderr), what it received (null when the
/// run failed: the robot is stopped before it writes it), and the run's start and end (ns).
fn live_robot_run(
    robot_args: &[&str],
    sets: &[&str],
) -> (std::process::Output, Result<(), String>, serde_json::Value, u64, u64) {
    let rec = repo().join("recordings/open_cabinet_t0_320x180.mcap");
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let out = tmp("fake_robot.json");
    let _ = std::fs::remove_file(&out);
    let mut robot = std::process::Command::new(crate::venv_python())
        .arg(repo().join("tests/python/fake_ros2_robot.py"))
        .arg(&rec)
        .arg(port.to_string())
        .arg(&out)
        .args(["--timeout", "120"])
        // Transient-local, as on a real robot: published before the bridge is there, then kept
        // in publication caches the bridge must query.
        .args(["--latched", "/tf_static", "/map", "/map_heights"])
        .args(robot_args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // The robot listens before the bridge connects (the bridge retries its connection anyway).
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let started = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos() as u64;
    let graph = repo().join("graphs/ros2-robot.yml");
    let connect = format!("robot.connect=[tcp/127.0.0.1:{port}]");
    // The arm's motion at 0.1 s per waypoint (the robot takes its time from the trajectory).
    let mut args = vec![
        "run",
        graph.to_str().unwrap(),
        "--set",
        &connect,
        "--set",
        "executor.output_dir=out/ros2-live-test",
        "--set",
        "robot.waypoint_duration_s=0.1",
        "--set",
        "robot.gripper_duration_s=0.2",
    ];
    for set in sets {
        args.extend(["--set", set]);
    }
    let o = run(&args);
    let ended = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos() as u64;
    if !o.status.success() {
        let _ = robot.kill();
    }
    let status = robot.wait().unwrap();
    let mut robot_err = String::new();
    std::io::Read::read_to_string(&mut robot.stderr.take().unwrap(), &mut robot_err).unwrap();
    let finished = if status.success() { Ok(()) } else { Err(robot_err) };
    let received = std::fs::read(&out).map(|b| serde_json::from_slice(&b).unwrap()).unwrap_or(serde_json::Value::Null);
    (o, finished, received, started, ended)
}

#[test]
fn the_live_ros2_bridge_drives_a_zenoh_robot_to_the_recorded_trial_line() {
    let _turn = serial();
    let rec = repo().join("recordings/open_cabinet_t0_320x180.mcap");
    let (o, finished, v, started, ended) = live_robot_run(&[], &[]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(finished.is_ok(), "the robot did not get the outcome: {finished:?}");
    let lines = printed_trial_lines(&o);
    assert_eq!(lines, recorded_trial_lines(&rec));
    let got = v["received"].as_array().unwrap();
    let on = |topic: &str| got.iter().filter(|r| r["topic"] == topic).collect::<Vec<_>>();
    let goals = on("/goal_pose");
    assert_eq!(goals.len(), 2, "{v}");
    let arm = on("/arm_left_controller/joint_trajectory");
    let torso = on("/torso_controller/joint_trajectory");
    assert_eq!((arm.len(), torso.len()), (1, 1), "{v}");
    let arm_joints: Vec<String> = (1..=7).map(|k| format!("arm_left_{k}_joint")).collect();
    assert_eq!(arm[0]["joint_names"], json!(arm_joints), "{v}");
    assert_eq!(torso[0]["joint_names"], json!(["torso_lift_joint"]), "{v}");
    for g in &goals {
        assert_eq!(g["frame_id"], "map", "{v}");
    }
    for m in goals.iter().chain(&arm).chain(&torso) {
        let stamp = m["stamp_ns"].as_u64().unwrap();
        assert!(started <= stamp && stamp <= ended, "stamp {stamp} outside the run: {v}");
        assert!(m["key"].as_str().unwrap().contains("/RIHS01_"), "{v}");
    }
    assert_eq!(arm[0]["frame_id"], "base_footprint", "{v}");
    // The grasp reaches the gripper: open on the way, closed at the handle (waypoint 6 of 30),
    // the arm holding still 0.2 s for each; every controller on one 3.4 s timeline.
    let gripper = on("/gripper_left_controller/joint_trajectory");
    assert_eq!(gripper.len(), 1, "{v}");
    assert_eq!(gripper[0]["joint_names"], json!(["gripper_left_left_finger_joint", "gripper_left_right_finger_joint"]));
    assert_eq!(gripper[0]["positions"], json!([[0.044, 0.044], [0.044, 0.044], [0.0, 0.0]]), "{v}");
    let times =
        |m: &serde_json::Value| m["times"].as_array().unwrap().iter().map(|t| t.as_f64().unwrap()).collect::<Vec<_>>();
    let near = |a: &[f64], b: &[f64]| a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6);
    assert!(near(&times(gripper[0]), &[0.3, 0.8, 1.0]), "{:?}", times(gripper[0]));
    assert_eq!(times(arm[0]).len(), 32, "{v}");
    assert!(
        near(&times(arm[0])[..3], &[0.1, 0.3, 0.4]) && (times(arm[0])[31] - 3.4).abs() < 1e-6,
        "{:?}",
        times(arm[0])
    );
    assert_eq!(times(arm[0]), times(torso[0]));
    assert!(got.iter().all(|m| m["attachment_bytes"] == 32), "{v}");
    let outcome = on("/dataflow/trial_outcome");
    assert_eq!(outcome.len(), 1, "{v}");
    // The trial's outcome came once the arm had arrived (the robot's joint states at the last
    // waypoint, 3.4 s after the trajectory), not at once.
    let waited = outcome[0]["received_ns"].as_u64().unwrap() - arm[0]["received_ns"].as_u64().unwrap();
    assert!(waited >= 3_400_000_000, "the outcome came {waited} ns after the trajectory: {v}");
    // The bridge is in the robot's ROS graph: its node, its publishers and subscriptions, as
    // rmw_zenoh parses liveliness tokens (none refused).
    let graph = v["graph"].as_array().unwrap();
    assert!(graph.iter().all(|e| e.get("refused").is_none()), "{}", v["graph"]);
    let entity = |kind: &str, topic: &str| graph.iter().find(|e| e["kind"] == kind && e["topic"] == topic);
    assert!(
        graph.iter().any(|e| e["kind"] == "node" && e["node"] == "dataflow_robot" && e["namespace"] == "/"),
        "{graph:?}"
    );
    let goal = entity("publisher", "/goal_pose").unwrap_or_else(|| panic!("{graph:?}"));
    assert_eq!(goal["type"], "geometry_msgs::msg::dds_::PoseStamped_");
    assert!(goals[0]["key"].as_str().unwrap().ends_with(goal["hash"].as_str().unwrap()), "{goal}");
    assert_eq!(
        entity("subscription", "/tf_static").unwrap()["qos"],
        "::,1:,:,:,,",
        "latched: transient local, depth 1"
    );
    assert!(
        entity("subscription", "/xtion/rgb/image_raw").is_some()
            && entity("publisher", "/gripper_left_controller/joint_trajectory").is_some()
    );
    // `/tf_static` was published once, before the bridge started: it came from the cache.
    assert!(v["cache_replies"]["/tf_static"].as_u64().unwrap_or(0) >= 1, "{}", v["cache_replies"]);
    assert_eq!(outcome[0]["data"]["success"], true, "{v}");
    // The last goal is the chosen base of the trial line: (-0.364, 0.353).
    let pose = goals[1]["pose"].as_array().unwrap();
    assert!(
        (pose[0].as_f64().unwrap() + 0.364).abs() < 5e-4 && (pose[1].as_f64().unwrap() - 0.353).abs() < 5e-4,
        "{v}"
    );
}

/// A base goal is answered only once Nav2 lists it SUCCEEDED: the robot shows its old view,
/// stamped anew, while it drives (0.5 s). Without waiting (`navigation_status_topic: ""`) the
/// bridge answers with that view and the trial is judged from where the robot was: not the
/// recorded line. A goal Nav2 aborts stops the run, naming the goal and the status.
#[test]
fn the_live_ros2_bridge_waits_for_nav2_to_succeed_and_stops_on_an_aborted_goal() {
    let _turn = serial();
    let rec = repo().join("recordings/open_cabinet_t0_320x180.mcap");
    let (o, finished, _, _, _) = live_robot_run(&[], &["robot.navigation_status_topic=\"\""]);
    assert!(o.status.success() && finished.is_ok(), "{}", text(&o));
    let lines = printed_trial_lines(&o);
    assert_ne!(lines, recorded_trial_lines(&rec), "the view on the way should not give the recorded trial");

    let (o, _, _, _, _) = live_robot_run(&["--abort-goals"], &[]);
    assert!(!o.status.success(), "{}", text(&o));
    let err = text(&o);
    assert!(
        err.contains("ros2-bridge: the base goal (") && err.contains("as ABORTED on /navigate_to_pose/_action/status"),
        "{err}"
    );
}

/// The `replay` VLM backend driven from a graph: `graphs/ours-recorded-sensors.yml` with
/// `vlm.backend=replay` on the reference recording it replays answers every query from that
/// recording (no ground truth, no simulated VLM), and the run's VLM answers and trial line are
/// the recorded ones, byte for byte.
#[test]
fn the_replay_vlm_backend_reproduces_a_recorded_runs_answers_from_a_graph() {
    let _turn = serial();
    let rec = repo().join("recordings/open_cabinet_t0_320x180.mcap");
    let out = tmp("vlm-replay.mcap");
    let graph = repo().join("graphs/ours-recorded-sensors.yml");
    let o = run(&[
        "run",
        graph.to_str().unwrap(),
        "--set",
        "vlm.backend=replay",
        "--set",
        "vlm.replay.recording=recordings/open_cabinet_t0_320x180.mcap",
        "--set",
        "executor.output_dir=out/vlm-replay-test",
        "--record",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("backend: replay"), "{}", text(&o));
    let bodies = |path: &std::path::Path, topic: &str| -> Vec<Vec<u8>> {
        dataflow_recording::read_messages(path)
            .unwrap()
            .into_iter()
            .filter(|m| m.topic == topic)
            .map(|m| m.body)
            .collect()
    };
    let answers = bodies(&out, "/vlm/answers");
    assert_eq!(answers.len(), 8, "three votes, a point, four rounds");
    assert_eq!(answers, bodies(&rec, "/vlm/answers"));
    assert_eq!(bodies(&out, "/executor/report"), bodies(&rec, "/executor/report"));
}

/// The trial lines a run printed, without the executor's log prefix.
fn printed_trial_lines(o: &std::process::Output) -> Vec<String> {
    text(o)
        .lines()
        .filter_map(|l| l.strip_prefix("[executor] "))
        .filter(|l| l.starts_with("TASK "))
        .map(String::from)
        .collect()
}

/// The trial lines a recording's reports hold.
fn recorded_trial_lines(rec: &std::path::Path) -> Vec<String> {
    dataflow_recording::read_messages(rec)
        .unwrap()
        .iter()
        .filter(|m| m.topic == "/executor/report")
        .map(|m| serde_json::from_slice::<serde_json::Value>(&m.body).unwrap()["line"].as_str().unwrap().to_string())
        .collect()
}
