//! Shared test fixtures: grids from predicates, random obstacle maps, scripted rankers.

use dataflow_api::messages::planning::{CandidateRanking, CandidateSet};
use dataflow_api::messages::sensor::OccupancyGrid;
use dataflow_api::rng::SplitMix64;

/// A grid whose cell (col, row) is `0` where `free(x, y)` holds at the cell centre, else 100.
pub fn grid_from(
    width: u32,
    height: u32,
    resolution: f32,
    origin: [f64; 2],
    free: impl Fn(f64, f64) -> bool,
) -> OccupancyGrid {
    let res = resolution as f64;
    let cells = (0..height)
        .flat_map(|row| (0..width).map(move |col| (col, row)))
        .map(|(col, row)| {
            let x = origin[0] + (col as f64 + 0.5) * res;
            let y = origin[1] + (row as f64 + 0.5) * res;
            if free(x, y) { 0 } else { 100 }
        })
        .collect();
    OccupancyGrid { width, height, resolution, origin_x: origin[0], origin_y: origin[1], cells, heights: None }
}

/// A 4 m x 4 m X_free grid (0.05 m cells) centred on the origin with `n` random disc and box
/// obstacles, plus the object at the origin (a 0.3 m disc: g is on it).
pub fn random_x_free(seed: u64, n: usize) -> OccupancyGrid {
    let mut rng = SplitMix64::new(seed);
    let shapes: Vec<(f64, f64, f64, bool)> =
        (0..n).map(|_| (rng.range(-2.0, 2.0), rng.range(-2.0, 2.0), rng.range(0.05, 0.5), rng.coin())).collect();
    grid_from(80, 80, 0.05, [-2.0, -2.0], move |x, y| {
        if x.hypot(y) < 0.3 {
            return false;
        }
        !shapes.iter().any(
            |&(cx, cy, r, is_disc)| {
                if is_disc { (x - cx).hypot(y - cy) < r } else { (x - cx).abs() < r && (y - cy).abs() < r }
            },
        )
    })
}

/// A ranking of the first `ranking_size` candidates in the order given by `score` (highest first).
pub fn rank_by(set: &CandidateSet, score: impl Fn(f64, f64) -> f64) -> CandidateRanking {
    let mut c = set.candidates.clone();
    c.sort_by(|a, b| score(b.x, b.y).total_cmp(&score(a.x, a.y)));
    CandidateRanking {
        optimisation: set.optimisation,
        round: set.round,
        ranked: c.iter().take(set.ranking_size as usize).map(|c| c.index).collect(),
        backend: Some("test".into()),
    }
}

/// A ranking in a seeded random order.
pub fn rank_randomly(set: &CandidateSet, rng: &mut SplitMix64) -> CandidateRanking {
    let keys: Vec<f64> = set.candidates.iter().map(|_| rng.uniform()).collect();
    let mut order: Vec<usize> = (0..set.candidates.len()).collect();
    order.sort_by(|&a, &b| keys[a].total_cmp(&keys[b]));
    CandidateRanking {
        optimisation: set.optimisation,
        round: set.round,
        ranked: order.iter().take(set.ranking_size as usize).map(|&i| set.candidates[i].index).collect(),
        backend: None,
    }
}
