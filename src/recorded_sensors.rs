//! `recorded-sensors`: a recording as the sensor source, in place of the simulator bridge.
//!
//! It has the bridge's ports (input `command`, outputs `rgb`, `depth`, `segmentation`,
//! `camera_info`, `base_pose`, `occupancy`, `task`, `ground_truth`, `outcome`) and answers the
//! k-th command with what the recorded node (default `sim`) published after the k-th recorded
//! command and before the next one, byte for byte, in recorded order. So the same graph runs on
//! live sensors or on a recording: swap the `sim` node for this operator (see
//! `graphs/ours-recorded-sensors.yml`).
//!
//! A recording cannot answer a command it never saw: with `strict` (default) a command that
//! differs from the recorded one (another base pose, another trial) stops the graph with an
//! error naming both; `strict: false` sends the recorded answer anyway and says so on stderr
//! (for sensor logs replayed through a changed method, where "what the robot saw then" is the
//! point). A command after the recording's last is always an error.

use std::collections::VecDeque;
use std::path::PathBuf;

use dataflow_api::message::{KindInfo, Message, kind_by_id};
use dataflow_api::messages::sensor::{CameraInfo, DEPTH, IMAGE, OCCUPANCY_GRID, Pose2, SEGMENTATION};
use dataflow_api::messages::sim::{GroundTruth, Outcome, SimCommand, Task};
use dataflow_api::operator::ConfigError;
use dataflow_api::{Context, Flow, Operator, OperatorDescriptor, OperatorError, PortSpec, Ports, Received};
use serde::{Deserialize, Serialize};

use crate::record::read_messages;

/// Config of `recorded-sensors`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordedSensorsConfig {
    /// The MCAP recording (relative to the graph file's folder).
    pub recording: PathBuf,
    /// The recorded node whose outputs are replayed. Default `sim`.
    #[serde(default = "default_node")]
    pub node: String,
    /// The recorded channel of the commands it answered, `node/output`. Default
    /// `executor/sim_command`.
    #[serde(default = "default_commands")]
    pub commands: String,
    /// Refuse a command that differs from the recorded one. Default true.
    #[serde(default = "default_strict")]
    pub strict: bool,
}

fn default_node() -> String {
    "sim".into()
}
fn default_commands() -> String {
    "executor/sim_command".into()
}
fn default_strict() -> bool {
    true
}

/// The simulator bridge's outputs (`sim_bridge/node.py`), as this operator's ports.
pub const OUTPUTS: [(&str, &KindInfo); 9] = [
    ("rgb", &IMAGE),
    ("depth", &DEPTH),
    ("segmentation", &SEGMENTATION),
    ("camera_info", &<CameraInfo as Message>::KIND),
    ("base_pose", &<Pose2 as Message>::KIND),
    ("occupancy", &OCCUPANCY_GRID),
    ("task", &<Task as Message>::KIND),
    ("ground_truth", &<GroundTruth as Message>::KIND),
    ("outcome", &<Outcome as Message>::KIND),
];

/// One recorded answer: the command and what followed it.
#[derive(Debug, Clone)]
struct Answer {
    command: Vec<u8>,
    messages: Vec<(&'static str, &'static KindInfo, Vec<u8>)>,
}

/// The operator.
pub struct RecordedSensors {
    config: RecordedSensorsConfig,
    answers: VecDeque<Answer>,
    answered: usize,
}

impl RecordedSensors {
    /// Reads the recording and splits the node's outputs by the commands they followed.
    pub fn load(config: RecordedSensorsConfig) -> Result<Self, String> {
        let messages =
            read_messages(&config.recording).map_err(|e| format!("recording {}: {e:#}", config.recording.display()))?;
        let command_topic = format!("/{}", config.commands);
        let mut answers: VecDeque<Answer> = VecDeque::new();
        let mut unprompted = 0;
        for m in &messages {
            if m.topic == command_topic {
                answers.push_back(Answer { command: m.body.clone(), messages: Vec::new() });
                continue;
            }
            let Some(output) = m.topic.strip_prefix(&format!("/{}/", config.node)) else { continue };
            let Some(&(name, kind)) = OUTPUTS.iter().find(|(n, _)| *n == output) else {
                return Err(format!(
                    "recording {}: `{}` is not an output of the simulator bridge",
                    config.recording.display(),
                    m.topic
                ));
            };
            if let Some(id) = m.kind_id
                && kind_by_id(id).map(|k| k.id) != Some(kind.id)
            {
                return Err(format!(
                    "recording {}: `{}` has kind id {id}, expected {} ({})",
                    config.recording.display(),
                    m.topic,
                    kind.id,
                    kind.name
                ));
            }
            match answers.back_mut() {
                Some(a) => a.messages.push((name, kind, m.body.clone())),
                None => unprompted += 1,
            }
        }
        if answers.is_empty() {
            return Err(format!(
                "recording {}: no `{}` messages: nothing to answer",
                config.recording.display(),
                config.commands
            ));
        }
        if unprompted > 0 {
            eprintln!(
                "[recorded-sensors] {unprompted} message(s) of `{}` came before the first command and are not replayed",
                config.node
            );
        }
        eprintln!(
            "[recorded-sensors] sensors from the RECORDING {} ({} commands answered there), not a live simulator",
            config.recording.display(),
            answers.len()
        );
        Ok(RecordedSensors { config, answers, answered: 0 })
    }
}

fn describe(body: &[u8]) -> String {
    String::from_utf8_lossy(body).chars().take(200).collect()
}

impl Operator for RecordedSensors {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        if msg.input != "command" {
            return Err(OperatorError::failed(format!("recorded-sensors has no input `{}`", msg.input)));
        }
        let command: SimCommand = msg.decode()?;
        self.answered += 1;
        let n = self.answered;
        let Some(answer) = self.answers.pop_front() else {
            return Err(OperatorError::failed(format!(
                "command {n} ({}): the recording has no more answers",
                describe(msg.body)
            )));
        };
        let recorded: Result<SimCommand, _> = serde_json::from_slice(&answer.command);
        let same = recorded.as_ref().is_ok_and(|r| *r == command);
        if !same {
            let detail = format!(
                "command {n} differs from the recording: recorded {} / got {}",
                describe(&answer.command),
                describe(msg.body)
            );
            if self.config.strict {
                return Err(OperatorError::failed(format!(
                    "{detail}; a recording can only answer the commands it saw (`strict: false` sends the recorded answer anyway)"
                )));
            }
            eprintln!("[recorded-sensors] {detail}; sending the recorded answer (strict: false)");
        }
        for (name, kind, body) in &answer.messages {
            ctx.send_with(name, kind, body.len(), &mut |buf| buf.copy_from_slice(body))?;
        }
        Ok(Flow::Continue)
    }
}

/// The config has no defaults for `recording`, so `null` is an error rather than defaults.
fn config(value: &serde_json::Value) -> Result<RecordedSensorsConfig, ConfigError> {
    if value.is_null() {
        return Err(ConfigError("recorded-sensors needs `recording: <file.mcap>`".into()));
    }
    serde_json::from_value(value.clone()).map_err(|e| ConfigError(e.to_string()))
}

pub fn register(r: &mut dataflow_api::Registry) {
    r.add(OperatorDescriptor {
        name: "recorded-sensors",
        summary: "a recording as the sensor source in place of the simulator bridge: answers each command with the recorded bridge outputs that followed it",
        ports: |c| {
            config(c)?;
            Ok(Ports { inputs: vec![PortSpec::new("command", &<SimCommand as Message>::KIND)], outputs: OUTPUTS.iter().map(|(n, k)| PortSpec::new(n, k)).collect() })
        },
        build: |c| Ok(Box::new(RecordedSensors::load(config(c)?).map_err(ConfigError)?)),
    });
}
