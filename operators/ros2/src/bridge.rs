//! `ros2-bridge`: a live ROS 2 robot over Zenoh, rmw_zenoh's way ([`crate::rmw_zenoh`]), on
//! the simulator bridge's sensor ports. It subscribes to the robot's topics (TIAGo's names by
//! default, as [`crate::bag::Topics`]), and for each command of the episode executor it:
//!
//! * `move_base`: publishes the base goal as `geometry_msgs/PoseStamped` (frame `map`, stamped
//!   now) on `/goal_pose`, Nav2's goal topic;
//! * `execute`: publishes the validated motion as `trajectory_msgs/JointTrajectory` (stamped now,
//!   frame the base): the left arm's joints on `/arm_left_controller/joint_trajectory`, the torso
//!   lift on `/torso_controller/joint_trajectory`, `waypoint_duration_s` apart, the gripper's
//!   opening and closing on `/gripper_left_controller/joint_trajectory`, the arm holding still
//!   meanwhile ([`controller_trajectories`]); then waits for `/joint_states` to show the arm
//!   there;
//! * `reset` / `observe`: publishes nothing;
//!
//! then answers with the robot's next observation: the first RGB image stamped after the last
//! one answered that has its depth pair, camera info, transforms and map (the same assembly as
//! a bag's, [`crate::bag::assemble`], live mode). `shutdown` ends it. The trial reports it gets
//! on input `report` go out as `std_msgs/String` JSON on `/dataflow/trial_outcome`.
//!
//! Transient-local (latched) topics, `/tf_static` and `/map` on most robots, were published
//! before the bridge came: rmw_zenoh keeps them in each such publisher's publication cache, a
//! queryable on `<publisher's session id>/<key>` that answers with the original key. The bridge
//! asks every cache of every subscribed topic when it starts (`*/<key>`, as rmw_zenoh's
//! querying subscriber does), and again each second for a topic it has heard nothing on while
//! it waits for an observation (a cache declared after the first query). The answers join the
//! subscriptions' messages.
//!
//! A base goal is answered once Nav2 lists it SUCCEEDED on `navigation_status_topic`
//! (`action_msgs/GoalStatusArray` of `navigate_to_pose`, where bt_navigator also lists the goals
//! it starts for `/goal_pose`): ours is the first goal id that was not listed before it was
//! sent (no clock is compared, the robot's may differ from ours). The images received until
//! then are dropped (taken on the way), so the answer is a view from where the robot stopped.
//! A goal that ends ABORTED or CANCELED, or none within `navigation_timeout_s`, stops the node,
//! naming the goal. Empty `navigation_status_topic`: the next view is the answer, as for
//! `observe`.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use dataflow_api::messages::executor::TrialReport;
use dataflow_api::messages::sensor::Pose2;
use dataflow_api::messages::sim::{ArmTrajectory, SimCommand};
use dataflow_api::operator::{ConfigError, Validate};
use dataflow_api::{BuiltinOperator, Context, Flow, Operator, OperatorError, Ports, Received, Registry};
use serde::{Deserialize, Serialize};

use crate::bag::{BagSettings, Mode, Raw, assemble, wanted_topics};
use crate::cdr::{Endianness, RosMessage, encode};
use crate::msg;
use crate::rmw_zenoh::{Entity, NodeIdentity, Qos, TypeHashes, attachment, liveliness_token, topic_key, type_hash};

/// Config of `ros2-bridge`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Ros2BridgeConfig {
    /// Zenoh endpoints of the robot's side (its rmw_zenoh router, `rmw_zenohd`, listens on
    /// tcp/...:7447 by default). Loopback by default.
    pub connect: Vec<String>,
    /// ROS_DOMAIN_ID.
    pub domain_id: u32,
    /// The type hashes of the key expressions published on: `rihs01` (Jazzy and later) or
    /// `not_supported` (Humble's rmw_zenoh). Subscriptions match any.
    pub type_hashes: TypeHashes,
    #[serde(flatten)]
    pub settings: BagSettings,
    pub goal_topic: String,
    pub arm_topic: String,
    pub torso_topic: String,
    pub outcome_topic: String,
    /// The trajectory's joint that goes to `torso_topic`; every other joint goes to `arm_topic`.
    pub torso_joint: String,
    /// Time between consecutive waypoints of a published trajectory (seconds).
    pub waypoint_duration_s: f64,
    /// How long a command may wait for the robot's next observation (seconds).
    pub observation_timeout_s: f64,
    /// Nav2's goal status topic (`action_msgs/GoalStatusArray` of its `navigate_to_pose` action,
    /// which lists the goals bt_navigator starts for `/goal_pose` too): a base goal is answered
    /// once its goal has SUCCEEDED there, with a view taken after. Empty: answer with the next
    /// view, whether the base has arrived or not (a robot without Nav2).
    pub navigation_status_topic: String,
    /// How long a base goal may take to succeed (seconds).
    pub navigation_timeout_s: f64,
    /// The gripper controller's `trajectory_msgs/JointTrajectory` topic: a waypoint's gripper
    /// action goes there, the arm holding still for `gripper_duration_s` meanwhile. Empty: a
    /// trajectory with a gripper action is refused (a robot would not grasp).
    pub gripper_topic: String,
    /// The gripper's joints, and their positions open and closed (TIAGo's PAL gripper, metres).
    pub gripper_joints: Vec<String>,
    pub gripper_open: Vec<f64>,
    pub gripper_closed: Vec<f64>,
    /// How long a gripper action takes, the arm holding still (seconds).
    pub gripper_duration_s: f64,
    /// `sensor_msgs/JointState` topic: an arm motion is answered once the motion's time has
    /// passed and the robot's arm and torso joints are within `joint_tolerance` of the last
    /// waypoint, with a view received after. Empty: answer with the next view at once.
    pub joint_states_topic: String,
    /// Radians (metres for the torso lift).
    pub joint_tolerance: f64,
    /// How long after the motion's own time the joints may take to arrive (seconds).
    pub motion_timeout_s: f64,
}

impl Default for Ros2BridgeConfig {
    fn default() -> Self {
        Ros2BridgeConfig {
            connect: vec!["tcp/127.0.0.1:7447".into()],
            domain_id: 0,
            type_hashes: TypeHashes::Rihs01,
            settings: BagSettings::default(),
            goal_topic: "/goal_pose".into(),
            arm_topic: "/arm_left_controller/joint_trajectory".into(),
            torso_topic: "/torso_controller/joint_trajectory".into(),
            outcome_topic: "/dataflow/trial_outcome".into(),
            torso_joint: "torso_lift_joint".into(),
            waypoint_duration_s: 2.0,
            observation_timeout_s: 30.0,
            navigation_status_topic: "/navigate_to_pose/_action/status".into(),
            navigation_timeout_s: 300.0,
            gripper_topic: "/gripper_left_controller/joint_trajectory".into(),
            gripper_joints: vec!["gripper_left_left_finger_joint".into(), "gripper_left_right_finger_joint".into()],
            gripper_open: vec![0.044, 0.044],
            gripper_closed: vec![0.0, 0.0],
            gripper_duration_s: 1.0,
            joint_states_topic: "/joint_states".into(),
            joint_tolerance: 0.02,
            motion_timeout_s: 30.0,
        }
    }
}

impl Validate for Ros2BridgeConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        if self.connect.is_empty() {
            return Err(ConfigError::at("connect", "is empty: give the robot's Zenoh endpoint"));
        }
        for (field, v) in [
            ("waypoint_duration_s", self.waypoint_duration_s),
            ("observation_timeout_s", self.observation_timeout_s),
            ("navigation_timeout_s", self.navigation_timeout_s),
            ("gripper_duration_s", self.gripper_duration_s),
            ("motion_timeout_s", self.motion_timeout_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(ConfigError::at(field, format!("{v}: expected a positive number of seconds")));
            }
        }
        for (field, t) in [
            ("goal_topic", &self.goal_topic),
            ("arm_topic", &self.arm_topic),
            ("torso_topic", &self.torso_topic),
            ("outcome_topic", &self.outcome_topic),
        ] {
            if !t.starts_with('/') {
                return Err(ConfigError::at(field, format!("`{t}`: a ROS 2 topic name starts with `/`")));
            }
        }
        for (field, t) in [
            ("navigation_status_topic", &self.navigation_status_topic),
            ("gripper_topic", &self.gripper_topic),
            ("joint_states_topic", &self.joint_states_topic),
        ] {
            if !(t.is_empty() || t.starts_with('/')) {
                return Err(ConfigError::at(
                    field,
                    format!("`{t}`: a ROS 2 topic name starts with `/` (or empty: none)"),
                ));
            }
        }
        let n = self.gripper_joints.len();
        for (field, v) in [("gripper_open", &self.gripper_open), ("gripper_closed", &self.gripper_closed)] {
            if v.len() != n || v.iter().any(|x| !x.is_finite()) {
                return Err(ConfigError::at(
                    field,
                    format!("{v:?}: expected {n} finite positions, one per joint of `gripper_joints`"),
                ));
            }
        }
        if !self.gripper_topic.is_empty() && n == 0 {
            return Err(ConfigError::at("gripper_joints", "is empty, but `gripper_topic` is set"));
        }
        if !(self.joint_tolerance.is_finite() && self.joint_tolerance > 0.0) {
            return Err(ConfigError::at(
                "joint_tolerance",
                format!("{}: expected a positive number", self.joint_tolerance),
            ));
        }
        Ok(())
    }
}

/// What arrives from Zenoh: the topic's index in the subscription list, receive time, payload.
type Arrival = (usize, u64, Vec<u8>);

struct Live {
    session: zenoh::Session,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    /// The graph's liveliness tokens: the node, its publishers and subscriptions.
    _tokens: Vec<zenoh::liveliness::LivelinessToken>,
    tx: mpsc::Sender<Arrival>,
    rx: mpsc::Receiver<Arrival>,
    /// Per subscribed key: its topic's index and the key.
    keys: Vec<(usize, String)>,
    last_cache_query: Instant,
}

/// How often the publication caches of a topic not yet heard from are asked again.
const CACHE_QUERY_PERIOD: Duration = Duration::from_secs(1);

/// The operator.
pub struct Ros2Bridge {
    config: Ros2BridgeConfig,
    /// The subscribed topics, in subscription order.
    topics: Vec<String>,
    live: Option<Live>,
    /// Received messages by topic (identical repeats dropped), trimmed as observations go out.
    buffer: BTreeMap<String, VecDeque<Raw>>,
    last_stamp: Option<u64>,
    sequence: i64,
    gid: [u8; 16],
    /// Nav2's goals by id, their latest status.
    goals: BTreeMap<msg::Uuid, i8>,
    /// The base goal being waited for, while one is.
    navigation: Option<Navigation>,
    /// The robot's joints' latest positions (`joint_states_topic`), and when they last came.
    joints: BTreeMap<String, f64>,
    joints_at: Option<Instant>,
}

/// A base goal waited for: the goals Nav2 listed before it was sent (so ours is the new one),
/// and how ours ended, once it has.
struct Navigation {
    known: BTreeSet<msg::Uuid>,
    ended: Option<Result<(), String>>,
}

/// The topics a bridge subscribes to: a bag's, and Nav2's goal status when it waits for it.
fn subscriptions(config: &Ros2BridgeConfig) -> Vec<(String, Vec<&'static str>)> {
    let mut topics = wanted_topics(&config.settings.topics);
    if !config.navigation_status_topic.is_empty() {
        topics.push((config.navigation_status_topic.clone(), vec![msg::GoalStatusArray::TYPE_NAME]));
    }
    if !config.joint_states_topic.is_empty() {
        topics.push((config.joint_states_topic.clone(), vec![msg::JointState::TYPE_NAME]));
    }
    topics
}

/// One arm motion as the robot's controllers take it: a `JointTrajectory` per controller
/// (topic, message) on one timeline, and the motion's length (seconds). Waypoint `i` is reached
/// `waypoint_duration_s` after the previous one; at a waypoint with a gripper action the arm and
/// torso hold still for `gripper_duration_s` while the gripper moves from its previous state
/// (from wherever it is, for the first action) to the new one.
pub fn controller_trajectories(
    config: &Ros2BridgeConfig,
    trajectory: &ArmTrajectory,
    header: &msg::Header,
) -> Result<(Vec<(String, msg::JointTrajectory)>, f64), String> {
    use dataflow_api::messages::sim::GripperAction;
    let duration =
        |t: f64| msg::Duration { sec: t.trunc() as i32, nanosec: (t.fract() * 1e9).round().min(999_999_999.0) as u32 };
    let point = |positions: Vec<f64>, t: f64| msg::JointTrajectoryPoint {
        positions,
        time_from_start: duration(t),
        ..Default::default()
    };
    // The timeline: when each waypoint is reached, and until when the arm holds there.
    let mut t = 0.0;
    let mut times = Vec::with_capacity(trajectory.waypoints.len());
    for (i, w) in trajectory.waypoints.iter().enumerate() {
        if w.positions.len() != trajectory.joint_names.len() {
            return Err(format!(
                "waypoint {i} has {} positions for {} joints",
                w.positions.len(),
                trajectory.joint_names.len()
            ));
        }
        t += config.waypoint_duration_s;
        let reached = t;
        if let Some(action) = w.gripper {
            if config.gripper_topic.is_empty() {
                return Err(format!(
                    "waypoint {i} has a gripper action ({action:?}) and `gripper_topic` is empty: the robot would not grasp"
                ));
            }
            t += config.gripper_duration_s;
        }
        times.push((reached, t));
    }
    let mut out = Vec::new();
    let torso = &config.torso_joint;
    for (topic, is_torso) in [(&config.arm_topic, false), (&config.torso_topic, true)] {
        let columns: Vec<usize> =
            (0..trajectory.joint_names.len()).filter(|&k| (trajectory.joint_names[k] == *torso) == is_torso).collect();
        if columns.is_empty() {
            continue;
        }
        let mut points = Vec::new();
        for (w, &(reached, held)) in trajectory.waypoints.iter().zip(&times) {
            let positions: Vec<f64> = columns.iter().map(|&k| w.positions[k]).collect();
            if held > reached {
                points.push(point(positions.clone(), reached));
            }
            points.push(point(positions, held));
        }
        let joint_names = columns.iter().map(|&k| trajectory.joint_names[k].clone()).collect();
        out.push((topic.clone(), msg::JointTrajectory { header: header.clone(), joint_names, points }));
    }
    let positions = |a: GripperAction| match a {
        GripperAction::Open => config.gripper_open.clone(),
        GripperAction::Close => config.gripper_closed.clone(),
    };
    let mut gripper = Vec::new();
    let mut state = None;
    for (w, &(reached, held)) in trajectory.waypoints.iter().zip(&times) {
        let Some(action) = w.gripper else { continue };
        if let Some(previous) = state {
            gripper.push(point(positions(previous), reached));
        }
        gripper.push(point(positions(action), held));
        state = Some(action);
    }
    if !gripper.is_empty() {
        let message = msg::JointTrajectory {
            header: header.clone(),
            joint_names: config.gripper_joints.clone(),
            points: gripper,
        };
        out.push((config.gripper_topic.clone(), message));
    }
    Ok((out, t))
}

impl Ros2Bridge {
    pub const COMMAND: &str = "command";
    pub const REPORT: &str = "report";

    fn now_ns() -> u64 {
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
    }

    fn publish<T: Serialize + RosMessage>(&mut self, topic: &str, message: &T) -> Result<(), OperatorError> {
        use zenoh::Wait;
        let live = self.live.as_ref().ok_or_else(|| OperatorError::failed("ros2-bridge: not started"))?;
        let hash = type_hash(T::TYPE_NAME, self.config.type_hashes).map_err(OperatorError::failed)?;
        let key = topic_key(self.config.domain_id, topic, T::TYPE_NAME, Some(hash));
        let payload = encode(message, Endianness::Little).map_err(|e| OperatorError::failed(e.to_string()))?;
        self.sequence += 1;
        let att = attachment(self.sequence, Self::now_ns() as i64, &self.gid);
        live.session
            .put(key.clone(), payload)
            .attachment(att.to_vec())
            .wait()
            .map_err(|e| OperatorError::failed(format!("ros2-bridge: publishing on {key}: {e}")))
    }

    fn header(&self, frame: &str) -> msg::Header {
        msg::Header { stamp: msg::Time::from_nanos(Self::now_ns()), frame_id: frame.into() }
    }

    fn publish_goal(&mut self, pose: &Pose2) -> Result<(), OperatorError> {
        let goal = msg::PoseStamped {
            header: self.header(&self.config.settings.frames.map.clone()),
            pose: msg::Pose {
                position: msg::Point { x: pose.x, y: pose.y, z: 0.0 },
                orientation: msg::Quaternion { x: 0.0, y: 0.0, z: (pose.yaw / 2.0).sin(), w: (pose.yaw / 2.0).cos() },
            },
        };
        let topic = self.config.goal_topic.clone();
        self.publish(&topic, &goal)
    }

    /// The motion to the arm, torso and gripper controllers ([`controller_trajectories`]);
    /// with a joint states topic, waits until the arm and torso have arrived.
    fn execute(&mut self, trajectory: &ArmTrajectory) -> Result<(), OperatorError> {
        let header = self.header(&self.config.settings.frames.base.clone());
        let (messages, duration_s) = controller_trajectories(&self.config, trajectory, &header)
            .map_err(|e| OperatorError::failed(format!("ros2-bridge: the arm trajectory: {e}")))?;
        for (topic, message) in &messages {
            self.publish(topic, message)?;
        }
        if self.config.joint_states_topic.is_empty() {
            return Ok(());
        }
        let Some(last) = trajectory.waypoints.last() else { return Ok(()) };
        let target: Vec<(String, f64)> =
            trajectory.joint_names.iter().cloned().zip(last.positions.iter().copied()).collect();
        if target.is_empty() {
            return Ok(());
        }
        let earliest = Instant::now() + Duration::from_secs_f64(duration_s);
        let deadline = earliest + Duration::from_secs_f64(self.config.motion_timeout_s);
        loop {
            self.drain(Duration::from_millis(50));
            let now = Instant::now();
            // The worst joint of the newest joint states received once the motion's time is up.
            let fresh = self.joints_at.is_some_and(|at| at >= earliest);
            let (name, goal, off) = target
                .iter()
                .map(|(name, goal)| (name, goal, self.joints.get(name).map_or(f64::INFINITY, |p| (p - goal).abs())))
                .max_by(|a, b| a.2.total_cmp(&b.2))
                .expect("the target has joints");
            if fresh && off <= self.config.joint_tolerance {
                self.drop_views(); // they may have been taken while the arm moved
                return Ok(());
            }
            if now >= deadline {
                let at = self.joints.get(name).map_or("never reported".to_string(), |p| format!("at {p:.3}"));
                return Err(OperatorError::failed(format!(
                    "ros2-bridge: the arm did not arrive within {:.1} s of its {:.1} s motion: {name} {at}, {off:.3} from the last waypoint's {goal:.3} (tolerance {}; on {})",
                    self.config.motion_timeout_s,
                    duration_s,
                    self.config.joint_tolerance,
                    self.config.joint_states_topic
                )));
            }
        }
    }

    /// A joint states message: its positions by name. An undecodable one is reported and
    /// skipped (a wait for the arm then ends in its timeout, naming the joint).
    fn on_joint_state(&mut self, payload: &[u8]) {
        match crate::cdr::decode::<msg::JointState>(payload) {
            Ok(state) => {
                for (name, position) in state.name.iter().zip(&state.position) {
                    self.joints.insert(name.clone(), *position);
                }
                self.joints_at = Some(Instant::now());
            }
            Err(e) => eprintln!("[ros2-bridge] {}: {e} (ignored)", self.config.joint_states_topic),
        }
    }

    /// Asks the publication caches (transient-local publishers) of the subscribed topics for
    /// what they hold: every topic, or only those nothing has arrived on yet.
    fn query_caches(&mut self, only_unheard: bool) -> Result<(), OperatorError> {
        use zenoh::Wait;
        use zenoh::query::{ConsolidationMode, ReplyKeyExpr};
        let Some(live) = &mut self.live else { return Ok(()) };
        live.last_cache_query = Instant::now();
        for (index, key) in &live.keys {
            // Nav2's status and the joint states are asked once, at the start: they are
            // published on every change (and kept outside the buffer).
            let on_change = self.topics[*index] == self.config.navigation_status_topic
                || self.topics[*index] == self.config.joint_states_topic;
            if only_unheard && (on_change || self.buffer.get(&self.topics[*index]).is_some_and(|q| !q.is_empty())) {
                continue;
            }
            let (tx, index) = (live.tx.clone(), *index);
            // The caches answer with the publications' own keys, outside the `*/` selector.
            live.session
                .get(format!("*/{key}"))
                .accept_replies(ReplyKeyExpr::Any)
                .consolidation(ConsolidationMode::None)
                .callback(move |reply| {
                    if let Ok(sample) = reply.result() {
                        let _ = tx.send((index, Self::now_ns(), sample.payload().to_bytes().into_owned()));
                    }
                })
                .wait()
                .map_err(|e| OperatorError::failed(format!("ros2-bridge: querying the caches of {key}: {e}")))?;
        }
        Ok(())
    }

    /// Declares the bridge in the ROS graph, rmw_zenoh's way ([`liveliness_token`]): a node
    /// token, and one per publisher and subscription (transient local for the latched topics,
    /// rclcpp's default QoS for the rest), so `ros2 node list` and `ros2 topic info` show it.
    fn declare_in_graph(
        &self,
        session: &zenoh::Session,
        node_id: &str,
        subscribed: &[(String, Vec<&'static str>)],
    ) -> Result<Vec<zenoh::liveliness::LivelinessToken>, OperatorError> {
        use zenoh::Wait;
        let c = &self.config;
        let node = NodeIdentity {
            domain: c.domain_id,
            session: session.zid().to_string(),
            node_id: 0,
            namespace: "/".into(),
            name: ros_node_name(node_id),
        };
        let hash = |type_name: &str| type_hash(type_name, c.type_hashes).map_err(OperatorError::failed);
        let latched = Qos { reliable: true, transient_local: true, depth: 1 };
        let t = &c.settings.topics;
        let latched_topics = [&t.tf_static, &t.map, &t.map_heights, &c.navigation_status_topic];
        let mut keys = vec![liveliness_token(&node, 0, Entity::Node, None)];
        let published = [
            (&c.goal_topic, msg::PoseStamped::TYPE_NAME),
            (&c.arm_topic, msg::JointTrajectory::TYPE_NAME),
            (&c.torso_topic, msg::JointTrajectory::TYPE_NAME),
            (&c.gripper_topic, msg::JointTrajectory::TYPE_NAME),
            (&c.outcome_topic, msg::StringMessage::TYPE_NAME),
        ];
        for (topic, type_name) in published.into_iter().filter(|(t, _)| !t.is_empty()) {
            let entity = Some((topic.as_str(), type_name, hash(type_name)?, Qos::DEFAULT));
            keys.push(liveliness_token(&node, keys.len() as u32, Entity::Publisher, entity));
        }
        for (topic, types) in subscribed {
            let qos = if latched_topics.contains(&topic) { latched } else { Qos::DEFAULT };
            for type_name in types {
                let entity = Some((topic.as_str(), *type_name, hash(type_name)?, qos));
                keys.push(liveliness_token(&node, keys.len() as u32, Entity::Subscription, entity));
            }
        }
        keys.iter()
            .map(|key| {
                session.liveliness().declare_token(key.as_str()).wait().map_err(|e| {
                    OperatorError::failed(format!("ros2-bridge: declaring the liveliness token {key}: {e}"))
                })
            })
            .collect()
    }

    /// Takes what has arrived into the buffer (dropping exact repeats of a recent message).
    fn drain(&mut self, wait: Duration) -> bool {
        let mut got = false;
        let mut first = true;
        loop {
            let Some(live) = &self.live else { return false };
            let next = if first { live.rx.recv_timeout(wait).ok() } else { live.rx.try_recv().ok() };
            first = false;
            let Some((topic, at, data)) = next else { break };
            if self.topics[topic] == self.config.navigation_status_topic {
                self.on_goal_status(&data);
                continue;
            }
            if self.topics[topic] == self.config.joint_states_topic {
                self.on_joint_state(&data);
                continue;
            }
            let queue = self.buffer.entry(self.topics[topic].clone()).or_default();
            if queue.iter().rev().take(8).any(|r| r.data == data) {
                continue;
            }
            queue.push_back(Raw { stamp_ns: at, data });
            got = true;
        }
        got
    }

    /// A Nav2 goal status list: the goals' latest statuses; when a base goal is waited for and
    /// a goal that was not listed before it was sent has ended, how it ended. On success the
    /// images received so far are dropped: they may have been taken on the way.
    fn on_goal_status(&mut self, payload: &[u8]) {
        let topic = &self.config.navigation_status_topic;
        let list: msg::GoalStatusArray = match crate::cdr::decode(payload) {
            Ok(list) => list,
            // While a goal is followed, an unreadable status ends the wait (its end could be in
            // it); otherwise it is reported and skipped.
            Err(e) => {
                match &mut self.navigation {
                    Some(n) => {
                        n.ended.get_or_insert(Err(format!("{topic}: {e}")));
                    }
                    None => eprintln!("[ros2-bridge] {topic}: {e} (skipped: no base goal is followed)"),
                }
                return;
            }
        };
        for g in &list.status_list {
            self.goals.insert(g.goal_info.goal_id, g.status);
        }
        let Some(n) = &mut self.navigation else { return };
        if n.ended.is_some() {
            return;
        }
        let ours = list.status_list.iter().find(|g| !n.known.contains(&g.goal_info.goal_id) && g.is_terminal());
        let Some(g) = ours else { return };
        if g.status == msg::GoalStatus::STATUS_SUCCEEDED {
            n.ended = Some(Ok(()));
            self.drop_views();
        } else {
            n.ended = Some(Err(format!(
                "Nav2 ended the goal {} as {} on {topic}",
                uuid_hex(&g.goal_info.goal_id),
                msg::GoalStatus::status_name(g.status)
            )));
        }
    }

    /// Publishes a base goal and, with a Nav2 status topic, waits until the goal has succeeded.
    fn navigate(&mut self, pose: &Pose2) -> Result<(), OperatorError> {
        if self.config.navigation_status_topic.is_empty() {
            return self.publish_goal(pose);
        }
        self.drain(Duration::ZERO);
        self.navigation = Some(Navigation { known: self.goals.keys().copied().collect(), ended: None });
        self.publish_goal(pose)?;
        let goal = format!("the base goal ({:.3}, {:.3}, {:.1} deg)", pose.x, pose.y, pose.yaw.to_degrees());
        let deadline = Instant::now() + Duration::from_secs_f64(self.config.navigation_timeout_s);
        loop {
            if let Some(ended) = self.navigation.as_mut().and_then(|n| n.ended.take()) {
                self.navigation = None;
                return ended.map_err(|why| OperatorError::failed(format!("ros2-bridge: {goal}: {why}")));
            }
            if Instant::now() >= deadline {
                self.navigation = None;
                return Err(OperatorError::failed(format!(
                    "ros2-bridge: {goal}: no new goal ended on {} within {} s (is Nav2 running? `navigation_status_topic: \"\"` answers without waiting)",
                    self.config.navigation_status_topic, self.config.navigation_timeout_s
                )));
            }
            self.drain(Duration::from_millis(50));
        }
    }

    /// Waits for the next complete observation.
    fn next_observation(&mut self) -> Result<crate::bag::Observation, OperatorError> {
        let deadline = Instant::now() + Duration::from_secs_f64(self.config.observation_timeout_s);
        let mut why = String::from("nothing received yet");
        let mut changed = true;
        loop {
            if changed {
                let snapshot: BTreeMap<String, Vec<Raw>> =
                    self.buffer.iter().map(|(t, q)| (t.clone(), q.iter().cloned().collect())).collect();
                match assemble(snapshot, &self.config.settings, Mode::Live) {
                    Ok((observations, left_out)) => {
                        let newer = observations.into_iter().find(|o| self.last_stamp.is_none_or(|s| o.stamp_ns > s));
                        if let Some(o) = newer {
                            self.trim(o.stamp_ns);
                            return Ok(o);
                        }
                        if let Some(e) = left_out.last() {
                            why = e.to_string();
                        }
                    }
                    // An undecodable message or a tf tree with two parents: the robot's data is
                    // wrong, waiting will not fix it.
                    Err(e) => return Err(OperatorError::failed(format!("ros2-bridge: {e}"))),
                }
            }
            if Instant::now() >= deadline {
                return Err(OperatorError::failed(format!(
                    "ros2-bridge: no new observation within {} s on {} (last image left out: {why})",
                    self.config.observation_timeout_s, self.config.settings.topics.rgb
                )));
            }
            if self.live.as_ref().is_some_and(|l| l.last_cache_query.elapsed() >= CACHE_QUERY_PERIOD) {
                self.query_caches(true)?;
            }
            changed = self.drain(Duration::from_millis(50));
        }
    }

    /// Forgets every image received so far: the next observation is one received after.
    fn drop_views(&mut self) {
        let t = &self.config.settings.topics;
        for topic in [&t.rgb, &t.depth] {
            if let Some(q) = self.buffer.get_mut(topic) {
                q.clear();
            }
        }
    }

    /// Forgets the images up to the one answered (transforms, camera info and maps stay).
    fn trim(&mut self, answered: u64) {
        self.last_stamp = Some(answered);
        let t = &self.config.settings.topics;
        for topic in [&t.rgb, &t.depth] {
            if let Some(q) = self.buffer.get_mut(topic) {
                let keep_from = q.iter().position(|r| crate::bag::image_stamp(&r.data).is_some_and(|s| s > answered));
                match keep_from {
                    Some(k) => {
                        q.drain(..k);
                    }
                    None => q.clear(),
                }
            }
        }
    }
}

impl BuiltinOperator for Ros2Bridge {
    const NAME: &'static str = "ros2-bridge";
    const SUMMARY: &'static str = "a live ROS 2 robot over Zenoh (rmw_zenoh's key expressions, CDR): its RGB-D, camera info, tf and map in; base goals (PoseStamped), arm motions (JointTrajectory) and trial outcomes (String) out";
    type Config = Ros2BridgeConfig;

    fn ports(_: &Ros2BridgeConfig) -> Ports {
        crate::operator::with_sensor_outputs(
            Ports::new().input::<SimCommand>(Self::COMMAND).input::<TrialReport>(Self::REPORT),
        )
    }

    /// Checks the config; the Zenoh session opens when the node starts (`check` connects to
    /// nothing).
    fn new(config: Ros2BridgeConfig) -> Result<Self, ConfigError> {
        let topics = subscriptions(&config).into_iter().map(|(t, _)| t).collect();
        // A GID per bridge, stable for its config: the DDS-style identity of its publishers.
        let mut gid = [0u8; 16];
        let digest = dataflow_api::rng::SplitMix64::new(config.domain_id as u64 ^ 0x726f_7332).next_u64();
        gid[..8].copy_from_slice(&digest.to_le_bytes());
        gid[8..].copy_from_slice(b"dataflow");
        Ok(Ros2Bridge {
            config,
            topics,
            live: None,
            buffer: BTreeMap::new(),
            last_stamp: None,
            sequence: 0,
            gid,
            goals: BTreeMap::new(),
            navigation: None,
            joints: BTreeMap::new(),
            joints_at: None,
        })
    }
}

impl Operator for Ros2Bridge {
    fn on_start(&mut self, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        use zenoh::Wait;
        let fail = |what: &str, e: &dyn std::fmt::Display| OperatorError::failed(format!("ros2-bridge: {what}: {e}"));
        let mut config = zenoh::Config::default();
        let set = |c: &mut zenoh::Config, k: &str, v: &str| c.insert_json5(k, v).map_err(|e| fail(k, &e));
        set(&mut config, "mode", "\"peer\"")?;
        set(
            &mut config,
            "connect/endpoints",
            &serde_json::to_string(&self.config.connect).map_err(|e| fail("connect", &e))?,
        )?;
        set(&mut config, "listen/endpoints", "[]")?;
        set(&mut config, "scouting/multicast/enabled", "false")?;
        let session = zenoh::open(config).wait().map_err(|e| fail("opening the Zenoh session", &e))?;
        let (tx, rx) = mpsc::channel();
        let mut subscribers = Vec::new();
        let mut keys = Vec::new();
        let types = subscriptions(&self.config);
        for (index, (topic, accepted)) in types.iter().enumerate() {
            for ty in accepted {
                let key = topic_key(self.config.domain_id, topic, ty, None);
                keys.push((index, key.clone()));
                let tx = tx.clone();
                let sub = session
                    .declare_subscriber(key.clone())
                    .callback(move |sample| {
                        let _ = tx.send((index, Self::now_ns(), sample.payload().to_bytes().into_owned()));
                    })
                    .wait()
                    .map_err(|e| fail(&format!("subscribing to {key}"), &e))?;
                subscribers.push(sub);
            }
        }
        let tokens = self.declare_in_graph(&session, ctx.node_id, &types)?;
        eprintln!(
            "[{}] ROS 2 over Zenoh: domain {}, {} topics from {}, publishing with {:?} type hashes; in the ROS graph as node /{}",
            Self::NAME,
            self.config.domain_id,
            types.len(),
            self.config.connect.join(", "),
            self.config.type_hashes,
            ros_node_name(ctx.node_id)
        );
        self.live = Some(Live {
            session,
            _subscribers: subscribers,
            _tokens: tokens,
            tx,
            rx,
            keys,
            last_cache_query: Instant::now(),
        });
        self.query_caches(false)?;
        Ok(Flow::Continue)
    }

    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        match msg.input {
            Self::REPORT => {
                let report: TrialReport = msg.decode()?;
                let data = serde_json::to_string(&report).map_err(|e| OperatorError::failed(e.to_string()))?;
                let topic = self.config.outcome_topic.clone();
                self.publish(&topic, &msg::StringMessage { data })?;
                return Ok(Flow::Continue);
            }
            Self::COMMAND => {}
            other => return Err(OperatorError::failed(format!("{} has no input `{other}`", Self::NAME))),
        }
        let command: SimCommand = msg.decode()?;
        match &command {
            SimCommand::Shutdown { .. } => return Ok(Flow::Finish),
            SimCommand::MoveBase { pose, .. } => self.navigate(pose)?,
            SimCommand::Execute { trajectory, .. } => self.execute(trajectory)?,
            SimCommand::Reset { .. } | SimCommand::Observe { .. } => {}
        }
        let o = self.next_observation()?;
        crate::operator::send_observation(&o, ctx)?;
        Ok(Flow::Continue)
    }

    fn on_upstream_closed(&mut self, _ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        Ok(Flow::Finish)
    }
}

/// The bridge's ROS node name: `dataflow_` and its node id, every character a ROS name cannot
/// hold as `_`.
fn ros_node_name(node_id: &str) -> String {
    let id: String = node_id.chars().map(|c| if c.is_ascii_alphanumeric() { c } else { '_' }).collect();
    format!("dataflow_{id}")
}

/// A goal id as ROS 2 tools print it (hex, 8-4-4-4-12).
fn uuid_hex(id: &msg::Uuid) -> String {
    let h: String = id.uuid.iter().map(|b| format!("{b:02x}")).collect();
    format!("{}-{}-{}-{}-{}", &h[..8], &h[8..12], &h[12..16], &h[16..20], &h[20..])
}

/// Registers `ros2-bridge`.
pub fn register(registry: &mut Registry) {
    registry.add::<Ros2Bridge>();
}

#[cfg(test)]
mod tests {
    use dataflow_api::messages::sim::{ArmWaypoint, GripperAction};

    use super::*;

    fn waypoint(torso: f64, arm: f64, gripper: Option<GripperAction>) -> ArmWaypoint {
        ArmWaypoint { positions: vec![torso, arm], gripper, attach: None, detach: false }
    }

    fn seconds(d: &msg::Duration) -> f64 {
        d.sec as f64 + d.nanosec as f64 * 1e-9
    }

    /// Open on the way, close at the grasp: the arm and torso hold still while the gripper
    /// moves, every controller on one timeline.
    #[test]
    fn gripper_actions_go_to_the_gripper_while_the_arm_holds() {
        let config = Ros2BridgeConfig { waypoint_duration_s: 2.0, gripper_duration_s: 1.0, ..Default::default() };
        let trajectory = ArmTrajectory {
            joint_names: vec!["torso_lift_joint".into(), "arm_left_1_joint".into()],
            waypoints: vec![
                waypoint(0.1, 0.5, Some(GripperAction::Open)),
                waypoint(0.2, 0.6, None),
                waypoint(0.3, 0.7, Some(GripperAction::Close)),
                waypoint(0.3, 0.4, None),
            ],
        };
        let (out, duration) = controller_trajectories(&config, &trajectory, &msg::Header::default()).unwrap();
        assert_eq!(duration, 10.0);
        let by_topic: BTreeMap<&str, &msg::JointTrajectory> = out.iter().map(|(t, m)| (t.as_str(), m)).collect();
        let times = |m: &msg::JointTrajectory| m.points.iter().map(|p| seconds(&p.time_from_start)).collect::<Vec<_>>();
        let arm = by_topic["/arm_left_controller/joint_trajectory"];
        assert_eq!(arm.joint_names, ["arm_left_1_joint"]);
        assert_eq!(times(arm), [2.0, 3.0, 5.0, 7.0, 8.0, 10.0]);
        assert_eq!(arm.points.iter().map(|p| p.positions[0]).collect::<Vec<_>>(), [0.5, 0.5, 0.6, 0.7, 0.7, 0.4]);
        let torso = by_topic["/torso_controller/joint_trajectory"];
        assert_eq!((torso.joint_names.clone(), times(torso)), (vec!["torso_lift_joint".to_string()], times(arm)));
        let gripper = by_topic["/gripper_left_controller/joint_trajectory"];
        assert_eq!(gripper.joint_names, ["gripper_left_left_finger_joint", "gripper_left_right_finger_joint"]);
        assert_eq!(times(gripper), [3.0, 7.0, 8.0]);
        let positions: Vec<Vec<f64>> = gripper.points.iter().map(|p| p.positions.clone()).collect();
        assert_eq!(positions, [vec![0.044, 0.044], vec![0.044, 0.044], vec![0.0, 0.0]]);

        // No gripper controller: a trajectory that grasps is refused, not sent without its grasp.
        let none = Ros2BridgeConfig { gripper_topic: String::new(), ..config.clone() };
        let err = controller_trajectories(&none, &trajectory, &msg::Header::default()).unwrap_err();
        assert!(err.contains("waypoint 0 has a gripper action (Open) and `gripper_topic` is empty"), "{err}");
        let bad = ArmTrajectory {
            waypoints: vec![ArmWaypoint { positions: vec![0.1], gripper: None, attach: None, detach: false }],
            ..trajectory
        };
        let err = controller_trajectories(&config, &bad, &msg::Header::default()).unwrap_err();
        assert!(err.contains("waypoint 0 has 1 positions for 2 joints"), "{err}");
    }

    #[test]
    fn bad_gripper_and_motion_configs_are_refused() {
        let bad = |c: Ros2BridgeConfig| c.validate().unwrap_err().to_string();
        let base = Ros2BridgeConfig::default();
        assert!(bad(Ros2BridgeConfig { gripper_open: vec![0.04], ..base.clone() }).contains("gripper_open"));
        assert!(
            bad(Ros2BridgeConfig { gripper_closed: vec![f64::NAN, 0.0], ..base.clone() }).contains("gripper_closed")
        );
        assert!(
            bad(Ros2BridgeConfig { joint_states_topic: "joint_states".into(), ..base.clone() })
                .contains("joint_states_topic")
        );
        assert!(bad(Ros2BridgeConfig { joint_tolerance: 0.0, ..base.clone() }).contains("joint_tolerance"));
        assert!(bad(Ros2BridgeConfig { motion_timeout_s: -1.0, ..base }).contains("motion_timeout_s"));
    }
}
