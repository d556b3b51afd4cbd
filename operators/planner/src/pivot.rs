//! The PIVOT baselines (Nasiriany et al. 2024, as adapted by the paper's appendix): iterative
//! visual prompting. Each round draws candidates from a Gaussian, restricted to X_free (the
//! paper's change to PIVOT), has them drawn on the image(s) and ranked by the VLM, and fits a
//! new Gaussian (mean and per-axis standard deviation) to the VLM's picks. After the last round
//! the VLM's best pick is the placement, facing the target.
//!
//! * PIVOT(I): `images: rgb` (candidates drawn on the RGB image only).
//! * PIVOT(M+, I_aff): `images: map_and_affordance_rgb` (our two images).
//!
//! Same state machine shape and messages as the coarse-to-fine sampler.

use dataflow_api::messages::planning::{
    BasePlacement, Candidate, CandidateRanking, CandidateSet, Placed, PlacementMethod, PlacementOutcome, PromptImages,
    RoundRecord,
};
use dataflow_api::messages::sensor::OccupancyGrid;
use dataflow_api::operator::{ConfigError, Validate};
use dataflow_api::rng::SplitMix64;
use serde::{Deserialize, Serialize};

use crate::error::{PlannerError, finite};
use crate::grid::FreeSpace;
use crate::optimisations::{InFlight, Optimisations, unstarted_set};
use crate::sampler::{Next, Step, draw_in_free_space, facing_with_arm, mean_of, validate_ranking};

/// PIVOT's parameters (the paper gives none for its baseline; these follow PIVOT's own setup:
/// a few rounds of about ten annotated candidates, the fit to the top picks).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PivotConfig {
    /// Rounds. Default 3.
    pub rounds: u32,
    /// Candidates drawn and shown per round. Default 10.
    pub candidates: usize,
    /// Picks the Gaussian is fitted to, rounds before the last. Default 3.
    pub top_k: usize,
    /// Standard deviation of the first round's Gaussian around the target, metres. Default 1.0
    /// (the sampler's sigma_sample, for a like-for-like comparison).
    pub initial_std: f64,
    /// Floor on the fitted standard deviation, metres. Default 0.05.
    pub min_std: f64,
    /// Optional truncation radius around the target, metres. Default none: the paper restricts
    /// PIVOT's candidates to X_free only.
    pub max_radius: Option<f64>,
    /// Gaussian draws allowed per round. Default 200 000.
    pub max_draws: u64,
    /// PIVOT(I): `rgb`; PIVOT(M+, I_aff): `map_and_affordance_rgb`. Default `rgb`.
    pub images: PromptImages,
    /// The final pose faces the target with the arm (as the sampler's; see
    /// [`crate::sampler::facing_with_arm`]). Default `TIAGO_LEFT_ARM_OFFSET_M`.
    pub arm_lateral_offset_m: f64,
    pub label: Option<String>,
}

impl Default for PivotConfig {
    fn default() -> Self {
        PivotConfig {
            rounds: 3,
            candidates: 10,
            top_k: 3,
            initial_std: 1.0,
            min_std: 0.05,
            max_radius: None,
            max_draws: 200_000,
            arm_lateral_offset_m: crate::sampler::TIAGO_LEFT_ARM_OFFSET_M,
            images: PromptImages::Rgb,
            label: None,
        }
    }
}

/// Every parameter's range, each error at its field.
impl Validate for PivotConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        let counts = [
            ("rounds", u64::from(self.rounds)),
            ("candidates", self.candidates as u64),
            ("top_k", self.top_k as u64),
            ("max_draws", self.max_draws),
        ];
        if let Some((name, _)) = counts.iter().find(|(_, n)| *n == 0) {
            return Err(ConfigError::at(*name, "must be >= 1, got 0"));
        }
        let positive =
            [("initial_std", Some(self.initial_std)), ("min_std", Some(self.min_std)), ("max_radius", self.max_radius)];
        for (name, v) in positive {
            if let Some(v) = v
                && !(v.is_finite() && v > 0.0)
            {
                return Err(ConfigError::at(name, format!("must be finite and > 0, got {v}")));
            }
        }
        Ok(())
    }
}

impl PivotConfig {
    pub fn label(&self) -> String {
        self.label.clone().unwrap_or_else(|| match self.images {
            PromptImages::Rgb => "pivot(I)".into(),
            PromptImages::MapAndAffordanceRgb => "pivot(M+,I_aff)".into(),
        })
    }
}

/// Fits a Gaussian to points: the mean and the per-axis (population) standard deviation,
/// floored at `min_std`.
pub fn fit_gaussian(points: &[[f64; 2]], min_std: f64) -> ([f64; 2], [f64; 2]) {
    let mean = mean_of(points.iter().copied());
    let n = points.len() as f64;
    let var = |k: usize| points.iter().map(|p| (p[k] - mean[k]).powi(2)).sum::<f64>() / n;
    (mean, [var(0).sqrt().max(min_std), var(1).sqrt().max(min_std)])
}

struct Running {
    target: [f64; 2],
    free: FreeSpace,
    rng: SplitMix64,
    set: CandidateSet,
    drawn: u64,
}

/// PIVOT as a state machine.
pub struct Pivot {
    config: PivotConfig,
    label: String,
    optimisations: Optimisations<Running>,
}

impl InFlight for Running {
    fn set(&self) -> &CandidateSet {
        &self.set
    }
}

impl Pivot {
    pub fn new(config: PivotConfig) -> Result<Pivot, PlannerError> {
        config.validate().map_err(|e| PlannerError::InvalidConfig(e.to_string()))?;
        let label = config.label();
        Ok(Pivot { config, label, optimisations: Optimisations::new() })
    }

    pub fn config(&self) -> &PivotConfig {
        &self.config
    }

    pub fn in_flight(&self) -> bool {
        self.optimisations.in_flight()
    }

    pub fn current_optimisation(&self) -> Option<u64> {
        self.optimisations.current()
    }

    /// The id of the latest `start` (ids count from 1; 0 before any start).
    pub fn last_optimisation(&self) -> u64 {
        self.optimisations.last()
    }

    pub fn abort(&mut self) -> Option<u64> {
        self.optimisations.abort()
    }

    /// Starts around the target point (world x, y) and returns round 1's candidates.
    pub fn start(&mut self, target: [f64; 2], x_free: &OccupancyGrid, seed: u64) -> Result<CandidateSet, PlannerError> {
        let optimisation = self.optimisations.begin();
        finite("PIVOT target point", &target)?;
        let free = FreeSpace::from_grid(x_free)?;
        if let Some(r) = self.config.max_radius
            && !free.any_free_within(target, r)
        {
            return Err(PlannerError::NoFreeCellWithinRadius { g: target, r_max: r });
        }
        let mut running = Running {
            target,
            free,
            rng: SplitMix64::new(seed),
            set: unstarted_set(
                optimisation,
                PlacementMethod::Pivot,
                &self.label,
                self.config.rounds,
                self.config.images,
                target,
                self.config.initial_std,
            ),
            drawn: 0,
        };
        self.run_round(&mut running, 1)?;
        let set = running.set.clone();
        self.optimisations.resume(running);
        Ok(set)
    }

    fn run_round(&self, r: &mut Running, round: u32) -> Result<(), PlannerError> {
        let c = &self.config;
        let (mean, std) = (r.set.sampling_mean, r.set.sampling_std);
        let truncation = c.max_radius.map(|radius| (r.target, radius));
        let draws = draw_in_free_space(&mut r.rng, &r.free, mean, std, truncation, c.candidates, c.max_draws);
        if draws.points.is_empty() {
            return Err(PlannerError::NoCandidateAccepted { centre: mean, drawn: draws.drawn });
        }
        r.drawn = draws.drawn;
        r.set.round = round;
        r.set.final_round = round == c.rounds;
        let wanted = if r.set.final_round { 1 } else { c.top_k };
        r.set.ranking_size = wanted.min(draws.points.len()) as u32;
        r.set.candidates = draws
            .points
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let z2 = ((p[0] - mean[0]) / std[0]).powi(2) + ((p[1] - mean[1]) / std[1]).powi(2);
                Candidate { index: i as u32 + 1, x: p[0], y: p[1], weight: (-0.5 * z2).exp(), probability: 0.0 }
            })
            .collect();
        Ok(())
    }

    /// Consumes the VLM's ranking of the current round (same validation as the sampler's).
    pub fn on_ranking(&mut self, ranking: &CandidateRanking) -> Result<Step, PlannerError> {
        let picks = validate_ranking(&self.optimisations.running()?.set, ranking)?;
        let mut r = self.optimisations.take()?;
        let points: Vec<[f64; 2]> = picks.iter().map(|&i| [r.set.candidates[i].x, r.set.candidates[i].y]).collect();
        let record = RoundRecord {
            optimisation: r.set.optimisation,
            method: PlacementMethod::Pivot,
            label: self.label.clone(),
            round: r.set.round,
            rounds: r.set.rounds,
            affordance_point: r.target,
            alpha: None,
            sigma_s: None,
            semantic_centre_before: None,
            semantic_centre_after: None,
            sampling_mean: r.set.sampling_mean,
            sampling_std: r.set.sampling_std,
            drawn: r.drawn,
            accepted: r.set.candidates.len() as u32,
            scored: r.set.candidates.iter().map(|c| [c.x, c.y, c.weight]).collect(),
            reach: Vec::new(),
            candidates: r.set.candidates.clone(),
            ranked: ranking.ranked.clone(),
            backend: ranking.backend.clone(),
        };
        if !r.set.final_round {
            let (mean, std) = fit_gaussian(&points, self.config.min_std);
            r.set.sampling_mean = mean;
            r.set.sampling_std = std;
            let next = r.set.round + 1;
            self.run_round(&mut r, next)?;
            let set = r.set.clone();
            self.optimisations.resume(r);
            return Ok(Step { record, next: Next::Round(set) });
        }
        // The last round's best pick; it was drawn in X_free.
        let best = r.set.candidates[picks[0]].index;
        let outcome = match facing_with_arm(points[0], r.target, self.config.arm_lateral_offset_m) {
            Ok(pose) => PlacementOutcome::Placed(Placed {
                pose,
                kept: vec![best],
                dropped: vec![],
                fallback: None,
                affordance_point_in_x_free: r.free.contains(r.target[0], r.target[1]),
            }),
            Err(e) => PlacementOutcome::Failed(e.to_failure()),
        };
        let placement = BasePlacement {
            optimisation: r.set.optimisation,
            method: PlacementMethod::Pivot,
            label: self.label.clone(),
            affordance_point: Some(r.target),
            rounds_done: r.set.round,
            outcome,
        };
        Ok(Step { record, next: Next::Done(placement) })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{grid_from, random_x_free, rank_by};

    #[test]
    fn gaussian_fit_matches_hand_computed_values() {
        let (m, s) = fit_gaussian(&[[0.0, 0.0], [2.0, 0.0], [1.0, 3.0]], 0.05);
        assert_eq!(m, [1.0, 1.0]);
        assert!((s[0] - (2.0f64 / 3.0).sqrt()).abs() < 1e-12 && (s[1] - 2.0f64.sqrt()).abs() < 1e-12);
        assert_eq!(fit_gaussian(&[[1.0, 1.0]], 0.05).1, [0.05, 0.05], "one pick: the floor");
    }

    #[test]
    fn pivot_iterates_towards_the_vlm_preference_inside_x_free() {
        let x_free = random_x_free(4, 6);
        let free = FreeSpace::from_grid(&x_free).unwrap();
        for images in [PromptImages::Rgb, PromptImages::MapAndAffordanceRgb] {
            let mut pivot = Pivot::new(PivotConfig { images, ..PivotConfig::default() }).unwrap();
            let mut set = pivot.start([0.0, 0.0], &x_free, 9).unwrap();
            let mut stds = vec![];
            let placement = loop {
                assert_eq!(set.images, images);
                assert!(set.candidates.iter().all(|c| free.contains(c.x, c.y)), "restricted to X_free");
                assert_eq!(set.ranking_size, if set.final_round { 1 } else { 3 });
                stds.push(set.sampling_std);
                // The "VLM" likes points near (1, 1).
                let step = pivot.on_ranking(&rank_by(&set, |x, y| -(x - 1.0).hypot(y - 1.0))).unwrap();
                assert_eq!(step.record.method, PlacementMethod::Pivot);
                match step.next {
                    Next::Round(s) => set = s,
                    Next::Done(p) => break p,
                }
            };
            assert_eq!(stds.len(), 3);
            assert!(stds[2][0] < stds[0][0] && stds[2][1] < stds[0][1], "the fit narrows: {stds:?}");
            let PlacementOutcome::Placed(p) = placement.outcome else { panic!("{:?}", placement.outcome) };
            assert!((p.pose.x - 1.0).hypot(p.pose.y - 1.0) < 0.5, "{:?}", p.pose);
            assert!(free.contains(p.pose.x, p.pose.y));
            assert_eq!(placement.label, if images == PromptImages::Rgb { "pivot(I)" } else { "pivot(M+,I_aff)" });
        }
    }

    #[test]
    fn pivot_errors_are_typed() {
        let none = grid_from(10, 10, 0.1, [0.0, 0.0], |_, _| false);
        let small = PivotConfig { max_draws: 100, ..PivotConfig::default() };
        assert!(matches!(
            Pivot::new(small).unwrap().start([0.5, 0.5], &none, 1),
            Err(PlannerError::NoCandidateAccepted { .. })
        ));
        let bounded = PivotConfig { max_radius: Some(1.0), ..PivotConfig::default() };
        assert!(matches!(
            Pivot::new(bounded).unwrap().start([0.5, 0.5], &none, 1),
            Err(PlannerError::NoFreeCellWithinRadius { .. })
        ));
        let open = grid_from(40, 40, 0.1, [-2.0, -2.0], |_, _| true);
        let mut pivot = Pivot::new(PivotConfig::default()).unwrap();
        let set = pivot.start([0.0, 0.0], &open, 1).unwrap();
        let short = CandidateRanking { optimisation: set.optimisation, round: 1, ranked: vec![1], backend: None };
        assert_eq!(
            pivot.on_ranking(&short).unwrap_err(),
            PlannerError::RankingTooShort { round: 1, got: 1, needed: 3 }
        );
        assert!(Pivot::new(PivotConfig { initial_std: 0.0, ..PivotConfig::default() }).is_err());
    }
}
