//! `dataflow replay REC.mcap GRAPH.yml`: re-runs every built-in operator of the graph on the
//! inputs it received in the recording, in recorded (publish-time) order, in this process, and
//! compares what it sends with what it sent then, output by output, byte for byte.
//!
//! External programs (the simulator) are not re-run: their recorded outputs are the replay's
//! sources. Operators see the same seed (`--seed`, which must be the run's), the same configs
//! (plus any `--set` overrides: a deliberately perturbed operator must show up as a mismatch).
//! Cross-input order is publish-time order, which is the order a node saw when its inputs were
//! not congested; a node whose output depends on a different interleaving shows as a mismatch
//! and is named.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Result, anyhow};
use dataflow_api::Registry;
use dataflow_api::frame::FrameHeader;
use dataflow_api::operator::testing::Captured;
use dataflow_api::operator::{Context, Flow, Received};

use crate::plan::{NodeKind, Plan};
use crate::record::{RecordedMessage, read_messages};

/// The result of replaying one node.
#[derive(Debug, Clone)]
pub struct NodeReplay {
    pub node: String,
    pub inputs_fed: usize,
    pub outputs_compared: usize,
    /// First difference per output, if any.
    pub mismatches: Vec<String>,
    /// The operator failed during the replay.
    pub error: Option<String>,
}

impl NodeReplay {
    pub fn ok(&self) -> bool {
        self.mismatches.is_empty() && self.error.is_none()
    }
}

/// Replays every built-in node of `plan` (or only `only`) against the recording.
pub fn replay(
    recording: &Path,
    plan: &Plan,
    registry: &Registry,
    seed: u64,
    only: Option<&str>,
) -> Result<Vec<NodeReplay>> {
    let messages = read_messages(recording)?;
    // Operators resolve relative paths in their configs against the graph's folder, as they do
    // in a run (the supervisor starts nodes there).
    std::env::set_current_dir(&plan.base_dir).map_err(|e| anyhow!("cannot enter {}: {e}", plan.base_dir.display()))?;
    let mut by_topic: BTreeMap<&str, Vec<&RecordedMessage>> = BTreeMap::new();
    for m in &messages {
        by_topic.entry(m.topic.as_str()).or_default().push(m);
    }
    let mut out = Vec::new();
    for node in &plan.nodes {
        let NodeKind::Operator { name } = &node.kind else { continue };
        if only.is_some_and(|o| o != node.id) {
            continue;
        }
        let desc = registry.get(name).ok_or_else(|| anyhow!("unknown operator `{name}`"))?;
        let mut report = NodeReplay {
            node: node.id.clone(),
            inputs_fed: 0,
            outputs_compared: 0,
            mismatches: Vec::new(),
            error: None,
        };
        let mut op = match (desc.build)(&node.config) {
            Ok(op) => op,
            Err(e) => {
                report.error = Some(format!("cannot build: {e}"));
                out.push(report);
                continue;
            }
        };
        // This node's inputs, merged in publish-time order (stable: file order on ties).
        let mut feed: Vec<(&str, &RecordedMessage)> = Vec::new();
        for input in &node.inputs {
            let topic = dataflow_recording::topic(&input.producer, &input.output);
            for m in by_topic.get(topic.as_str()).into_iter().flatten() {
                feed.push((input.name.as_str(), m));
            }
        }
        feed.sort_by_key(|(_, m)| m.log_time);
        let mut captured = Captured::default();
        let result = (|| -> Result<(), dataflow_api::OperatorError> {
            let mut ctx = Context::new(&node.id, seed, &mut captured);
            if op.on_start(&mut ctx)? == Flow::Finish {
                return Ok(());
            }
            if node.inputs.is_empty() {
                for _ in 0..10_000_000u64 {
                    if op.on_tick(&mut ctx)? == Flow::Finish {
                        break;
                    }
                }
                return Ok(());
            }
            for (name, m) in &feed {
                let header =
                    FrameHeader { kind: m.kind_id.unwrap_or(0), flags: 0, seq: 0, publish_time_ns: m.log_time };
                if op.on_input(Received { input: name, header, body: &m.body }, &mut ctx)? == Flow::Finish {
                    return Ok(());
                }
            }
            // The inputs end as they did in the run: external ones first, then the cycle's.
            if node.inputs.iter().any(|i| !i.in_cycle) && op.on_upstream_closed(&mut ctx)? == Flow::Finish {
                return Ok(());
            }
            for i in &node.inputs {
                if op.on_input_closed(&i.name, &mut ctx)? == Flow::Finish {
                    return Ok(());
                }
            }
            Ok(())
        })();
        report.inputs_fed = feed.len();
        if let Err(e) = result {
            report.error = Some(e.to_string());
        }
        for o in &node.outputs {
            let topic = format!("/{}/{}", node.id, o.name);
            let recorded: Vec<&[u8]> =
                by_topic.get(topic.as_str()).into_iter().flatten().map(|m| m.body.as_slice()).collect();
            let replayed: Vec<&[u8]> =
                captured.sent.iter().filter(|(out, _, _)| *out == o.name).map(|(_, _, b)| b.as_slice()).collect();
            report.outputs_compared += recorded.len();
            if let Some(i) = (0..recorded.len().max(replayed.len())).find(|&i| recorded.get(i) != replayed.get(i)) {
                let show = |b: Option<&&[u8]>| match b {
                    None => "(nothing)".to_string(),
                    Some(b) => match std::str::from_utf8(b) {
                        Ok(t) => t.chars().take(160).collect(),
                        Err(_) => format!("{} binary bytes", b.len()),
                    },
                };
                report.mismatches.push(format!(
                    "output `{}`: message {i} differs (recorded {} messages, replay sent {}): recorded {} / replayed {}",
                    o.name, recorded.len(), replayed.len(), show(recorded.get(i)), show(replayed.get(i))
                ));
            }
        }
        out.push(report);
    }
    Ok(out)
}
