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

use crate::node::{CONNECTED_LINE, FINISHED_LINE, READY_LINE};
use crate::plan::{NodeKind, Plan, PlanNode};
use crate::record::{RecordStats, Recorder};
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

/// Options of `dataflow run`.
#[derive(Debug, Clone)]
pub struct RunOptions {
    pub record: Option<PathBuf>,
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
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            record: None,
            seed: 0,
            ready_timeout: Duration::from_secs(120),
            stop_grace: Duration::from_secs(5),
            rebuild: false,
            echo_logs: true,
            timeout: None,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Ready,
    Connected,
}

/// How a run ended.
#[derive(Debug)]
pub enum RunEnd {
    /// Every node finished by itself.
    Completed,
    /// A node failed; its id, how, and the tail of its stderr.
    NodeFailed { node: String, status: String, stderr_tail: Vec<String> },
    /// SIGINT / SIGTERM.
    Interrupted { signal: i32 },
    /// Still running when `RunOptions::timeout` ran out; the nodes that had not finished.
    TimedOut { after: Duration, running: Vec<String> },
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
            RunEnd::NodeFailed { .. } => 1,
            RunEnd::Interrupted { signal } => 128 + signal,
            // As timeout(1).
            RunEnd::TimedOut { .. } => 124,
        }
    }
}

enum Event {
    Ready(usize),
    Connected(usize),
    Output(usize, String),
}

struct Running {
    id: String,
    child: Child,
    stdin: Option<ChildStdin>,
    stderr_tail: Arc<Mutex<VecDeque<String>>>,
    /// Set by the stdout reader when the node prints `FINISHED_LINE`.
    finished: Arc<AtomicBool>,
    exited: Option<std::process::ExitStatus>,
}

impl Running {
    /// Done with its work: finished and waiting for the release, or gone.
    fn done(&self) -> bool {
        self.exited.is_some() || self.finished.load(Ordering::SeqCst)
    }

    fn kill(&mut self) {
        let _ = self.child.kill();
        self.exited = self.child.wait().ok();
    }

    /// The last lines of the stderr of a node that has exited.
    fn stderr_tail(&self) -> Vec<String> {
        // Let the stderr reader catch the last lines.
        std::thread::sleep(Duration::from_millis(50));
        self.stderr_tail.lock().expect("tail lock").iter().cloned().collect()
    }
}

const STDERR_TAIL: usize = 20;

fn send_control(r: &mut Running, line: &str) {
    if let Some(stdin) = r.stdin.as_mut() {
        let _ = writeln!(stdin, "{line}");
        let _ = stdin.flush();
    }
}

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

fn node_command(
    plan_path: &Path,
    plan: &Plan,
    node: &PlanNode,
    run_id: &str,
    seed: u64,
    zenoh: &[String],
) -> Result<Command> {
    let mut cmd = match &node.kind {
        NodeKind::Operator { .. } => {
            let exe = std::env::current_exe().context("cannot find the dataflow binary")?;
            let mut c = Command::new(exe);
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

/// Runs a validated plan to its end.
pub fn run(plan: &Plan, opts: &RunOptions) -> Result<RunReport> {
    install_signal_handlers();
    run_builds(plan, opts.rebuild)?;

    // Stale shared memory of killed earlier runs.
    let (cleaned, remaining, _ice) = transport::cleanup_stale_iceoryx2()?;
    if cleaned > 0 || remaining > 0 {
        eprintln!(
            "dataflow: removed stale iceoryx2 resources of {cleaned} dead process(es) ({remaining} could not be removed)"
        );
    }

    let run_id = unique_run_id();
    let run_dir = std::env::temp_dir().join(format!("dataflow-{run_id}"));
    std::fs::create_dir_all(&run_dir)?;
    let plan_path = run_dir.join("plan.json");
    std::fs::write(&plan_path, serde_json::to_vec_pretty(plan)?)?;

    // Zenoh router on loopback (only if an edge needs it).
    let (router, endpoints) = if plan.uses_zenoh() {
        let listen = if plan.zenoh_listen.is_empty() {
            vec![format!("tcp/127.0.0.1:{}", transport::free_loopback_port()?)]
        } else {
            plan.zenoh_listen.clone()
        };
        let session = transport::zenoh_open(transport::zenoh_router_config(&listen, &plan.zenoh_connect)?)?;
        (Some(session), listen)
    } else {
        (None, Vec::new())
    };

    let recorder = match &opts.record {
        Some(path) => Some(Recorder::start(path, plan, &run_id, router.as_ref())?),
        None => None,
    };

    let mut nodes: Vec<Running> = Vec::new();
    let result = supervise(plan, &plan_path, &run_id, &endpoints, opts, &mut nodes);
    // Finalise the recording whatever happened, while the finished nodes still hold their
    // shared memory (the recorder's last pass reads what is queued), then release them.
    let recording = match (recorder, &opts.record) {
        (Some(r), Some(path)) => Some(r.finish().map(|stats| (path.clone(), stats))),
        _ => None,
    };
    let release_failure = release(&mut nodes, opts.stop_grace);
    drop(router);
    let _ = std::fs::remove_dir_all(&run_dir);
    let recording = recording.transpose()?;
    let end = match (result?, release_failure) {
        (RunEnd::Completed, Some(failure)) => failure,
        (end, _) => end,
    };
    Ok(RunReport { end, recording })
}

fn supervise(
    plan: &Plan,
    plan_path: &Path,
    run_id: &str,
    zenoh: &[String],
    opts: &RunOptions,
    nodes: &mut Vec<Running>,
) -> Result<RunEnd> {
    let (tx, rx) = mpsc::channel::<Event>();
    for (i, node) in plan.nodes.iter().enumerate() {
        let mut cmd = node_command(plan_path, plan, node, run_id, opts.seed, zenoh)?;
        let mut child = match cmd.spawn() {
            Ok(c) => c,
            Err(e) => {
                stop_all(nodes, opts.stop_grace);
                return Ok(RunEnd::NodeFailed {
                    node: node.id.clone(),
                    status: format!("could not start: {e}"),
                    stderr_tail: vec![],
                });
            }
        };
        let stdout = child.stdout.take().expect("piped");
        let stderr = child.stderr.take().expect("piped");
        let tail = Arc::new(Mutex::new(VecDeque::new()));
        let (txo, id) = (tx.clone(), node.id.clone());
        let echo = opts.echo_logs;
        let finished = Arc::new(AtomicBool::new(false));
        let finished_w = finished.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if line.trim_end() == READY_LINE {
                    let _ = txo.send(Event::Ready(i));
                } else if line.trim_end() == CONNECTED_LINE {
                    let _ = txo.send(Event::Connected(i));
                } else if line.trim_end() == FINISHED_LINE {
                    finished_w.store(true, Ordering::SeqCst);
                } else if echo {
                    let _ = txo.send(Event::Output(i, line));
                }
            }
        });
        let (tail2, id2) = (tail.clone(), id.clone());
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
        nodes.push(Running { id, child, stdin, stderr_tail: tail, finished, exited: None });
    }

    // Start barrier, in two phases. 1: every node has opened its ports (`ready`). 2: the
    // built-in nodes attach their iceoryx2 ports to the peers that now all exist (`connect` ->
    // `connected`; external programs use Zenoh only and ignore `connect`). Then `start`.
    let builtin: Vec<bool> = plan.nodes.iter().map(|n| !n.is_external()).collect();
    for phase in [Phase::Ready, Phase::Connected] {
        if phase == Phase::Connected {
            for (n, _) in nodes.iter_mut().zip(&builtin).filter(|(_, b)| **b) {
                send_control(n, "connect");
            }
        }
        let mut done: Vec<bool> = builtin.iter().map(|b| phase == Phase::Connected && !*b).collect();
        let deadline = Instant::now() + opts.ready_timeout;
        while !done.iter().all(|r| *r) {
            if let Some(end) = check(nodes, false)? {
                stop_all(nodes, opts.stop_grace);
                return Ok(end);
            }
            if let Some(sig) = take_signal() {
                stop_all(nodes, opts.stop_grace);
                return Ok(RunEnd::Interrupted { signal: sig });
            }
            if Instant::now() > deadline {
                let waiting: Vec<_> =
                    nodes.iter().zip(&done).filter(|(_, r)| !**r).map(|(n, _)| n.id.clone()).collect();
                stop_all(nodes, opts.stop_grace);
                bail!("nodes not {phase:?} after {:?}: {}", opts.ready_timeout, waiting.join(", "));
            }
            match rx.recv_timeout(Duration::from_millis(20)) {
                Ok(Event::Ready(i)) if phase == Phase::Ready => done[i] = true,
                Ok(Event::Connected(i)) if phase == Phase::Connected => done[i] = true,
                Ok(Event::Output(i, line)) => println!("[{}] {line}", nodes[i].id),
                _ => {}
            }
        }
    }
    // The recorder's reader polls continuously (every <= 0.2 ms); a few passes attach it too.
    std::thread::sleep(Duration::from_millis(20));
    for n in nodes.iter_mut() {
        send_control(n, "start");
    }
    eprintln!("dataflow: graph started ({} nodes)", nodes.len());
    let started = Instant::now();

    loop {
        while let Ok(ev) = rx.try_recv() {
            if let Event::Output(i, line) = ev {
                println!("[{}] {line}", nodes[i].id);
            }
        }
        // Why the graph must stop now, if it must: a signal, a failed node, or the time limit.
        let stop = match take_signal() {
            Some(signal) => Some(RunEnd::Interrupted { signal }),
            None => match check(nodes, true)? {
                Some(failed) => Some(failed),
                None => opts
                    .timeout
                    .filter(|limit| started.elapsed() > *limit && !nodes.iter().all(Running::done))
                    .map(|after| RunEnd::TimedOut {
                        after,
                        running: nodes.iter().filter(|n| !n.done()).map(|n| n.id.clone()).collect(),
                    }),
            },
        };
        if let Some(end) = stop {
            stop_all(nodes, opts.stop_grace);
            drain_logs(&rx, nodes);
            return Ok(end);
        }
        if nodes.iter().all(Running::done) {
            drain_logs(&rx, nodes);
            return Ok(RunEnd::Completed);
        }
        if let Ok(Event::Output(i, line)) = rx.recv_timeout(Duration::from_millis(10)) {
            println!("[{}] {line}", nodes[i].id);
        }
    }
}

fn drain_logs(rx: &mpsc::Receiver<Event>, nodes: &[Running]) {
    std::thread::sleep(Duration::from_millis(20));
    while let Ok(ev) = rx.try_recv() {
        if let Event::Output(i, line) = ev {
            println!("[{}] {line}", nodes[i].id);
        }
    }
}

fn take_signal() -> Option<i32> {
    match SIGNAL.swap(0, Ordering::SeqCst) {
        0 => None,
        s => Some(s),
    }
}

/// Polls the children; a non-zero exit (or a death by signal) is a failure of the graph.
fn check(nodes: &mut [Running], started: bool) -> Result<Option<RunEnd>> {
    for n in nodes.iter_mut() {
        if n.exited.is_some() {
            continue;
        }
        if let Some(status) = n.child.try_wait()? {
            n.exited = Some(status);
            if !status.success() || !started {
                let how = describe_status(status);
                return Ok(Some(RunEnd::NodeFailed {
                    node: n.id.clone(),
                    status: if started { how } else { format!("{how} before it was ready") },
                    stderr_tail: n.stderr_tail(),
                }));
            }
        }
    }
    Ok(None)
}

fn describe_status(status: std::process::ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exited with code {c}"),
        (None, Some(s)) => format!("was killed by signal {s}"),
        _ => format!("{status}"),
    }
}

/// Tells every node still working to stop, and waits up to `grace` for each to finish (close
/// its outputs) or exit. The nodes stay alive until [`release`].
fn stop_all(nodes: &mut [Running], grace: Duration) {
    for n in nodes.iter_mut().filter(|n| !n.done()) {
        send_control(n, "stop");
    }
    let deadline = Instant::now() + grace;
    while Instant::now() < deadline && nodes.iter().any(|n| !n.done()) {
        poll_exits(nodes);
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn poll_exits(nodes: &mut [Running]) {
    for n in nodes.iter_mut().filter(|n| n.exited.is_none()) {
        if let Ok(Some(s)) = n.child.try_wait() {
            n.exited = Some(s);
        }
    }
}

/// Releases every node (closes its stdin: a finished node then exits), waits up to `grace`,
/// and kills what is left: at once a node that never finished (it already had its grace in
/// [`stop_all`], or the run ended with it working), after `grace` one that finished but does
/// not exit. Returns the first failure seen here: a released node that exited non-zero or had
/// to be killed.
fn release(nodes: &mut [Running], grace: Duration) -> Option<RunEnd> {
    let mut failure = None;
    for n in nodes.iter_mut() {
        n.stdin = None;
        if n.exited.is_none() && !n.finished.load(Ordering::SeqCst) {
            eprintln!("dataflow: node `{}` did not stop within {:?}; killing it", n.id, grace);
            n.kill();
        }
    }
    let deadline = Instant::now() + grace;
    while Instant::now() < deadline && nodes.iter().any(|n| n.exited.is_none()) {
        poll_exits(nodes);
        std::thread::sleep(Duration::from_millis(2));
    }
    for n in nodes.iter_mut() {
        let status = match n.exited {
            Some(status) => status,
            None => {
                eprintln!("dataflow: node `{}` did not exit within {:?} of its release; killing it", n.id, grace);
                n.kill();
                failure.get_or_insert_with(|| RunEnd::NodeFailed {
                    node: n.id.clone(),
                    status: format!("did not exit within {grace:?} of its release"),
                    stderr_tail: vec![],
                });
                continue;
            }
        };
        if !status.success() && n.finished.load(Ordering::SeqCst) && failure.is_none() {
            failure = Some(RunEnd::NodeFailed {
                node: n.id.clone(),
                status: format!("{} after it finished", describe_status(status)),
                stderr_tail: n.stderr_tail(),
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
        RunEnd::NodeFailed { node, status, stderr_tail } => {
            let mut s = format!("node `{node}` failed: it {status}; the graph was stopped");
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
