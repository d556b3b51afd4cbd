//! The `ik` benchmark, TRAC-IK's method: random joint vectors within the limits -> FK -> IK
//! from a random seed; times include failures. In the same run pybullet's
//! `calculateInverseKinematics` (with restarts, same tolerance) solves a random subset of the
//! same targets (`scripts/bench_pybullet_ik.py` through `<repo>/.venv/bin/python`), and the
//! collision checker's throughput is measured on random configurations in a cluttered scene.

use std::path::PathBuf;
use std::time::Instant;

use dataflow_api::rng::SplitMix64;
use nalgebra::Isometry3;
use serde::Deserialize;

use crate::collision::{CollisionConfig, CollisionModel};
use crate::ik::{IkConfig, IkSolver, IkTarget, default_tip_from_tool, thread_cpu_ns};
use crate::model::{RobotModel, find_tiago_urdf};

/// Parameters of [`bench_ik`].
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IkBenchParams {
    pub trials: usize,
    /// Size of the pybullet subset (0 skips the peer). 500 is the reported figure's size.
    pub pybullet_subset: usize,
    /// pybullet restarts per target after the first attempt.
    pub pybullet_restarts: usize,
    pub collision_checks: usize,
    pub seed: u64,
    /// IK settings (default: [`IkConfig::default`]).
    pub ik: IkConfig,
    /// Repository root (for `.venv` and the URDF); default: from this crate's manifest dir.
    pub repo: Option<PathBuf>,
}

impl Default for IkBenchParams {
    fn default() -> Self {
        IkBenchParams {
            trials: 10_000,
            pybullet_subset: 500,
            pybullet_restarts: 10,
            collision_checks: 20_000,
            seed: 1,
            ik: IkConfig::default(),
            repo: None,
        }
    }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i]
}

/// Runs the benchmark; `params` is a JSON object of [`IkBenchParams`] fields (`null` = defaults).
pub fn bench_ik(params: &serde_json::Value) -> Result<serde_json::Value, String> {
    let p: IkBenchParams = if params.is_null() {
        IkBenchParams::default()
    } else {
        serde_json::from_value(params.clone()).map_err(|e| format!("bench params: {e}"))?
    };
    let repo = p.repo.clone().unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../.."));
    let urdf = find_tiago_urdf(None, Some(&repo)).map_err(|e| e.to_string())?;
    let model = RobotModel::tiago_left(&urdf).map_err(|e| e.to_string())?;
    let config = p.ik.clone();
    let mut solver = IkSolver::new(model.clone(), default_tip_from_tool(), config.clone(), p.seed);
    let mut rng = SplitMix64::new(p.seed ^ 0x5eed);
    let random_q =
        |rng: &mut SplitMix64| -> Vec<f64> { model.joints.iter().map(|j| rng.range(j.lower, j.upper)).collect() };

    // IK trials.
    let mut times = Vec::with_capacity(p.trials);
    let mut cpu_times = Vec::with_capacity(p.trials);
    let mut ok = 0usize;
    let mut targets = Vec::with_capacity(p.trials);
    let mut pos_err_max: f64 = 0.0;
    let mut failures = std::collections::BTreeMap::new();
    for _ in 0..p.trials {
        let q_true = random_q(&mut rng);
        let seed = random_q(&mut rng);
        let target = IkTarget { base_from_tool: solver.fk_tool(&q_true), free_axis_rotation: false };
        let (t0, c0) = (Instant::now(), thread_cpu_ns());
        let r = solver.solve(&target, &seed);
        cpu_times.push((thread_cpu_ns() - c0) as f64 / 1e3);
        times.push(t0.elapsed().as_secs_f64() * 1e6);
        if let Err(e) = &r {
            let key = e.to_string().split(':').next().unwrap_or("").to_string();
            *failures.entry(key).or_insert(0usize) += 1;
        }
        if let Ok(s) = r {
            // Independent check of the returned solution.
            let (dp, dr) = IkSolver::pose_error(&target, &solver.fk_tool(&s.q));
            if dp <= config.position_tolerance_m
                && dr <= config.rotation_tolerance_rad
                && model.within_limits(&s.q, 1e-12)
            {
                ok += 1;
                pos_err_max = pos_err_max.max(dp);
            }
        }
        targets.push((model.fk_tip(&q_true), seed));
    }
    let mean = times.iter().sum::<f64>() / times.len().max(1) as f64;
    let cpu_mean = cpu_times.iter().sum::<f64>() / cpu_times.len().max(1) as f64;
    times.sort_by(f64::total_cmp);
    cpu_times.sort_by(f64::total_cmp);

    // Out of reach: 3 m in front of the robot at shoulder height.
    let far = IkTarget { base_from_tool: Isometry3::translation(3.0, 0.0, 1.0), free_axis_rotation: false };
    let far_seed = random_q(&mut rng);
    let (t0, c0) = (Instant::now(), thread_cpu_ns());
    let far_result = solver.solve(&far, &far_seed);
    let far_cpu_us = (thread_cpu_ns() - c0) as f64 / 1e3;
    let far_us = t0.elapsed().as_secs_f64() * 1e6;

    // Collision throughput: base at the origin, a 4 m x 4 m grid with a table-like block and
    // a wall in reach, plus one object box.
    let collision = CollisionModel::build(&model, &CollisionConfig::default()).map_err(|e| e.to_string())?;
    let mut collision = collision;
    let (w, h, res) = (80usize, 80usize, 0.05);
    let mut cells = vec![0u8; w * h];
    for row in 0..h {
        for col in 0..w {
            let (x, y) = (-2.0 + (col as f64 + 0.5) * res, -2.0 + (row as f64 + 0.5) * res);
            if (0.6..0.9).contains(&x) && (-0.4..0.6).contains(&y) || (-0.8..-0.7).contains(&y) {
                cells[row * w + col] = 100;
            }
        }
    }
    let heights = cells.iter().map(|&c| if c == 100 { 0.75 } else { 0.0 }).collect();
    let grid = dataflow_api::messages::sensor::OccupancyGrid {
        width: w as u32,
        height: h as u32,
        resolution: res as f32,
        origin_x: -2.0,
        origin_y: -2.0,
        cells,
        heights: Some(heights),
    };
    use dataflow_api::messages::sim::{JudgeSettings, ObjectGeometry, PartGeometry, PrimitiveShape};
    let boxed = ObjectGeometry {
        name: "box".into(),
        pose: dataflow_api::messages::sensor::Pose3 {
            translation: [0.5, 0.4, 0.9],
            rotation_xyzw: [0.0, 0.0, 0.0, 1.0],
        },
        movable: false,
        parts: vec![PartGeometry {
            name: "box".into(),
            shape: PrimitiveShape::Box,
            size: [0.2, 0.2, 0.2],
            pose: dataflow_api::messages::sensor::Pose3 {
                translation: [0.5, 0.4, 1.0],
                rotation_xyzw: [0.0, 0.0, 0.0, 1.0],
            },
        }],
        articulation: None,
    };
    let judge = JudgeSettings { contact_tolerance_m: 0.005, joint_step: 0.03 };
    let far = Isometry3::translation(9.0, 9.0, 0.0);
    let world = crate::scene::World::build(
        Some(&grid),
        &[boxed],
        &judge,
        None,
        "none",
        &far,
        &[],
        &crate::scene::SceneSettings::default(),
    )?;
    let situation = crate::scene::Situation::default();
    let configs: Vec<Vec<f64>> = (0..p.collision_checks).map(|_| random_q(&mut rng)).collect();
    let world_from_base = Isometry3::identity();
    let (t0, c0) = (Instant::now(), thread_cpu_ns());
    let mut colliding = 0usize;
    for q in &configs {
        let tool = world_from_base * solver.fk_tool(q);
        colliding +=
            collision.check_world(&model, q, &world_from_base, &tool, &world, &situation, true).is_some() as usize;
    }
    let cpu_secs = (thread_cpu_ns() - c0) as f64 / 1e9;
    let secs = t0.elapsed().as_secs_f64();
    let checks_per_s = configs.len() as f64 / cpu_secs;
    let checks_per_wall_s = configs.len() as f64 / secs;

    // One reachability query as the planner would ask it: 2.4 m square at 0.1 m, 8 yaws.
    let reach_config = crate::operators::ReachabilityConfig::default();
    let validator = crate::validator::Validator::from_model(model.clone(), reach_config.model.clone())
        .map_err(|e| e.to_string())?;
    let mut reach = crate::reachability::Reachability::new(validator);
    let grasp_q = [0.2, 0.5, 0.3, 0.0, 1.2, 0.0, 0.0, 0.0];
    let world_from_grasp = solver.fk_tool(&grasp_q);
    let query = dataflow_api::messages::kinematics::ReachabilityQuery {
        query_id: 1,
        grasp: crate::validator::iso_to_pose3(&world_from_grasp),
        free_axis_rotation: false,
        center: [world_from_grasp.translation.x, world_from_grasp.translation.y],
        half_extent_m: 1.2,
        step_m: 0.1,
        yaws: (0..8).map(|k| k as f64 * std::f64::consts::FRAC_PI_4).collect(),
    };
    let (t0, c0) = (Instant::now(), thread_cpu_ns());
    let answer = reach.query(&query, None).map_err(|e| e.to_string())?;
    let reach_cpu_ms = (thread_cpu_ns() - c0) as f64 / 1e6;
    let reach_wall_ms = t0.elapsed().as_secs_f64() * 1e3;
    let t1 = Instant::now();
    let cached = reach
        .query(&dataflow_api::messages::kinematics::ReachabilityQuery { query_id: 2, ..query }, None)
        .map_err(|e| e.to_string())?;
    let cached_us = t1.elapsed().as_secs_f64() * 1e6;

    // pybullet peer on a random subset of the same targets.
    let (pb_rate, pb_p50, pb_mean, pb_n) = if p.pybullet_subset > 0 {
        let mut idx: Vec<usize> = (0..targets.len()).collect();
        // Fisher-Yates with the bench's generator.
        for i in (1..idx.len()).rev() {
            let j = rng.below(i + 1);
            idx.swap(i, j);
        }
        idx.truncate(p.pybullet_subset.min(targets.len()));
        let list: Vec<serde_json::Value> = idx
            .iter()
            .map(|&i| {
                let (tip, seed) = &targets[i];
                let c = tip.rotation.coords;
                serde_json::json!({"translation": tip.translation.vector.as_slice(), "rotation_xyzw": [c[0], c[1], c[2], c[3]], "seed_q": seed})
            })
            .collect();
        let spec = serde_json::json!({
            "chain": model.joint_names(), "tip_link": model.tip_link, "restarts": p.pybullet_restarts,
            "position_tolerance_m": config.position_tolerance_m, "rotation_tolerance_rad": config.rotation_tolerance_rad,
            "seed": p.seed, "targets": list,
        });
        let dir = std::env::temp_dir().join(format!("bench_ik_{}", std::process::id()));
        std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
        let (spec_path, out_path) = (dir.join("targets.json"), dir.join("pybullet.json"));
        std::fs::write(&spec_path, spec.to_string()).map_err(|e| e.to_string())?;
        let python = repo.join(".venv/bin/python");
        let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scripts/bench_pybullet_ik.py");
        let status = std::process::Command::new(&python)
            .arg(&script)
            .arg(&spec_path)
            .arg(&out_path)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .status()
            .map_err(|e| format!("cannot run {}: {e}", python.display()))?;
        if !status.success() {
            return Err(format!("{} {} failed: {status}", python.display(), script.display()));
        }
        let out: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&out_path).map_err(|e| e.to_string())?)
                .map_err(|e| e.to_string())?;
        let _ = std::fs::remove_dir_all(&dir);
        (out["success_rate"].clone(), out["p50_us"].clone(), out["mean_us"].clone(), out["n"].clone())
    } else {
        (serde_json::Value::Null, serde_json::Value::Null, serde_json::Value::Null, serde_json::json!(0))
    };

    let p50 = percentile(&cpu_times, 0.5);
    Ok(serde_json::json!({
        "trials": p.trials,
        "success_rate": ok as f64 / p.trials.max(1) as f64,
        "p50_us": p50,
        "p99_us": percentile(&cpu_times, 0.99),
        "mean_us": cpu_mean,
        "max_us": cpu_times.last().copied().unwrap_or(f64::NAN),
        "timing": "p50/p99/mean/max_us and collision_checks_per_s are per thread CPU time (the machine is shared: preemption inflates wall time); *_wall_* are wall clock",
        "p50_wall_us": percentile(&times, 0.5),
        "p99_wall_us": percentile(&times, 0.99),
        "mean_wall_us": mean,
        "max_position_error_m": pos_err_max,
        "failures": failures,
        "time_budget_us": config.time_budget_us,
        "pybullet_success_rate": pb_rate,
        "pybullet_p50_us": pb_p50,
        "pybullet_mean_us": pb_mean,
        "pybullet_n": pb_n,
        "pybullet_restarts": p.pybullet_restarts,
        "speedup_p50_wall_vs_pybullet": pb_p50.as_f64().map(|v| v / percentile(&times, 0.5)),
        "collision_checks_per_s": checks_per_s,
        "collision_checks_per_wall_s": checks_per_wall_s,
        "collision_configs": configs.len(),
        "collision_colliding_fraction": colliding as f64 / configs.len().max(1) as f64,
        "collision_pairs_checked": collision.pairs.len(),
        "collision_pairs_always_colliding": collision.always_colliding.len(),
        "reachability_query_cells": answer.cells.len(),
        "reachability_query_reachable": answer.reachable_count,
        "reachability_query_cpu_ms": reach_cpu_ms,
        "reachability_query_wall_ms": reach_wall_ms,
        "reachability_cached_answer_wall_us": cached_us,
        "reachability_cached": cached.cached,
        "out_of_reach_3m_us": far_cpu_us,
        "out_of_reach_3m_wall_us": far_us,
        "out_of_reach_3m_result": match far_result { Err(e) => e.to_string(), Ok(_) => "solved (wrong)".into() },
        "pybullet_timing": "wall clock per target (pybullet in its own process)",
    }))
}
