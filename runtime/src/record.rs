//! The recorder: every edge of a run into one MCAP file (zstd chunks, summary, index).
//!
//! One channel per output, topic `/<node>/<output>`, log time = publish time of the frame.
//! JSON kinds are recorded as their JSON body with the kind's JSON schema (`jsonschema`);
//! binary kinds (images, depth, masks, grids, points) as their exact wire body
//! (`dataflow.binary`, schema = the kind's layout description), so a replay feeds operators
//! the very bytes they saw. Images, depth, masks, grids, PNGs and planar poses are also written
//! to a Foxglove view channel (`/<node>/<output>/foxglove`, `foxglove.RawImage`,
//! `foxglove.CompressedImage`, `foxglove.Grid`, `foxglove.PoseInFrame`, JSON encoding) so that
//! Foxglove displays them.
//!
//! The recorder runs inside the supervisor: a reader thread takes frames off the transports
//! (copying them out of shared memory at once, so producers are not held back by compression)
//! and a writer thread encodes. The file is finalised on a normal end, on Ctrl-C, and when a
//! node fails: the supervisor always calls [`Recorder::finish`].

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, mpsc};
use std::thread::JoinHandle;
use std::time::Duration;

use anyhow::{Context as _, Result, anyhow};
use base64::Engine as _;
use dataflow_api::frame::FrameHeader;
use dataflow_api::message::{BodyEncoding, Decode, View, kind_by_id};
use dataflow_api::messages::kinematics::RobotShapes;
use dataflow_api::messages::planning::{BasePlacement, CandidateSet, PlacementOutcome, TIAGO_BASE_RADIUS_M};
use dataflow_api::messages::projection::ArrowSet;
use dataflow_api::messages::sensor::{
    CameraInfo, DEPTH, DepthEncoding, DepthView, ENCODED_IMAGE, EncodedImage, IMAGE, ImageView, MASK, MaskView,
    OCCUPANCY_GRID, OccupancyGrid, POINTS, PointFrame, Points, Pose2, Pose3,
};
use dataflow_recording::{
    GRAPH_ATTACHMENT_PREFIX, META_CLOCK_OFFSET_NS, META_CLOCK_UNCERTAINTY_NS, META_KIND_ID, META_MACHINE, META_NODE,
    META_OPERATOR, META_OUTPUT, META_VIEW_OF, PLAN_ATTACHMENT, RUN_GIT_COMMIT, RUN_GRAPH, RUN_ID, RUN_MACHINE,
    RUN_METADATA, RUN_OVERRIDES, RUN_SEED, RUN_VERSION,
};

use crate::plan::{NodeKind, Plan};
use crate::transport::{self, IceNode, IceSubscriber};

/// Message encoding of binary kinds' channels.
pub const BINARY_ENCODING: &str = "dataflow.binary";

/// A frame copied off a transport.
struct Captured {
    topic: usize,
    frame: Vec<u8>,
}

/// One recorded output.
#[derive(Debug, Clone)]
pub struct Topic {
    pub node: String,
    pub output: String,
    pub kind: Option<u16>,
    pub operator: String,
    pub machine: String,
    /// The producer's clock minus the coordinator's (ns), and the estimate's error bound.
    pub clock: (i64, u64),
}

impl Topic {
    /// The metadata of its channel: who produced it, its kind, its machine and clock.
    pub(crate) fn channel_metadata(&self, kind: u16) -> BTreeMap<String, String> {
        let mut meta = BTreeMap::new();
        meta.insert(META_NODE.to_string(), self.node.clone());
        meta.insert(META_OUTPUT.to_string(), self.output.clone());
        meta.insert(META_OPERATOR.to_string(), self.operator.clone());
        meta.insert(META_KIND_ID.to_string(), kind.to_string());
        meta.insert(META_MACHINE.to_string(), self.machine.clone());
        if self.clock != (0, 0) {
            meta.insert(META_CLOCK_OFFSET_NS.to_string(), self.clock.0.to_string());
            meta.insert(META_CLOCK_UNCERTAINTY_NS.to_string(), self.clock.1.to_string());
        }
        meta
    }
}

/// How a recording was made, written at its start: the [`RUN_METADATA`] record, the resolved
/// plan and the graph file as attachments.
#[derive(Debug, Clone, Default)]
pub struct Provenance {
    pub metadata: BTreeMap<String, String>,
    pub plan_json: Vec<u8>,
    /// The graph file given to `run` (its name, its text), if it could be read.
    pub graph: Option<(String, Vec<u8>)>,
}

impl Provenance {
    /// What `dataflow run` knows of its run.
    pub fn of_run(plan: &Plan, opts: &crate::supervisor::RunOptions, run_id: &str) -> Provenance {
        let mut metadata = BTreeMap::new();
        metadata.insert(RUN_SEED.to_string(), opts.seed.to_string());
        metadata.insert(RUN_OVERRIDES.to_string(), serde_json::to_string(&opts.overrides).expect("strings serialise"));
        metadata.insert(
            RUN_GRAPH.to_string(),
            opts.graph.as_ref().map_or_else(|| "-".to_string(), |g| g.display().to_string()),
        );
        metadata.insert(RUN_ID.to_string(), run_id.to_string());
        metadata.insert(RUN_MACHINE.to_string(), opts.machine.clone());
        metadata.insert(RUN_VERSION.to_string(), env!("CARGO_PKG_VERSION").to_string());
        metadata.insert(RUN_GIT_COMMIT.to_string(), git_commit(&plan.base_dir));
        let graph = opts.graph.as_ref().and_then(|g| {
            let name = g.file_name()?.to_string_lossy().into_owned();
            Some((name, std::fs::read(g).ok()?))
        });
        Provenance { metadata, plan_json: serde_json::to_vec_pretty(plan).expect("a plan serialises"), graph }
    }
}

/// The commit checked out in `dir` (with `-dirty` if it has uncommitted changes), or `unknown`
/// (no git, or not a checkout): a recording says which code made it when it can.
fn git_commit(dir: &Path) -> String {
    let git = |args: &[&str]| {
        std::process::Command::new("git")
            .arg("-C")
            .arg(dir)
            .args(args)
            .stderr(std::process::Stdio::null())
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    match git(&["rev-parse", "HEAD"]) {
        Some(commit) if !commit.is_empty() => {
            let dirty = git(&["status", "--porcelain", "--untracked-files=no"]).is_some_and(|s| !s.is_empty());
            if dirty { format!("{commit}-dirty") } else { commit }
        }
        _ => "unknown".to_string(),
    }
}

/// A running recorder.
pub struct Recorder {
    stop: Arc<AtomicBool>,
    reader: Option<JoinHandle<Result<()>>>,
    writer: Option<JoinHandle<Result<RecordStats>>>,
    path: Option<PathBuf>,
}

/// What was recorded.
#[derive(Debug, Clone, Default)]
pub struct RecordStats {
    pub messages: u64,
    pub per_topic: BTreeMap<String, u64>,
}

/// Where a run's channels go: an MCAP file (`run --record`), a live view (`run --view`), or both.
#[derive(Default)]
pub struct RecordTo {
    pub file: Option<PathBuf>,
    pub view: Option<crate::live::LiveView>,
    /// Wait (at most this long) for a viewer to subscribe to the live view, once its channels
    /// are advertised (`run --view-wait`).
    pub view_wait: Option<Duration>,
}

impl Recorder {
    /// Subscribes to every output of the plan and starts writing to `to`. Must be called before
    /// the nodes are told to start, so no frame is missed. `machine` is the coordinator's: the
    /// outputs of nodes on other machines are read over Zenoh, and their log times moved onto
    /// this clock by `clocks` (machine -> offset ns, error bound ns).
    pub fn start(
        to: RecordTo,
        plan: &Plan,
        run_id: &str,
        zenoh: Option<&zenoh::Session>,
        machine: &str,
        clocks: &BTreeMap<String, (i64, u64)>,
        made: &Provenance,
    ) -> Result<Recorder> {
        let mut sinks: Vec<Box<dyn Sink + Send>> = Vec::new();
        if let Some(path) = &to.file {
            if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("cannot create the folder of recording {}", path.display()))?;
            }
            let file = File::create(path).with_context(|| format!("cannot create recording {}", path.display()))?;
            sinks.push(Box::new(McapSink::create(file, made)?));
        }
        let mut topics = Vec::new();
        for n in &plan.nodes {
            let operator = match &n.kind {
                NodeKind::Operator { name, .. } => name.clone(),
                NodeKind::External { path, .. } => format!("external:{path}"),
            };
            for o in &n.outputs {
                topics.push(Topic {
                    node: n.id.clone(),
                    output: o.name.clone(),
                    kind: o.kind,
                    operator: operator.clone(),
                    machine: n.machine.clone(),
                    clock: clocks.get(&n.machine).copied().unwrap_or((0, 0)),
                });
            }
        }
        if let Some(mut view) = to.view {
            view.advertise(&topics)?;
            if let Some(limit) = to.view_wait {
                eprintln!("dataflow: waiting for a viewer to subscribe (--view-wait)");
                view.wait_for_viewer(limit)?;
            }
            sinks.push(Box::new(view));
        }
        // iceoryx2 ports are not `Send`: the reader thread opens its own and reports back
        // once every subscriber exists.
        let (tx, rx) = mpsc::channel::<Captured>();
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = mpsc::channel::<Result<()>>();
        let (ztx, zrx) = mpsc::channel::<(usize, Vec<u8>)>();
        let mut zen_subs = Vec::new();
        let mut ice_topics = Vec::new();
        for (t, topic) in topics.iter().enumerate() {
            let node = plan.node(&topic.node).expect("plan node");
            let out = node.output(&topic.output).expect("plan output");
            if out.iceoryx2 && node.machine == machine {
                ice_topics.push((
                    t,
                    transport::ice_service_name(run_id, plan, &topic.node, &topic.output),
                    transport::shape_of(plan, &topic.node, &topic.output),
                ));
            } else {
                let session = zenoh
                    .ok_or_else(|| anyhow!("recording an external or remote node's output needs the zenoh router"))?;
                zen_subs.push(transport::zenoh_subscriber(
                    session,
                    &plan.key(&topic.node, &topic.output),
                    ztx.clone(),
                    t,
                )?);
            }
        }
        drop(ztx);
        let stop_r = stop.clone();
        let reader = std::thread::Builder::new().name("recorder-read".into()).spawn(move || {
            let _zenoh_subscribers = zen_subs;
            let opened = (|| -> Result<_> {
                let ice = transport::ice_node("recorder")?;
                let mut subs = Vec::new();
                for (t, name, shape) in &ice_topics {
                    subs.push((*t, transport::ice_subscriber(&ice, name, *shape)?));
                }
                Ok((ice, subs))
            })();
            let (ice, subs) = match opened {
                Ok(x) => {
                    let _ = ready_tx.send(Ok(()));
                    x
                }
                Err(e) => {
                    let _ = ready_tx.send(Err(anyhow!("{e:#}")));
                    return Err(e);
                }
            };
            read_loop(&subs, &zrx, &tx, &stop_r, &ice)
        })?;
        ready_rx.recv().map_err(|_| anyhow!("recorder thread ended before it was ready"))??;
        let writer_topics = topics.clone();
        let writer = std::thread::Builder::new()
            .name("recorder-write".into())
            .spawn(move || write_loop(&writer_topics, sinks, rx))?;
        Ok(Recorder { stop, reader: Some(reader), writer: Some(writer), path: to.file })
    }

    /// Drains what the transports still hold, writes the summary and closes the file.
    pub fn finish(mut self) -> Result<RecordStats> {
        self.stop.store(true, Ordering::SeqCst);
        let read = self.reader.take().expect("reader").join().map_err(|_| anyhow!("recorder reader panicked"))?;
        let stats = self.writer.take().expect("writer").join().map_err(|_| anyhow!("recorder writer panicked"))?;
        read?;
        match &self.path {
            Some(path) => stats.with_context(|| format!("finalising {}", path.display())),
            None => stats,
        }
    }
}

fn read_loop(
    ice_subs: &[(usize, IceSubscriber)],
    zrx: &mpsc::Receiver<(usize, Vec<u8>)>,
    tx: &mpsc::Sender<Captured>,
    stop: &AtomicBool,
    _ice: &IceNode,
) -> Result<()> {
    let mut idle = 0u32;
    loop {
        // Read the flag before draining: after it is set, one more full pass takes what is left.
        let stopping = stop.load(Ordering::SeqCst);
        let mut got = false;
        for (topic, sub) in ice_subs {
            while let Some(sample) = sub.receive().map_err(|e| anyhow!("recorder receive: {e:?}"))? {
                got = true;
                let _ = tx.send(Captured { topic: *topic, frame: sample.payload().to_vec() });
            }
        }
        while let Ok((topic, frame)) = zrx.try_recv() {
            got = true;
            let _ = tx.send(Captured { topic, frame });
        }
        if stopping && !got {
            return Ok(());
        }
        if got {
            idle = 0;
        } else {
            idle += 1;
            if idle > 200 {
                std::thread::sleep(Duration::from_micros(200));
            } else {
                std::thread::yield_now();
            }
        }
    }
}

/// A channel as the recorder declares it to its sinks: one output's native channel, or a view
/// of it. `index` numbers the channels of a run in the order they first carry a message.
pub(crate) struct ChannelDef<'a> {
    pub index: usize,
    pub topic: &'a str,
    pub message_encoding: &'a str,
    pub schema_name: &'a str,
    pub schema_encoding: &'a str,
    pub schema: &'a [u8],
    pub metadata: &'a BTreeMap<String, String>,
}

/// Where the recorder's channels go: the MCAP file ([`McapSink`]), the live view
/// ([`crate::live::LiveView`]), or both. The channels and their messages are interpreted once.
pub(crate) trait Sink {
    fn add_channel(&mut self, channel: &ChannelDef<'_>) -> Result<()>;
    fn write(&mut self, channel: usize, header: &mcap::records::MessageHeader, data: &[u8]) -> Result<()>;
    /// Called at least every [`TICK`]: time-based work (closing the MCAP chunk).
    fn tick(&mut self) -> Result<()> {
        Ok(())
    }
    fn finish(self: Box<Self>) -> Result<()>;
}

/// How often the write loop ticks its sinks while no frame arrives.
const TICK: Duration = Duration::from_millis(100);

/// The recorder closes its MCAP chunk (and writes it to the file) at least this often while
/// messages come in: a writer killed with SIGKILL loses at most the chunk it was filling, about
/// this long of messages; `dataflow recover` keeps every complete chunk.
pub const CHUNK_PERIOD: Duration = Duration::from_secs(1);

/// The MCAP file: how the run was made (metadata, plan, graph) before any message, then every
/// channel with its schema written once.
struct McapSink {
    w: mcap::Writer<BufWriter<File>>,
    schemas: BTreeMap<String, u16>,
    /// A [`ChannelDef::index`] -> the file's channel id.
    channels: Vec<u16>,
    /// When the chunk now filling got its first message (none: no open chunk).
    chunk_since: Option<std::time::Instant>,
}

impl McapSink {
    fn create(file: File, made: &Provenance) -> Result<McapSink> {
        let options = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(3)
            .chunk_size(Some(4 * 1024 * 1024))
            .profile("dataflow")
            .library(concat!("dataflow ", env!("CARGO_PKG_VERSION")));
        let mut w = options.create(BufWriter::new(file)).context("starting MCAP writer")?;
        // How the recording was made, before any message: readable even if the run is killed.
        w.write_metadata(&mcap::records::Metadata { name: RUN_METADATA.to_string(), metadata: made.metadata.clone() })
            .context("writing the run's metadata")?;
        let now = transport::now_ns();
        let mut attach = |name: String, media_type: &str, data: &[u8]| {
            w.attach(&mcap::Attachment {
                log_time: now,
                create_time: now,
                name,
                media_type: media_type.to_string(),
                data: std::borrow::Cow::Borrowed(data),
            })
            .context("writing an attachment")
        };
        attach(PLAN_ATTACHMENT.to_string(), "application/json", &made.plan_json)?;
        if let Some((name, text)) = &made.graph {
            attach(format!("{GRAPH_ATTACHMENT_PREFIX}{name}"), "application/yaml", text)?;
        }
        // The run's records on disk before any message.
        w.flush().context("writing the run's records")?;
        Ok(McapSink { w, schemas: BTreeMap::new(), channels: Vec::new(), chunk_since: None })
    }
}

impl Sink for McapSink {
    fn add_channel(&mut self, c: &ChannelDef<'_>) -> Result<()> {
        let schema = match self.schemas.get(c.schema_name) {
            Some(id) => *id,
            None => {
                let id = self.w.add_schema(c.schema_name, c.schema_encoding, c.schema)?;
                self.schemas.insert(c.schema_name.to_string(), id);
                id
            }
        };
        debug_assert_eq!(c.index, self.channels.len(), "channels are declared in index order");
        self.channels.push(self.w.add_channel(schema, c.topic, c.message_encoding, c.metadata)?);
        Ok(())
    }

    fn write(&mut self, channel: usize, header: &mcap::records::MessageHeader, data: &[u8]) -> Result<()> {
        let header = mcap::records::MessageHeader { channel_id: self.channels[channel], ..*header };
        self.w.write_to_known_channel(&header, data)?;
        self.chunk_since.get_or_insert_with(std::time::Instant::now);
        Ok(())
    }

    fn tick(&mut self) -> Result<()> {
        if self.chunk_since.is_some_and(|t| t.elapsed() >= CHUNK_PERIOD) {
            self.w.flush().context("closing an MCAP chunk")?;
            self.chunk_since = None;
        }
        Ok(())
    }

    fn finish(mut self: Box<Self>) -> Result<()> {
        self.w.finish().context("writing MCAP summary")?;
        Ok(())
    }
}

/// An output's own channel, by its kind: JSON kinds with their JSON schema, binary kinds as
/// `dataflow.binary` with their layout's description.
pub(crate) struct NativeChannel {
    pub schema_name: &'static str,
    pub schema_encoding: &'static str,
    pub schema: String,
    pub message_encoding: &'static str,
}

impl NativeChannel {
    pub(crate) fn of_kind(kind: u16) -> NativeChannel {
        match kind_by_id(kind) {
            Some(k) if k.encoding == BodyEncoding::Json => NativeChannel {
                schema_name: k.name,
                schema_encoding: "jsonschema",
                // In the subset the viewers' parser reads (`viewer_schema`): a schema it refuses
                // drops the channel from their topic lists.
                schema: (k.json_schema)().map(|s| crate::viewer_schema::for_viewer(&s).to_string()).unwrap_or_default(),
                message_encoding: "json",
            },
            Some(k) => NativeChannel {
                schema_name: k.name,
                schema_encoding: BINARY_ENCODING,
                schema: layout_doc(k.name),
                message_encoding: BINARY_ENCODING,
            },
            None => NativeChannel {
                schema_name: "",
                schema_encoding: BINARY_ENCODING,
                schema: String::new(),
                message_encoding: BINARY_ENCODING,
            },
        }
    }
}

fn write_loop(
    topics: &[Topic],
    mut sinks: Vec<Box<dyn Sink + Send>>,
    rx: mpsc::Receiver<Captured>,
) -> Result<RecordStats> {
    let mut channels: Vec<Option<usize>> = vec![None; topics.len()];
    let mut views: Vec<BTreeMap<&'static str, usize>> = vec![BTreeMap::new(); topics.len()];
    let mut next_channel = 0usize;
    let mut seqs: Vec<u32> = vec![0; topics.len()];
    let mut stats = RecordStats::default();
    let mut first_error: Option<anyhow::Error> = None;

    let mut declare = |sinks: &mut Vec<Box<dyn Sink + Send>>, def: ChannelDef<'_>| -> Result<usize> {
        let index = next_channel;
        next_channel += 1;
        let def = ChannelDef { index, ..def };
        for sink in sinks.iter_mut() {
            sink.add_channel(&def)?;
        }
        Ok(index)
    };

    loop {
        let Captured { topic: t, frame } = match rx.recv_timeout(TICK) {
            Ok(c) => c,
            Err(mpsc::RecvTimeoutError::Timeout) => {
                for sink in sinks.iter_mut() {
                    sink.tick()?;
                }
                continue;
            }
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        };
        for sink in sinks.iter_mut() {
            sink.tick()?;
        }
        let topic = &topics[t];
        let (header, body) = match FrameHeader::parse(&frame) {
            Ok(x) => x,
            Err(e) => {
                first_error.get_or_insert_with(|| anyhow!("/{}/{}: unreadable frame: {e}", topic.node, topic.output));
                continue;
            }
        };
        if header.is_end_of_stream() {
            continue;
        }
        let name = dataflow_recording::topic(&topic.node, &topic.output);
        let channel = match channels[t] {
            Some(c) => c,
            None => {
                let meta = topic.channel_metadata(header.kind);
                let native = NativeChannel::of_kind(header.kind);
                let def = ChannelDef {
                    index: 0,
                    topic: &name,
                    message_encoding: native.message_encoding,
                    schema_name: native.schema_name,
                    schema_encoding: native.schema_encoding,
                    schema: native.schema.as_bytes(),
                    metadata: &meta,
                };
                let c = declare(&mut sinks, def)?;
                channels[t] = Some(c);
                c
            }
        };
        let sequence = seqs[t];
        seqs[t] += 1;
        // On the coordinator's clock (the offset is 0 on its own machine).
        let log_time = header.publish_time_ns.saturating_add_signed(-topic.clock.0);
        let mh =
            mcap::records::MessageHeader { channel_id: 0, sequence, log_time, publish_time: header.publish_time_ns };
        for sink in sinks.iter_mut() {
            sink.write(channel, &mh, body)?;
        }
        stats.messages += 1;
        *stats.per_topic.entry(name.clone()).or_default() += 1;

        // Foxglove views.
        match foxglove_views(header.kind, body, header.publish_time_ns) {
            Ok(list) => {
                for ViewMessage { suffix, schema_name, schema, json } in list {
                    let view = match views[t].get(suffix) {
                        Some(v) => *v,
                        None => {
                            let mut meta = BTreeMap::new();
                            meta.insert(META_VIEW_OF.to_string(), name.clone());
                            let view_topic = format!("{name}/{suffix}");
                            let def = ChannelDef {
                                index: 0,
                                topic: &view_topic,
                                message_encoding: "json",
                                schema_name,
                                schema_encoding: "jsonschema",
                                schema: schema.as_bytes(),
                                metadata: &meta,
                            };
                            let v = declare(&mut sinks, def)?;
                            views[t].insert(suffix, v);
                            v
                        }
                    };
                    for sink in sinks.iter_mut() {
                        sink.write(view, &mh, json.as_bytes())?;
                    }
                }
            }
            Err(e) => {
                first_error.get_or_insert_with(|| anyhow!("{name}: {e}"));
            }
        }
    }
    for sink in sinks {
        sink.finish()?;
    }
    if let Some(e) = first_error {
        // Everything readable was recorded; report what was not.
        eprintln!("recorder: some frames could not be interpreted: {e:#}");
    }
    Ok(stats)
}

/// A one-line description of a binary kind's layout, stored as its MCAP schema.
fn layout_doc(kind: &str) -> String {
    format!("dataflow binary body of kind {kind}; layout: docs/wire-format.md (frame header stripped)")
}

fn stamp(ns: u64) -> serde_json::Value {
    serde_json::json!({ "sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000 })
}

const RAW_IMAGE_SCHEMA: &str = r#"{"title":"foxglove.RawImage","type":"object","properties":{"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},"frame_id":{"type":"string"},"width":{"type":"integer"},"height":{"type":"integer"},"encoding":{"type":"string"},"step":{"type":"integer"},"data":{"type":"string","contentEncoding":"base64"}}}"#;
const COMPRESSED_IMAGE_SCHEMA: &str = r#"{"title":"foxglove.CompressedImage","type":"object","properties":{"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},"frame_id":{"type":"string"},"data":{"type":"string","contentEncoding":"base64"},"format":{"type":"string"}}}"#;
const GRID_SCHEMA: &str = r#"{"title":"foxglove.Grid","type":"object","properties":{"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},"frame_id":{"type":"string"},"pose":{"type":"object","properties":{"position":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}},"orientation":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}}}},"column_count":{"type":"integer"},"cell_size":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"}}},"row_stride":{"type":"integer"},"cell_stride":{"type":"integer"},"fields":{"type":"array","items":{"type":"object","properties":{"name":{"type":"string"},"offset":{"type":"integer"},"type":{"type":"integer"}}}},"data":{"type":"string","contentEncoding":"base64"}}}"#;
const POINT_CLOUD_SCHEMA: &str = r#"{"title":"foxglove.PointCloud","type":"object","properties":{"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},"frame_id":{"type":"string"},"pose":{"type":"object","properties":{"position":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}},"orientation":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}}}},"point_stride":{"type":"integer"},"fields":{"type":"array","items":{"type":"object","properties":{"name":{"type":"string"},"offset":{"type":"integer"},"type":{"type":"integer"}}}},"data":{"type":"string","contentEncoding":"base64"}}}"#;
/// At most this many points in a point cloud's view (every k-th point beyond it).
const POINT_CLOUD_VIEW_MAX: usize = 20_000;
const CAMERA_CALIBRATION_SCHEMA: &str = r#"{"title":"foxglove.CameraCalibration","type":"object","properties":{"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},"frame_id":{"type":"string"},"width":{"type":"integer"},"height":{"type":"integer"},"distortion_model":{"type":"string"},"D":{"type":"array","items":{"type":"number"}},"K":{"type":"array","items":{"type":"number"}},"R":{"type":"array","items":{"type":"number"}},"P":{"type":"array","items":{"type":"number"}}}}"#;
const FRAME_TRANSFORMS_SCHEMA: &str = r#"{"title":"foxglove.FrameTransforms","type":"object","properties":{"transforms":{"type":"array","items":{"type":"object","properties":{"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},"parent_frame_id":{"type":"string"},"child_frame_id":{"type":"string"},"translation":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}},"rotation":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}}}}}}}"#;
/// foxglove.SceneUpdate, the fields the views use (entities with spheres, cylinders, arrows and
/// texts).
static SCENE_UPDATE_SCHEMA: std::sync::LazyLock<String> = std::sync::LazyLock::new(|| {
    let number = serde_json::json!({"type": "number"});
    let xyz = serde_json::json!({"type": "object", "properties": {"x": number, "y": number, "z": number}});
    let pose = serde_json::json!({"type": "object", "properties": {
        "position": xyz,
        "orientation": {"type": "object", "properties": {"x": number, "y": number, "z": number, "w": number}},
    }});
    let color =
        serde_json::json!({"type": "object", "properties": {"r": number, "g": number, "b": number, "a": number}});
    let time =
        serde_json::json!({"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}});
    let list = |props: serde_json::Value| serde_json::json!({"type": "array", "items": {"type": "object", "properties": props}});
    serde_json::json!({"title": "foxglove.SceneUpdate", "type": "object", "properties": {"entities": list(serde_json::json!({
        "timestamp": time, "frame_id": {"type": "string"}, "id": {"type": "string"}, "lifetime": time,
        "frame_locked": {"type": "boolean"},
        "spheres": list(serde_json::json!({"pose": pose, "size": xyz, "color": color})),
        "cylinders": list(serde_json::json!({"pose": pose, "size": xyz, "bottom_scale": number, "top_scale": number, "color": color})),
        "arrows": list(serde_json::json!({"pose": pose, "shaft_length": number, "shaft_diameter": number, "head_length": number, "head_diameter": number, "color": color})),
        "texts": list(serde_json::json!({"pose": pose, "billboard": {"type": "boolean"}, "font_size": number, "scale_invisible": {"type": "boolean"}, "color": color, "text": {"type": "string"}})),
        "triangles": list(serde_json::json!({"pose": pose, "points": {"type": "array", "items": xyz}, "color": color, "colors": {"type": "array", "items": color}, "indices": {"type": "array", "items": {"type": "integer"}}})),
    }))}})
    .to_string()
});

/// The robot as the IK validator posed it: each collision body a triangle list (the arm in
/// orange, the rest grey), in the world frame; its configuration's name above the base. One
/// entity, `robot`, replaced at each validated trajectory.
fn robot_scene(r: &RobotShapes, t: u64) -> serde_json::Value {
    let triangles: Vec<serde_json::Value> = r
        .bodies
        .iter()
        .map(|b| {
            let [x, y, z] = b.world_from_body.translation;
            let [qx, qy, qz, qw] = b.world_from_body.rotation_xyzw;
            let colour = if b.is_arm { rgba(1.0, 0.55, 0.1, 0.9) } else { rgba(0.6, 0.6, 0.65, 0.6) };
            serde_json::json!({
                "pose": {"position": {"x": x, "y": y, "z": z}, "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}},
                "points": b.vertices.iter().map(|[x, y, z]| serde_json::json!({"x": x, "y": y, "z": z})).collect::<Vec<_>>(),
                "color": colour, "colors": [],
                "indices": b.triangles.iter().flatten().collect::<Vec<_>>(),
            })
        })
        .collect();
    let label = format!("validated {} (request {})", r.waypoint, r.request);
    serde_json::json!({"entities": [{
        "timestamp": stamp(t), "frame_id": WORLD_FRAME, "id": "robot", "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": false, "triangles": triangles,
        "texts": [{"pose": scene_pose(r.base_pose.x, r.base_pose.y, 1.8, 0.0), "billboard": true, "font_size": 14.0,
            "scale_invisible": true, "color": rgba(1.0, 1.0, 1.0, 1.0), "text": label}],
    }]})
}

/// A pose in the world at (x, y, z) with heading `yaw` (about z).
fn scene_pose(x: f64, y: f64, z: f64, yaw: f64) -> serde_json::Value {
    serde_json::json!({"position": {"x": x, "y": y, "z": z},
        "orientation": {"x": 0.0, "y": 0.0, "z": (yaw / 2.0).sin(), "w": (yaw / 2.0).cos()}})
}

fn rgba(r: f64, g: f64, b: f64, a: f64) -> serde_json::Value {
    serde_json::json!({"r": r, "g": g, "b": b, "a": a})
}

/// A round's candidates as the VLM saw them: a sphere per candidate coloured by its weight
/// (blue: low, red: the round's highest), its number above it, g (black) and the semantic
/// centre (white). One entity, `candidates`, replaced every round.
fn candidates_scene(set: &CandidateSet, t: u64) -> serde_json::Value {
    let top = set.candidates.iter().map(|c| c.weight).fold(0.0f64, f64::max);
    let mut spheres = Vec::new();
    let mut texts = Vec::new();
    for c in &set.candidates {
        let w = if top > 0.0 { c.weight / top } else { 0.0 };
        spheres.push(serde_json::json!({"pose": scene_pose(c.x, c.y, 0.05, 0.0), "size": {"x": 0.08, "y": 0.08, "z": 0.08}, "color": rgba(w, 0.2, 1.0 - w, 0.9)}));
        texts.push(serde_json::json!({"pose": scene_pose(c.x, c.y, 0.2, 0.0), "billboard": true, "font_size": 14.0, "scale_invisible": true, "color": rgba(1.0, 1.0, 1.0, 1.0), "text": c.index.to_string()}));
    }
    let [gx, gy] = set.affordance_point;
    spheres.push(serde_json::json!({"pose": scene_pose(gx, gy, 0.05, 0.0), "size": {"x": 0.1, "y": 0.1, "z": 0.1}, "color": rgba(0.0, 0.0, 0.0, 1.0)}));
    texts.push(serde_json::json!({"pose": scene_pose(gx, gy, 0.25, 0.0), "billboard": true, "font_size": 14.0, "scale_invisible": true, "color": rgba(1.0, 1.0, 1.0, 1.0), "text": format!("g (round {} of {})", set.round, set.rounds)}));
    if let Some([mx, my]) = set.semantic_centre {
        spheres.push(serde_json::json!({"pose": scene_pose(mx, my, 0.05, 0.0), "size": {"x": 0.06, "y": 0.06, "z": 0.06}, "color": rgba(1.0, 1.0, 1.0, 1.0)}));
    }
    serde_json::json!({"entities": [{"timestamp": stamp(t), "frame_id": WORLD_FRAME, "id": "candidates",
        "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": false, "spheres": spheres, "texts": texts}]})
}

/// The 12 direction arrows as drawn on the floor (their colours and numbers), "A" (the chosen
/// one) thicker, and the fan F_t around it as two headless arrows at +/- its half-angle. One
/// entity, `arrows`, replaced with each new set.
fn arrows_scene(set: &ArrowSet, t: u64) -> serde_json::Value {
    let mut arrows = Vec::new();
    let mut texts = Vec::new();
    for a in &set.arrows {
        let [r, g, b] = a.colour_rgb.map(|c| f64::from(c) / 255.0);
        let chosen = set.selected == Some(a.index);
        let head = (0.25 * a.length_m).min(0.12);
        arrows.push(serde_json::json!({"pose": scene_pose(a.start[0], a.start[1], 0.02, a.yaw_in_world),
            "shaft_length": (a.length_m - head).max(0.0), "shaft_diameter": if chosen { 0.05 } else { 0.025 },
            "head_length": head, "head_diameter": if chosen { 0.1 } else { 0.06 }, "color": rgba(r, g, b, 1.0)}));
        let label = if chosen { format!("{} (A)", a.index) } else { a.index.to_string() };
        texts.push(
            serde_json::json!({"pose": scene_pose(a.end[0], a.end[1], 0.1, 0.0), "billboard": true, "font_size": 14.0,
            "scale_invisible": true, "color": rgba(r, g, b, 1.0), "text": label}),
        );
    }
    if let Some(chosen) = set.selected.and_then(|i| set.arrows.iter().find(|a| a.index == i)) {
        let [cx, cy] = set.centroid;
        for side in [-1.0, 1.0] {
            arrows.push(
                serde_json::json!({"pose": scene_pose(cx, cy, 0.01, chosen.yaw_in_world + side * set.fan_half_angle),
                "shaft_length": chosen.length_m, "shaft_diameter": 0.01, "head_length": 0.0, "head_diameter": 0.0,
                "color": rgba(1.0, 1.0, 0.0, 0.8)}),
            );
        }
    }
    serde_json::json!({"entities": [{"timestamp": stamp(t), "frame_id": WORLD_FRAME, "id": "arrows",
        "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": false, "arrows": arrows, "texts": texts}]})
}

/// A placement: the base as a disc at the chosen pose with an arrow for its heading (green), or
/// nothing but a label where g was (a failure, red).
fn placement_scene(p: &BasePlacement, t: u64) -> serde_json::Value {
    let (cylinders, arrows, texts) = match &p.outcome {
        PlacementOutcome::Placed(placed) => {
            let b = placed.pose;
            (
                vec![
                    serde_json::json!({"pose": scene_pose(b.x, b.y, 0.05, b.yaw), "size": {"x": 2.0 * TIAGO_BASE_RADIUS_M, "y": 2.0 * TIAGO_BASE_RADIUS_M, "z": 0.1}, "bottom_scale": 1.0, "top_scale": 1.0, "color": rgba(0.1, 0.8, 0.2, 0.6)}),
                ],
                vec![
                    serde_json::json!({"pose": scene_pose(b.x, b.y, 0.12, b.yaw), "shaft_length": 0.3, "shaft_diameter": 0.03, "head_length": 0.1, "head_diameter": 0.08, "color": rgba(0.1, 0.8, 0.2, 1.0)}),
                ],
                vec![
                    serde_json::json!({"pose": scene_pose(b.x, b.y, 0.4, 0.0), "billboard": true, "font_size": 14.0, "scale_invisible": true, "color": rgba(1.0, 1.0, 1.0, 1.0), "text": format!("base (optimisation {})", p.optimisation)}),
                ],
            )
        }
        PlacementOutcome::Failed(f) => {
            let [x, y] = p.affordance_point.unwrap_or([0.0, 0.0]);
            (
                vec![],
                vec![],
                vec![
                    serde_json::json!({"pose": scene_pose(x, y, 0.4, 0.0), "billboard": true, "font_size": 14.0, "scale_invisible": true, "color": rgba(1.0, 0.2, 0.2, 1.0), "text": format!("placement failed: {:?}", f.kind)}),
                ],
            )
        }
    };
    serde_json::json!({"entities": [{"timestamp": stamp(t), "frame_id": WORLD_FRAME, "id": "placement",
        "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": false, "cylinders": cylinders, "arrows": arrows, "texts": texts}]})
}

const POSE_IN_FRAME_SCHEMA: &str = r#"{"title":"foxglove.PoseInFrame","type":"object","properties":{"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},"frame_id":{"type":"string"},"pose":{"type":"object","properties":{"position":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}},"orientation":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}}}}}}"#;

/// The depth view: millimetres as 16UC1 (little-endian), ROS's depth convention, which the
/// viewers' depth colour maps expect; metres as 32FC1 showed almost all white at the default
/// range. 0 is "no reading" (NaN, infinite, not positive); beyond 65.535 m saturates. The
/// native channel keeps the values as sent. A millimetre frame (a ROS 2 camera's) is shown as
/// it came.
fn depth_view_mm<'a>(depth: &DepthView<'a>) -> Cow<'a, [u8]> {
    if depth.encoding == DepthEncoding::U16Millimetres {
        return Cow::Borrowed(depth.bytes);
    }
    Cow::Owned(
        depth
            .iter()
            .flat_map(|d| {
                let mm = if d.is_finite() && d > 0.0 { (d * 1000.0).round().min(65535.0) as u16 } else { 0 };
                mm.to_le_bytes()
            })
            .collect(),
    )
}

/// One view message of a frame: its channel is `/<node>/<output>/<suffix>`.
struct ViewMessage {
    suffix: &'static str,
    schema_name: &'static str,
    schema: &'static str,
    json: String,
}

/// The frames of the 3-D scene: the world (the map's frame), the robot's base, the head camera
/// (the optical frame: x right, y down, z forward, as the viewers' camera frames are).
const WORLD_FRAME: &str = "world";
const BASE_FRAME: &str = "base";
const CAMERA_FRAME: &str = "head_camera";

/// The view channels a kind's frames get, as (suffix, schema name, schema): what
/// [`foxglove_views`] makes of them, known before any frame (the live view advertises them
/// when the run starts, so a viewer that subscribes then misses no first message).
pub(crate) fn view_channels(kind: u16) -> Vec<(&'static str, &'static str, &'static str)> {
    let id = |k: &dataflow_api::message::KindInfo| k.id;
    let scene = ("foxglove", "foxglove.SceneUpdate", SCENE_UPDATE_SCHEMA.as_str());
    match kind {
        k if k == id(&<CameraInfo as dataflow_api::Message>::KIND) => vec![
            ("foxglove", "foxglove.CameraCalibration", CAMERA_CALIBRATION_SCHEMA),
            ("foxglove_tf", "foxglove.FrameTransforms", FRAME_TRANSFORMS_SCHEMA),
        ],
        k if k == id(&<CandidateSet as dataflow_api::Message>::KIND)
            || k == id(&<ArrowSet as dataflow_api::Message>::KIND)
            || k == id(&<BasePlacement as dataflow_api::Message>::KIND)
            || k == id(&<RobotShapes as dataflow_api::Message>::KIND) =>
        {
            vec![scene]
        }
        k if k == IMAGE.id || k == DEPTH.id || k == MASK.id => {
            vec![("foxglove", "foxglove.RawImage", RAW_IMAGE_SCHEMA)]
        }
        k if k == ENCODED_IMAGE.id => vec![("foxglove", "foxglove.CompressedImage", COMPRESSED_IMAGE_SCHEMA)],
        k if k == OCCUPANCY_GRID.id => vec![("foxglove", "foxglove.Grid", GRID_SCHEMA)],
        k if k == POINTS.id => vec![("foxglove", "foxglove.PointCloud", POINT_CLOUD_SCHEMA)],
        k if k == id(&<Pose2 as dataflow_api::Message>::KIND) => {
            vec![("foxglove", "foxglove.PoseInFrame", POSE_IN_FRAME_SCHEMA)]
        }
        _ => Vec::new(),
    }
}

/// The Foxglove views of a frame: the one of its kind (if it has one), and for camera info its
/// calibration and the world -> base -> head camera transforms.
fn foxglove_views(kind: u16, body: &[u8], t: u64) -> Result<Vec<ViewMessage>> {
    if kind == <CameraInfo as dataflow_api::Message>::KIND.id {
        let c = CameraInfo::decode_body(body)?;
        let (fx, fy, cx, cy) = (c.fx, c.fy, c.cx, c.cy);
        let calibration = serde_json::json!({
            "timestamp": stamp(t), "frame_id": CAMERA_FRAME, "width": c.width, "height": c.height,
            "distortion_model": "", "D": [],
            "K": [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
            "R": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            "P": [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        });
        let transform = |parent: &str, child: &str, p: &Pose3| {
            let [x, y, z] = p.translation;
            let [qx, qy, qz, qw] = p.rotation_xyzw;
            serde_json::json!({
                "timestamp": stamp(t), "parent_frame_id": parent, "child_frame_id": child,
                "translation": {"x": x, "y": y, "z": z}, "rotation": {"x": qx, "y": qy, "z": qz, "w": qw},
            })
        };
        let transforms = serde_json::json!({"transforms": [
            transform(WORLD_FRAME, BASE_FRAME, &c.world_from_base),
            transform(BASE_FRAME, CAMERA_FRAME, &c.base_from_camera),
        ]});
        return Ok(vec![
            ViewMessage {
                suffix: "foxglove",
                schema_name: "foxglove.CameraCalibration",
                schema: CAMERA_CALIBRATION_SCHEMA,
                json: calibration.to_string(),
            },
            ViewMessage {
                suffix: "foxglove_tf",
                schema_name: "foxglove.FrameTransforms",
                schema: FRAME_TRANSFORMS_SCHEMA,
                json: transforms.to_string(),
            },
        ]);
    }
    // The 3-D scene's own messages: a SceneUpdate each.
    let scene = match kind {
        k if k == <CandidateSet as dataflow_api::Message>::KIND.id => {
            Some(candidates_scene(&CandidateSet::decode_body(body)?, t))
        }
        k if k == <ArrowSet as dataflow_api::Message>::KIND.id => Some(arrows_scene(&ArrowSet::decode_body(body)?, t)),
        k if k == <BasePlacement as dataflow_api::Message>::KIND.id => {
            Some(placement_scene(&BasePlacement::decode_body(body)?, t))
        }
        k if k == <RobotShapes as dataflow_api::Message>::KIND.id => {
            Some(robot_scene(&RobotShapes::decode_body(body)?, t))
        }
        _ => None,
    };
    if let Some(scene) = scene {
        return Ok(vec![ViewMessage {
            suffix: "foxglove",
            schema_name: "foxglove.SceneUpdate",
            schema: SCENE_UPDATE_SCHEMA.as_str(),
            json: scene.to_string(),
        }]);
    }
    Ok(foxglove_view(kind, body, t)?
        .map(|(schema_name, schema, json)| ViewMessage { suffix: "foxglove", schema_name, schema, json })
        .into_iter()
        .collect())
}

/// The Foxglove view of a frame, if its kind has one: (schema name, schema, JSON message).
fn foxglove_view(kind: u16, body: &[u8], t: u64) -> Result<Option<(&'static str, &'static str, String)>> {
    let b64 = |d: &[u8]| base64::engine::general_purpose::STANDARD.encode(d);
    // Every image of this world is the head camera's (the relays, the renderer's drawings on it).
    let frame_id = CAMERA_FRAME.to_string();
    let raw = |w: u32, h: u32, enc: &str, step: u32, data: &[u8]| {
        serde_json::json!({"timestamp": stamp(t), "frame_id": frame_id, "width": w, "height": h, "encoding": enc, "step": step, "data": b64(data)}).to_string()
    };
    Ok(Some(match kind {
        k if k == IMAGE.id => {
            let v = ImageView::view_body(body)?;
            let bpp = v.encoding.bytes_per_pixel() as u32;
            ("foxglove.RawImage", RAW_IMAGE_SCHEMA, raw(v.width, v.height, v.encoding.name(), v.width * bpp, v.data))
        }
        k if k == DEPTH.id => {
            let v = DepthView::view_body(body)?;
            let millimetres = depth_view_mm(&v);
            ("foxglove.RawImage", RAW_IMAGE_SCHEMA, raw(v.width, v.height, "16UC1", v.width * 2, &millimetres))
        }
        k if k == MASK.id => {
            let v = MaskView::view_body(body)?;
            let visible: Vec<u8> = v.data.iter().map(|&m| if m != 0 { 255 } else { 0 }).collect();
            ("foxglove.RawImage", RAW_IMAGE_SCHEMA, raw(v.width, v.height, "mono8", v.width, &visible))
        }
        k if k == ENCODED_IMAGE.id => {
            let v = EncodedImage::decode_body(body)?;
            let json = serde_json::json!({"timestamp": stamp(t), "frame_id": frame_id, "format": v.format.name(), "data": b64(&v.data)}).to_string();
            ("foxglove.CompressedImage", COMPRESSED_IMAGE_SCHEMA, json)
        }
        k if k == OCCUPANCY_GRID.id => {
            let g = OccupancyGrid::decode_body(body)?;
            let json = serde_json::json!({
                "timestamp": stamp(t), "frame_id": "world",
                "pose": {"position": {"x": g.origin_x, "y": g.origin_y, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
                "column_count": g.width, "cell_size": {"x": g.resolution, "y": g.resolution},
                "row_stride": g.width, "cell_stride": 1,
                "fields": [{"name": "occupancy", "offset": 0, "type": 1}],
                "data": b64(&g.cells),
            }).to_string();
            ("foxglove.Grid", GRID_SCHEMA, json)
        }
        k if k == POINTS.id => {
            let p = Points::decode_body(body)?;
            let frame = match p.frame {
                PointFrame::World => "world".to_string(),
                PointFrame::Base => "base".to_string(),
                PointFrame::Camera => frame_id.clone(),
            };
            let every = p.points.len().div_ceil(POINT_CLOUD_VIEW_MAX).max(1);
            let data: Vec<u8> =
                p.points.iter().step_by(every).flat_map(|xyz| xyz.iter().flat_map(|c| c.to_le_bytes())).collect();
            let json = serde_json::json!({
                "timestamp": stamp(t), "frame_id": frame,
                "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
                "point_stride": 12,
                // foxglove.NumericType FLOAT32 = 7.
                "fields": [{"name": "x", "offset": 0, "type": 7}, {"name": "y", "offset": 4, "type": 7}, {"name": "z", "offset": 8, "type": 7}],
                "data": b64(&data),
            }).to_string();
            ("foxglove.PointCloud", POINT_CLOUD_SCHEMA, json)
        }
        k if k == <Pose2 as dataflow_api::Message>::KIND.id => {
            let p = Pose2::decode_body(body)?;
            let json = serde_json::json!({
                "timestamp": stamp(t), "frame_id": "world",
                "pose": {"position": {"x": p.x, "y": p.y, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": (p.yaw / 2.0).sin(), "w": (p.yaw / 2.0).cos()}},
            }).to_string();
            ("foxglove.PoseInFrame", POSE_IN_FRAME_SCHEMA, json)
        }
        _ => return Ok(None),
    }))
}

pub use dataflow_recording::{RecordedMessage, read_messages};

/// A summary of a recording for `dataflow record-info`.
pub fn info(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let summary = mcap::Summary::read(&bytes)
        .with_context(|| format!("{}: unreadable MCAP summary", path.display()))?
        .ok_or_else(|| anyhow!("{}: no summary section (the recording was not finalised)", path.display()))?;
    let mut out = String::new();
    let stats = summary.stats.as_ref();
    use std::fmt::Write;
    if let Some(s) = stats {
        let secs = (s.message_end_time.saturating_sub(s.message_start_time)) as f64 / 1e9;
        writeln!(
            out,
            "messages: {}  channels: {}  schemas: {}  chunks: {}  duration: {:.3} s",
            s.message_count, s.channel_count, s.schema_count, s.chunk_count, secs
        )?;
    }
    let mut chans: Vec<_> = summary.channels.values().collect();
    chans.sort_by(|a, b| a.topic.cmp(&b.topic));
    let viewed: std::collections::BTreeSet<&str> =
        chans.iter().filter_map(|c| c.metadata.get(META_VIEW_OF).map(String::as_str)).collect();
    for c in &chans {
        let count = stats.and_then(|s| s.channel_message_counts.get(&c.id)).copied().unwrap_or(0);
        let schema = c.schema.as_ref().map(|s| s.name.as_str()).unwrap_or("-");
        // A binary channel no viewer decodes, without a view beside it: say so.
        let raw_only = c.message_encoding == BINARY_ENCODING && !viewed.contains(c.topic.as_str());
        let note = if raw_only { "  (raw only: no view channel)" } else { "" };
        writeln!(out, "{:<48} {:>7}  {:<26} {}{note}", c.topic, count, schema, c.message_encoding)?;
    }
    let made = dataflow_recording::run_info_in(&bytes, path)?;
    if made.metadata.is_empty() {
        writeln!(out, "run: not stored (recorded before recordings stored how they were made)")?;
    } else {
        writeln!(out, "run:")?;
        for (k, v) in &made.metadata {
            writeln!(out, "  {k}: {v}")?;
        }
    }
    for (name, media_type, data) in &made.attachments {
        writeln!(out, "attachment: {name} ({media_type}, {} bytes)", data.len())?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every view channel's schema is one the viewers' parser reads.
    #[test]
    fn view_schemas_are_in_the_viewer_subset() {
        for schema in [RAW_IMAGE_SCHEMA, COMPRESSED_IMAGE_SCHEMA, GRID_SCHEMA, POINT_CLOUD_SCHEMA, POSE_IN_FRAME_SCHEMA]
        {
            let v: serde_json::Value = serde_json::from_str(schema).unwrap();
            crate::viewer_schema::viewer_accepts(&v).unwrap_or_else(|e| panic!("{}: {e}", v["title"]));
        }
    }

    /// The view channels known before any frame (the live view's advertisements) are those the
    /// frames of a whole reference episode get, kind by kind, with the same schemas.
    #[test]
    fn view_channels_are_those_the_frames_get() {
        let rec = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../recordings/open_cabinet_t0_320x180.mcap");
        let mut kinds_with_views = std::collections::BTreeSet::new();
        for m in dataflow_recording::read_messages(&rec).unwrap() {
            let Some(kind) = m.kind_id else { continue };
            let made: Vec<_> = foxglove_views(kind, &m.body, m.log_time)
                .unwrap()
                .into_iter()
                .map(|v| (v.suffix, v.schema_name, v.schema))
                .collect();
            assert_eq!(made, view_channels(kind), "{}", m.topic);
            if !made.is_empty() {
                kinds_with_views.insert(kind);
            }
        }
        // Images, depth, masks, PNGs, grids, points, poses, camera info, candidates, arrows, placements.
        assert!(kinds_with_views.len() >= 11, "{kinds_with_views:?}");
    }

    /// A point cloud's view: world points as x, y, z float32, at most the view's maximum.
    #[test]
    fn points_get_a_point_cloud_view() {
        use dataflow_api::message::Encode;
        let points = Points { frame: PointFrame::World, invalid_count: 0, points: vec![[1.0, 2.0, 3.0]; 50_001] };
        let body = points.encode_body().unwrap().to_vec();
        let (name, _, json) = foxglove_view(POINTS.id, &body, 5).unwrap().unwrap();
        assert_eq!(name, "foxglove.PointCloud");
        let v: serde_json::Value = serde_json::from_str(&json).unwrap();
        assert_eq!(v["frame_id"], "world");
        let data = base64::engine::general_purpose::STANDARD.decode(v["data"].as_str().unwrap()).unwrap();
        assert_eq!(data.len() / 12, 50_001usize.div_ceil(3), "every third point of 50,001");
        assert_eq!(&data[..4], &1.0f32.to_le_bytes());
    }

    /// Camera info gives the calibration and the world -> base -> head camera transforms.
    #[test]
    fn camera_info_gives_the_calibration_and_the_transforms() {
        use dataflow_api::message::Encode;
        let pose = |x: f64| Pose3 { translation: [x, 0.0, 1.0], rotation_xyzw: [0.0, 0.0, 0.0, 1.0] };
        let info = CameraInfo {
            width: 320,
            height: 180,
            fx: 200.0,
            fy: 201.0,
            cx: 160.0,
            cy: 90.0,
            depth_min: 0.1,
            depth_max: 10.0,
            base_from_camera: pose(0.2),
            world_from_base: pose(3.0),
        };
        let body = info.encode_body().unwrap().to_vec();
        let views = foxglove_views(<CameraInfo as dataflow_api::Message>::KIND.id, &body, 5).unwrap();
        let names: Vec<_> = views.iter().map(|v| (v.suffix, v.schema_name)).collect();
        assert_eq!(names, [("foxglove", "foxglove.CameraCalibration"), ("foxglove_tf", "foxglove.FrameTransforms")]);
        let k: serde_json::Value = serde_json::from_str(&views[0].json).unwrap();
        assert_eq!(k["K"], serde_json::json!([200.0, 0.0, 160.0, 0.0, 201.0, 90.0, 0.0, 0.0, 1.0]));
        assert_eq!(k["frame_id"], CAMERA_FRAME);
        let tf: serde_json::Value = serde_json::from_str(&views[1].json).unwrap();
        let chain: Vec<_> = tf["transforms"]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| (t["parent_frame_id"].clone(), t["child_frame_id"].clone(), t["translation"]["x"].clone()))
            .collect();
        assert_eq!(
            chain,
            [
                (WORLD_FRAME.into(), BASE_FRAME.into(), serde_json::json!(3.0)),
                (BASE_FRAME.into(), CAMERA_FRAME.into(), serde_json::json!(0.2))
            ]
        );
    }

    /// A recorded run's candidate sets and placement become SceneUpdates in the world frame:
    /// one sphere and one number per candidate plus g, and the base disc at the chosen pose.
    #[test]
    fn candidates_and_placements_become_scene_updates() {
        let rec = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../recordings/open_cabinet_t0_320x180.mcap");
        let messages = dataflow_recording::read_messages(&rec).unwrap();
        let sets: Vec<_> = messages.iter().filter(|m| m.topic == "/sampler/candidates").collect();
        assert_eq!(sets.len(), 4, "four rounds");
        let views = foxglove_views(<CandidateSet as dataflow_api::Message>::KIND.id, &sets[0].body, 1).unwrap();
        assert_eq!(views[0].schema_name, "foxglove.SceneUpdate");
        let v: serde_json::Value = serde_json::from_str(&views[0].json).unwrap();
        let entity = &v["entities"][0];
        assert_eq!(entity["frame_id"], WORLD_FRAME);
        let set: CandidateSet = serde_json::from_slice(&sets[0].body).unwrap();
        assert_eq!(entity["texts"].as_array().unwrap().len(), set.candidates.len() + 1);
        assert!(entity["spheres"].as_array().unwrap().len() > set.candidates.len());
        let placement = messages.iter().find(|m| m.topic == "/sampler/placement").unwrap();
        let views = foxglove_views(<BasePlacement as dataflow_api::Message>::KIND.id, &placement.body, 1).unwrap();
        let v: serde_json::Value = serde_json::from_str(&views[0].json).unwrap();
        let p: BasePlacement = serde_json::from_slice(&placement.body).unwrap();
        let PlacementOutcome::Placed(placed) = p.outcome else { panic!("the reference episode places its base") };
        let disc = &v["entities"][0]["cylinders"][0];
        assert!((disc["pose"]["position"]["x"].as_f64().unwrap() - placed.pose.x).abs() < 1e-12);
        assert_eq!(disc["size"]["x"], 2.0 * TIAGO_BASE_RADIUS_M);
    }

    /// The recorded arrow set: 12 arrows with their numbers, and the fan's two edges when a
    /// direction was chosen.
    #[test]
    fn the_arrows_become_a_scene_update() {
        let rec = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../recordings/open_cabinet_t0_320x180.mcap");
        let messages = dataflow_recording::read_messages(&rec).unwrap();
        let recorded = messages.iter().rfind(|m| m.topic == "/renderer/arrows").expect("an arrow set");
        let set: ArrowSet = serde_json::from_slice(&recorded.body).unwrap();
        let views = foxglove_views(<ArrowSet as dataflow_api::Message>::KIND.id, &recorded.body, 1).unwrap();
        let v: serde_json::Value = serde_json::from_str(&views[0].json).unwrap();
        let entity = &v["entities"][0];
        assert_eq!(set.arrows.len(), 12);
        let fan = if set.selected.is_some() { 2 } else { 0 };
        assert_eq!(entity["arrows"].as_array().unwrap().len(), 12 + fan, "{entity}");
        assert_eq!(entity["texts"].as_array().unwrap().len(), 12);
    }

    /// Metres to 16UC1 millimetres: rounded, saturated, and 0 for every depth with no reading.
    #[test]
    fn the_depth_view_is_millimetres_with_zero_for_no_reading() {
        let metres = [1.2344f32, 0.0005, 70.0, f32::NAN, f32::INFINITY, -1.0, 0.0];
        let bytes: Vec<u8> = metres.iter().flat_map(|d| d.to_le_bytes()).collect();
        let view = DepthView::metres(7, 1, &bytes);
        let mm: Vec<u16> = depth_view_mm(&view).chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]])).collect();
        assert_eq!(mm, [1234, 1, 65535, 0, 0, 0, 0]);
        // A millimetre frame (a ROS 2 camera's) is shown as it came, not converted twice.
        let sent: Vec<u8> = [1234u16, 0, 65535].iter().flat_map(|v| v.to_le_bytes()).collect();
        let shown = depth_view_mm(&DepthView::millimetres(3, 1, &sent));
        assert!(matches!(shown, Cow::Borrowed(b) if b == &sent[..]));
    }
}
