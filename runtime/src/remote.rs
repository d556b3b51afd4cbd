//! Several machines: the daemon that runs one machine's nodes (`dataflow daemon`), and the
//! coordinator's link to it (used by the supervisor of `dataflow run`).
//!
//! **Topology.** Every daemon is a Zenoh router. Its own nodes connect to it on loopback; it
//! listens on the endpoints it is given (`--listen`) and connects to others (`--connect`). The
//! coordinator (`dataflow run`) is a router too and reaches each daemon through the graph's
//! `zenoh: connect:` endpoints (or `run --connect`). Frames between machines are the same wire
//! frames as on one machine, on the same keys (`<namespace>/<node>/<output>`), routed by Zenoh.
//!
//! **Protocol** (JSON payloads, keys under [`CTL`]):
//! - `dataflow-ctl/daemon/<machine>/hello` (query): the daemon answers with [`Hello`]: its
//!   name, version and clock. The coordinator asks until a daemon answers or `--ready-timeout`
//!   runs out, and estimates the clock offset from the round trip.
//! - `dataflow-ctl/daemon/<machine>/run` (query): a [`RunRequest`] (the resolved plan: the graph
//!   file stays on the coordinator); the daemon runs the build steps of its nodes, starts them
//!   and answers [`RunReply`].
//! - `dataflow-ctl/run/<run>/<machine>/cmd` (coordinator -> daemon): [`Cmd`], the control lines
//!   of the start barrier and the stop, releases, kills, and a heartbeat every
//!   [`HEARTBEAT`].
//! - `dataflow-ctl/run/<run>/<machine>/event` (daemon -> coordinator): [`Event`], the nodes'
//!   control lines, their stdout and stderr, their exits, and the daemon's heartbeat.
//!
//! **Failures.** Either side that has not heard the other's heartbeat for the loss timeout
//! (default [`DEFAULT_LOSS_TIMEOUT`]) gives up: the coordinator stops the graph naming the
//! machine and the nodes it ran; the daemon stops its nodes (stop, then kill after the grace)
//! and waits for the next run. A daemon's nodes die with it (`PR_SET_PDEATHSIG`), so killing a
//! daemon leaves nothing running.
//!
//! **Clocks.** Each machine stamps its frames with its own clock. The coordinator measures each
//! daemon's offset at the hello (the midpoint of the query's round trip, NTP's estimate; its
//! error is at most half the round trip, which is recorded beside it) and the recorder writes
//! remote frames with `log_time = publish_time - offset`, so every log time of a recording is on
//! the coordinator's clock; `publish_time` stays the producer's own.

use std::collections::{BTreeMap, VecDeque};
use std::io::{BufRead, BufReader, Write};
use std::path::PathBuf;
use std::process::{Child, ChildStdin};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result, anyhow, bail};
use serde::{Deserialize, Serialize};
use zenoh::Wait;

use crate::node::ControlLine;
use crate::plan::Plan;
use crate::transport;

/// The root of the control keys.
pub const CTL: &str = "dataflow-ctl";
/// How often both sides send a heartbeat.
pub const HEARTBEAT: Duration = Duration::from_millis(200);
/// How long without a heartbeat before a side gives the other up.
pub const DEFAULT_LOSS_TIMEOUT: Duration = Duration::from_secs(2);

pub fn daemon_key(machine: &str, what: &str) -> String {
    format!("{CTL}/daemon/{machine}/{what}")
}

pub fn run_key(run_id: &str, machine: &str, what: &str) -> String {
    format!("{CTL}/run/{run_id}/{machine}/{what}")
}

/// Whether a machine name can be a Zenoh key chunk and a log prefix: letters, digits, `-`, `_`.
pub fn valid_machine_name(name: &str) -> bool {
    !name.is_empty() && name.len() <= 64 && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
}

/// A daemon's answer to `hello`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Hello {
    pub machine: String,
    pub version: String,
    /// The daemon's clock, nanoseconds since the unix epoch.
    pub now_ns: u64,
    /// The run it is busy with, if any.
    pub busy_with: Option<String>,
}

/// What the coordinator asks a daemon to run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunRequest {
    pub run_id: String,
    pub plan: Plan,
    pub seed: u64,
    pub rebuild: bool,
    pub loss_timeout_ms: u64,
    pub stop_grace_ms: u64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(tag = "reply", rename_all = "snake_case")]
pub enum RunReply {
    Started { nodes: Vec<String> },
    Refused { reason: String },
}

/// Coordinator -> daemon.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(tag = "cmd", rename_all = "snake_case")]
pub enum Cmd {
    /// A control line (`connect`, `start`, `stop`) for one node's stdin.
    Control {
        node: String,
        line: String,
    },
    /// Close the node's stdin (the release).
    Release {
        node: String,
    },
    Kill {
        node: String,
    },
    Heartbeat,
    /// The run is over on the coordinator: end what is left.
    End,
}

/// Daemon -> coordinator.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Event {
    Ready {
        node: String,
    },
    Connected {
        node: String,
    },
    Finished {
        node: String,
    },
    Stdout {
        node: String,
        line: String,
    },
    Stderr {
        node: String,
        line: String,
    },
    /// A running built-in node's status line (the stall detector's).
    Status {
        node: String,
        status: crate::node::NodeStatus,
    },
    Exited {
        node: String,
        success: bool,
        how: String,
    },
    Heartbeat,
}

/// How a node process ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Exit {
    pub success: bool,
    /// "exited with code 1", "was killed by signal 9", ...
    pub how: String,
}

impl Exit {
    pub fn of(status: std::process::ExitStatus) -> Exit {
        use std::os::unix::process::ExitStatusExt;
        let how = match (status.code(), status.signal()) {
            (Some(c), _) => format!("exited with code {c}"),
            (None, Some(s)) => format!("was killed by signal {s}"),
            _ => format!("{status}"),
        };
        Exit { success: status.success(), how }
    }
}

fn put_json(session: &zenoh::Session, key: &str, value: &impl Serialize) {
    if let Ok(bytes) = serde_json::to_vec(value) {
        let _ = session.put(key.to_string(), bytes).wait();
    }
}

// ------------------------------------------------------------------ coordinator side

/// What the coordinator knows of one node that a daemon runs (shared with the event thread).
#[derive(Default)]
pub struct RemoteNode {
    pub finished: AtomicBool,
    pub exit: Mutex<Option<Exit>>,
    pub stderr_tail: Mutex<VecDeque<String>>,
}

/// The coordinator's link to one daemon for one run.
pub struct MachineLink {
    pub machine: String,
    pub run_id: String,
    session: zenoh::Session,
    last_heard: Arc<Mutex<Instant>>,
    /// The daemon's clock minus ours (ns), and the bound of that estimate's error.
    pub clock_offset_ns: i64,
    pub clock_uncertainty_ns: u64,
    _events: zenoh::pubsub::Subscriber<()>,
}

/// The events a link forwards to the supervisor: (node index, what).
pub enum LinkEvent {
    Ready(usize),
    Connected(usize),
    Stdout(usize, String),
    Stderr(usize, String),
    Status(usize, crate::node::NodeStatus),
}

impl MachineLink {
    /// Says hello to `machine`'s daemon (asking until `timeout`), then subscribes to its
    /// events for `run_id`. `nodes`: the supervisor's index and shared state of each node the
    /// daemon will run.
    pub fn connect(
        session: &zenoh::Session,
        machine: &str,
        run_id: &str,
        nodes: BTreeMap<String, (usize, Arc<RemoteNode>)>,
        events: mpsc::Sender<LinkEvent>,
        timeout: Duration,
    ) -> Result<MachineLink> {
        let deadline = Instant::now() + timeout;
        let key = daemon_key(machine, "hello");
        // A daemon still busy with the run before (its nodes stopping) is asked again until
        // the timeout: back-to-back runs must not fail on the previous run's tail.
        let mut busy_with: Option<String> = None;
        let (hello, offset, uncertainty) = loop {
            let t0 = transport::now_ns();
            let replies = session
                .get(key.clone())
                .timeout(Duration::from_millis(500))
                .wait()
                .map_err(|e| anyhow!("zenoh get {key}: {e}"))?;
            let mut answer = None;
            while let Ok(reply) = replies.recv() {
                if let Ok(sample) = reply.result() {
                    let t1 = transport::now_ns();
                    let hello: Hello = serde_json::from_slice(&sample.payload().to_bytes())
                        .with_context(|| format!("machine `{machine}`: unreadable hello"))?;
                    let mid = t0 / 2 + t1 / 2;
                    answer = Some((hello.clone(), hello.now_ns as i64 - mid as i64, (t1 - t0) / 2));
                    break;
                }
            }
            match answer {
                Some((hello, ..)) if hello.machine != machine => {
                    bail!("the daemon asked for machine `{machine}` says it is `{}`", hello.machine)
                }
                Some((hello, ..)) if hello.busy_with.is_some() => busy_with = hello.busy_with,
                Some(a) => break a,
                None => {}
            }
            if Instant::now() > deadline {
                if let Some(other) = busy_with {
                    bail!("the daemon of machine `{machine}` was still busy with run `{other}` after {timeout:?}");
                }
                bail!(
                    "no daemon of machine `{machine}` answered within {timeout:?} (start `dataflow daemon --machine \
                     {machine}` there, and give the coordinator an endpoint that reaches it: the graph's `zenoh: connect:` \
                     or `run --connect`; a daemon started with `--auth` refuses a coordinator without the same \
                     credentials, `run --auth FILE`)"
                );
            }
            std::thread::sleep(Duration::from_millis(100));
        };
        debug_assert!(hello.busy_with.is_none() && hello.machine == machine);
        let last_heard = Arc::new(Mutex::new(Instant::now()));
        let heard = last_heard.clone();
        let sub = session
            .declare_subscriber(run_key(run_id, machine, "event"))
            .callback(move |sample| {
                let Ok(ev) = serde_json::from_slice::<Event>(&sample.payload().to_bytes()) else { return };
                *heard.lock().expect("heard lock") = Instant::now();
                let node = |id: &str| nodes.get(id).cloned();
                match ev {
                    Event::Heartbeat => {}
                    Event::Ready { node: id } => {
                        if let Some((i, _)) = node(&id) {
                            let _ = events.send(LinkEvent::Ready(i));
                        }
                    }
                    Event::Connected { node: id } => {
                        if let Some((i, _)) = node(&id) {
                            let _ = events.send(LinkEvent::Connected(i));
                        }
                    }
                    Event::Finished { node: id } => {
                        if let Some((_, n)) = node(&id) {
                            n.finished.store(true, Ordering::SeqCst);
                        }
                    }
                    Event::Stdout { node: id, line } => {
                        if let Some((i, _)) = node(&id) {
                            let _ = events.send(LinkEvent::Stdout(i, line));
                        }
                    }
                    Event::Status { node: id, status } => {
                        if let Some((i, _)) = node(&id) {
                            let _ = events.send(LinkEvent::Status(i, status));
                        }
                    }
                    Event::Stderr { node: id, line } => {
                        if let Some((i, n)) = node(&id) {
                            let mut t = n.stderr_tail.lock().expect("tail lock");
                            if t.len() == crate::supervisor::STDERR_TAIL {
                                t.pop_front();
                            }
                            t.push_back(line.clone());
                            drop(t);
                            let _ = events.send(LinkEvent::Stderr(i, line));
                        }
                    }
                    Event::Exited { node: id, success, how } => {
                        if let Some((_, n)) = node(&id) {
                            *n.exit.lock().expect("exit lock") = Some(Exit { success, how });
                        }
                    }
                }
            })
            .wait()
            .map_err(|e| anyhow!("cannot subscribe to machine `{machine}`'s events: {e}"))?;
        Ok(MachineLink {
            machine: machine.to_string(),
            run_id: run_id.to_string(),
            session: session.clone(),
            last_heard,
            clock_offset_ns: offset,
            clock_uncertainty_ns: uncertainty,
            _events: sub,
        })
    }

    /// Asks the daemon to run its part of `request`'s plan; waits for its answer (build steps
    /// included, up to `timeout`).
    pub fn start(&self, request: &RunRequest, timeout: Duration) -> Result<Vec<String>> {
        let key = daemon_key(&self.machine, "run");
        let replies = self
            .session
            .get(key.clone())
            .payload(serde_json::to_vec(request)?)
            .timeout(timeout)
            .wait()
            .map_err(|e| anyhow!("zenoh get {key}: {e}"))?;
        *self.last_heard.lock().expect("heard lock") = Instant::now();
        match replies.recv() {
            Ok(reply) => match reply.result() {
                Ok(sample) => match serde_json::from_slice::<RunReply>(&sample.payload().to_bytes())? {
                    RunReply::Started { nodes } => {
                        *self.last_heard.lock().expect("heard lock") = Instant::now();
                        Ok(nodes)
                    }
                    RunReply::Refused { reason } => bail!("machine `{}` refused the run: {reason}", self.machine),
                },
                Err(e) => bail!("machine `{}` could not start the run: {:?}", self.machine, e.payload().to_bytes()),
            },
            Err(_) => bail!("machine `{}` did not answer the run request within {timeout:?}", self.machine),
        }
    }

    pub fn send(&self, cmd: &Cmd) {
        put_json(&self.session, &run_key(&self.run_id, &self.machine, "cmd"), cmd);
    }

    pub fn silent_for(&self) -> Duration {
        self.last_heard.lock().expect("heard lock").elapsed()
    }
}

// ------------------------------------------------------------------ daemon side

/// Options of `dataflow daemon`.
#[derive(Debug, Clone)]
pub struct DaemonOptions {
    pub machine: String,
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    /// Where the graph's relative paths resolve on this machine (default: the coordinator's
    /// graph folder, which must then exist here too).
    pub dir: Option<PathBuf>,
    /// Print the nodes' logs here too.
    pub echo_logs: bool,
    /// Serve this many runs, then exit (tests); `None`: forever.
    pub runs: Option<usize>,
    /// User/password authentication of every Zenoh link (`daemon --auth FILE`).
    pub auth: Option<transport::ZenohAuth>,
}

struct DaemonNode {
    id: String,
    child: Child,
    stdin: Option<ChildStdin>,
    exited: bool,
}

/// Runs the daemon until it is killed (or has served `opts.runs` runs).
pub fn run_daemon(opts: &DaemonOptions) -> Result<()> {
    if !valid_machine_name(&opts.machine) {
        bail!("machine name `{}`: expected letters, digits, `-` or `_`", opts.machine);
    }
    for ep in &opts.listen {
        transport::check_listen_endpoint(ep)?;
    }
    // Its own nodes reach it on loopback.
    let local = format!("tcp/127.0.0.1:{}", transport::free_loopback_port()?);
    let mut listen = vec![local.clone()];
    listen.extend(opts.listen.iter().cloned());
    let session = transport::zenoh_open(transport::zenoh_router_config(&listen, &opts.connect, opts.auth.as_ref())?)?;
    let busy: Arc<Mutex<Option<String>>> = Arc::new(Mutex::new(None));
    let (run_tx, run_rx) = mpsc::channel::<(RunRequest, mpsc::Sender<RunReply>)>();

    let (machine, busy_h) = (opts.machine.clone(), busy.clone());
    let _hello = session
        .declare_queryable(daemon_key(&opts.machine, "hello"))
        .callback(move |query| {
            let hello = Hello {
                machine: machine.clone(),
                version: env!("CARGO_PKG_VERSION").to_string(),
                now_ns: transport::now_ns(),
                busy_with: busy_h.lock().expect("busy lock").clone(),
            };
            if let Ok(bytes) = serde_json::to_vec(&hello) {
                let _ = query.reply(query.key_expr().clone(), bytes).wait();
            }
        })
        .wait()
        .map_err(|e| anyhow!("cannot declare the hello queryable: {e}"))?;
    let busy_r = busy.clone();
    let _run = session
        .declare_queryable(daemon_key(&opts.machine, "run"))
        .callback(move |query| {
            let reply = match query.payload().map(|p| serde_json::from_slice::<RunRequest>(&p.to_bytes())) {
                None => RunReply::Refused { reason: "a run request without a payload".into() },
                Some(Err(e)) => RunReply::Refused { reason: format!("unreadable run request: {e}") },
                Some(Ok(request)) => {
                    let current = busy_r.lock().expect("busy lock").clone();
                    match current {
                        Some(other) => RunReply::Refused { reason: format!("busy with run `{other}`") },
                        None => {
                            // The run loop answers once the nodes are started (or could not be).
                            let (tx, rx) = mpsc::channel();
                            let _ = run_tx.send((request, tx));
                            rx.recv().unwrap_or(RunReply::Refused { reason: "the daemon is stopping".into() })
                        }
                    }
                }
            };
            if let Ok(bytes) = serde_json::to_vec(&reply) {
                let _ = query.reply(query.key_expr().clone(), bytes).wait();
            }
        })
        .wait()
        .map_err(|e| anyhow!("cannot declare the run queryable: {e}"))?;
    eprintln!(
        "dataflow daemon: machine `{}` ready (nodes connect on {local}; listening on {:?}; connecting to {:?}; {})",
        opts.machine,
        opts.listen,
        opts.connect,
        match &opts.auth {
            Some(a) => format!("user/password authentication from {}", a.file.display()),
            None => "no authentication".to_string(),
        }
    );

    let removed = crate::supervisor::remove_stale_run_dirs(&std::env::temp_dir(), Some(&opts.machine));
    if removed > 0 {
        eprintln!("dataflow daemon: removed the temporary folders of {removed} earlier run(s) of this machine");
    }
    let mut served = 0;
    while opts.runs.is_none_or(|n| served < n) {
        let Ok((request, answer)) = run_rx.recv() else { break };
        *busy.lock().expect("busy lock") = Some(request.run_id.clone());
        let outcome = serve_run(&session, opts, &local, request, answer);
        *busy.lock().expect("busy lock") = None;
        served += 1;
        match outcome {
            Ok(summary) => eprintln!("dataflow daemon: {summary}"),
            Err(e) => eprintln!("dataflow daemon: run failed: {e:#}"),
        }
    }
    Ok(())
}

/// One run on this machine: build, start the nodes, relay control and events until the
/// coordinator ends the run or is lost.
fn serve_run(
    session: &zenoh::Session,
    opts: &DaemonOptions,
    local_endpoint: &str,
    request: RunRequest,
    answer: mpsc::Sender<RunReply>,
) -> Result<String> {
    let machine = opts.machine.as_str();
    let run_id = request.run_id.clone();
    let refuse = |reason: String| {
        let _ = answer.send(RunReply::Refused { reason: reason.clone() });
        anyhow!("{reason}")
    };
    let mut plan = request.plan.clone();
    let dir = opts.dir.clone().unwrap_or_else(|| plan.base_dir.clone());
    if !dir.is_dir() {
        return Err(refuse(format!(
            "the graph's folder {} does not exist on machine `{machine}` (start the daemon with --dir)",
            dir.display()
        )));
    }
    plan.base_dir = dir;
    let mine: Vec<usize> = (0..plan.nodes.len()).filter(|&i| plan.nodes[i].machine == machine).collect();
    let mut builds = plan.clone();
    builds.nodes.retain(|n| n.machine == machine);
    if let Err(e) = crate::supervisor::run_builds(&builds, request.rebuild) {
        return Err(refuse(format!("{e:#}")));
    }
    if let Ok((cleaned, _, _)) = transport::cleanup_stale_iceoryx2()
        && cleaned > 0
    {
        eprintln!("dataflow daemon: removed stale iceoryx2 resources of {cleaned} dead process(es)");
    }
    let run_dir = std::env::temp_dir().join(format!("dataflow-{run_id}-{machine}"));
    std::fs::create_dir_all(&run_dir)?;
    let plan_path = run_dir.join("plan.json");
    std::fs::write(&plan_path, serde_json::to_vec_pretty(&plan)?)?;

    let event_key = run_key(&run_id, machine, "event");
    let (cmd_tx, cmd_rx) = mpsc::channel::<Cmd>();
    let coordinator_heard = Arc::new(Mutex::new(Instant::now()));
    let heard = coordinator_heard.clone();
    let _cmds = session
        .declare_subscriber(run_key(&run_id, machine, "cmd"))
        .callback(move |sample| {
            if let Ok(cmd) = serde_json::from_slice::<Cmd>(&sample.payload().to_bytes()) {
                *heard.lock().expect("heard lock") = Instant::now();
                let _ = cmd_tx.send(cmd);
            }
        })
        .wait()
        .map_err(|e| anyhow!("cannot subscribe to the run's commands: {e}"))?;

    let mut nodes: Vec<DaemonNode> = Vec::new();
    for &i in &mine {
        let node = &plan.nodes[i];
        let spawned = crate::supervisor::node_command(
            &plan_path,
            &plan,
            node,
            &run_id,
            request.seed,
            &[local_endpoint.to_string()],
            opts.auth.as_ref(),
        )
        .and_then(|mut c| c.spawn().with_context(|| format!("node `{}`: cannot start", node.id)));
        let mut child = match spawned {
            Ok(c) => c,
            Err(e) => {
                for n in &mut nodes {
                    let _ = n.child.kill();
                    let _ = n.child.wait();
                }
                let _ = std::fs::remove_dir_all(&run_dir);
                return Err(refuse(format!("{e:#}")));
            }
        };
        let stdout = child.stdout.take().expect("piped");
        let stderr = child.stderr.take().expect("piped");
        let (s, key, id) = (session.clone(), event_key.clone(), node.id.clone());
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                let node = id.clone();
                let ev = match ControlLine::parse(&line) {
                    Some(ControlLine::Ready) => Event::Ready { node },
                    Some(ControlLine::Connected) => Event::Connected { node },
                    Some(ControlLine::Finished) => Event::Finished { node },
                    Some(ControlLine::Status(status)) => Event::Status { node, status },
                    None => Event::Stdout { node, line },
                };
                put_json(&s, &key, &ev);
            }
        });
        let (s, key, id, echo) = (session.clone(), event_key.clone(), node.id.clone(), opts.echo_logs);
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if echo {
                    eprintln!("[{id}] {line}");
                }
                put_json(&s, &key, &Event::Stderr { node: id.clone(), line });
            }
        });
        let stdin = child.stdin.take();
        nodes.push(DaemonNode { id: node.id.clone(), child, stdin, exited: false });
    }
    let _ = answer.send(RunReply::Started { nodes: nodes.iter().map(|n| n.id.clone()).collect() });
    eprintln!("dataflow daemon: run `{run_id}`: started {} node(s)", nodes.len());

    let loss = Duration::from_millis(request.loss_timeout_ms);
    let grace = Duration::from_millis(request.stop_grace_ms);
    let mut last_beat = Instant::now() - HEARTBEAT;
    let summary = 'run: loop {
        while let Ok(cmd) = cmd_rx.try_recv() {
            match cmd {
                Cmd::Heartbeat => {}
                Cmd::Control { node, line } => {
                    if let Some(n) = nodes.iter_mut().find(|n| n.id == node)
                        && let Some(stdin) = n.stdin.as_mut()
                    {
                        let _ = writeln!(stdin, "{line}");
                        let _ = stdin.flush();
                    }
                }
                Cmd::Release { node } => {
                    if let Some(n) = nodes.iter_mut().find(|n| n.id == node) {
                        n.stdin = None;
                    }
                }
                Cmd::Kill { node } => {
                    if let Some(n) = nodes.iter_mut().find(|n| n.id == node) {
                        let _ = n.child.kill();
                    }
                }
                Cmd::End => {
                    // The coordinator has released every node it knows of; whatever is left
                    // here (a node that missed its release, one that hangs) ends now, not
                    // after the loss timeout.
                    let left = nodes
                        .iter_mut()
                        .map(|n| !n.exited && n.child.try_wait().ok().flatten().is_none())
                        .filter(|&running| running)
                        .count();
                    stop_local(&mut nodes, grace);
                    break 'run format!(
                        "run `{run_id}`: ended by the coordinator ({left} node(s) still running were stopped)"
                    );
                }
            }
        }
        for n in nodes.iter_mut().filter(|n| !n.exited) {
            if let Ok(Some(status)) = n.child.try_wait() {
                n.exited = true;
                let exit = Exit::of(status);
                put_json(
                    session,
                    &event_key,
                    &Event::Exited { node: n.id.clone(), success: exit.success, how: exit.how },
                );
            }
        }
        if nodes.iter().all(|n| n.exited) {
            break format!("run `{run_id}`: every node of machine `{machine}` has exited");
        }
        if coordinator_heard.lock().expect("heard lock").elapsed() > loss {
            eprintln!(
                "dataflow daemon: run `{run_id}`: the coordinator has not been heard for {loss:?}; stopping this \
                 machine's nodes"
            );
            stop_local(&mut nodes, grace);
            break format!("run `{run_id}`: abandoned (coordinator lost); every node stopped");
        }
        if last_beat.elapsed() >= HEARTBEAT {
            put_json(session, &event_key, &Event::Heartbeat);
            last_beat = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    // The last exits may still be on their way: a moment for Zenoh to flush them.
    std::thread::sleep(Duration::from_millis(100));
    let _ = std::fs::remove_dir_all(&run_dir);
    Ok(summary)
}

/// Stops a lost run's nodes: `stop`, then the release, then SIGKILL after `grace`.
fn stop_local(nodes: &mut [DaemonNode], grace: Duration) {
    for n in nodes.iter_mut().filter(|n| !n.exited) {
        if let Some(stdin) = n.stdin.as_mut() {
            let _ = writeln!(stdin, "stop");
            let _ = stdin.flush();
        }
    }
    std::thread::sleep(grace.min(Duration::from_millis(500)));
    for n in nodes.iter_mut() {
        n.stdin = None;
    }
    let deadline = Instant::now() + grace;
    while Instant::now() < deadline
        && nodes.iter_mut().any(|n| !n.exited && n.child.try_wait().ok().flatten().is_none())
    {
        std::thread::sleep(Duration::from_millis(10));
    }
    for n in nodes.iter_mut() {
        if n.child.try_wait().ok().flatten().is_none() {
            let _ = n.child.kill();
        }
        let _ = n.child.wait();
        n.exited = true;
    }
}
