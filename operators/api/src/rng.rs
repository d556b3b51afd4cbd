//! The project's one seeded generator (SplitMix64). Every random draw of the workspace comes
//! from it: the sampler's Gaussian draws and Gumbel top-k, PIVOT's draws, RRT*, the IK solver's
//! restarts, the collision model's allowed-collision sampling, the simulated VLM, the keypoint
//! clusterer's k-means++, the benchmarks and the tests. Written out here rather than taken from
//! `rand` (whose `StdRng` may change its algorithm in any release) so a recorded run replays
//! byte for byte across dependency upgrades: the stream is fixed by this file alone, and the
//! golden vectors below pin it, the derived draws (uniform, range, below, normal) included.
//!
//! Not for cryptography, and not for statistics beyond what a planner and a test need: 64 bits
//! of state, period 2^64.

use crate::operator::mix_seed;

/// SplitMix64 (Steele, Lea, Flood 2014).
#[derive(Debug, Clone)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        SplitMix64 { state: seed }
    }
    /// A generator for one query: the node seed mixed with the query's identity, so an answer
    /// does not depend on which other queries ran before it or in parallel.
    pub fn for_query(seed: u64, query_identity: &str) -> Self {
        SplitMix64::new(mix_seed(seed, query_identity))
    }
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
    /// Uniform in [lo, hi) (or [hi, lo) when hi < lo); `lo` when the two are equal.
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }
    /// True with probability 1/2 (the top bit).
    pub fn coin(&mut self) -> bool {
        self.next_u64() >> 63 == 1
    }
    /// Uniform integer in 0..n (n > 0); Lemire's multiply-shift, bias below 2^-32 for our n.
    pub fn below(&mut self, n: usize) -> usize {
        debug_assert!(n > 0);
        ((self.next_u64() as u128 * n as u128) >> 64) as usize
    }
    /// Standard normal (Box-Muller, the cosine branch only: two uniforms per draw, no state
    /// kept between draws, so a draw's value depends only on the stream position).
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform(); // (0, 1]
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moments_and_reproducibility() {
        let mut r = SplitMix64::new(7);
        let n = 100_000;
        let xs: Vec<f64> = (0..n).map(|_| r.normal()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.02 && (var - 1.0).abs() < 0.02, "{mean} {var}");
        let mut counts = [0usize; 5];
        for _ in 0..n {
            counts[r.below(5)] += 1;
        }
        assert!(counts.iter().all(|&c| (c as f64 / n as f64 - 0.2).abs() < 0.01), "{counts:?}");
        let a: Vec<u64> = {
            let mut g = SplitMix64::for_query(1, "q");
            (0..4).map(|_| g.next_u64()).collect()
        };
        let b: Vec<u64> = {
            let mut g = SplitMix64::for_query(1, "q");
            (0..4).map(|_| g.next_u64()).collect()
        };
        let c: Vec<u64> = {
            let mut g = SplitMix64::for_query(1, "q2");
            (0..4).map(|_| g.next_u64()).collect()
        };
        assert_eq!(a, b);
        assert_ne!(a, c);
    }

    /// The first normal draw of `SplitMix64::new(0)` after one uniform and one range draw.
    const NORMAL_FROM_0: f64 = 0.227_607_935_463_605_25;

    #[test]
    fn the_stream_is_the_reference_splitmix64() {
        // The first outputs of SplitMix64 from state 0 (Vigna's reference implementation).
        let mut g = SplitMix64::new(0);
        assert_eq!(
            [g.next_u64(), g.next_u64(), g.next_u64()],
            [0xe220_a839_7b1d_cdaf, 0x6e78_9e6a_a1b9_65f4, 0x06c4_5d18_8009_454f]
        );
        // The derived draws, pinned so a change of their formulas is seen (these values are
        // what the recorded references were made with).
        let mut g = SplitMix64::new(0);
        assert_eq!(g.uniform(), 0.883_310_808_213_642_6);
        assert_eq!(g.range(-2.0, 2.0), -0.273_888_011_805_960_1);
        // ln and cos come from the platform's libm, which may differ in the last bit.
        assert!((g.normal() - NORMAL_FROM_0).abs() < 1e-12);
        let mut g = SplitMix64::new(0);
        assert_eq!([g.below(10), g.below(10), g.below(10)], [8, 4, 0]);
        let mut g = SplitMix64::new(0);
        assert_eq!([g.coin(), g.coin(), g.coin()], [true, false, false]);
        // uniform() is the top 53 bits times 2^-53: exact, so it is the same as dividing.
        let mut a = SplitMix64::new(9);
        let mut b = SplitMix64::new(9);
        for _ in 0..1000 {
            let x = (b.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
            assert_eq!(a.uniform().to_bits(), x.to_bits());
        }
    }
}
