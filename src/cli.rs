//! The command line. `main` returns the process exit code:
//! 0 success, 1 a node or a command failed, 2 an invalid graph file (nothing was started),
//! 128 + signal when stopped by SIGINT / SIGTERM.

use std::path::PathBuf;

use anyhow::{Context as _, Result};
use clap::{Parser, Subcommand};

use crate::supervisor::{self, RunOptions};
use crate::{bench, graph, plan, record};

#[derive(Debug, Parser)]
#[command(
    name = "dataflow",
    version,
    about = "Run, check and record dataflow graphs of operator processes (iceoryx2 + Zenoh + MCAP)."
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Run a graph until its nodes finish (Ctrl-C stops it gracefully).
    Run {
        file: PathBuf,
        /// Record every edge to this MCAP file.
        #[arg(long)]
        record: Option<PathBuf>,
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
        /// Override a node's config: `node.key[.key...]=value` (YAML value); repeatable.
        #[arg(long = "set", value_name = "NODE.KEY=VALUE")]
        overrides: Vec<String>,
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
        file: PathBuf,
        /// The seed of the recorded run.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Only this node.
        #[arg(long)]
        node: Option<String>,
        /// Override a node's config, as for `run` (a perturbed operator must not replay).
        #[arg(long = "set", value_name = "NODE.KEY=VALUE")]
        overrides: Vec<String>,
    },
    /// Summarise a recording: channels, schemas, message counts.
    RecordInfo { file: PathBuf },
    /// List the built-in operators and their ports.
    Operators,
    /// List the message kinds (ids, names, encodings); `--schemas` prints JSON schemas too.
    Kinds {
        #[arg(long)]
        schemas: bool,
    },
    /// Run a benchmark program; writes target/bench/<name>.json.
    Bench {
        #[command(subcommand)]
        bench: BenchCmd,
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
    #[command(name = "__bench-peer", hide = true)]
    BenchPeer { mode: String, id: String, endpoint: String, frames: usize },
}

/// The benchmark programs, each with its own flags (a flag another bench takes is an error here,
/// not silently ignored).
#[derive(Debug, Subcommand)]
enum BenchCmd {
    /// Frames over iceoryx2 and Zenoh against a local TCP peer.
    Transport {
        /// Frames per measured series.
        #[arg(long, default_value_t = 200)]
        samples: usize,
    },
    /// Depth back-projection into the obstacle map.
    Backproject {
        /// Repetitions per series (default: the bench's own).
        #[arg(long)]
        samples: Option<usize>,
    },
    /// Perceived obstacle heights against the bridge's ray-cast heights.
    Surface {
        /// Repetitions per series (default: the bench's own).
        #[arg(long)]
        samples: Option<usize>,
    },
    /// The samplers and path planners, and one optimisation with its rendering.
    Planner {
        /// Optimisations timed with their rendering.
        #[arg(long, default_value_t = 51)]
        samples: usize,
    },
    /// The arrow renderer and the keypoint clusterer.
    Projection {
        /// Repetitions per series.
        #[arg(long, default_value_t = 7)]
        samples: usize,
    },
    /// The simulated VLM and the HTTP client against a local server.
    Vlm {
        /// Repetitions per series.
        #[arg(long, default_value_t = 3)]
        samples: usize,
    },
    /// TRAC-IK's protocol on TIAGo++'s torso and left arm.
    Ik {
        /// Random reachable targets (default: the bench's 10,000).
        #[arg(long)]
        trials: Option<usize>,
    },
    /// Tables 1 and 2, the reachability ablation and the noise sweep on the simulator.
    Tasks(TasksArgs),
    /// The manipulation stack's ceiling: some validated base per step, executed.
    Oracle(TrialArgs),
    /// The IK validator against the simulator's judge.
    Agreement {
        #[command(flatten)]
        trials: TrialArgs,
        /// Random validator-vs-simulator cases per step.
        #[arg(long, default_value_t = 4)]
        cases: u32,
    },
}

impl BenchCmd {
    fn name(&self) -> &'static str {
        match self {
            BenchCmd::Transport { .. } => "transport",
            BenchCmd::Backproject { .. } => "backproject",
            BenchCmd::Surface { .. } => "surface",
            BenchCmd::Planner { .. } => "planner",
            BenchCmd::Projection { .. } => "projection",
            BenchCmd::Vlm { .. } => "vlm",
            BenchCmd::Ik { .. } => "ik",
            BenchCmd::Tasks(_) => "tasks",
            BenchCmd::Oracle(_) => "oracle",
            BenchCmd::Agreement { .. } => "agreement",
        }
    }
}

/// The trials every simulator bench runs (`tasks`, `oracle`, `agreement`): one set of flags.
#[derive(clap::Args, Debug)]
pub struct TrialArgs {
    /// Trials per task (trials first-trial .. first-trial + N).
    #[arg(long, default_value_t = 20)]
    trials: u32,
    /// The first trial index.
    #[arg(long, default_value_t = 0)]
    first_trial: u32,
    /// Tasks, comma-separated; default all five.
    #[arg(long = "tasks", value_delimiter = ',')]
    task_names: Vec<String>,
    /// The run seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Graph runs at once.
    #[arg(long, default_value_t = 2)]
    jobs: usize,
    /// The repository root (where graphs/ is).
    #[arg(long, default_value = ".")]
    repo: PathBuf,
}

impl TrialArgs {
    /// `--tasks` in the benchmarks' task order, or all five.
    fn tasks(&self) -> Result<Vec<String>> {
        if self.task_names.is_empty() {
            Ok(dataflow_executor::core::TASKS.iter().map(|t| t.to_string()).collect())
        } else {
            crate::bench_tasks::ordered_tasks(&self.task_names).context("--tasks")
        }
    }

    fn oracle_options(&self, cases_per_step: u32) -> Result<crate::bench_oracle::OracleOptions> {
        let tasks = self.tasks()?;
        Ok(crate::bench_oracle::OracleOptions {
            repo: self.repo.clone(),
            trials: self.trials,
            first_trial: self.first_trial,
            tasks,
            seed: self.seed,
            jobs: self.jobs,
            cases_per_step,
            out_dir: bench::out_dir(),
        })
    }
}

/// Options of `dataflow bench tasks` (Tables 1 and 2 on the simulator).
#[derive(clap::Args, Debug)]
pub struct TasksArgs {
    #[command(flatten)]
    trials: TrialArgs,
    /// methods (graphs/<id>.yml), comma-separated; default all of them.
    #[arg(long, value_delimiter = ',')]
    methods: Vec<String>,
    /// noise scales of the simulated VLM for the sweep (1 = its defaults); default 0,1,2.
    #[arg(long, value_delimiter = ',')]
    noise_levels: Vec<f64>,
    /// methods swept over the noise levels; `none` for no sweep; default ours, ours-reach,
    /// pivot-m-iaff, pivot-i. (The defaults live in `TasksOptions::new`, the one place for them.)
    #[arg(long, value_delimiter = ',')]
    sweep_methods: Vec<String>,
    /// camera size WxH for every run (default: the graphs' 1280x720).
    #[arg(long)]
    camera: Option<String>,
    /// run nothing; write tasks.json and tasks.md again from the reports the last run left in target/bench/tasks/.
    #[arg(long)]
    from_reports: bool,
}

impl TasksArgs {
    fn options(&self) -> Result<crate::bench_tasks::TasksOptions> {
        let t = &self.trials;
        let mut o = crate::bench_tasks::TasksOptions::new(t.repo.clone(), bench::out_dir());
        o.trials = t.trials;
        o.first_trial = t.first_trial;
        if !self.methods.is_empty() {
            o.methods = self.methods.clone();
        }
        if !t.task_names.is_empty() {
            o.tasks = t.tasks()?;
        }
        o.seed = t.seed;
        o.jobs = t.jobs;
        if !self.noise_levels.is_empty() {
            o.noise_levels = self.noise_levels.clone();
        }
        o.from_reports = self.from_reports;
        if self.sweep_methods == ["none"] {
            o.sweep_methods.clear();
        } else if !self.sweep_methods.is_empty() {
            o.sweep_methods = self.sweep_methods.clone();
        }
        o.camera = match &self.camera {
            None => None,
            Some(c) => {
                let (w, h) = c.split_once('x').context("--camera: expected WxH, e.g. 320x180")?;
                Some((w.parse().context("--camera width")?, h.parse().context("--camera height")?))
            }
        };
        Ok(o)
    }
}

pub fn main() -> i32 {
    let cli = Cli::parse();
    // iceoryx2 warns on every start that it runs on its built-in defaults; we configure every
    // service explicitly, so only its errors are news.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    match dispatch(cli.command) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            1
        }
    }
}

fn load(file: &std::path::Path, overrides: &[String]) -> Result<plan::Plan, i32> {
    plan::load_with_overrides(file, &crate::registry(), overrides).map_err(|d| {
        eprint!("{d}");
        eprintln!("{} error(s); nothing was started", d.items.len());
        2
    })
}

fn dispatch(cmd: Cmd) -> Result<i32> {
    match cmd {
        Cmd::Check { file, overrides, print_plan } => {
            let plan = match load(&file, &overrides) {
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
        Cmd::Graph { file } => match load(&file, &[]) {
            Ok(p) => {
                print!("{}", graph::mermaid(&p));
                Ok(0)
            }
            Err(code) => Ok(code),
        },
        Cmd::Run { file, record, seed, rebuild, ready_timeout, timeout, overrides } => {
            let plan = match load(&file, &overrides) {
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
            let opts = RunOptions {
                record,
                seed,
                rebuild,
                ready_timeout: std::time::Duration::from_secs(ready_timeout),
                timeout,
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
        Cmd::Replay { recording, file, seed, node, overrides } => {
            let plan = match load(&file, &overrides) {
                Ok(p) => p,
                Err(code) => return Ok(code),
            };
            let reports = crate::replay::replay(&recording, &plan, &crate::registry(), seed, node.as_deref())?;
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
        Cmd::RecordInfo { file } => {
            print!("{}", record::info(&file)?);
            Ok(0)
        }
        Cmd::Operators => {
            let reg = crate::registry();
            for name in reg.names() {
                let d = reg.get(name).expect("listed");
                let ports = (d.ports)(&serde_json::Value::Null);
                let fmt = |ps: &[dataflow_api::PortSpec]| {
                    ps.iter()
                        .map(|p| format!("{}: {}", p.name, p.kind.map(|k| k.name).unwrap_or("any")))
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
        Cmd::Kinds { schemas } => {
            for k in dataflow_api::message::kinds() {
                println!("{:>4}  {:<24} {:?}", k.id, k.name, k.encoding);
                if schemas && let Some(s) = (k.json_schema)() {
                    println!("{}", serde_json::to_string_pretty(&s)?);
                }
            }
            Ok(0)
        }
        Cmd::Bench { bench } => run_bench(bench),
        Cmd::Node { plan, run_id, node, seed, zenoh } => {
            let text = std::fs::read_to_string(&plan).with_context(|| format!("reading plan {}", plan.display()))?;
            let plan: plan::Plan = serde_json::from_str(&text).context("parsing plan")?;
            match crate::node::run_node(&plan, &run_id, &node, seed, &zenoh, &crate::registry()) {
                Ok(()) => Ok(0),
                Err(e) => {
                    eprintln!("node `{node}` failed: {e:#}");
                    Ok(1)
                }
            }
        }
        Cmd::BenchPeer { mode, id, endpoint, frames } => {
            bench::transport_peer(&mode, &id, &endpoint, frames)?;
            Ok(0)
        }
    }
}

/// The end of a bench that runs graphs on the simulator: its summary and the table it wrote
/// (`<name>.md`), printed; exit code 1 if any graph run failed.
fn finish_simulator_bench(name: &str, summary: &serde_json::Value) -> Result<i32> {
    let path = bench::write_summary(name, summary)?;
    let md = bench::out_dir().join(format!("{name}.md"));
    eprintln!("wrote {} and {}", path.display(), md.display());
    print!("{}", std::fs::read_to_string(md)?);
    Ok(if summary["runs_failed"].as_array().is_some_and(|a| a.is_empty()) { 0 } else { 1 })
}

fn run_bench(which: BenchCmd) -> Result<i32> {
    let name = which.name();
    let summary = match which {
        BenchCmd::Tasks(args) => return finish_simulator_bench(name, &crate::bench_tasks::run(&args.options()?)?),
        BenchCmd::Oracle(trials) => {
            return finish_simulator_bench(name, &crate::bench_oracle::oracle(&trials.oracle_options(0)?)?);
        }
        BenchCmd::Agreement { trials, cases } => {
            return finish_simulator_bench(name, &crate::bench_oracle::agreement(&trials.oracle_options(cases)?)?);
        }
        BenchCmd::Surface { samples } => {
            let mut opts = dataflow_perception::bench::SurfaceBench::default();
            if let Some(n) = samples {
                opts.repetitions = n;
            }
            dataflow_perception::bench::bench_surface(&opts).map_err(anyhow::Error::msg)?
        }
        BenchCmd::Transport { samples } => bench::transport(samples)?,
        BenchCmd::Backproject { samples } => {
            let mut opts = dataflow_perception::bench::BackprojectBench::default();
            if let Some(n) = samples {
                opts.repetitions = n;
            }
            dataflow_perception::bench::bench_backproject(&opts).map_err(anyhow::Error::msg)?
        }
        BenchCmd::Planner { samples } => {
            let mut summary = dataflow_planner::bench::bench_planner().map_err(anyhow::Error::msg)?;
            summary["optimize_with_render_p50_ms"] = serde_json::json!(bench::planner_with_render(samples)?);
            if let Some(o) = summary.as_object_mut() {
                o.remove("optimize_with_render_note");
            }
            summary["optimize_with_render_setting"] = serde_json::json!(
                "the same optimisation plus the Obstacle Map+ of each of the 4 rounds (arrows, A, fan, 20 numbered candidates) rendered and PNG-encoded"
            );
            summary
        }
        BenchCmd::Projection { samples } => {
            dataflow_projection::bench::bench_projection(None, samples).map_err(anyhow::Error::msg)?
        }
        BenchCmd::Vlm { samples } => dataflow_vlm::bench::bench_vlm(200, samples).map_err(anyhow::Error::msg)?,
        BenchCmd::Ik { trials } => {
            let params = match trials {
                Some(n) => serde_json::json!({ "trials": n }),
                None => serde_json::Value::Null,
            };
            dataflow_kinematics::bench::bench_ik(&params).map_err(anyhow::Error::msg)?
        }
    };
    let path = bench::write_summary(name, &summary)?;
    println!("{}", serde_json::to_string_pretty(&summary)?);
    eprintln!("wrote {}", path.display());
    Ok(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tasks_options(args: &[&str]) -> crate::bench_tasks::TasksOptions {
        let cli = Cli::try_parse_from(["dataflow", "bench", "tasks"].iter().chain(args)).unwrap();
        let Cmd::Bench { bench: BenchCmd::Tasks(tasks) } = cli.command else { panic!("not bench tasks") };
        tasks.options().unwrap()
    }

    #[test]
    fn each_bench_takes_its_own_flags_and_refuses_the_others() {
        let parse = |args: &[&str]| Cli::try_parse_from(["dataflow", "bench"].iter().chain(args));
        // A flag of another bench is an error naming it, not silently ignored.
        let e = parse(&["ik", "--trials", "3"]).map(|_| ()).err();
        assert!(e.is_none(), "ik takes --trials");
        for (bench, flag) in [
            ("ik", "--samples"),
            ("planner", "--trials"),
            ("transport", "--seed"),
            ("tasks", "--cases"),
            ("oracle", "--sweep-methods"),
        ] {
            let e = parse(&[bench, flag, "1"]).expect_err(&format!("{bench} {flag}"));
            assert!(e.to_string().contains(flag), "{bench} {flag}: {e}");
        }
        let e = parse(&["nonesuch"]).expect_err("unknown bench");
        assert!(e.to_string().contains("nonesuch"), "{e}");
        // Every bench name parses, and its name is the summary's file name.
        use clap::CommandFactory;
        let names: Vec<String> = Cli::command()
            .find_subcommand("bench")
            .unwrap()
            .get_subcommands()
            .map(|c| c.get_name().to_string())
            .collect();
        assert_eq!(names.len(), 10, "{names:?}");
        for name in &names {
            let cli = parse(&[name]).unwrap_or_else(|e| panic!("{name}: {e}"));
            let Cmd::Bench { bench } = cli.command else { panic!("{name}") };
            assert_eq!(bench.name(), name);
        }
        let cli = parse(&["agreement", "--cases", "2", "--trials", "3"]).unwrap();
        let Cmd::Bench { bench: BenchCmd::Agreement { trials, cases } } = cli.command else { panic!("agreement") };
        let o = trials.oracle_options(cases).unwrap();
        assert_eq!((o.cases_per_step, o.trials), (2, 3));
    }

    #[test]
    fn bench_tasks_flags_default_to_the_library_defaults_and_override_them() {
        let library = crate::bench_tasks::TasksOptions::new(".".into(), bench::out_dir());
        let o = tasks_options(&[]);
        assert_eq!(o.sweep_methods, library.sweep_methods);
        assert!(o.sweep_methods.iter().any(|m| m == "ours-reach"), "{:?}", o.sweep_methods);
        assert_eq!(o.noise_levels, library.noise_levels);
        assert_eq!(o.methods, library.methods);
        assert!(tasks_options(&["--sweep-methods", "none"]).sweep_methods.is_empty());
        assert_eq!(tasks_options(&["--sweep-methods", "ours", "--noise-levels", "0,1"]).sweep_methods, ["ours"]);
        assert_eq!(tasks_options(&["--noise-levels", "0,1"]).noise_levels, [0.0, 1.0]);
    }
}
