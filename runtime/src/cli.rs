//! The runtime's commands (`run`, `check`, `graph`, `replay`, `record-info`, `operators`,
//! `kinds`, and the hidden `__node` that node processes run), over the registry a program
//! brings. An application adds its own commands beside them by flattening [`Command`] into its
//! own clap enum and calling [`dispatch`] (see the `dataflow` binary); a program with nothing
//! to add calls [`main`].
//!
//! Exit codes: 0 success, 1 a node or a command failed, 2 an invalid graph file (nothing was
//! started), 128 + signal when stopped by SIGINT / SIGTERM.

use std::path::PathBuf;

use anyhow::{Context as _, Result};
use clap::{Parser, Subcommand};

use dataflow_api::Registry;

use crate::supervisor::{self, RunOptions};
use crate::{graph, plan, record};

#[derive(Debug, Parser)]
#[command(
    name = "dataflow",
    version,
    about = "Run, check and record dataflow graphs of operator processes (iceoryx2 + Zenoh + MCAP)."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// The runtime's commands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run a graph until its nodes finish (Ctrl-C stops it gracefully).
    Run {
        file: PathBuf,
        /// Record every edge to this MCAP file.
        #[arg(long)]
        record: Option<PathBuf>,
        /// Serve the run live over the Foxglove WebSocket protocol (open `ws://ADDR` in
        /// Foxglove or Lichtblick): the channels a recording would hold. Loopback by default.
        #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = crate::live::DEFAULT_VIEW_ADDR, value_parser = crate::live::parse_view_addr)]
        view: Option<std::net::SocketAddr>,
        /// With --view: start the graph only once a viewer has subscribed (waits at most
        /// --ready-timeout), so that it sees the run from its first message.
        #[arg(long, requires = "view")]
        view_wait: bool,
        /// The run's seed: every random choice of every node derives from it.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Run the nodes' `build:` steps even if cached.
        #[arg(long)]
        rebuild: bool,
        /// Seconds the nodes may take to become ready.
        #[arg(long, default_value_t = 120)]
        ready_timeout: u64,
        /// Stop the graph (as SIGTERM would: nodes stopped, recording finalised) if it has not
        /// ended this many seconds after it started; exit code 124. Default: no limit.
        #[arg(long, value_name = "SECONDS")]
        timeout: Option<f64>,
        /// Stop the graph (nodes stopped, recording finalised, exit code 1), naming each waiting
        /// node and the inputs it has not heard from, if nothing moves on any edge for this many
        /// seconds while nodes wait on inputs; 0: never.
        #[arg(long, default_value_t = 30.0, value_name = "SECONDS")]
        stall_timeout: f64,
        /// Override a node's config: `node.key[.key...]=value` (YAML value); repeatable.
        #[arg(long = "set", value_name = "NODE.KEY=VALUE")]
        overrides: Vec<String>,
        /// The machine this is: its nodes (`deploy: {machine: NAME}`) run here, every other
        /// machine's on that machine's `dataflow daemon`.
        #[arg(long, default_value = "local")]
        machine: String,
        /// A Zenoh endpoint to connect to (a daemon's `--listen`), beside the graph's
        /// `zenoh: connect:`; repeatable.
        #[arg(long, value_name = "ENDPOINT")]
        connect: Vec<String>,
        /// Seconds a daemon may go unheard (killed, link down) before the graph stops.
        #[arg(long, default_value_t = 2.0, value_name = "SECONDS")]
        loss_timeout: f64,
        /// Zenoh user/password authentication: a file of `user:password` lines; this run
        /// presents the first and accepts only sessions with one of them (its nodes get it).
        #[arg(long, value_name = "FILE")]
        auth: Option<PathBuf>,
    },
    /// Run the nodes of one machine for the coordinators that ask (`dataflow run` on a graph
    /// whose nodes are `deploy: {machine: NAME}`). Listens on loopback only unless given
    /// `--listen`.
    Daemon {
        /// This machine's name, as the graphs' `deploy.machine` says it.
        #[arg(long)]
        machine: String,
        /// A Zenoh endpoint to listen on for coordinators and other daemons, e.g.
        /// `tcp/192.168.1.10:7447`; repeatable. Default: none beyond loopback.
        #[arg(long, value_name = "ENDPOINT")]
        listen: Vec<String>,
        /// A Zenoh endpoint to connect to (a coordinator's or another daemon's); repeatable.
        #[arg(long, value_name = "ENDPOINT")]
        connect: Vec<String>,
        /// Where the graph's relative paths resolve on this machine. Default: the
        /// coordinator's graph folder, which must then exist here too.
        #[arg(long)]
        dir: Option<PathBuf>,
        /// Serve this many runs, then exit. Default: serve until killed.
        #[arg(long)]
        runs: Option<usize>,
        /// Do not print the nodes' stderr here (it goes to the coordinator in any case).
        #[arg(long)]
        quiet: bool,
        /// Zenoh user/password authentication: a file of `user:password` lines; the daemon
        /// accepts only coordinators, daemons and nodes that present one of them, and presents
        /// the first itself.
        #[arg(long, value_name = "FILE")]
        auth: Option<PathBuf>,
    },
    /// Validate a graph file without starting anything (exit code 2 on errors).
    Check {
        file: PathBuf,
        /// Override a node's config, as for `run`.
        #[arg(long = "set", value_name = "NODE.KEY=VALUE")]
        overrides: Vec<String>,
        /// Print the resolved plan (every node, config, edge and transport, after `extends`,
        /// `nodes`, `remove` and `set`) as JSON instead of the one-line summary.
        #[arg(long)]
        print_plan: bool,
    },
    /// Print a graph as a Mermaid flowchart.
    Graph { file: PathBuf },
    /// Re-run the graph's built-in operators on their recorded inputs and compare their
    /// outputs with the recorded ones (exit code 1 on any difference).
    Replay {
        recording: PathBuf,
        /// A graph to replay instead of the recording's own (its resolved plan, stored by
        /// `run --record`): for replaying a changed graph, or a recording made before plans
        /// were stored.
        file: Option<PathBuf>,
        /// The seed of the recorded run; default: the one the recording stores (0 for a
        /// recording that stores none).
        #[arg(long)]
        seed: Option<u64>,
        /// Without GRAPH: the folder the recorded graph ran in, where the relative paths of its
        /// configs point (the repository root for this repository's graphs). Default: the
        /// current folder.
        #[arg(long)]
        dir: Option<PathBuf>,
        /// Only this node.
        #[arg(long)]
        node: Option<String>,
        /// Override a node's config, as for `run` (a perturbed operator must not replay).
        #[arg(long = "set", value_name = "NODE.KEY=VALUE")]
        overrides: Vec<String>,
    },
    /// Summarise a recording: channels, schemas, message counts.
    RecordInfo { file: PathBuf },
    /// Write a finalised copy of a recording whose writer was killed (or that is damaged):
    /// its run records and every message of its complete, intact chunks, with a summary.
    Recover { input: PathBuf, output: PathBuf },
    /// List the built-in operators and their ports.
    Operators,
    /// List the message kinds (ids, names, encodings); `--schemas` prints JSON schemas too.
    Kinds {
        #[arg(long)]
        schemas: bool,
    },
    #[command(name = "__node", hide = true)]
    Node {
        #[arg(long)]
        plan: PathBuf,
        #[arg(long)]
        run_id: String,
        #[arg(long)]
        node: String,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        zenoh: Vec<String>,
    },
}

/// The whole command line of a program whose commands are the runtime's: parses the arguments,
/// runs the command over `registry`, returns the exit code.
pub fn main(registry: Registry) -> i32 {
    let cli = Cli::parse();
    init();
    exit_code(dispatch(cli.command, &registry))
}

/// Process-wide set-up every program built on the runtime does before a command.
pub fn init() {
    // iceoryx2 warns on every start that it runs on its built-in defaults; we configure every
    // service explicitly, so only its errors are news.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
}

/// A command's result as the exit code (an error is printed, and is 1).
pub fn exit_code(result: Result<i32>) -> i32 {
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            1
        }
    }
}

fn load(file: &std::path::Path, registry: &Registry, overrides: &[String]) -> Result<plan::Plan, i32> {
    plan::load_with_overrides(file, registry, overrides).map_err(|d| {
        eprint!("{d}");
        eprintln!("{} error(s); nothing was started", d.items.len());
        2
    })
}

/// Runs one of the runtime's commands over `registry`; returns the exit code.
pub fn dispatch(cmd: Command, registry: &Registry) -> Result<i32> {
    match cmd {
        Command::Check { file, overrides, print_plan } => {
            let plan = match load(&file, registry, &overrides) {
                Ok(p) => p,
                Err(code) => return Ok(code),
            };
            if print_plan {
                println!("{}", serde_json::to_string_pretty(&plan)?);
                return Ok(0);
            }
            let edges: usize = plan.nodes.iter().map(|n| n.inputs.len()).sum();
            println!("{}: ok ({} nodes, {} edges)", file.display(), plan.nodes.len(), edges);
            Ok(0)
        }
        Command::Graph { file } => match load(&file, registry, &[]) {
            Ok(p) => {
                print!("{}", graph::mermaid(&p));
                Ok(0)
            }
            Err(code) => Ok(code),
        },
        Command::Daemon { machine, listen, connect, dir, runs, quiet, auth } => {
            let auth = auth.map(|f| crate::transport::ZenohAuth::from_file(&f)).transpose()?;
            let opts = crate::remote::DaemonOptions { machine, listen, connect, dir, echo_logs: !quiet, runs, auth };
            crate::remote::run_daemon(&opts)?;
            Ok(0)
        }
        Command::Run {
            file,
            record,
            view,
            view_wait,
            seed,
            rebuild,
            ready_timeout,
            timeout,
            stall_timeout,
            overrides,
            machine,
            connect,
            loss_timeout,
            auth,
        } => {
            let auth = auth.map(|f| crate::transport::ZenohAuth::from_file(&f)).transpose()?;
            let plan = match load(&file, registry, &overrides) {
                Ok(p) => p,
                Err(code) => return Ok(code),
            };
            let timeout = match timeout {
                Some(t) if !(t.is_finite() && t > 0.0) => {
                    eprintln!("dataflow: --timeout {t}: expected a positive number of seconds");
                    return Ok(2);
                }
                t => t.map(std::time::Duration::from_secs_f64),
            };
            if !(stall_timeout.is_finite() && stall_timeout >= 0.0) {
                eprintln!("dataflow: --stall-timeout {stall_timeout}: expected a number of seconds, 0 for never");
                return Ok(2);
            }
            let stall_timeout = (stall_timeout > 0.0).then(|| std::time::Duration::from_secs_f64(stall_timeout));
            if !(loss_timeout.is_finite() && loss_timeout > 0.0) {
                eprintln!("dataflow: --loss-timeout {loss_timeout}: expected a positive number of seconds");
                return Ok(2);
            }
            if !crate::remote::valid_machine_name(&machine) {
                eprintln!("dataflow: --machine `{machine}`: expected letters, digits, `-` or `_`");
                return Ok(2);
            }
            let opts = RunOptions {
                record,
                view,
                view_wait,
                seed,
                rebuild,
                ready_timeout: std::time::Duration::from_secs(ready_timeout),
                timeout,
                stall_timeout,
                machine,
                connect,
                loss_timeout: std::time::Duration::from_secs_f64(loss_timeout),
                auth,
                graph: Some(file.clone()),
                overrides: overrides.clone(),
                ..RunOptions::default()
            };
            let report = supervisor::run(&plan, &opts)?;
            eprintln!("dataflow: {}", supervisor::describe(&report.end));
            if let Some((path, stats)) = &report.recording {
                eprintln!(
                    "dataflow: recorded {} messages on {} channels to {}",
                    stats.messages,
                    stats.per_topic.len(),
                    path.display()
                );
            }
            Ok(report.exit_code())
        }
        Command::Replay { recording, file, seed, dir, node, overrides } => {
            // A damaged or unfinished file is said to be one, never blamed on an operator.
            let integrity = dataflow_recording::integrity::verify(&recording)?;
            if !integrity.is_whole() {
                eprintln!("dataflow: {}: {}", recording.display(), integrity.describe());
                return Ok(1);
            }
            let made = dataflow_recording::read_run_info(&recording)?;
            let plan = match &file {
                Some(file) => match load(file, registry, &overrides) {
                    Ok(p) => p,
                    Err(code) => return Ok(code),
                },
                None => {
                    if !overrides.is_empty() {
                        eprintln!(
                            "dataflow: replay --set needs a GRAPH: the recording's plan is already resolved (give the \
                             graph file, and the run's own --set, to replay a changed config)"
                        );
                        return Ok(2);
                    }
                    let Some(json) = made.attachment(dataflow_recording::PLAN_ATTACHMENT) else {
                        eprintln!(
                            "dataflow: {} stores no plan (recorded before recordings stored how they were made): \
                             give the graph, `dataflow replay REC GRAPH` with the run's --set",
                            recording.display()
                        );
                        return Ok(2);
                    };
                    let mut plan: plan::Plan = serde_json::from_slice(json)
                        .with_context(|| format!("{}: unreadable stored plan", recording.display()))?;
                    plan.base_dir = match dir {
                        Some(d) => d,
                        None => std::env::current_dir()?,
                    };
                    plan
                }
            };
            let seed = match (seed, made.metadata.get(dataflow_recording::RUN_SEED)) {
                (Some(s), _) => s,
                (None, Some(s)) => s.parse().with_context(|| format!("{}: stored seed `{s}`", recording.display()))?,
                (None, None) => 0,
            };
            eprintln!(
                "dataflow: replaying {} with {} (seed {seed})",
                recording.display(),
                file.as_ref().map_or_else(|| "the plan it stores".to_string(), |f| f.display().to_string())
            );
            let reports = crate::replay::replay(&recording, &plan, registry, seed, node.as_deref())?;
            let mut failed = 0;
            for r in &reports {
                let verdict = if r.ok() { "same" } else { "DIFFERS" };
                println!(
                    "{:<16} {verdict}: {} inputs fed, {} recorded outputs compared",
                    r.node, r.inputs_fed, r.outputs_compared
                );
                if let Some(e) = &r.error {
                    println!("    error: {e}");
                }
                for m in &r.mismatches {
                    println!("    {m}");
                }
                failed += usize::from(!r.ok());
            }
            println!("replay: {} of {} nodes reproduced their recorded outputs", reports.len() - failed, reports.len());
            Ok(if failed == 0 { 0 } else { 1 })
        }
        Command::RecordInfo { file } => {
            let integrity = dataflow_recording::integrity::verify(&file)?;
            println!("integrity: {}", integrity.describe());
            if !integrity.is_whole() {
                return Ok(1);
            }
            print!("{}", record::info(&file)?);
            Ok(0)
        }
        Command::Recover { input, output } => {
            let before = dataflow_recording::integrity::verify(&input)?;
            eprintln!("dataflow: {}: {}", input.display(), before.describe());
            match dataflow_recording::integrity::recover(&input, &output) {
                Ok(r) => {
                    println!(
                        "recovered {} messages of {} complete chunks to {}{}",
                        r.messages,
                        r.chunks,
                        r.out.display(),
                        if r.chunks_dropped > 0 {
                            format!(" ({} damaged chunks left out)", r.chunks_dropped)
                        } else {
                            String::new()
                        }
                    );
                    Ok(0)
                }
                Err(e) => {
                    eprintln!("dataflow: recover: {e}");
                    Ok(1)
                }
            }
        }
        Command::Operators => {
            let reg = registry;
            for name in reg.names() {
                let d = reg.get(name).expect("listed");
                let ports = (d.ports)(&serde_json::Value::Null);
                let fmt = |ps: &[dataflow_api::PortSpec]| {
                    ps.iter()
                        .map(|p| {
                            let optional = if p.optional { " (optional)" } else { "" };
                            format!("{}: {}{optional}", p.name, p.kind.map(|k| k.name).unwrap_or("any"))
                        })
                        .collect::<Vec<_>>()
                        .join(", ")
                };
                match ports {
                    Ok(p) => {
                        println!("{name}\n    {}\n    in:  {}\n    out: {}", d.summary, fmt(&p.inputs), fmt(&p.outputs))
                    }
                    Err(e) => println!("{name}\n    {}\n    (ports depend on config: {e})", d.summary),
                }
            }
            Ok(0)
        }
        Command::Kinds { schemas } => {
            for k in dataflow_api::message::kinds() {
                println!("{:>4}  {:<24} {:?}", k.id, k.name, k.encoding);
                if schemas && let Some(s) = (k.json_schema)() {
                    println!("{}", serde_json::to_string_pretty(&s)?);
                }
            }
            Ok(0)
        }
        Command::Node { plan, run_id, node, seed, zenoh } => {
            let text = std::fs::read_to_string(&plan).with_context(|| format!("reading plan {}", plan.display()))?;
            let plan: plan::Plan = serde_json::from_str(&text).context("parsing plan")?;
            match crate::node::run_node(&plan, &run_id, &node, seed, &zenoh, registry) {
                Ok(()) => Ok(0),
                Err(e) => {
                    eprintln!("node `{node}` failed: {e:#}");
                    Ok(1)
                }
            }
        }
    }
}
