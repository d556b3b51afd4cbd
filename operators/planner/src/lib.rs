//! Base placement planning: the paper's coarse-to-fine sampler (Algorithm 1 and its appendix
//! hyper-parameters), coarse navigation (A*), and the baselines it is compared with
//! (Object Center / Affordance Point + A* / RRT*, PIVOT(I), PIVOT(M+, I_aff)).
//!
//! Pure cores (no transport, no clock: every search is bounded by counts of iterations, draws or
//! cells, so a result never depends on the machine's speed or load):
//! * [`sampler`]: [`sampler::Sampler`], a state machine: `start(g, x_free, seed)` gives round
//!   1's [`CandidateSet`](dataflow_api::messages::planning::CandidateSet);
//!   `on_ranking(ranking)` gives the round's record and `Next::Round(set)` or
//!   `Next::Done(placement)`. [`sampler::SamplerConfig`] holds every parameter, defaults = the
//!   paper's table; `SamplerConfig::fixed_alpha(a)` gives the ablation variants (a = 0, 0.5, 1).
//! * [`pivot`]: the PIVOT baselines as the same kind of state machine.
//! * [`reach`]: the seam of the reachability term (issue 13), [`reach::ReachScorer`]; the
//!   operator fills it with `dataflow_kinematics::reach_term::ReachTerm` (why this direction:
//!   the module docs).
//! * [`astar`], [`rrt_star`], [`navigation`]: grid A* (8-connected, octile heuristic for a cell,
//!   distance-to-annulus for goal regions; no corner cutting), RRT* (rewiring, seeded, bounded by
//!   its iteration count only), coarse navigation and the fixed-distance baselines.
//! * [`math`]: Phi, alpha_t, sigma_s in closed form (tail-safe log of Phi); [`grid`]: X_free
//!   and the inflated global map.
//!
//! ```
//! use dataflow_api::messages::planning::CandidateRanking;
//! use dataflow_api::messages::sensor::OccupancyGrid;
//! use dataflow_planner::sampler::{Next, Sampler, SamplerConfig};
//!
//! // X_free: 4 m x 4 m at 0.05 m, free outside a 0.3 m disc (the object) at the origin.
//! let centre = |i: usize| (-2.0 + ((i % 80) as f64 + 0.5) * 0.05, -2.0 + ((i / 80) as f64 + 0.5) * 0.05);
//! let cells = (0..80 * 80).map(|i| { let (x, y) = centre(i); if x.hypot(y) > 0.3 { 0 } else { 100 } }).collect();
//! let x_free = OccupancyGrid { width: 80, height: 80, resolution: 0.05, origin_x: -2.0, origin_y: -2.0, cells, heights: None };
//!
//! let mut sampler = Sampler::new(SamplerConfig::default())?;
//! let mut set = sampler.start([0.0, 0.0], &x_free, 42)?; // g = (0, 0), seed 42
//! let placement = loop {
//!     // A stand-in for the VLM: the first `ranking_size` candidates.
//!     let ranked = set.candidates.iter().take(set.ranking_size as usize).map(|c| c.index).collect();
//!     let ranking = CandidateRanking { optimisation: set.optimisation, round: set.round, ranked, backend: None };
//!     match sampler.on_ranking(&ranking)?.next {
//!         Next::Round(next) => set = next,
//!         Next::Done(placement) => break placement,
//!     }
//! };
//! assert_eq!(placement.rounds_done, 4);
//! # Ok::<(), dataflow_planner::PlannerError>(())
//! ```
//!
//! # Choices where the paper is ambiguous (all in [`sampler::SamplerConfig`])
//! * **N accepted vs drawn**: N = 1000 candidates are *accepted* (within r_max of g and in
//!   X_free); draws continue until N are accepted or `max_draws` (200 000) are spent. With fewer
//!   than N the round goes on and the record says how many were drawn and accepted; with none the
//!   result is `NoCandidateAccepted`. "No free cell within r_max" is checked first, exactly
//!   (cell squares intersecting the disk), and is its own error.
//! * **Fresh candidates every round**: Algorithm 1 samples N candidates inside the loop, so every
//!   round draws a new set from N(g, sigma_sample^2 I); only mu and sigma_s carry over.
//! * **Resampling "without replacement"**: N_sample = 20 distinct candidates are drawn with
//!   probability proportional to w by the Gumbel-top-k trick (equivalent to 20 sequential draws
//!   without replacement, renormalising after each). Weights are handled as logarithms, so a
//!   round whose weights all underflow in linear scale still resamples correctly.
//! * **Round index base**: rounds are `t = 1..=T` as in Algorithm 1, and both
//!   `alpha_t = alpha_max / (1 + exp(-gamma (t - T/2)))` and `sigma_s(t) = 0.2 * 0.8^t` are
//!   evaluated at that t for the round being scored (round 2 uses mu_1 with sigma_s = 0.128).
//!   `round_index_origin: 0` shifts both to `t - 1`.
//! * **Final rule**: the top 5 of round T; the 2 farthest from the mean of those 5 are dropped in
//!   one pass (ties: the lower-ranked first); the mean of the other 3 is x*. If x* is not in
//!   X_free the nearest of the 3 kept candidates is used and the placement says so
//!   (`fallback`, with the reason and the rejected point). The pose faces g.
//! * **Fewer candidates than asked**: the set's `ranking_size` is `min(K or 5, shown)`.
//! * **Ours + reachability** (issue 13, not the paper's; off by default, so the paper's method
//!   is unchanged): `geometric: reachability` *replaces* w_geo, the distance window around r*,
//!   by R(x), the arm's reachability of the base the placement would take at x (facing g with
//!   the arm): the mean over G_t of `0.5 + 0.5 * margin` for each grasp with a collision-free
//!   IK solution against the perceived obstacle map, 0 without one. Replaced, not multiplied
//!   (`distance_times_reachability` is there to compare): r* stands in for "the arm can act
//!   from here", which R measures per task (the scenes' reference bases are 0.55-0.78 m from
//!   their targets), and R already falls to 0 beyond the arm's reach. Not measured against
//!   each other in `dataflow bench tasks` yet. The weight uses `max(R, reach_floor)` (1e-3),
//!   so a round with no reachable candidate still shows 20. `semantic: false` (the
//!   reachability-only ablation): w_sem = 1 and each round's picks are the shown candidates
//!   of highest weight instead of the VLM's. The term is visible in the records through the
//!   weights: with `alpha: {fixed: 1}` each scored `w` is `max(R, floor)` itself.
//! * **A ranking that fails validation** (too short, unknown or duplicate index, wrong round)
//!   leaves the core's optimisation in flight; the operator then fails the placement with the
//!   typed cause (the VLM ranker owns retries).
//!
//! # Operators
//!
//! Each is one [`BuiltinOperator`](dataflow_api::BuiltinOperator) type (the table in
//! [`operators`]); its config's [`Validate`](dataflow_api::Validate) checks every range the
//! cores check, at the field's path (`sampler.r_star`, `planning.rrt_star.step`), so
//! `dataflow check` reports them; its port names are constants ([`operators::loop_port`],
//! [`operators::navigation_port`], [`operators::fixed_distance_port`]).
//!
//! ## `coarse-to-fine-sampler` (config [`operators::SamplerNodeConfig`]: `sampler:` + `wiring:`)
//! and `pivot-sampler` (config [`operators::PivotNodeConfig`]: `pivot:` + `wiring:`)
//!
//! | input | kind | what |
//! |---|---|---|
//! | `task` | Task | the trial being run: its (task, trial) seed the optimisations (below) |
//! | `affordance_point` | PointChoice (default) or Points (`wiring.point_input: points`) | g; its (x, y) is used |
//! | `x_free` | OccupancyGrid | X_free, world-aligned, 0 = in X_free |
//! | `ranking` | CandidateRanking (default; matched by optimisation id, empty = failed VLM query) or the `vlm-ranker`'s Ranking (`wiring.ranking_input: vlm_ranking`; matched by step) | the round's picks, best first |
//! | `camera` | CameraInfo | PIVOT(I) only (`images: rgb`): which candidates are visible in the RGB image |
//! | `obstacles` | OccupancyGrid with heights | `sampler.geometric` other than `distance` only: the perceived obstacle map (`local_map/obstacles`); one published before the latest X_free is not used |
//! | `ground_truth` | GroundTruth | the same: G_t of the step (`grasps`, `free_axis_rotation`, `free_yaw`), nothing else; it must be the current trial's |
//!
//! With the reachability term the node config has a third part, `reach:`
//! (`dataflow_kinematics::reach_term::ReachTermConfig`: the URDF, IK attempts, turns, the
//! quantum, threads), and p_t of the step (the `task` input) is the vertical a `free_yaw`
//! grasp turns about; a step without grasps (place, throw) is scored with the hand above g.
//! Its IK restarts are seeded from the optimisation's seed and each base's quantised pose.
//!
//! | output | kind | what |
//! |---|---|---|
//! | `candidates` | CandidateSet | each round: t, indices, world x, y, w, p, alpha_t, sigma_s, mu, images to show |
//! | `ranking_request` | RankingRequest | the same round in the `vlm-ranker`'s `ranking_request` form (K = `ranking_size`), for graphs that wire that input instead of `candidate_set` |
//! | `rounds` | RoundRecord | each answered round: all scored candidates, the shown ones, the picks (heat maps) |
//! | `placement` | BasePlacement | the final pose facing g, or a typed failure |
//!
//! A new g while an optimisation is in flight supersedes it (a `superseded` failure is published
//! for the old one). In the sampler <-> VLM cycle this node decides when the loop is done: it
//! returns `Flow::Finish` from `on_upstream_closed` (or, later, after the placement) once no
//! optimisation is in flight.
//!
//! **Seeds.** Every optimisation's random stream (the sampler's draws and resampling, PIVOT's
//! draws) is seeded by [`operators::optimisation_seed`]: the base seed (`wiring.seed`, else
//! the node seed, i.e. the run seed mixed with the node id) mixed with (task, trial) of the
//! latest `Task` on the `task` input and the step of the `PointChoice` that started it, and
//! with nothing else. So the same (task, trial, step) draws the same candidates whatever
//! optimisations this operator instance ran before (the optimisation id still counts them, but
//! is not a seed input). Without a `Task` (input not wired) the stream depends on the step
//! only: every trial's step k then draws the same stream; `Points` targets are step 0. Wire
//! `task: sim/task` in graphs that run several trials.
//!
//! ## `coarse-navigation` (config [`operators::CoarseNavigationConfig`])
//! Inputs `map` (OccupancyGrid: 0 free, 100 occupied, 255 unknown), `base_pose` (Pose2), and
//! `task` (Task; `steps[step].position` = p_t) or `target` (Points). Outputs `plan`
//! (NavigationPlan: path, length, or a typed failure) and `goal` (Pose2, only on success): a
//! waypoint within `reach_m` = 1.5 m of p_t facing it, planned by A* (default) or RRT* on the
//! map inflated by `planning.robot_radius` (0.3 m).
//!
//! ## `fixed-distance-placement` (config [`operators::FixedDistanceConfig`])
//! The Object Center / Affordance Point + A* / RRT* baselines: inputs `map`, `base_pose`,
//! `target` (Points: c_t or g; or PointChoice) and `x_free`; the planner reaches the nearest
//! traversable cell at r* = 0.7 m (+- 0.05 m) from the target inside X_free; outputs
//! `placement` (BasePlacement), `plan` and `goal`. An X_free published before the latest map
//! is not used (it belongs to an earlier map): the node waits for the next one. When no cell
//! at r* is both traversable and in X_free, the `no_goal_cell` failure says how many of the
//! ring's cells are each, and how far from the target the nearest usable X_free cells are.
//! X_free is the paper's (0.4 m clearance) from a `local-map` node: with the object footprint
//! R_t for Affordance Point, without it (`footprint_is_obstacle: false`) for Object Center,
//! which perceives nothing.
//!
//! Benchmark: [`bench::bench_planner`] (`cargo run --release -p dataflow-planner --example bench_planner`).

use dataflow_api::Registry;

pub mod astar;
pub mod bench;
pub mod error;
pub mod grid;
pub mod math;
pub mod navigation;
pub mod operators;
mod optimisations;
pub mod pivot;
pub mod reach;
pub mod rrt_star;
pub mod sampler;
#[cfg(test)]
mod testutil;

pub use error::PlannerError;

/// Registers `coarse-to-fine-sampler`, `pivot-sampler`, `coarse-navigation` and
/// `fixed-distance-placement`.
pub fn register(registry: &mut Registry) {
    registry.add::<operators::CoarseToFineSampler>();
    registry.add::<operators::PivotSampler>();
    registry.add::<operators::CoarseNavigation>();
    registry.add::<operators::FixedDistancePlacement>();
}
