//! ROS 2 topics as rmw_zenoh puts them on Zenoh (rmw_zenoh_cpp 0.2, ROS 2 Jazzy; its
//! `docs/design.md`, "Topic key expressions"):
//!
//! * key expression `<domain_id>/<topic without its leading />/<DDS type name>/<type hash>`,
//!   for example `0/chatter/std_msgs::msg::dds_::String_/RIHS01_df66...`; the DDS type name of
//!   `pkg/msg/Name` is `pkg::msg::dds_::Name_`; the type hash is REP-2011's `RIHS01_<sha256>`
//!   on Jazzy and later, `TypeHashNotSupported` on Humble's rmw_zenoh;
//! * payload: the message's CDR (with its 4-byte encapsulation header);
//! * attachment: the publisher's sequence number (i64), its source timestamp (i64 ns) and its
//!   16-byte GID, in zenoh-ext's serialisation (little-endian integers, a fixed array as its
//!   bytes): 32 bytes.
//!
//! Subscriptions here match any type hash (`*`), so one bridge hears Humble and Jazzy robots.
//!
//! Graph introspection ([`liveliness_token`]): each node, publisher and subscription declares a
//! Zenoh liveliness token whose key says what it is, which `ros2 node list`, `ros2 topic list`
//! / `info` and the matched-endpoint counts read:
//! `@ros2_lv/<domain>/<session id>/<node id>/<entity id>/<NN|MP|MS>/<enclave>/<namespace>/<node
//! name>[/<topic>/<DDS type name>/<type hash>/<QoS>]`, every `/` inside a name written `%`
//! (rmw_zenoh_cpp's `liveliness_utils.cpp`, the `KeyexprIndex` layout of rmw_zenoh 0.2+), the
//! QoS as `<reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:
//! <liveliness>,<lease s>,<ns>` with each value left empty where it is rmw_zenoh's default
//! (reliable, transient local, keep last 42, infinite durations, automatic liveliness).

use serde::{Deserialize, Serialize};

/// Which type hash goes into the key expressions this side publishes on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum TypeHashes {
    /// REP-2011 hashes (ROS 2 Jazzy and later).
    Rihs01,
    /// `TypeHashNotSupported` (ROS 2 Humble's rmw_zenoh).
    NotSupported,
}

/// The RIHS01 hashes of the types this side publishes or reads (ROS 2 Jazzy's definitions;
/// checked against the `rosbags` package's `hash_rihs01` by `tests/rmw_zenoh.rs`).
pub const RIHS01: &[(&str, &str)] = &[
    ("geometry_msgs/msg/PoseStamped", "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"),
    ("trajectory_msgs/msg/JointTrajectory", "RIHS01_179b33eba59d676f6d967ac71fe35e7ca2f64b2f3928f4a018cec115e213796e"),
    ("std_msgs/msg/String", "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"),
    ("sensor_msgs/msg/Image", "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47"),
    ("sensor_msgs/msg/CompressedImage", "RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a"),
    ("sensor_msgs/msg/CameraInfo", "RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275"),
    ("tf2_msgs/msg/TFMessage", "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"),
    ("nav_msgs/msg/OccupancyGrid", "RIHS01_8d348150c12913a31ee0ec170fbf25089e4745d17035792a1ba94d6f0bc0cfc7"),
    ("action_msgs/msg/GoalStatusArray", "RIHS01_6c1684b00f177d37438febe6e709fc4e2b0d4248dca4854946f9ed8b30cda83e"),
    ("sensor_msgs/msg/JointState", "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"),
];

/// What a liveliness token announces.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Entity {
    Node,
    Publisher,
    Subscription,
}

/// A topic's QoS as a token states it (what this side uses: deadline, lifespan and liveliness
/// are always the defaults).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    pub reliable: bool,
    pub transient_local: bool,
    /// Keep-last depth.
    pub depth: u32,
}

impl Qos {
    /// rclcpp's default for publishers and subscriptions: reliable, volatile, keep last 10.
    pub const DEFAULT: Qos = Qos { reliable: true, transient_local: false, depth: 10 };

    /// The token's QoS segment: rmw's enum values (reliability 1 reliable / 2 best effort,
    /// durability 1 transient local / 2 volatile), empty where rmw_zenoh's default.
    pub fn keyexpr(&self) -> String {
        let reliability = if self.reliable { String::new() } else { "2".into() };
        let durability = if self.transient_local { String::new() } else { "2".into() };
        let depth = if self.depth == 42 { String::new() } else { self.depth.to_string() };
        format!("{reliability}:{durability}:,{depth}:,:,:,,")
    }
}

/// A name inside a token: every `/` as `%`.
fn mangle(name: &str) -> String {
    name.replace('/', "%")
}

/// A node's identity in the graph: its domain, session, node id, namespace and name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeIdentity {
    pub domain: u32,
    /// The Zenoh session id, as Zenoh prints it (lower-case hex).
    pub session: String,
    pub node_id: u32,
    pub namespace: String,
    pub name: String,
}

/// The liveliness token of `entity` (`entity_id` unique in the session; the node's own token
/// uses its node id), with `topic` = (topic name, type name, type hash, QoS) for publishers and
/// subscriptions.
pub fn liveliness_token(
    node: &NodeIdentity,
    entity_id: u32,
    entity: Entity,
    topic: Option<(&str, &str, &str, Qos)>,
) -> String {
    let kind = match entity {
        Entity::Node => "NN",
        Entity::Publisher => "MP",
        Entity::Subscription => "MS",
    };
    // The enclave: none ("/" mangled, as rcl gives it without security).
    let mut token = format!(
        "@ros2_lv/{}/{}/{}/{entity_id}/{kind}/%/{}/{}",
        node.domain,
        node.session,
        node.node_id,
        mangle(&node.namespace),
        mangle(&node.name)
    );
    if let Some((name, type_name, hash, qos)) = topic {
        token += &format!("/{}/{}/{}/{}", mangle(name), mangle(&dds_type_name(type_name)), mangle(hash), qos.keyexpr());
    }
    token
}

/// `pkg/msg/Name` -> `pkg::msg::dds_::Name_`.
pub fn dds_type_name(type_name: &str) -> String {
    let parts: Vec<&str> = type_name.split('/').collect();
    match parts.as_slice() {
        [pkg, kind, name] => format!("{pkg}::{kind}::dds_::{name}_"),
        _ => type_name.replace('/', "::"),
    }
}

/// The hash segment of a key expression for `type_name`.
pub fn type_hash(type_name: &str, hashes: TypeHashes) -> Result<&'static str, String> {
    match hashes {
        TypeHashes::NotSupported => Ok("TypeHashNotSupported"),
        TypeHashes::Rihs01 => RIHS01
            .iter()
            .find(|(t, _)| *t == type_name)
            .map(|(_, h)| *h)
            .ok_or_else(|| format!("no RIHS01 hash known for {type_name}")),
    }
}

/// The key expression of `topic` (`/xtion/rgb/image_raw`) with `type_name` in `domain`; `hash`
/// `None` matches any type hash (for subscribing).
pub fn topic_key(domain: u32, topic: &str, type_name: &str, hash: Option<&str>) -> String {
    format!("{domain}/{}/{}/{}", topic.trim_start_matches('/'), dds_type_name(type_name), hash.unwrap_or("*"))
}

/// A publication's attachment: sequence number, source timestamp (ns), GID.
pub fn attachment(sequence: i64, timestamp_ns: i64, gid: &[u8; 16]) -> [u8; 32] {
    let mut out = [0u8; 32];
    out[..8].copy_from_slice(&sequence.to_le_bytes());
    out[8..16].copy_from_slice(&timestamp_ns.to_le_bytes());
    out[16..].copy_from_slice(gid);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn key_expressions_follow_rmw_zenoh() {
        let hash = type_hash("std_msgs/msg/String", TypeHashes::Rihs01).unwrap();
        assert_eq!(
            topic_key(0, "/chatter", "std_msgs/msg/String", Some(hash)),
            "0/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
        );
        assert_eq!(
            topic_key(3, "/xtion/rgb/image_raw", "sensor_msgs/msg/Image", None),
            "3/xtion/rgb/image_raw/sensor_msgs::msg::dds_::Image_/*"
        );
        assert_eq!(type_hash("x/msg/Y", TypeHashes::NotSupported).unwrap(), "TypeHashNotSupported");
        assert!(type_hash("x/msg/Y", TypeHashes::Rihs01).is_err());
        let a = attachment(5, 7, &[9; 16]);
        assert_eq!((&a[..8], &a[8..16], &a[16..]), (&5i64.to_le_bytes()[..], &7i64.to_le_bytes()[..], &[9u8; 16][..]));
    }

    /// The tokens as rmw_zenoh writes them (its `liveliness_utils.cpp`).
    #[test]
    fn liveliness_tokens_follow_rmw_zenoh() {
        let node = NodeIdentity {
            domain: 0,
            session: "a1b2c3".into(),
            node_id: 0,
            namespace: "/".into(),
            name: "dataflow_robot".into(),
        };
        assert_eq!(liveliness_token(&node, 0, Entity::Node, None), "@ros2_lv/0/a1b2c3/0/0/NN/%/%/dataflow_robot");
        let hash = type_hash("geometry_msgs/msg/PoseStamped", TypeHashes::Rihs01).unwrap();
        assert_eq!(
            liveliness_token(
                &node,
                3,
                Entity::Publisher,
                Some(("/goal_pose", "geometry_msgs/msg/PoseStamped", hash, Qos::DEFAULT))
            ),
            format!(
                "@ros2_lv/0/a1b2c3/0/3/MP/%/%/dataflow_robot/%goal_pose/geometry_msgs::msg::dds_::PoseStamped_/{hash}/:2:,10:,:,:,,"
            )
        );
        let latched = Qos { reliable: true, transient_local: true, depth: 1 };
        let token = liveliness_token(
            &NodeIdentity { namespace: "/tiago".into(), ..node },
            4,
            Entity::Subscription,
            Some(("/tf_static", "tf2_msgs/msg/TFMessage", "TypeHashNotSupported", latched)),
        );
        assert_eq!(
            token,
            "@ros2_lv/0/a1b2c3/0/4/MS/%/%tiago/dataflow_robot/%tf_static/tf2_msgs::msg::dds_::TFMessage_/TypeHashNotSupported/::,1:,:,:,,"
        );
        assert_eq!(Qos { reliable: false, transient_local: false, depth: 42 }.keyexpr(), "2:2:,:,:,:,,");
    }
}
