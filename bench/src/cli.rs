//! The `bench` subcommand: one subcommand per bench, each with its own flags (a flag another
//! bench takes is an error, not silently ignored).

use std::path::PathBuf;

use anyhow::{Context as _, Result};
use clap::Subcommand;

use crate::programs as bench;

/// The benchmark programs, each with its own flags (a flag another bench takes is an error here,
/// not silently ignored).
#[derive(Debug, Subcommand)]
pub enum BenchCmd {
    /// Frames over iceoryx2 and Zenoh against a local peer process.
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
    /// ROS 2: a 1280x720 RGB + 16UC1 depth pair from CDR into our messages, against rosbags.
    Ros2 {
        /// Decodes per series.
        #[arg(long, default_value_t = 101)]
        samples: usize,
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
    /// The bench's name: its subcommand and its summary file's name.
    pub fn name(&self) -> &'static str {
        match self {
            BenchCmd::Transport { .. } => "transport",
            BenchCmd::Backproject { .. } => "backproject",
            BenchCmd::Surface { .. } => "surface",
            BenchCmd::Planner { .. } => "planner",
            BenchCmd::Projection { .. } => "projection",
            BenchCmd::Vlm { .. } => "vlm",
            BenchCmd::Ik { .. } => "ik",
            BenchCmd::Ros2 { .. } => "ros2",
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
            Ok(dataflow_episode::core::TASKS.iter().map(|t| t.to_string()).collect())
        } else {
            crate::tasks::ordered_tasks(&self.task_names).context("--tasks")
        }
    }

    fn oracle_options(&self, cases_per_step: u32) -> Result<crate::oracle_bench::OracleOptions> {
        let tasks = self.tasks()?;
        Ok(crate::oracle_bench::OracleOptions {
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
    /// `node.key=value` for every graph run (repeatable), after the benchmark's own: a VLM endpoint for the
    /// projection ablation, e.g. `--set vlm.openai.base_url=http://127.0.0.1:8000 --set vlm.openai.api_key_env=null`.
    #[arg(long = "set", value_name = "NODE.KEY=VALUE")]
    sets: Vec<String>,
}

impl TasksArgs {
    fn options(&self) -> Result<crate::tasks::TasksOptions> {
        let t = &self.trials;
        let mut o = crate::tasks::TasksOptions::new(t.repo.clone(), bench::out_dir());
        o.trials = t.trials;
        o.first_trial = t.first_trial;
        if !self.methods.is_empty() {
            o.methods = crate::tasks::expand_methods(&self.methods)?;
        }
        o.sets = self.sets.clone();
        if !t.task_names.is_empty() {
            o.tasks = t.tasks()?;
        }
        o.seed = t.seed;
        o.jobs = t.jobs;
        if !self.noise_levels.is_empty() {
            o.noise_levels = self.noise_levels.clone();
        }
        o.from_reports = self.from_reports;
        let only_ablation = o.methods.iter().all(|id| id.starts_with("ablation-"));
        if self.sweep_methods == ["none"] || (self.sweep_methods.is_empty() && only_ablation) {
            // The sweep scales the simulated VLM's noise: nothing to do with a real VLM's runs.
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

/// The end of a bench that runs graphs on the simulator: its summary and the table it wrote
/// (`<name>.md`), printed; exit code 1 if any graph run failed.
fn finish_simulator_bench(name: &str, summary: &serde_json::Value) -> Result<i32> {
    let path = bench::write_summary(name, summary)?;
    let md = bench::out_dir().join(format!("{name}.md"));
    eprintln!("wrote {} and {}", path.display(), md.display());
    print!("{}", std::fs::read_to_string(md)?);
    Ok(if summary["runs_failed"].as_array().is_some_and(|a| a.is_empty()) { 0 } else { 1 })
}

/// Runs a bench; writes its summary; returns the exit code.
pub fn run(which: BenchCmd) -> Result<i32> {
    let name = which.name();
    let summary = match which {
        BenchCmd::Tasks(args) => return finish_simulator_bench(name, &crate::tasks::run(&args.options()?)?),
        BenchCmd::Oracle(trials) => {
            return finish_simulator_bench(name, &crate::oracle_bench::oracle(&trials.oracle_options(0)?)?);
        }
        BenchCmd::Agreement { trials, cases } => {
            return finish_simulator_bench(name, &crate::oracle_bench::agreement(&trials.oracle_options(cases)?)?);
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
            summary["obstacle_map_labels"] = bench::planner_label_coverage(samples)?;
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
        BenchCmd::Ros2 { samples } => dataflow_ros2::bench::bench_ros2(samples).map_err(anyhow::Error::msg)?,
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
    use clap::Parser;

    /// The bench subcommand as the `dataflow` binary mounts it.
    #[derive(Debug, Parser)]
    #[command(name = "dataflow")]
    struct Cli {
        #[command(subcommand)]
        command: Cmd,
    }

    #[derive(Debug, Subcommand)]
    enum Cmd {
        Bench {
            #[command(subcommand)]
            bench: BenchCmd,
        },
    }

    fn tasks_options(args: &[&str]) -> crate::tasks::TasksOptions {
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
        assert_eq!(names.len(), 11, "{names:?}");
        for name in &names {
            let cli = parse(&[name]).unwrap_or_else(|e| panic!("{name}: {e}"));
            let Cmd::Bench { bench } = cli.command;
            assert_eq!(bench.name(), name);
        }
        let cli = parse(&["agreement", "--cases", "2", "--trials", "3"]).unwrap();
        let Cmd::Bench { bench: BenchCmd::Agreement { trials, cases } } = cli.command else { panic!("agreement") };
        let o = trials.oracle_options(cases).unwrap();
        assert_eq!((o.cases_per_step, o.trials), (2, 3));
    }

    #[test]
    fn bench_tasks_flags_default_to_the_library_defaults_and_override_them() {
        let library = crate::tasks::TasksOptions::new(".".into(), bench::out_dir());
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
