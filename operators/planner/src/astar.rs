//! Grid search: 8-connected A* with an admissible, consistent heuristic on a [`NavGrid`], to a
//! single cell (octile heuristic) or to a goal region (an annulus around a point, optionally
//! restricted by X_free).
//!
//! Moves: the 8 neighbours, cost = resolution (straight) or resolution * sqrt 2 (diagonal). A
//! diagonal move needs both orthogonal neighbours free (no corner cutting), so the path never
//! squeezes between two diagonal obstacles.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use dataflow_api::geometry::Cell;

use crate::error::PlannerError;
use crate::grid::{FreeSpace, NavGrid};

/// Where a search ends.
#[derive(Debug, Clone)]
pub enum GoalShape {
    /// One cell; octile-distance heuristic.
    Cell(Cell),
    /// Cells whose centre lies at a distance in `[r_in, r_out]` from `centre` (a disk when
    /// `r_in = 0`); heuristic: the Euclidean distance to the annulus.
    Annulus { centre: [f64; 2], r_in: f64, r_out: f64 },
}

/// A goal: its shape, and the mask of goal cells (traversable, in the shape, and in X_free when
/// a restriction is given).
#[derive(Debug, Clone)]
pub struct Goal {
    pub shape: GoalShape,
    pub mask: Vec<bool>,
    pub count: usize,
}

impl Goal {
    /// Builds the goal cells of a shape on a grid. Fails when no cell qualifies.
    pub fn new(nav: &NavGrid, shape: GoalShape, restrict_to: Option<&FreeSpace>) -> Result<Goal, PlannerError> {
        let f = nav.frame;
        let mut mask = vec![false; f.len()];
        let mut in_shape = 0usize;
        // Of the cells in the shape: traversable ones, and ones in X_free (for the error).
        let (mut traversable, mut in_x_free) = (0usize, 0usize);
        let mut count = 0usize;
        for (i, slot) in mask.iter_mut().enumerate() {
            let cell = f.cell_at(i);
            let hit = match &shape {
                GoalShape::Cell(c) => *c == cell,
                GoalShape::Annulus { centre, r_in, r_out } => {
                    let p = f.cell_center(cell);
                    let d = (p[0] - centre[0]).hypot(p[1] - centre[1]);
                    d >= *r_in && d <= *r_out
                }
            };
            if !hit {
                continue;
            }
            in_shape += 1;
            let p = f.cell_center(cell);
            let (free, allowed) = (nav.is_free(cell), restrict_to.is_none_or(|fs| fs.contains(p[0], p[1])));
            traversable += free as usize;
            in_x_free += allowed as usize;
            if free && allowed {
                *slot = true;
                count += 1;
            }
        }
        if count == 0 {
            let what = match &shape {
                GoalShape::Cell(c) => format!("goal cell ({}, {}) is blocked", c.col, c.row),
                GoalShape::Annulus { centre, r_in, r_out } => match restrict_to {
                    None => format!(
                        "none of the {in_shape} cells at {r_in:.2}..{r_out:.2} m from ({:.3}, {:.3}) is traversable",
                        centre[0], centre[1]
                    ),
                    Some(fs) => format!(
                        "none of the {in_shape} cells at {r_in:.2}..{r_out:.2} m from ({:.3}, {:.3}) is both traversable ({traversable} are) and in X_free ({in_x_free} are); {}",
                        centre[0],
                        centre[1],
                        match nearest_allowed_distance(nav, fs, *centre, *r_in, *r_out) {
                            Some(d) => format!(
                                "the traversable X_free cells nearest to that ring are {d:.2} m from ({:.3}, {:.3})",
                                centre[0], centre[1]
                            ),
                            None => "no cell of the map is both traversable and in X_free".to_string(),
                        }
                    ),
                },
            };
            return Err(PlannerError::NoGoalCell(what));
        }
        Ok(Goal { shape, mask, count })
    }

    #[inline]
    pub fn contains(&self, nav: &NavGrid, cell: Cell) -> bool {
        self.mask[nav.frame.index(cell)]
    }

    /// A lower bound on the path cost from `cell` to any goal cell, metres.
    #[inline]
    pub fn heuristic(&self, nav: &NavGrid, cell: Cell) -> f64 {
        match &self.shape {
            GoalShape::Cell(g) => octile(cell, *g, nav.frame.resolution),
            GoalShape::Annulus { centre, r_in, r_out } => {
                let p = nav.frame.cell_center(cell);
                let d = (p[0] - centre[0]).hypot(p[1] - centre[1]);
                (d - r_out).max(r_in - d).max(0.0)
            }
        }
    }
}

/// The distance from `centre` of the traversable X_free cell whose distance is nearest to the
/// ring `[r_in, r_out]` (ties: the first in row-major order); `None` when there is none. For
/// the error that says how far from the preferred distance X_free begins.
fn nearest_allowed_distance(nav: &NavGrid, fs: &FreeSpace, centre: [f64; 2], r_in: f64, r_out: f64) -> Option<f64> {
    let f = nav.frame;
    let mut best: Option<(f64, f64)> = None; // (deviation from the ring, distance)
    for i in 0..f.len() {
        let cell = f.cell_at(i);
        let p = f.cell_center(cell);
        if !(nav.is_free(cell) && fs.contains(p[0], p[1])) {
            continue;
        }
        let d = (p[0] - centre[0]).hypot(p[1] - centre[1]);
        let deviation = (d - r_out).max(r_in - d).max(0.0);
        if best.is_none_or(|(b, _)| deviation < b) {
            best = Some((deviation, d));
        }
    }
    best.map(|(_, d)| d)
}

/// The octile distance between two cells, metres.
pub fn octile(a: Cell, b: Cell, resolution: f64) -> f64 {
    let dx = (a.col as f64 - b.col as f64).abs();
    let dy = (a.row as f64 - b.row as f64).abs();
    resolution * (dx.max(dy) + (std::f64::consts::SQRT_2 - 1.0) * dx.min(dy))
}

/// A path of cells with its cost.
#[derive(Debug, Clone, PartialEq)]
pub struct GridPath {
    pub cells: Vec<Cell>,
    /// Sum of move costs, metres.
    pub cost: f64,
    pub expanded: u64,
}

/// The 8 moves: (dcol, drow, is_diagonal).
const MOVES: [(i64, i64, bool); 8] = [
    (1, 0, false),
    (-1, 0, false),
    (0, 1, false),
    (0, -1, false),
    (1, 1, true),
    (1, -1, true),
    (-1, 1, true),
    (-1, -1, true),
];

/// The traversable neighbours of a cell with their move costs.
pub fn neighbours(nav: &NavGrid, cell: Cell) -> impl Iterator<Item = (Cell, f64)> + '_ {
    let (w, h) = (nav.frame.width as i64, nav.frame.height as i64);
    let res = nav.frame.resolution;
    let free =
        move |c: i64, r: i64| c >= 0 && r >= 0 && c < w && r < h && nav.is_free(Cell { col: c as u32, row: r as u32 });
    MOVES.iter().filter_map(move |&(dc, dr, diagonal)| {
        let (c, r) = (cell.col as i64 + dc, cell.row as i64 + dr);
        if !free(c, r) {
            return None;
        }
        if diagonal && !(free(cell.col as i64 + dc, cell.row as i64) && free(cell.col as i64, cell.row as i64 + dr)) {
            return None;
        }
        let cost = if diagonal { res * std::f64::consts::SQRT_2 } else { res };
        Some((Cell { col: c as u32, row: r as u32 }, cost))
    })
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Open {
    f: f64,
    g: f64,
    index: usize,
}
impl Eq for Open {}
impl Ord for Open {
    // Min-heap on f; among equal f prefer larger g (deeper), then the lower index (determinism).
    fn cmp(&self, other: &Self) -> Ordering {
        other.f.total_cmp(&self.f).then(self.g.total_cmp(&other.g)).then(other.index.cmp(&self.index))
    }
}
impl PartialOrd for Open {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

/// A* from `start` to the nearest goal cell (by path cost).
pub fn astar(nav: &NavGrid, start: Cell, goal: &Goal) -> Result<GridPath, PlannerError> {
    let f = nav.frame;
    if !nav.is_free(start) {
        return Err(PlannerError::StartNotFree {
            start: f.cell_center(start),
            why: "in an obstacle or within the robot radius of one",
        });
    }
    let n = f.len();
    let mut g_cost = vec![f64::INFINITY; n];
    let mut parent = vec![usize::MAX; n];
    let mut closed = vec![false; n];
    let mut open = BinaryHeap::new();
    let s = f.index(start);
    g_cost[s] = 0.0;
    open.push(Open { f: goal.heuristic(nav, start), g: 0.0, index: s });
    let mut expanded = 0u64;
    while let Some(Open { g, index, .. }) = open.pop() {
        if closed[index] {
            continue;
        }
        closed[index] = true;
        expanded += 1;
        let cell = f.cell_at(index);
        if goal.mask[index] {
            let mut cells = vec![cell];
            let mut at = index;
            while parent[at] != usize::MAX {
                at = parent[at];
                cells.push(f.cell_at(at));
            }
            cells.reverse();
            return Ok(GridPath { cells, cost: g, expanded });
        }
        for (next, step) in neighbours(nav, cell) {
            let j = f.index(next);
            let candidate = g + step;
            if !closed[j] && candidate < g_cost[j] {
                g_cost[j] = candidate;
                parent[j] = index;
                open.push(Open { f: candidate + goal.heuristic(nav, next), g: candidate, index: j });
            }
        }
    }
    Err(PlannerError::GoalUnreachable { searched: format!("{expanded} cells expanded, {} goal cells", goal.count) })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::InflationConfig;
    use dataflow_api::geometry::GridFrame;
    use dataflow_api::messages::sensor::OccupancyGrid;
    use dataflow_api::rng::SplitMix64;

    /// Reference: plain Dijkstra from the start over the same moves; the cheapest goal cell.
    fn dijkstra(nav: &NavGrid, start: Cell, goal: &Goal) -> Option<f64> {
        let f = nav.frame;
        let mut dist = vec![f64::INFINITY; f.len()];
        let mut done = vec![false; f.len()];
        dist[f.index(start)] = 0.0;
        loop {
            // O(n^2) selection: simple and independent of the heap code under test.
            let next =
                (0..f.len()).filter(|&i| !done[i] && dist[i].is_finite()).min_by(|&a, &b| dist[a].total_cmp(&dist[b]));
            let Some(i) = next else { break };
            done[i] = true;
            for (c, step) in neighbours(nav, f.cell_at(i)) {
                let j = f.index(c);
                if dist[i] + step < dist[j] {
                    dist[j] = dist[i] + step;
                }
            }
        }
        (0..f.len()).filter(|&i| goal.mask[i]).map(|i| dist[i]).filter(|d| d.is_finite()).min_by(f64::total_cmp)
    }

    fn random_nav(rng: &mut SplitMix64, w: u32, h: u32, density: f64) -> NavGrid {
        let frame = GridFrame { width: w, height: h, resolution: 0.05, origin_x: -1.0, origin_y: 2.0 };
        let blocked = (0..frame.len()).map(|_| rng.uniform() < density).collect();
        NavGrid::from_blocked(frame, blocked)
    }

    #[test]
    fn astar_cost_equals_dijkstra_on_random_grids() {
        let mut rng = SplitMix64::new(42);
        let (mut compared, mut unreachable) = (0, 0);
        for trial in 0..300 {
            // Every third grid: a random occupancy map (with unknown cells) inflated by 0.1 m.
            let nav = if trial % 3 == 0 {
                let cells = (0..24 * 18)
                    .map(|_| match rng.uniform() {
                        u if u < 0.06 => 100,
                        u if u < 0.08 => 255,
                        _ => 0,
                    })
                    .collect();
                let map = OccupancyGrid {
                    width: 24,
                    height: 18,
                    resolution: 0.05,
                    origin_x: -1.0,
                    origin_y: 2.0,
                    cells,
                    heights: None,
                };
                NavGrid::inflate(&map, InflationConfig { robot_radius: 0.1, unknown_is_free: false }).unwrap()
            } else {
                random_nav(&mut rng, 24, 18, 0.3)
            };
            if nav.blocked.iter().all(|b| *b) {
                continue;
            }
            let free: Vec<usize> = (0..nav.frame.len()).filter(|&i| !nav.blocked[i]).collect();
            let start = nav.frame.cell_at(free[rng.below(free.len())]);
            let shape = if trial % 2 == 0 {
                GoalShape::Cell(nav.frame.cell_at(free[rng.below(free.len())]))
            } else {
                let c = nav.frame.cell_center(nav.frame.cell_at(rng.below(nav.frame.len())));
                let r_in = rng.range(0.0, 0.3);
                GoalShape::Annulus { centre: c, r_in, r_out: r_in + rng.range(0.03, 0.3) }
            };
            let Ok(goal) = Goal::new(&nav, shape, None) else { continue };
            match (astar(&nav, start, &goal), dijkstra(&nav, start, &goal)) {
                (Ok(path), Some(best)) => {
                    assert!((path.cost - best).abs() < 1e-9, "trial {trial}: A* {} vs Dijkstra {best}", path.cost);
                    // The path is connected, traversable and costs what it says.
                    let mut cost = 0.0;
                    for pair in path.cells.windows(2) {
                        let step = neighbours(&nav, pair[0])
                            .find(|(c, _)| *c == pair[1])
                            .expect("consecutive cells are neighbours")
                            .1;
                        cost += step;
                    }
                    assert!((cost - path.cost).abs() < 1e-9);
                    assert_eq!(path.cells[0], start);
                    assert!(goal.contains(&nav, *path.cells.last().unwrap()));
                    compared += 1;
                }
                (Err(PlannerError::GoalUnreachable { .. }), None) => unreachable += 1,
                (a, d) => panic!("trial {trial}: A* {a:?} but Dijkstra {d:?}"),
            }
        }
        assert!(
            compared > 100 && unreachable > 5,
            "both outcomes exercised: {compared} paths, {unreachable} unreachable"
        );
    }

    #[test]
    fn unreachable_and_blocked_goals_are_typed() {
        let frame = GridFrame { width: 10, height: 10, resolution: 0.1, origin_x: 0.0, origin_y: 0.0 };
        // A wall at col 5 splits the grid.
        let blocked = (0..100).map(|i| i % 10 == 5).collect();
        let nav = NavGrid::from_blocked(frame, blocked);
        let goal = Goal::new(&nav, GoalShape::Cell(Cell { col: 8, row: 3 }), None).unwrap();
        assert!(matches!(astar(&nav, Cell { col: 1, row: 1 }, &goal), Err(PlannerError::GoalUnreachable { .. })));
        assert!(matches!(
            Goal::new(&nav, GoalShape::Cell(Cell { col: 5, row: 3 }), None),
            Err(PlannerError::NoGoalCell(_))
        ));
        assert!(matches!(astar(&nav, Cell { col: 5, row: 1 }, &goal), Err(PlannerError::StartNotFree { .. })));
        // No corner cutting between diagonal obstacles.
        let mut blocked = vec![false; 4];
        blocked[1] = true;
        blocked[2] = true;
        let nav = NavGrid::from_blocked(
            GridFrame { width: 2, height: 2, resolution: 1.0, origin_x: 0.0, origin_y: 0.0 },
            blocked,
        );
        let goal = Goal::new(&nav, GoalShape::Cell(Cell { col: 1, row: 1 }), None).unwrap();
        assert!(matches!(astar(&nav, Cell { col: 0, row: 0 }, &goal), Err(PlannerError::GoalUnreachable { .. })));
    }
}
