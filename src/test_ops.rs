//! Built-in test operators: small, real operators that the runtime's own tests (and users
//! trying the runtime) wire into graphs. They check what they receive and fail loudly.

use std::collections::VecDeque;

use dataflow_api::Message;
use dataflow_api::message::View;
use dataflow_api::messages::sensor::{DEPTH, DepthView, IMAGE, ImageView, PixelEncoding};
use dataflow_api::messages::test::{Counter, FrameDigest};
use dataflow_api::operator::{
    Context, Flow, Operator, OperatorDescriptor, OperatorError, PortSpec, Ports, Received, Registry, parse_config,
};
use serde::Deserialize;

pub fn register(r: &mut Registry) {
    r.add(OperatorDescriptor {
        name: "test-source",
        summary: "emits `count` numbered Counter messages",
        ports: |c| {
            parse_config::<SourceConfig>(c)?;
            Ok(ports(&[], &[("value", &Counter::KIND)]))
        },
        build: |c| Ok(Box::new(Source { cfg: parse_config(c)?, next: 0 })),
    });
    r.add(OperatorDescriptor {
        name: "test-relay",
        summary: "forwards Counter messages, counting hops",
        ports: |c| {
            parse_config::<Empty>(c)?;
            Ok(ports(&[("in", &Counter::KIND)], &[("out", &Counter::KIND)]))
        },
        build: |c| {
            parse_config::<Empty>(c)?;
            Ok(Box::new(Relay))
        },
    });
    r.add(OperatorDescriptor {
        name: "test-sink",
        summary: "checks that Counter values arrive complete and in order",
        ports: |c| {
            parse_config::<SinkConfig>(c)?;
            Ok(ports(&[("in", &Counter::KIND)], &[("seen", &Counter::KIND)]))
        },
        build: |c| Ok(Box::new(Sink { cfg: parse_config(c)?, next: 0 })),
    });
    r.add(OperatorDescriptor {
        name: "test-pinger",
        summary: "sends a ping per tick, expects the pong back (cycle driver)",
        ports: |c| {
            parse_config::<Empty>(c)?;
            Ok(ports(
                &[("tick", &Counter::KIND), ("pong", &Counter::KIND)],
                &[("ping", &Counter::KIND), ("done", &Counter::KIND)],
            ))
        },
        build: |c| {
            parse_config::<Empty>(c)?;
            Ok(Box::new(Pinger::default()))
        },
    });
    r.add(OperatorDescriptor {
        name: "test-ponger",
        summary: "answers each ping with a pong (cycle server)",
        ports: |c| {
            parse_config::<Empty>(c)?;
            Ok(ports(&[("ping", &Counter::KIND)], &[("pong", &Counter::KIND)]))
        },
        build: |c| {
            parse_config::<Empty>(c)?;
            Ok(Box::new(Ponger))
        },
    });
    r.add(OperatorDescriptor {
        name: "test-fail",
        summary: "forwards Counter messages, then fails after `after` of them",
        ports: |c| {
            parse_config::<FailConfig>(c)?;
            Ok(ports(&[("in", &Counter::KIND)], &[("out", &Counter::KIND)]))
        },
        build: |c| Ok(Box::new(Fail { cfg: parse_config(c)?, seen: 0 })),
    });
    r.add(OperatorDescriptor {
        name: "test-frame-source",
        summary: "emits RGB + depth frames written in place, and their digests",
        ports: |c| {
            parse_config::<FrameConfig>(c)?;
            Ok(ports(&[], &[("rgb", &IMAGE), ("depth", &DEPTH), ("digest", &FrameDigest::KIND)]))
        },
        build: |c| Ok(Box::new(FrameSource { cfg: parse_config(c)?, next: 0 })),
    });
    r.add(OperatorDescriptor {
        name: "test-decode",
        summary: "decodes every sensor / sim message it gets with the Rust types, and counts them",
        ports: |c| {
            parse_config::<Empty>(c)?;
            Ok(decode_ports())
        },
        build: |c| {
            parse_config::<Empty>(c)?;
            Ok(Box::new(DecodeCheck))
        },
    });
    r.add(OperatorDescriptor {
        name: "test-frame-sink",
        summary: "checks received frames bit for bit against the source's digests, reading them in place",
        ports: |c| {
            parse_config::<FrameSinkConfig>(c)?;
            Ok(ports(
                &[("rgb", &IMAGE), ("depth", &DEPTH), ("digest", &FrameDigest::KIND)],
                &[("checked", &FrameDigest::KIND)],
            ))
        },
        build: |c| Ok(Box::new(FrameSink { cfg: parse_config::<FrameSinkConfig>(c)?, ..FrameSink::default() })),
    });
}

fn ports(
    inputs: &[(&str, &'static dataflow_api::KindInfo)],
    outputs: &[(&str, &'static dataflow_api::KindInfo)],
) -> Ports {
    Ports {
        inputs: inputs.iter().map(|(n, k)| PortSpec::new(n, k)).collect(),
        outputs: outputs.iter().map(|(n, k)| PortSpec::new(n, k)).collect(),
    }
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct Empty {}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SourceConfig {
    /// Number of messages.
    count: u64,
    /// Pause between messages, ms.
    #[serde(default)]
    interval_ms: u64,
}

impl Default for SourceConfig {
    fn default() -> Self {
        SourceConfig { count: 10, interval_ms: 0 }
    }
}

struct Source {
    cfg: SourceConfig,
    next: u64,
}

impl Operator for Source {
    fn on_tick(&mut self, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        if self.next >= self.cfg.count {
            return Ok(Flow::Finish);
        }
        ctx.send("value", &Counter { value: self.next, hops: 0 })?;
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

struct Relay;

impl Operator for Relay {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        let mut c: Counter = msg.decode()?;
        c.hops += 1;
        ctx.send("out", &c)?;
        Ok(Flow::Continue)
    }
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct SinkConfig {
    /// How many messages must arrive before the input ends (checked at the end).
    #[serde(default)]
    expect: Option<u64>,
    /// Hops each message must have passed.
    #[serde(default)]
    hops: Option<u32>,
    /// Finish (stop reading) after this many messages, while the producer may go on.
    #[serde(default)]
    finish_after: Option<u64>,
}

struct Sink {
    cfg: SinkConfig,
    next: u64,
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
        ctx.send("seen", &c)?;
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

#[derive(Default)]
struct Pinger {
    outstanding: VecDeque<u64>,
    upstream_closed: bool,
}

impl Operator for Pinger {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        let c: Counter = msg.decode()?;
        match msg.input {
            "tick" => {
                self.outstanding.push_back(c.value);
                ctx.send("ping", &c)?;
            }
            _ => {
                let expected = self.outstanding.pop_front();
                if expected != Some(c.value) {
                    return Err(OperatorError::failed(format!("pong {} arrived, expected {expected:?}", c.value)));
                }
                ctx.send("done", &Counter { value: c.value, hops: c.hops + 1 })?;
                if self.upstream_closed && self.outstanding.is_empty() {
                    return Ok(Flow::Finish);
                }
            }
        }
        Ok(Flow::Continue)
    }
    fn on_upstream_closed(&mut self, _: &mut Context<'_>) -> Result<Flow, OperatorError> {
        self.upstream_closed = true;
        Ok(if self.outstanding.is_empty() { Flow::Finish } else { Flow::Continue })
    }
}

struct Ponger;

impl Operator for Ponger {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        let mut c: Counter = msg.decode()?;
        c.hops += 1;
        ctx.send("pong", &c)?;
        Ok(Flow::Continue)
    }
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct FailConfig {
    /// Fail when this many messages have been forwarded.
    after: u64,
    /// `error` (an operator error, exit code 1) or `abort` (the process crashes).
    #[serde(default)]
    how: FailHow,
}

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
        ctx.send("out", &c)?;
        self.seen += 1;
        Ok(Flow::Continue)
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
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

impl Operator for FrameSource {
    fn on_tick(&mut self, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        if self.next >= self.cfg.count {
            return Ok(Flow::Finish);
        }
        let (w, h, f) = (self.cfg.width, self.cfg.height, self.next);
        let px = w as usize * h as usize;
        // Written in place, straight into the loaned sample: the pixels exist only there.
        let mut rgb_hash = 0;
        ctx.send_with("rgb", &IMAGE, 16 + px * 3, &mut |buf| {
            for (i, v) in [w, h, PixelEncoding::Rgb8 as u32, w * 3].iter().enumerate() {
                buf[i * 4..i * 4 + 4].copy_from_slice(&v.to_le_bytes());
            }
            for (i, b) in buf[16..].iter_mut().enumerate() {
                *b = pattern(f, i);
            }
            rgb_hash = fnv1a(&buf[16..]);
        })?;
        let mut depth_hash = 0;
        ctx.send_with("depth", &DEPTH, 16 + px * 4, &mut |buf| {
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
            "digest",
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
#[serde(deny_unknown_fields)]
struct FrameSinkConfig {
    /// Sleep this long before reading anything: a consumer that starts late, after its
    /// producer may already have finished and exited.
    #[serde(default)]
    start_delay_ms: u64,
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
                "checked",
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
            "rgb" => {
                let v: ImageView = msg.view()?;
                self.rgb.push_back((fnv1a(v.data), in_shared_memory(v.data.as_ptr()), v.data.len()));
            }
            "depth" => {
                let v = DepthView::view_body(msg.body)
                    .map_err(|source| OperatorError::Decode { input: "depth".into(), source })?;
                self.depth.push_back((fnv1a(v.bytes), in_shared_memory(v.bytes.as_ptr()), v.bytes.len()));
            }
            _ => self.digests.push_back(msg.decode()?),
        }
        self.try_match(ctx)?;
        Ok(Flow::Continue)
    }
}

fn decode_ports() -> Ports {
    use dataflow_api::messages::sensor::{CameraInfo, OCCUPANCY_GRID, Pose2, SEGMENTATION};
    use dataflow_api::messages::sim::{GroundTruth, Outcome, Task};
    ports(
        &[
            ("rgb", &IMAGE),
            ("depth", &DEPTH),
            ("segmentation", &SEGMENTATION),
            ("camera_info", &CameraInfo::KIND),
            ("base_pose", &Pose2::KIND),
            ("occupancy", &OCCUPANCY_GRID),
            ("task", &Task::KIND),
            ("ground_truth", &GroundTruth::KIND),
            ("outcome", &Outcome::KIND),
        ],
        &[("decoded", &Counter::KIND)],
    )
}

/// Decodes with the concrete Rust type of each input and checks the obvious invariants; the
/// count of decoded messages goes out on `decoded` (value = running count, hops = input index).
struct DecodeCheck;

impl Operator for DecodeCheck {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        use dataflow_api::message::Decode;
        use dataflow_api::messages::sensor::{CameraInfo, OccupancyGrid, Pose2, Segmentation};
        use dataflow_api::messages::sim::{GroundTruth, Outcome, Task};
        let bad = |what: String| OperatorError::failed(format!("input `{}`: {what}", msg.input));
        let index = match msg.input {
            "rgb" => {
                let v: ImageView = msg.view()?;
                if v.data.len() != (v.width * v.height * 3) as usize {
                    return Err(bad("wrong size".into()));
                }
                0
            }
            "depth" => {
                let v: DepthView = msg.view()?;
                if !v.iter().any(|d| d.is_finite() && d > 0.0) {
                    return Err(bad("no valid depth".into()));
                }
                1
            }
            "segmentation" => {
                let s: Segmentation = msg.decode()?;
                if s.names.is_empty() {
                    return Err(bad("empty name table".into()));
                }
                2
            }
            "camera_info" => {
                let c: CameraInfo = msg.decode()?;
                if !c.is_valid() {
                    return Err(bad(format!("unusable camera info {c:?}")));
                }
                3
            }
            "base_pose" => {
                let p: Pose2 = msg.decode()?;
                if !p.is_finite() {
                    return Err(bad("non-finite pose".into()));
                }
                4
            }
            "occupancy" => {
                let g = OccupancyGrid::decode_body(msg.body).map_err(|e| bad(e.to_string()))?;
                if !g.cells.contains(&100) {
                    return Err(bad("no occupied cell".into()));
                }
                5
            }
            "task" => {
                let t: Task = msg.decode()?;
                if t.steps.is_empty() {
                    return Err(bad("task without steps".into()));
                }
                6
            }
            "ground_truth" => {
                let g: GroundTruth = msg.decode()?;
                // The first step acts on an object, so it has grasp poses (a place step may not).
                if g.steps.first().is_none_or(|s| s.grasps.is_empty()) {
                    return Err(bad("no grasp poses for the first step".into()));
                }
                7
            }
            _ => {
                let o: Outcome = msg.decode()?;
                if !o.ok {
                    return Err(bad(format!("failed outcome {o:?}")));
                }
                8
            }
        };
        ctx.send("decoded", &Counter { value: index as u64, hops: index })?;
        Ok(Flow::Continue)
    }
}
