//! Graph runs: processes, cycles, shared-memory frames, external Python nodes, failures,
//! signals, and recordings read back by the Python `mcap` package.

use std::time::{Duration, Instant};

use serde_json::json;

use crate::{check_mcap, dataflow, graph, repo, run, serial, text, tmp};

/// Runs `tests/graphs/<name>` with `extra` arguments, recorded to a fresh temporary file;
/// returns what it printed and the recording.
fn run_recorded(name: &str, extra: &[&str]) -> (std::process::Output, std::path::PathBuf) {
    let rec = tmp(&name.replace(".yml", ".mcap"));
    let g = graph(name);
    let mut args = vec!["run", g.to_str().unwrap()];
    args.extend_from_slice(extra);
    args.extend(["--record", rec.to_str().unwrap()]);
    (run(&args), rec)
}

#[test]
fn pipeline_with_cycle_runs_to_completion_in_order() {
    let _turn = serial();
    let (o, rec) = run_recorded("pipeline.yml", &[]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("graph completed"), "{}", text(&o));
    // Every message of every edge is in the recording, readable by the official reader.
    check_mcap(
        &rec,
        json!({
            "/source/value": {"count": 200, "schema": "Counter", "encoding": "json"},
            "/relay/out": {"count": 200},
            "/sink/seen": {"count": 200},
            "/pinger/ping": {"count": 200},
            "/ponger/pong": {"count": 200},
            "/pinger/done": {"count": 200},
            "/sink2/seen": {"count": 200},
        }),
    );
    let info = run(&["record-info", rec.to_str().unwrap()]);
    assert!(info.status.success(), "{}", text(&info));
    assert!(text(&info).contains("/ponger/pong"), "{}", text(&info));
}

#[test]
fn frames_cross_processes_bit_identical_in_shared_memory() {
    let _turn = serial();
    let (o, rec) = run_recorded("frames.yml", &[]);
    assert!(o.status.success(), "{}", text(&o));
    let summary = check_mcap(
        &rec,
        json!({
            "/camera/rgb": {"count": 5, "schema": "Image", "encoding": "dataflow.binary"},
            "/camera/depth": {"count": 5, "schema": "DepthImage"},
            "/camera/rgb/foxglove": {"count": 5, "schema": "foxglove.RawImage", "encoding": "json"},
            "/checker/checked": {"count": 5},
        }),
    );
    assert_eq!(summary["counts"]["/checker/checked"], 5);
    // The checker read every frame in place in shared memory and found it bit-identical
    // (it fails the run otherwise); its verdicts are in the recording.
    let msgs = dataflow_recording::read_messages(&rec).unwrap();
    let checked: Vec<serde_json::Value> = msgs
        .iter()
        .filter(|m| m.topic == "/checker/checked")
        .map(|m| serde_json::from_slice(&m.body).unwrap())
        .collect();
    assert_eq!(checked.len(), 5);
    for (i, c) in checked.iter().enumerate() {
        assert_eq!(c["index"], i as u64);
        assert_eq!(c["bytes"], 1280 * 720 * 7);
        assert_eq!(c["zero_copy"], true, "frame {i} was not read in place: {c}");
    }
}

/// A producer that finishes and exits before its consumer has read anything: iceoryx2 unlinks a
/// publisher's data segments with its process, so the consumer lost every queued frame and
/// the end of stream, and waited forever (1 run in 14 of `frames.yml` here, and a CI timeout).
/// Finished nodes now stay alive until the whole graph has finished.
#[test]
fn frames_reach_a_consumer_that_starts_after_its_producer_finished() {
    let _turn = serial();
    let (o, rec) = run_recorded("frames-late-consumer.yml", &[]);
    assert!(o.status.success(), "{}", text(&o));
    let summary = check_mcap(&rec, json!({"/camera/rgb": {"count": 5}, "/checker/checked": {"count": 5}}));
    assert_eq!(summary["counts"]["/checker/checked"], 5);
}

/// The other side of lingering: a consumer that finishes early drops its subscriptions, so a
/// producer that goes on is not held up by its full queue (it was, until they were dropped).
#[test]
fn a_consumer_that_finishes_early_does_not_hold_up_its_producer() {
    let _turn = serial();
    let (o, rec) = run_recorded("early-finish.yml", &[]);
    assert!(o.status.success(), "{}", text(&o));
    check_mcap(
        &rec,
        json!({"/source/value": {"count": 500}, "/quitter/seen": {"count": 5}, "/sink/seen": {"count": 500}}),
    );
}

#[test]
fn external_python_node_publishes_into_and_receives_from_the_graph() {
    let _turn = serial();
    crate::venv_python();
    let (o, rec) = run_recorded("external.yml", &[]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("[py-sink] received 50 messages in order"), "{}", text(&o));
    check_mcap(
        &rec,
        json!({
            "/py-source/value": {"count": 50, "schema": "Counter"},
            "/relay/out": {"count": 50, "schema": "Counter"},
        }),
    );
}

#[test]
fn failing_node_stops_the_graph_and_the_recording_keeps_what_was_published() {
    let _turn = serial();
    let (o, rec) = run_recorded("failing.yml", &[]);
    let out = text(&o);
    assert_eq!(o.status.code(), Some(1), "{out}");
    assert!(out.contains("node `broken` failed: it exited with code 1"), "{out}");
    assert!(out.contains("failing after 20 messages, as configured"), "stderr tail names the cause: {out}");
    let summary = check_mcap(&rec, json!({"/broken/out": {"count": 20}, "/sink/seen": {"count": 20}}));
    assert!(summary["counts"]["/source/value"].as_u64().unwrap() >= 21, "{summary}");
}

#[test]
fn crashing_node_is_named() {
    let _turn = serial();
    let o = run(&["run", graph("crashing.yml").to_str().unwrap()]);
    let out = text(&o);
    assert_eq!(o.status.code(), Some(1), "{out}");
    assert!(out.contains("node `broken` failed: it was killed by signal 6"), "{out}");
    assert!(out.contains("aborting after 20 messages"), "{out}");
}

/// Starts `slow.yml`, waits until the supervisor says the graph started and a little more,
/// sends `signal`, and returns the run's exit status, its stderr and how long the stop took.
fn interrupt_slow_run(signal: i32, record: Option<&std::path::Path>) -> (std::process::ExitStatus, String, Duration) {
    let (status, err, took, _) = interrupt_slow_run_after(signal, record, Duration::from_millis(500));
    (status, err, took)
}

/// [`interrupt_slow_run`], `after` the graph started; also the supervisor's pid.
fn interrupt_slow_run_after(
    signal: i32,
    record: Option<&std::path::Path>,
    after: Duration,
) -> (std::process::ExitStatus, String, Duration, u32) {
    use std::io::BufRead;
    let mut args = vec!["run".to_string(), graph("slow.yml").to_string_lossy().into_owned()];
    if let Some(r) = record {
        args.extend(["--record".to_string(), r.to_string_lossy().into_owned()]);
    }
    let mut child = dataflow()
        .args(&args)
        .current_dir(repo())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let reader = std::thread::spawn(move || {
        let mut all = String::new();
        for line in std::io::BufReader::new(stderr).lines().map_while(Result::ok) {
            if line.contains("graph started") {
                let _ = tx.send(());
            }
            all.push_str(&line);
            all.push('\n');
        }
        all
    });
    rx.recv_timeout(Duration::from_secs(60)).expect("the graph started");
    std::thread::sleep(after);
    // SAFETY: plain kill(2) on our own child.
    unsafe { libc::kill(child.id() as i32, signal) };
    let start = Instant::now();
    let status = child.wait().unwrap();
    let took = start.elapsed();
    (status, reader.join().unwrap(), took, child.id())
}

#[test]
fn sigint_stops_gracefully_and_finalises_the_recording() {
    let _turn = serial();
    let rec = tmp("sigint.mcap");
    let (status, err, took) = interrupt_slow_run(libc::SIGINT, Some(&rec));
    assert!(took < Duration::from_secs(10), "stopping took {took:?}");
    assert_eq!(status.code(), Some(130), "{err}");
    assert!(err.contains("graph stopped by signal 2"), "{err}");
    let summary = check_mcap(&rec, json!({}));
    let sent = summary["counts"]["/source/value"].as_u64().unwrap();
    let seen = summary["counts"]["/sink/seen"].as_u64().unwrap();
    assert!(sent > 10, "{summary}");
    assert!(seen + 2 >= sent, "the sink saw what was sent up to the stop: {summary}");
}

#[test]
fn sigterm_stops_gracefully_too() {
    let _turn = serial();
    let (status, err, _) = interrupt_slow_run(libc::SIGTERM, None);
    assert_eq!(status.code(), Some(143), "{err}");
    assert!(err.contains("graph stopped by signal 15"), "{err}");
}

/// `--timeout`: a graph still running after it is stopped like SIGTERM would (exit code 124, as
/// timeout(1)), names what had not finished, and keeps what was recorded.
#[test]
fn a_run_past_its_timeout_stops_and_keeps_its_recording() {
    let _turn = serial();
    let (o, rec) = run_recorded("slow.yml", &["--timeout", "1"]);
    let out = text(&o);
    assert_eq!(o.status.code(), Some(124), "{out}");
    assert!(out.contains("still running after the --timeout of 1s (not finished: source, sink)"), "{out}");
    let summary = check_mcap(&rec, json!({}));
    assert!(summary["counts"]["/source/value"].as_u64().unwrap() > 0, "{summary}");
    let o = run(&["run", graph("slow.yml").to_str().unwrap(), "--timeout", "0"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("--timeout 0: expected a positive number of seconds"), "{}", text(&o));
}

/// The stall detector: a graph that stalls by design (`tests/graphs/stall.yml`: a producer that
/// goes silent without finishing) is stopped once nothing has moved for `--stall-timeout`,
/// names each waiting node and the inputs it has not heard from, exits 1 and keeps its
/// recording. Before, such a run waited silently until a signal.
#[test]
fn a_stalled_graph_is_stopped_and_the_waiting_nodes_are_named() {
    let _turn = serial();
    let started = Instant::now();
    let (o, rec) = run_recorded("stall.yml", &["--stall-timeout", "2"]);
    let took = started.elapsed();
    let out = text(&o);
    assert_eq!(o.status.code(), Some(1), "{out}");
    assert!(took < Duration::from_secs(20), "stopped {took:?} after the start: {out}");
    assert!(out.contains("graph stalled: nothing moved on any edge for 2 s while nodes waited on inputs"), "{out}");
    assert!(out.contains("`lonely`: has not heard from in"), "{out}");
    assert!(out.contains("`relay`: waits for more; frames so far: in 2"), "{out}");
    assert!(out.contains("not waiting, and silent: `source` (a source), `silent` (a source)"), "{out}");
    let summary = check_mcap(&rec, json!({}));
    assert_eq!(summary["counts"]["/sink/seen"], 2, "{summary}");
    let o = run(&["run", graph("stall.yml").to_str().unwrap(), "--stall-timeout=-1"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("--stall-timeout -1: expected a number of seconds, 0 for never"), "{}", text(&o));
}

#[test]
fn stale_shared_memory_of_a_killed_run_is_cleaned_at_start() {
    let _turn = serial();
    // SIGKILL the supervisor: its nodes die with it (PDEATHSIG) and leave their iceoryx2
    // resources behind.
    let (status, _, _) = interrupt_slow_run(libc::SIGKILL, None);
    assert_eq!(status.code(), None, "killed");
    std::thread::sleep(Duration::from_millis(300));
    let dead_before = dead_iceoryx2_nodes();
    assert!(dead_before > 0, "the killed run left dead iceoryx2 nodes behind");
    let o = run(&["run", graph("pipeline.yml").to_str().unwrap()]);
    let out = text(&o);
    assert!(o.status.success(), "{out}");
    assert!(out.contains("removed stale iceoryx2 resources of"), "the next run cleans up after the killed one: {out}");
    // Other programs on the machine may die meanwhile; ours must be gone.
    assert!(dead_iceoryx2_nodes() < dead_before, "dead nodes: {} before, {} after", dead_before, dead_iceoryx2_nodes());
}

/// `kill -9` of the supervisor mid-run: `record-info` says the recording is not finalised and
/// counts what is readable (the recorder closes a chunk every second, so 3.5 s of run leave
/// complete chunks); the next start leaves no process and no temp folder of the killed run;
/// `dataflow recover` writes a copy that the official Python reader opens with its summary,
/// holding every message of the complete chunks. Before: "Bad magic number".
#[test]
fn a_killed_supervisor_s_recording_is_named_unfinished_and_recovers() {
    let _turn = serial();
    let rec = tmp("killed.mcap");
    let (status, _, _, pid) = interrupt_slow_run_after(libc::SIGKILL, Some(&rec), Duration::from_millis(3500));
    assert_eq!(status.code(), None, "killed");
    let o = run(&["record-info", rec.to_str().unwrap()]);
    let out = text(&o);
    assert_eq!(o.status.code(), Some(1), "{out}");
    assert!(out.contains("NOT FINALISED"), "{out}");
    let counted = |out: &str, before: &str| -> u64 {
        let at = out.find(before).unwrap_or_else(|| panic!("`{before}` in {out}"));
        out[..at].split_whitespace().last().unwrap().parse().unwrap()
    };
    let readable = counted(&out, " messages in ");
    let chunks = counted(&out, " complete chunks");
    assert!(chunks >= 2 && readable > 0, "a chunk closed each second: {out}");
    // The next start cleans up after the killed run: no process, no temp folder of it.
    std::thread::sleep(Duration::from_millis(300));
    let o = run(&["run", graph("pipeline.yml").to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    let marker = format!("dataflow-r{pid}x");
    let left: Vec<String> = std::fs::read_dir(std::env::temp_dir())
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
        .filter(|n| n.starts_with(&marker))
        .collect();
    assert!(left.is_empty(), "temp folders of the killed run: {left:?}");
    let alive: Vec<String> = std::fs::read_dir("/proc")
        .unwrap()
        .filter_map(|e| std::fs::read(e.ok()?.path().join("cmdline")).ok())
        .map(|c| String::from_utf8_lossy(&c).replace('\0', " "))
        .filter(|c| c.contains(&marker))
        .collect();
    assert!(alive.is_empty(), "processes of the killed run: {alive:?}");
    // Recovered: finalised, every message of the complete chunks, readable by the official reader.
    let copy = tmp("killed-recovered.mcap");
    let _ = std::fs::remove_file(&copy);
    let o = run(&["recover", rec.to_str().unwrap(), copy.to_str().unwrap()]);
    let out = text(&o);
    assert!(o.status.success(), "{out}");
    assert!(out.contains(&format!("recovered {readable} messages of {chunks} complete chunks")), "{out}");
    let summary = check_mcap(&copy, json!({}));
    let total: u64 = summary["counts"].as_object().unwrap().values().map(|v| v.as_u64().unwrap()).sum();
    assert_eq!(total, readable, "{summary}");
    let o = run(&["record-info", copy.to_str().unwrap()]);
    assert!(o.status.success() && text(&o).contains("integrity: intact"), "{}", text(&o));
}

/// Three flipped bytes in a reference recording are reported as a damaged file, naming the
/// chunk and its offset, by `record-info` and by `replay`; no operator is named. Before,
/// `record-info` saw nothing and `replay` said `backproject DIFFERS`.
#[test]
fn a_corrupt_recording_is_reported_corrupt_never_as_an_operator_difference() {
    let original = repo().join("recordings/open_cabinet_t0_320x180.mcap");
    let mut bytes = std::fs::read(&original).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid..mid + 3].iter_mut().for_each(|b| *b ^= 0xFF);
    let flipped = tmp("flipped.mcap");
    std::fs::write(&flipped, &bytes).unwrap();
    for command in ["record-info", "replay"] {
        let o = run(&[command, flipped.to_str().unwrap()]);
        let out = text(&o);
        assert_eq!(o.status.code(), Some(1), "{command}: {out}");
        assert!(out.contains("CORRUPT: ") && out.contains(" at byte "), "{command}: {out}");
        assert!(out.contains("not a difference of any operator"), "{command}: {out}");
        assert!(!out.contains("DIFFERS") && !out.contains("backproject"), "{command}: {out}");
    }
}

fn dead_iceoryx2_nodes() -> usize {
    dataflow_runtime::transport::dead_iceoryx2_nodes()
}

#[test]
fn sim_bridge_runs_as_a_graph_node_and_rust_decodes_its_messages() {
    let _turn = serial();
    crate::venv_python();
    let (o, rec) = run_recorded("sim.yml", &[]);
    assert!(o.status.success(), "{}", text(&o));
    let summary = check_mcap(
        &rec,
        json!({
            "/sim/rgb": {"count": 1, "schema": "Image"},
            "/sim/depth": {"count": 1, "schema": "DepthImage"},
            "/sim/task": {"count": 1, "schema": "Task"},
            "/sim/ground_truth": {"count": 1, "schema": "GroundTruth"},
            "/sim/occupancy/foxglove": {"count": 1, "schema": "foxglove.Grid"},
        }),
    );
    // One decoded message per message the bridge published.
    let published: u64 =
        ["rgb", "depth", "segmentation", "camera_info", "base_pose", "occupancy", "task", "ground_truth", "outcome"]
            .iter()
            .map(|o| summary["counts"][format!("/sim/{o}")].as_u64().unwrap_or(0))
            .sum();
    assert!(published >= 9, "{summary}");
    assert_eq!(summary["counts"]["/decode/decoded"].as_u64(), Some(published), "{summary}");
}

/// The reference recordings (recordings/README.md; `scripts/record-references.sh` makes them):
/// file and the episode it holds.
const REFERENCES: [(&str, &str); 3] = [
    ("open_cabinet_t0_320x180.mcap", "{task: open_cabinet, trial: 0}"),
    ("throw_can_t0_320x180.mcap", "{task: throw_can, trial: 0}"),
    ("open_dishwasher_t1_320x180.mcap", "{task: open_dishwasher, trial: 1}"),
];

#[test]
fn reference_recordings_replay_and_a_perturbed_operator_does_not() {
    let _turn = serial();
    let g = graph("../../graphs/ours-small.yml");
    for (file, episode) in REFERENCES {
        let rec = repo().join("recordings").join(file);
        let episodes = format!("executor.episodes=[{episode}]");
        let o = run(&["replay", rec.to_str().unwrap(), g.to_str().unwrap(), "--set", &episodes]);
        let out = text(&o);
        assert!(o.status.success(), "{file}: {out}");
        assert!(out.contains("replay: 11 of 11 nodes reproduced their recorded outputs"), "{file}: {out}");
        // The recording says how it was made (graph, --set, seed, commit, the resolved plan) and
        // replays with no other argument.
        let info = text(&run(&["record-info", rec.to_str().unwrap()]));
        let overrides = serde_json::to_string(&[&episodes]).unwrap();
        for line in
            ["  seed: 0", "  graph: graphs/ours-small.yml", &format!("  overrides: {overrides}"), "  git_commit: "]
        {
            assert!(info.contains(line), "{file}: no `{line}` in\n{info}");
        }
        assert!(info.contains("attachment: dataflow/plan.json (application/json"), "{file}: {info}");
        assert!(info.contains("attachment: dataflow/graph/ours-small.yml (application/yaml"), "{file}: {info}");
        let o = run(&["replay", rec.to_str().unwrap()]);
        let out = text(&o);
        assert!(o.status.success(), "{file}: {out}");
        assert!(out.contains("replay: 11 of 11 nodes reproduced their recorded outputs"), "{file}: {out}");
        // A changed config needs the graph: the stored plan is resolved already.
        let o = run(&["replay", rec.to_str().unwrap(), "--set", "sampler.sampler.r_star=0.6"]);
        assert_eq!(o.status.code(), Some(2), "{file}: {}", text(&o));
        assert!(text(&o).contains("replay --set needs a GRAPH"), "{file}: {}", text(&o));
        // The sampler with r* = 0.6 m instead of the paper's 0.7 m: its candidates differ from
        // the first message on, and only its outputs (the others are fed the recorded messages).
        let o = run(&[
            "replay",
            rec.to_str().unwrap(),
            g.to_str().unwrap(),
            "--set",
            &episodes,
            "--set",
            "sampler.sampler.r_star=0.6",
        ]);
        let out = text(&o);
        assert_eq!(o.status.code(), Some(1), "{file}: {out}");
        assert!(out.contains("sampler          DIFFERS"), "{file}: {out}");
        assert!(out.contains("output `candidates`: message 0 differs"), "{file}: {out}");
        assert!(out.contains("replay: 10 of 11 nodes reproduced their recorded outputs"), "{file}: {out}");
    }
}

/// The same graph with a recording as the sensor source: `graphs/ours-recorded-sensors.yml`
/// is the default graph with node `sim` swapped for `recorded-sensors`. It reproduces the
/// recorded episode's trial report exactly; a changed method asks the recording for a command
/// it never saw, and the run stops naming both.
#[test]
fn the_default_graph_runs_on_a_recording_in_place_of_the_simulator() {
    let _turn = serial();
    // Every node but `sim` is the default graph's, as resolved (operator, inputs, config; but
    // the executor's episodes and output folder, and the transports: the stand-in is a built-in
    // operator, so its edges are iceoryx2 where the Python bridge's are Zenoh).
    let plan = |file: &str| -> Vec<serde_json::Value> {
        let o = run(&["check", "--print-plan", file]);
        assert!(o.status.success(), "{}", text(&o));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        v["nodes"].as_array().unwrap().clone()
    };
    let (default, recorded) = (plan("dataflow.yml"), plan("graphs/ours-recorded-sensors.yml"));
    assert_eq!(default.len(), recorded.len());
    for (d, r) in default.iter().zip(&recorded) {
        assert_eq!(d["id"], r["id"]);
        if d["id"] == "sim" {
            assert_eq!(r["kind"]["name"].as_str(), Some("recorded-sensors"), "{r}");
            continue;
        }
        let own = |n: &serde_json::Value| {
            let mut n = n.clone();
            if let Some(c) = n["config"].as_object_mut() {
                for k in ["episodes", "output_dir"] {
                    c.remove(k);
                }
            }
            for ports in ["inputs", "outputs"] {
                for port in n[ports].as_array_mut().unwrap() {
                    let port = port.as_object_mut().unwrap();
                    for k in ["transport", "iceoryx2", "zenoh"] {
                        port.remove(k);
                    }
                }
            }
            n
        };
        assert_eq!(own(d), own(r), "{:?}", d["id"]);
    }

    let rec = repo().join("recordings/open_cabinet_t0_320x180.mcap");
    let recorded_report = dataflow_recording::read_messages(&rec)
        .unwrap()
        .into_iter()
        .find(|m| m.topic == "/executor/report")
        .expect("a recorded report");
    let report: serde_json::Value = serde_json::from_slice(&recorded_report.body).unwrap();
    let g = repo().join("graphs/ours-recorded-sensors.yml");
    let o = run(&["run", g.to_str().unwrap()]);
    let out = text(&o);
    assert!(o.status.success(), "{out}");
    assert!(out.contains("sensors from the RECORDING"), "the stand-in says what it is: {out}");
    let line = report["line"].as_str().unwrap();
    assert!(out.contains(&format!("[executor] {line}")), "expected the recorded line `{line}` in:\n{out}");

    let o = run(&["run", g.to_str().unwrap(), "--set", "sampler.sampler.r_star=0.6"]);
    let out = text(&o);
    assert_ne!(o.status.code(), Some(0), "{out}");
    assert!(out.contains("differs from the recording: recorded {\"type\":\"move_base\""), "{out}");
}

/// `dataflow bench tasks` on a small subset (CI): two methods on one trial of one task at
/// 320x180, plus a two-level noise sweep; tasks.json and tasks.md have the tables' shape.
#[test]
fn bench_tasks_runs_a_small_subset_and_writes_the_tables() {
    let _turn = serial();
    crate::venv_python();
    let target = tmp("bench-target");
    let mut cmd = crate::dataflow();
    cmd.args([
        "bench",
        "tasks",
        "--trials",
        "1",
        "--tasks",
        "open_cabinet",
        "--methods",
        "object-center-astar,ours",
        "--sweep-methods",
        "ours",
        "--noise-levels",
        "0,1",
        "--camera",
        "320x180",
    ])
    .env("CARGO_TARGET_DIR", &target)
    .current_dir(repo());
    let o = crate::output_within(cmd, crate::RUN_LIMIT);
    let out = text(&o);
    assert!(o.status.success(), "{out}");
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(target.join("bench/tasks.json")).unwrap()).unwrap();
    assert_eq!(summary["backend"]["vlm_backend"], "simulated");
    let methods = summary["methods"].as_array().unwrap();
    assert_eq!(
        methods.iter().map(|m| m["method"].as_str().unwrap()).collect::<Vec<_>>(),
        ["object-center-astar", "ours"]
    );
    for m in methods {
        let t = &m["tasks"]["open_cabinet"];
        assert_eq!(t["trials"], 1, "{m}");
        let failures: u64 = t["failures"].as_object().unwrap().values().map(|v| v.as_u64().unwrap()).sum();
        assert_eq!(
            t["successes"].as_u64().unwrap() + failures,
            1,
            "every trial is a success or a failure of a named kind: {m}"
        );
        assert!(!t["failures"].as_object().unwrap().contains_key("run_failed"), "{m}");
    }
    assert_eq!(summary["noise_sweep"].as_array().unwrap().len(), 2, "{summary}");
    let md = std::fs::read_to_string(target.join("bench/tasks.md")).unwrap();
    assert!(
        md.contains("| Object Center + A* |") && md.contains("| Open Cabinet |") && md.contains("SIMULATED"),
        "{md}"
    );
    assert!(md.contains("Projection ablation") && md.contains("Needs a real VLM"), "{md}");
    // The first trial's figures of the ranked method: a heat map per round.
    let heatmaps = methods[1]["figures"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|f| f.as_str().unwrap().contains("heatmap_round"))
        .count();
    assert!(
        heatmaps == 4
            || methods[1]["tasks"]["open_cabinet"]["failures"].as_object().unwrap().contains_key("no_direction"),
        "{summary}"
    );
}

/// The projection ablation (`--methods 'ablation-*'`) is refused without a VLM endpoint, before
/// anything runs, naming what is missing; with one (the VLM crate's mock of an OpenAI-compatible
/// server, answering every query validly from its schema) its four variants run, the answers
/// come from the endpoint, and tasks.md has the ablation's table beside the paper's figures.
#[test]
fn bench_tasks_runs_the_projection_ablation_against_an_endpoint_and_refuses_without_one() {
    use dataflow_vlm::mock::{MockServer, valid_answers};
    let _turn = serial();
    crate::venv_python();
    let target = tmp("bench-ablation");
    let bench = |extra: &[&str]| {
        let mut cmd = crate::dataflow();
        cmd.args(["bench", "tasks", "--methods", "ablation-*", "--trials", "1", "--tasks", "open_cabinet"])
            .args(["--camera", "320x180"])
            .args(extra)
            .env_remove("OPENAI_API_KEY")
            .env("CARGO_TARGET_DIR", &target)
            .current_dir(repo());
        crate::output_within(cmd, crate::RUN_LIMIT)
    };
    let o = bench(&[]);
    let out = text(&o);
    assert_eq!(o.status.code(), Some(1), "{out}");
    assert!(
        out.contains("no VLM endpoint configured for method `ablation-full`")
            && out.contains("OPENAI_API_KEY")
            && out.contains("--set vlm.openai.base_url="),
        "{out}"
    );
    assert!(!target.join("bench/tasks").exists(), "refused before any run");
    let o = bench(&["--set", "vlm.backend=simulated"]);
    assert!(text(&o).contains("needs a real VLM, and its `vlm` node would use the simulated one"), "{}", text(&o));

    let server = MockServer::start(valid_answers(Duration::ZERO)).unwrap();
    let url = format!("vlm.openai.base_url={}", server.base_url());
    let o = bench(&["--set", &url, "--set", "vlm.openai.api_key_env=null"]);
    let out = text(&o);
    assert!(o.status.success(), "{out}");
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(target.join("bench/tasks.json")).unwrap()).unwrap();
    let rows = summary["projection_ablation"].as_array().unwrap_or_else(|| panic!("{summary}"));
    assert_eq!(
        rows.iter().map(|r| r["method"].as_str().unwrap()).collect::<Vec<_>>(),
        ["ablation-full", "ablation-no-arrows", "ablation-no-direction", "ablation-no-projection"]
    );
    for r in rows {
        assert_eq!(r["trials"], 1, "{r}");
        assert!(r["vlm"].as_str().unwrap().contains(&server.base_url()), "{r}");
    }
    for m in summary["methods"].as_array().unwrap() {
        assert!(!m["tasks"]["open_cabinet"]["failures"].as_object().unwrap().contains_key("run_failed"), "{m}");
    }
    assert!(summary["noise_sweep"].as_array().unwrap().is_empty(), "no sweep of the simulated VLM: {summary}");
    // Every variant asked the endpoint: at least the three direction votes of each.
    let asked = server.requests().iter().filter(|r| r.path.ends_with("/chat/completions")).count();
    assert!(asked >= 4 * 3, "{asked} requests");
    let md = std::fs::read_to_string(target.join("bench/tasks.md")).unwrap();
    assert!(md.contains("| No 12 Arrows |") && md.contains("| 80% |") && md.contains(&server.base_url()), "{md}");
}

/// A node gets its inputs in the order they were published across them, not input by input:
/// the consumer declares `odd` before `even` and starts with both queues full, and requires
/// 0, 1, 2, ... (before, it got 1, 3, 5, ... first; the sampler likewise took an affordance
/// point before the X_free published ahead of it, see `runtime/src/node.rs`, `Inbox`).
#[test]
fn a_node_gets_its_inputs_in_publish_order() {
    let _turn = serial();
    let o = run(&["run", graph("ordered-inputs.yml").to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
}

/// The Foxglove / Lichtblick layout in `docs/` opens topics that a recording of the default
/// graph has: every topic it names (image, calibration, the 3-D scene's, the reports) is a
/// channel of the reference recording.
#[test]
fn the_viewer_layout_names_only_recorded_topics() {
    let layout: serde_json::Value =
        serde_json::from_slice(&std::fs::read(repo().join("docs/foxglove-layout.json")).unwrap()).unwrap();
    fn topics_of(v: &serde_json::Value, out: &mut Vec<String>) {
        match v {
            serde_json::Value::String(s) if s.starts_with('/') => out.push(s.clone()),
            serde_json::Value::Object(m) => {
                for (k, v) in m {
                    if k.starts_with('/') {
                        out.push(k.clone());
                    }
                    topics_of(v, out);
                }
            }
            serde_json::Value::Array(a) => a.iter().for_each(|v| topics_of(v, out)),
            _ => {}
        }
    }
    let mut named = Vec::new();
    topics_of(&layout, &mut named);
    assert!(named.len() >= 10, "{named:?}");
    let rec = repo().join("recordings/open_cabinet_t0_320x180.mcap");
    let info = text(&run(&["record-info", rec.to_str().unwrap()]));
    let recorded: Vec<&str> =
        info.lines().filter(|l| l.starts_with('/')).filter_map(|l| l.split_whitespace().next()).collect();
    for topic in &named {
        assert!(recorded.contains(&topic.as_str()), "the layout names {topic}, which the recording does not have");
    }
}

/// Each reference recording's 3-D scene, read with the official Python `mcap` package
/// (`tests/python/check_scene.py`): the camera info's transforms chain world -> base ->
/// head_camera, the point cloud view holds the back-projected points exactly, each round's
/// scene update shows as many numbered candidates as the sampler drew, and each validated
/// trajectory's robot is drawn body by body.
#[test]
fn recordings_hold_the_3d_scene() {
    for (file, _) in REFERENCES {
        let rec = repo().join("recordings").join(file);
        let o = std::process::Command::new(crate::venv_python())
            .arg(repo().join("tests/python/check_scene.py"))
            .arg(&rec)
            .output()
            .unwrap();
        assert!(o.status.success(), "{file}: {}", text(&o));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(v["tf_chain"], json!([["world", "base"], ["base", "head_camera"]]), "{file}: {v}");
        assert!(v["clouds"].as_u64().unwrap() >= 1, "{file}: {v}");
        assert!(v["clouds_equal_points"].as_array().unwrap().iter().all(|e| e == true), "{file}: {v}");
        let rounds = v["rounds"].as_array().unwrap();
        assert!(rounds.len() >= 4, "{file}: {v}");
        for r in rounds {
            assert_eq!(r[0], r[1], "{file}: the scene shows another number of candidates than the sampler drew: {v}");
        }
        // The robot stands in the scene at each validated configuration: every body drawn.
        let robots = v["robots"].as_array().unwrap();
        assert!(!robots.is_empty(), "{file}: no validated robot in the scene: {v}");
        for r in robots {
            assert!(r[0].as_u64().unwrap() >= 10 && r[0] == r[1] && r[2] == true, "{file}: {v}");
        }
    }
}

/// The README's picture of a run renders from a reference recording's view channels alone
/// (`scripts/render_scene.py`): a PNG of the asked size that is not the empty background.
#[test]
fn the_scene_of_a_recording_renders_to_a_png() {
    let out = tmp("scene.png");
    let o = std::process::Command::new(crate::venv_python())
        .arg(repo().join("scripts/render_scene.py"))
        .arg(repo().join("recordings/open_cabinet_t0_320x180.mcap"))
        .arg(&out)
        .args(["--width", "320", "--height", "180"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let png = std::fs::read(&out).unwrap();
    assert!(png.starts_with(b"\x89PNG\r\n\x1a\n"), "not a PNG");
    let (w, h) =
        (u32::from_be_bytes(png[16..20].try_into().unwrap()), u32::from_be_bytes(png[20..24].try_into().unwrap()));
    assert_eq!((w, h), (320, 180));
    let pixels = image::load_from_memory(&png).unwrap().to_rgb8();
    let colours: std::collections::BTreeSet<[u8; 3]> = pixels.pixels().map(|p| p.0).collect();
    assert!(colours.len() > 50, "{} colours: an empty picture", colours.len());
    // The robot's arm (orange, the arm's colour in the scene update) is in it.
    assert!(pixels.pixels().any(|p| p.0[0] > 150 && p.0[1] > 60 && p.0[1] < 140 && p.0[2] < 60), "no arm drawn");
}
