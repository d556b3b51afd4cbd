//! The supervisor (`dataflow run`): one OS process per node, logs prefixed by node id, a start
//! barrier so no frame is published before every subscriber exists, graceful stop on Ctrl-C /
//! SIGTERM, and a failing node stops the graph, is named with the tail of its stderr, and makes
//! the exit code non-zero. The recording is finalised in every case.
//!
//! A graph ends when its nodes have finished: sources finish by themselves, the others when
//! their inputs end (end-of-stream frames propagate along the edges; in a cycle, one member
//! decides, see `dataflow_api::operator`). A finished built-in node stays alive, holding its
//! shared memory, until every node has finished and the recorder has drained; then the
//! supervisor releases them all (closes their stdin). See `crate::node` for why.

use std::collections::{BTreeMap, VecDeque};
use std::io::{BufRead, BufReader, Write};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result, bail};
use sha2::Digest;

use crate::node::ControlLine;
use crate::plan::{NodeKind, Plan, PlanNode};
use crate::record::{self, RecordStats, Recorder};
use crate::remote::{self, Cmd, Exit, LinkEvent, MachineLink, RemoteNode};
use crate::transport;

/// The last signal received (SIGINT / SIGTERM), 0 if none.
static SIGNAL: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_signal(sig: libc::c_int) {
    SIGNAL.store(sig, Ordering::SeqCst);
}

fn install_signal_handlers() {
    // SAFETY: the handler only stores into an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
    }
}

/// The machine of a node without `deploy:`: the one `dataflow run` runs on.
pub const LOCAL_MACHINE: &str = "local";

/// Options of `dataflow run`.
#[derive(Debug, Clone)]
pub struct RunOptions {
    pub record: Option<PathBuf>,
    /// Serve the run's channels live over the Foxglove WebSocket protocol on this address
    /// (`run --view`; `crate::live`).
    pub view: Option<std::net::SocketAddr>,
    /// Start the nodes only once a viewer has subscribed to the live view (`run --view-wait`).
    pub view_wait: bool,
    pub seed: u64,
    /// How long nodes may take to open their ports and report ready.
    pub ready_timeout: Duration,
    /// How long a stopped node may take to exit before it is killed.
    pub stop_grace: Duration,
    /// Run the nodes' `build:` steps even if cached.
    pub rebuild: bool,
    /// Print node logs (tests silence them).
    pub echo_logs: bool,
    /// Stop the graph if it has not ended this long after `start` (`None`: no limit).
    pub timeout: Option<Duration>,
    /// Stop the graph, naming who waits on what, if nothing moves on any edge for this long
    /// while nodes wait on inputs (`None`: never). See [`StallWatch`].
    pub stall_timeout: Option<Duration>,
    /// The machine this coordinator is (`deploy.machine` of the nodes it runs itself); nodes
    /// of every other machine go to that machine's daemon (`crate::remote`).
    pub machine: String,
    /// Zenoh endpoints to connect to beside the graph's `zenoh: connect:` (the daemons).
    pub connect: Vec<String>,
    /// How long a daemon may go unheard before its machine counts as lost.
    pub loss_timeout: Duration,
    /// User/password authentication of every Zenoh link of the run (`run --auth FILE`).
    pub auth: Option<transport::ZenohAuth>,
    /// The graph file given to `run` and its `--set` overrides, stored in the recording (with
    /// the seed and the resolved plan) so that it says how it was made.
    pub graph: Option<PathBuf>,
    pub overrides: Vec<String>,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            record: None,
            view: None,
            view_wait: false,
            seed: 0,
            ready_timeout: Duration::from_secs(120),
            stop_grace: Duration::from_secs(5),
            rebuild: false,
            echo_logs: true,
            timeout: None,
            stall_timeout: Some(DEFAULT_STALL_TIMEOUT),
            machine: LOCAL_MACHINE.to_string(),
            connect: Vec::new(),
            loss_timeout: remote::DEFAULT_LOSS_TIMEOUT,
            auth: None,
            graph: None,
            overrides: Vec::new(),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Ready,
    Connected,
}

/// The stall detector's default time: far above the longest quiet spell of a healthy run here
/// (a validation of a few seconds, a VLM answer within its own timeout keeps the node busy).
pub const DEFAULT_STALL_TIMEOUT: Duration = Duration::from_secs(30);

/// The stall detector. Built-in nodes print their status every second (frames received per
/// input, whether they are in their operator's code); the graph has stalled when no count has
/// changed and no node has been busy for the stall time while some node waits on inputs. A
/// node blocked sending into a full queue is in its operator's code, so a slow consumer is not
/// a stall; external programs report nothing, and their edges are seen at the built-in end.
struct StallWatch {
    last: Vec<Option<crate::node::NodeStatus>>,
    last_move: Instant,
}

impl StallWatch {
    fn new(nodes: usize) -> StallWatch {
        StallWatch { last: vec![None; nodes], last_move: Instant::now() }
    }

    fn on_status(&mut self, i: usize, status: crate::node::NodeStatus) {
        let moved = match &self.last[i] {
            Some(prev) => prev.received != status.received,
            None => status.received.iter().any(|(_, n)| *n > 0),
        };
        if moved || status.busy {
            self.last_move = Instant::now();
        }
        self.last[i] = Some(status);
    }

    /// The run's end if it has stalled for `limit`.
    fn stalled(&self, limit: Duration, nodes: &[Running]) -> Option<RunEnd> {
        if self.last_move.elapsed() < limit {
            return None;
        }
        let mut waiting = Vec::new();
        for (n, status) in nodes.iter().zip(&self.last).filter(|(n, _)| !n.done()) {
            match status {
                Some(s) if s.source || s.busy => {}
                Some(s) => {
                    let silent: Vec<&str> =
                        s.received.iter().filter(|(_, c)| *c == 0).map(|(n, _)| n.as_str()).collect();
                    let heard: Vec<String> =
                        s.received.iter().filter(|(_, c)| *c > 0).map(|(n, c)| format!("{n} {c}")).collect();
                    let so_far =
                        if heard.is_empty() { String::new() } else { format!("; frames so far: {}", heard.join(", ")) };
                    waiting.push(if silent.is_empty() {
                        format!("`{}`: waits for more{so_far}", n.id)
                    } else {
                        format!("`{}`: has not heard from {}{so_far}", n.id, silent.join(", "))
                    });
                }
                None => {}
            }
        }
        if waiting.is_empty() {
            return None;
        }
        let quiet: Vec<String> = nodes
            .iter()
            .zip(&self.last)
            .filter(|(n, s)| !n.done() && s.as_ref().is_none_or(|s| s.source))
            .map(|(n, s)| {
                format!("`{}`{}", n.id, if s.is_some() { " (a source)" } else { " (no status: an external program)" })
            })
            .collect();
        if !quiet.is_empty() {
            waiting.push(format!("not waiting, and silent: {}", quiet.join(", ")));
        }
        Some(RunEnd::Stalled { after: self.last_move.elapsed(), waiting })
    }
}

/// How a run ended.
#[derive(Debug)]
pub enum RunEnd {
    /// Every node finished by itself.
    Completed,
    /// A node failed; its id, how, and the tail of its stderr; its machine if a daemon ran it.
    NodeFailed { node: String, status: String, stderr_tail: Vec<String>, machine: Option<String> },
    /// A daemon went silent (killed, or the link to it is down): its machine, how long it had
    /// been silent, and the nodes it was running that had not finished.
    MachineLost { machine: String, silent_for: Duration, nodes: Vec<String> },
    /// SIGINT / SIGTERM.
    Interrupted { signal: i32 },
    /// Still running when `RunOptions::timeout` ran out; the nodes that had not finished.
    TimedOut { after: Duration, running: Vec<String> },
    /// Nothing moved on any edge for `after` while nodes waited on inputs
    /// (`RunOptions::stall_timeout`); each waiting node and what it waits on.
    Stalled { after: Duration, waiting: Vec<String> },
}

/// What a run produced.
#[derive(Debug)]
pub struct RunReport {
    pub end: RunEnd,
    pub recording: Option<(PathBuf, RecordStats)>,
}

impl RunReport {
    pub fn exit_code(&self) -> i32 {
        match self.end {
            RunEnd::Completed => 0,
            RunEnd::NodeFailed { .. } | RunEnd::MachineLost { .. } | RunEnd::Stalled { .. } => 1,
            RunEnd::Interrupted { signal } => 128 + signal,
            // As timeout(1).
            RunEnd::TimedOut { .. } => 124,
        }
    }
}

enum Event {
    Ready(usize),
    Connected(usize),
    /// A running built-in node's status (local or remote).
    Status(usize, crate::node::NodeStatus),
    Output(usize, String),
    /// A remote node's stderr line (local nodes' lines are printed by their reader).
    Stderr(usize, String),
}

/// Where a node's process is.
enum Proc {
    /// A child of this process.
    Local { child: Child, stdin: Option<ChildStdin> },
    /// A child of a daemon (`links[link]`), known through its events.
    Remote { link: usize, state: Arc<RemoteNode> },
}

struct Running {
    id: String,
    proc: Proc,
    stderr_tail: Arc<Mutex<VecDeque<String>>>,
    /// Set by the stdout reader when the node prints `FINISHED_LINE`.
    finished: Arc<AtomicBool>,
    exited: Option<Exit>,
}

impl Running {
    /// Done with its work: finished and waiting for the release, or gone.
    fn done(&self) -> bool {
        self.exited.is_some() || self.finished.load(Ordering::SeqCst)
    }

    fn machine<'a>(&self, links: &'a [MachineLink]) -> Option<&'a str> {
        match &self.proc {
            Proc::Local { .. } => None,
            Proc::Remote { link, .. } => Some(links[*link].machine.as_str()),
        }
    }

    /// Polls for an exit; records and returns it the first time it is seen.
    fn poll_exit(&mut self) -> Result<Option<Exit>> {
        if self.exited.is_some() {
            return Ok(None);
        }
        let exit = match &mut self.proc {
            Proc::Local { child, .. } => child.try_wait()?.map(Exit::of),
            Proc::Remote { state, .. } => state.exit.lock().expect("exit lock").clone(),
        };
        self.exited = exit.clone();
        Ok(exit)
    }

    fn control(&mut self, links: &[MachineLink], line: &str) {
        match &mut self.proc {
            Proc::Local { stdin: Some(stdin), .. } => {
                let _ = writeln!(stdin, "{line}");
                let _ = stdin.flush();
            }
            Proc::Local { stdin: None, .. } => {}
            Proc::Remote { link, .. } => {
                links[*link].send(&Cmd::Control { node: self.id.clone(), line: line.to_string() })
            }
        }
    }

    /// Closes the node's stdin: a finished node then exits.
    fn release(&mut self, links: &[MachineLink]) {
        match &mut self.proc {
            Proc::Local { stdin, .. } => *stdin = None,
            Proc::Remote { link, .. } => links[*link].send(&Cmd::Release { node: self.id.clone() }),
        }
    }

    fn kill(&mut self, links: &[MachineLink]) {
        match &mut self.proc {
            Proc::Local { child, .. } => {
                let _ = child.kill();
                self.exited = child.wait().ok().map(Exit::of);
            }
            Proc::Remote { link, .. } => {
                links[*link].send(&Cmd::Kill { node: self.id.clone() });
                self.exited = Some(Exit { success: false, how: "was killed by its daemon".into() });
            }
        }
    }

    /// The last lines of the stderr of a node that has exited.
    fn stderr_tail(&self) -> Vec<String> {
        // Let the stderr reader catch the last lines.
        std::thread::sleep(Duration::from_millis(50));
        let tail = match &self.proc {
            Proc::Local { .. } => self.stderr_tail.lock().expect("tail lock").clone(),
            Proc::Remote { state, .. } => state.stderr_tail.lock().expect("tail lock").clone(),
        };
        tail.into_iter().collect()
    }
}

pub(crate) const STDERR_TAIL: usize = 20;

/// Runs the nodes' `build:` steps (cached by the text of the commands).
pub fn run_builds(plan: &Plan, rebuild: bool) -> Result<()> {
    let cache = plan.base_dir.join(".dataflow").join("build");
    for node in &plan.nodes {
        if node.build.is_empty() {
            continue;
        }
        let mut h = sha2::Sha256::new();
        for c in &node.build {
            h.update(c.as_bytes());
            h.update([0]);
        }
        let stamp = cache.join(format!("{:x}", h.finalize()));
        if stamp.exists() && !rebuild {
            continue;
        }
        for command in &node.build {
            eprintln!("[{}] build: {command}", node.id);
            let status = Command::new("sh")
                .arg("-c")
                .arg(command)
                .current_dir(&plan.base_dir)
                .envs(&node.env)
                .status()
                .with_context(|| format!("node `{}`: cannot run build step `{command}`", node.id))?;
            if !status.success() {
                bail!("node `{}`: build step `{command}` failed ({status})", node.id);
            }
        }
        std::fs::create_dir_all(&cache)?;
        std::fs::write(&stamp, node.build.join("\n"))?;
    }
    Ok(())
}

fn unique_run_id() -> String {
    let t = transport::now_ns();
    format!("r{}x{:x}", std::process::id(), t & 0xffff_ffff)
}

/// A run folder's name: `dataflow-r<pid>x<hex>` (the coordinator's, `pid` its process) or
/// `dataflow-r<pid>x<hex>-<machine>` (a daemon's, `pid` the coordinator's, on another machine
/// perhaps). `None` for any other name.
fn parse_run_dir(name: &str) -> Option<(u32, Option<&str>)> {
    let rest = name.strip_prefix("dataflow-r")?;
    let (pid, tail) = rest.split_once('x')?;
    let (hex, machine) = match tail.split_once('-') {
        Some((hex, machine)) => (hex, Some(machine)),
        None => (tail, None),
    };
    (!hex.is_empty() && hex.chars().all(|c| c.is_ascii_hexdigit())).then_some(())?;
    Some((pid.parse().ok()?, machine))
}

/// Removes the run folders in `dir` left by runs that were killed (a run killed with SIGKILL
/// cannot remove its own); returns how many. `daemon: None`: the coordinator's, whose process
/// is gone (a folder whose process id is alive again, reused by another process, is kept: that
/// costs a few kilobytes, removing a live run's plan would break it). `daemon: Some(machine)`:
/// a daemon starting, every folder of its machine (no run of it can be going on yet).
pub(crate) fn remove_stale_run_dirs(dir: &Path, daemon: Option<&str>) -> usize {
    let Ok(entries) = std::fs::read_dir(dir) else { return 0 };
    let mut removed = 0;
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some((pid, machine)) = name.to_str().and_then(parse_run_dir) else { continue };
        let stale = match (daemon, machine) {
            (None, None) => !Path::new("/proc").join(pid.to_string()).exists(),
            (Some(me), Some(machine)) => me == machine,
            _ => false,
        };
        if stale && entry.path().is_dir() && std::fs::remove_dir_all(entry.path()).is_ok() {
            removed += 1;
        }
    }
    removed
}

/// The program a built-in node runs: this one. A daemon runs for days, and when its file is
/// replaced (a rebuild), Linux names the running, now deleted, file `PATH (deleted)`; the
/// program now at PATH is taken then, which is what the rebuild meant (a node of another
/// version refuses a plan it cannot read, with an error).
fn node_binary() -> Result<PathBuf> {
    let exe = std::env::current_exe().context("cannot find the dataflow binary")?;
    if exe.exists() {
        return Ok(exe);
    }
    match replaced_binary(&exe) {
        Some(now) => {
            eprintln!("dataflow: {} was replaced since this process started; nodes run the new one", now.display());
            Ok(now)
        }
        None => bail!("the dataflow binary {} no longer exists", exe.display()),
    }
}

/// `PATH` for a running program's `PATH (deleted)`, if a file is at PATH now.
fn replaced_binary(exe: &Path) -> Option<PathBuf> {
    let now = PathBuf::from(exe.to_str()?.strip_suffix(" (deleted)")?);
    now.is_file().then_some(now)
}

pub(crate) fn node_command(
    plan_path: &Path,
    plan: &Plan,
    node: &PlanNode,
    run_id: &str,
    seed: u64,
    zenoh: &[String],
    auth: Option<&transport::ZenohAuth>,
) -> Result<Command> {
    let mut cmd = match &node.kind {
        NodeKind::Operator { .. } => {
            let mut c = Command::new(node_binary()?);
            c.arg("__node")
                .arg("--plan")
                .arg(plan_path)
                .arg("--run-id")
                .arg(run_id)
                .arg("--node")
                .arg(&node.id)
                .arg("--seed")
                .arg(seed.to_string());
            for z in zenoh {
                c.arg("--zenoh").arg(z);
            }
            c
        }
        NodeKind::External { path, args } => {
            let program = if path.contains('/') && !Path::new(path).is_absolute() {
                plan.base_dir.join(path)
            } else {
                PathBuf::from(path)
            };
            let mut c = Command::new(program);
            c.args(args);
            let inputs: BTreeMap<&str, String> =
                node.inputs.iter().map(|i| (i.name.as_str(), plan.key(&i.producer, &i.output))).collect();
            let outputs: BTreeMap<&str, String> =
                node.outputs.iter().map(|o| (o.name.as_str(), plan.key(&node.id, &o.name))).collect();
            let kinds: BTreeMap<&str, Option<u16>> = node.outputs.iter().map(|o| (o.name.as_str(), o.kind)).collect();
            c.env("DATAFLOW_INPUTS", serde_json::to_string(&inputs)?)
                .env("DATAFLOW_OUTPUTS", serde_json::to_string(&outputs)?)
                .env("DATAFLOW_OUTPUT_KINDS", serde_json::to_string(&kinds)?)
                .env("DATAFLOW_ZENOH_CONNECT", serde_json::to_string(zenoh)?);
            c
        }
    };
    cmd.current_dir(&plan.base_dir)
        .env("DATAFLOW_NODE_ID", &node.id)
        .env("DATAFLOW_NAMESPACE", &plan.namespace)
        .env("DATAFLOW_SEED", seed.to_string())
        .env("DATAFLOW_CONFIG", node.config.to_string())
        .envs(&node.env)
        .envs(auth.map(|a| (transport::AUTH_ENV, a.file.as_os_str())))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        // Own process group: a terminal's Ctrl-C reaches the supervisor only, which then stops
        // the nodes in order and finalises the recording.
        .process_group(0);
    // Nodes die with the supervisor, even if it is SIGKILLed.
    die_with_parent(&mut cmd);
    Ok(cmd)
}

/// Makes the process `cmd` starts die (SIGKILL) when the thread that started it ends with its
/// process: no orphaned nodes or graph runs after a crash or a kill.
pub fn die_with_parent(cmd: &mut Command) {
    // SAFETY: prctl is async-signal-safe; it runs in the child between fork and exec.
    unsafe {
        cmd.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
            Ok(())
        });
    }
}

/// The plan as the coordinator of machine `machine` runs it: when it records, every output of
/// a node on another machine is also published on Zenoh, so the recorder here receives it.
pub fn for_coordinator(plan: &Plan, machine: &str, recording: bool) -> Plan {
    let mut plan = plan.clone();
    if !recording {
        return plan;
    }
    for node in plan.nodes.iter_mut().filter(|n| n.machine != machine) {
        for o in &mut node.outputs {
            o.zenoh = true;
        }
    }
    plan
}

/// Runs a validated plan to its end.
pub fn run(plan: &Plan, opts: &RunOptions) -> Result<RunReport> {
    install_signal_handlers();
    let plan = &for_coordinator(plan, &opts.machine, opts.record.is_some() || opts.view.is_some());
    let remote_machines: Vec<String> = {
        let mut m: Vec<String> =
            plan.nodes.iter().filter(|n| n.machine != opts.machine).map(|n| n.machine.clone()).collect();
        m.sort();
        m.dedup();
        m
    };
    let mut local_plan = plan.clone();
    local_plan.nodes.retain(|n| n.machine == opts.machine);
    run_builds(&local_plan, opts.rebuild)?;

    // Stale shared memory of killed earlier runs.
    let (cleaned, remaining, _ice) = transport::cleanup_stale_iceoryx2()?;
    if cleaned > 0 || remaining > 0 {
        eprintln!(
            "dataflow: removed stale iceoryx2 resources of {cleaned} dead process(es) ({remaining} could not be removed)"
        );
    }

    // Temporary folders of killed earlier runs (their plan files), like their shared memory.
    let removed = remove_stale_run_dirs(&std::env::temp_dir(), None);
    if removed > 0 {
        eprintln!("dataflow: removed the temporary folders of {removed} earlier run(s) that were killed");
    }

    let run_id = unique_run_id();
    let run_dir = std::env::temp_dir().join(format!("dataflow-{run_id}"));
    std::fs::create_dir_all(&run_dir)?;
    let plan_path = run_dir.join("plan.json");
    std::fs::write(&plan_path, serde_json::to_vec_pretty(plan)?)?;

    // Zenoh router on loopback (only if an edge needs it), connected to the daemons.
    let (router, endpoints) = if plan.uses_zenoh() || !remote_machines.is_empty() {
        let listen = if plan.zenoh_listen.is_empty() {
            vec![format!("tcp/127.0.0.1:{}", transport::free_loopback_port()?)]
        } else {
            plan.zenoh_listen.clone()
        };
        let mut connect = plan.zenoh_connect.clone();
        connect.extend(opts.connect.iter().cloned());
        if !remote_machines.is_empty() && connect.len() > 1 {
            eprintln!(
                "dataflow: warning: the coordinator connects to {} Zenoh endpoints; if the daemons behind them are \
                 connected to each other too, the routers form a loop, in which Zenoh 1.10 can lose a new \
                 coordinator's query routes (no daemon answers): connect to one daemon (README, \"Running on several \
                 machines\")",
                connect.len()
            );
        }
        let session = transport::zenoh_open(transport::zenoh_router_config(&listen, &connect, opts.auth.as_ref())?)?;
        (Some(session), listen)
    } else {
        (None, Vec::new())
    };

    // The daemons: hello (and clock offset) before anything is recorded.
    let (tx, rx) = mpsc::channel::<Event>();
    let mut links: Vec<MachineLink> = Vec::new();
    let mut remote_state: BTreeMap<String, Arc<RemoteNode>> = BTreeMap::new();
    if !remote_machines.is_empty() {
        let session = router.as_ref().expect("a router when there are remote machines");
        let (ltx, lrx) = mpsc::channel::<LinkEvent>();
        for machine in &remote_machines {
            let nodes: BTreeMap<String, (usize, Arc<RemoteNode>)> = plan
                .nodes
                .iter()
                .enumerate()
                .filter(|(_, n)| &n.machine == machine)
                .map(|(i, n)| {
                    let state = Arc::new(RemoteNode::default());
                    remote_state.insert(n.id.clone(), state.clone());
                    (n.id.clone(), (i, state))
                })
                .collect();
            match MachineLink::connect(session, machine, &run_id, nodes, ltx.clone(), opts.ready_timeout) {
                Ok(link) => {
                    eprintln!(
                        "dataflow: machine `{machine}`: daemon found; clock offset {:+.3} ms (+/- {:.3} ms)",
                        link.clock_offset_ns as f64 / 1e6,
                        link.clock_uncertainty_ns as f64 / 1e6
                    );
                    links.push(link);
                }
                Err(e) => {
                    let _ = std::fs::remove_dir_all(&run_dir);
                    return Err(e);
                }
            }
        }
        // Link events join the supervisor's one event channel.
        let tx = tx.clone();
        std::thread::spawn(move || {
            for ev in lrx {
                let ev = match ev {
                    LinkEvent::Ready(i) => Event::Ready(i),
                    LinkEvent::Connected(i) => Event::Connected(i),
                    LinkEvent::Stdout(i, line) => Event::Output(i, line),
                    LinkEvent::Status(i, status) => Event::Status(i, status),
                    LinkEvent::Stderr(i, line) => Event::Stderr(i, line),
                };
                if tx.send(ev).is_err() {
                    break;
                }
            }
        });
    }

    let recorder = if opts.record.is_some() || opts.view.is_some() {
        let clocks: BTreeMap<String, (i64, u64)> =
            links.iter().map(|l| (l.machine.clone(), (l.clock_offset_ns, l.clock_uncertainty_ns))).collect();
        let made = record::Provenance::of_run(plan, opts, &run_id);
        let started = opts
            .view
            .map(|addr| {
                let view = crate::live::LiveView::start(addr, &made)?;
                if !view.addr().ip().is_loopback() {
                    eprintln!(
                        "dataflow: the live view listens on {}, reachable from other machines, without \
                         authentication",
                        view.addr()
                    );
                }
                eprintln!("dataflow: live view at {} (Foxglove WebSocket)", view.url());
                Ok(view)
            })
            .transpose()
            .and_then(|view| {
                let view_wait = opts.view_wait.then_some(opts.ready_timeout);
                let to = record::RecordTo { file: opts.record.clone(), view, view_wait };
                Recorder::start(to, plan, &run_id, router.as_ref(), &opts.machine, &clocks, &made)
            });
        match started {
            Ok(r) => Some(r),
            Err(e) => {
                let _ = std::fs::remove_dir_all(&run_dir);
                return Err(e);
            }
        }
    } else {
        None
    };

    let mut nodes: Vec<Running> = Vec::new();
    let run = Run { plan, plan_path: &plan_path, run_id: &run_id, zenoh: &endpoints, opts, links: &links };
    let result = run.supervise(&tx, &rx, &remote_state, &mut nodes);
    // Finalise the recording whatever happened, while the finished nodes still hold their
    // shared memory (the recorder's last pass reads what is queued), then release them.
    let recording = match (recorder.map(Recorder::finish), &opts.record) {
        (Some(finished), Some(path)) => Some(finished.map(|stats| (path.clone(), stats))),
        (Some(finished), None) => finished.err().map(Err),
        (None, _) => None,
    };
    let release_failure = release(&mut nodes, &links, opts.stop_grace);
    for link in &links {
        link.send(&Cmd::End);
    }
    drop(links);
    drop(router);
    let _ = std::fs::remove_dir_all(&run_dir);
    let recording = recording.transpose()?;
    let end = match (result?, release_failure) {
        (RunEnd::Completed, Some(failure)) => failure,
        (end, _) => end,
    };
    Ok(RunReport { end, recording })
}

/// One run's fixed facts, for the supervision loop.
struct Run<'a> {
    plan: &'a Plan,
    plan_path: &'a Path,
    run_id: &'a str,
    zenoh: &'a [String],
    opts: &'a RunOptions,
    links: &'a [MachineLink],
}

impl Run<'_> {
    /// Starts the local nodes' processes (stdout and stderr readers feeding `tx`).
    fn spawn_local(&self, i: usize, node: &PlanNode, tx: &mpsc::Sender<Event>) -> Result<Running, String> {
        let mut cmd = node_command(
            self.plan_path,
            self.plan,
            node,
            self.run_id,
            self.opts.seed,
            self.zenoh,
            self.opts.auth.as_ref(),
        )
        .map_err(|e| format!("could not start: {e:#}"))?;
        let mut child = cmd.spawn().map_err(|e| format!("could not start: {e}"))?;
        let stdout = child.stdout.take().expect("piped");
        let stderr = child.stderr.take().expect("piped");
        let tail = Arc::new(Mutex::new(VecDeque::new()));
        let txo = tx.clone();
        let echo = self.opts.echo_logs;
        let finished = Arc::new(AtomicBool::new(false));
        let finished_w = finished.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                match ControlLine::parse(&line) {
                    Some(ControlLine::Ready) => {
                        let _ = txo.send(Event::Ready(i));
                    }
                    Some(ControlLine::Connected) => {
                        let _ = txo.send(Event::Connected(i));
                    }
                    Some(ControlLine::Finished) => finished_w.store(true, Ordering::SeqCst),
                    Some(ControlLine::Status(status)) => {
                        let _ = txo.send(Event::Status(i, status));
                    }
                    None if echo => {
                        let _ = txo.send(Event::Output(i, line));
                    }
                    None => {}
                }
            }
        });
        let (tail2, id2) = (tail.clone(), node.id.clone());
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if echo {
                    eprintln!("[{id2}] {line}");
                }
                let mut t = tail2.lock().expect("tail lock");
                if t.len() == STDERR_TAIL {
                    t.pop_front();
                }
                t.push_back(line);
            }
        });
        let stdin = child.stdin.take();
        Ok(Running {
            id: node.id.clone(),
            proc: Proc::Local { child, stdin },
            stderr_tail: tail,
            finished,
            exited: None,
        })
    }

    fn supervise(
        &self,
        tx: &mpsc::Sender<Event>,
        rx: &mpsc::Receiver<Event>,
        remote_state: &BTreeMap<String, Arc<RemoteNode>>,
        nodes: &mut Vec<Running>,
    ) -> Result<RunEnd> {
        let (plan, opts, links) = (self.plan, self.opts, self.links);
        // Remote machines first: their build steps may take a while, and a refusal stops the
        // run before any local process exists.
        for (l, link) in links.iter().enumerate() {
            let request = remote::RunRequest {
                run_id: self.run_id.to_string(),
                plan: plan.clone(),
                seed: opts.seed,
                rebuild: opts.rebuild,
                loss_timeout_ms: opts.loss_timeout.as_millis() as u64,
                stop_grace_ms: opts.stop_grace.as_millis() as u64,
            };
            // Heartbeats keep the daemon's patience while the others are asked.
            link.send(&Cmd::Heartbeat);
            if let Err(e) = link.start(&request, opts.ready_timeout) {
                for other in &links[..l] {
                    other.send(&Cmd::End);
                }
                return Err(e);
            }
        }
        let mut link_of: BTreeMap<&str, usize> = BTreeMap::new();
        for (l, link) in links.iter().enumerate() {
            link_of.insert(link.machine.as_str(), l);
        }
        for (i, node) in plan.nodes.iter().enumerate() {
            if node.machine != opts.machine {
                let state = remote_state.get(&node.id).expect("remote state of every remote node").clone();
                nodes.push(Running {
                    id: node.id.clone(),
                    proc: Proc::Remote { link: link_of[node.machine.as_str()], state: state.clone() },
                    stderr_tail: Arc::new(Mutex::new(VecDeque::new())),
                    finished: Arc::new(AtomicBool::new(false)),
                    exited: None,
                });
                continue;
            }
            match self.spawn_local(i, node, tx) {
                Ok(r) => nodes.push(r),
                Err(status) => {
                    stop_all(nodes, links, opts.stop_grace);
                    return Ok(RunEnd::NodeFailed {
                        node: node.id.clone(),
                        status,
                        stderr_tail: vec![],
                        machine: None,
                    });
                }
            }
        }
        let mut beats = Heartbeats::new(links);
        // The remote nodes' `finished` flags live in their shared state.
        // Start barrier, in two phases. 1: every node has opened its ports (`ready`). 2: the
        // built-in nodes attach their iceoryx2 ports to the peers that now all exist (`connect` ->
        // `connected`; external programs use Zenoh only and ignore `connect`). Then `start`.
        let builtin: Vec<bool> = plan.nodes.iter().map(|n| !n.is_external()).collect();
        for phase in [Phase::Ready, Phase::Connected] {
            if phase == Phase::Connected {
                for (n, _) in nodes.iter_mut().zip(&builtin).filter(|(_, b)| **b) {
                    n.control(links, "connect");
                }
            }
            let mut done: Vec<bool> = builtin.iter().map(|b| phase == Phase::Connected && !*b).collect();
            let deadline = Instant::now() + opts.ready_timeout;
            while !done.iter().all(|r| *r) {
                beats.tick();
                if let Some(end) = check(nodes, links, false, opts.loss_timeout)? {
                    stop_all(nodes, links, opts.stop_grace);
                    return Ok(end);
                }
                if let Some(sig) = take_signal() {
                    stop_all(nodes, links, opts.stop_grace);
                    return Ok(RunEnd::Interrupted { signal: sig });
                }
                if Instant::now() > deadline {
                    let waiting: Vec<_> =
                        nodes.iter().zip(&done).filter(|(_, r)| !**r).map(|(n, _)| n.id.clone()).collect();
                    stop_all(nodes, links, opts.stop_grace);
                    bail!("nodes not {phase:?} after {:?}: {}", opts.ready_timeout, waiting.join(", "));
                }
                match rx.recv_timeout(Duration::from_millis(20)) {
                    Ok(Event::Ready(i)) if phase == Phase::Ready => done[i] = true,
                    Ok(Event::Connected(i)) if phase == Phase::Connected => done[i] = true,
                    Ok(ev) => print_event(ev, nodes, opts.echo_logs),
                    Err(_) => {}
                }
            }
        }
        // The recorder's reader polls continuously (every <= 0.2 ms); a few passes attach it too.
        std::thread::sleep(Duration::from_millis(20));
        for n in nodes.iter_mut() {
            n.control(links, "start");
        }
        eprintln!("dataflow: graph started ({} nodes)", nodes.len());
        let started = Instant::now();

        let mut watch = StallWatch::new(nodes.len());
        loop {
            beats.tick();
            sync_remote_finished(nodes);
            while let Ok(ev) = rx.try_recv() {
                watch.event(ev, nodes, opts.echo_logs);
            }
            // Why the graph must stop now, if it must: a signal, a failed node or machine, or
            // the time limit.
            let stop = match take_signal() {
                Some(signal) => Some(RunEnd::Interrupted { signal }),
                None => match check(nodes, links, true, opts.loss_timeout)? {
                    Some(failed) => Some(failed),
                    None => opts
                        .timeout
                        .filter(|limit| started.elapsed() > *limit && !nodes.iter().all(Running::done))
                        .map(|after| RunEnd::TimedOut {
                            after,
                            running: nodes.iter().filter(|n| !n.done()).map(|n| n.id.clone()).collect(),
                        })
                        .or_else(|| opts.stall_timeout.and_then(|limit| watch.stalled(limit, nodes))),
                },
            };
            if let Some(end) = stop {
                stop_all(nodes, links, opts.stop_grace);
                drain_logs(rx, nodes, opts.echo_logs);
                return Ok(end);
            }
            if nodes.iter().all(Running::done) {
                drain_logs(rx, nodes, opts.echo_logs);
                return Ok(RunEnd::Completed);
            }
            if let Ok(ev) = rx.recv_timeout(Duration::from_millis(10)) {
                watch.event(ev, nodes, opts.echo_logs);
            }
        }
    }
}

impl StallWatch {
    /// An event of the running graph: a status for the watch, the rest printed.
    fn event(&mut self, ev: Event, nodes: &[Running], echo: bool) {
        match ev {
            Event::Status(i, status) => self.on_status(i, status),
            other => print_event(other, nodes, echo),
        }
    }
}

/// Sends each daemon a heartbeat every [`remote::HEARTBEAT`].
struct Heartbeats<'a> {
    links: &'a [MachineLink],
    last: Instant,
}

impl<'a> Heartbeats<'a> {
    fn new(links: &'a [MachineLink]) -> Self {
        Heartbeats { links, last: Instant::now() - remote::HEARTBEAT }
    }
    fn tick(&mut self) {
        if self.last.elapsed() >= remote::HEARTBEAT {
            for link in self.links {
                link.send(&Cmd::Heartbeat);
            }
            self.last = Instant::now();
        }
    }
}

fn print_event(ev: Event, nodes: &[Running], echo: bool) {
    match ev {
        Event::Output(i, line) if echo => println!("[{}] {line}", nodes[i].id),
        Event::Stderr(i, line) if echo => eprintln!("[{}] {line}", nodes[i].id),
        _ => {}
    }
}

fn drain_logs(rx: &mpsc::Receiver<Event>, nodes: &[Running], echo: bool) {
    std::thread::sleep(Duration::from_millis(20));
    while let Ok(ev) = rx.try_recv() {
        print_event(ev, nodes, echo);
    }
}

fn take_signal() -> Option<i32> {
    match SIGNAL.swap(0, Ordering::SeqCst) {
        0 => None,
        s => Some(s),
    }
}

/// Polls the nodes; a non-zero exit (or a death by signal) is a failure of the graph, and so
/// is a daemon silent for longer than `loss_timeout`.
fn check(
    nodes: &mut [Running],
    links: &[MachineLink],
    started: bool,
    loss_timeout: Duration,
) -> Result<Option<RunEnd>> {
    for n in nodes.iter_mut() {
        if let Some(exit) = n.poll_exit()?
            && (!exit.success || !started)
        {
            let how = exit.how;
            return Ok(Some(RunEnd::NodeFailed {
                node: n.id.clone(),
                status: if started { how } else { format!("{how} before it was ready") },
                stderr_tail: n.stderr_tail(),
                machine: n.machine(links).map(str::to_string),
            }));
        }
    }
    for (l, link) in links.iter().enumerate() {
        let silent_for = link.silent_for();
        if silent_for > loss_timeout {
            let mut lost = Vec::new();
            for n in nodes.iter_mut() {
                if matches!(n.proc, Proc::Remote { link, .. } if link == l) {
                    if !n.done() {
                        lost.push(n.id.clone());
                    }
                    // Nothing can reach them: they count as gone (their daemon stops them).
                    n.exited.get_or_insert(Exit { success: false, how: "was lost with its machine".into() });
                }
            }
            return Ok(Some(RunEnd::MachineLost { machine: link.machine.clone(), silent_for, nodes: lost }));
        }
    }
    Ok(None)
}

/// Tells every node still working to stop, and waits up to `grace` for each to finish (close
/// its outputs) or exit. The nodes stay alive until [`release`].
fn stop_all(nodes: &mut [Running], links: &[MachineLink], grace: Duration) {
    for n in nodes.iter_mut().filter(|n| !n.done()) {
        n.control(links, "stop");
    }
    let deadline = Instant::now() + grace;
    while Instant::now() < deadline && nodes.iter().any(|n| !n.done()) {
        poll_exits(nodes);
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Copies each remote node's `finished` (set by its machine link) to the node's own flag, which
/// the supervisor reads for local and remote nodes alike.
fn sync_remote_finished(nodes: &mut [Running]) {
    for n in nodes.iter_mut() {
        if let Proc::Remote { state, .. } = &n.proc
            && state.finished.load(Ordering::SeqCst)
        {
            n.finished.store(true, Ordering::SeqCst);
        }
    }
}

fn poll_exits(nodes: &mut [Running]) {
    sync_remote_finished(nodes);
    for n in nodes.iter_mut() {
        let _ = n.poll_exit();
    }
}

/// Releases every node (closes its stdin: a finished node then exits), waits up to `grace`,
/// and kills what is left: at once a node that never finished (it already had its grace in
/// [`stop_all`], or the run ended with it working), after `grace` one that finished but does
/// not exit. Returns the first failure seen here: a released node that exited non-zero or had
/// to be killed.
fn release(nodes: &mut [Running], links: &[MachineLink], grace: Duration) -> Option<RunEnd> {
    let mut failure = None;
    poll_exits(nodes);
    for n in nodes.iter_mut() {
        n.release(links);
        if n.exited.is_none() && !n.finished.load(Ordering::SeqCst) {
            eprintln!("dataflow: node `{}` did not stop within {:?}; killing it", n.id, grace);
            n.kill(links);
        }
    }
    let deadline = Instant::now() + grace;
    while Instant::now() < deadline && nodes.iter().any(|n| n.exited.is_none()) {
        poll_exits(nodes);
        std::thread::sleep(Duration::from_millis(2));
    }
    for n in nodes.iter_mut() {
        let exit = match &n.exited {
            Some(exit) => exit.clone(),
            None => {
                eprintln!("dataflow: node `{}` did not exit within {:?} of its release; killing it", n.id, grace);
                n.kill(links);
                failure.get_or_insert_with(|| RunEnd::NodeFailed {
                    node: n.id.clone(),
                    status: format!("did not exit within {grace:?} of its release"),
                    stderr_tail: vec![],
                    machine: n.machine(links).map(str::to_string),
                });
                continue;
            }
        };
        if !exit.success && n.finished.load(Ordering::SeqCst) && failure.is_none() {
            failure = Some(RunEnd::NodeFailed {
                node: n.id.clone(),
                status: format!("{} after it finished", exit.how),
                stderr_tail: n.stderr_tail(),
                machine: n.machine(links).map(str::to_string),
            });
        }
    }
    failure
}

/// Formats a run's end for the terminal.
pub fn describe(end: &RunEnd) -> String {
    match end {
        RunEnd::Completed => "graph completed".to_string(),
        RunEnd::Interrupted { signal } => format!("graph stopped by signal {signal}"),
        RunEnd::TimedOut { after, running } => format!(
            "graph stopped: still running after the --timeout of {after:?} (not finished: {})",
            running.join(", ")
        ),
        RunEnd::Stalled { after, waiting } => format!(
            "graph stalled: nothing moved on any edge for {:.0} s while nodes waited on inputs (--stall-timeout); \
             the graph was stopped. Waiting:\n  {}",
            after.as_secs_f64(),
            waiting.join("\n  ")
        ),
        RunEnd::MachineLost { machine, silent_for, nodes } => format!(
            "machine `{machine}` lost: its daemon has not been heard for {:.1} s (killed, or the link to it is down); \
             the graph was stopped (its unfinished nodes: {})",
            silent_for.as_secs_f64(),
            if nodes.is_empty() { "none".to_string() } else { nodes.join(", ") }
        ),
        RunEnd::NodeFailed { node, status, stderr_tail, machine } => {
            let on = machine.as_ref().map(|m| format!(" on machine `{m}`")).unwrap_or_default();
            let mut s = format!("node `{node}`{on} failed: it {status}; the graph was stopped");
            if !stderr_tail.is_empty() {
                s.push_str(&format!("\nlast stderr lines of `{node}`:"));
                for l in stderr_tail {
                    s.push_str("\n  ");
                    s.push_str(l);
                }
            }
            s
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Run folders are named by their process: a dead process's are removed, a live one's
    /// and anything else are left.
    #[test]
    fn stale_run_folders_are_removed_and_nothing_else() {
        assert_eq!(parse_run_dir("dataflow-r123x9a9024af"), Some((123, None)));
        assert_eq!(parse_run_dir("dataflow-r123x9a9024af-robot"), Some((123, Some("robot"))));
        for other in ["dataflow-recording-5", "dataflow-r12", "dataflow-rx1", "dataflow-r1xzz", "dataflow-it-7"] {
            assert_eq!(parse_run_dir(other), None, "{other}");
        }
        let dir = std::env::temp_dir().join(format!("dataflow-stale-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // No process has this id (Linux's pid_max is at most 2^22).
        let dead = dir.join("dataflow-r99999999x1f");
        let live = dir.join(format!("dataflow-r{}x2e", std::process::id()));
        let unrelated = dir.join("dataflow-recording-1");
        let robot = dir.join("dataflow-r99999999x1f-robot");
        let server = dir.join("dataflow-r99999999x1f-server");
        for d in [&dead, &live, &unrelated, &robot, &server] {
            std::fs::create_dir_all(d).unwrap();
            std::fs::write(d.join("plan.json"), b"{}").unwrap();
        }
        // The coordinator: its own kind only, of dead processes only.
        assert_eq!(remove_stale_run_dirs(&dir, None), 1);
        assert!(!dead.exists() && live.exists() && unrelated.exists() && robot.exists());
        // A daemon starting: its machine's.
        assert_eq!(remove_stale_run_dirs(&dir, Some("robot")), 1);
        assert!(!robot.exists() && server.exists());
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A rebuilt binary: the running file's name ends in ` (deleted)`, the new one is at the path.
    #[test]
    fn a_replaced_binary_is_found_at_its_path() {
        let dir = std::env::temp_dir().join(format!("dataflow-replaced-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let now = dir.join("dataflow");
        std::fs::write(&now, b"new").unwrap();
        let deleted = PathBuf::from(format!("{} (deleted)", now.display()));
        assert_eq!(replaced_binary(&deleted), Some(now.clone()));
        assert_eq!(replaced_binary(&now), None, "not a replaced file's name");
        std::fs::remove_file(&now).unwrap();
        assert_eq!(replaced_binary(&deleted), None, "nothing at the path any more");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
