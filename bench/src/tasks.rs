//! `dataflow bench tasks`: the paper's Table 1 (methods x tasks) and Table 2 (the alpha
//! ablation) on our simulator, plus a sweep of the simulated VLM's noise.
//!
//! Every method is a graph in `graphs/` ([`METHODS`]); each (method, noise level) is one
//! `dataflow run` of that graph over the same episodes (`--set executor.episodes=...`), in its
//! own supervisor process, up to `--jobs` at once. The episode executor writes one JSON line per
//! trial (`executor.report_file`); the benchmark counts them for the progress bar and reads
//! them at the end. Trials are seeded by (task, trial) everywhere (simulator, sampler, simulated
//! VLM), so every method sees the same scenes. A run that fails keeps the trials it reported;
//! the missing ones count as `run_failed`.
//!
//! Writes `<out>/tasks.json` (per method and task: successes, trials, failure kinds), and
//! `<out>/tasks.md` (the tables), and keeps the figures (Affordance RGB, Obstacle Map+ and the
//! heat map of each round) of the first trial of each task under `<out>/tasks/<job>/images/`.

use std::collections::BTreeMap;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result, bail};
use dataflow_api::messages::executor::{FAILURE_NO_DIRECTION as NO_DIRECTION, TrialReport};
use dataflow_episode::core::TASKS;
use dataflow_vlm::backend::simulated::SimulatedVlmParams;
use serde::Serialize;

/// One row of the paper's tables: a graph in `graphs/`.
#[derive(Debug, Clone, Copy)]
pub struct Method {
    /// The id used on the command line and in tasks.json (the graph's file stem).
    pub id: &'static str,
    /// The row label in the paper.
    pub name: &'static str,
    /// Whether the graph asks the (simulated) VLM anything (the noise sweep needs it).
    pub uses_vlm: bool,
    /// Row of Table 1, Table 2, or both.
    pub table1: bool,
    pub table2: bool,
    /// Row of the reachability ablation (issue 13: the reachability term with the fixed alphas
    /// and without the semantic term), a table of ours, not the paper's.
    pub reach_ablation: bool,
    /// The paper's successes per task (of 20), in [`TASKS`] order, for the reference table;
    /// `None` for the methods the paper does not have (issue 13's).
    pub paper: Option<[u32; 5]>,
    /// Row of the projection ablation, with the paper's success rate (%, its figure gives only
    /// the total). These need a real VLM: they are not run by default, and a run refuses to
    /// start without an endpoint ([`require_real_vlm`]).
    pub projection_ablation: Option<f64>,
}

/// The methods, in the paper's row order (Table 1, then the rows only in Table 2), then ours
/// beyond the paper (issue 13: "Ours + reachability" in Table 1, its ablation), then the
/// projection ablation's variants (a real VLM only).
pub const METHODS: [Method; 19] = [
    Method {
        id: "object-center-astar",
        name: "Object Center + A*",
        uses_vlm: false,
        table1: true,
        table2: false,
        reach_ablation: false,
        projection_ablation: None,
        paper: Some([20, 9, 8, 5, 5]),
    },
    Method {
        id: "object-center-rrtstar",
        name: "Object Center + RRT*",
        uses_vlm: false,
        table1: true,
        table2: false,
        reach_ablation: false,
        projection_ablation: None,
        paper: Some([19, 8, 3, 10, 10]),
    },
    Method {
        id: "affordance-point-astar",
        name: "Affordance Point + A*",
        uses_vlm: true,
        table1: true,
        table2: false,
        reach_ablation: false,
        projection_ablation: None,
        paper: Some([16, 10, 13, 10, 9]),
    },
    Method {
        id: "affordance-point-rrtstar",
        name: "Affordance Point + RRT*",
        uses_vlm: true,
        table1: true,
        table2: false,
        reach_ablation: false,
        projection_ablation: None,
        paper: Some([18, 10, 10, 11, 12]),
    },
    Method {
        id: "pivot-i",
        name: "PIVOT (I)",
        uses_vlm: true,
        table1: true,
        table2: false,
        reach_ablation: false,
        projection_ablation: None,
        paper: Some([0, 2, 1, 17, 6]),
    },
    Method {
        id: "pivot-m-iaff",
        name: "PIVOT (M+_local, I_aff)",
        uses_vlm: true,
        table1: true,
        table2: false,
        reach_ablation: false,
        projection_ablation: None,
        paper: Some([2, 3, 2, 10, 6]),
    },
    Method {
        id: "ours",
        name: "Our method (increasing alpha_t)",
        uses_vlm: true,
        table1: true,
        table2: true,
        reach_ablation: false,
        projection_ablation: None,
        paper: Some([17, 18, 17, 16, 17]),
    },
    Method {
        id: "alpha-0",
        name: "alpha = 0",
        uses_vlm: true,
        table1: false,
        table2: true,
        reach_ablation: false,
        projection_ablation: None,
        paper: Some([10, 11, 5, 6, 11]),
    },
    Method {
        id: "alpha-0.5",
        name: "alpha = 0.5",
        uses_vlm: true,
        table1: false,
        table2: true,
        reach_ablation: false,
        projection_ablation: None,
        paper: Some([18, 14, 14, 15, 15]),
    },
    Method {
        id: "alpha-1",
        name: "alpha = 1",
        uses_vlm: true,
        table1: false,
        table2: true,
        reach_ablation: false,
        projection_ablation: None,
        paper: Some([20, 14, 18, 12, 16]),
    },
    Method {
        id: "ours-reach",
        name: "Ours + reachability",
        uses_vlm: true,
        table1: true,
        table2: false,
        reach_ablation: true,
        projection_ablation: None,
        paper: None,
    },
    Method {
        id: "ours-reach-alpha-0",
        name: "Ours + reachability, alpha = 0",
        uses_vlm: true,
        table1: false,
        table2: false,
        reach_ablation: true,
        projection_ablation: None,
        paper: None,
    },
    Method {
        id: "ours-reach-alpha-0.5",
        name: "Ours + reachability, alpha = 0.5",
        uses_vlm: true,
        table1: false,
        table2: false,
        reach_ablation: true,
        projection_ablation: None,
        paper: None,
    },
    Method {
        id: "ours-reach-alpha-1",
        name: "Ours + reachability, alpha = 1",
        uses_vlm: true,
        table1: false,
        table2: false,
        reach_ablation: true,
        projection_ablation: None,
        paper: None,
    },
    Method {
        id: "reach-only",
        name: "Reachability only (no semantic term)",
        uses_vlm: true,
        table1: false,
        table2: false,
        reach_ablation: true,
        projection_ablation: None,
        paper: None,
    },
    Method {
        id: "ablation-full",
        name: "Projection ablation: Full Method",
        uses_vlm: true,
        table1: false,
        table2: false,
        reach_ablation: false,
        projection_ablation: Some(85.0),
        paper: None,
    },
    Method {
        id: "ablation-no-arrows",
        name: "Projection ablation: No 12 Arrows",
        uses_vlm: true,
        table1: false,
        table2: false,
        reach_ablation: false,
        projection_ablation: Some(80.0),
        paper: None,
    },
    Method {
        id: "ablation-no-direction",
        name: "Projection ablation: No Direction \"A\"",
        uses_vlm: true,
        table1: false,
        table2: false,
        reach_ablation: false,
        projection_ablation: Some(62.0),
        paper: None,
    },
    Method {
        id: "ablation-no-projection",
        name: "Projection ablation: No Projection",
        uses_vlm: true,
        table1: false,
        table2: false,
        reach_ablation: false,
        projection_ablation: Some(48.0),
        paper: None,
    },
];

/// The paper's column headers, in [`TASKS`] order.
pub const TASK_TITLES: [&str; 5] =
    ["Throw the Can into Trash", "Move Pot Near Red Mug", "Put Mug on Shelf", "Open Cabinet", "Open Dishwasher"];

/// What `dataflow bench tasks` runs.
#[derive(Debug, Clone)]
pub struct TasksOptions {
    /// The repository root (graphs are `graphs/<method>.yml` under it).
    pub repo: PathBuf,
    /// Trials per task: `first_trial .. first_trial + trials`.
    pub trials: u32,
    pub first_trial: u32,
    pub methods: Vec<String>,
    pub tasks: Vec<String>,
    /// The run seed (`dataflow run --seed`); the simulator's scenes come from its own config.
    pub seed: u64,
    /// Graph runs at once.
    pub jobs: usize,
    /// Noise scales of the simulated VLM for the sweep (1 = its defaults, the main tables).
    pub noise_levels: Vec<f64>,
    /// Methods swept (those that ask the VLM).
    pub sweep_methods: Vec<String>,
    /// Camera size override (`sim.width` / `sim.height`); default: the graphs' 1280x720.
    pub camera: Option<(u32, u32)>,
    /// Where tasks.json, tasks.md and the per-run folders go.
    pub out_dir: PathBuf,
    /// Run nothing: read the trial reports a previous run left in `<out>/tasks/` again and
    /// write tasks.json / tasks.md from them (wall times from the previous tasks.json).
    pub from_reports: bool,
    /// `--set node.key=value` for every run (after the benchmark's own): a VLM endpoint, say.
    pub sets: Vec<String>,
}

impl TasksOptions {
    pub fn new(repo: PathBuf, out_dir: PathBuf) -> Self {
        TasksOptions {
            repo,
            trials: 20,
            first_trial: 0,
            // The projection ablation needs a real VLM: only on request.
            methods: METHODS.iter().filter(|m| m.projection_ablation.is_none()).map(|m| m.id.to_string()).collect(),
            tasks: TASKS.iter().map(|t| t.to_string()).collect(),
            seed: 0,
            jobs: 2,
            noise_levels: vec![0.0, 1.0, 2.0],
            sweep_methods: vec!["ours".into(), "ours-reach".into(), "pivot-m-iaff".into(), "pivot-i".into()],
            camera: None,
            out_dir,
            from_reports: false,
            sets: Vec::new(),
        }
    }
}

/// One graph run: a method at a noise level.
#[derive(Debug, Clone)]
struct Job {
    method: Method,
    noise: f64,
    name: String,
    dir: PathBuf,
    /// The real VLM that answers (projection ablation), as [`require_real_vlm`] found it.
    vlm: Option<String>,
}

impl Job {
    fn report_file(&self) -> PathBuf {
        self.dir.join("reports.jsonl")
    }
    fn log_file(&self) -> PathBuf {
        self.dir.join("run.log")
    }
}

/// Per task: successes, trials, failures by kind.
#[derive(Debug, Clone, Default, Serialize)]
pub struct TaskResult {
    pub successes: u32,
    pub trials: u32,
    pub failures: BTreeMap<String, u32>,
}

#[derive(Debug, Clone, Serialize)]
pub struct JobResult {
    pub method: String,
    pub name: String,
    pub graph: String,
    pub noise_scale: f64,
    pub tasks: BTreeMap<String, TaskResult>,
    pub successes: u32,
    pub trials: u32,
    pub success_rate: f64,
    pub wall_s: f64,
    /// The graph run's exit status and, if it failed, the tail of its log.
    pub exit_code: Option<i32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    pub log: String,
    /// Figures of the first trial of each task (relative to the output folder).
    pub figures: Vec<String>,
    /// The VLM that answered, when it is not the simulated one (no key, ever).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vlm: Option<String>,
}

/// `names` as tasks, in the paper's column order whatever order they came in; an unknown name
/// is an error naming the tasks.
pub fn ordered_tasks(names: &[String]) -> Result<Vec<String>> {
    if let Some(bad) = names.iter().find(|n| !TASKS.contains(&n.as_str())) {
        bail!("unknown task `{bad}`; tasks: {}", TASKS.join(", "));
    }
    Ok(TASKS.iter().filter(|t| names.iter().any(|n| n == *t)).map(|t| t.to_string()).collect())
}

fn method(id: &str) -> Result<Method> {
    METHODS.iter().copied().find(|m| m.id == id).with_context(|| {
        format!("unknown method `{id}`; methods: {}", METHODS.iter().map(|m| m.id).collect::<Vec<_>>().join(", "))
    })
}

/// Method names as given: ids, or a prefix ending in `*` (`ablation-*`), in [`METHODS`] order
/// for a pattern; a pattern that matches nothing is an error.
pub fn expand_methods(names: &[String]) -> Result<Vec<String>> {
    let mut out: Vec<String> = Vec::new();
    for name in names {
        match name.strip_suffix('*') {
            Some(prefix) => {
                let matched: Vec<&str> = METHODS.iter().map(|m| m.id).filter(|id| id.starts_with(prefix)).collect();
                if matched.is_empty() {
                    bail!(
                        "no method matches `{name}`; methods: {}",
                        METHODS.iter().map(|m| m.id).collect::<Vec<_>>().join(", ")
                    );
                }
                out.extend(matched.iter().map(|s| s.to_string()).filter(|id| !out.contains(id)).collect::<Vec<_>>());
            }
            None => {
                method(name)?;
                if !out.contains(name) {
                    out.push(name.clone());
                }
            }
        }
    }
    Ok(out)
}

/// What answers the projection ablation's queries in `graph` with `o`'s settings, or why the run
/// cannot start: the simulated VLM reads coordinates, not the images, so the variants would
/// measure nothing; an `openai` endpoint needs its key (or `api_key_env: null`); `replay` needs
/// its source. Never prints a key.
pub fn require_real_vlm(o: &TasksOptions, m: &Method, graph: &Path) -> Result<String> {
    use dataflow_vlm::backend::openai::OpenAiClient;
    use dataflow_vlm::operator::{BackendKind, VlmRankerConfig};
    let composed =
        dataflow_runtime::compose::compose(graph, &o.sets).map_err(|d| anyhow::anyhow!("{}: {d}", graph.display()))?;
    let node = composed
        .spec
        .nodes
        .iter()
        .find(|n| n.operator.as_deref() == Some("vlm-ranker"))
        .with_context(|| format!("{}: no `vlm-ranker` node", graph.display()))?;
    let config: VlmRankerConfig = match &node.config {
        Some(v) => yaml_serde::from_value(v.clone())
            .with_context(|| format!("{}: the `{}` node's config", graph.display(), node.id))?,
        None => VlmRankerConfig::default(),
    };
    let how = "give an OpenAI-compatible endpoint: set OPENAI_API_KEY for https://api.openai.com (gpt-4o, the paper's \
               model), or --set vlm.openai.base_url=http://HOST:PORT --set vlm.openai.model=NAME \
               [--set vlm.openai.preset=vllm|ollama|o-series] [--set vlm.openai.api_key_env=null for a server without a key]; \
               or answer from an earlier run's cache: --set vlm.backend=replay --set vlm.replay.cache=FILE";
    match config.backend {
        BackendKind::Simulated => bail!(
            "method `{}` needs a real VLM, and its `{}` node would use the simulated one, which reads the simulator's \
             coordinates, not the images, so the projection's variants cannot change its answers; {how}",
            m.id,
            node.id
        ),
        BackendKind::Openai => {
            let c = &config.openai;
            OpenAiClient::new(c.clone())
                .map_err(|e| anyhow::anyhow!("no VLM endpoint configured for method `{}`: {e}; {how}", m.id))?;
            Ok(format!(
                "openai-compatible: model `{}` at {} (preset {}){}",
                c.model,
                c.base_url,
                c.preset.map_or("gpt-4o (default)".to_string(), |p| serde_json::to_value(p)
                    .map(|v| v.as_str().unwrap_or("?").to_string())
                    .unwrap_or_default()),
                config.cache.as_ref().map(|p| format!(", answer cache {}", p.display())).unwrap_or_default()
            ))
        }
        BackendKind::Replay => match (&config.replay.cache, &config.replay.recording) {
            (Some(cache), _) => Ok(format!("replay of the answer cache {}", cache.display())),
            (None, Some(rec)) => Ok(format!("replay of the recording {}", rec.display())),
            (None, None) => {
                bail!("method `{}`: backend `replay` without `replay.cache` or `replay.recording`; {how}", m.id)
            }
        },
    }
}

fn plan_jobs(o: &TasksOptions) -> Result<Vec<Job>> {
    let mut jobs = Vec::new();
    let dir = o.out_dir.join("tasks");
    for id in &o.methods {
        let m = method(id)?;
        // Refused before anything runs; `--from-reports` reads what answered from tasks.json.
        let vlm = match m.projection_ablation {
            Some(_) if !o.from_reports => {
                Some(require_real_vlm(o, &m, &o.repo.join("graphs").join(format!("{}.yml", m.id)))?)
            }
            _ => None,
        };
        jobs.push(Job { method: m, noise: 1.0, name: m.id.to_string(), dir: dir.join(m.id), vlm });
    }
    for id in &o.sweep_methods {
        let m = method(id)?;
        if !m.uses_vlm {
            bail!("`{id}` asks no VLM: it has no place in the noise sweep");
        }
        if m.projection_ablation.is_some() {
            bail!("`{id}` asks a real VLM: the noise sweep scales the simulated VLM's noise");
        }
        for &noise in o.noise_levels.iter().filter(|&&n| n != 1.0) {
            let name = format!("{}@noise{noise}", m.id);
            jobs.push(Job { method: m, noise, dir: dir.join(&name), name, vlm: None });
        }
    }
    Ok(jobs)
}

fn episodes(o: &TasksOptions) -> serde_json::Value {
    let list: Vec<serde_json::Value> = (o.first_trial..o.first_trial + o.trials)
        .flat_map(|trial| o.tasks.iter().map(move |task| serde_json::json!({"task": task, "trial": trial})))
        .collect();
    serde_json::Value::Array(list)
}

fn command(o: &TasksOptions, job: &Job) -> Result<Command> {
    let graph = o.repo.join("graphs").join(format!("{}.yml", job.method.id));
    if !graph.is_file() {
        bail!(
            "no graph {} for method `{}` (run from the repository root or pass --repo)",
            graph.display(),
            job.method.id
        );
    }
    let exe = std::env::current_exe().context("locating the dataflow binary")?;
    let mut c = Command::new(exe);
    let abs = |p: PathBuf| -> Result<String> { Ok(std::path::absolute(p)?.display().to_string()) };
    c.arg("run").arg(&graph).arg("--seed").arg(o.seed.to_string());
    // A run that hangs ends (its reported trials count, the rest are `run_failed`) instead of
    // holding the benchmark: a trial takes 2-3 s here, 10 s on a loaded machine.
    let limit_s = RUN_START_LIMIT_S + TRIAL_LIMIT_S * (o.trials * o.tasks.len() as u32) as f64;
    c.arg("--timeout").arg(limit_s.to_string());
    let mut set = |s: String| {
        c.arg("--set").arg(s);
    };
    set(format!("executor.episodes={}", episodes(o)));
    set(format!("executor.report_file={}", serde_json::to_string(&abs(job.report_file())?)?));
    set(format!("executor.output_dir={}", serde_json::to_string(&abs(job.dir.join("images"))?)?));
    set(format!("executor.image_trials=[{}]", o.first_trial));
    if let Some((w, h)) = o.camera {
        set(format!("sim.width={w}"));
        set(format!("sim.height={h}"));
    }
    if job.noise != 1.0 {
        let params = SimulatedVlmParams::default().scaled(job.noise).map_err(|e| anyhow::anyhow!("{e}"))?;
        set(format!("vlm.simulated={}", serde_json::to_string(&params)?));
    }
    for s in &o.sets {
        set(s.clone());
    }
    c.current_dir(&o.repo);
    dataflow_runtime::supervisor::die_with_parent(&mut c);
    Ok(c)
}

/// Time limits of one graph run of the benchmark: start-up, and per trial.
const RUN_START_LIMIT_S: f64 = 120.0;
const TRIAL_LIMIT_S: f64 = 20.0;

fn count_lines(path: &Path) -> u32 {
    std::fs::read(path).map(|b| b.iter().filter(|&&c| c == b'\n').count() as u32).unwrap_or(0)
}

struct Running {
    job: usize,
    child: Child,
    started: Instant,
}

/// Runs the benchmark; returns the summary written to tasks.json.
pub fn run(o: &TasksOptions) -> Result<serde_json::Value> {
    ordered_tasks(&o.tasks)?;
    if o.trials == 0 || o.methods.is_empty() || o.tasks.is_empty() {
        bail!("nothing to run: trials, methods and tasks must be non-empty");
    }
    let jobs = plan_jobs(o)?;
    let per_job = o.trials * o.tasks.len() as u32;
    let total = per_job * jobs.len() as u32;
    let started = Instant::now();
    eprintln!(
        "bench tasks: {} graph runs ({} methods, noise levels {:?} for {}), {} trials each, {} trials in all, {} at once",
        jobs.len(),
        o.methods.len(),
        o.noise_levels,
        o.sweep_methods.join(", "),
        per_job,
        total,
        o.jobs.max(1)
    );
    if o.from_reports {
        return rerender(o, &jobs);
    }
    let mut commands = Vec::new();
    for job in &jobs {
        if job.dir.exists() {
            std::fs::remove_dir_all(&job.dir).with_context(|| format!("clearing {}", job.dir.display()))?;
        }
        std::fs::create_dir_all(&job.dir)?;
        commands.push(command(o, job)?);
    }
    let mut next = 0;
    let mut running: Vec<Running> = Vec::new();
    let mut finished: BTreeMap<usize, (Option<i32>, f64)> = BTreeMap::new();
    let tty = std::io::stderr().is_terminal();
    let mut last_shown = (u32::MAX, Instant::now());
    while finished.len() < jobs.len() {
        while running.len() < o.jobs.max(1) && next < jobs.len() {
            let log = std::fs::File::create(jobs[next].log_file())?;
            let child = commands[next]
                .stdout(Stdio::from(log.try_clone()?))
                .stderr(Stdio::from(log))
                .spawn()
                .context("starting a graph run")?;
            running.push(Running { job: next, child, started: Instant::now() });
            next += 1;
        }
        let mut i = 0;
        while i < running.len() {
            if let Some(status) = running[i].child.try_wait()? {
                let r = running.swap_remove(i);
                finished.insert(r.job, (status.code(), r.started.elapsed().as_secs_f64()));
                if !status.success() {
                    eprintln!(
                        "\nbench tasks: the run of `{}` ended with {status}; its log: {}",
                        jobs[r.job].name,
                        jobs[r.job].log_file().display()
                    );
                }
            } else {
                i += 1;
            }
        }
        let done: u32 = jobs.iter().map(|j| count_lines(&j.report_file()).min(per_job)).sum();
        let shown_enough = if tty {
            done != last_shown.0
        } else {
            done != last_shown.0 && last_shown.1.elapsed() > Duration::from_secs(30)
        };
        if shown_enough || finished.len() == jobs.len() {
            progress(done, total, started.elapsed(), &jobs, &running, tty);
            last_shown = (done, Instant::now());
        }
        std::thread::sleep(Duration::from_millis(250));
    }
    if tty {
        eprintln!();
    }
    let wall_s = started.elapsed().as_secs_f64();
    let results: Vec<JobResult> =
        jobs.iter().enumerate().map(|(i, j)| collect(o, j, finished[&i])).collect::<Result<_>>()?;
    let summary = summary_json(o, &results, wall_s);
    std::fs::write(o.out_dir.join("tasks.md"), markdown(o, &results, wall_s))?;
    Ok(summary)
}

fn progress(done: u32, total: u32, elapsed: Duration, jobs: &[Job], running: &[Running], tty: bool) {
    const WIDTH: usize = 30;
    let filled = (done as usize * WIDTH).checked_div(total as usize).unwrap_or(0);
    let names: Vec<&str> = running.iter().map(|r| jobs[r.job].name.as_str()).collect();
    let eta = if done > 0 {
        format!(", about {:.0} min left", elapsed.as_secs_f64() * (total - done) as f64 / done as f64 / 60.0)
    } else {
        String::new()
    };
    let line = format!(
        "[{}{}] {done}/{total} trials, {:.1} min{eta}; running: {}",
        "#".repeat(filled),
        "-".repeat(WIDTH - filled),
        elapsed.as_secs_f64() / 60.0,
        if names.is_empty() { "-".to_string() } else { names.join(", ") }
    );
    let mut err = std::io::stderr();
    if tty {
        let _ = write!(err, "\r\x1b[2K{line}");
    } else {
        let _ = writeln!(err, "{line}");
    }
    let _ = err.flush();
}

/// `--from-reports`: the tables again from the reports of the last run, with the exit codes
/// and wall times that run wrote to tasks.json (a run that is not there is an error: its
/// reports may be partial).
fn rerender(o: &TasksOptions, jobs: &[Job]) -> Result<serde_json::Value> {
    let path = o.out_dir.join("tasks.json");
    let previous: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(&path).with_context(|| format!("--from-reports reads {}", path.display()))?,
    )
    .with_context(|| format!("{} is not JSON", path.display()))?;
    let noise_of = |m: &serde_json::Value| m["noise_scale"].as_f64();
    let mut results = Vec::new();
    for job in jobs {
        if !job.report_file().is_file() {
            bail!("--from-reports: no reports of `{}` at {}", job.name, job.report_file().display());
        }
        // Main-table runs are listed under "methods"; swept ones only by their totals.
        let run = previous["methods"]
            .as_array()
            .into_iter()
            .flatten()
            .find(|m| m["method"] == job.method.id && noise_of(m) == Some(job.noise));
        let (code, wall) = match run {
            Some(m) => (m["exit_code"].as_i64().map(|c| c as i32), m["wall_s"].as_f64().unwrap_or(0.0)),
            None if job.noise != 1.0 => {
                let failed = previous["runs_failed"]
                    .as_array()
                    .into_iter()
                    .flatten()
                    .any(|f| f["method"] == job.method.id && noise_of(f) == Some(job.noise));
                (if failed { None } else { Some(0) }, 0.0)
            }
            None => bail!("--from-reports: `{}` is not in {}", job.name, path.display()),
        };
        let mut result = collect(o, job, (code, wall))?;
        if job.method.projection_ablation.is_some() {
            result.vlm = run.and_then(|m| m["vlm"].as_str()).map(String::from);
        }
        results.push(result);
    }
    let wall_s = previous["wall_s"].as_f64().unwrap_or(0.0);
    std::fs::write(o.out_dir.join("tasks.md"), markdown(o, &results, wall_s))?;
    Ok(summary_json(o, &results, wall_s))
}

fn collect(o: &TasksOptions, job: &Job, (exit_code, wall_s): (Option<i32>, f64)) -> Result<JobResult> {
    let text = std::fs::read_to_string(job.report_file()).unwrap_or_default();
    let mut reports: BTreeMap<(String, u32), TrialReport> = BTreeMap::new();
    let mut bad_lines = 0;
    for line in text.lines() {
        match serde_json::from_str::<TrialReport>(line) {
            Ok(r) => {
                reports.insert((r.task.clone(), r.trial), r);
            }
            Err(_) => bad_lines += 1,
        }
    }
    let mut tasks = BTreeMap::new();
    for task in &o.tasks {
        let mut t = TaskResult::default();
        for trial in o.first_trial..o.first_trial + o.trials {
            t.trials += 1;
            match reports.get(&(task.clone(), trial)) {
                Some(r) if r.success => t.successes += 1,
                Some(r) => {
                    *t.failures
                        .entry(if r.failure_kind.is_empty() { "unclassified".into() } else { r.failure_kind.clone() })
                        .or_insert(0) += 1
                }
                None => *t.failures.entry("run_failed".into()).or_insert(0) += 1,
            }
        }
        tasks.insert(task.clone(), t);
    }
    let successes = tasks.values().map(|t| t.successes).sum();
    let trials = tasks.values().map(|t| t.trials).sum::<u32>();
    let log = std::fs::read_to_string(job.log_file()).unwrap_or_default();
    let error = match exit_code {
        Some(0) if bad_lines == 0 => None,
        Some(0) => Some(format!("{bad_lines} report line(s) could not be read")),
        code => {
            let tail: Vec<&str> = log.lines().rev().take(8).collect();
            Some(format!(
                "graph run exited with {code:?}; log tail:\n{}",
                tail.into_iter().rev().collect::<Vec<_>>().join("\n")
            ))
        }
    };
    let mut figures: Vec<String> = std::fs::read_dir(job.dir.join("images"))
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.path())
                .filter(|p| p.extension().is_some_and(|x| x == "png"))
                .collect::<Vec<PathBuf>>()
        })
        .unwrap_or_default()
        .into_iter()
        .filter_map(|p| p.strip_prefix(&o.out_dir).ok().map(|r| r.display().to_string()))
        .collect();
    figures.sort();
    Ok(JobResult {
        method: job.method.id.into(),
        name: job.method.name.into(),
        graph: format!("graphs/{}.yml", job.method.id),
        noise_scale: job.noise,
        tasks,
        successes,
        trials,
        success_rate: successes as f64 / trials.max(1) as f64,
        wall_s,
        exit_code,
        error,
        log: job.log_file().strip_prefix(&o.out_dir).unwrap_or(&job.log_file()).display().to_string(),
        figures,
        vlm: job.vlm.clone(),
    })
}

fn backend_header(o: &TasksOptions) -> serde_json::Value {
    serde_json::json!({
        "vlm_backend": "simulated",
        "what": "a noise model over the simulator's ground truth, not a VLM (operators/vlm/src/backend/simulated.rs)",
        "params_at_noise_scale_1": SimulatedVlmParams::default(),
        "noise_levels": o.noise_levels,
    })
}

fn summary_json(o: &TasksOptions, results: &[JobResult], wall_s: f64) -> serde_json::Value {
    let main: Vec<&JobResult> = results.iter().filter(|r| r.noise_scale == 1.0).collect();
    let sweep: Vec<&JobResult> = results.iter().filter(|r| o.sweep_methods.contains(&r.method)).collect();
    serde_json::json!({
        "benchmark": "tasks",
        "backend": backend_header(o),
        "seed": o.seed,
        "trials_per_task": o.trials,
        "first_trial": o.first_trial,
        "tasks": o.tasks,
        "camera": o.camera.map(|(w, h)| format!("{w}x{h}")).unwrap_or_else(|| "1280x720 (the graphs' default)".into()),
        "jobs": o.jobs,
        "wall_s": wall_s,
        "methods": main,
        "noise_sweep": sweep.iter().map(|r| serde_json::json!({"method": r.method, "noise_scale": r.noise_scale, "successes": r.successes, "trials": r.trials, "success_rate": r.success_rate})).collect::<Vec<_>>(),
        "runs_failed": results.iter().filter(|r| r.error.is_some()).map(|r| serde_json::json!({"method": r.method, "noise_scale": r.noise_scale, "error": r.error})).collect::<Vec<_>>(),
        "projection_ablation": if main.iter().any(|r| r.vlm.is_some()) {
            serde_json::json!(main.iter().filter(|r| r.vlm.is_some()).map(|r| serde_json::json!({"method": r.method, "vlm": r.vlm, "successes": r.successes, "trials": r.trials, "success_rate": r.success_rate})).collect::<Vec<_>>())
        } else {
            serde_json::json!("needs a real VLM: the simulated VLM answers from the ground truth and only uses which candidates are drawn, so the images' design (arrows, direction, projection) cannot change its answers as it would a VLM's; `dataflow bench tasks --methods 'ablation-*'` with an endpoint")
        },
    })
}

/// `p % (lo-hi %)`: the rate and its binomial 95 % interval (Wilson).
fn rate(s: u32, n: u32) -> String {
    let (lo, hi) = crate::oracle_bench::wilson(s, n);
    format!("{} ({:.0}-{:.0} %)", pct(s, n), 100.0 * lo, 100.0 * hi)
}

fn pct(s: u32, n: u32) -> String {
    format!("{:.0}%", 100.0 * s as f64 / n.max(1) as f64)
}

/// A table's header and separator: `first`, the tasks' titles, then `last` columns.
fn table_head(o: &TasksOptions, first: &str, last: &[&str]) -> String {
    let mut md = format!("| {first} |");
    let titles: Vec<&str> =
        o.tasks.iter().map(|t| TASKS.iter().position(|x| x == t).map_or(t.as_str(), |i| TASK_TITLES[i])).collect();
    for t in titles.iter().chain(last) {
        md.push_str(&format!(" {t} |"));
    }
    md.push_str("\n|---|");
    md.push_str(&"---|".repeat(titles.len() + last.len()));
    md.push('\n');
    md
}

fn table(o: &TasksOptions, rows: &[(String, Vec<(u32, u32)>)]) -> String {
    let mut md = table_head(o, "Method", &["Total Success"]);
    for (name, cells) in rows {
        md.push_str(&format!("| {name} |"));
        for (s, n) in cells {
            md.push_str(&format!(" {s}/{n} |"));
        }
        let (s, n) = cells.iter().fold((0, 0), |(a, b), (s, n)| (a + s, b + n));
        md.push_str(&format!(" {} |\n", rate(s, n)));
    }
    md
}

/// The oracle's feasible trials per task from `<out>/oracle.json`, if it ran the same trials.
fn oracle_ceiling(o: &TasksOptions) -> Option<(String, Vec<(u32, u32)>)> {
    let text = std::fs::read_to_string(o.out_dir.join("oracle.json")).ok()?;
    let s: serde_json::Value = serde_json::from_str(&text).ok()?;
    let same = s["seed"].as_u64() == Some(o.seed)
        && s["first_trial"].as_u64() == Some(o.first_trial as u64)
        && s["trials_per_task"].as_u64() == Some(o.trials as u64);
    if !same {
        return None;
    }
    let cells = o
        .tasks
        .iter()
        .map(|t| {
            let c = &s["tasks"][t.as_str()];
            Some((c["feasible"].as_u64()? as u32, c["trials"].as_u64()? as u32))
        })
        .collect::<Option<Vec<_>>>()?;
    Some(("*Oracle ceiling (some base succeeds)*".into(), cells))
}

/// Trials the method itself skipped: no direction majority, or an "uncertain" majority.
fn skipped(r: &JobResult) -> u32 {
    r.tasks.values().map(|t| t.failures.get(NO_DIRECTION).copied().unwrap_or(0)).sum()
}

fn row(o: &TasksOptions, r: &JobResult) -> Vec<(u32, u32)> {
    o.tasks.iter().map(|t| r.tasks.get(t).map_or((0, 0), |x| (x.successes, x.trials))).collect()
}

/// The projection ablation's section: its rows if they ran (with the VLM that answered), else
/// why it needs a real VLM and how to run it.
fn projection_ablation(o: &TasksOptions, main: &[&JobResult]) -> String {
    let mut md =
        String::from("\n## Projection ablation (the paper's \"Ablation on Affordance Guidance Projection\")\n\n");
    let rows: Vec<(&JobResult, f64)> = main
        .iter()
        .filter_map(|r| Some((*r, METHODS.iter().find(|m| m.id == r.method)?.projection_ablation?)))
        .collect();
    if rows.is_empty() {
        md.push_str(
            "Needs a real VLM. The simulated VLM answers from the simulator's ground truth and uses only which candidates \
             are drawn in the images it is shown, so removing the 12 arrows, the direction \"A\" or the projection changes \
             nothing it reads; numbers from it would measure the stand-in, not the method. With an endpoint: \
             `dataflow bench tasks --methods 'ablation-*'` (README, \"The projection ablation\").\n",
        );
        return md;
    }
    let mut vlms: Vec<&str> = rows.iter().filter_map(|(r, _)| r.vlm.as_deref()).collect();
    vlms.dedup();
    md.push_str(&format!(
        "**VLM backend: {}**. Totals over the tasks run, with the binomial 95 % interval (Wilson); the paper's totals are \
         of its 100 trials with GPT-4o.\n\n",
        if vlms.is_empty() { "not recorded".to_string() } else { vlms.join("; ") }
    ));
    md.push_str(&table_head(o, "Variant", &["Total Success", "Paper"]));
    for (r, paper) in rows {
        md.push_str(&format!("| {} |", r.name.trim_start_matches("Projection ablation: ")));
        for (s, n) in row(o, r) {
            md.push_str(&format!(" {s}/{n} |"));
        }
        md.push_str(&format!(" {} | {paper:.0}% |\n", rate(r.successes, r.trials)));
    }
    md
}

fn markdown(o: &TasksOptions, results: &[JobResult], wall_s: f64) -> String {
    let main: Vec<&JobResult> = results.iter().filter(|r| r.noise_scale == 1.0).collect();
    let p = SimulatedVlmParams::default();
    let mut md =
        String::from("# Base-placement success on our simulator: Tables 1 and 2 of Lin et al. (AAAI 2026)\n\n");
    md.push_str(&format!(
        "**VLM backend: SIMULATED** (a noise model over the simulator's ground truth, not a VLM): direction error {} \
         ({} of it to a neighbouring arrow), uncertain {}, point error {}, bearing noise {} deg, log-distance noise {}, \
         preferred distance {} m. Seed {}; trials {}-{} of each task, the same trials for every method; camera {}; \
         {} graph runs, {} at once; wall time {:.1} min. Command: `dataflow bench tasks --trials {} --seed {}`.\n\n",
        p.direction_error_rate,
        p.direction_neighbour_share,
        p.direction_uncertain_rate,
        p.point_error_rate,
        p.semantic_angle_noise_deg,
        p.distance_log_noise,
        p.preferred_distance_m,
        o.seed,
        o.first_trial,
        o.first_trial + o.trials - 1,
        o.camera.map(|(w, h)| format!("{w}x{h}")).unwrap_or_else(|| "1280x720".into()),
        results.len(),
        o.jobs,
        wall_s / 60.0,
        o.trials,
        o.seed
    ));
    let rows = |filter: fn(&Method) -> bool| -> Vec<(String, Vec<(u32, u32)>)> {
        main.iter()
            .filter(|r| METHODS.iter().any(|m| m.id == r.method && filter(m)))
            .map(|r| (r.name.clone(), row(o, r)))
            .collect()
    };
    let mut t1 = rows(|m| m.table1);
    if !t1.is_empty() {
        md.push_str("## Table 1: success rates across the five tasks (this simulator)\n\n");
        let ceiling = oracle_ceiling(o);
        if let Some(row) = &ceiling {
            t1.push(row.clone());
        }
        md.push_str(&table(o, &t1));
        md.push_str(match ceiling {
            Some(_) => "\nThe last row is the manipulation stack's ceiling on the same trials (`dataflow bench oracle`, `oracle.json`): trials where some base pose, searched around each step's target and validated, succeeds in the simulator. Totals: successes, with the binomial 95 % interval (Wilson).\n",
            None => "\nTotals: successes, with the binomial 95 % interval (Wilson). No oracle ceiling beside it: `oracle.json` is missing or is of other trials (`dataflow bench oracle` with the same --trials, --first-trial and --seed).\n",
        });
        md.push('\n');
    }
    let t2 = rows(|m| m.table2);
    if !t2.is_empty() {
        md.push_str("## Table 2: success rates under different alpha settings (this simulator)\n\n");
        md.push_str(&table(o, &t2));
        md.push('\n');
    }
    let t3 = rows(|m| m.reach_ablation);
    if !t3.is_empty() {
        md.push_str("## Reachability ablation: the reachability term with each alpha, and without the semantic term (this simulator; not in the paper)\n\n");
        md.push_str(&table(o, &t3));
        md.push('\n');
    }
    if main.iter().any(|r| skipped(r) > 0) {
        md.push_str(
            "## Leaving the skipped trials out\n\nThe method skips a trial whose three direction votes have no majority, or \
             whose majority is \"uncertain\" (the paper: \"the selection is discarded and the trial is skipped\"). Tables 1 \
             and 2 count those trials as failures (`no_direction`); the paper does not say how it counted them. Here they are \
             left out. Methods that ask no direction never skip.\n\n| Method | Skipped | Success of the trials not skipped |\n|---|---|---|\n",
        );
        for r in &main {
            let skipped = skipped(r);
            let rest = r.trials - skipped;
            md.push_str(&format!(
                "| {} | {skipped} | {}/{}, {} |\n",
                r.name,
                r.successes,
                rest,
                rate(r.successes, rest)
            ));
        }
        md.push('\n');
    }
    md.push_str("## The paper's numbers, for reference (their setup, 20 trials per task, a real VLM)\n\n");
    let all_tasks = TasksOptions { tasks: TASKS.iter().map(|t| t.to_string()).collect(), ..o.clone() };
    let paper: Vec<(String, Vec<(u32, u32)>)> = METHODS
        .iter()
        .filter_map(|m| Some((m.name.to_string(), m.paper?.iter().map(|&s| (s, 20)).collect())))
        .collect();
    md.push_str(&table(&all_tasks, &paper));
    md.push('\n');
    let swept: Vec<&JobResult> = results.iter().filter(|r| o.sweep_methods.contains(&r.method)).collect();
    if !swept.is_empty() && o.noise_levels.len() > 1 {
        md.push_str("## Simulated-VLM noise sweep (total success; every error source of the simulated VLM times the scale: 0 = noiseless, 1 = the defaults above)\n\n| Method |");
        let mut levels = o.noise_levels.clone();
        levels.sort_by(f64::total_cmp);
        for l in &levels {
            md.push_str(&format!(" x{l} |"));
        }
        md.push_str("\n|---|");
        md.push_str(&"---|".repeat(levels.len()));
        md.push('\n');
        for id in &o.sweep_methods {
            let name = METHODS.iter().find(|m| m.id == id).map_or(id.as_str(), |m| m.name);
            md.push_str(&format!("| {name} |"));
            for l in &levels {
                match swept.iter().find(|r| &r.method == id && r.noise_scale == *l) {
                    Some(r) => {
                        md.push_str(&format!(" {}/{}, {} |", r.successes, r.trials, rate(r.successes, r.trials)))
                    }
                    None => md.push_str(" - |"),
                }
            }
            md.push('\n');
        }
        md.push('\n');
    }
    md.push_str("## Failure reasons (trials per kind, all tasks; `TrialReport.failure_kind`)\n\n| Method | Failures |\n|---|---|\n");
    for r in results {
        let mut kinds: BTreeMap<&str, u32> = BTreeMap::new();
        for t in r.tasks.values() {
            for (k, n) in &t.failures {
                *kinds.entry(k).or_insert(0) += n;
            }
        }
        let mut kinds: Vec<(&str, u32)> = kinds.into_iter().collect();
        kinds.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(b.0)));
        let label =
            if r.noise_scale == 1.0 { r.name.clone() } else { format!("{} (noise x{})", r.name, r.noise_scale) };
        md.push_str(&format!(
            "| {label} | {} |\n",
            kinds.iter().map(|(k, n)| format!("{k} {n}")).collect::<Vec<_>>().join(", ")
        ));
    }
    md.push_str(&projection_ablation(o, &main));
    let failed: Vec<&JobResult> = results.iter().filter(|r| r.error.is_some()).collect();
    if !failed.is_empty() {
        md.push_str("\n## Runs that failed (their reported trials are counted; the rest count as `run_failed`)\n\n");
        for r in failed {
            md.push_str(&format!(
                "- `{}` noise x{}: {}\n",
                r.method,
                r.noise_scale,
                r.error.as_deref().unwrap_or("").lines().next().unwrap_or("")
            ));
        }
    }
    md.push_str("\n## Figures\n\nTrial ");
    md.push_str(&format!(
        "{} of each task, per run: `tasks/<run>/images/<task>_trial{}_step<k>_{{direction_rgb,affordance_rgb,obstacle_map_plus_round<r>,heatmap_round<r>}}.png` \
         (the heat maps: each round's candidate distribution p(x), the candidates shown, the VLM's picks, g and the semantic centre).\n",
        o.first_trial, o.first_trial
    ));
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn methods_have_graphs_and_unique_ids() {
        let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
        for m in METHODS {
            assert!(repo.join("graphs").join(format!("{}.yml", m.id)).is_file(), "{}", m.id);
            assert_eq!(METHODS.iter().filter(|x| x.id == m.id).count(), 1);
        }
        // The paper's totals, as printed in its tables.
        let total = |id: &str| METHODS.iter().find(|m| m.id == id).unwrap().paper.unwrap().iter().sum::<u32>();
        assert_eq!((total("ours"), total("object-center-astar"), total("alpha-1")), (85, 47, 80));
        // The paper's ten rows keep its numbers; the rows beyond it have none, and the
        // reachability rows are in their own table (Ours + reachability in Table 1 too).
        assert_eq!(METHODS.iter().filter(|m| m.paper.is_some()).count(), 10);
        for m in METHODS.iter().filter(|m| m.paper.is_none()) {
            assert!((m.reach_ablation || m.projection_ablation.is_some()) && !m.table2 && m.uses_vlm, "{}", m.id);
        }
        // The projection ablation: the paper's four variants, its totals (its figure).
        let ablation: Vec<f64> = METHODS.iter().filter_map(|m| m.projection_ablation).collect();
        assert_eq!(ablation, [85.0, 80.0, 62.0, 48.0]);
        assert!(METHODS.iter().any(|m| m.id == "ours-reach" && m.table1));
    }

    #[test]
    fn jobs_cover_the_methods_and_the_sweep_without_repeating_the_default_level() {
        let mut o = TasksOptions::new(PathBuf::from("."), PathBuf::from("/tmp/x"));
        let jobs = plan_jobs(&o).unwrap();
        // Every method but the projection ablation's four (a real VLM only), and the sweep.
        assert_eq!(jobs.len(), METHODS.len() - 4 + 4 * 2);
        assert!(!jobs.iter().any(|j| j.name.starts_with("ablation-")));
        assert_eq!(
            expand_methods(&["ablation-*".into(), "ours".into(), "ablation-full".into()]).unwrap(),
            ["ablation-full", "ablation-no-arrows", "ablation-no-direction", "ablation-no-projection", "ours"]
        );
        assert!(expand_methods(&["nope-*".into()]).unwrap_err().to_string().contains("no method matches `nope-*`"));
        assert!(jobs.iter().any(|j| j.name == "ours@noise2"));
        o.sweep_methods = vec!["object-center-astar".into()];
        assert!(plan_jobs(&o).unwrap_err().to_string().contains("asks no VLM"));
        o.methods = vec!["nonesuch".into()];
        assert!(plan_jobs(&o).unwrap_err().to_string().contains("unknown method `nonesuch`"));
    }

    #[test]
    fn missing_and_failed_trials_are_counted_by_kind() {
        let dir = std::env::temp_dir().join(format!("bench-tasks-{}", std::process::id()));
        let o = TasksOptions {
            trials: 2,
            tasks: vec!["open_cabinet".into()],
            out_dir: dir.clone(),
            ..TasksOptions::new(PathBuf::from("."), dir.clone())
        };
        let job = Job { method: METHODS[6], noise: 1.0, name: "ours".into(), dir: dir.join("tasks/ours"), vlm: None };
        std::fs::create_dir_all(&job.dir).unwrap();
        let report = |trial: u32, success: bool, kind: &str| TrialReport {
            task: "open_cabinet".into(),
            trial,
            success,
            reason: String::new(),
            failure_kind: kind.into(),
            steps: vec![],
            simulated_vlm: true,
            line: String::new(),
        };
        // Trial 0 failed at IK; trial 1 never reported (the run died); one torn line.
        let text =
            format!("{}\n{{\"task\": \"open\n", serde_json::to_string(&report(0, false, "ik_joint_limits")).unwrap());
        std::fs::write(job.report_file(), text).unwrap();
        std::fs::write(job.log_file(), "boom\n").unwrap();
        let r = collect(&o, &job, (Some(1), 3.0)).unwrap();
        let t = &r.tasks["open_cabinet"];
        assert_eq!((t.successes, t.trials), (0, 2));
        assert_eq!(t.failures, BTreeMap::from([("ik_joint_limits".to_string(), 1), ("run_failed".to_string(), 1)]));
        assert!(r.error.as_deref().unwrap().contains("boom"));
        std::fs::write(job.report_file(), format!("{}\n", serde_json::to_string(&report(0, true, "")).unwrap()))
            .unwrap();
        let r = collect(&o, &job, (Some(0), 3.0)).unwrap();
        assert_eq!((r.successes, r.trials), (1, 2));
        let md = markdown(&o, &[r], 60.0);
        assert!(md.contains("| Our method (increasing alpha_t) | 1/2 | 50% (9-91 %) |"), "{md}");
        assert!(md.contains("No oracle ceiling beside it"), "no oracle.json yet: {md}");
        assert!(md.contains("SIMULATED") && md.contains("Projection ablation"));
        assert!(!md.contains("Leaving the skipped trials out"), "nothing was skipped: {md}");
        // Trial 1 skipped by the method (no direction majority): a failure in the tables, left
        // out of the denominator in the extra one.
        let text = [report(0, true, ""), report(1, false, NO_DIRECTION)]
            .map(|r| serde_json::to_string(&r).unwrap())
            .join("\n");
        std::fs::write(job.report_file(), text + "\n").unwrap();
        let r = collect(&o, &job, (Some(0), 3.0)).unwrap();
        let md = markdown(&o, std::slice::from_ref(&r), 60.0);
        assert!(md.contains("| Our method (increasing alpha_t) | 1/2 | 50% (9-91 %) |"), "{md}");
        assert!(md.contains("| Our method (increasing alpha_t) | 1 | 1/1, 100% (21-100 %) |"), "{md}");
        // The oracle's ceiling of the same trials stands beside Table 1; of other trials, not.
        let oracle = |trials_per_task: u32| serde_json::json!({"seed": 0, "first_trial": 0, "trials_per_task": trials_per_task, "tasks": {"open_cabinet": {"feasible": 2, "trials": 2}}});
        std::fs::write(dir.join("oracle.json"), oracle(2).to_string()).unwrap();
        let md = markdown(&o, std::slice::from_ref(&r), 60.0);
        assert!(md.contains("| *Oracle ceiling (some base succeeds)* | 2/2 | 100% (34-100 %) |"), "{md}");
        std::fs::write(dir.join("oracle.json"), oracle(20).to_string()).unwrap();
        assert!(markdown(&o, std::slice::from_ref(&r), 60.0).contains("No oracle ceiling beside it"));
        // --from-reports: the same tables again from the reports and the previous tasks.json.
        let o = TasksOptions {
            methods: vec!["ours".into()],
            sweep_methods: vec![],
            noise_levels: vec![1.0],
            from_reports: true,
            ..o
        };
        let jobs = plan_jobs(&o).unwrap();
        assert_eq!(jobs[0].report_file(), job.report_file(), "the reports written above");
        assert!(run(&o).unwrap_err().to_string().contains("tasks.json"), "no previous run: an error");
        std::fs::write(dir.join("tasks.json"), summary_json(&o, &[r], 120.0).to_string()).unwrap();
        let again = run(&o).unwrap();
        assert_eq!((again["methods"][0]["successes"].as_u64(), again["wall_s"].as_f64()), (Some(1), Some(120.0)));
        assert!(std::fs::read_to_string(dir.join("tasks.md")).unwrap().contains("wall time 2.0 min"));
        std::fs::remove_dir_all(&dir).ok();
    }
}
