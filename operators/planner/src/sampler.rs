//! The coarse-to-fine base placement sampler: Algorithm 1 of the paper's appendix, as a pure
//! state machine. [`Sampler::start`] returns round 1's candidate set; every
//! [`Sampler::on_ranking`] returns the round's [`RoundRecord`] and either the next round's
//! set or the final [`BasePlacement`]. No transport, no clock: the same seed gives the same
//! placement.
//!
//! Every choice where the paper is ambiguous is made here, in [`SamplerConfig`], and listed in
//! the crate docs ("Choices where the paper is ambiguous").

use dataflow_api::messages::planning::{
    BasePlacement, Candidate, CandidateRanking, CandidateSet, FallbackReason, Placed, PlacementFallback,
    PlacementMethod, PlacementOutcome, PromptImages, RoundRecord,
};
use dataflow_api::messages::sensor::{OccupancyGrid, Pose2};
use dataflow_api::operator::{ConfigError, Validate};
use dataflow_api::rng::SplitMix64;
use serde::{Deserialize, Serialize};

use crate::error::{PlannerError, finite};
use crate::grid::FreeSpace;
use crate::math::{alpha_sigmoid, ln_phi_window, sigma_s_decay};
use crate::optimisations::{InFlight, Optimisations, unstarted_set};
use crate::reach::{ReachInputs, ReachScorer};

/// How alpha_t (the geometric weight) is chosen per round.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum AlphaSchedule {
    /// The paper's `alpha_t = alpha_max / (1 + exp(-gamma (t - T/2)))`.
    Sigmoid { alpha_max: f64, gamma: f64 },
    /// A constant alpha (the paper's ablation: 0, 0.5, 1).
    Fixed(f64),
}

/// What w_geo is (issue 13). The paper's is `distance`; the other two use the arm's
/// reachability R(x) in [0, 1] ([`ReachScorer`]) of the base the placement would take at x.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GeometricTerm {
    /// The paper's: `Phi`-window of the distance to g around r* (sigma_g, delta).
    #[default]
    Distance,
    /// w_geo = R(x): the reachability term *replaces* the distance window ("Ours +
    /// reachability"). r* is the paper's stand-in for "the arm can act from here"; R measures
    /// it, per task (the scenes' reference bases are 0.55-0.78 m from their targets, where the
    /// 0.1 m window around 0.7 m weighs them down by up to 3x), and already falls to 0 beyond
    /// the arm's reach, so multiplying would count distance twice.
    Reachability,
    /// w_geo = the distance window x R(x): the paper's prior with unreachable bases vetoed.
    DistanceTimesReachability,
}

/// The sampler's parameters. `Default` = the paper's hyper-parameter table; every field can be
/// overridden from the node's `config:` in YAML (unknown fields are errors).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SamplerConfig {
    /// N: candidates *accepted* per round (within r_max and in X_free). Default 1000.
    pub candidates: usize,
    /// Gaussian draws allowed per round to reach N accepted; the round goes on with fewer than
    /// N (and says so in the record) when the budget ends. Default 200 000.
    pub max_draws: u64,
    /// N_sample: candidates resampled (without replacement) and shown to the VLM. Default 20.
    pub shown: usize,
    /// T: rounds. Default 4.
    pub rounds: u32,
    /// r_max: truncation radius around g, metres. Default 1.2.
    pub r_max: f64,
    /// r*: preferred distance from g, metres. Default 0.7.
    pub r_star: f64,
    /// sigma_sample: standard deviation of the candidate Gaussian around g, metres. Default 1.0.
    pub sigma_sample: f64,
    /// sigma_g: standard deviation of the geometric window, metres. Default 0.1.
    pub sigma_g: f64,
    /// sigma_s(t) = sigma_s0 * sigma_s_decay^t, metres. Defaults 0.2 and 0.8.
    pub sigma_s0: f64,
    pub sigma_s_decay: f64,
    /// delta: half-width of the CDF window Phi, metres. Default 0.05.
    pub delta: f64,
    /// The alpha_t schedule. Default sigmoid with alpha_max 0.6, gamma 2.
    pub alpha: AlphaSchedule,
    /// The t fed to alpha_t and sigma_s(t) in round 1 (then +1 per round). Default 1: Algorithm 1
    /// counts `t = 1..T`, and the table's `0.8^t * 0.2` is evaluated at that same t.
    pub round_index_origin: u32,
    /// K: VLM picks averaged into mu in rounds t < T. Default 3.
    pub top_k: usize,
    /// Final round: the VLM's top `final_top` (5), of which the `final_drop` (2) farthest from
    /// their mean are dropped and the rest averaged.
    pub final_top: usize,
    pub final_drop: usize,
    /// The images the ranker shows (the paper: Obstacle Map+ with the Affordance RGB).
    pub images: PromptImages,
    /// The final pose faces g with the arm mounted this far left of the base axis (see
    /// [`facing_with_arm`]). Default [`TIAGO_LEFT_ARM_OFFSET_M`]; 0 faces g with the base centre.
    pub arm_lateral_offset_m: f64,
    /// Label for the recording; default derived from the alpha schedule (and the two options
    /// below when they are not the paper's).
    pub label: Option<String>,
    /// w_geo: the paper's distance window (default) or the arm's reachability (issue 13; needs
    /// a [`ReachScorer`], which the operator builds from its `reach` config).
    pub geometric: GeometricTerm,
    /// The semantic term. Default true (the paper). False, the reachability-only ablation:
    /// w_sem = 1 in every round, and each round's picks are the shown candidates of highest
    /// weight instead of the VLM's (the VLM is still asked, so the graph is the same; its
    /// answer is checked but not used, and the record's `ranked` holds the picks used).
    pub semantic: bool,
    /// The smallest R(x) the weight uses: an unreachable base keeps weight `floor^alpha_t`
    /// (not 0), so a round in which no candidate is reachable still shows N_sample candidates
    /// and the method degrades to the paper's. Default 1e-3.
    pub reach_floor: f64,
}

impl Default for SamplerConfig {
    fn default() -> Self {
        SamplerConfig {
            candidates: 1000,
            max_draws: 200_000,
            shown: 20,
            rounds: 4,
            r_max: 1.2,
            r_star: 0.7,
            sigma_sample: 1.0,
            sigma_g: 0.1,
            sigma_s0: 0.2,
            sigma_s_decay: 0.8,
            delta: 0.05,
            alpha: AlphaSchedule::Sigmoid { alpha_max: 0.6, gamma: 2.0 },
            round_index_origin: 1,
            top_k: 3,
            final_top: 5,
            final_drop: 2,
            images: PromptImages::MapAndAffordanceRgb,
            arm_lateral_offset_m: TIAGO_LEFT_ARM_OFFSET_M,
            label: None,
            geometric: GeometricTerm::Distance,
            semantic: true,
            reach_floor: 1e-3,
        }
    }
}

impl SamplerConfig {
    /// The paper's ablation variant with a fixed alpha (0, 0.5 or 1 in the paper).
    pub fn fixed_alpha(alpha: f64) -> SamplerConfig {
        SamplerConfig { alpha: AlphaSchedule::Fixed(alpha), ..SamplerConfig::default() }
    }

    /// The schedule index t of round `round` (1-based).
    pub fn schedule_t(&self, round: u32) -> f64 {
        (round - 1 + self.round_index_origin) as f64
    }

    /// alpha_t of a round.
    pub fn alpha_at(&self, round: u32) -> f64 {
        match self.alpha {
            AlphaSchedule::Sigmoid { alpha_max, gamma } => {
                alpha_sigmoid(self.schedule_t(round), self.rounds as f64, alpha_max, gamma)
            }
            AlphaSchedule::Fixed(a) => a,
        }
    }

    /// sigma_s of a round.
    pub fn sigma_s_at(&self, round: u32) -> f64 {
        sigma_s_decay(self.schedule_t(round), self.sigma_s0, self.sigma_s_decay)
    }

    /// The label written into messages.
    pub fn label(&self) -> String {
        self.label.clone().unwrap_or_else(|| {
            let alpha = match self.alpha {
                AlphaSchedule::Sigmoid { .. } => "alpha=sigmoid".to_string(),
                AlphaSchedule::Fixed(a) => format!("alpha={a}"),
            };
            let geometric = match self.geometric {
                GeometricTerm::Distance => "",
                GeometricTerm::Reachability => "+reachability",
                GeometricTerm::DistanceTimesReachability => "+distance*reachability",
            };
            let semantic = if self.semantic { "" } else { "+no_semantic" };
            format!("{alpha}{geometric}{semantic}")
        })
    }

    /// Whether w_geo needs the reachability term.
    pub fn uses_reachability(&self) -> bool {
        self.geometric != GeometricTerm::Distance
    }
}

/// Every parameter's range, each error at its field (`alpha.fixed`, `alpha.sigmoid.gamma`: the
/// schedule's YAML keys).
impl Validate for SamplerConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        let positive = [
            ("r_max", self.r_max),
            ("sigma_sample", self.sigma_sample),
            ("sigma_g", self.sigma_g),
            ("sigma_s0", self.sigma_s0),
            ("sigma_s_decay", self.sigma_s_decay),
            ("delta", self.delta),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(ConfigError::at(name, format!("must be finite and > 0, got {v}")));
            }
        }
        if !(self.r_star.is_finite() && self.r_star >= 0.0) {
            return Err(ConfigError::at("r_star", format!("must be finite and >= 0, got {}", self.r_star)));
        }
        let counts = [
            ("candidates", self.candidates as u64),
            ("max_draws", self.max_draws),
            ("shown", self.shown as u64),
            ("rounds", u64::from(self.rounds)),
            ("top_k", self.top_k as u64),
        ];
        if let Some((name, _)) = counts.iter().find(|(_, n)| *n == 0) {
            return Err(ConfigError::at(*name, "must be >= 1, got 0"));
        }
        if !(self.reach_floor.is_finite() && self.reach_floor > 0.0 && self.reach_floor <= 1.0) {
            return Err(ConfigError::at("reach_floor", format!("must be in (0, 1], got {}", self.reach_floor)));
        }
        if self.final_top <= self.final_drop {
            return Err(ConfigError::at(
                "final_top",
                format!("must exceed final_drop ({}), got {}", self.final_drop, self.final_top),
            ));
        }
        match self.alpha {
            AlphaSchedule::Fixed(a) if !(0.0..=1.0).contains(&a) => {
                Err(ConfigError::at("alpha.fixed", format!("must be in [0, 1], got {a}")))
            }
            AlphaSchedule::Sigmoid { alpha_max, .. } if !(0.0..=1.0).contains(&alpha_max) => {
                Err(ConfigError::at("alpha.sigmoid.alpha_max", format!("must be in [0, 1], got {alpha_max}")))
            }
            AlphaSchedule::Sigmoid { gamma, .. } if !gamma.is_finite() => {
                Err(ConfigError::at("alpha.sigmoid.gamma", format!("must be finite, got {gamma}")))
            }
            _ => Ok(()),
        }
    }
}

/// `ln w` of Algorithm 1, `w = w_geo^alpha * w_sem^(1 - alpha)`, from `ln w_geo` and `ln w_sem`.
/// A factor whose exponent is 0 is left out (0 * ln 0 would be NaN): alpha 0 ignores w_geo even
/// where it is 0, alpha 1 ignores w_sem.
pub fn combined_ln_weight(alpha: f64, ln_geo: f64, ln_sem: f64) -> f64 {
    let geo = if alpha == 0.0 { 0.0 } else { alpha * ln_geo };
    let sem = if alpha == 1.0 { 0.0 } else { (1.0 - alpha) * ln_sem };
    geo + sem
}

/// `ln w_geo` of a candidate at distance `d_g` from g with reachability `reach` (`None` when
/// the term is the paper's distance window).
pub fn ln_geometric(c: &SamplerConfig, d_g: f64, reach: Option<f64>) -> f64 {
    let ln_distance = || ln_phi_window(d_g, c.r_star, c.sigma_g, c.delta);
    let ln_reach = || reach.unwrap_or(0.0).max(c.reach_floor).ln();
    match c.geometric {
        GeometricTerm::Distance => ln_distance(),
        GeometricTerm::Reachability => ln_reach(),
        GeometricTerm::DistanceTimesReachability => ln_distance() + ln_reach(),
    }
}

/// What follows an answered round.
#[derive(Debug, Clone, PartialEq)]
pub enum Next {
    Round(CandidateSet),
    Done(BasePlacement),
}

/// An answered round: its record and what follows.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    pub record: RoundRecord,
    pub next: Next,
}

/// Gaussian candidates around a centre, truncated to a radius and restricted to X_free.
pub(crate) struct Draws {
    pub points: Vec<[f64; 2]>,
    pub drawn: u64,
}

/// Draws from `N(mean, diag(std^2))` until `wanted` points are accepted or `max_draws` are
/// spent. A point is accepted when it is within `radius` of `centre` (if given) and in X_free.
pub(crate) fn draw_in_free_space(
    rng: &mut SplitMix64,
    free: &FreeSpace,
    mean: [f64; 2],
    std: [f64; 2],
    truncation: Option<([f64; 2], f64)>,
    wanted: usize,
    max_draws: u64,
) -> Draws {
    let mut points = Vec::with_capacity(wanted);
    let mut drawn = 0;
    while points.len() < wanted && drawn < max_draws {
        drawn += 1;
        let zx: f64 = rng.normal();
        let zy: f64 = rng.normal();
        let p = [mean[0] + std[0] * zx, mean[1] + std[1] * zy];
        if let Some((c, r)) = truncation {
            let (dx, dy) = (p[0] - c[0], p[1] - c[1]);
            if dx * dx + dy * dy > r * r {
                continue;
            }
        }
        if free.contains(p[0], p[1]) {
            points.push(p);
        }
    }
    Draws { points, drawn }
}

/// Indices of `k` items drawn without replacement with probabilities proportional to
/// `exp(ln_weights)`, in draw order (Gumbel-top-k, equivalent to sequential draws without
/// replacement). Items of weight zero (`-inf`) are never drawn.
pub(crate) fn sample_without_replacement(rng: &mut SplitMix64, ln_weights: &[f64], k: usize) -> Vec<usize> {
    let mut keyed: Vec<(f64, usize)> = ln_weights
        .iter()
        .enumerate()
        .filter(|(_, lw)| **lw > f64::NEG_INFINITY)
        .map(|(i, &lw)| {
            // u in (0, 1]: -ln(-ln u) is a standard Gumbel draw.
            let u: f64 = 1.0 - rng.uniform();
            let u = u.max(f64::MIN_POSITIVE);
            (lw - (-u.ln()).max(f64::MIN_POSITIVE).ln(), i)
        })
        .collect();
    keyed.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    keyed.into_iter().take(k).map(|(_, i)| i).collect()
}

/// `ln sum exp(values)`.
pub(crate) fn log_sum_exp(values: &[f64]) -> f64 {
    let m = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if m == f64::NEG_INFINITY {
        return m;
    }
    m + values.iter().map(|v| (v - m).exp()).sum::<f64>().ln()
}

/// The paper's final rule: of the top picks, drop the `drop` farthest from their mean and
/// average the rest. Returns (average, kept positions, dropped positions) with positions into
/// `points`. Distance ties are broken by rank: the lower-ranked pick is dropped first.
pub fn final_rule(points: &[[f64; 2]], drop: usize) -> ([f64; 2], Vec<usize>, Vec<usize>) {
    let mean = mean_of(points.iter().copied());
    let mut by_distance: Vec<(f64, usize)> =
        points.iter().enumerate().map(|(i, p)| ((p[0] - mean[0]).hypot(p[1] - mean[1]), i)).collect();
    // Farthest first; on equal distance the later (lower-ranked) pick first.
    by_distance.sort_by(|a, b| b.0.total_cmp(&a.0).then(b.1.cmp(&a.1)));
    let drop = drop.min(points.len().saturating_sub(1));
    let mut dropped: Vec<usize> = by_distance[..drop].iter().map(|&(_, i)| i).collect();
    let mut kept: Vec<usize> = by_distance[drop..].iter().map(|&(_, i)| i).collect();
    kept.sort_unstable();
    dropped.sort_unstable();
    let average = mean_of(kept.iter().map(|&i| points[i]));
    (average, kept, dropped)
}

pub(crate) fn mean_of(points: impl Iterator<Item = [f64; 2]>) -> [f64; 2] {
    let (mut sx, mut sy, mut n) = (0.0, 0.0, 0usize);
    for p in points {
        sx += p[0];
        sy += p[1];
        n += 1;
    }
    [sx / n as f64, sy / n as f64]
}

/// The pose at `at` that faces `g` with the arm: turned so that `g` lies straight ahead of a
/// shoulder mounted `arm_lateral_offset_m` to the left of the base axis (negative: to the
/// right), i.e. at `+offset` on the base's y axis. The paper's placements "face" the target; a
/// TIAGo++ manipulating with its left arm faces it with that arm (`TIAGO_LEFT_ARM_OFFSET_M`),
/// not with the base centre, or the shoulder yaw runs into its limit. Closer than the offset,
/// it faces `g` with the base centre.
pub fn facing_with_arm(at: [f64; 2], g: [f64; 2], arm_lateral_offset_m: f64) -> Result<Pose2, PlannerError> {
    let (dx, dy) = (g[0] - at[0], g[1] - at[1]);
    let d = dx.hypot(dy);
    if d < 1e-9 {
        return Err(PlannerError::DegenerateHeading { at });
    }
    let turn = if arm_lateral_offset_m.abs() < d { (arm_lateral_offset_m / d).asin() } else { 0.0 };
    Ok(Pose2 { x: at[0], y: at[1], yaw: dataflow_api::geometry::wrap_angle(dy.atan2(dx) - turn) })
}

/// Lateral offset of TIAGo++'s left shoulder from the base axis, metres: the y of
/// `arm_left_1_joint`'s origin in `torso_lift_link` (tiago_dual.urdf, example-robot-data 6.0.0).
pub const TIAGO_LEFT_ARM_OFFSET_M: f64 = 0.19;

/// Validates a ranking against the set it answers and returns the candidates' positions
/// (0-based) of its first `needed` indices.
pub(crate) fn validate_ranking(set: &CandidateSet, ranking: &CandidateRanking) -> Result<Vec<usize>, PlannerError> {
    if ranking.optimisation != set.optimisation || ranking.round != set.round {
        return Err(PlannerError::RankingOutOfOrder {
            expected_optimisation: set.optimisation,
            expected_round: set.round,
            got_optimisation: ranking.optimisation,
            got_round: ranking.round,
        });
    }
    let max = set.candidates.len();
    let mut seen = vec![false; max];
    for &index in &ranking.ranked {
        if index == 0 || index as usize > max {
            return Err(PlannerError::RankingUnknownIndex { round: set.round, index, max });
        }
        let slot = &mut seen[index as usize - 1];
        if *slot {
            return Err(PlannerError::RankingDuplicateIndex { round: set.round, index });
        }
        *slot = true;
    }
    let needed = set.ranking_size as usize;
    if ranking.ranked.len() < needed {
        return Err(PlannerError::RankingTooShort { round: set.round, got: ranking.ranked.len(), needed });
    }
    Ok(ranking.ranked[..needed].iter().map(|&i| i as usize - 1).collect())
}

/// One running optimisation.
struct Running {
    g: [f64; 2],
    free: FreeSpace,
    rng: SplitMix64,
    /// mu after the last answered round (`None` before the first ranking).
    mu: Option<[f64; 2]>,
    set: CandidateSet,
    drawn: u64,
    scored: Vec<[f64; 3]>,
    /// R(x) of each `scored` candidate (empty without the reachability term).
    reach: Vec<f64>,
}

/// The coarse-to-fine sampler (Algorithm 1) as a state machine.
pub struct Sampler {
    config: SamplerConfig,
    label: String,
    optimisations: Optimisations<Running>,
    /// The reachability term (`geometric` other than `distance`).
    reach: Option<Box<dyn ReachScorer>>,
    /// Whether the term has begun the step of the optimisation being started.
    reach_ready: bool,
}

impl InFlight for Running {
    fn set(&self) -> &CandidateSet {
        &self.set
    }
}

impl Sampler {
    pub fn new(config: SamplerConfig) -> Result<Sampler, PlannerError> {
        config.validate().map_err(|e| PlannerError::InvalidConfig(e.to_string()))?;
        let label = config.label();
        Ok(Sampler { config, label, optimisations: Optimisations::new(), reach: None, reach_ready: false })
    }

    /// A sampler whose w_geo uses `reach` (config `geometric` other than `distance`).
    pub fn with_reach(config: SamplerConfig, reach: Box<dyn ReachScorer>) -> Result<Sampler, PlannerError> {
        let mut s = Sampler::new(config)?;
        s.reach = Some(reach);
        Ok(s)
    }

    /// Begins the step the next [`Sampler::start`] places the base for: the reachability term
    /// builds what does not change within it. Needed before every start when the config uses
    /// reachability; a no-op otherwise.
    pub fn begin_reach(&mut self, inputs: &ReachInputs<'_>) -> Result<(), PlannerError> {
        self.reach_ready = false;
        if !self.config.uses_reachability() {
            return Ok(());
        }
        let reach = self.reach.as_mut().ok_or_else(|| {
            PlannerError::Reachability("the config uses reachability but the sampler has no reachability term".into())
        })?;
        reach.begin_step(inputs).map_err(PlannerError::Reachability)?;
        self.reach_ready = true;
        Ok(())
    }

    pub fn config(&self) -> &SamplerConfig {
        &self.config
    }

    /// Whether an optimisation is waiting for a ranking.
    pub fn in_flight(&self) -> bool {
        self.optimisations.in_flight()
    }

    /// The id of the optimisation in flight.
    pub fn current_optimisation(&self) -> Option<u64> {
        self.optimisations.current()
    }

    /// The id of the latest `start` (ids count from 1; 0 before any start).
    pub fn last_optimisation(&self) -> u64 {
        self.optimisations.last()
    }

    /// Abandons the optimisation in flight, if any; returns its id.
    pub fn abort(&mut self) -> Option<u64> {
        self.optimisations.abort()
    }

    /// Starts an optimisation around the affordance point `g` (world x, y) in `x_free`
    /// (0 = in X_free) and returns round 1's candidates. An optimisation in flight is abandoned.
    pub fn start(&mut self, g: [f64; 2], x_free: &OccupancyGrid, seed: u64) -> Result<CandidateSet, PlannerError> {
        let optimisation = self.optimisations.begin();
        finite("affordance point g", &g)?;
        if self.config.uses_reachability() && !std::mem::take(&mut self.reach_ready) {
            return Err(PlannerError::Reachability(
                "the step's reachability inputs were not given before the start (begin_reach)".into(),
            ));
        }
        let free = FreeSpace::from_grid(x_free)?;
        if !free.any_free_within(g, self.config.r_max) {
            return Err(PlannerError::NoFreeCellWithinRadius { g, r_max: self.config.r_max });
        }
        let mut running = Running {
            g,
            free,
            rng: SplitMix64::new(seed),
            mu: None,
            set: unstarted_set(
                optimisation,
                PlacementMethod::CoarseToFine,
                &self.label,
                self.config.rounds,
                self.config.images,
                g,
                self.config.sigma_sample,
            ),
            drawn: 0,
            scored: Vec::new(),
            reach: Vec::new(),
        };
        self.run_round(&mut running, 1)?;
        let set = running.set.clone();
        self.optimisations.resume(running);
        Ok(set)
    }

    /// Sampling and scoring of round `round` (Algorithm 1, lines 3-8).
    fn run_round(&mut self, r: &mut Running, round: u32) -> Result<(), PlannerError> {
        let c = &self.config;
        let alpha = c.alpha_at(round);
        let sigma_s = c.sigma_s_at(round);
        let draws = draw_in_free_space(
            &mut r.rng,
            &r.free,
            r.g,
            [c.sigma_sample; 2],
            Some((r.g, c.r_max)),
            c.candidates,
            c.max_draws,
        );
        if draws.points.is_empty() {
            return Err(PlannerError::NoCandidateAccepted { centre: r.g, drawn: draws.drawn });
        }
        // R(x) of every candidate, at the pose the placement would take there (facing g with
        // the arm); a candidate on g itself (no heading) is scored facing +x.
        let reach = match (c.uses_reachability(), self.reach.as_mut()) {
            (false, _) => None,
            (true, None) => {
                return Err(PlannerError::Reachability(
                    "the config uses reachability but the sampler has no reachability term".into(),
                ));
            }
            (true, Some(term)) => {
                let offset = c.arm_lateral_offset_m;
                let poses: Vec<Pose2> = draws
                    .points
                    .iter()
                    .map(|&p| facing_with_arm(p, r.g, offset).unwrap_or(Pose2 { x: p[0], y: p[1], yaw: 0.0 }))
                    .collect();
                let scores = term.scores(&poses).map_err(PlannerError::Reachability)?;
                if scores.len() != poses.len() || scores.iter().any(|v| !(0.0..=1.0).contains(v)) {
                    return Err(PlannerError::Reachability(format!(
                        "the term returned {} scores for {} candidates, or one outside [0, 1]",
                        scores.len(),
                        poses.len()
                    )));
                }
                Some(scores)
            }
        };
        // ln w = alpha ln w_geo + (1 - alpha) ln w_sem, w_sem = 1 before mu exists (and
        // always with the semantic term off).
        let ln_w: Vec<f64> = draws
            .points
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let d_g = (p[0] - r.g[0]).hypot(p[1] - r.g[1]);
                let ln_geo = ln_geometric(c, d_g, reach.as_ref().map(|s| s[i]));
                let ln_sem = match r.mu {
                    Some(mu) if c.semantic => ln_phi_window((p[0] - mu[0]).hypot(p[1] - mu[1]), 0.0, sigma_s, c.delta),
                    _ => 0.0,
                };
                combined_ln_weight(alpha, ln_geo, ln_sem)
            })
            .collect();
        let ln_total = log_sum_exp(&ln_w);
        let picked = sample_without_replacement(&mut r.rng, &ln_w, c.shown);
        let candidates: Vec<Candidate> = picked
            .iter()
            .enumerate()
            .map(|(label, &i)| Candidate {
                index: label as u32 + 1,
                x: draws.points[i][0],
                y: draws.points[i][1],
                weight: ln_w[i].exp(),
                probability: (ln_w[i] - ln_total).exp(),
            })
            .collect();
        let final_round = round == c.rounds;
        let wanted = if final_round { c.final_top } else { c.top_k };
        r.scored = draws.points.iter().zip(&ln_w).map(|(p, lw)| [p[0], p[1], lw.exp()]).collect();
        r.reach = reach.unwrap_or_default();
        r.drawn = draws.drawn;
        r.set.round = round;
        r.set.final_round = final_round;
        r.set.ranking_size = wanted.min(candidates.len()) as u32;
        r.set.alpha = Some(alpha);
        r.set.sigma_s = Some(sigma_s);
        r.set.semantic_centre = r.mu;
        r.set.candidates = candidates;
        Ok(())
    }

    /// Consumes the VLM's ranking of the current round. A ranking that fails validation leaves
    /// the optimisation in flight unchanged (a corrected ranking may follow, or the caller
    /// aborts); a sampling failure of the next round ends it.
    pub fn on_ranking(&mut self, ranking: &CandidateRanking) -> Result<Step, PlannerError> {
        let mut picks = validate_ranking(&self.optimisations.running()?.set, ranking)?;
        let mut r = self.optimisations.take()?;
        let mut ranked = ranking.ranked.clone();
        if !self.config.semantic {
            // The reachability-only ablation: the shown candidates of highest weight (ties: the
            // lower label), not the VLM's picks.
            let mut order: Vec<usize> = (0..r.set.candidates.len()).collect();
            order.sort_by(|&a, &b| r.set.candidates[b].weight.total_cmp(&r.set.candidates[a].weight).then(a.cmp(&b)));
            order.truncate(picks.len());
            ranked = order.iter().map(|&i| r.set.candidates[i].index).collect();
            picks = order;
        }
        let positions: Vec<[f64; 2]> = picks.iter().map(|&i| [r.set.candidates[i].x, r.set.candidates[i].y]).collect();
        let mut record = RoundRecord {
            optimisation: r.set.optimisation,
            method: PlacementMethod::CoarseToFine,
            label: self.label.clone(),
            round: r.set.round,
            rounds: r.set.rounds,
            affordance_point: r.g,
            alpha: r.set.alpha,
            sigma_s: r.set.sigma_s,
            semantic_centre_before: r.mu,
            semantic_centre_after: None,
            sampling_mean: r.set.sampling_mean,
            sampling_std: r.set.sampling_std,
            drawn: r.drawn,
            accepted: r.scored.len() as u32,
            scored: std::mem::take(&mut r.scored),
            reach: std::mem::take(&mut r.reach),
            candidates: r.set.candidates.clone(),
            ranked,
            backend: ranking.backend.clone(),
        };
        if !r.set.final_round {
            // Rounds t < T: mu_t = mean of the top K; sigma_s decays with t (sigma_s_at).
            let mu = mean_of(positions.iter().copied());
            record.semantic_centre_after = Some(mu);
            r.mu = Some(mu);
            let next_round = r.set.round + 1;
            self.run_round(&mut r, next_round)?;
            let set = r.set.clone();
            self.optimisations.resume(r);
            return Ok(Step { record, next: Next::Round(set) });
        }
        // Round T: top 5, drop the 2 farthest from their mean, average the other 3.
        let (average, kept, dropped) = final_rule(&positions, self.config.final_drop);
        let label_of = |pos: usize| r.set.candidates[picks[pos]].index;
        let (at, fallback) = if r.free.contains(average[0], average[1]) {
            (average, None)
        } else {
            let reason = if r.free.frame.cell_of(average[0], average[1]).is_some() {
                FallbackReason::AverageNotInXFree
            } else {
                FallbackReason::AverageOutsideMap
            };
            // The nearest kept candidate; every candidate was drawn inside X_free.
            let nearest = kept
                .iter()
                .copied()
                .min_by(|&a, &b| {
                    let da = (positions[a][0] - average[0]).hypot(positions[a][1] - average[1]);
                    let db = (positions[b][0] - average[0]).hypot(positions[b][1] - average[1]);
                    da.total_cmp(&db)
                })
                .unwrap_or(0);
            (
                positions[nearest],
                Some(PlacementFallback { reason, rejected: average, candidate_index: label_of(nearest) }),
            )
        };
        let outcome = match facing_with_arm(at, r.g, self.config.arm_lateral_offset_m) {
            Ok(pose) => PlacementOutcome::Placed(Placed {
                pose,
                kept: kept.iter().map(|&k| label_of(k)).collect(),
                dropped: dropped.iter().map(|&k| label_of(k)).collect(),
                fallback,
                affordance_point_in_x_free: r.free.contains(r.g[0], r.g[1]),
            }),
            Err(e) => PlacementOutcome::Failed(e.to_failure()),
        };
        let placement = BasePlacement {
            optimisation: r.set.optimisation,
            method: PlacementMethod::CoarseToFine,
            label: self.label.clone(),
            affordance_point: Some(r.g),
            rounds_done: r.set.round,
            outcome,
        };
        Ok(Step { record, next: Next::Done(placement) })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::phi_window;
    use crate::testutil::{grid_from, random_x_free, rank_by, rank_randomly};

    /// Runs a whole optimisation with a ranker; returns the records and the placement.
    fn run(
        sampler: &mut Sampler,
        g: [f64; 2],
        x_free: &OccupancyGrid,
        seed: u64,
        mut ranker: impl FnMut(&CandidateSet) -> CandidateRanking,
    ) -> (Vec<CandidateSet>, Vec<RoundRecord>, BasePlacement) {
        let mut set = sampler.start(g, x_free, seed).expect("start");
        let (mut sets, mut records) = (vec![], vec![]);
        loop {
            sets.push(set.clone());
            let step = sampler.on_ranking(&ranker(&set)).expect("ranking accepted");
            records.push(step.record);
            match step.next {
                Next::Round(s) => set = s,
                Next::Done(p) => return (sets, records, p),
            }
        }
    }

    fn placed(p: &BasePlacement) -> &Placed {
        match &p.outcome {
            PlacementOutcome::Placed(placed) => placed,
            PlacementOutcome::Failed(f) => panic!("expected a placement, got {f:?}"),
        }
    }

    #[test]
    fn properties_hold_over_random_maps_and_seeds() {
        let config = SamplerConfig::default();
        let mut sampler = Sampler::new(config.clone()).unwrap();
        let g = [0.25, 0.0]; // on the object's edge
        let mut ranker_rng = SplitMix64::new(99);
        let mut maps = 0;
        for map_seed in 0..30u64 {
            let x_free = random_x_free(map_seed, 8);
            let free = FreeSpace::from_grid(&x_free).unwrap();
            if !free.any_free_within(g, config.r_max) {
                continue;
            }
            maps += 1;
            for seed in 0..2u64 {
                let (sets, records, placement) =
                    run(&mut sampler, g, &x_free, seed * 1000 + map_seed, |s| rank_randomly(s, &mut ranker_rng));
                assert_eq!(sets.len(), 4);
                for (set, record) in sets.iter().zip(&records) {
                    let t = set.round as f64;
                    assert_eq!(set.alpha, Some(0.6 / (1.0 + (-2.0 * (t - 2.0)).exp())), "alpha_t closed form");
                    assert_eq!(set.sigma_s, Some(0.2 * 0.8f64.powf(t)), "sigma_s closed form");
                    assert_eq!(set.final_round, set.round == 4);
                    assert_eq!(
                        set.ranking_size as usize,
                        if set.final_round { 5 } else { 3 }.min(set.candidates.len())
                    );
                    // Shown candidates: distinct, labelled 1..n, in X_free and within r_max.
                    let labels: Vec<u32> = set.candidates.iter().map(|c| c.index).collect();
                    assert_eq!(labels, (1..=set.candidates.len() as u32).collect::<Vec<_>>());
                    for c in &set.candidates {
                        assert!((c.x - g[0]).hypot(c.y - g[1]) <= config.r_max);
                        assert!(free.contains(c.x, c.y));
                        assert!(
                            c.weight.is_finite()
                                && c.weight >= 0.0
                                && c.probability.is_finite()
                                && c.probability >= 0.0
                        );
                    }
                    let mut seen = set.candidates.iter().map(|c| (c.x.to_bits(), c.y.to_bits())).collect::<Vec<_>>();
                    seen.sort_unstable();
                    seen.dedup();
                    assert_eq!(seen.len(), set.candidates.len(), "resampling is without replacement");
                    // Every scored candidate, and its weight against the closed form.
                    let total: f64 = record.scored.iter().map(|s| s[2]).sum();
                    for &[x, y, w] in &record.scored {
                        assert!((x - g[0]).hypot(y - g[1]) <= config.r_max && free.contains(x, y));
                        assert!(w.is_finite() && w >= 0.0);
                        let a = set.alpha.unwrap();
                        let w_geo = phi_window((x - g[0]).hypot(y - g[1]), 0.7, 0.1, 0.05);
                        let w_sem = set.semantic_centre.map_or(1.0, |mu| {
                            phi_window((x - mu[0]).hypot(y - mu[1]), 0.0, set.sigma_s.unwrap(), 0.05)
                        });
                        let closed = w_geo.powf(a) * w_sem.powf(1.0 - a);
                        assert!((w - closed).abs() <= 1e-12 + 1e-9 * closed, "w({x}, {y}) = {w}, closed form {closed}");
                    }
                    for c in &set.candidates {
                        assert!((c.probability - c.weight / total).abs() <= 1e-9 * c.probability.max(1e-300) + 1e-15);
                    }
                    assert!(record.accepted as usize <= config.candidates && record.drawn >= record.accepted as u64);
                }
                // mu_t = mean of the top K after every round t < T.
                for (set, record) in sets.iter().zip(&records).take(3) {
                    let picks: Vec<&Candidate> =
                        record.ranked.iter().take(3).map(|&i| &set.candidates[i as usize - 1]).collect();
                    let mu =
                        [picks.iter().map(|c| c.x).sum::<f64>() / 3.0, picks.iter().map(|c| c.y).sum::<f64>() / 3.0];
                    assert_eq!(record.semantic_centre_after, Some(mu));
                }
                let p = placed(&placement);
                assert_eq!((p.kept.len(), p.dropped.len()), (3, 2));
                assert!(free.contains(p.pose.x, p.pose.y), "the placement is in X_free (fallback if needed)");
                // It faces g with the left arm: g lies straight ahead of the shoulder, which
                // sits TIAGO_LEFT_ARM_OFFSET_M to the left of the base axis.
                let (c, s) = (p.pose.yaw.cos(), p.pose.yaw.sin());
                let (dx, dy) = (g[0] - p.pose.x, g[1] - p.pose.y);
                let g_in_base = [c * dx + s * dy, -s * dx + c * dy];
                assert!(
                    g_in_base[0] > 0.0 && (g_in_base[1] - TIAGO_LEFT_ARM_OFFSET_M).abs() < 1e-9,
                    "faces g with the arm: {g_in_base:?}"
                );
                assert!(!p.affordance_point_in_x_free);
            }
        }
        assert!(maps >= 20, "most random maps leave free space near g ({maps})");
    }

    /// A stand-in reachability term: R(x) = 1 where x > 0, else 0, at any yaw; it records the
    /// bases it was asked about.
    struct HalfPlane {
        begun: u32,
        asked: std::sync::Arc<std::sync::Mutex<Vec<Pose2>>>,
    }

    impl ReachScorer for HalfPlane {
        fn begin_step(&mut self, inputs: &ReachInputs<'_>) -> Result<(), String> {
            if inputs.grasps.is_empty() && !inputs.target_point.iter().all(|v| v.is_finite()) {
                return Err("g not finite".into());
            }
            self.begun += 1;
            Ok(())
        }
        fn scores(&mut self, bases: &[Pose2]) -> Result<Vec<f64>, String> {
            self.asked.lock().unwrap().extend_from_slice(bases);
            Ok(bases.iter().map(|b| if b.x > 0.0 { 1.0 } else { 0.0 }).collect())
        }
    }

    fn reach_inputs(grid: &OccupancyGrid) -> ReachInputs<'_> {
        ReachInputs {
            obstacles: grid,
            grasps: &[],
            free_axis_rotation: false,
            free_yaw: false,
            yaw_axis: [0.0, 0.0],
            target_point: [0.0, 0.0, 0.8],
            seed: 1,
        }
    }

    fn reach_sampler(config: SamplerConfig) -> (Sampler, std::sync::Arc<std::sync::Mutex<Vec<Pose2>>>) {
        let asked = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        (Sampler::with_reach(config, Box::new(HalfPlane { begun: 0, asked: asked.clone() })).unwrap(), asked)
    }

    #[test]
    fn the_combined_weight_for_alpha_zero_and_one() {
        let (ln_geo, ln_sem) = ((0.3f64).ln(), (0.6f64).ln());
        // alpha 0: w = w_sem, even where w_geo is 0 (no 0 * ln 0 = NaN); alpha 1: w = w_geo.
        assert_eq!(combined_ln_weight(0.0, ln_geo, ln_sem), ln_sem);
        assert_eq!(combined_ln_weight(0.0, f64::NEG_INFINITY, ln_sem), ln_sem);
        assert_eq!(combined_ln_weight(1.0, ln_geo, ln_sem), ln_geo);
        assert_eq!(combined_ln_weight(1.0, ln_geo, f64::NEG_INFINITY), ln_geo);
        assert!((combined_ln_weight(0.5, ln_geo, ln_sem).exp() - (0.3f64 * 0.6).sqrt()).abs() < 1e-15);
        // w_geo with reachability: replaced (R, floored) or multiplied with the distance window.
        let c = |geometric| SamplerConfig { geometric, ..SamplerConfig::default() };
        let window = crate::math::phi_window(0.55, 0.7, 0.1, 0.05);
        assert_eq!(ln_geometric(&c(GeometricTerm::Distance), 0.55, None), ln_phi_window(0.55, 0.7, 0.1, 0.05));
        assert!((ln_geometric(&c(GeometricTerm::Reachability), 0.55, Some(0.8)).exp() - 0.8).abs() < 1e-15);
        assert!(
            (ln_geometric(&c(GeometricTerm::Reachability), 0.55, Some(0.0)).exp() - 1e-3).abs() < 1e-15,
            "the floor"
        );
        assert!(
            (ln_geometric(&c(GeometricTerm::DistanceTimesReachability), 0.55, Some(0.8)).exp() - 0.8 * window).abs()
                < 1e-12
        );

        // In a run: alpha 1 with R replacing w_geo, every scored candidate's weight is
        // max(R, floor) exactly; alpha 0 ignores R (round 1: w = 1 everywhere).
        let x_free = grid_from(80, 80, 0.05, [-2.0, -2.0], |x, y| x.hypot(y) > 0.3);
        for (alpha, want) in [(1.0, None), (0.0, Some(1.0))] {
            let (mut sampler, asked) = reach_sampler(SamplerConfig {
                geometric: GeometricTerm::Reachability,
                ..SamplerConfig::fixed_alpha(alpha)
            });
            sampler.begin_reach(&reach_inputs(&x_free)).unwrap();
            let (sets, records, _) = run(&mut sampler, [0.0, 0.0], &x_free, 3, |s| rank_by(s, |x, y| x + y));
            for record in &records {
                // The record carries R(x) of each scored candidate, for the heat maps.
                assert_eq!(record.reach.len(), record.scored.len());
                for (s, r) in record.scored.iter().zip(&record.reach) {
                    assert_eq!(*r, if s[0] > 0.0 { 1.0 } else { 0.0 });
                }
                for &[x, _, w] in &record.scored {
                    let r = if x > 0.0 { 1.0 } else { 1e-3 };
                    let expected = want.unwrap_or(r);
                    if alpha == 0.0 && record.round > 1 {
                        continue; // w_sem from mu: checked by the paper's tests
                    }
                    assert!((w - expected).abs() < 1e-12, "alpha {alpha}: w({x}) = {w}, want {expected}");
                }
            }
            if alpha == 1.0 {
                let shown: Vec<&Candidate> = sets.iter().flat_map(|s| &s.candidates).collect();
                let reachable = shown.iter().filter(|c| c.x > 0.0).count();
                assert!(
                    reachable * 100 >= shown.len() * 95,
                    "alpha 1: {reachable} of {} shown candidates reachable",
                    shown.len()
                );
            }
            // The term is asked about the pose the placement would take: facing g with the arm.
            let asked = asked.lock().unwrap();
            assert_eq!(asked.len(), records.iter().map(|r| r.scored.len()).sum::<usize>());
            for b in asked.iter().take(50) {
                assert_eq!(*b, facing_with_arm([b.x, b.y], [0.0, 0.0], TIAGO_LEFT_ARM_OFFSET_M).unwrap());
            }
        }
    }

    #[test]
    fn with_the_semantic_term_off_the_picks_are_the_heaviest_shown_candidates() {
        let x_free = grid_from(80, 80, 0.05, [-2.0, -2.0], |x, y| x.hypot(y) > 0.3);
        let config =
            SamplerConfig { geometric: GeometricTerm::Reachability, semantic: false, ..SamplerConfig::default() };
        assert_eq!(config.label(), "alpha=sigmoid+reachability+no_semantic");
        let (mut sampler, _) = reach_sampler(config);
        sampler.begin_reach(&reach_inputs(&x_free)).unwrap();
        // The "VLM" always prefers the unreachable side (-x); its picks are not used.
        let (sets, records, placement) = run(&mut sampler, [0.0, 0.0], &x_free, 5, |s| rank_by(s, |x, _| -x));
        for (set, record) in sets.iter().zip(&records) {
            let mut by_weight: Vec<&Candidate> = set.candidates.iter().collect();
            by_weight.sort_by(|a, b| b.weight.total_cmp(&a.weight).then(a.index.cmp(&b.index)));
            let want: Vec<u32> = by_weight.iter().take(set.ranking_size as usize).map(|c| c.index).collect();
            assert_eq!(record.ranked, want, "round {}", set.round);
            // w_sem = 1 in every round: the weight is R^alpha_t only.
            for &[x, _, w] in &record.scored {
                let r: f64 = if x > 0.0 { 1.0 } else { 1e-3 };
                assert!((w - r.powf(set.alpha.unwrap())).abs() < 1e-12);
            }
        }
        assert!(placed(&placement).pose.x > 0.0, "placed on the reachable side: {:?}", placed(&placement).pose);
    }

    #[test]
    fn the_reachability_options_default_off_and_need_their_inputs() {
        let d = SamplerConfig::default();
        assert_eq!((d.geometric, d.semantic, d.label()), (GeometricTerm::Distance, true, "alpha=sigmoid".to_string()));
        assert_eq!(
            SamplerConfig { geometric: GeometricTerm::Reachability, ..SamplerConfig::fixed_alpha(0.5) }.label(),
            "alpha=0.5+reachability"
        );
        let x_free = grid_from(80, 80, 0.05, [-2.0, -2.0], |x, y| x.hypot(y) > 0.3);
        let reach = SamplerConfig { geometric: GeometricTerm::Reachability, ..SamplerConfig::default() };
        // Without a term, or without the step's inputs: typed errors, nothing in flight.
        let mut bare = Sampler::new(reach.clone()).unwrap();
        assert!(matches!(bare.begin_reach(&reach_inputs(&x_free)), Err(PlannerError::Reachability(_))));
        let (mut sampler, _) = reach_sampler(reach.clone());
        let err = sampler.start([0.0, 0.0], &x_free, 1).unwrap_err();
        assert!(matches!(&err, PlannerError::Reachability(m) if m.contains("begin_reach")), "{err}");
        assert_eq!(err.kind(), dataflow_api::messages::planning::PlanningFailureKind::MissingInput);
        assert!(!sampler.in_flight());
        // A term that refuses its inputs: the error is the term's.
        let mut bad = reach_inputs(&x_free);
        bad.target_point = [f64::NAN, 0.0, 0.0];
        assert_eq!(sampler.begin_reach(&bad), Err(PlannerError::Reachability("g not finite".into())));
        // Each start needs its own begin_reach.
        sampler.begin_reach(&reach_inputs(&x_free)).unwrap();
        sampler.start([0.0, 0.0], &x_free, 1).unwrap();
        assert!(sampler.start([0.0, 0.0], &x_free, 1).is_err());
        // The floor's range; YAML names.
        assert!(matches!(
            Sampler::new(SamplerConfig { reach_floor: 0.0, ..reach.clone() }),
            Err(PlannerError::InvalidConfig(_))
        ));
        let c: SamplerConfig =
            serde_json::from_value(serde_json::json!({"geometric": "distance_times_reachability", "semantic": false}))
                .unwrap();
        assert_eq!((c.geometric, c.semantic), (GeometricTerm::DistanceTimesReachability, false));
    }

    #[test]
    fn final_rule_on_hand_made_inputs() {
        // (top 5 best first, expected kept positions, expected average)
        type Case<'a> = (&'a [[f64; 2]], &'a [usize], [f64; 2]);
        let cases: [Case; 3] = [
            (&[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [10.0, 10.0], [-5.0, 0.0]], &[0, 1, 2], [1.0 / 3.0, 1.0 / 3.0]),
            (&[[9.0, 9.0], [0.0, 0.0], [0.2, 0.0], [0.0, 0.2], [8.0, 8.0]], &[1, 2, 3], [0.2 / 3.0, 0.2 / 3.0]),
            // Symmetric: four corners and the centre; distances tie, the lowest-ranked go first.
            (&[[0.0, 0.0], [1.0, 1.0], [-1.0, -1.0], [1.0, -1.0], [-1.0, 1.0]], &[0, 1, 2], [0.0, 0.0]),
        ];
        for (points, kept_want, avg_want) in cases {
            let (avg, kept, dropped) = final_rule(points, 2);
            assert_eq!(kept, kept_want, "{points:?}");
            assert_eq!(dropped.len(), 2);
            assert!(
                (avg[0] - avg_want[0]).abs() < 1e-12 && (avg[1] - avg_want[1]).abs() < 1e-12,
                "{avg:?} vs {avg_want:?}"
            );
        }
        // Fewer picks than 5: never drop everything.
        let (avg, kept, _) = final_rule(&[[1.0, 2.0]], 2);
        assert_eq!((avg, kept), ([1.0, 2.0], vec![0]));
    }

    #[test]
    fn final_rule_is_applied_to_the_vlm_top_five_with_their_labels() {
        let x_free = grid_from(80, 80, 0.05, [-2.0, -2.0], |x, y| x.hypot(y) > 0.3);
        let mut sampler = Sampler::new(SamplerConfig::default()).unwrap();
        let (sets, _, placement) = run(&mut sampler, [0.0, 0.0], &x_free, 5, |s| rank_by(s, |x, _| x));
        let last = sets.last().unwrap();
        let top5 = rank_by(last, |x, _| x).ranked;
        let pts: Vec<[f64; 2]> =
            top5.iter().map(|&i| [last.candidates[i as usize - 1].x, last.candidates[i as usize - 1].y]).collect();
        let (avg, kept, _) = final_rule(&pts, 2);
        let p = placed(&placement);
        assert_eq!(p.kept, kept.iter().map(|&k| top5[k]).collect::<Vec<_>>());
        assert!(p.fallback.is_none());
        assert_eq!([p.pose.x, p.pose.y], avg);
    }

    #[test]
    fn a_one_sided_ranker_pulls_mu_to_its_side_within_t_rounds() {
        // Open space around the object; the ranker always prefers the +y side (the "handle").
        let x_free = grid_from(80, 80, 0.05, [-2.0, -2.0], |x, y| x.hypot(y) > 0.3);
        for seed in 0..10 {
            let mut sampler = Sampler::new(SamplerConfig::default()).unwrap();
            let (sets, records, placement) = run(&mut sampler, [0.0, 0.0], &x_free, seed, |s| rank_by(s, |_, y| y));
            let mu = records[2].semantic_centre_after.unwrap();
            assert!(mu[1] > 0.5 && mu[0].abs() < 0.4, "seed {seed}: mu after round T-1 is {mu:?}");
            let last = sets.last().unwrap();
            let on_side = last.candidates.iter().filter(|c| c.y > 0.2).count();
            assert!(
                on_side * 10 >= last.candidates.len() * 8,
                "seed {seed}: {on_side}/{} final candidates on +y",
                last.candidates.len()
            );
            let p = placed(&placement);
            let bearing = p.pose.y.atan2(p.pose.x).to_degrees();
            assert!((bearing - 90.0).abs() < 30.0, "seed {seed}: placement bearing {bearing} deg");
        }
    }

    #[test]
    fn with_alpha_one_samples_concentrate_on_the_r_star_ring() {
        let x_free = grid_from(80, 80, 0.05, [-2.0, -2.0], |x, y| x.hypot(y) > 0.3);
        let near_ring_fraction = |alpha: f64| {
            let (mut near, mut all) = (0, 0);
            for seed in 0..10 {
                let set =
                    Sampler::new(SamplerConfig::fixed_alpha(alpha)).unwrap().start([0.0, 0.0], &x_free, seed).unwrap();
                assert_eq!(set.alpha, Some(alpha));
                near += set.candidates.iter().filter(|c| (c.x.hypot(c.y) - 0.7).abs() < 0.2).count();
                all += set.candidates.len();
            }
            near as f64 / all as f64
        };
        let ring = near_ring_fraction(1.0);
        assert!(ring >= 0.9, "alpha 1: {ring} of the shown candidates within 0.2 m of r*");
        // Without the geometric term (alpha 0, round 1: w = 1) the same draws are not concentrated.
        let flat = near_ring_fraction(0.0);
        assert!(flat < 0.6, "alpha 0: {flat}");
    }

    #[test]
    fn fixed_alpha_variants_run_and_record_their_alpha() {
        let x_free = random_x_free(7, 5);
        for a in [0.0, 0.5, 1.0] {
            let mut sampler = Sampler::new(SamplerConfig::fixed_alpha(a)).unwrap();
            let (sets, records, placement) = run(&mut sampler, [0.25, 0.0], &x_free, 1, |s| rank_by(s, |x, y| x - y));
            assert!(sets.iter().all(|s| s.alpha == Some(a)));
            assert!(records.iter().all(|r| r.scored.iter().all(|s| s[2].is_finite() && s[2] >= 0.0)));
            assert_eq!(placement.label, format!("alpha={a}"));
            placed(&placement);
        }
    }

    #[test]
    fn the_same_seed_gives_the_same_placement() {
        let x_free = random_x_free(3, 6);
        let go = |seed| {
            let mut s = Sampler::new(SamplerConfig::default()).unwrap();
            run(&mut s, [0.25, 0.0], &x_free, seed, |s| rank_by(s, |x, y| x + 0.3 * y)).2
        };
        assert_eq!(go(11), go(11));
        assert_ne!(placed(&go(11)).pose, placed(&go(12)).pose);
        // The paper's method has no reachability term: its records carry no R(x).
        let mut s = Sampler::new(SamplerConfig::default()).unwrap();
        let (_, records, _) = run(&mut s, [0.25, 0.0], &x_free, 11, |s| rank_by(s, |x, y| x + 0.3 * y));
        assert!(records.iter().all(|r| r.reach.is_empty() && !r.scored.is_empty()));
    }

    #[test]
    fn an_average_outside_x_free_falls_back_to_the_nearest_kept_candidate() {
        // X_free is a thin ring at r*: the average of three picks spread round it is in the hole.
        // alpha = 1 keeps the candidates spread round the whole ring in every round.
        let x_free = grid_from(80, 80, 0.05, [-2.0, -2.0], |x, y| (x.hypot(y) - 0.7).abs() < 0.08);
        let mut sampler = Sampler::new(SamplerConfig::fixed_alpha(1.0)).unwrap();
        // Picks the candidates nearest to `n` directions spread evenly round g.
        let spread = |s: &CandidateSet, n: usize| {
            let mut ranked = vec![];
            for k in 0..n {
                let a = (k as f64 * 360.0 / n as f64).to_radians();
                let best = s
                    .candidates
                    .iter()
                    .filter(|c| !ranked.contains(&c.index))
                    .min_by(|p, q| {
                        (p.x - a.cos()).hypot(p.y - a.sin()).total_cmp(&(q.x - a.cos()).hypot(q.y - a.sin()))
                    })
                    .unwrap();
                ranked.push(best.index);
            }
            CandidateRanking { optimisation: s.optimisation, round: s.round, ranked, backend: None }
        };
        // Rounds t < T: three picks 120 deg apart keep mu near g; round T: five picks 72 deg apart.
        let (_, _, placement) =
            run(&mut sampler, [0.0, 0.0], &x_free, 2, |s| spread(s, if s.final_round { 5 } else { 3 }));
        let p = placed(&placement);
        let fb = p.fallback.as_ref().expect("fallback used");
        assert_eq!(fb.reason, FallbackReason::AverageNotInXFree);
        assert!(fb.rejected[0].hypot(fb.rejected[1]) < 0.6, "rejected average {:?} is in the hole", fb.rejected);
        assert!(p.kept.contains(&fb.candidate_index));
        assert!(((p.pose.x.hypot(p.pose.y)) - 0.7).abs() < 0.1, "placed on the ring");
    }

    #[test]
    fn bad_inputs_give_typed_errors() {
        let open = grid_from(80, 80, 0.05, [-2.0, -2.0], |x, y| x.hypot(y) > 0.3);
        let mut sampler = Sampler::new(SamplerConfig::default()).unwrap();
        // No free cell within r_max: g deep inside a large obstacle.
        let walled = grid_from(80, 80, 0.05, [-2.0, -2.0], |x, y| x.hypot(y) > 1.5);
        assert_eq!(
            sampler.start([0.0, 0.0], &walled, 1),
            Err(PlannerError::NoFreeCellWithinRadius { g: [0.0, 0.0], r_max: 1.2 })
        );
        // g inside a small obstacle is the normal case: candidates avoid it, and it is reported.
        let set = sampler.start([0.0, 0.0], &open, 1).unwrap();
        assert!(set.candidates.iter().all(|c| c.x.hypot(c.y) > 0.3 - 0.05));
        // g outside the X_free grid and far from it.
        assert!(matches!(sampler.start([50.0, 0.0], &open, 1), Err(PlannerError::NoFreeCellWithinRadius { .. })));
        assert_eq!(
            sampler.start([f64::NAN, 0.0], &open, 1),
            Err(PlannerError::NonFinite { what: "affordance point g" })
        );
        assert!(!sampler.in_flight(), "a failed start leaves nothing in flight");
        let empty = OccupancyGrid {
            width: 0,
            height: 0,
            resolution: 0.05,
            origin_x: 0.0,
            origin_y: 0.0,
            cells: vec![],
            heights: None,
        };
        assert!(matches!(sampler.start([0.0, 0.0], &empty, 1), Err(PlannerError::EmptyMap { .. })));

        // Rankings: not in flight, too short, unknown, duplicate, out of order.
        let ranking =
            |opt, round, ranked: Vec<u32>| CandidateRanking { optimisation: opt, round, ranked, backend: None };
        assert_eq!(sampler.on_ranking(&ranking(1, 1, vec![1, 2, 3])), Err(PlannerError::NotInFlight));
        let set = sampler.start([0.0, 0.0], &open, 1).unwrap();
        let opt = set.optimisation;
        assert_eq!(
            sampler.on_ranking(&ranking(opt, 1, vec![4, 2])),
            Err(PlannerError::RankingTooShort { round: 1, got: 2, needed: 3 })
        );
        assert_eq!(
            sampler.on_ranking(&ranking(opt, 1, vec![4, 2, 21])),
            Err(PlannerError::RankingUnknownIndex { round: 1, index: 21, max: 20 })
        );
        assert_eq!(
            sampler.on_ranking(&ranking(opt, 1, vec![0, 2, 3])),
            Err(PlannerError::RankingUnknownIndex { round: 1, index: 0, max: 20 })
        );
        assert_eq!(
            sampler.on_ranking(&ranking(opt, 1, vec![4, 2, 4])),
            Err(PlannerError::RankingDuplicateIndex { round: 1, index: 4 })
        );
        assert!(matches!(
            sampler.on_ranking(&ranking(opt, 2, vec![1, 2, 3])),
            Err(PlannerError::RankingOutOfOrder { .. })
        ));
        assert!(matches!(
            sampler.on_ranking(&ranking(opt + 1, 1, vec![1, 2, 3])),
            Err(PlannerError::RankingOutOfOrder { .. })
        ));
        // The optimisation survives bad answers: a valid one continues it.
        let step = sampler.on_ranking(&ranking(opt, 1, vec![4, 2, 3, 9])).unwrap();
        assert!(matches!(step.next, Next::Round(ref s) if s.round == 2));
        assert_eq!(step.record.ranked, vec![4, 2, 3, 9]);

        // Bad configs.
        for bad in [
            SamplerConfig { r_max: -1.0, ..SamplerConfig::default() },
            SamplerConfig { sigma_g: f64::NAN, ..SamplerConfig::default() },
            SamplerConfig { final_top: 2, final_drop: 2, ..SamplerConfig::default() },
            SamplerConfig::fixed_alpha(1.5),
            SamplerConfig { candidates: 0, ..SamplerConfig::default() },
        ] {
            assert!(matches!(Sampler::new(bad), Err(PlannerError::InvalidConfig(_))));
        }
    }

    #[test]
    fn a_tiny_free_space_ends_the_draw_budget_with_a_typed_error() {
        // One free cell just inside r_max: reachable in principle, rarely hit by the Gaussian.
        let one_cell =
            grid_from(80, 80, 0.05, [-2.0, -2.0], |x, y| (x - 1.175).abs() < 0.025 && (y - 0.025).abs() < 0.025);
        let config = SamplerConfig { max_draws: 50, ..SamplerConfig::default() };
        let err = Sampler::new(config).unwrap().start([0.0, 0.0], &one_cell, 1).unwrap_err();
        assert_eq!(err, PlannerError::NoCandidateAccepted { centre: [0.0, 0.0], drawn: 50 });
        assert_eq!(err.kind(), dataflow_api::messages::planning::PlanningFailureKind::NoCandidateAccepted);
    }

    #[test]
    fn config_parses_from_yaml_shaped_json_with_paper_defaults() {
        let c: SamplerConfig =
            serde_json::from_value(serde_json::json!({"alpha": {"fixed": 0.5}, "rounds": 3})).unwrap();
        assert_eq!((c.alpha, c.rounds, c.candidates, c.r_star), (AlphaSchedule::Fixed(0.5), 3, 1000, 0.7));
        assert!(serde_json::from_value::<SamplerConfig>(serde_json::json!({"roundz": 3})).is_err());
        let d = SamplerConfig::default();
        assert_eq!(
            (d.candidates, d.shown, d.rounds, d.r_max, d.sigma_sample, d.sigma_g, d.delta, d.top_k),
            (1000, 20, 4, 1.2, 1.0, 0.1, 0.05, 3)
        );
        assert_eq!(d.alpha, AlphaSchedule::Sigmoid { alpha_max: 0.6, gamma: 2.0 });
    }
}
