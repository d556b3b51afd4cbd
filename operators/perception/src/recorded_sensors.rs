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

use dataflow_api::message::kind_by_id;
use dataflow_api::messages::sensor::{CameraInfo, DepthImage, Image, OccupancyGrid, Pose2, Segmentation};
use dataflow_api::messages::sim::{GroundTruth, Outcome, SimCommand, Task};
use dataflow_api::operator::{ConfigError, Validate};
use dataflow_api::{BuiltinOperator, Context, Flow, KindInfo, Operator, OperatorError, Output, Ports, Received};
use serde::{Deserialize, Serialize};

use dataflow_recording::read_messages;

/// Config of `recorded-sensors`. `recording` has no default: without it (no `config:` at all)
/// the config is refused.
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

/// Every rule of this config is about the recording's contents, so [`RecordedSensors::new`]
/// (which reads it) checks them.
impl Validate for RecordedSensorsConfig {}

/// One recorded answer: the command and what followed it.
#[derive(Debug, Clone)]
struct Answer {
    command: Vec<u8>,
    /// Each message as the index of its output in [`RecordedSensors::outputs`] and its body.
    messages: Vec<(usize, Vec<u8>)>,
}

/// The operator.
pub struct RecordedSensors {
    config: RecordedSensorsConfig,
    /// The declared outputs (name, kind), as the recorded messages are sent on them.
    outputs: Vec<(String, &'static KindInfo)>,
    answers: VecDeque<Answer>,
    answered: usize,
    /// Messages of the recorded node before its first command (not replayed).
    unprompted: usize,
}

impl RecordedSensors {
    /// The commands to answer.
    pub const COMMAND: &str = "command";
    /// The simulator bridge's outputs (`sim_bridge/node.py`), in its order.
    pub const RGB: Output<Image> = Output::new("rgb");
    pub const DEPTH: Output<DepthImage> = Output::new("depth");
    pub const SEGMENTATION: Output<Segmentation> = Output::new("segmentation");
    pub const CAMERA_INFO: Output<CameraInfo> = Output::new("camera_info");
    pub const BASE_POSE: Output<Pose2> = Output::new("base_pose");
    pub const OCCUPANCY: Output<OccupancyGrid> = Output::new("occupancy");
    pub const TASK: Output<Task> = Output::new("task");
    pub const GROUND_TRUTH: Output<GroundTruth> = Output::new("ground_truth");
    pub const OUTCOME: Output<Outcome> = Output::new("outcome");
}

fn describe(body: &[u8]) -> String {
    String::from_utf8_lossy(body).chars().take(200).collect()
}

impl BuiltinOperator for RecordedSensors {
    const NAME: &'static str = "recorded-sensors";
    const SUMMARY: &'static str = "a recording as the sensor source in place of the simulator bridge: answers each command with the recorded bridge outputs that followed it";
    type Config = RecordedSensorsConfig;

    fn ports(_: &RecordedSensorsConfig) -> Ports {
        Ports::new()
            .input::<SimCommand>(Self::COMMAND)
            .output(&Self::RGB)
            .output(&Self::DEPTH)
            .output(&Self::SEGMENTATION)
            .output(&Self::CAMERA_INFO)
            .output(&Self::BASE_POSE)
            .output(&Self::OCCUPANCY)
            .output(&Self::TASK)
            .output(&Self::GROUND_TRUTH)
            .output(&Self::OUTCOME)
    }

    /// Reads the recording and splits the node's outputs by the commands they followed.
    fn new(config: RecordedSensorsConfig) -> Result<Self, ConfigError> {
        let recording = config.recording.display();
        let messages = read_messages(&config.recording).map_err(|e| ConfigError::at("recording", e.to_string()))?;
        // The outputs are the declared ports, so a recorded body goes out on the port (and with
        // the kind) `dataflow check` showed for it.
        let outputs: Vec<(String, &'static KindInfo)> = Self::ports(&config)
            .outputs
            .into_iter()
            .map(|p| (p.name, p.kind.expect("the bridge's outputs are typed")))
            .collect();
        let command_topic = format!("/{}", config.commands);
        let node_prefix = format!("/{}/", config.node);
        let mut answers: VecDeque<Answer> = VecDeque::new();
        let mut unprompted = 0;
        for m in messages {
            if m.topic == command_topic {
                answers.push_back(Answer { command: m.body, messages: Vec::new() });
                continue;
            }
            let Some(output) = m.topic.strip_prefix(&node_prefix) else { continue };
            let Some(index) = outputs.iter().position(|(name, _)| name == output) else {
                return Err(ConfigError::at(
                    "node",
                    format!("recording {recording}: `{}` is not an output of the simulator bridge", m.topic),
                ));
            };
            let kind = outputs[index].1;
            if let Some(id) = m.kind_id
                && kind_by_id(id).map(|k| k.id) != Some(kind.id)
            {
                return Err(ConfigError::at(
                    "recording",
                    format!(
                        "recording {recording}: `{}` has kind id {id}, expected {} ({})",
                        m.topic, kind.id, kind.name
                    ),
                ));
            }
            match answers.back_mut() {
                Some(a) => a.messages.push((index, m.body)),
                None => unprompted += 1,
            }
        }
        if answers.is_empty() {
            return Err(ConfigError::at(
                "commands",
                format!("recording {recording}: no `{}` messages: nothing to answer", config.commands),
            ));
        }
        // Said when the node starts, not at construction: `dataflow check` constructs it too.
        Ok(RecordedSensors { config, outputs, answers, answered: 0, unprompted })
    }
}

impl Operator for RecordedSensors {
    fn on_start(&mut self, _ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        if self.unprompted > 0 {
            eprintln!(
                "[recorded-sensors] {} message(s) of `{}` came before the first command and are not replayed",
                self.unprompted, self.config.node
            );
        }
        eprintln!(
            "[recorded-sensors] sensors from the RECORDING {} ({} commands answered there), not a live simulator",
            self.config.recording.display(),
            self.answers.len()
        );
        Ok(Flow::Continue)
    }

    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        if msg.input != Self::COMMAND {
            return Err(OperatorError::failed(format!("{} has no input `{}`", Self::NAME, msg.input)));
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
        // `send_raw`: which port a recorded message goes out on is known only from its topic,
        // at run time; the port and its kind were resolved from the declared ports at load.
        for (output, body) in &answer.messages {
            let (name, kind) = &self.outputs[*output];
            ctx.send_raw(name, kind, body.len(), &mut |buf| buf.copy_from_slice(body))?;
        }
        Ok(Flow::Continue)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::operators::tests::assert_config_errors;
    use dataflow_api::OperatorDescriptor;
    use dataflow_api::message::{Encode, Message};
    use dataflow_api::messages::sensor::PixelEncoding;
    use dataflow_api::operator::testing::{Captured, received};
    use dataflow_recording::{META_KIND_ID, topic};
    use serde_json::{Value, json};
    use std::collections::BTreeMap;
    use std::path::Path;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("dataflow-perception-recorded-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    /// Writes an MCAP recording of `(topic, kind id, body)`, logged in that order.
    fn write_recording(path: &Path, messages: &[(String, u16, Vec<u8>)]) {
        let mut w = mcap::Writer::new(std::fs::File::create(path).unwrap()).unwrap();
        let mut channels = BTreeMap::new();
        for (i, (topic, kind, body)) in messages.iter().enumerate() {
            let channel = match channels.get(&(topic, kind)) {
                Some(&c) => c,
                None => {
                    let meta = BTreeMap::from([(META_KIND_ID.to_string(), kind.to_string())]);
                    let c = w.add_channel(0, topic, "binary", &meta).unwrap();
                    channels.insert((topic, kind), c);
                    c
                }
            };
            let header =
                mcap::records::MessageHeader { channel_id: channel, sequence: 0, log_time: i as u64, publish_time: 0 };
            w.write_to_known_channel(&header, body).unwrap();
        }
        w.finish().unwrap();
    }

    fn body<M: Encode>(msg: &M) -> Vec<u8> {
        msg.encode_body().unwrap().to_vec()
    }

    fn reset() -> SimCommand {
        SimCommand::Reset { request_id: 1, task: "open_cabinet".into(), trial: 0 }
    }

    fn observe() -> SimCommand {
        SimCommand::Observe { request_id: 2 }
    }

    fn pose(x: f64) -> Vec<u8> {
        body(&Pose2 { x, y: 0.0, yaw: 0.0 })
    }

    fn image() -> Vec<u8> {
        body(&Image { width: 2, height: 1, encoding: PixelEncoding::Rgb8, data: vec![1, 2, 3, 4, 5, 6] })
    }

    /// A recorded episode: a pose before any command (not replayed), two commands and the
    /// bridge's answers, and another node's output in between (not the bridge's, ignored).
    fn episode() -> Vec<(String, u16, Vec<u8>)> {
        let pose_kind = <Pose2 as Message>::KIND.id;
        let command = <SimCommand as Message>::KIND.id;
        vec![
            (topic("sim", "base_pose"), pose_kind, pose(-1.0)),
            (topic("executor", "sim_command"), command, body(&reset())),
            (topic("sim", "rgb"), <Image as Message>::KIND.id, image()),
            (topic("planner", "target"), pose_kind, pose(9.0)),
            (topic("sim", "base_pose"), pose_kind, pose(1.0)),
            (topic("executor", "sim_command"), command, body(&observe())),
            (topic("sim", "base_pose"), pose_kind, pose(2.0)),
        ]
    }

    fn recording(name: &str, messages: &[(String, u16, Vec<u8>)]) -> String {
        let path = scratch(name);
        write_recording(&path, messages);
        path.to_str().unwrap().to_string()
    }

    fn command(op: &mut dyn Operator, out: &mut Captured, command: &SimCommand) -> Result<Flow, OperatorError> {
        let body = body(command);
        let mut ctx = Context::new("sim", 1, out);
        op.on_input(received(RecordedSensors::COMMAND, &<SimCommand as Message>::KIND, &body), &mut ctx)
    }

    #[test]
    fn each_command_is_answered_with_the_recorded_bodies_on_the_bridge_ports() {
        let file = recording("episode.mcap", &episode());
        let config = |strict: bool| RecordedSensorsConfig {
            recording: file.clone().into(),
            node: "sim".into(),
            commands: "executor/sim_command".into(),
            strict,
        };
        let mut op = RecordedSensors::new(config(true)).unwrap();
        let mut out = Captured::default();
        command(&mut op, &mut out, &reset()).unwrap();
        let (image_kind, pose_kind) = (<Image as Message>::KIND.id, <Pose2 as Message>::KIND.id);
        assert_eq!(
            out.sent,
            [("rgb".to_string(), image_kind, image()), ("base_pose".to_string(), pose_kind, pose(1.0))]
        );
        command(&mut op, &mut out, &observe()).unwrap();
        assert_eq!(out.sent[2..], [("base_pose".to_string(), pose_kind, pose(2.0))]);
        let err = command(&mut op, &mut out, &observe()).unwrap_err().to_string();
        assert!(err.contains("command 3") && err.contains("no more answers"), "{err}");

        // A command the recording did not see: refused naming both, or (not strict) answered anyway.
        let other = SimCommand::Reset { request_id: 1, task: "open_cabinet".into(), trial: 1 };
        let err = command(&mut RecordedSensors::new(config(true)).unwrap(), &mut out, &other).unwrap_err().to_string();
        assert!(err.contains("differs from the recording") && err.contains("\"trial\":1"), "{err}");
        let mut lenient = RecordedSensors::new(config(false)).unwrap();
        let mut out = Captured::default();
        command(&mut lenient, &mut out, &other).unwrap();
        assert_eq!(out.sent.len(), 2);

        let mut ctx = Context::new("sim", 1, &mut out);
        let err = lenient.on_input(received("cmd", &<SimCommand as Message>::KIND, &body(&observe())), &mut ctx);
        assert!(err.unwrap_err().to_string().contains("no input `cmd`"));
    }

    #[test]
    fn the_ports_are_the_simulator_bridge_s() {
        let file = recording("ports.mcap", &episode());
        let ports = (OperatorDescriptor::of::<RecordedSensors>().ports)(&json!({ "recording": file })).unwrap();
        let names = |p: &[dataflow_api::PortSpec]| p.iter().map(|p| p.name.clone()).collect::<Vec<_>>();
        assert_eq!(names(&ports.inputs), ["command"]);
        assert_eq!(
            names(&ports.outputs),
            [
                "rgb",
                "depth",
                "segmentation",
                "camera_info",
                "base_pose",
                "occupancy",
                "task",
                "ground_truth",
                "outcome"
            ]
        );
        let kinds: Vec<&str> = ports.outputs.iter().map(|p| p.kind.unwrap().name).collect();
        assert_eq!(
            kinds,
            [
                "Image",
                "DepthImage",
                "Segmentation",
                "CameraInfo",
                "Pose2",
                "OccupancyGrid",
                "Task",
                "GroundTruth",
                "Outcome"
            ]
        );
    }

    #[test]
    fn config_errors_name_the_field() {
        let file = recording("config.mcap", &episode());
        // No `config:` at all, or one without `recording`: the file is required.
        let d = OperatorDescriptor::of::<RecordedSensors>();
        for config in [Value::Null, json!({}), json!({"strict": false})] {
            for err in [(d.ports)(&config).unwrap_err(), (d.build)(&config).err().unwrap()] {
                assert!(err.path.is_empty() && err.message.contains("`recording`"), "{config}: {err}");
            }
        }
        assert_config_errors::<RecordedSensors>(&[
            (json!({ "recording": file }), None),
            (json!({ "recording": file, "node": "sim", "commands": "executor/sim_command", "strict": false }), None),
            (json!({ "recording": 3 }), Some("recording")),
            (json!({ "recording": file, "strict": "yes" }), Some("strict")),
        ]);

        // What only reading the recording can tell: refused when the node is built (as
        // `dataflow check` does), at the field to blame.
        let text = scratch("not.mcap");
        std::fs::write(&text, "not a recording").unwrap();
        let mut mislabelled = episode();
        mislabelled[2].1 = <Pose2 as Message>::KIND.id;
        let rows = [
            (json!({ "recording": scratch("missing.mcap") }), "recording", "cannot read"),
            (json!({ "recording": text }), "recording", "is not an MCAP file"),
            (json!({ "recording": recording("kind.mcap", &mislabelled) }), "recording", "`/sim/rgb` has kind id"),
            (
                json!({ "recording": file, "commands": "executor/command" }),
                "commands",
                "no `executor/command` messages",
            ),
            (json!({ "recording": file, "node": "planner" }), "node", "`/planner/target` is not an output"),
        ];
        for (config, path, message) in rows {
            assert!((d.ports)(&config).is_ok(), "{config}");
            let err = (d.build)(&config).err().unwrap();
            assert_eq!(err.path, path, "{config}: {err}");
            assert!(err.message.contains(message), "{config}: {err}");
        }
    }
}
