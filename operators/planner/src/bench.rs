//! The `planner` benchmark: one full coarse-to-fine optimisation (T = 4, N = 1000) with an
//! instant ranker (no VLM time), and A* on a 200 x 200 map. Medians over repeated runs.
//!
//! `reach_round_p50_ms` (issue 13): one round of the sampler with the reachability term as
//! w_geo (`geometric: reachability`), N = 1000 fresh candidates scored by
//! `dataflow_kinematics::reach_term` on the bench map with heights, two grasps on the object's
//! handle; the median over every round of several optimisations (budget: 100 ms).
//!
//! `optimize_with_render_p50_ms` (the same loop including the Obstacle Map+ rendering of each
//! round) needs the renderer of `operators/projection`; this crate does not depend on it, so the
//! field is `null` here and the lead fills it where both crates meet.

use std::time::Instant;

use dataflow_api::geometry::GridFrame;
use dataflow_api::messages::planning::{CandidateRanking, CandidateSet};
use dataflow_api::messages::sensor::{OccupancyGrid, Pose2};

use crate::astar::{Goal, GoalShape, astar};
use crate::grid::{InflationConfig, NavGrid};
use crate::navigation::{PlannerSettings, coarse_navigation};
use crate::reach::ReachInputs;
use crate::rrt_star::{RrtStarConfig, rrt_star};
use crate::sampler::{GeometricTerm, Next, Sampler, SamplerConfig};
use dataflow_api::messages::sensor::Pose3;
use dataflow_kinematics::reach_term::{ReachTerm, ReachTermConfig};

/// A 10 m x 10 m room at 0.05 m (200 x 200): walls, furniture, the target object at (5, 6).
pub fn bench_map() -> OccupancyGrid {
    let boxes: [([f64; 2], [f64; 2]); 6] = [
        ([4.4, 5.7], [5.6, 6.3]), // the object (a dishwasher-sized box)
        ([1.0, 2.0], [3.0, 2.6]),
        ([6.5, 1.0], [7.1, 4.0]),
        ([2.0, 7.5], [3.5, 9.0]),
        ([7.5, 6.5], [9.0, 7.0]),
        ([4.0, 3.0], [5.0, 3.4]),
    ];
    let res = 0.05;
    let cells = (0..200)
        .flat_map(|row| (0..200).map(move |col| (col, row)))
        .map(|(col, row)| {
            let (x, y) = ((col as f64 + 0.5) * res, (row as f64 + 0.5) * res);
            let wall = !(0.2..9.8).contains(&x) || !(0.2..9.8).contains(&y);
            let furniture = boxes.iter().any(|(lo, hi)| x >= lo[0] && x <= hi[0] && y >= lo[1] && y <= hi[1]);
            if wall || furniture { 100 } else { 0 }
        })
        .collect();
    OccupancyGrid {
        width: 200,
        height: 200,
        resolution: res as f32,
        origin_x: 0.0,
        origin_y: 0.0,
        cells,
        heights: None,
    }
}

/// X_free of the bench map: cells at least 0.4 m from every obstacle.
pub fn bench_x_free(map: &OccupancyGrid) -> OccupancyGrid {
    let nav = NavGrid::inflate(map, InflationConfig { robot_radius: 0.4, unknown_is_free: false })
        .expect("bench map is valid");
    OccupancyGrid { cells: nav.blocked.iter().map(|&b| if b { 100 } else { 0 }).collect(), ..map.clone() }
}

/// An instant ranker that prefers candidates near the object's front (y < 5.7 side).
fn instant_ranking(set: &CandidateSet) -> CandidateRanking {
    let preferred = [5.0, 4.9];
    let mut order: Vec<usize> = (0..set.candidates.len()).collect();
    let d = |i: usize| (set.candidates[i].x - preferred[0]).hypot(set.candidates[i].y - preferred[1]);
    order.sort_by(|&a, &b| d(a).total_cmp(&d(b)));
    CandidateRanking {
        optimisation: set.optimisation,
        round: set.round,
        ranked: order.iter().take(set.ranking_size as usize).map(|&i| set.candidates[i].index).collect(),
        backend: Some("bench-instant".into()),
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// The bench map as an obstacle map with heights: furniture 0.85 m (a counter), walls unknown
/// (NaN: as tall as anything).
pub fn bench_obstacles(map: &OccupancyGrid) -> OccupancyGrid {
    let frame = GridFrame::of(map);
    let heights = (0..frame.len())
        .map(|i| {
            let [x, y] = frame.cell_center(frame.cell_at(i));
            match map.cells[i] {
                100 if (0.2..9.8).contains(&x) && (0.2..9.8).contains(&y) => 0.85,
                100 => f32::NAN,
                _ => 0.0,
            }
        })
        .collect();
    OccupancyGrid { heights: Some(heights), ..map.clone() }
}

/// Per-round times (ms) of the sampler with the reachability term: `optimisations` full runs
/// (T = 4, N = 1000, instant ranker), each round timed alone (drawing, scoring, resampling).
/// Returns (round times, the term's threads, the step set-up times).
pub fn reach_rounds(optimisations: u64) -> Result<(Vec<f64>, usize, Vec<f64>), String> {
    let map = bench_map();
    let x_free = bench_x_free(&map);
    let obstacles = bench_obstacles(&map);
    let g = [5.0, 5.68];
    // Two grasps on a horizontal handle on the object's front face (y = 5.7), 0.66 m high:
    // approach (tool z) +y into the face, tool x along the bar (world x).
    let q = std::f64::consts::FRAC_1_SQRT_2;
    let grasp = |x: f64| Pose3 { translation: [x, 5.68, 0.66], rotation_xyzw: [-q, 0.0, 0.0, q] };
    let grasps = [grasp(4.9), grasp(5.1)];
    let config = SamplerConfig { geometric: GeometricTerm::Reachability, ..SamplerConfig::default() };
    let term = ReachTerm::new(ReachTermConfig::default()).map_err(|e| e.to_string())?;
    let threads = term.threads();
    let mut sampler = Sampler::with_reach(config, Box::new(term)).map_err(|e| e.to_string())?;
    let (mut rounds, mut setup) = (Vec::new(), Vec::new());
    for seed in 0..optimisations {
        let inputs = ReachInputs {
            obstacles: &obstacles,
            grasps: &grasps,
            free_axis_rotation: false,
            free_yaw: false,
            yaw_axis: [5.0, 6.0],
            target_point: [g[0], g[1], 0.66],
            seed,
        };
        let t = Instant::now();
        sampler.begin_reach(&inputs).map_err(|e| e.to_string())?;
        setup.push(ms(t));
        let t = Instant::now();
        let mut set = sampler.start(g, &x_free, seed).map_err(|e| e.to_string())?;
        rounds.push(ms(t));
        loop {
            let ranking = instant_ranking(&set);
            let t = Instant::now();
            let step = sampler.on_ranking(&ranking).map_err(|e| e.to_string())?;
            match step.next {
                Next::Round(s) => {
                    rounds.push(ms(t));
                    set = s;
                }
                Next::Done(_) => break,
            }
        }
    }
    Ok((rounds, threads, setup))
}

/// Runs the benchmark; the JSON goes to `target/bench/planner.json` (written by the caller).
pub fn bench_planner() -> Result<serde_json::Value, String> {
    let map = bench_map();
    let x_free = bench_x_free(&map);
    let g = [5.0, 5.68]; // the handle, on the object's front face
    let config = SamplerConfig::default();

    let runs = 101;
    let mut optimise = Vec::with_capacity(runs);
    let mut accepted = 0u64;
    let mut drawn = 0u64;
    let mut last_pose = None;
    for seed in 0..runs as u64 {
        let t = Instant::now();
        let mut sampler = Sampler::new(config.clone()).map_err(|e| e.to_string())?;
        let mut set = sampler.start(g, &x_free, seed).map_err(|e| e.to_string())?;
        let placement = loop {
            let step = sampler.on_ranking(&instant_ranking(&set)).map_err(|e| e.to_string())?;
            accepted += step.record.accepted as u64;
            drawn += step.record.drawn;
            match step.next {
                Next::Round(s) => set = s,
                Next::Done(p) => break p,
            }
        };
        optimise.push(ms(t));
        last_pose = Some(placement.outcome);
    }

    let nav = NavGrid::inflate(&map, InflationConfig { robot_radius: 0.3, unknown_is_free: false })
        .map_err(|e| e.to_string())?;
    let frame: GridFrame = nav.frame;
    let start = frame.cell_of(0.8, 0.8).ok_or("start off the map")?;
    let goal_cell = frame.cell_of(9.2, 9.2).ok_or("goal off the map")?;
    let goal = Goal::new(&nav, GoalShape::Cell(goal_cell), None).map_err(|e| e.to_string())?;
    let mut astar_ms = Vec::new();
    let mut astar_cost = 0.0;
    let mut expanded = 0;
    for _ in 0..21 {
        let t = Instant::now();
        let path = astar(&nav, start, &goal).map_err(|e| e.to_string())?;
        astar_ms.push(ms(t));
        astar_cost = path.cost;
        expanded = path.expanded;
    }
    let start_pose = Pose2 { x: 0.8, y: 0.8, yaw: 0.0 };
    let mut nav_ms = Vec::new();
    for _ in 0..21 {
        let t = Instant::now();
        coarse_navigation(&map, &start_pose, [5.0, 6.0], [0.0, 1.5], &PlannerSettings::default(), 0)
            .map_err(|e| e.to_string())?;
        nav_ms.push(ms(t));
    }
    let rrt_goal = Goal::new(&nav, GoalShape::Annulus { centre: [9.2, 9.2], r_in: 0.0, r_out: 0.2 }, None)
        .map_err(|e| e.to_string())?;
    let mut rrt_ms = Vec::new();
    let mut rrt_cost = 0.0;
    let rrt_config = RrtStarConfig::default();
    for seed in 0..5 {
        let t = Instant::now();
        let path = rrt_star(&nav, [0.8, 0.8], &rrt_goal, &rrt_config, seed).map_err(|e| e.to_string())?;
        rrt_ms.push(ms(t));
        rrt_cost = path.cost;
    }

    // Without the robot model (no URDF found) the series says why instead of failing the rest.
    let reach = match reach_rounds(5) {
        Ok((rounds, threads, setup)) => serde_json::json!({
            "reach_round_p50_ms": median(rounds.clone()),
            "reach_round_max_ms": rounds.iter().copied().fold(0.0, f64::max),
            "reach_rounds_timed": rounds.len(),
            "reach_threads": threads,
            "reach_step_setup_p50_ms": median(setup),
            "reach_setting": "one sampler round with geometric: reachability (N = 1000 fresh candidates, each scored by IK of 2 grasps + a collision check against the bench map with heights; 3 IK attempts, no time budget), 5 optimisations x 4 rounds, instant ranker",
        }),
        Err(e) => serde_json::json!({"reach_round_p50_ms": null, "reach_error": e}),
    };
    let mut out = serde_json::json!({
        "benchmark": "planner",
        "optimize_p50_ms": median(optimise.clone()),
        "optimize_runs": runs,
        "optimize_max_ms": optimise.iter().copied().fold(0.0, f64::max),
        "optimize_setting": "T=4, N=1000 accepted, N_sample=20, K=3/5, instant ranker (no VLM time), X_free = 0.4 m clearance on a 200x200 map",
        "mean_draws_per_round": drawn as f64 / (runs as f64 * 4.0),
        "mean_accepted_per_round": accepted as f64 / (runs as f64 * 4.0),
        "optimize_with_render_p50_ms": null,
        "optimize_with_render_note": "needs the Obstacle Map+ renderer (operators/projection); filled by the lead",
        "astar_p50_ms": median(astar_ms),
        "astar_setting": "200x200 map at 0.05 m, inflated by 0.3 m (inflation not timed), corner to corner",
        "astar_cost_m": astar_cost,
        "astar_expanded": expanded,
        "coarse_navigation_p50_ms": median(nav_ms),
        "coarse_navigation_setting": "inflation + A* to within 1.5 m of the object, 200x200 map",
        "rrt_star_p50_ms": median(rrt_ms),
        "rrt_star_setting": "3000 iterations (its only bound), same map, corner to corner",
        "rrt_star_cost_m": rrt_cost,
        "targets": {"optimize_p50_ms": 5.0, "optimize_with_render_p50_ms": 20.0, "reach_round_p50_ms": 100.0},
        "last_outcome": last_pose,
    });
    if let (Some(out), serde_json::Value::Object(reach)) = (out.as_object_mut(), reach) {
        out.extend(reach);
    }
    Ok(out)
}
