//! The closed forms of the paper's scoring: the CDF window Phi, the alpha_t schedule and the
//! sigma_s decay, plus a tail-safe logarithm of Phi so that weights never underflow to an
//! all-zero distribution.

use std::f64::consts::{FRAC_1_SQRT_2, PI};

/// Standard normal CDF, `0.5 * erfc(-z / sqrt 2)`.
pub fn normal_cdf(z: f64) -> f64 {
    0.5 * libm::erfc(-z * FRAC_1_SQRT_2)
}

/// The paper's window `Phi(d; mu, sigma) = CDF_{mu,sigma}(d + delta) - CDF_{mu,sigma}(d - delta)`,
/// computed without catastrophic cancellation in either tail.
pub fn phi_window(d: f64, mu: f64, sigma: f64, delta: f64) -> f64 {
    ln_phi_window(d, mu, sigma, delta).exp()
}

/// `ln Phi(d; mu, sigma)`, finite for every finite input with `sigma > 0, delta > 0`.
pub fn ln_phi_window(d: f64, mu: f64, sigma: f64, delta: f64) -> f64 {
    let lo = (d - delta - mu) / sigma;
    let hi = (d + delta - mu) / sigma;
    // Use the tail that keeps both CDF values small: for lo >= 0 mirror the interval,
    // Phi(hi) - Phi(lo) = Phi(-lo) - Phi(-hi).
    let (a, b) = if lo >= 0.0 { (-hi, -lo) } else { (lo, hi) };
    // Now a < b and a < 0: CDF(b) - CDF(a), with CDF(a) = 0.5 erfc(-a/sqrt2) small or moderate.
    if b <= 0.0 {
        // Both in the lower tail: ln(CDF(b)) + ln(1 - CDF(a)/CDF(b)).
        let ln_cb = ln_half_erfc(-b * FRAC_1_SQRT_2);
        let ln_ca = ln_half_erfc(-a * FRAC_1_SQRT_2);
        ln_cb + (-(ln_ca - ln_cb).exp()).ln_1p()
    } else {
        // The interval straddles 0: no tail problem.
        (normal_cdf(b) - normal_cdf(a)).ln()
    }
}

/// `ln(0.5 * erfc(x))` for `x >= 0`, by the asymptotic series where erfc underflows.
fn ln_half_erfc(x: f64) -> f64 {
    if x < 26.0 {
        (0.5 * libm::erfc(x)).ln()
    } else {
        // erfc(x) ~ exp(-x^2) / (x sqrt(pi)) * (1 - 1/(2x^2) + 3/(4x^4) - 15/(8x^6))
        let x2 = x * x;
        let series = 1.0 - 1.0 / (2.0 * x2) + 3.0 / (4.0 * x2 * x2) - 15.0 / (8.0 * x2 * x2 * x2);
        -x2 - (x * PI.sqrt()).ln() + series.ln() + 0.5f64.ln()
    }
}

/// The sigmoid schedule `alpha_t = alpha_max / (1 + exp(-gamma (t - T/2)))`.
pub fn alpha_sigmoid(t: f64, rounds: f64, alpha_max: f64, gamma: f64) -> f64 {
    alpha_max / (1.0 + (-gamma * (t - rounds / 2.0)).exp())
}

/// The semantic window decay `sigma_s(t) = sigma_s0 * decay^t`.
pub fn sigma_s_decay(t: f64, sigma_s0: f64, decay: f64) -> f64 {
    sigma_s0 * decay.powf(t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phi_matches_the_cdf_difference_where_that_is_well_conditioned() {
        // (d, mu, sigma, delta)
        let cases = [
            (0.7, 0.7, 0.1, 0.05),
            (0.5, 0.7, 0.1, 0.05),
            (0.9, 0.7, 0.1, 0.05),
            (0.0, 0.0, 0.2, 0.05),
            (0.3, 0.0, 0.128, 0.05),
            (1.2, 0.7, 0.1, 0.05),
            (0.0, 0.7, 0.1, 0.05),
        ];
        for (d, mu, sigma, delta) in cases {
            let direct = normal_cdf((d + delta - mu) / sigma) - normal_cdf((d - delta - mu) / sigma);
            let ours = phi_window(d, mu, sigma, delta);
            assert!(
                (ours - direct).abs() <= 1e-12 + 1e-9 * direct,
                "Phi({d}; {mu}, {sigma}) = {ours}, direct {direct}"
            );
        }
        // A known value: the window around the mean of N(0.7, 0.1) with delta 0.05 is
        // 2 Phi(0.5) - 1 = 0.38292492254802624.
        assert!((phi_window(0.7, 0.7, 0.1, 0.05) - 0.382_924_922_548_026_24).abs() < 1e-14);
    }

    #[test]
    fn ln_phi_stays_finite_and_monotone_deep_in_the_tails() {
        let mut last = f64::INFINITY;
        for i in 0..400 {
            let d = 0.7 + i as f64 * 0.05; // up to 20 m from r*: z up to 200
            let l = ln_phi_window(d, 0.7, 0.1, 0.05);
            assert!(l.is_finite(), "ln Phi({d}) = {l}");
            assert!(l < last, "ln Phi must decrease away from mu: {d} -> {l} (prev {last})");
            last = l;
        }
        // The mirrored lower tail equals the upper tail (symmetry about mu).
        for off in [0.3, 1.0, 3.0, 8.0] {
            let up = ln_phi_window(0.7 + off, 0.7, 0.1, 0.05);
            let down = ln_phi_window(0.7 - off, 0.7, 0.1, 0.05);
            assert!((up - down).abs() < 1e-9 * up.abs().max(1.0), "{off}: {up} vs {down}");
        }
        // Across the series switch (x = 26) the log is continuous.
        let below = ln_half_erfc(26.0 - 1e-9);
        let above = ln_half_erfc(26.0 + 1e-9);
        assert!((below - above).abs() < 1e-6, "{below} vs {above}");
    }

    #[test]
    fn schedules_equal_their_closed_forms() {
        // T = 4, alpha_max = 0.6, gamma = 2: 0.6 / (1 + e^{-2 (t - 2)}).
        let expected = [0.6 / (1.0 + 2f64.exp()), 0.3, 0.6 / (1.0 + (-2f64).exp()), 0.6 / (1.0 + (-4f64).exp())];
        for (t, want) in (1..=4).zip(expected) {
            assert!((alpha_sigmoid(t as f64, 4.0, 0.6, 2.0) - want).abs() < 1e-15);
        }
        assert!((sigma_s_decay(2.0, 0.2, 0.8) - 0.128).abs() < 1e-15);
        assert_eq!(sigma_s_decay(0.0, 0.2, 0.8), 0.2);
    }
}
