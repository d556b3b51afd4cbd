//! Bad graph files: one test each, a specific message at a specific line:col, exit code 2,
//! and nothing started.

use crate::{graph, run, text};
use serde_json::json;

fn check_fails(file: &str, line_col: &str, message: &str) {
    let path = graph(&format!("bad/{file}"));
    let o = run(&["check", path.to_str().unwrap()]);
    let out = text(&o);
    assert_eq!(o.status.code(), Some(2), "{file}: {out}");
    let expected_prefix = format!("{}:{line_col}: error: ", path.display());
    assert!(out.contains(&expected_prefix), "{file}: expected `{expected_prefix}` in:\n{out}");
    assert!(out.contains(message), "{file}: expected `{message}` in:\n{out}");
    // `run` refuses the same file the same way, without starting a node.
    let o = run(&["run", path.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{file}: {}", text(&o));
    assert!(text(&o).contains("nothing was started"));
}

#[test]
fn yaml_syntax_error() {
    check_fails("syntax.yml", "5:1", "invalid graph");
}

#[test]
fn unknown_field() {
    check_fails("unknown_field.yml", "4:5", "unknown field `colour`");
}

#[test]
fn duplicate_id() {
    check_fails("duplicate_id.yml", "4:9", "duplicate node id `a`, first defined at line 2");
}

#[test]
fn dangling_input() {
    check_fails("dangling_input.yml", "7:11", "node `a` has no output `nothing`; expected one of: value");
}

#[test]
fn unknown_operator() {
    check_fails("unknown_operator.yml", "3:15", "unknown operator `no-such-operator`, expected one of:");
}

#[test]
fn bad_operator_config() {
    check_fails(
        "bad_config.yml",
        "4:21",
        "bad config for operator `test-source` at `count`: invalid type: string \"many\", expected u64",
    );
}

#[test]
fn port_type_mismatch() {
    check_fails(
        "type_mismatch.yml",
        "7:11",
        "port type mismatch: input `b.in` expects Counter, but `cam/depth` carries DepthImage",
    );
}

#[test]
fn id_with_slash() {
    check_fails("slash_id.yml", "2:9", "id `a/b` contains `/`");
}

#[test]
fn good_graphs_check_and_print_mermaid() {
    for g in ["pipeline.yml", "frames.yml", "external.yml", "failing.yml"] {
        let o = run(&["check", graph(g).to_str().unwrap()]);
        assert!(o.status.success(), "{g}: {}", text(&o));
    }
    let o = run(&["graph", graph("pipeline.yml").to_str().unwrap()]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.starts_with("flowchart LR"), "{out}");
    assert!(out.contains("pinger -->|ping| ponger") && out.contains("ponger -->|pong| pinger"), "{out}");
}

#[test]
fn set_overrides_reach_the_config_and_are_validated() {
    let g = graph("pipeline.yml");
    let g = g.to_str().unwrap();
    // A good override validates; it reaches the operator's typed config.
    let o = run(&["check", g, "--set", "source.count=5"]);
    assert!(o.status.success(), "{}", text(&o));
    let o = run(&["check", g, "--set", "source.count=many"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        text(&o).contains("bad config for operator `test-source` at `count`: invalid type: string \"many\""),
        "{}",
        text(&o)
    );
    let o = run(&["check", g, "--set", "nobody.count=5"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o).contains("--set `nobody.count=5`: no node `nobody`"), "{}", text(&o));
    let o = run(&["check", g, "--set", "source"]);
    assert!(text(&o).contains("expected node.key=value"), "{}", text(&o));
    // The default graph takes a real VLM endpoint and an HTTP segmentation service unchanged.
    let main = crate::repo().join("dataflow.yml");
    let o = run(&[
        "check",
        main.to_str().unwrap(),
        "--set",
        "vlm.backend=openai",
        "--set",
        "vlm.openai.base_url=http://127.0.0.1:8000/v1",
        "--set",
        "vlm.openai.model=gpt-4o",
        "--set",
        "vlm.openai.api_key_env=OPENAI_API_KEY",
        "--set",
        "segmentation.backend=http",
        "--set",
        "segmentation.http.url=http://127.0.0.1:8080/segment",
    ]);
    assert!(o.status.success(), "{}", text(&o));
}

/// `extends:` + `set:` files: the extended graph with the overrides; bad ones named.
#[test]
fn graph_extensions_apply_their_overrides_and_refuse_cycles_and_bad_sets() {
    let dir = std::env::temp_dir().join(format!("dataflow-extends-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let base = graph("pipeline.yml");
    let write = |name: &str, text: String| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let good = write("good.yml", format!("extends: {}\nset: [\"source.count=5\"]\n", base.display()));
    let o = run(&["check", good.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    // A chain, and the command line's --set after the file's (the later one wins).
    let chained = write("chained.yml", "extends: good.yml\n".into());
    let o = run(&["check", chained.to_str().unwrap(), "--set", "source.count=many"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("invalid type: string \"many\""), "{}", text(&o));
    let bad_set = write("bad_set.yml", format!("extends: {}\nset: [\"nobody.count=5\"]\n", base.display()));
    let o = run(&["check", bad_set.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        text(&o).contains("`set: nobody.count=5` of") && text(&o).contains("bad_set.yml: no node `nobody`"),
        "{}",
        text(&o)
    );
    let missing = write("missing.yml", "extends: nowhere.yml\n".into());
    let o = run(&["check", missing.to_str().unwrap()]);
    assert!(text(&o).contains("`extends: nowhere.yml`: no such graph file"), "{}", text(&o));
    write("a.yml", "extends: b.yml\n".into());
    let b = write("b.yml", "extends: a.yml\n".into());
    let o = run(&["check", b.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o).contains("`extends` forms a cycle"), "{}", text(&o));
    let unknown = write("unknown.yml", format!("extends: {}\nsett: []\n", base.display()));
    let o = run(&["check", unknown.to_str().unwrap()]);
    assert!(text(&o).contains("unknown.yml:2:1: error: invalid graph extension"), "{}", text(&o));
}

/// `nodes:` replaces a node of the extended graph by id (in place) or adds one, `remove:` drops
/// nodes; errors in those point at the extension file, not at the graph it extends.
#[test]
fn graph_extensions_replace_add_and_remove_nodes() {
    let dir = std::env::temp_dir().join(format!("dataflow-edits-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let base = graph("pipeline.yml");
    let write = |name: &str, text: &str| {
        let p = dir.join(name);
        std::fs::write(&p, format!("extends: {}\n{text}", base.display())).unwrap();
        p
    };
    let plan_of = |p: &std::path::Path| -> serde_json::Value {
        let o = run(&["check", "--print-plan", p.to_str().unwrap()]);
        assert!(o.status.success(), "{}", text(&o));
        serde_json::from_slice(&o.stdout).unwrap()
    };
    let edited = write(
        "edited.yml",
        "remove: [sink2]\nnodes:\n  - id: sink\n    operator: test-sink\n    config: {expect: 200}\n    inputs: {in: relay/out}\n  - id: tap\n    operator: test-sink\n    inputs: {in: source/value}\nset: [\"tap.expect=200\"]\n",
    );
    let plan = plan_of(&edited);
    let ids: Vec<&str> = plan["nodes"].as_array().unwrap().iter().map(|n| n["id"].as_str().unwrap()).collect();
    assert_eq!(
        ids,
        ["source", "relay", "sink", "pinger", "ponger", "tap"],
        "replaced in place, added at the end, removed"
    );
    let node = |id: &str| plan["nodes"].as_array().unwrap().iter().find(|n| n["id"] == id).unwrap().clone();
    assert_eq!(
        node("sink")["config"],
        json!({"expect": 200}),
        "the replacement's config, not the extended graph's hops: 1"
    );
    assert_eq!(node("tap")["config"], json!({"expect": 200}), "set applies to added nodes");
    assert_eq!(
        plan["base_dir"],
        json!(base.parent().unwrap().canonicalize().unwrap()),
        "runs in the extended graph's folder"
    );
    // An error inside a given node is reported in the extension file, at its line.
    let bad =
        write("bad_node.yml", "nodes:\n  - id: relay\n    operator: test-nonesuch\n    inputs: {in: source/value}\n");
    let o = run(&["check", bad.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("bad_node.yml:4:15: error:") && text(&o).contains("test-nonesuch"), "{}", text(&o));
    let ghost = write("ghost.yml", "remove: [ghost]\n");
    let o = run(&["check", ghost.to_str().unwrap()]);
    assert!(
        text(&o).contains("ghost.yml:2:10: error: no node `ghost` to remove; nodes: source, relay"),
        "{}",
        text(&o)
    );
    let both =
        write("both.yml", "remove: [sink]\nnodes:\n  - {id: sink, operator: test-sink, inputs: {in: relay/out}}\n");
    let o = run(&["check", both.to_str().unwrap()]);
    assert!(text(&o).contains("node `sink` is both removed and given under `nodes`"), "{}", text(&o));
    // An input left dangling by a removal is named where it is (the extended graph).
    let dangling = write("dangling.yml", "remove: [relay]\n");
    let o = run(&["check", dangling.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("pipeline.yml:") && text(&o).contains("relay"), "{}", text(&o));
}

/// Every graph shipped in graphs/ (each method of the paper's tables) is a valid graph.
#[test]
fn every_shipped_graph_checks() {
    let dir = crate::repo().join("graphs");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "yml") {
            let o = run(&["check", path.to_str().unwrap()]);
            assert!(o.status.success(), "{}: {}", path.display(), text(&o));
            n += 1;
        }
    }
    assert!(n >= 10, "{n} graphs in graphs/");
}

/// A graph that leaves a required input unbound is refused by `check` (exit 2), naming the
/// node, the input and its kind: before, `check` said ok and the run waited for ever (the
/// executor without `depth`, a node without `inputs:`), or ran differently (PIVOT(I)'s sampler
/// without `task`). Optional inputs are marked in `dataflow operators`.
#[test]
fn unbound_required_inputs_are_refused_by_check() {
    let dir = std::env::temp_dir().join(format!("dataflow-required-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let repo = crate::repo();
    let main = std::fs::read_to_string(repo.join("dataflow.yml")).unwrap();
    let write = |name: &str, text: String| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let refused = |path: &std::path::Path, want: &str| {
        let o = run(&["check", path.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(2), "{}", text(&o));
        assert!(text(&o).contains(want), "{}", text(&o));
    };
    // The default graph, with the executor's `depth: sim/depth` line dropped (in a folder of
    // its own: the bridge's program by its absolute path).
    assert_eq!(main.matches("      depth: sim/depth\n").count(), 1);
    let python = repo.join(".venv/bin/python").display().to_string();
    let no_depth =
        write("no-depth.yml", main.replacen("      depth: sim/depth\n", "", 1).replace(".venv/bin/python", &python));
    refused(
        &no_depth,
        "node `executor` leaves its required input `depth` (DepthImage) unbound: operator `episode-executor` needs it",
    );
    // A node with no `inputs:` at all: every required input named.
    let bare = write(
        "bare.yml",
        "nodes:\n  - id: src\n    operator: test-source\n  - id: ik\n    operator: ik-validator\n".into(),
    );
    refused(&bare, "bare.yml:4:5: error: node `ik` leaves its required input `request` (ValidationRequest) unbound");
    refused(&bare, "node `ik` leaves its required input `occupancy` (OccupancyGrid) unbound");
    // PIVOT(I)'s sampler without its task (it ran, on another random stream).
    let pivot = std::fs::read_to_string(repo.join("graphs/pivot-i.yml")).unwrap();
    let at = pivot.find("  - id: sampler\n").unwrap();
    let (head, sampler) = pivot.split_at(at);
    assert!(sampler.contains("      task: sim/task\n"), "{sampler}");
    let pivot = format!("{head}{}", sampler.replacen("      task: sim/task\n", "", 1))
        .replace("extends: ../dataflow.yml", &format!("extends: {}", repo.join("dataflow.yml").display()));
    refused(&write("pivot-i.yml", pivot), "node `sampler` leaves its required input `task` (Task) unbound");
    // Optional inputs are marked as such.
    let o = run(&["operators"]);
    assert!(text(&o).contains("map: OccupancyGrid (optional)"), "{}", text(&o));
    assert!(text(&o).contains("heatmap: EncodedImage (optional)"), "{}", text(&o));
    let _ = std::fs::remove_dir_all(&dir);
}

/// An external node's config is checked against the schema it ships (the simulator bridge's
/// `sim_bridge/config.schema.json`, the node's `config_schema:`): before, `--set sim.width=0`
/// passed `check` and the bridge died with a traceback (`-5`: `std::bad_alloc`), and an empty
/// episode list ran nothing and exited 0.
#[test]
fn external_configs_are_checked_against_their_schema() {
    let main = crate::repo().join("dataflow.yml");
    let main = main.to_str().unwrap();
    let refused = |set: &str, want: &[&str]| {
        let o = run(&["check", main, "--set", set]);
        let out = text(&o);
        assert_eq!(o.status.code(), Some(2), "{set}: {out}");
        for w in want {
            assert!(out.contains(w), "{set}: expected `{w}` in:\n{out}");
        }
    };
    refused(
        "sim.width=0",
        &[
            "dataflow.yml:",
            "bad config for node `sim` at `width`: 0 is less than the minimum of 16 (schema sim_bridge/config.schema.json)",
        ],
    );
    refused("sim.height=-5", &["bad config for node `sim` at `height`: -5 is less than the minimum of 16"]);
    refused("sim.width=320.5", &["at `width`: 320.5 is not of type \"integer\""]);
    refused("sim.episodes=[{task: fly, trial: 0}]", &["at `episodes[0].task`"]);
    refused(
        "sim.widht=320",
        &["bad config for node `sim`: Additional properties are not allowed ('widht' was unexpected; allowed: "],
    );
    refused("executor.episodes=[]", &["bad config for operator `episode-executor` at `episodes`: is empty"]);
    let o = run(&["check", main, "--set", "sim.width=320", "--set", "sim.height=180"]);
    assert!(o.status.success(), "{}", text(&o));
}
