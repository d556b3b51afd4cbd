//! Operator mode: the process of one built-in node (`dataflow __node`). Opens the node's
//! ports, reports ready to the supervisor, waits for `start`, then drives the operator:
//! frames in the order they were published across its inputs (see [`Inbox`]), end-of-stream
//! handling, cycle-aware finishing.
//!
//! Control protocol with the supervisor (the same for external programs, see
//! `python/dataflow_node`): the node prints the line [`READY_LINE`] on stdout once its ports
//! exist; the supervisor writes `start` on the node's stdin when every node is ready, and
//! `stop` to stop it. A finished or stopped built-in node closes its outputs, drops its
//! subscriptions (a producer that goes on must not wait on its full queue), prints
//! [`FINISHED_LINE`] and stays alive until the supervisor closes its stdin (the release), then
//! exits 0. It stays because its shared memory goes with it: iceoryx2 unlinks a publisher's
//! data segments when its process ends, and a subscriber that had not mapped them yet loses
//! every sample still queued for it, end-of-stream included (a consumer that started late
//! then waited forever; `tests/graphs/frames-late-consumer.yml`). External programs talk
//! Zenoh only and may exit when they finish.

use std::io::BufRead;
use std::sync::Arc;
use std::sync::atomic::{AtomicU8, Ordering};
use std::time::Duration;

use anyhow::{Context as _, Result, anyhow, bail};
use dataflow_api::Registry;
use dataflow_api::frame::FrameHeader;
use dataflow_api::message::KindInfo;
use dataflow_api::operator::{Context, Flow, Operator, Outputs, Received, SendError};

use crate::plan::{NodeKind, Plan};
use crate::transport::{InSource, NodePorts, OutPort};

/// The line a node prints on stdout when its ports exist.
pub const READY_LINE: &str = "@@dataflow ready";
/// The line a built-in node prints once its iceoryx2 ports are attached to every peer.
pub const CONNECTED_LINE: &str = "@@dataflow connected";
/// The line a built-in node prints when it has finished (or stopped) and closed its outputs;
/// it then waits for the release (stdin closed).
pub const FINISHED_LINE: &str = "@@dataflow finished";

/// The prefix of the line a running built-in node prints every [`STATUS_PERIOD`]: its
/// [`NodeStatus`] as JSON. The supervisor's stall detector reads it.
pub const STATUS_PREFIX: &str = "@@dataflow status ";
/// How often a running built-in node prints its status.
pub const STATUS_PERIOD: Duration = Duration::from_secs(1);

/// What a running built-in node reports of itself.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct NodeStatus {
    /// A source (no inputs): it waits on nothing.
    pub source: bool,
    /// In its operator's code when the line was printed (computing, or blocked sending).
    pub busy: bool,
    /// Frames received per input, in declared order.
    pub received: Vec<(String, u64)>,
}

/// A control line of the protocol above, as a node's reader (the supervisor's, a daemon's) sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ControlLine {
    Ready,
    Connected,
    Finished,
    Status(NodeStatus),
}

impl ControlLine {
    /// The control line `line` is, if it is one (anything else is the node's own output; a
    /// status line that does not parse is dropped as one).
    pub fn parse(line: &str) -> Option<ControlLine> {
        match line.trim_end() {
            READY_LINE => Some(ControlLine::Ready),
            CONNECTED_LINE => Some(ControlLine::Connected),
            FINISHED_LINE => Some(ControlLine::Finished),
            other => other
                .strip_prefix(STATUS_PREFIX)
                .and_then(|json| serde_json::from_str(json).ok())
                .map(ControlLine::Status),
        }
    }
}

/// What the node's loop does, shared with the thread that prints its status.
struct Activity {
    busy: std::sync::atomic::AtomicBool,
    received: Vec<std::sync::atomic::AtomicU64>,
    names: Vec<String>,
    done: std::sync::atomic::AtomicBool,
}

impl Activity {
    fn new(names: Vec<String>) -> Arc<Activity> {
        Arc::new(Activity {
            busy: false.into(),
            received: names.iter().map(|_| 0.into()).collect(),
            names,
            done: false.into(),
        })
    }

    fn status(&self) -> NodeStatus {
        NodeStatus {
            source: self.names.is_empty(),
            busy: self.busy.load(Ordering::SeqCst),
            received: self.names.iter().cloned().zip(self.received.iter().map(|c| c.load(Ordering::SeqCst))).collect(),
        }
    }

    /// Prints the status every [`STATUS_PERIOD`] until `done`.
    fn report(self: &Arc<Self>) {
        let me = self.clone();
        std::thread::spawn(move || {
            use std::io::Write;
            while !me.done.load(Ordering::SeqCst) {
                if let Ok(json) = serde_json::to_string(&me.status()) {
                    let mut out = std::io::stdout().lock();
                    let _ = writeln!(out, "{STATUS_PREFIX}{json}");
                    let _ = out.flush();
                }
                // Sleep in steps, so that the line stops soon after the node's work ends.
                let until = std::time::Instant::now() + STATUS_PERIOD;
                while std::time::Instant::now() < until && !me.done.load(Ordering::SeqCst) {
                    std::thread::sleep(Duration::from_millis(20));
                }
            }
        });
    }

    /// Runs `f` marked busy.
    fn busy<T>(&self, f: impl FnOnce() -> T) -> T {
        self.busy.store(true, Ordering::SeqCst);
        let out = f();
        self.busy.store(false, Ordering::SeqCst);
        out
    }
}

const CONTROL_NONE: u8 = 0;
const CONTROL_START: u8 = 1;
const CONTROL_STOP: u8 = 2;
const CONTROL_CONNECT: u8 = 3;

/// What the supervisor said: the state of the run, and whether this process is released.
struct Control {
    state: AtomicU8,
    released: std::sync::atomic::AtomicBool,
}

/// Reads `connect` / `start` / `stop` lines from stdin on a thread. EOF is the release (and
/// implies stop: the supervisor closed stdin, or died).
fn control_channel() -> Arc<Control> {
    let control = Arc::new(Control { state: AtomicU8::new(CONTROL_NONE), released: false.into() });
    let c = control.clone();
    std::thread::spawn(move || {
        let stdin = std::io::stdin();
        for line in stdin.lock().lines() {
            match line.as_deref().map(str::trim) {
                Ok("connect") => {
                    let _ = c.state.compare_exchange(CONTROL_NONE, CONTROL_CONNECT, Ordering::SeqCst, Ordering::SeqCst);
                }
                Ok("start") => {
                    let _ = c.state.fetch_update(Ordering::SeqCst, Ordering::SeqCst, |v| {
                        (v != CONTROL_STOP).then_some(CONTROL_START)
                    });
                }
                Ok("stop") => c.state.store(CONTROL_STOP, Ordering::SeqCst),
                Err(_) => break,
                Ok(_) => {}
            }
        }
        c.state.store(CONTROL_STOP, Ordering::SeqCst);
        c.released.store(true, Ordering::SeqCst);
    });
    control
}

/// Drops the node's subscriptions, tells the supervisor it has closed its outputs, then keeps
/// the process (and its outputs' shared memory) alive until the release.
fn finish_and_wait_for_release(ports: &mut NodePorts, control: &Control) {
    use std::io::Write;
    ports.drop_inputs();
    println!("{FINISHED_LINE}");
    std::io::stdout().flush().ok();
    while !control.released.load(Ordering::SeqCst) {
        std::thread::sleep(Duration::from_millis(2));
    }
}

struct PortOutputs<'a> {
    outputs: &'a mut std::collections::BTreeMap<String, OutPort>,
}

impl Outputs for PortOutputs<'_> {
    fn publish(
        &mut self,
        output: &str,
        kind: &'static KindInfo,
        len: usize,
        write: &mut dyn FnMut(&mut [u8]),
    ) -> Result<(), SendError> {
        let port = self.outputs.get_mut(output).ok_or_else(|| SendError::UnknownOutput(output.to_string()))?;
        if let Some(expected) = port.kind
            && expected != kind.id
        {
            let name = dataflow_api::message::kind_by_id(expected).map(|k| k.name).unwrap_or("?");
            return Err(SendError::WrongKind { output: output.to_string(), expected: name, found: kind.name });
        }
        port.publish(kind.id, 0, len, write)
            .map_err(|e| SendError::Transport { output: output.to_string(), reason: format!("{e:#}") })
    }
}

/// Waits with a short spin, then yields, then sleeps: low latency when busy, little CPU when idle.
struct Backoff {
    idle_rounds: u32,
}

impl Backoff {
    fn reset(&mut self) {
        self.idle_rounds = 0;
    }
    fn wait(&mut self) {
        self.idle_rounds = self.idle_rounds.saturating_add(1);
        match self.idle_rounds {
            0..=64 => std::hint::spin_loop(),
            65..=2000 => std::thread::yield_now(),
            2001..=4000 => std::thread::sleep(Duration::from_micros(50)),
            _ => std::thread::sleep(Duration::from_micros(500)),
        }
    }
}

/// Runs one built-in node to completion.
pub fn run_node(
    plan: &Plan,
    run_id: &str,
    node_id: &str,
    seed: u64,
    zenoh_connect: &[String],
    registry: &Registry,
) -> Result<()> {
    let node = plan.node(node_id).ok_or_else(|| anyhow!("node `{node_id}` is not in the plan"))?;
    let config = &node.config;
    let NodeKind::Operator { name } = &node.kind else {
        bail!("node `{node_id}` is external, not a built-in operator")
    };
    let desc = registry.get(name).ok_or_else(|| anyhow!("unknown operator `{name}`"))?;
    let mut op: Box<dyn Operator> =
        (desc.build)(config).map_err(|e| anyhow!("bad config for operator `{name}`: {e}"))?;
    let mut ports = NodePorts::open(plan, run_id, node, zenoh_connect).context("opening ports")?;

    let control = control_channel();
    println!("{READY_LINE}");
    use std::io::Write;
    std::io::stdout().flush().ok();
    let state = || control.state.load(Ordering::SeqCst);
    while state() == CONTROL_NONE {
        std::thread::sleep(Duration::from_millis(1));
    }
    if state() == CONTROL_CONNECT {
        // Every port of the graph exists now. Attach this node's iceoryx2 subscribers (and
        // publishers) to their peers before anyone publishes: a publisher that fills a queue
        // whose subscriber has not attached yet has its samples dropped by iceoryx2 (it treats
        // an unattached receiver like a departed one).
        ports.attach_iceoryx2().context("attaching iceoryx2 ports")?;
        println!("{CONNECTED_LINE}");
        std::io::stdout().flush().ok();
        while state() == CONTROL_CONNECT {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    if state() == CONTROL_STOP {
        close_all(&mut ports)?;
        finish_and_wait_for_release(&mut ports, &control);
        return Ok(());
    }
    // Zenoh outputs: do not publish before a subscriber exists (bounded wait).
    for port in ports.outputs.values() {
        if let (Some(zen), true) = (&port.zen, port.zen_consumers)
            && !crate::transport::zenoh_wait_matched(zen, Duration::from_secs(10))
        {
            eprintln!("warning: output `{}` has no Zenoh subscriber after 10 s; publishing anyway", port.name);
        }
    }

    let activity = Activity::new(ports.inputs.iter().map(|i| i.name.clone()).collect());
    activity.report();
    let result = drive(&mut *op, node_id, seed, &mut ports, &control.state, &activity);
    activity.done.store(true, Ordering::SeqCst);
    let closed = close_all(&mut ports);
    // A failed node exits at once (non-zero): the supervisor stops the graph anyway.
    result.and(closed)?;
    finish_and_wait_for_release(&mut ports, &control);
    Ok(())
}

fn close_all(ports: &mut NodePorts) -> Result<()> {
    for port in ports.outputs.values_mut() {
        port.close().with_context(|| format!("closing output `{}`", port.name))?;
    }
    // Give Zenoh a moment to flush the last frames before the session drops.
    if ports.session.is_some() {
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(())
}

fn drive(
    op: &mut dyn Operator,
    node_id: &str,
    seed: u64,
    ports: &mut NodePorts,
    control: &AtomicU8,
    activity: &Activity,
) -> Result<()> {
    macro_rules! ctx {
        () => {
            Context::new(node_id, seed, &mut PortOutputs { outputs: &mut ports.outputs })
        };
    }
    if op.on_start(&mut ctx!())? == Flow::Finish {
        return Ok(());
    }
    if ports.inputs.is_empty() {
        // A source: tick until it finishes or the graph stops.
        while control.load(Ordering::SeqCst) != CONTROL_STOP {
            if op.on_tick(&mut ctx!())? == Flow::Finish {
                break;
            }
        }
        return Ok(());
    }
    let has_external_inputs = ports.inputs.iter().any(|i| !i.in_cycle);
    let mut upstream_notified = false;
    let mut backoff = Backoff { idle_rounds: 0 };
    let mut inbox = Inbox::new(ports.inputs.iter().map(|i| i.in_cycle).collect());
    loop {
        if control.load(Ordering::SeqCst) == CONTROL_STOP {
            return Ok(());
        }
        let mut progressed = false;
        // A bounded batch per round, so a stop is seen soon under a flood.
        for _ in 0..DELIVERIES_PER_ROUND {
            inbox.fill(ports)?;
            let Some((idx, frame)) = inbox.take_earliest() else { break };
            progressed = true;
            if ports.inputs[idx].closed {
                continue;
            }
            let name = ports.inputs[idx].name.clone();
            activity.received[idx].fetch_add(1, Ordering::SeqCst);
            let (flow, eos) =
                activity.busy(|| handle_frame(op, node_id, seed, &mut ports.outputs, &name, frame.bytes()))?;
            drop(frame);
            ports.inputs[idx].closed |= eos;
            if flow == Flow::Finish {
                return Ok(());
            }
        }
        if ports.inputs.iter().all(|i| i.closed) {
            return Ok(());
        }
        if has_external_inputs && !upstream_notified && ports.inputs.iter().filter(|i| !i.in_cycle).all(|i| i.closed) {
            upstream_notified = true;
            if activity.busy(|| op.on_upstream_closed(&mut ctx!()))? == Flow::Finish {
                return Ok(());
            }
        }
        if progressed {
            backoff.reset();
        } else {
            backoff.wait();
        }
    }
}

/// Frames handed to the operator per round of the input loop before the stop flag is read again.
const DELIVERIES_PER_ROUND: usize = 16;

/// A received frame not yet handed to the operator.
enum Held {
    /// An iceoryx2 sample: the frame in shared memory, borrowed until dropped.
    Ice(crate::transport::IceSample),
    Zenoh(Vec<u8>),
}

impl Held {
    fn bytes(&self) -> &[u8] {
        match self {
            Held::Ice(sample) => sample.payload(),
            Held::Zenoh(bytes) => bytes,
        }
    }
}

/// The frames a node has received, per input, handed to the operator in the order they were
/// published across all its inputs (earliest `publish_time_ns` first; a tie goes to the input
/// declared first). Why: a node whose inputs come from several producers used to take them
/// input by input, so two frames that were both waiting reached the operator in declaration
/// order, not in the order they were sent. The sampler took an affordance point before the
/// X_free its producer had published earlier, and planned on the previous observation's X_free
/// whenever it polled late (load-dependent results, and runs on two machines that differed
/// from the same run on one). Frames are reordered only among those already received: nothing
/// waits for a frame that has not arrived, so the order can never stall a node. Publish times
/// of one machine share its clock; across machines they differ by the clocks' offset, so
/// between a local and a remote input the order is as good as those clocks.
///
/// Feedback first: a frame on an input in a cycle with this node goes before any frame on an
/// input from outside the cycle, then publish order. Sends block while a consumer's queue is
/// full, so a node in a cycle that kept taking new outside work (earlier-published) while its
/// feedback queue filled blocked both sides of the cycle on their full queues: the pinger of
/// `tests/graphs/pipeline.yml` sent pings for its source's ticks while the ponger, blocked on
/// the pinger's full `pong` queue, could take no more pings (5 hangs in 150 runs under load).
///
/// An iceoryx2 input holds at most one sample (its queue behind it keeps the producer's back
/// pressure, and a subscriber may borrow only a few samples); a Zenoh input's frames, which
/// arrive on one channel for all inputs, are sorted into a queue per input.
struct Inbox {
    held: Vec<std::collections::VecDeque<(u64, Held)>>,
    /// Per input: whether it is in a cycle with this node (taken first).
    feedback: Vec<bool>,
}

impl Inbox {
    fn new(feedback: Vec<bool>) -> Inbox {
        Inbox { held: (0..feedback.len()).map(|_| std::collections::VecDeque::new()).collect(), feedback }
    }

    /// Receives what has arrived: the head of each iceoryx2 input that holds none, and every
    /// Zenoh frame waiting on the channel.
    fn fill(&mut self, ports: &mut NodePorts) -> Result<()> {
        for (idx, input) in ports.inputs.iter().enumerate() {
            let InSource::Ice(sub) = &input.source else { continue };
            if input.closed || !self.held[idx].is_empty() {
                continue;
            }
            let sample = sub.receive().map_err(|e| anyhow!("receive on `{}`: {e:?}", input.name))?;
            if let Some(sample) = sample {
                let held = Held::Ice(sample);
                self.held[idx].push_back((publish_time_of(held.bytes()), held));
            }
        }
        while let Ok((idx, bytes)) = ports.zenoh_rx.try_recv() {
            let held = Held::Zenoh(bytes);
            self.held[idx].push_back((publish_time_of(held.bytes()), held));
        }
        Ok(())
    }

    /// The held frame to hand on: feedback first, then the one published first.
    fn take_earliest(&mut self) -> Option<(usize, Held)> {
        let idx = (0..self.held.len())
            .filter_map(|i| self.held[i].front().map(|(t, _)| (!self.feedback[i], *t, i)))
            .min()
            .map(|(_, _, i)| i)?;
        self.held[idx].pop_front().map(|(_, frame)| (idx, frame))
    }
}

/// A frame's publish time; 0 for a frame too short or malformed to say (handed on first, so its
/// error is reported at once by [`handle_frame`]).
fn publish_time_of(frame: &[u8]) -> u64 {
    FrameHeader::parse(frame).map_or(0, |(header, _)| header.publish_time_ns)
}

/// Hands one frame to the operator. Returns its flow and whether the frame ended the input.
fn handle_frame(
    op: &mut dyn Operator,
    node_id: &str,
    seed: u64,
    outputs: &mut std::collections::BTreeMap<String, OutPort>,
    name: &str,
    frame: &[u8],
) -> Result<(Flow, bool)> {
    let (header, body): (FrameHeader, &[u8]) =
        FrameHeader::parse(frame).with_context(|| format!("input `{name}`: bad frame"))?;
    let mut outputs = PortOutputs { outputs };
    let mut ctx = Context::new(node_id, seed, &mut outputs);
    if header.is_end_of_stream() {
        return Ok((op.on_input_closed(name, &mut ctx)?, true));
    }
    Ok((op.on_input(Received { input: name, header, body }, &mut ctx)?, false))
}

#[cfg(test)]
mod tests {
    use super::*;
    use dataflow_api::frame::encode_frame;

    fn frame(publish_time_ns: u64) -> Held {
        Held::Zenoh(encode_frame(&FrameHeader { kind: 1, flags: 0, seq: 0, publish_time_ns }, b"x"))
    }

    fn push(inbox: &mut Inbox, input: usize, held: Held) {
        inbox.held[input].push_back((publish_time_of(held.bytes()), held));
    }

    /// Earliest publish time first across inputs; each input's own frames keep their order; a
    /// tie goes to the input declared first; a malformed frame goes first (its error at once).
    #[test]
    fn the_inbox_hands_on_frames_in_publish_order_across_inputs() {
        let mut inbox = Inbox::new(vec![false; 3]);
        push(&mut inbox, 0, frame(30));
        push(&mut inbox, 0, frame(10)); // behind 30 on its own input: stays behind it
        push(&mut inbox, 1, frame(20));
        push(&mut inbox, 1, frame(30));
        push(&mut inbox, 2, Held::Zenoh(b"bad".to_vec()));
        let order: Vec<(usize, u64)> =
            std::iter::from_fn(|| inbox.take_earliest()).map(|(i, f)| (i, publish_time_of(f.bytes()))).collect();
        assert_eq!(order, [(2, 0), (1, 20), (0, 30), (0, 10), (1, 30)]);
        assert!(inbox.take_earliest().is_none());
        // An input in a cycle with the node (feedback) goes first, whatever its publish time.
        let mut inbox = Inbox::new(vec![false, true]);
        push(&mut inbox, 0, frame(10));
        push(&mut inbox, 1, frame(50));
        let order: Vec<(usize, u64)> =
            std::iter::from_fn(|| inbox.take_earliest()).map(|(i, f)| (i, publish_time_of(f.bytes()))).collect();
        assert_eq!(order, [(1, 50), (0, 10)]);
    }
}
