//! RRT* (Karaman & Frazzoli 2011) in the plane on a [`NavGrid`]: uniform samples over the
//! grid (with a goal bias towards goal cells), steering by at most `step` metres, choose-parent
//! and rewiring within the shrinking radius `min(gamma sqrt(ln n / n), step)`.
//!
//! Bounded by its iteration count only, never by a clock: the search runs exactly
//! `max_iterations` samples, so the same map, start, goal and seed give the same tree and the
//! same waypoints, bit for bit, on any machine and under any load (a wall-clock budget made
//! the path depend on how busy the machine was). The arithmetic is chosen for that too:
//! distances are `sqrt(dx^2 + dy^2)` (IEEE-exact square root, no platform `hypot`) and the
//! logarithm of the rewiring radius is `libm::log` (pure Rust, the same bits everywhere).

use dataflow_api::operator::{ConfigError, Validate};
use dataflow_api::rng::SplitMix64;
use serde::{Deserialize, Serialize};

use crate::astar::Goal;
use crate::error::{PlannerError, finite};
use crate::grid::NavGrid;

/// RRT* parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RrtStarConfig {
    /// Iterations (samples) to run: the search's only bound, and it always runs them all
    /// (RRT* keeps improving the path after the first hit). Default 3000.
    pub max_iterations: u32,
    /// Largest extension per iteration and largest rewiring radius, metres. Default 1.0.
    pub step: f64,
    /// Probability of sampling a goal cell instead of a uniform point. Default 0.05.
    pub goal_bias: f64,
    /// Multiplier of the theoretical lower bound on gamma (2 (1 + 1/d)^(1/d) (area/pi)^(1/d)
    /// for d = 2, with area = the traversable area); must exceed 1 for asymptotic optimality.
    /// Default 1.1.
    pub gamma_factor: f64,
}

impl Default for RrtStarConfig {
    fn default() -> Self {
        RrtStarConfig { max_iterations: 3000, step: 1.0, goal_bias: 0.05, gamma_factor: 1.1 }
    }
}

/// The ranges of the parameters, each error at its field.
impl Validate for RrtStarConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        if self.max_iterations == 0 {
            return Err(ConfigError::at("max_iterations", "must be >= 1, got 0"));
        }
        if !(self.step.is_finite() && self.step > 0.0) {
            return Err(ConfigError::at("step", format!("must be finite and > 0, got {}", self.step)));
        }
        if !(0.0..=1.0).contains(&self.goal_bias) {
            return Err(ConfigError::at("goal_bias", format!("must be in [0, 1], got {}", self.goal_bias)));
        }
        if !(self.gamma_factor.is_finite() && self.gamma_factor > 0.0) {
            return Err(ConfigError::at("gamma_factor", format!("must be finite and > 0, got {}", self.gamma_factor)));
        }
        Ok(())
    }
}

/// A continuous path found by RRT*.
#[derive(Debug, Clone, PartialEq)]
pub struct TreePath {
    pub waypoints: Vec<[f64; 2]>,
    pub cost: f64,
    /// Iterations run: always the configured `max_iterations` (the search stops by iterations).
    pub iterations: u64,
    pub nodes: usize,
}

struct Node {
    p: [f64; 2],
    parent: usize,
    cost: f64,
    children: Vec<usize>,
}

/// Nodes bucketed in square cells of side `size` for nearest and radius queries.
struct Buckets {
    origin: [f64; 2],
    size: f64,
    cols: i64,
    rows: i64,
    cells: Vec<Vec<usize>>,
}

impl Buckets {
    fn new(origin: [f64; 2], extent: [f64; 2], size: f64) -> Buckets {
        let cols = ((extent[0] / size).ceil() as i64).max(1);
        let rows = ((extent[1] / size).ceil() as i64).max(1);
        Buckets { origin, size, cols, rows, cells: vec![Vec::new(); (cols * rows) as usize] }
    }
    fn coords(&self, p: [f64; 2]) -> (i64, i64) {
        let c = (((p[0] - self.origin[0]) / self.size).floor() as i64).clamp(0, self.cols - 1);
        let r = (((p[1] - self.origin[1]) / self.size).floor() as i64).clamp(0, self.rows - 1);
        (c, r)
    }
    fn insert(&mut self, p: [f64; 2], id: usize) {
        let (c, r) = self.coords(p);
        self.cells[(r * self.cols + c) as usize].push(id);
    }
    /// Node ids in the buckets of ring `k` (Chebyshev distance k) around `p`'s bucket.
    fn ring(&self, p: [f64; 2], k: i64, out: &mut Vec<usize>) {
        let (c0, r0) = self.coords(p);
        for r in (r0 - k)..=(r0 + k) {
            for c in (c0 - k)..=(c0 + k) {
                if (r - r0).abs() != k && (c - c0).abs() != k {
                    continue;
                }
                if c >= 0 && r >= 0 && c < self.cols && r < self.rows {
                    out.extend_from_slice(&self.cells[(r * self.cols + c) as usize]);
                }
            }
        }
    }
    /// The nearest node to `p` (ties: the lowest id).
    fn nearest(&self, nodes: &[Node], p: [f64; 2]) -> usize {
        let mut best: Option<(f64, usize)> = None;
        let mut ids = Vec::new();
        let max_ring = self.cols.max(self.rows);
        for k in 0..=max_ring {
            // Every node in ring k is at least (k - 1) * size away.
            if let Some((d, _)) = best
                && d < (k - 1) as f64 * self.size
            {
                break;
            }
            ids.clear();
            self.ring(p, k, &mut ids);
            for &i in &ids {
                let d = dist(nodes[i].p, p);
                if best.is_none_or(|(bd, bi)| d < bd || (d == bd && i < bi)) {
                    best = Some((d, i));
                }
            }
        }
        best.map_or(0, |(_, i)| i)
    }
    /// Nodes within `radius` (<= size) of `p`, in increasing id order.
    fn within(&self, nodes: &[Node], p: [f64; 2], radius: f64, out: &mut Vec<usize>) {
        out.clear();
        self.ring(p, 0, out);
        self.ring(p, 1, out);
        out.retain(|&i| dist(nodes[i].p, p) <= radius);
        out.sort_unstable();
    }
}

/// Euclidean distance as `sqrt(dx^2 + dy^2)`: every operation is IEEE correctly rounded, so
/// the value is the same on every platform (`f64::hypot` calls the C library's, which is not
/// specified to the last bit). Map coordinates are metres: no overflow concern.
fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (a[0] - b[0], a[1] - b[1]);
    (dx * dx + dy * dy).sqrt()
}

/// Plans from `start` (world x, y) to the cheapest tree node in a goal cell after exactly
/// `config.max_iterations` iterations. Fails with [`PlannerError::NoPathWithinIterations`]
/// when no node reached the goal in that many (which does not prove the goal unreachable).
pub fn rrt_star(
    nav: &NavGrid,
    start: [f64; 2],
    goal: &Goal,
    config: &RrtStarConfig,
    seed: u64,
) -> Result<TreePath, PlannerError> {
    config.validate().map_err(|e| PlannerError::InvalidConfig(format!("rrt_star: {e}")))?;
    finite("RRT* start", &start)?;
    if !nav.point_is_free(start[0], start[1]) {
        return Err(PlannerError::StartNotFree {
            start,
            why: "outside the map, in an obstacle or within the robot radius of one",
        });
    }
    let f = nav.frame;
    let mut rng = SplitMix64::new(seed);
    let goal_cells: Vec<usize> = (0..f.len()).filter(|&i| goal.mask[i]).collect();
    let free_cells = nav.blocked.iter().filter(|b| !**b).count();
    let area = free_cells as f64 * f.resolution * f.resolution;
    let gamma = config.gamma_factor * 2.0 * 1.5f64.sqrt() * (area / std::f64::consts::PI).sqrt();
    let (w, h) = (f.width as f64 * f.resolution, f.height as f64 * f.resolution);

    let mut nodes = vec![Node { p: start, parent: usize::MAX, cost: 0.0, children: Vec::new() }];
    let mut buckets = Buckets::new([f.origin_x, f.origin_y], [w, h], config.step);
    buckets.insert(start, 0);
    let in_goal = |p: [f64; 2]| f.cell_of(p[0], p[1]).is_some_and(|c| goal.contains(nav, c));
    let mut best: Option<usize> = in_goal(start).then_some(0);
    let mut iterations = 0u64;
    let mut near: Vec<usize> = Vec::new();
    while iterations < config.max_iterations as u64 {
        iterations += 1;
        let sample = if rng.uniform() < config.goal_bias {
            f.cell_center(f.cell_at(goal_cells[rng.below(goal_cells.len())]))
        } else {
            [f.origin_x + rng.uniform() * w, f.origin_y + rng.uniform() * h]
        };
        let nearest = buckets.nearest(&nodes, sample);
        let from = nodes[nearest].p;
        let d = dist(from, sample);
        // A sample on an existing node (the goal bias draws cell centres, so it happens) would
        // add a zero-length edge; with two nodes at one point, rounding can make rewiring
        // route a node through its own descendant, a cycle in the tree.
        if d < MIN_EDGE {
            continue;
        }
        let new = if d <= config.step {
            sample
        } else {
            [from[0] + (sample[0] - from[0]) * config.step / d, from[1] + (sample[1] - from[1]) * config.step / d]
        };
        if !nav.segment_is_free(from, new) {
            continue;
        }
        let n = nodes.len() as f64 + 1.0;
        let radius = (gamma * (libm::log(n) / n).sqrt()).min(config.step);
        buckets.within(&nodes, new, radius, &mut near);
        // Choose the parent that gives the cheapest collision-free connection.
        let mut parent = nearest;
        let mut cost = nodes[nearest].cost + dist(from, new);
        for &i in &near {
            let c = nodes[i].cost + dist(nodes[i].p, new);
            if c < cost && nav.segment_is_free(nodes[i].p, new) {
                parent = i;
                cost = c;
            }
        }
        let id = nodes.len();
        nodes.push(Node { p: new, parent, cost, children: Vec::new() });
        nodes[parent].children.push(id);
        buckets.insert(new, id);
        // Rewire: route neighbours through the new node where that is cheaper.
        for &i in &near {
            let c = cost + dist(new, nodes[i].p);
            // Strictly cheaper by more than rounding: an ancestor of `new` is never cheaper
            // through it, but a tie broken by a last-bit difference would make a cycle.
            if c + MIN_EDGE < nodes[i].cost && nav.segment_is_free(new, nodes[i].p) {
                let delta = nodes[i].cost - c;
                let old = nodes[i].parent;
                nodes[old].children.retain(|&k| k != i);
                nodes[i].parent = id;
                nodes[id].children.push(i);
                nodes[i].cost = c;
                propagate_cost_decrease(&mut nodes, i, delta);
            }
        }
        if in_goal(new) && best.is_none_or(|b| cost < nodes[b].cost) {
            best = Some(id);
        }
        // A rewired node in the goal may now beat the best.
        if let Some(b) = best {
            for &i in &near {
                if nodes[i].cost < nodes[b].cost && in_goal(nodes[i].p) {
                    best = Some(i);
                }
            }
        }
    }
    let Some(b) = best else {
        return Err(PlannerError::NoPathWithinIterations { iterations, nodes: nodes.len(), goal_cells: goal.count });
    };
    let mut waypoints = vec![nodes[b].p];
    let mut at = b;
    while nodes[at].parent != usize::MAX {
        at = nodes[at].parent;
        waypoints.push(nodes[at].p);
        // A path visits each node once at most; more would be a cycle (a bug), which must end
        // in an error, not in a loop that eats the machine's memory.
        assert!(waypoints.len() <= nodes.len(), "RRT*: the tree has a cycle through node {at}");
    }
    waypoints.reverse();
    Ok(TreePath { waypoints, cost: nodes[b].cost, iterations, nodes: nodes.len() })
}

/// Shorter edges are not added, and rewiring must gain more than this (metres).
const MIN_EDGE: f64 = 1e-9;

/// After node `root`'s cost dropped by `delta`, lowers every descendant's cost by the same.
fn propagate_cost_decrease(nodes: &mut [Node], root: usize, delta: f64) {
    let mut stack = nodes[root].children.clone();
    while let Some(i) = stack.pop() {
        nodes[i].cost -= delta;
        stack.extend_from_slice(&nodes[i].children);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::astar::GoalShape;
    use dataflow_api::geometry::GridFrame;

    fn empty(width: u32, height: u32) -> NavGrid {
        let frame = GridFrame { width, height, resolution: 0.1, origin_x: 0.0, origin_y: 0.0 };
        NavGrid::from_blocked(frame, vec![false; frame.len()])
    }

    #[test]
    fn on_an_empty_map_rrt_star_is_within_five_percent_of_the_straight_line() {
        let nav = empty(100, 100);
        let goal = Goal::new(&nav, GoalShape::Annulus { centre: [9.0, 8.0], r_in: 0.0, r_out: 0.15 }, None).unwrap();
        let config = RrtStarConfig::default();
        for seed in 0..3 {
            let path = rrt_star(&nav, [1.0, 1.5], &goal, &config, seed).unwrap();
            let end = *path.waypoints.last().unwrap();
            let straight = dist([1.0, 1.5], end);
            assert!(dist(end, [9.0, 8.0]) <= 0.15 + 0.08, "ends in the goal: {end:?}");
            assert!(path.cost <= 1.05 * straight, "seed {seed}: cost {} vs straight {straight}", path.cost);
            let polyline: f64 = path.waypoints.windows(2).map(|w| dist(w[0], w[1])).sum();
            assert!((polyline - path.cost).abs() < 1e-9, "tree costs stay consistent after rewiring");
            assert_eq!(path.iterations, 3000, "runs every iteration, also after the first hit");
        }
    }

    #[test]
    fn bucket_queries_equal_brute_force() {
        let mut rng = SplitMix64::new(5);
        let nodes: Vec<Node> = (0..500)
            .map(|_| Node { p: [rng.uniform() * 7.0, rng.uniform() * 4.0], parent: 0, cost: 0.0, children: vec![] })
            .collect();
        let mut buckets = Buckets::new([0.0, 0.0], [7.0, 4.0], 0.8);
        for (i, n) in nodes.iter().enumerate() {
            buckets.insert(n.p, i);
        }
        let mut near = vec![];
        for _ in 0..300 {
            let q = [rng.uniform() * 7.0, rng.uniform() * 4.0];
            let brute = (0..nodes.len()).min_by(|&a, &b| dist(nodes[a].p, q).total_cmp(&dist(nodes[b].p, q))).unwrap();
            assert_eq!(dist(nodes[buckets.nearest(&nodes, q)].p, q), dist(nodes[brute].p, q));
            buckets.within(&nodes, q, 0.7, &mut near);
            let want: Vec<usize> = (0..nodes.len()).filter(|&i| dist(nodes[i].p, q) <= 0.7).collect();
            assert_eq!(near, want);
        }
    }

    /// A 6 m x 6 m map with a wall at x in [2.8, 3.2) that has a gap at y in [4.5, 5.5).
    fn wall_with_gap() -> NavGrid {
        let frame = GridFrame { width: 60, height: 60, resolution: 0.1, origin_x: 0.0, origin_y: 0.0 };
        let blocked: Vec<bool> = (0..frame.len())
            .map(|i| {
                let p = frame.cell_center(frame.cell_at(i));
                (2.8..3.2).contains(&p[0]) && !(4.5..5.5).contains(&p[1])
            })
            .collect();
        NavGrid::from_blocked(frame, blocked)
    }

    /// The waypoints as bit patterns: "the same plan" means the same bits, not close floats.
    fn bits(path: &TreePath) -> Vec<[u64; 2]> {
        path.waypoints.iter().map(|p| [p[0].to_bits(), p[1].to_bits()]).collect()
    }

    #[test]
    fn rrt_star_is_seeded_and_avoids_obstacles() {
        let nav = wall_with_gap();
        let goal = Goal::new(&nav, GoalShape::Annulus { centre: [5.0, 1.0], r_in: 0.0, r_out: 0.2 }, None).unwrap();
        let config = RrtStarConfig::default();
        let a = rrt_star(&nav, [1.0, 1.0], &goal, &config, 7).unwrap();
        let b = rrt_star(&nav, [1.0, 1.0], &goal, &config, 7).unwrap();
        assert_eq!(bits(&a), bits(&b), "same seed, same path");
        assert_eq!((a.cost.to_bits(), a.nodes), (b.cost.to_bits(), b.nodes));
        assert!(a.waypoints.windows(2).all(|w| nav.segment_is_free(w[0], w[1])));
        assert!(a.cost > 8.0, "must detour through the gap: {}", a.cost);
        let other = rrt_star(&nav, [1.0, 1.0], &goal, &config, 8).unwrap();
        assert_ne!(bits(&a), bits(&other), "the seed decides the samples");
        assert!(matches!(rrt_star(&nav, [3.0, 1.0], &goal, &config, 7), Err(PlannerError::StartNotFree { .. })));
        assert!(matches!(rrt_star(&nav, [f64::NAN, 1.0], &goal, &config, 7), Err(PlannerError::NonFinite { .. })));
    }

    /// Issue 12: the plan may not depend on machine load. The second run has a thread beside
    /// it that burns a core for its whole duration (on a shared 2-core machine that also
    /// preempts the planner); a search bounded by a clock would cut the busy run short and
    /// return a different tree. Bit-identical waypoints, cost and node count are required.
    #[test]
    fn rrt_star_gives_the_same_path_under_a_loaded_cpu() {
        use std::sync::Arc;
        use std::sync::atomic::{AtomicBool, Ordering};
        let nav = wall_with_gap();
        let goal = Goal::new(&nav, GoalShape::Annulus { centre: [5.0, 1.0], r_in: 0.0, r_out: 0.2 }, None).unwrap();
        // Seven times the default iterations (tens of milliseconds), so the run is long enough
        // to be preempted while the burner runs.
        let config = RrtStarConfig { max_iterations: 20_000, ..RrtStarConfig::default() };
        let quiet = rrt_star(&nav, [1.0, 1.0], &goal, &config, 11).unwrap();

        let (started, stop) = (Arc::new(AtomicBool::new(false)), Arc::new(AtomicBool::new(false)));
        let burner = {
            let (started, stop) = (started.clone(), stop.clone());
            std::thread::spawn(move || {
                let mut x = 1.0f64;
                let mut spins = 0u64;
                started.store(true, Ordering::SeqCst);
                while !stop.load(Ordering::Relaxed) {
                    for _ in 0..1000 {
                        x = std::hint::black_box(x.mul_add(1.000_000_1, 1e-9).sqrt() + 1.0);
                    }
                    spins += 1;
                }
                (spins, x)
            })
        };
        // The load is on before the second run starts and stays on until it has ended.
        while !started.load(Ordering::SeqCst) {
            std::thread::yield_now();
        }
        let busy = rrt_star(&nav, [1.0, 1.0], &goal, &config, 11);
        stop.store(true, Ordering::Relaxed);
        let (spins, _) = burner.join().expect("the burner thread ends");
        let busy = busy.unwrap();
        assert!(spins > 0, "the burner ran beside the planner");
        assert_eq!(bits(&quiet), bits(&busy), "same seed, same waypoints under load");
        assert_eq!(
            (quiet.cost.to_bits(), quiet.nodes, quiet.iterations),
            (busy.cost.to_bits(), busy.nodes, busy.iterations)
        );
        assert_eq!(busy.iterations, 20_000);
    }

    /// A one-cell goal and a strong goal bias: most samples fall on the same point, which once
    /// made a zero-length edge and a rewiring cycle (a placement node then ran out of memory).
    #[test]
    fn repeated_samples_on_one_point_never_make_a_cycle() {
        let nav = empty(40, 30);
        let goal = Goal::new(&nav, GoalShape::Annulus { centre: [3.05, 2.05], r_in: 0.0, r_out: 0.04 }, None).unwrap();
        let config = RrtStarConfig { goal_bias: 0.6, max_iterations: 2000, ..RrtStarConfig::default() };
        for seed in 0..40 {
            let path = rrt_star(&nav, [0.5, 0.5], &goal, &config, seed).unwrap();
            let polyline: f64 = path.waypoints.windows(2).map(|w| dist(w[0], w[1])).sum();
            assert!((polyline - path.cost).abs() < 1e-6, "seed {seed}: {polyline} vs {}", path.cost);
            assert!(path.waypoints.windows(2).all(|w| dist(w[0], w[1]) >= MIN_EDGE), "seed {seed}: a zero-length edge");
        }
    }

    #[test]
    fn the_iteration_bound_ends_the_search_and_says_so() {
        let nav = wall_with_gap();
        let goal = Goal::new(&nav, GoalShape::Annulus { centre: [5.0, 1.0], r_in: 0.0, r_out: 0.2 }, None).unwrap();
        // 20 steps of at most 1 m cannot go around the wall: the bound ends the search.
        let short = RrtStarConfig { max_iterations: 20, ..RrtStarConfig::default() };
        let err = rrt_star(&nav, [1.0, 1.0], &goal, &short, 7).unwrap_err();
        let PlannerError::NoPathWithinIterations { iterations, nodes, goal_cells } = err else { panic!("{err}") };
        assert_eq!(iterations, 20);
        assert!(nodes <= 21 && goal_cells == goal.count, "{nodes} nodes, {goal_cells} goal cells");
        let message = err.to_string();
        assert!(message.contains("stopped by iterations after 20") && !message.contains("time"), "{message}");
        assert_eq!(err.kind(), dataflow_api::messages::planning::PlanningFailureKind::GoalUnreachable);
        // A goal behind a closed wall: the whole budget runs, then the same honest error.
        let frame = nav.frame;
        let closed = NavGrid::from_blocked(
            frame,
            (0..frame.len()).map(|i| (2.8..3.2).contains(&frame.cell_center(frame.cell_at(i))[0])).collect(),
        );
        let goal = Goal::new(&closed, GoalShape::Annulus { centre: [5.0, 1.0], r_in: 0.0, r_out: 0.2 }, None).unwrap();
        let config = RrtStarConfig { max_iterations: 500, ..RrtStarConfig::default() };
        assert!(matches!(
            rrt_star(&closed, [1.0, 1.0], &goal, &config, 7),
            Err(PlannerError::NoPathWithinIterations { iterations: 500, .. })
        ));
    }

    #[test]
    fn a_time_budget_is_not_a_setting() {
        let err = serde_json::from_value::<RrtStarConfig>(serde_json::json!({"max_time_ms": 500})).unwrap_err();
        assert!(err.to_string().contains("max_time_ms"), "{err}");
        assert!(RrtStarConfig { max_iterations: 0, ..RrtStarConfig::default() }.validate().is_err());
    }
}
