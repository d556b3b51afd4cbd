//! `dataflow bench oracle` and `dataflow bench agreement` (issue 12): the manipulation stack's
//! ceiling per task, and the IK validator's verdicts against the simulator's judge.
//!
//! Both run `graphs/oracle.yml` (the simulator bridge and the `manipulation-oracle` operator,
//! [`crate::oracle`]) over the trials, split into `--jobs` graph runs at once, and read the
//! JSON lines the operator writes. `oracle` writes `<out>/oracle.json` and `oracle.md`: per
//! task, the trials where some base succeeds, and for the others what refused every base.
//! `agreement` also draws random cases per step and writes `<out>/agreement.json` and
//! `agreement.md` (and, from the same searches, `oracle.json` and `oracle.md`): the confusion matrix of the validator's verdict against the simulator's
//! execution, and the share of the scenes' reference bases that the validator accepts among
//! those the simulator executes without contact.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result, bail};
use dataflow_episode::core::TASKS;
use serde::Serialize;

use crate::oracle::{AgreementCase, OracleRecord, OracleTrial};

/// What the two benchmarks run.
#[derive(Debug, Clone)]
pub struct OracleOptions {
    pub repo: PathBuf,
    pub trials: u32,
    pub first_trial: u32,
    pub tasks: Vec<String>,
    pub seed: u64,
    pub jobs: usize,
    /// Random agreement cases per step (0 for the oracle alone).
    pub cases_per_step: u32,
    pub out_dir: PathBuf,
}

/// Time limits of one graph run: start-up, and per trial (a trial's search validates a few
/// thousand bases; the limit is a safety net against a hang, not a bound of the search).
const RUN_START_LIMIT_S: f64 = 120.0;
const TRIAL_LIMIT_S: f64 = 600.0;

fn count_trials(path: &Path) -> u32 {
    std::fs::read_to_string(path)
        .map(|t| t.lines().filter(|l| l.contains("\"record\":\"trial\"")).count() as u32)
        .unwrap_or(0)
}

/// Binomial 95 % interval of k successes in n (Wilson score), as fractions.
pub fn wilson(k: u32, n: u32) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let (k, n, z) = (k as f64, n as f64, 1.959_963_984_540_054);
    let p = k / n;
    let d = 1.0 + z * z / n;
    let c = (p + z * z / (2.0 * n)) / d;
    let h = z * ((p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt()) / d;
    ((c - h).max(0.0), (c + h).min(1.0))
}

/// `k/n (p %, 95 % CI lo-hi %)`.
pub fn rate(k: u32, n: u32) -> String {
    let (lo, hi) = wilson(k, n);
    let p = if n == 0 { 0.0 } else { 100.0 * k as f64 / n as f64 };
    format!("{k}/{n} ({p:.0} %, {:.0}-{:.0} %)", 100.0 * lo, 100.0 * hi)
}

/// Runs the graph runs and returns every record they wrote.
fn run_graphs(o: &OracleOptions, name: &str) -> Result<(Vec<OracleRecord>, f64, Vec<String>)> {
    if o.trials == 0 || o.tasks.is_empty() {
        bail!("nothing to run: trials and tasks must be non-empty");
    }
    let graph = o.repo.join("graphs").join("oracle.yml");
    if !graph.is_file() {
        bail!("no graph {} (run from the repository root or pass --repo)", graph.display());
    }
    let episodes: Vec<serde_json::Value> = (o.first_trial..o.first_trial + o.trials)
        .flat_map(|t| o.tasks.iter().map(move |task| serde_json::json!({"task": task, "trial": t})))
        .collect();
    let jobs = o.jobs.max(1).min(episodes.len());
    let dir = o.out_dir.join(name);
    if dir.exists() {
        std::fs::remove_dir_all(&dir).with_context(|| format!("clearing {}", dir.display()))?;
    }
    std::fs::create_dir_all(&dir)?;
    let exe = std::env::current_exe().context("locating the dataflow binary")?;
    let started = Instant::now();
    let mut children = Vec::new();
    for j in 0..jobs {
        let mine: Vec<&serde_json::Value> = episodes.iter().skip(j).step_by(jobs).collect();
        let report = std::path::absolute(dir.join(format!("run{j}.jsonl")))?;
        let log = dir.join(format!("run{j}.log"));
        let mut c = Command::new(&exe);
        c.arg("run").arg(&graph).arg("--seed").arg(o.seed.to_string());
        c.arg("--timeout").arg((RUN_START_LIMIT_S + TRIAL_LIMIT_S * mine.len() as f64).to_string());
        c.arg("--set").arg(format!("oracle.episodes={}", serde_json::to_string(&mine)?));
        c.arg("--set").arg(format!("oracle.report_file={}", serde_json::to_string(&report.display().to_string())?));
        c.arg("--set").arg(format!("oracle.agreement.cases_per_step={}", o.cases_per_step));
        c.arg("--set").arg(format!("oracle.seed={}", o.seed));
        c.current_dir(&o.repo);
        dataflow_runtime::supervisor::die_with_parent(&mut c);
        let f = std::fs::File::create(&log)?;
        let child =
            c.stdout(Stdio::from(f.try_clone()?)).stderr(Stdio::from(f)).spawn().context("starting a graph run")?;
        children.push((child, report, log, mine.len() as u32));
    }
    let total = episodes.len() as u32;
    let mut errors = Vec::new();
    let mut finished = vec![false; children.len()];
    let mut last = (u32::MAX, Instant::now() - Duration::from_secs(60));
    while finished.iter().any(|f| !f) {
        for (i, (child, _, log, _)) in children.iter_mut().enumerate() {
            if !finished[i]
                && let Some(status) = child.try_wait()?
            {
                finished[i] = true;
                if !status.success() {
                    errors.push(format!("run {i} ended with {status}; its log: {}", log.display()));
                }
            }
        }
        let done: u32 = children.iter().map(|(_, r, _, n)| count_trials(r).min(*n)).sum();
        if done != last.0 && last.1.elapsed() > Duration::from_secs(20) {
            eprintln!("bench {name}: {done}/{total} trials, {:.1} min", started.elapsed().as_secs_f64() / 60.0);
            last = (done, Instant::now());
        }
        std::thread::sleep(Duration::from_millis(250));
    }
    let mut records = Vec::new();
    for (_, report, _, _) in &children {
        let text = std::fs::read_to_string(report).unwrap_or_default();
        for (n, line) in text.lines().enumerate() {
            records.push(
                serde_json::from_str(line)
                    .with_context(|| format!("{}:{}: not an oracle record", report.display(), n + 1))?,
            );
        }
    }
    Ok((records, started.elapsed().as_secs_f64(), errors))
}

#[derive(Debug, Clone, Default, Serialize)]
struct TaskCeiling {
    feasible: u32,
    trials: u32,
    ci95: (f64, f64),
    infeasible: Vec<String>,
    /// Validations run and accepted over the task's steps.
    validated: u64,
    accepted: u64,
    executed: u32,
}

/// `dataflow bench oracle`: writes oracle.md and returns oracle.json's summary.
pub fn oracle(o: &OracleOptions) -> Result<serde_json::Value> {
    let (records, wall_s, errors) = run_graphs(&OracleOptions { cases_per_step: 0, ..o.clone() }, "oracle")?;
    let trials: Vec<OracleTrial> =
        records.into_iter().filter_map(|r| if let OracleRecord::Trial(t) = r { Some(t) } else { None }).collect();
    let summary = ceiling_summary(o, &trials, wall_s, &errors);
    std::fs::write(o.out_dir.join("oracle.md"), ceiling_markdown(o, &summary))?;
    Ok(summary)
}

fn ceiling_summary(o: &OracleOptions, trials: &[OracleTrial], wall_s: f64, errors: &[String]) -> serde_json::Value {
    let mut per_task: BTreeMap<String, TaskCeiling> = BTreeMap::new();
    for t in trials {
        let c = per_task.entry(t.task.clone()).or_default();
        c.trials += 1;
        c.feasible += t.feasible as u32;
        if !t.feasible {
            c.infeasible.push(format!("trial {}: {}", t.trial, t.reason));
        }
        for s in &t.steps {
            c.validated += s.validated as u64;
            c.accepted += s.accepted as u64;
            c.executed += s.executed.len() as u32;
        }
    }
    for c in per_task.values_mut() {
        c.ci95 = wilson(c.feasible, c.trials);
    }
    let (k, n) = per_task.values().fold((0, 0), |(k, n), c| (k + c.feasible, n + c.trials));
    serde_json::json!({
        "benchmark": "oracle",
        "what": "per task, the trials where some base pose (searched on a grid around each step's target, in X_free) is accepted by the IK validator and then judged a success by the simulator: the ceiling of the manipulation stack",
        "trials_per_task": o.trials, "first_trial": o.first_trial, "seed": o.seed, "jobs": o.jobs,
        "wall_s": wall_s,
        "feasible": k, "trials": n, "ci95": wilson(k, n),
        "tasks": per_task,
        "trials_detail": trials,
        "runs_failed": errors,
    })
}

fn ceiling_markdown(o: &OracleOptions, s: &serde_json::Value) -> String {
    let mut md = format!(
        "# Oracle ceiling: trials where some base pose succeeds\n\n`dataflow bench oracle --trials {} --first-trial {} --seed {}`: for each step, bases within 1.2 m of the target in X_free (0.4 m), facing it with the arm turned by -45..45 deg, validated: first every other point of a 0.05 m grid and every other 15 deg turn (0.1 m, 30 deg), the rest only if none of those succeeds; the best 5 accepted (most accepted neighbours first, 0.15 m apart) executed in the simulator, each after a reset with the earlier steps replayed. Wall time {:.1} min.\n\n| Task | Feasible | 95 % interval | Validated bases | Accepted | Executed |\n|---|---|---|---|---|---|\n",
        o.trials,
        o.first_trial,
        o.seed,
        s["wall_s"].as_f64().unwrap_or(0.0) / 60.0
    );
    for task in TASKS.iter().filter(|t| s["tasks"].get(**t).is_some()) {
        let c = &s["tasks"][*task];
        let (k, n) = (c["feasible"].as_u64().unwrap_or(0) as u32, c["trials"].as_u64().unwrap_or(0) as u32);
        let (lo, hi) = wilson(k, n);
        md.push_str(&format!(
            "| {task} | {k}/{n} | {:.0}-{:.0} % | {} | {} | {} |\n",
            100.0 * lo,
            100.0 * hi,
            c["validated"],
            c["accepted"],
            c["executed"]
        ));
    }
    let (k, n) = (s["feasible"].as_u64().unwrap_or(0) as u32, s["trials"].as_u64().unwrap_or(0) as u32);
    md.push_str(&format!("| **all** | **{}** | | | | |\n\n", rate(k, n)));
    let mut reasons = String::new();
    for task in TASKS {
        for r in s["tasks"].get(task).and_then(|c| c["infeasible"].as_array()).into_iter().flatten() {
            reasons.push_str(&format!("- {task} {}\n", r.as_str().unwrap_or_default()));
        }
    }
    if !reasons.is_empty() {
        md.push_str("Infeasible trials:\n\n");
        md.push_str(&reasons);
    }
    md
}

/// The confusion matrix of the validator's verdicts against the simulator's.
#[derive(Debug, Clone, Default, Serialize)]
struct Confusion {
    accepted_no_collision: u32,
    accepted_collision: u32,
    refused_no_collision: u32,
    refused_collision: u32,
    base_refused: u32,
    /// Refused for a self-collision, which the simulator does not model: not compared.
    refused_self_collision: u32,
}

impl Confusion {
    fn add(&mut self, c: &AgreementCase) {
        match (c.validator_accepts, c.simulator.as_str()) {
            (_, "base_refused") => self.base_refused += 1,
            (false, _) if c.validator_self_collision => self.refused_self_collision += 1,
            (true, "collision") => self.accepted_collision += 1,
            (true, _) => self.accepted_no_collision += 1,
            (false, "collision") => self.refused_collision += 1,
            (false, _) => self.refused_no_collision += 1,
        }
    }
    fn accepted(&self) -> u32 {
        self.accepted_no_collision + self.accepted_collision
    }
    fn executed_free(&self) -> u32 {
        self.accepted_no_collision + self.refused_no_collision
    }
}

/// `dataflow bench agreement`: writes agreement.md and returns agreement.json's summary.
pub fn agreement(o: &OracleOptions) -> Result<serde_json::Value> {
    if o.cases_per_step == 0 {
        bail!("agreement needs --cases >= 1 random cases per step");
    }
    let (records, wall_s, errors) = run_graphs(o, "agreement")?;
    // The same searches ran: their trials are the oracle's ceiling too (oracle.json / .md).
    let trials: Vec<OracleTrial> =
        records.iter().filter_map(|r| if let OracleRecord::Trial(t) = r { Some(t.clone()) } else { None }).collect();
    let ceiling = ceiling_summary(o, &trials, wall_s, &errors);
    std::fs::write(o.out_dir.join("oracle.md"), ceiling_markdown(o, &ceiling))?;
    crate::programs::write_summary("oracle", &ceiling)?;
    let cases: Vec<AgreementCase> =
        records.iter().filter_map(|r| if let OracleRecord::Case(c) = r { Some(c.clone()) } else { None }).collect();
    let mut random = Confusion::default();
    let mut reference = Confusion::default();
    let mut by_task: BTreeMap<String, Confusion> = BTreeMap::new();
    let mut reference_success = (0u32, 0u32);
    for c in &cases {
        if c.reference {
            reference.add(c);
            if c.simulator_success {
                reference_success.1 += 1;
                reference_success.0 += c.validator_accepts as u32;
            }
        } else {
            random.add(c);
            by_task.entry(c.task.clone()).or_default().add(c);
        }
    }
    let precision = (random.accepted_no_collision, random.accepted());
    let recall_random = (random.accepted_no_collision, random.executed_free());
    // Every reference base the simulator executes without collision counts, whatever the
    // validator refused it for (a self-collision included): the recall.
    let free_references: Vec<&AgreementCase> =
        cases.iter().filter(|c| c.reference && c.simulator == "no_collision").collect();
    let recall_reference =
        (free_references.iter().filter(|c| c.validator_accepts).count() as u32, free_references.len() as u32);
    let summary = serde_json::json!({
        "benchmark": "agreement",
        "what": "random (task, trial, base, grasp) cases near each step's target: the validator's verdict at the base against the simulator's execution (no arm_collision) of the validated trajectory, or of the motion by IK alone when the validator refuses; the scenes' reference bases apart; refusals for self-collision (not modelled by the simulator) not compared",
        "trials_per_task": o.trials, "first_trial": o.first_trial, "seed": o.seed, "cases_per_step": o.cases_per_step,
        "wall_s": wall_s,
        "random": random, "random_cases": random.accepted() + random.refused_no_collision + random.refused_collision,
        "accepted_execute_without_collision": {"k": precision.0, "n": precision.1, "rate": ratio(precision), "ci95": wilson(precision.0, precision.1)},
        "free_executions_accepted": {"k": recall_random.0, "n": recall_random.1, "rate": ratio(recall_random), "ci95": wilson(recall_random.0, recall_random.1)},
        "reference": reference,
        "reference_free_executions_accepted": {"k": recall_reference.0, "n": recall_reference.1, "rate": ratio(recall_reference), "ci95": wilson(recall_reference.0, recall_reference.1)},
        "reference_successes_accepted": {"k": reference_success.0, "n": reference_success.1, "rate": ratio(reference_success)},
        "by_task": by_task,
        "cases": cases,
        "runs_failed": errors,
    });
    let mut md = format!(
        "# The IK validator against the simulator's judge\n\n`dataflow bench agreement --trials {} --cases {}`: per step, {} random bases 0.3-1.0 m from the target in X_free, turned up to 30 deg from facing it, a random grasp; the validator asked at that base; the simulator executes the validated trajectory, or the motion by IK alone when the validator refuses. Wall time {:.1} min.\n\n| validator \\ simulator | no collision | collision |\n|---|---|---|\n| accepts | {} | {} |\n| refuses | {} | {} |\n\n(not compared: bases the simulator refused to stand on {}; refused for a self-collision of the robot, which the simulator does not model, {})\n\n",
        o.trials,
        o.cases_per_step,
        o.cases_per_step,
        wall_s / 60.0,
        random.accepted_no_collision,
        random.accepted_collision,
        random.refused_no_collision,
        random.refused_collision,
        random.base_refused,
        random.refused_self_collision
    );
    md.push_str(&format!(
        "- Of the motions the validator accepts, executed without collision: {}\n",
        rate(precision.0, precision.1)
    ));
    md.push_str(&format!(
        "- Of the random motions the simulator executes without collision, accepted: {}\n",
        rate(recall_random.0, recall_random.1)
    ));
    md.push_str(&format!(
        "- Of the scenes' reference bases the simulator executes without collision, accepted: {}\n",
        rate(recall_reference.0, recall_reference.1)
    ));
    md.push_str(&format!(
        "- Of the reference bases the simulator executes with success, accepted: {}\n\n",
        rate(reference_success.0, reference_success.1)
    ));
    md.push_str("| task | accepts, no collision | accepts, collision | refuses, no collision | refuses, collision |\n|---|---|---|---|---|\n");
    for (t, c) in &by_task {
        md.push_str(&format!(
            "| {t} | {} | {} | {} | {} |\n",
            c.accepted_no_collision, c.accepted_collision, c.refused_no_collision, c.refused_collision
        ));
    }
    let wrong: Vec<&AgreementCase> =
        cases.iter().filter(|c| c.validator_accepts && c.simulator == "collision").collect();
    if !wrong.is_empty() {
        md.push_str("\nAccepted motions the simulator judged a collision:\n\n");
        for c in wrong {
            md.push_str(&format!(
                "- {} trial {} step {} base ({:.3}, {:.3}, {:.1} deg): {}\n",
                c.task,
                c.trial,
                c.step,
                c.base.x,
                c.base.y,
                c.base.yaw.to_degrees(),
                c.simulator_detail
            ));
        }
    }
    std::fs::write(o.out_dir.join("agreement.md"), md)?;
    Ok(summary)
}

fn ratio((k, n): (u32, u32)) -> Option<f64> {
    (n > 0).then(|| k as f64 / n as f64)
}
