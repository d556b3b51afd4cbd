//! Spherical k-means: k-means under cosine distance (`1 - cos`) on unit vectors, with seeded
//! k-means++ initialisation. Deterministic for a seed: the generator is the project's
//! SplitMix64 (`dataflow_api::rng`), so results do not change with a `rand` release.

use dataflow_api::rng::SplitMix64;

/// The result of a clustering.
#[derive(Debug, Clone, PartialEq)]
pub struct Clustering {
    /// Unit centre of each cluster, `k * dim` row-major.
    pub centres: Vec<f32>,
    /// Cluster of each point.
    pub assignment: Vec<u32>,
    pub k: usize,
    pub iterations: usize,
}

#[inline]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn normalise(v: &mut [f32]) {
    let n = dot(v, v).sqrt();
    if n > 1e-12 {
        v.iter_mut().for_each(|x| *x /= n);
    }
}

/// The iteration stops when at most this fraction of the points changed cluster (Lloyd's
/// iterations on large pixel sets otherwise keep flipping a few boundary points).
pub const CONVERGED_FRACTION: f64 = 1e-3;

/// Clusters `n = points.len() / dim` unit vectors into `min(k, n)` clusters.
/// `points` must be L2-normalised (zero vectors are allowed and join any cluster).
pub fn spherical_kmeans(points: &[f32], dim: usize, k: usize, max_iterations: usize, seed: u64) -> Clustering {
    let n = points.len().checked_div(dim).unwrap_or(0);
    let k = k.min(n);
    if k == 0 {
        return Clustering { centres: Vec::new(), assignment: vec![0; n], k: 0, iterations: 0 };
    }
    let row = |i: usize| &points[i * dim..(i + 1) * dim];
    let mut rng = SplitMix64::new(seed);

    // k-means++: the first centre uniformly, the next ones with probability proportional to the
    // squared cosine distance to the nearest centre chosen so far.
    let mut centres: Vec<f32> = Vec::with_capacity(k * dim);
    let first = (rng.next_u64() % n as u64) as usize;
    centres.extend_from_slice(row(first));
    let mut nearest: Vec<f64> = (0..n).map(|i| (1.0 - dot(row(i), row(first)) as f64).max(0.0).powi(2)).collect();
    for _ in 1..k {
        let total: f64 = nearest.iter().sum();
        let pick = if total > 0.0 {
            let mut target = rng.uniform() * total;
            let mut chosen = n - 1;
            for (i, &d) in nearest.iter().enumerate() {
                if target < d {
                    chosen = i;
                    break;
                }
                target -= d;
            }
            chosen
        } else {
            // Every point coincides with a centre: any point will do.
            (rng.next_u64() % n as u64) as usize
        };
        centres.extend_from_slice(row(pick));
        for (i, d) in nearest.iter_mut().enumerate() {
            *d = d.min((1.0 - dot(row(i), row(pick)) as f64).max(0.0).powi(2));
        }
    }

    let mut assignment = vec![u32::MAX; n];
    let mut iterations = 0;
    let mut sums = vec![0f32; k * dim];
    let mut counts = vec![0usize; k];
    let (mut transposed, mut scores): (Vec<f32>, Vec<f32>) = (Vec::new(), Vec::new());
    for _ in 0..max_iterations.max(1) {
        iterations += 1;
        // Centres transposed (dimension-major, clusters padded to a multiple of 8), so the
        // scores of one point against every centre accumulate side by side (vectorisable);
        // each score still sums its dimensions in order, as `dot` does.
        let kp = k.div_ceil(8) * 8;
        transposed.clear();
        transposed.resize(dim * kp, 0.0);
        for (c, centre) in centres.chunks_exact(dim).enumerate() {
            for (d, &x) in centre.iter().enumerate() {
                transposed[d * kp + c] = x;
            }
        }
        let mut changed = 0usize;
        scores.resize(kp, 0.0);
        for (p, a) in points.chunks_exact(dim).zip(assignment.iter_mut()) {
            scores.iter_mut().for_each(|s| *s = 0.0);
            for (&x, row) in p.iter().zip(transposed.chunks_exact(kp)) {
                for (s, &cx) in scores.iter_mut().zip(row) {
                    *s += x * cx;
                }
            }
            let mut best = (0u32, f32::NEG_INFINITY);
            for (c, &s) in scores[..k].iter().enumerate() {
                if s > best.1 {
                    best = (c as u32, s);
                }
            }
            if *a != best.0 {
                *a = best.0;
                changed += 1;
            }
        }
        if iterations > 1 && changed as f64 <= CONVERGED_FRACTION * n as f64 {
            break;
        }
        sums.iter_mut().for_each(|s| *s = 0.0);
        counts.iter_mut().for_each(|c| *c = 0);
        for (i, &c) in assignment.iter().enumerate() {
            let c = c as usize;
            counts[c] += 1;
            for (s, x) in sums[c * dim..(c + 1) * dim].iter_mut().zip(row(i)) {
                *s += x;
            }
        }
        for c in 0..k {
            if counts[c] == 0 {
                // An empty cluster takes the point farthest from its own centre.
                let far = (0..n)
                    .min_by(|&a, &b| {
                        let da = dot(row(a), &centres[assignment[a] as usize * dim..][..dim]);
                        let db = dot(row(b), &centres[assignment[b] as usize * dim..][..dim]);
                        da.total_cmp(&db).then(a.cmp(&b))
                    })
                    .expect("n > 0");
                centres[c * dim..(c + 1) * dim].copy_from_slice(row(far));
            } else {
                let centre = &mut centres[c * dim..(c + 1) * dim];
                centre.copy_from_slice(&sums[c * dim..(c + 1) * dim]);
                normalise(centre);
            }
        }
    }
    Clustering { centres, assignment, k, iterations }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit(v: [f32; 2]) -> [f32; 2] {
        let n = (v[0] * v[0] + v[1] * v[1]).sqrt();
        [v[0] / n, v[1] / n]
    }

    #[test]
    fn separates_directions_and_is_deterministic() {
        // Three bundles of directions around 0, 120 and 240 degrees.
        let mut pts = Vec::new();
        let mut rng = SplitMix64::new(7);
        for bundle in 0..3 {
            for _ in 0..50 {
                let a = bundle as f64 * 2.094 + (rng.uniform() - 0.5) * 0.3;
                pts.extend(unit([a.cos() as f32, a.sin() as f32]));
            }
        }
        let c1 = spherical_kmeans(&pts, 2, 3, 50, 42);
        let c2 = spherical_kmeans(&pts, 2, 3, 50, 42);
        assert_eq!(c1, c2);
        for bundle in 0..3 {
            let first = c1.assignment[bundle * 50];
            assert!(c1.assignment[bundle * 50..(bundle + 1) * 50].iter().all(|&a| a == first), "bundle {bundle} split");
        }
        let distinct: std::collections::BTreeSet<u32> = c1.assignment.iter().copied().collect();
        assert_eq!(distinct.len(), 3);
    }

    #[test]
    fn degenerate_inputs_do_not_panic() {
        assert_eq!(spherical_kmeans(&[], 3, 20, 10, 1).k, 0);
        // Fewer points than clusters: one cluster per point.
        let c = spherical_kmeans(&[1.0, 0.0, 0.0, 1.0], 2, 20, 10, 1);
        assert_eq!(c.k, 2);
        // All points identical.
        let same = [0.6f32, 0.8].repeat(10);
        let c = spherical_kmeans(&same, 2, 4, 10, 3);
        assert_eq!(c.assignment.len(), 10);
    }
}
