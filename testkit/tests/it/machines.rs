//! Several machines (`graphs/two-machines.yml`, `dataflow daemon`): two network namespaces that
//! this test creates and removes itself, joined by a veth pair (each namespace sees only its end
//! of the pair and its own loopback), one daemon in each, the coordinator in the `server` one.
//! They need root (CI runs as root); without it they fail and say why.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::{product_binary, repo, serial, text, tmp};

/// The default graph (its five episodes, seven steps) at 320x180.
const SMALL: [&str; 6] =
    ["--set", "sim.width=320", "--set", "sim.height=180", "--set", "executor.output_dir=out/machines"];

/// Two namespaces, `robot` and `server`, with a veth pair between them; removed on drop.
struct Machines {
    robot: String,
    server: String,
    robot_ip: String,
    server_ip: String,
    daemons: Vec<Child>,
    /// Each daemon's stderr lines so far.
    logs: Vec<std::sync::Arc<std::sync::Mutex<Vec<String>>>>,
}

fn ip(args: &[&str]) {
    let o = Command::new("ip").args(args).output().unwrap_or_else(|e| {
        panic!("cannot run `ip` ({e}): these tests create network namespaces and need iproute2 and root")
    });
    assert!(
        o.status.success(),
        "`ip {}` failed: {} (these tests create network namespaces; they need root)",
        args.join(" "),
        text(&o).trim()
    );
}

impl Machines {
    fn new(tag: &str) -> Machines {
        let id = std::process::id() % 100_000;
        let (robot, server) = (format!("df{id}{tag}r"), format!("df{id}{tag}s"));
        let subnet = format!("10.213.{}", id % 250);
        let m = Machines {
            robot_ip: format!("{subnet}.1"),
            server_ip: format!("{subnet}.2"),
            robot: robot.clone(),
            server: server.clone(),
            daemons: Vec::new(),
            logs: Vec::new(),
        };
        // Leftovers of a killed earlier run of this test.
        for ns in [&robot, &server] {
            let _ = Command::new("ip").args(["netns", "del", ns]).output();
        }
        ip(&["netns", "add", &robot]);
        ip(&["netns", "add", &server]);
        let (r_if, s_if) = (format!("{robot}0"), format!("{server}0"));
        ip(&["link", "add", &r_if, "type", "veth", "peer", "name", &s_if]);
        ip(&["link", "set", &r_if, "netns", &robot]);
        ip(&["link", "set", &s_if, "netns", &server]);
        ip(&["-n", &robot, "addr", "add", &format!("{}/24", m.robot_ip), "dev", &r_if]);
        ip(&["-n", &server, "addr", "add", &format!("{}/24", m.server_ip), "dev", &s_if]);
        for (ns, dev) in [(&robot, &r_if), (&server, &s_if)] {
            ip(&["-n", ns, "link", "set", "lo", "up"]);
            ip(&["-n", ns, "link", "set", dev, "up"]);
        }
        m
    }

    fn robot_endpoint(&self) -> String {
        format!("tcp/{}:7447", self.robot_ip)
    }
    fn server_endpoint(&self) -> String {
        format!("tcp/{}:7447", self.server_ip)
    }

    /// `dataflow daemon` in a namespace; returns once it says it is ready.
    fn daemon(&mut self, ns: &str, args: &[&str]) -> usize {
        let mut child = Command::new("ip")
            .args(["netns", "exec", ns])
            .arg(product_binary())
            .arg("daemon")
            .args(args)
            .arg("--quiet")
            .current_dir(repo())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start a daemon");
        let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            match lines.next() {
                Some(Ok(l)) if l.contains("ready") => break,
                Some(Ok(_)) => {}
                _ => panic!("daemon {args:?} in {ns} ended before it was ready"),
            }
            assert!(Instant::now() < deadline, "daemon {args:?} not ready in 20 s");
        }
        // Keep reading its stderr (so it never blocks on a full pipe), for the tests to look at.
        let log = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let sink = log.clone();
        std::thread::spawn(move || {
            for l in lines.map_while(Result::ok) {
                sink.lock().unwrap().push(l);
            }
        });
        self.logs.push(log);
        self.daemons.push(child);
        self.daemons.len() - 1
    }

    /// Both daemons: `robot` listens on its veth address; `server` too, and connects to it.
    /// With `auth`, both require (and present) its credentials.
    fn start_daemons(&mut self, auth: Option<&Path>) -> (usize, usize) {
        let (robot, server) = (self.robot.clone(), self.server.clone());
        let auth: Vec<String> = auth.map(|a| vec!["--auth".to_string(), a.display().to_string()]).unwrap_or_default();
        let auth: Vec<&str> = auth.iter().map(String::as_str).collect();
        let r = self.daemon(&robot, &[&["--machine", "robot", "--listen", &self.robot_endpoint()][..], &auth].concat());
        let s = self.daemon(
            &server,
            &[
                &["--machine", "server", "--listen", &self.server_endpoint(), "--connect", &self.robot_endpoint()][..],
                &auth,
            ]
            .concat(),
        );
        (r, s)
    }

    /// The coordinator (`dataflow run`) in the `server` namespace, connected to the `server` daemon.
    fn coordinator(&self, graph: &str, extra: &[&str]) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.server])
            .arg(product_binary())
            // One endpoint: the routers form a tree (README, "Running on several machines").
            .args(["run", graph, "--connect", &self.server_endpoint()])
            .args(extra)
            .current_dir(repo());
        c
    }
}

impl Drop for Machines {
    fn drop(&mut self) {
        for d in &mut self.daemons {
            let _ = d.kill();
            let _ = d.wait();
        }
        for ns in [&self.robot, &self.server] {
            let _ = Command::new("ip").args(["netns", "del", ns]).output();
        }
    }
}

fn trial_lines(out: &str) -> Vec<String> {
    out.lines().filter(|l| l.starts_with("[executor] TASK ")).map(str::to_string).collect()
}

/// `record-info`'s per-topic lines (topic, count, schema, encoding).
fn topics(recording: &Path) -> Vec<String> {
    let o = Command::new(product_binary()).arg("record-info").arg(recording).output().unwrap();
    assert!(o.status.success(), "record-info {}: {}", recording.display(), text(&o));
    String::from_utf8_lossy(&o.stdout).lines().filter(|l| l.starts_with('/')).map(str::to_string).collect()
}

/// A credentials file (Zenoh's dictionary format), readable by root only.
fn credentials(name: &str, line: &str) -> std::path::PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let path = tmp(name);
    std::fs::write(&path, format!("{line}\n")).unwrap();
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
    path
}

/// With authentication on every link: the daemons, the coordinator and every node (the Python
/// bridge included) present the credentials.
#[test]
fn two_machines_print_the_same_trial_lines_and_record_every_edge() {
    let _g = serial();
    let mut m = Machines::new("a");
    let auth = credentials("auth-a", "dataflow:correct-horse-battery");
    m.start_daemons(Some(&auth));
    let (one, two) = (tmp("one-machine.mcap"), tmp("two-machines.mcap"));

    let mut local = Command::new(product_binary());
    local.arg("run").arg("dataflow.yml").args(SMALL).arg("--record").arg(&one).current_dir(repo());
    let local = crate::output_within(local, crate::RUN_LIMIT);
    assert!(local.status.success(), "{}", text(&local));

    let mut remote = m.coordinator("graphs/two-machines.yml", &SMALL);
    remote.arg("--record").arg(&two).arg("--auth").arg(&auth);
    let remote = crate::output_within(remote, crate::RUN_LIMIT);
    assert!(remote.status.success(), "{}", text(&remote));
    let all = text(&remote);
    assert!(all.contains("machine `robot`: daemon found; clock offset"), "{all}");

    let (a, b) = (trial_lines(&text(&local)), trial_lines(&all));
    assert_eq!(a.len(), 5, "{}", text(&local));
    assert_eq!(a, b, "the two-machine run's trial lines differ from the one-machine run's");

    // Every edge is recorded, the remote ones (the robot's sensors, the server's commands to it)
    // included, with the same counts as on one machine; the file reads with the official reader.
    assert_eq!(topics(&one), topics(&two));
    crate::check_mcap(
        &two,
        serde_json::json!({
            "/sim/rgb": {"encoding": "dataflow.binary"},
            "/sim/depth": {"encoding": "dataflow.binary"},
            "/executor/sim_command": {"encoding": "json"},
        }),
    );
    let _ = std::fs::remove_file(&one);
    let _ = std::fs::remove_file(&two);

    // Each daemon ended its part with the run (its nodes exited, or the coordinator's end
    // stopped what was left), not by losing the coordinator, and the same daemons serve the
    // next runs at once: back to back, one episode each.
    for log in &m.logs {
        let log = log.lock().unwrap().join("\n");
        assert!(log.contains("has exited") || log.contains("ended by the coordinator"), "{log}");
        assert!(!log.contains("abandoned"), "{log}");
    }
    for run in 0..2 {
        let mut next = m.coordinator("graphs/two-machines.yml", &SMALL);
        next.args(["--set", "executor.episodes=[{task: open_cabinet, trial: 0}]", "--auth"]).arg(&auth);
        let next = crate::output_within(next, crate::RUN_LIMIT);
        assert!(next.status.success(), "run {run} after the first: {}", text(&next));
        assert_eq!(trial_lines(&text(&next)).len(), 1, "{}", text(&next));
    }
}

/// Runs the two-machine graph (five episodes, long enough to be cut), calls `cut` once the
/// graph has started, and returns the coordinator's output and the time from the cut to its
/// exit.
fn run_and_cut(m: &Machines, recording: &Path, cut: impl FnOnce()) -> (std::process::Output, Duration) {
    let mut c = m.coordinator("graphs/two-machines.yml", &SMALL);
    c.arg("--record").arg(recording);
    let mut child = c.stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    let mut stdout = child.stdout.take().unwrap();
    let out = std::thread::spawn(move || {
        let mut b = Vec::new();
        let _ = std::io::Read::read_to_end(&mut stdout, &mut b);
        b
    });
    let mut err_lines = BufReader::new(child.stderr.take().unwrap()).lines();
    let mut err = Vec::new();
    for line in err_lines.by_ref() {
        let line = line.unwrap();
        err.push(line.clone());
        if line.contains("graph started") {
            break;
        }
    }
    // Mid-run: the first trials are under way.
    std::thread::sleep(Duration::from_secs(2));
    cut();
    let cut_at = Instant::now();
    let rest = std::thread::spawn(move || err_lines.map_while(Result::ok).collect::<Vec<_>>());
    let deadline = Instant::now() + Duration::from_secs(60);
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("the coordinator did not stop within 60 s of the cut");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let took = cut_at.elapsed();
    err.extend(rest.join().unwrap());
    let mut stderr = err.join("\n").into_bytes();
    stderr.push(b'\n');
    (std::process::Output { status, stdout: out.join().unwrap(), stderr }, took)
}

/// The bound this runtime states for noticing a lost machine and stopping: the loss timeout
/// (2 s), then the other nodes' stop and release, each at most the stop grace (5 s). Usually
/// it takes 2-3.5 s; a node blocked in a Zenoh put towards the lost machine can take both
/// graces (12.2 s seen once in CI).
const STOPPED_WITHIN: Duration = Duration::from_secs(2 + 5 + 5 + 3);

#[test]
fn a_killed_daemon_is_named_and_the_recording_stays_readable() {
    let _g = serial();
    let mut m = Machines::new("k");
    let (robot, _) = m.start_daemons(None);
    let rec = tmp("killed-daemon.mcap");
    let daemon_pid = m.daemons[robot].id() as i32;
    let (o, took) = run_and_cut(&m, &rec, || {
        // `ip netns exec` execs the daemon: this pid is the daemon itself. SIGKILL: no goodbye.
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(daemon_pid, libc::SIGKILL) };
    });
    let all = text(&o);
    assert_eq!(o.status.code(), Some(1), "{all}");
    assert!(all.contains("machine `robot` lost") && all.contains("its unfinished nodes: sim"), "{all}");
    assert!(took < STOPPED_WITHIN, "stopped {took:?} after the kill: {all}");
    assert!(all.contains("dataflow: recorded"), "{all}");
    assert!(!topics(&rec).is_empty());
    crate::check_mcap(&rec, serde_json::json!({}));
    eprintln!("killed daemon: the graph stopped {took:?} after the kill");
    let _ = std::fs::remove_file(&rec);
}

#[test]
fn a_cut_link_is_named_within_the_stated_time() {
    let _g = serial();
    let mut m = Machines::new("l");
    m.start_daemons(None);
    let rec = tmp("cut-link.mcap");
    let (ns, dev) = (m.robot.clone(), format!("{}0", m.robot));
    let (o, took) = run_and_cut(&m, &rec, || ip(&["-n", &ns, "link", "set", &dev, "down"]));
    let all = text(&o);
    assert_eq!(o.status.code(), Some(1), "{all}");
    assert!(all.contains("machine `robot` lost"), "{all}");
    assert!(took < STOPPED_WITHIN, "stopped {took:?} after the link went down: {all}");
    // The robot's daemon, cut off from its coordinator, stops its nodes by itself.
    let deadline = Instant::now() + STOPPED_WITHIN;
    let abandoned = loop {
        let log = m.logs[0].lock().unwrap().join("\n");
        if log.contains("abandoned (coordinator lost); every node stopped") {
            break true;
        }
        if Instant::now() > deadline {
            eprintln!("robot daemon log:\n{log}");
            break false;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(abandoned, "the robot's daemon did not stop its nodes after losing its coordinator");
    crate::check_mcap(&rec, serde_json::json!({}));
    eprintln!("cut link: the graph stopped {took:?} after the link went down");
    let _ = std::fs::remove_file(&rec);
}

/// A daemon started with credentials refuses a coordinator without them (and one with other
/// credentials): nothing runs, and the coordinator says which machine did not answer and why
/// that may be.
#[test]
fn a_daemon_refuses_a_coordinator_without_the_credentials() {
    let _g = serial();
    let mut m = Machines::new("u");
    let auth = credentials("auth-u", "dataflow:correct-horse-battery");
    let wrong = credentials("auth-u-wrong", "dataflow:not-the-password");
    m.start_daemons(Some(&auth));
    for extra in [vec![], vec!["--auth".to_string(), wrong.display().to_string()]] {
        let mut c = m.coordinator("graphs/two-machines.yml", &SMALL);
        c.args(["--ready-timeout", "4"]).args(&extra);
        let o = crate::output_within(c, Duration::from_secs(60));
        let all = text(&o);
        assert_eq!(o.status.code(), Some(1), "{extra:?}: {all}");
        assert!(all.contains("no daemon of machine `robot` answered within 4s"), "{extra:?}: {all}");
        assert!(all.contains("refuses a coordinator without the same credentials"), "{all}");
        assert!(!all.contains("graph started") && !all.contains("TASK"), "{all}");
        assert!(!all.contains("correct-horse") && !all.contains("not-the-password"), "a password was printed: {all}");
    }
}

/// A node that fails on another machine is named with that machine, with the tail of its
/// stderr, relayed by its daemon.
#[test]
fn a_remote_node_that_fails_is_named_with_its_machine() {
    let _g = serial();
    let mut m = Machines::new("f");
    m.start_daemons(None);
    // A `sim` that exits with an error at once on the robot machine. (Before, a camera 0
    // pixels wide made the bridge raise; `check` refuses that config now.)
    let c = m.coordinator("tests/graphs/two-machines-failing-sim.yml", &["--set", "executor.output_dir=out/machines"]);
    let o = crate::output_within(c, Duration::from_secs(120));
    let all = text(&o);
    assert_eq!(o.status.code(), Some(1), "{all}");
    assert!(all.contains("node `sim` on machine `robot` failed"), "{all}");
    assert!(all.contains("last stderr lines of `sim`"), "{all}");
    assert!(all.contains("sim: cannot open the camera (the test failure)"), "{all}");
}
