//! Built-in test operators: small, real operators that the runtime's own tests (and users
//! trying the runtime) wire into graphs. They check what they receive and fail loudly.

use std::collections::VecDeque;

use dataflow_api::message::{Decode, View};
use dataflow_api::messages::sensor::{
    CameraInfo, DepthImage, DepthView, Image, ImageView, OccupancyGrid, PixelEncoding, Pose2, Segmentation,
};
use dataflow_api::messages::sim::{GroundTruth, Outcome, Task};
use dataflow_api::messages::test::{Counter, FrameDigest};
use dataflow_api::operator::{
    BuiltinOperator, ConfigError, Context, Flow, Operator, OperatorError, Output, Ports, Received, Registry, Validate,
};
use serde::Deserialize;

pub mod every_nth;
pub mod ordering;

pub fn register(r: &mut Registry) {
    r.add::<Source>();
    r.add::<Relay>();
    r.add::<Sink>();
    r.add::<Pinger>();
    r.add::<Ponger>();
    r.add::<Fail>();
    r.add::<FrameSource>();
    r.add::<DecodeCheck>();
    r.add::<FrameSink>();
    r.add::<every_nth::EveryNth>();
    r.add::<ordering::Alternator>();
    r.add::<ordering::MergeSink>();
}

/// The config of the operators that take none: an empty mapping, so that a stray key is an error.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct NoConfig {}

impl Validate for NoConfig {}

fn no_such_input(operator: &str, input: &str) -> OperatorError {
    OperatorError::failed(format!("{operator} has no input `{input}`"))
}

// ---------------------------------------------------------------- test-source

/// Ports of `test-source`.
pub mod source_port {
    use super::{Counter, Output};

    /// Counter `0..count`, hops 0.
    pub const VALUE: Output<Counter> = Output::new("value");
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct SourceConfig {
    /// Number of messages.
    count: u64,
    /// Pause between messages, ms.
    interval_ms: u64,
    /// After the last message, stay without sending or finishing (a silent producer: the
    /// stall detector's test).
    hold: bool,
}

impl Default for SourceConfig {
    fn default() -> Self {
        SourceConfig { count: 10, interval_ms: 0, hold: false }
    }
}

impl Validate for SourceConfig {}

struct Source {
    cfg: SourceConfig,
    next: u64,
}

impl BuiltinOperator for Source {
    const NAME: &'static str = "test-source";
    const SUMMARY: &'static str = "emits `count` numbered Counter messages";
    type Config = SourceConfig;

    fn ports(_config: &SourceConfig) -> Ports {
        Ports::new().output(&source_port::VALUE)
    }

    fn new(cfg: SourceConfig) -> Result<Self, ConfigError> {
        Ok(Source { cfg, next: 0 })
    }
}

impl Operator for Source {
    fn on_tick(&mut self, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        if self.next >= self.cfg.count {
            if self.cfg.hold {
                std::thread::sleep(std::time::Duration::from_millis(10));
                return Ok(Flow::Continue);
            }
            return Ok(Flow::Finish);
        }
        ctx.send(&source_port::VALUE, &Counter { value: self.next, hops: 0 })?;
        self.next += 1;
        if self.cfg.interval_ms > 0 {
            std::thread::sleep(std::time::Duration::from_millis(self.cfg.interval_ms));
        }
        Ok(Flow::Continue)
    }
    fn on_input(&mut self, _: Received<'_>, _: &mut Context<'_>) -> Result<Flow, OperatorError> {
        Ok(Flow::Continue)
    }
}

// ---------------------------------------------------------------- test-relay

/// Ports of `test-relay`.
pub mod relay_port {
    use super::{Counter, Output};

    /// Counter.
    pub const IN: &str = "in";
    /// The same Counter, one more hop.
    pub const OUT: Output<Counter> = Output::new("out");
}

struct Relay;

impl BuiltinOperator for Relay {
    const NAME: &'static str = "test-relay";
    const SUMMARY: &'static str = "forwards Counter messages, counting hops";
    type Config = NoConfig;

    fn ports(_config: &NoConfig) -> Ports {
        Ports::new().input::<Counter>(relay_port::IN).output(&relay_port::OUT)
    }

    fn new(_config: NoConfig) -> Result<Self, ConfigError> {
        Ok(Relay)
    }
}

impl Operator for Relay {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        let mut c: Counter = msg.decode()?;
        c.hops += 1;
        ctx.send(&relay_port::OUT, &c)?;
        Ok(Flow::Continue)
    }
}

// ---------------------------------------------------------------- test-sink

/// Ports of `test-sink`.
pub mod sink_port {
    use super::{Counter, Output};

    /// Counter, checked to arrive in order.
    pub const IN: &str = "in";
    /// Each Counter once checked.
    pub const SEEN: Output<Counter> = Output::new("seen");
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct SinkConfig {
    /// How many messages must arrive before the input ends (checked at the end).
    expect: Option<u64>,
    /// Hops each message must have passed.
    hops: Option<u32>,
    /// Finish (stop reading) after this many messages, while the producer may go on.
    finish_after: Option<u64>,
}

impl Validate for SinkConfig {}

struct Sink {
    cfg: SinkConfig,
    next: u64,
}

impl BuiltinOperator for Sink {
    const NAME: &'static str = "test-sink";
    const SUMMARY: &'static str = "checks that Counter values arrive complete and in order";
    type Config = SinkConfig;

    fn ports(_config: &SinkConfig) -> Ports {
        Ports::new().input::<Counter>(sink_port::IN).output(&sink_port::SEEN)
    }

    fn new(cfg: SinkConfig) -> Result<Self, ConfigError> {
        Ok(Sink { cfg, next: 0 })
    }
}

impl Operator for Sink {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        let c: Counter = msg.decode()?;
        if c.value != self.next {
            return Err(OperatorError::failed(format!(
                "out of order or lost: expected value {}, got {}",
                self.next, c.value
            )));
        }
        if let Some(h) = self.cfg.hops
            && c.hops != h
        {
            return Err(OperatorError::failed(format!("value {} passed {} hops, expected {h}", c.value, c.hops)));
        }
        self.next += 1;
        ctx.send(&sink_port::SEEN, &c)?;
        Ok(if self.cfg.finish_after == Some(self.next) { Flow::Finish } else { Flow::Continue })
    }
    fn on_input_closed(&mut self, _: &str, _: &mut Context<'_>) -> Result<Flow, OperatorError> {
        match self.cfg.expect {
            Some(n) if n != self.next => {
                Err(OperatorError::failed(format!("input ended after {} messages, expected {n}", self.next)))
            }
            _ => Ok(Flow::Finish),
        }
    }
}

// ---------------------------------------------------------------- test-pinger, test-ponger

/// Ports of `test-pinger`.
pub mod pinger_port {
    use super::{Counter, Output};

    /// Counter: each one is sent on as a ping.
    pub const TICK: &str = "tick";
    /// Counter: the ponger's answer, expected in ping order.
    pub const PONG: &str = "pong";
    /// The tick's Counter, to the ponger.
    pub const PING: Output<Counter> = Output::new("ping");
    /// Each pong once matched, one more hop.
    pub const DONE: Output<Counter> = Output::new("done");
}

#[derive(Default)]
struct Pinger {
    outstanding: VecDeque<u64>,
    upstream_closed: bool,
}

impl BuiltinOperator for Pinger {
    const NAME: &'static str = "test-pinger";
    const SUMMARY: &'static str = "sends a ping per tick, expects the pong back (cycle driver)";
    type Config = NoConfig;

    fn ports(_config: &NoConfig) -> Ports {
        Ports::new()
            .input::<Counter>(pinger_port::TICK)
            .input::<Counter>(pinger_port::PONG)
            .output(&pinger_port::PING)
            .output(&pinger_port::DONE)
    }

    fn new(_config: NoConfig) -> Result<Self, ConfigError> {
        Ok(Pinger::default())
    }
}

impl Operator for Pinger {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        let c: Counter = msg.decode()?;
        match msg.input {
            pinger_port::TICK => {
                self.outstanding.push_back(c.value);
                ctx.send(&pinger_port::PING, &c)?;
            }
            pinger_port::PONG => {
                let expected = self.outstanding.pop_front();
                if expected != Some(c.value) {
                    return Err(OperatorError::failed(format!("pong {} arrived, expected {expected:?}", c.value)));
                }
                ctx.send(&pinger_port::DONE, &Counter { value: c.value, hops: c.hops + 1 })?;
                if self.upstream_closed && self.outstanding.is_empty() {
                    return Ok(Flow::Finish);
                }
            }
            other => return Err(no_such_input(Self::NAME, other)),
        }
        Ok(Flow::Continue)
    }
    fn on_upstream_closed(&mut self, _: &mut Context<'_>) -> Result<Flow, OperatorError> {
        self.upstream_closed = true;
        Ok(if self.outstanding.is_empty() { Flow::Finish } else { Flow::Continue })
    }
}

/// Ports of `test-ponger`.
pub mod ponger_port {
    use super::{Counter, Output};

    /// Counter from the pinger.
    pub const PING: &str = "ping";
    /// The ping's Counter, one more hop.
    pub const PONG: Output<Counter> = Output::new("pong");
}

struct Ponger;

impl BuiltinOperator for Ponger {
    const NAME: &'static str = "test-ponger";
    const SUMMARY: &'static str = "answers each ping with a pong (cycle server)";
    type Config = NoConfig;

    fn ports(_config: &NoConfig) -> Ports {
        Ports::new().input::<Counter>(ponger_port::PING).output(&ponger_port::PONG)
    }

    fn new(_config: NoConfig) -> Result<Self, ConfigError> {
        Ok(Ponger)
    }
}

impl Operator for Ponger {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        let mut c: Counter = msg.decode()?;
        c.hops += 1;
        ctx.send(&ponger_port::PONG, &c)?;
        Ok(Flow::Continue)
    }
}

// ---------------------------------------------------------------- test-fail

/// Ports of `test-fail`.
pub mod fail_port {
    use super::{Counter, Output};

    /// Counter.
    pub const IN: &str = "in";
    /// The same Counter, until the configured failure.
    pub const OUT: Output<Counter> = Output::new("out");
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct FailConfig {
    /// Fail when this many messages have been forwarded.
    after: u64,
    /// `error` (an operator error, exit code 1) or `abort` (the process crashes).
    how: FailHow,
}

impl Validate for FailConfig {}

#[derive(Debug, Default, Deserialize, PartialEq)]
#[serde(rename_all = "snake_case")]
enum FailHow {
    #[default]
    Error,
    Abort,
}

struct Fail {
    cfg: FailConfig,
    seen: u64,
}

impl BuiltinOperator for Fail {
    const NAME: &'static str = "test-fail";
    const SUMMARY: &'static str = "forwards Counter messages, then fails after `after` of them";
    type Config = FailConfig;

    fn ports(_config: &FailConfig) -> Ports {
        Ports::new().input::<Counter>(fail_port::IN).output(&fail_port::OUT)
    }

    fn new(cfg: FailConfig) -> Result<Self, ConfigError> {
        Ok(Fail { cfg, seen: 0 })
    }
}

impl Operator for Fail {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        if self.seen == self.cfg.after {
            if self.cfg.how == FailHow::Abort {
                eprintln!("test-fail: aborting after {} messages, as configured", self.seen);
                std::process::abort();
            }
            return Err(OperatorError::failed(format!("failing after {} messages, as configured", self.seen)));
        }
        let c: Counter = msg.decode()?;
        ctx.send(&fail_port::OUT, &c)?;
        self.seen += 1;
        Ok(Flow::Continue)
    }
}

// ---------------------------------------------------------------- test-frame-source

/// Ports of `test-frame-source`.
pub mod frame_source_port {
    use super::{DepthImage, FrameDigest, Image, Output};

    /// Image (RGB8), written in place.
    pub const RGB: Output<Image> = Output::new("rgb");
    /// DepthImage (f32, a NaN every 101 pixels), written in place.
    pub const DEPTH: Output<DepthImage> = Output::new("depth");
    /// FrameDigest of each frame's two images.
    pub const DIGEST: Output<FrameDigest> = Output::new("digest");
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct FrameConfig {
    count: u64,
    width: u32,
    height: u32,
}

impl Default for FrameConfig {
    fn default() -> Self {
        FrameConfig { count: 3, width: 1280, height: 720 }
    }
}

impl Validate for FrameConfig {}

/// FNV-1a 64.
pub fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= *b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// Deterministic test pixel `i` of frame `f`.
fn pattern(f: u64, i: usize) -> u8 {
    ((i as u64).wrapping_mul(2_654_435_761).wrapping_add(f * 97) >> 7) as u8
}

struct FrameSource {
    cfg: FrameConfig,
    next: u64,
}

impl BuiltinOperator for FrameSource {
    const NAME: &'static str = "test-frame-source";
    const SUMMARY: &'static str = "emits RGB + depth frames written in place, and their digests";
    type Config = FrameConfig;

    fn ports(_config: &FrameConfig) -> Ports {
        Ports::new()
            .output(&frame_source_port::RGB)
            .output(&frame_source_port::DEPTH)
            .output(&frame_source_port::DIGEST)
    }

    fn new(cfg: FrameConfig) -> Result<Self, ConfigError> {
        Ok(FrameSource { cfg, next: 0 })
    }
}

impl Operator for FrameSource {
    fn on_tick(&mut self, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        if self.next >= self.cfg.count {
            return Ok(Flow::Finish);
        }
        let (w, h, f) = (self.cfg.width, self.cfg.height, self.next);
        let px = w as usize * h as usize;
        // Written in place, straight into the loaned sample: the pixels exist only there.
        let mut rgb_hash = 0;
        ctx.send_with(&frame_source_port::RGB, 16 + px * 3, &mut |buf| {
            for (i, v) in [w, h, PixelEncoding::Rgb8 as u32, w * 3].iter().enumerate() {
                buf[i * 4..i * 4 + 4].copy_from_slice(&v.to_le_bytes());
            }
            for (i, b) in buf[16..].iter_mut().enumerate() {
                *b = pattern(f, i);
            }
            rgb_hash = fnv1a(&buf[16..]);
        })?;
        let mut depth_hash = 0;
        ctx.send_with(&frame_source_port::DEPTH, 16 + px * 4, &mut |buf| {
            for (i, v) in [w, h, 0, 0].iter().enumerate() {
                buf[i * 4..i * 4 + 4].copy_from_slice(&v.to_le_bytes());
            }
            for (i, c) in buf[16..].chunks_exact_mut(4).enumerate() {
                let d = if i % 101 == 0 { f32::NAN } else { 0.3 + (i % 1000) as f32 * 0.01 + f as f32 };
                c.copy_from_slice(&d.to_le_bytes());
            }
            depth_hash = fnv1a(&buf[16..]);
        })?;
        ctx.send(
            &frame_source_port::DIGEST,
            &FrameDigest {
                index: f,
                bytes: (px * 7) as u64,
                fnv1a: rgb_hash ^ depth_hash.rotate_left(1),
                zero_copy: true,
            },
        )?;
        self.next += 1;
        Ok(Flow::Continue)
    }
    fn on_input(&mut self, _: Received<'_>, _: &mut Context<'_>) -> Result<Flow, OperatorError> {
        Ok(Flow::Continue)
    }
}

// ---------------------------------------------------------------- test-frame-sink

/// Ports of `test-frame-sink`.
pub mod frame_sink_port {
    use super::{FrameDigest, Output};

    /// Image from `test-frame-source`, read in place.
    pub const RGB: &str = "rgb";
    /// DepthImage from `test-frame-source`, read in place.
    pub const DEPTH: &str = "depth";
    /// FrameDigest of what was sent.
    pub const DIGEST: &str = "digest";
    /// FrameDigest of each frame as received; `zero_copy` when both images lay in shared memory.
    pub const CHECKED: Output<FrameDigest> = Output::new("checked");
}

#[derive(Default)]
struct FrameSink {
    cfg: FrameSinkConfig,
    rgb: VecDeque<(u64, bool, usize)>,
    depth: VecDeque<(u64, bool, usize)>,
    digests: VecDeque<FrameDigest>,
    index: u64,
}

/// Whether `ptr` lies in a shared-memory mapping of this process (a `/dev/shm` file), read
/// from `/proc/self/maps`: evidence that the operator reads the publisher's sample in place.
pub fn in_shared_memory(ptr: *const u8) -> bool {
    let Ok(maps) = std::fs::read_to_string("/proc/self/maps") else { return false };
    let addr = ptr as usize;
    maps.lines().any(|l| {
        let mut parts = l.split_whitespace();
        let Some(range) = parts.next() else { return false };
        let path = l.split_whitespace().nth(5).unwrap_or("");
        let Some((a, b)) = range.split_once('-') else { return false };
        let (Ok(a), Ok(b)) = (usize::from_str_radix(a, 16), usize::from_str_radix(b, 16)) else { return false };
        a <= addr && addr < b && path.starts_with("/dev/shm/")
    })
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct FrameSinkConfig {
    /// Sleep this long before reading anything: a consumer that starts late, after its
    /// producer may already have finished and exited.
    start_delay_ms: u64,
}

impl Validate for FrameSinkConfig {}

impl BuiltinOperator for FrameSink {
    const NAME: &'static str = "test-frame-sink";
    const SUMMARY: &'static str =
        "checks received frames bit for bit against the source's digests, reading them in place";
    type Config = FrameSinkConfig;

    fn ports(_config: &FrameSinkConfig) -> Ports {
        Ports::new()
            .input::<Image>(frame_sink_port::RGB)
            .input::<DepthImage>(frame_sink_port::DEPTH)
            .input::<FrameDigest>(frame_sink_port::DIGEST)
            .output(&frame_sink_port::CHECKED)
    }

    fn new(cfg: FrameSinkConfig) -> Result<Self, ConfigError> {
        Ok(FrameSink { cfg, ..FrameSink::default() })
    }
}

impl FrameSink {
    fn try_match(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        while !self.rgb.is_empty() && !self.depth.is_empty() && !self.digests.is_empty() {
            let (rgb_hash, rgb_shm, rgb_len) = self.rgb.pop_front().expect("non-empty");
            let (depth_hash, depth_shm, depth_len) = self.depth.pop_front().expect("non-empty");
            let d = self.digests.pop_front().expect("non-empty");
            let got = rgb_hash ^ depth_hash.rotate_left(1);
            if d.index != self.index || got != d.fnv1a || (rgb_len + depth_len) as u64 != d.bytes {
                return Err(OperatorError::failed(format!(
                    "frame {} differs from what was sent (digest {got:#x} vs {:#x})",
                    d.index, d.fnv1a
                )));
            }
            self.index += 1;
            ctx.send(
                &frame_sink_port::CHECKED,
                &FrameDigest { index: d.index, bytes: d.bytes, fnv1a: got, zero_copy: rgb_shm && depth_shm },
            )?;
        }
        Ok(())
    }
}

impl Operator for FrameSink {
    fn on_start(&mut self, _ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        std::thread::sleep(std::time::Duration::from_millis(self.cfg.start_delay_ms));
        Ok(Flow::Continue)
    }
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        match msg.input {
            frame_sink_port::RGB => {
                let v: ImageView = msg.view()?;
                self.rgb.push_back((fnv1a(v.data), in_shared_memory(v.data.as_ptr()), v.data.len()));
            }
            frame_sink_port::DEPTH => {
                let v = DepthView::view_body(msg.body)
                    .map_err(|source| OperatorError::Decode { input: frame_sink_port::DEPTH.into(), source })?;
                self.depth.push_back((fnv1a(v.bytes), in_shared_memory(v.bytes.as_ptr()), v.bytes.len()));
            }
            frame_sink_port::DIGEST => self.digests.push_back(msg.decode()?),
            other => return Err(no_such_input(Self::NAME, other)),
        }
        self.try_match(ctx)?;
        Ok(Flow::Continue)
    }
}

// ---------------------------------------------------------------- test-decode

/// Ports of `test-decode`: one input per sensor / sim message kind, the index of each in the
/// `decoded` Counter's `hops`.
pub mod decode_port {
    use super::{Counter, Output};

    /// Image (RGB8), index 0.
    pub const RGB: &str = "rgb";
    /// DepthImage, index 1.
    pub const DEPTH: &str = "depth";
    /// Segmentation, index 2.
    pub const SEGMENTATION: &str = "segmentation";
    /// CameraInfo, index 3.
    pub const CAMERA_INFO: &str = "camera_info";
    /// Pose2, index 4.
    pub const BASE_POSE: &str = "base_pose";
    /// OccupancyGrid, index 5.
    pub const OCCUPANCY: &str = "occupancy";
    /// Task, index 6.
    pub const TASK: &str = "task";
    /// GroundTruth, index 7.
    pub const GROUND_TRUTH: &str = "ground_truth";
    /// Outcome, index 8.
    pub const OUTCOME: &str = "outcome";
    /// Counter per decoded message: value and hops are both the input's index.
    pub const DECODED: Output<Counter> = Output::new("decoded");
}

/// Decodes with the concrete Rust type of each input and checks the obvious invariants; each
/// decoded message is announced on `decoded` by its input's index.
struct DecodeCheck;

impl BuiltinOperator for DecodeCheck {
    const NAME: &'static str = "test-decode";
    const SUMMARY: &'static str = "decodes every sensor / sim message it gets with the Rust types, and counts them";
    type Config = NoConfig;

    fn ports(_config: &NoConfig) -> Ports {
        Ports::new()
            .input::<Image>(decode_port::RGB)
            .input::<DepthImage>(decode_port::DEPTH)
            .input::<Segmentation>(decode_port::SEGMENTATION)
            .input::<CameraInfo>(decode_port::CAMERA_INFO)
            .input::<Pose2>(decode_port::BASE_POSE)
            .input::<OccupancyGrid>(decode_port::OCCUPANCY)
            .input::<Task>(decode_port::TASK)
            .input::<GroundTruth>(decode_port::GROUND_TRUTH)
            .input::<Outcome>(decode_port::OUTCOME)
            .output(&decode_port::DECODED)
    }

    fn new(_config: NoConfig) -> Result<Self, ConfigError> {
        Ok(DecodeCheck)
    }
}

impl Operator for DecodeCheck {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        let bad = |what: String| OperatorError::failed(format!("input `{}`: {what}", msg.input));
        let index = match msg.input {
            decode_port::RGB => {
                let v: ImageView = msg.view()?;
                if v.data.len() != (v.width * v.height * 3) as usize {
                    return Err(bad("wrong size".into()));
                }
                0
            }
            decode_port::DEPTH => {
                let v: DepthView = msg.view()?;
                if !v.iter().any(|d| d.is_finite() && d > 0.0) {
                    return Err(bad("no valid depth".into()));
                }
                1
            }
            decode_port::SEGMENTATION => {
                let s: Segmentation = msg.decode()?;
                if s.names.is_empty() {
                    return Err(bad("empty name table".into()));
                }
                2
            }
            decode_port::CAMERA_INFO => {
                let c: CameraInfo = msg.decode()?;
                if !c.is_valid() {
                    return Err(bad(format!("unusable camera info {c:?}")));
                }
                3
            }
            decode_port::BASE_POSE => {
                let p: Pose2 = msg.decode()?;
                if !p.is_finite() {
                    return Err(bad("non-finite pose".into()));
                }
                4
            }
            decode_port::OCCUPANCY => {
                let g = OccupancyGrid::decode_body(msg.body).map_err(|e| bad(e.to_string()))?;
                if !g.cells.contains(&100) {
                    return Err(bad("no occupied cell".into()));
                }
                5
            }
            decode_port::TASK => {
                let t: Task = msg.decode()?;
                if t.steps.is_empty() {
                    return Err(bad("task without steps".into()));
                }
                6
            }
            decode_port::GROUND_TRUTH => {
                let g: GroundTruth = msg.decode()?;
                // The first step acts on an object, so it has grasp poses (a place step may not).
                if g.steps.first().is_none_or(|s| s.grasps.is_empty()) {
                    return Err(bad("no grasp poses for the first step".into()));
                }
                7
            }
            decode_port::OUTCOME => {
                let o: Outcome = msg.decode()?;
                if !o.ok {
                    return Err(bad(format!("failed outcome {o:?}")));
                }
                8
            }
            other => return Err(no_such_input(Self::NAME, other)),
        };
        ctx.send(&decode_port::DECODED, &Counter { value: index as u64, hops: index })?;
        Ok(Flow::Continue)
    }
}
