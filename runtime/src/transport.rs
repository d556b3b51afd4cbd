//! The two transports of an edge.
//!
//! * **iceoryx2** publish-subscribe on `[u8]` slices for local edges between built-in operators:
//!   the producer writes the frame once into a loaned shared-memory sample; every subscriber
//!   reads it in place (the operator gets a `&[u8]` into shared memory, and zero-copy views of
//!   images and depth borrow from it).
//! * **Zenoh** for edges to external programs (other languages) or other machines: a router in
//!   the supervisor listens on loopback only (`tcp/127.0.0.1:<port>`), multicast scouting is
//!   off, nodes connect to it as clients.
//!
//! Both carry the same frames (`dataflow_api::frame`).

use std::collections::BTreeMap;
use std::mem::MaybeUninit;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result, anyhow};
use dataflow_api::frame::{FLAG_END_OF_STREAM, FRAME_HEADER_LEN, FrameHeader};
use iceoryx2::prelude::*;

use crate::plan::{Plan, PlanNode, Transport};
use crate::spec::DropPolicy;

pub type IceNode = iceoryx2::node::Node<ipc::Service>;
pub type IcePublisher = iceoryx2::port::publisher::Publisher<ipc::Service, [u8], ()>;
pub type IceSubscriber = iceoryx2::port::subscriber::Subscriber<ipc::Service, [u8], ()>;
pub type IceSample = iceoryx2::sample::Sample<ipc::Service, [u8], ()>;

/// Nanoseconds since the unix epoch (the frames' `publish_time_ns`; MCAP log time).
pub fn now_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0)
}

/// Creates this process's iceoryx2 node. Signal handling stays with us (the supervisor and the
/// node loop decide how to stop), not with iceoryx2.
pub fn ice_node(name: &str) -> Result<IceNode> {
    let node_name = NodeName::new(name).map_err(|e| anyhow!("iceoryx2 node name `{name}`: {e:?}"))?;
    NodeBuilder::new()
        .name(&node_name)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| anyhow!("cannot create iceoryx2 node: {e:?}"))
}

/// Number of iceoryx2 nodes whose process died without removing its resources.
pub fn dead_iceoryx2_nodes() -> usize {
    let mut dead = 0;
    let _ = iceoryx2::node::Node::<ipc::Service>::list(Config::global_config(), |state| {
        if let NodeState::Dead(_) = state {
            dead += 1;
        }
        CallbackProgression::Continue
    });
    dead
}

/// Removes shared-memory resources left by processes of earlier runs that died (SIGKILL).
/// Returns how many dead processes' resources were removed and how many remain.
/// (Creating an iceoryx2 node already removes what it can; this makes it explicit and counts.)
pub fn cleanup_stale_iceoryx2() -> Result<(usize, usize, IceNode)> {
    let before = dead_iceoryx2_nodes();
    let node = ice_node("supervisor")?;
    node.try_cleanup_dead_nodes();
    let after = dead_iceoryx2_nodes();
    Ok((before.saturating_sub(after), after, node))
}

/// Service parameters of one output, derived from the plan so that every process that opens
/// the service asks for the same thing.
#[derive(Debug, Clone, Copy)]
pub struct ServiceShape {
    pub max_subscribers: usize,
    pub buffer_size: usize,
    /// Drop the oldest sample when a subscriber's queue is full (else the producer waits).
    pub overflow: bool,
}

/// Extra subscriber slots per output: the recorder and a spare (a tool attaching for a look).
const EXTRA_SUBSCRIBERS: usize = 2;

pub fn shape_of(plan: &Plan, producer: &str, output: &str) -> ServiceShape {
    let consumers: Vec<_> = plan
        .nodes
        .iter()
        .flat_map(|n| n.inputs.iter())
        .filter(|i| i.producer == producer && i.output == output)
        .collect();
    ServiceShape {
        max_subscribers: consumers.len() + EXTRA_SUBSCRIBERS,
        buffer_size: consumers.iter().map(|c| c.queue_size).max().unwrap_or(crate::plan::DEFAULT_QUEUE),
        overflow: !consumers.is_empty() && consumers.iter().all(|c| c.drop == DropPolicy::Oldest),
    }
}

/// iceoryx2 service name of an output for a run.
pub fn ice_service_name(run_id: &str, plan: &Plan, node: &str, output: &str) -> String {
    format!("{}/{}", run_id, plan.key(node, output))
}

fn open_service(
    ice: &IceNode,
    name: &str,
    shape: ServiceShape,
) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, [u8], ()>> {
    let service_name = ServiceName::new(name).map_err(|e| anyhow!("iceoryx2 service name `{name}`: {e:?}"))?;
    ice.service_builder(&service_name)
        .publish_subscribe::<[u8]>()
        .payload_alignment(Alignment::new(8).expect("8 is a power of two"))
        .max_publishers(1)
        .max_subscribers(shape.max_subscribers)
        .subscriber_max_buffer_size(shape.buffer_size)
        .history_size(0)
        .enable_safe_overflow(shape.overflow)
        .open_or_create()
        .map_err(|e| anyhow!("cannot open iceoryx2 service `{name}`: {e:?}"))
}

/// Creates the iceoryx2 publisher of an output.
pub fn ice_publisher(ice: &IceNode, name: &str, shape: ServiceShape) -> Result<IcePublisher> {
    let service = open_service(ice, name, shape)?;
    service
        .publisher_builder()
        .initial_max_slice_len(64 * 1024)
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .max_loaned_samples(2)
        .backpressure_strategy(if shape.overflow {
            BackpressureStrategy::DiscardData
        } else {
            BackpressureStrategy::RetryUntilDelivered
        })
        .create()
        .map_err(|e| anyhow!("cannot create iceoryx2 publisher on `{name}`: {e:?}"))
}

/// Creates an iceoryx2 subscriber of an output.
pub fn ice_subscriber(ice: &IceNode, name: &str, shape: ServiceShape) -> Result<IceSubscriber> {
    let service = open_service(ice, name, shape)?;
    service
        .subscriber_builder()
        .buffer_size(shape.buffer_size)
        .create()
        .map_err(|e| anyhow!("cannot create iceoryx2 subscriber on `{name}`: {e:?}"))
}

/// Publishes one frame: loans `FRAME_HEADER_LEN + len` bytes of shared memory, writes the
/// header and lets `write` fill the body in place, sends.
pub fn ice_publish(
    publisher: &IcePublisher,
    header: &FrameHeader,
    len: usize,
    write: &mut dyn FnMut(&mut [u8]),
) -> Result<()> {
    let mut sample = publisher.loan_slice_uninit(FRAME_HEADER_LEN + len).map_err(|e| anyhow!("loan failed: {e:?}"))?;
    let payload: &mut [MaybeUninit<u8>] = sample.payload_mut();
    // SAFETY: `u8` has no invalid bit patterns and every byte of the slice is written below
    // (header, then the whole body) before the sample is sent or read. Shared memory is mapped,
    // initialised memory (zero-filled by the OS, or an earlier sample's bytes); we only avoid a
    // redundant memset of multi-megabyte frames.
    let bytes: &mut [u8] = unsafe { &mut *(payload as *mut [MaybeUninit<u8>] as *mut [u8]) };
    header.write(&mut bytes[..FRAME_HEADER_LEN]);
    write(&mut bytes[FRAME_HEADER_LEN..]);
    // SAFETY: fully written above.
    let sample = unsafe { sample.assume_init() };
    sample.send().map_err(|e| anyhow!("send failed: {e:?}"))?;
    Ok(())
}

// ---------------------------------------------------------------- Zenoh

/// Where Zenoh sessions meet: the supervisor's router endpoint(s).
pub fn zenoh_client_config(connect: &[String]) -> Result<zenoh::Config> {
    let mut config = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: &str| {
        c.insert_json5(k, v).map_err(|e| anyhow!("zenoh config {k}={v}: {e}"))
    };
    set(&mut config, "mode", "\"client\"")?;
    set(&mut config, "connect/endpoints", &serde_json::to_string(connect)?)?;
    set(&mut config, "scouting/multicast/enabled", "false")?;
    set(&mut config, "scouting/gossip/enabled", "false")?;
    set(&mut config, "listen/endpoints", "[]")?;
    set_lease(&mut config)?;
    if let Some(auth) = ZenohAuth::from_env()? {
        auth.apply(&mut config, false)?;
    }
    Ok(config)
}

/// The supervisor's (or a daemon's) router: listens on the given endpoints (loopback by
/// default); with `auth`, presents its credentials and accepts only sessions that have them.
pub fn zenoh_router_config(listen: &[String], connect: &[String], auth: Option<&ZenohAuth>) -> Result<zenoh::Config> {
    let mut config = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: &str| {
        c.insert_json5(k, v).map_err(|e| anyhow!("zenoh config {k}={v}: {e}"))
    };
    set(&mut config, "mode", "\"router\"")?;
    set(&mut config, "listen/endpoints", &serde_json::to_string(listen)?)?;
    set(&mut config, "connect/endpoints", &serde_json::to_string(connect)?)?;
    set(&mut config, "scouting/multicast/enabled", "false")?;
    set(&mut config, "scouting/gossip/enabled", "false")?;
    set_lease(&mut config)?;
    if let Some(auth) = auth {
        auth.apply(&mut config, true)?;
    }
    Ok(config)
}

/// Zenoh user/password authentication for a deployment over several machines: a file of
/// `user:password` lines (Zenoh's dictionary format). Every Zenoh session of a run that has one
/// (the coordinator's router, each daemon's, and every node's, which get the file's path in
/// `DATAFLOW_ZENOH_AUTH`) presents the first line's credentials and accepts only sessions that
/// present one of the file's lines; a session without them is refused when its link opens.
/// The passwords stay in the file: they are never in a plan, an environment variable, a log or
/// a recording.
#[derive(Debug, Clone)]
pub struct ZenohAuth {
    pub file: std::path::PathBuf,
    user: String,
    password: String,
}

/// The environment variable that gives a node process the credentials file's path.
pub const AUTH_ENV: &str = "DATAFLOW_ZENOH_AUTH";

impl ZenohAuth {
    /// Reads and checks the file (the error names the file and line, never a password).
    pub fn from_file(file: &std::path::Path) -> Result<ZenohAuth> {
        let text = std::fs::read_to_string(file)
            .with_context(|| format!("cannot read the Zenoh credentials file {}", file.display()))?;
        let mut first = None;
        for (n, line) in text.lines().enumerate() {
            match line.split_once(':') {
                Some((u, p)) if !u.is_empty() && !p.is_empty() && !u.contains(char::is_whitespace) => {
                    first.get_or_insert((u.to_string(), p.to_string()));
                }
                _ => anyhow::bail!(
                    "{}:{}: expected `user:password` (a non-empty user without spaces, a non-empty password)",
                    file.display(),
                    n + 1
                ),
            }
        }
        let (user, password) = first.ok_or_else(|| anyhow!("{}: no `user:password` line", file.display()))?;
        let file = file.canonicalize().unwrap_or_else(|_| file.to_path_buf());
        Ok(ZenohAuth { file, user, password })
    }

    /// The credentials of a node process, if its supervisor gave it a file.
    pub fn from_env() -> Result<Option<ZenohAuth>> {
        match std::env::var_os(AUTH_ENV) {
            Some(p) if !p.is_empty() => Ok(Some(ZenohAuth::from_file(std::path::Path::new(&p))?)),
            _ => Ok(None),
        }
    }

    /// Credentials to present and, for a router, the users to accept.
    pub fn apply(&self, config: &mut zenoh::Config, accept: bool) -> Result<()> {
        let set = |c: &mut zenoh::Config, k: &str, v: String| {
            c.insert_json5(k, &v).map_err(|e| anyhow!("zenoh config {k}: {e}"))
        };
        set(config, "transport/auth/usrpwd/user", serde_json::to_string(&self.user)?)?;
        set(config, "transport/auth/usrpwd/password", serde_json::to_string(&self.password)?)?;
        if accept {
            set(config, "transport/auth/usrpwd/dictionary_file", serde_json::to_string(&self.file)?)?;
        }
        Ok(())
    }
}

/// A link whose peer has been silent for [`ZENOH_LEASE_MS`] is closed (Zenoh's default is
/// 10 s), so a publisher blocked on a dead link to another machine is released soon after
/// the daemon's loss is noticed (`crate::remote::DEFAULT_LOSS_TIMEOUT`), not 10 s later.
fn set_lease(config: &mut zenoh::Config) -> Result<()> {
    config
        .insert_json5("transport/link/tx/lease", &ZENOH_LEASE_MS.to_string())
        .map_err(|e| anyhow!("zenoh config transport/link/tx/lease: {e}"))?;
    // Four keep-alives per lease (Zenoh's default ratio).
    config.insert_json5("transport/link/tx/keep_alive", "4").map_err(|e| anyhow!("zenoh config keep_alive: {e}"))
}

/// Zenoh's lease on every link of a run, in milliseconds.
pub const ZENOH_LEASE_MS: u64 = 2000;

/// A free loopback TCP port for the router (bound and released; the router binds it next).
/// Checks a Zenoh endpoint given to listen on: `<protocol>/<address>:<port>`. Listening beyond
/// loopback is never a default: it happens only on an endpoint someone wrote.
pub fn check_listen_endpoint(endpoint: &str) -> Result<()> {
    let ok = endpoint.split_once('/').is_some_and(|(proto, addr)| {
        !proto.is_empty()
            && addr.rsplit_once(':').is_some_and(|(host, port)| !host.is_empty() && port.parse::<u16>().is_ok())
    });
    if !ok {
        anyhow::bail!("listen endpoint `{endpoint}`: expected <protocol>/<address>:<port>, e.g. tcp/192.168.1.10:7447");
    }
    Ok(())
}

pub fn free_loopback_port() -> Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("no free loopback port")?;
    Ok(l.local_addr()?.port())
}

pub fn zenoh_open(config: zenoh::Config) -> Result<zenoh::Session> {
    use zenoh::Wait;
    zenoh::open(config).wait().map_err(|e| anyhow!("cannot open zenoh session: {e}"))
}

/// A Zenoh publisher that never drops (blocks on congestion), so edges are lossless.
pub fn zenoh_publisher(session: &zenoh::Session, key: &str) -> Result<zenoh::pubsub::Publisher<'static>> {
    use zenoh::Wait;
    use zenoh::qos::CongestionControl;
    session
        .declare_publisher(key.to_string())
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(|e| anyhow!("cannot declare zenoh publisher `{key}`: {e}"))
}

/// A Zenoh subscriber that forwards every payload to a channel.
pub fn zenoh_subscriber(
    session: &zenoh::Session,
    key: &str,
    tx: mpsc::Sender<(usize, Vec<u8>)>,
    tag: usize,
) -> Result<zenoh::pubsub::Subscriber<()>> {
    use zenoh::Wait;
    session
        .declare_subscriber(key.to_string())
        .callback(move |sample| {
            let _ = tx.send((tag, sample.payload().to_bytes().into_owned()));
        })
        .wait()
        .map_err(|e| anyhow!("cannot declare zenoh subscriber `{key}`: {e}"))
}

/// Waits (bounded) until a Zenoh publisher has at least one matching subscriber, so the first
/// frames of a run are not published into the void.
pub fn zenoh_wait_matched(publisher: &zenoh::pubsub::Publisher<'static>, timeout: Duration) -> bool {
    use zenoh::Wait;
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if publisher.matching_status().wait().map(|s| s.matching()).unwrap_or(false) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    false
}

/// One output of a node process: its iceoryx2 publisher and/or Zenoh publisher.
pub struct OutPort {
    pub name: String,
    pub kind: Option<u16>,
    pub seq: u64,
    pub ice: Option<IcePublisher>,
    pub zen: Option<zenoh::pubsub::Publisher<'static>>,
    pub zen_consumers: bool,
    scratch: Vec<u8>,
}

impl OutPort {
    /// Publishes one frame on every transport of this output.
    pub fn publish(&mut self, kind: u16, flags: u16, len: usize, write: &mut dyn FnMut(&mut [u8])) -> Result<()> {
        let header = FrameHeader { kind, flags, seq: self.seq, publish_time_ns: now_ns() };
        self.seq += 1;
        match (&self.ice, &self.zen) {
            (Some(ice), None) => ice_publish(ice, &header, len, write)?,
            (ice, Some(zen)) => {
                use zenoh::Wait;
                // Zenoh needs owned bytes; build the frame once and hand the same bytes to
                // iceoryx2 if this output has both.
                self.scratch.clear();
                self.scratch.resize(FRAME_HEADER_LEN + len, 0);
                header.write(&mut self.scratch[..FRAME_HEADER_LEN]);
                write(&mut self.scratch[FRAME_HEADER_LEN..]);
                if let Some(ice) = ice {
                    let body = &self.scratch[FRAME_HEADER_LEN..];
                    ice_publish(ice, &header, len, &mut |b| b.copy_from_slice(body))?;
                }
                zen.put(self.scratch.clone()).wait().map_err(|e| anyhow!("zenoh put: {e}"))?;
            }
            (None, None) => {}
        }
        Ok(())
    }

    /// Publishes the end-of-stream frame.
    pub fn close(&mut self) -> Result<()> {
        self.publish(self.kind.unwrap_or(0), FLAG_END_OF_STREAM, 0, &mut |_| {})
    }
}

/// An input of a node process.
pub enum InSource {
    Ice(IceSubscriber),
    /// Frames arrive through the shared Zenoh channel, tagged with this input's index.
    Zenoh,
}

pub struct InPort {
    pub name: String,
    pub source: InSource,
    pub in_cycle: bool,
    pub closed: bool,
}

/// The ports of one node process.
pub struct NodePorts {
    pub ice: IceNode,
    pub session: Option<zenoh::Session>,
    pub outputs: BTreeMap<String, OutPort>,
    pub inputs: Vec<InPort>,
    pub zenoh_rx: mpsc::Receiver<(usize, Vec<u8>)>,
    _zenoh_subs: Vec<zenoh::pubsub::Subscriber<()>>,
}

impl NodePorts {
    /// Attaches every iceoryx2 port to the peers that exist now (both ends of an edge must have
    /// attached before its queue can fill without loss).
    pub fn attach_iceoryx2(&self) -> Result<()> {
        use iceoryx2::port::update_connections::UpdateConnections;
        for port in self.outputs.values() {
            if let Some(p) = &port.ice {
                p.update_connections().map_err(|e| anyhow!("output `{}`: {e:?}", port.name))?;
            }
        }
        for input in &self.inputs {
            if let InSource::Ice(sub) = &input.source {
                sub.update_connections().map_err(|e| anyhow!("input `{}`: {e:?}", input.name))?;
            }
        }
        Ok(())
    }

    /// Closes this node's subscriptions (a finished node reads no more): a producer that still
    /// sends must not wait on a queue nobody empties. The outputs stay open.
    pub fn drop_inputs(&mut self) {
        self.inputs.clear();
        self._zenoh_subs.clear();
    }

    /// Opens every port of `node` as the plan says.
    pub fn open(plan: &Plan, run_id: &str, node: &PlanNode, zenoh_connect: &[String]) -> Result<NodePorts> {
        let ice = ice_node(&node.id)?;
        let needs_zenoh =
            node.inputs.iter().any(|i| i.transport == Transport::Zenoh) || node.outputs.iter().any(|o| o.zenoh);
        let session = if needs_zenoh { Some(zenoh_open(zenoh_client_config(zenoh_connect)?)?) } else { None };
        let mut outputs = BTreeMap::new();
        for o in &node.outputs {
            let shape = shape_of(plan, &node.id, &o.name);
            let ice_pub = if o.iceoryx2 {
                Some(ice_publisher(&ice, &ice_service_name(run_id, plan, &node.id, &o.name), shape)?)
            } else {
                None
            };
            let zen = match (&session, o.zenoh) {
                (Some(s), true) => Some(zenoh_publisher(s, &plan.key(&node.id, &o.name))?),
                _ => None,
            };
            outputs.insert(
                o.name.clone(),
                OutPort {
                    name: o.name.clone(),
                    kind: o.kind,
                    seq: 0,
                    ice: ice_pub,
                    zen,
                    zen_consumers: o.zenoh,
                    scratch: Vec::new(),
                },
            );
        }
        let (tx, zenoh_rx) = mpsc::channel();
        let mut subs = Vec::new();
        let mut inputs = Vec::new();
        for (idx, i) in node.inputs.iter().enumerate() {
            let source = match i.transport {
                Transport::Iceoryx2 => {
                    let shape = shape_of(plan, &i.producer, &i.output);
                    InSource::Ice(ice_subscriber(&ice, &ice_service_name(run_id, plan, &i.producer, &i.output), shape)?)
                }
                Transport::Zenoh => {
                    let s = session.as_ref().expect("zenoh session for zenoh inputs");
                    subs.push(zenoh_subscriber(s, &plan.key(&i.producer, &i.output), tx.clone(), idx)?);
                    InSource::Zenoh
                }
            };
            inputs.push(InPort { name: i.name.clone(), source, in_cycle: i.in_cycle, closed: false });
        }
        Ok(NodePorts { ice, session, outputs, inputs, zenoh_rx, _zenoh_subs: subs })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn credentials_files_are_checked_and_their_errors_show_no_password() {
        let dir = std::env::temp_dir().join(format!("dataflow-auth-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = |name: &str, text: &str| {
            let p = dir.join(name);
            std::fs::write(&p, text).unwrap();
            p
        };
        let ok = ZenohAuth::from_file(&file("ok", "robot:s3cret\nother:pw2\n")).unwrap();
        assert_eq!((ok.user.as_str(), ok.password.as_str()), ("robot", "s3cret"));
        for (name, text, want) in [
            ("empty", "", "no `user:password` line"),
            ("no-colon", "robot s3cret\n", ":1: expected `user:password`"),
            ("no-password", "robot:\n", ":1: expected `user:password`"),
            ("second-line", "robot:s3cret\n:nouser\n", ":2: expected `user:password`"),
        ] {
            let e = format!("{:#}", ZenohAuth::from_file(&file(name, text)).unwrap_err());
            assert!(e.contains(want), "{name}: {e}");
            assert!(!e.contains("s3cret"), "{name}: the error shows a password: {e}");
        }
        assert!(ZenohAuth::from_file(&dir.join("missing")).is_err());
        // The router accepts the file's users; a client only presents its credentials.
        let mut router = zenoh::Config::default();
        ok.apply(&mut router, true).unwrap();
        assert!(router.get_json("transport/auth/usrpwd/dictionary_file").unwrap().contains("ok"));
        let mut client = zenoh::Config::default();
        ok.apply(&mut client, false).unwrap();
        assert_eq!(client.get_json("transport/auth/usrpwd/dictionary_file").unwrap(), "null");
        assert!(check_listen_endpoint("tcp/10.0.0.1:7447").is_ok());
        for bad in ["10.0.0.1:7447", "tcp/10.0.0.1", "tcp/:7447", "tcp/10.0.0.1:port"] {
            assert!(check_listen_endpoint(bad).is_err(), "{bad}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
