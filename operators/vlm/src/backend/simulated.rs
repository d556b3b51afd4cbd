//! Backend `simulated`: **a model of a VLM, not a VLM.** It answers from the simulator's ground
//! truth of the step ([`StepTruth`]: `approach_yaw`, the world yaw from the object towards
//! where the robot should stand, and `affordance_point`, the true point on the part) through
//! the noise model [`SimulatedVlmParams`]. Every answer says `simulated: true` and
//! `model: "simulated-vlm"`.
//!
//! Each query draws from its own generator, seeded by the node seed mixed with the query's
//! identity ([`QueryId`](dataflow_api::messages::vlm::QueryId) as text), so an answer is the
//! same whatever ran before it or beside it, on every run and machine.
//!
//! What it cannot do: read the images. It cannot tell a good prompt or projection from a bad
//! one, so it cannot measure the paper's projection ablation (arrows / "A" / none); that needs
//! a real VLM.

use dataflow_api::geometry::wrap_angle;
use dataflow_api::messages::sim::StepTruth;
use dataflow_api::messages::vlm::{Arrow, CandidatePoint, QueryKind, VlmAnswer, VlmQuery};
use dataflow_api::{ConfigError, Validate};
use serde::{Deserialize, Serialize};

use super::{QueryFailure, VlmBackend, VlmError};
use dataflow_api::rng::SplitMix64;

/// The simulated VLM's noise model: every parameter in one place.
///
/// The defaults were fixed before any benchmark result was looked at, to describe a competent
/// but fallible VLM such as GPT-4o on these images:
/// * `direction_error_rate` 0.15, `direction_uncertain_rate` 0.05: a VLM names the side of a
///   handle or door correctly most of the time; one vote in five being wrong or unsure makes
///   the 3-vote majority right about 94% of the time, which leaves room for the paper's
///   direction-related failures without making the direction the main source of error.
/// * `direction_neighbour_share` 0.7: most direction mistakes are off by one arrow (30 deg),
///   the confusion a VLM makes between adjacent labels; the rest land on any other arrow.
/// * `point_error_rate` 0.15: the keypoint on the handle / rim is usually obvious in the
///   annotated image; sometimes a neighbouring body point is chosen instead.
/// * `semantic_angle_noise_deg` 20: the VLM judges "in front of the part" vs "to the side"
///   reliably, but not finer than about one arrow spacing.
/// * `distance_log_noise` 0.5: VLMs judge metric distance poorly (the paper's stated
///   limitation); a perceived distance is off by a factor e^0.5 = 1.65 at one sigma.
/// * `preferred_distance_m` 0.65, tolerances 45 deg / 0.35 m: the VLM's own idea of "close
///   enough to reach, facing the part", an arm's length; deliberately not the sampler's r*.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimulatedVlmParams {
    /// Probability that a direction vote names a wrong arrow.
    pub direction_error_rate: f64,
    /// Share of wrong direction votes that go to one of the two neighbouring arrows; the rest
    /// go uniformly to the other, non-neighbouring arrows.
    pub direction_neighbour_share: f64,
    /// Probability that a direction vote is -1 ("uncertain").
    pub direction_uncertain_rate: f64,
    /// Probability that the affordance-point answer is a random other keypoint.
    pub point_error_rate: f64,
    /// Standard deviation (degrees) of the noise on the perceived bearing of each candidate
    /// relative to the true approach direction.
    pub semantic_angle_noise_deg: f64,
    /// Standard deviation of the log of perceived / true distance from the part.
    pub distance_log_noise: f64,
    /// Distance from the part the simulated VLM prefers (metres).
    pub preferred_distance_m: f64,
    /// Bearing error that costs as much as `distance_tolerance_m` of distance error (degrees).
    pub angle_tolerance_deg: f64,
    pub distance_tolerance_m: f64,
}

impl Default for SimulatedVlmParams {
    fn default() -> Self {
        SimulatedVlmParams {
            direction_error_rate: 0.15,
            direction_neighbour_share: 0.7,
            direction_uncertain_rate: 0.05,
            point_error_rate: 0.15,
            semantic_angle_noise_deg: 20.0,
            distance_log_noise: 0.5,
            preferred_distance_m: 0.65,
            angle_tolerance_deg: 45.0,
            distance_tolerance_m: 0.35,
        }
    }
}

impl SimulatedVlmParams {
    /// These parameters with every error source multiplied by `scale` (the noise sweep of
    /// `dataflow bench tasks`): the direction error and "uncertain" rates, the point error
    /// rate, the bearing and distance noise. The preferences (distance, tolerances) and the
    /// neighbour share of wrong votes stay. 0 is a noiseless simulated VLM; the rates are
    /// capped so that they stay probabilities (error + uncertain <= 1, kept in proportion).
    pub fn scaled(&self, scale: f64) -> Result<Self, VlmError> {
        if !(scale.is_finite() && scale >= 0.0) {
            return Err(VlmError::Config(format!("noise scale {scale} must be finite and >= 0")));
        }
        let mut p = self.clone();
        let (err, unc) = (self.direction_error_rate * scale, self.direction_uncertain_rate * scale);
        let shrink = if err + unc > 1.0 { 1.0 / (err + unc) } else { 1.0 };
        p.direction_error_rate = err * shrink;
        p.direction_uncertain_rate = unc * shrink;
        p.point_error_rate = (self.point_error_rate * scale).min(1.0);
        p.semantic_angle_noise_deg = self.semantic_angle_noise_deg * scale;
        p.distance_log_noise = self.distance_log_noise * scale;
        p.validate().map_err(simulated_config)?;
        Ok(p)
    }
}

impl Validate for SimulatedVlmParams {
    /// Probabilities in [0, 1] (error + uncertain at most 1), noises finite and >= 0, scales
    /// finite and > 0.
    fn validate(&self) -> Result<(), ConfigError> {
        let prob = [
            ("direction_error_rate", self.direction_error_rate),
            ("direction_neighbour_share", self.direction_neighbour_share),
            ("direction_uncertain_rate", self.direction_uncertain_rate),
            ("point_error_rate", self.point_error_rate),
        ];
        for (name, p) in prob {
            if !(p.is_finite() && (0.0..=1.0).contains(&p)) {
                return Err(ConfigError::at(name, format!("{p} is not a probability")));
            }
        }
        if self.direction_error_rate + self.direction_uncertain_rate > 1.0 {
            return Err(ConfigError::at(
                "direction_uncertain_rate",
                format!(
                    "direction_error_rate + direction_uncertain_rate = {} > 1",
                    self.direction_error_rate + self.direction_uncertain_rate
                ),
            ));
        }
        for (name, v) in [
            ("semantic_angle_noise_deg", self.semantic_angle_noise_deg),
            ("distance_log_noise", self.distance_log_noise),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(ConfigError::at(name, format!("must be finite and >= 0, got {v}")));
            }
        }
        for (name, v) in [
            ("preferred_distance_m", self.preferred_distance_m),
            ("angle_tolerance_deg", self.angle_tolerance_deg),
            ("distance_tolerance_m", self.distance_tolerance_m),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(ConfigError::at(name, format!("must be finite and > 0, got {v}")));
            }
        }
        Ok(())
    }
}

/// A parameter error as the backend reports it (the operator's config names it `simulated.<field>`).
fn simulated_config(e: ConfigError) -> VlmError {
    VlmError::Config(format!("simulated {e}"))
}

/// The simulated VLM.
#[derive(Debug, Clone)]
pub struct SimulatedVlm {
    pub params: SimulatedVlmParams,
    seed: u64,
}

impl SimulatedVlm {
    pub fn new(params: SimulatedVlmParams, seed: u64) -> Result<Self, VlmError> {
        params.validate().map_err(simulated_config)?;
        Ok(SimulatedVlm { params, seed })
    }

    /// The arrow (index into `arrows`) pointing closest to `yaw`.
    fn nearest_arrow(arrows: &[Arrow], yaw: f64) -> Option<usize> {
        (0..arrows.len()).min_by(|&a, &b| {
            let da = wrap_angle(arrows[a].world_yaw - yaw).abs();
            let db = wrap_angle(arrows[b].world_yaw - yaw).abs();
            da.total_cmp(&db)
        })
    }

    /// One direction vote: 1-12 or -1.
    pub fn direction_vote(&self, arrows: &[Arrow], approach_yaw: f64, rng: &mut SplitMix64) -> i32 {
        let p = &self.params;
        let visible: Vec<usize> = (0..arrows.len()).filter(|&i| arrows[i].visible).collect();
        let Some(truth) = Self::nearest_arrow(arrows, approach_yaw) else { return -1 };
        if !arrows[truth].visible {
            // The right arrow is not in the image: any visible arrow or "uncertain", uniformly.
            let pick = rng.below(visible.len() + 1);
            return visible.get(pick).map(|&i| arrows[i].index as i32).unwrap_or(-1);
        }
        let u = rng.uniform();
        if u < p.direction_uncertain_rate {
            return -1;
        }
        if u >= p.direction_uncertain_rate + p.direction_error_rate {
            return arrows[truth].index as i32;
        }
        // Wrong: the two arrows angularly adjacent to the true one, or any other.
        let truth_yaw = arrows[truth].world_yaw;
        let mut others: Vec<usize> = visible.iter().copied().filter(|&i| i != truth).collect();
        others.sort_by(|&a, &b| {
            wrap_angle(arrows[a].world_yaw - truth_yaw)
                .abs()
                .total_cmp(&wrap_angle(arrows[b].world_yaw - truth_yaw).abs())
        });
        if others.is_empty() {
            return -1;
        }
        let (neighbours, far) = others.split_at(others.len().min(2));
        let pool = if far.is_empty() || rng.uniform() < p.direction_neighbour_share { neighbours } else { far };
        arrows[pool[rng.below(pool.len())]].index as i32
    }

    /// The affordance-point answer: the keypoint nearest the true point, or with
    /// `point_error_rate` a random other one. Only visible keypoints are candidates.
    pub fn choose_point(
        &self,
        keypoints: &[CandidatePoint],
        truth: [f64; 3],
        rng: &mut SplitMix64,
    ) -> Result<u32, VlmError> {
        let visible: Vec<&CandidatePoint> = keypoints.iter().filter(|k| !k.visible_in.is_empty()).collect();
        let dist = |k: &CandidatePoint| {
            let dz = k.z.map(|z| z - truth[2]).unwrap_or(0.0);
            ((k.x - truth[0]).powi(2) + (k.y - truth[1]).powi(2) + dz * dz).sqrt()
        };
        let best = visible
            .iter()
            .min_by(|a, b| dist(a).total_cmp(&dist(b)))
            .ok_or_else(|| VlmError::BadQuery("no keypoint is visible in the images".into()))?;
        if visible.len() > 1 && rng.uniform() < self.params.point_error_rate {
            let others: Vec<&&CandidatePoint> = visible.iter().filter(|k| k.index != best.index).collect();
            return Ok(others[rng.below(others.len())].index);
        }
        Ok(best.index)
    }

    /// The perceived (bearing error, distance) of a candidate: true values plus the noise.
    pub fn perceive(&self, c: &CandidatePoint, part: [f64; 2], approach_yaw: f64, rng: &mut SplitMix64) -> (f64, f64) {
        let (dx, dy) = (c.x - part[0], c.y - part[1]);
        let bearing_error = wrap_angle(dy.atan2(dx) - approach_yaw);
        let distance = dx.hypot(dy);
        let perceived_bearing = bearing_error + self.params.semantic_angle_noise_deg.to_radians() * rng.normal();
        let perceived_distance = distance * (self.params.distance_log_noise * rng.normal()).exp();
        (wrap_angle(perceived_bearing), perceived_distance)
    }

    /// The full ranking of `candidates` (indices, best first). Visible candidates are ordered
    /// by perceived cost; each candidate visible in no image is put at a uniformly random place.
    pub fn rank(
        &self,
        candidates: &[CandidatePoint],
        part: [f64; 2],
        approach_yaw: f64,
        rng: &mut SplitMix64,
    ) -> Vec<u32> {
        let p = &self.params;
        let mut judged: Vec<(f64, u32)> = Vec::new();
        let mut unjudged: Vec<u32> = Vec::new();
        for c in candidates {
            if c.visible_in.is_empty() {
                unjudged.push(c.index);
                continue;
            }
            let (bearing, distance) = self.perceive(c, part, approach_yaw, rng);
            let cost = (bearing / p.angle_tolerance_deg.to_radians()).powi(2)
                + ((distance - p.preferred_distance_m) / p.distance_tolerance_m).powi(2);
            judged.push((cost, c.index));
        }
        judged.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let mut order: Vec<u32> = judged.into_iter().map(|(_, i)| i).collect();
        for i in unjudged {
            let at = rng.below(order.len() + 1);
            order.insert(at, i);
        }
        order
    }
}

fn step_truth<'a>(query: &VlmQuery, truth: Option<&'a StepTruth>) -> Result<&'a StepTruth, QueryFailure> {
    let t = truth.ok_or_else(|| QueryFailure::new(VlmError::MissingGroundTruth { step: query.id.step }))?;
    let finite = t.approach_yaw.is_finite() && t.affordance_point.iter().all(|v| v.is_finite());
    if !finite {
        return Err(QueryFailure::new(VlmError::BadQuery(format!(
            "ground truth of step {} is not finite",
            query.id.step
        ))));
    }
    Ok(t)
}

impl VlmBackend for SimulatedVlm {
    fn name(&self) -> &'static str {
        "simulated"
    }
    fn simulated(&self) -> bool {
        true
    }
    fn model(&self) -> String {
        "simulated-vlm".into()
    }
    fn ask(&self, query: &VlmQuery, truth: Option<&StepTruth>) -> Result<VlmAnswer, QueryFailure> {
        let mut rng = SplitMix64::for_query(self.seed, &query.id.to_string());
        let mut answer = VlmAnswer {
            id: query.id.clone(),
            backend: "simulated".into(),
            simulated: true,
            model: self.model(),
            raw_replies: vec![],
            direction: None,
            indices: vec![],
            steps: vec![],
            attempts: 1,
            reasked: false,
            errors: vec![],
            failure: None,
        };
        let bad = |m: String| QueryFailure { attempts: 1, ..QueryFailure::new(VlmError::BadQuery(m)) };
        let finite = |c: &CandidatePoint| c.x.is_finite() && c.y.is_finite() && c.z.is_none_or(f64::is_finite);
        if query.candidates.iter().any(|c| !finite(c)) || query.arrows.iter().any(|a| !a.world_yaw.is_finite()) {
            return Err(bad("a candidate or arrow is not finite".into()));
        }
        match query.id.kind {
            QueryKind::Direction => {
                let t = step_truth(query, truth)?;
                if query.arrows.is_empty() {
                    return Err(bad("no arrows".into()));
                }
                answer.direction = Some(self.direction_vote(&query.arrows, t.approach_yaw, &mut rng));
            }
            QueryKind::AffordancePoint => {
                let t = step_truth(query, truth)?;
                let i = self
                    .choose_point(&query.candidates, t.affordance_point, &mut rng)
                    .map_err(|e| QueryFailure { attempts: 1, ..QueryFailure::new(e) })?;
                answer.indices = vec![i];
            }
            QueryKind::Ranking => {
                let t = step_truth(query, truth)?;
                let k = query.answer_count as usize;
                if k == 0 || k > query.candidates.len() {
                    return Err(bad(format!("cannot pick {k} of {} candidates", query.candidates.len())));
                }
                let part = [t.affordance_point[0], t.affordance_point[1]];
                let mut order = self.rank(&query.candidates, part, t.approach_yaw, &mut rng);
                order.truncate(k);
                answer.indices = order;
            }
            QueryKind::Instruction => {
                return Err(bad(
                    "the simulated VLM does not parse instructions (use the `scene` instruction backend)".into()
                ));
            }
        }
        Ok(answer)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dataflow_api::messages::vlm::ImageRole;

    fn arrows() -> Vec<Arrow> {
        (0..12)
            .map(|i| Arrow { index: i + 1, world_yaw: wrap_angle(i as f64 * 30f64.to_radians()), visible: true })
            .collect()
    }

    /// Binomial tolerance: 4.5 standard deviations of a rate p measured over n trials.
    fn tol(p: f64, n: usize) -> f64 {
        4.5 * (p * (1.0 - p) / n as f64).sqrt()
    }

    #[test]
    fn measured_direction_rates_match_the_parameters() {
        let params = SimulatedVlmParams {
            direction_error_rate: 0.2,
            direction_uncertain_rate: 0.1,
            direction_neighbour_share: 0.6,
            ..Default::default()
        };
        let sim = SimulatedVlm::new(params.clone(), 42).unwrap();
        let arrows = arrows();
        let n = 40_000;
        let (mut wrong, mut unsure, mut neighbour) = (0, 0, 0);
        for q in 0..n {
            let mut rng = SplitMix64::for_query(42, &format!("q{q}"));
            let true_arrow = (q % 12) as u32 + 1;
            let yaw = arrows[true_arrow as usize - 1].world_yaw + 0.1; // a little off the arrow
            let v = sim.direction_vote(&arrows, yaw, &mut rng);
            if v == -1 {
                unsure += 1;
            } else if v as u32 != true_arrow {
                wrong += 1;
                let diff = (v as i32 - true_arrow as i32).rem_euclid(12);
                if diff == 1 || diff == 11 {
                    neighbour += 1;
                }
            }
        }
        let (w, u) = (wrong as f64 / n as f64, unsure as f64 / n as f64);
        assert!((w - 0.2).abs() < tol(0.2, n), "wrong rate {w}");
        assert!((u - 0.1).abs() < tol(0.1, n), "uncertain rate {u}");
        let s = neighbour as f64 / wrong as f64;
        assert!((s - 0.6).abs() < tol(0.6, wrong), "neighbour share {s}");
    }

    #[test]
    fn hidden_true_arrow_is_never_answered() {
        let sim = SimulatedVlm::new(SimulatedVlmParams::default(), 1).unwrap();
        let mut arrows = arrows();
        arrows[3].visible = false;
        for q in 0..2000 {
            let mut rng = SplitMix64::for_query(1, &format!("h{q}"));
            assert_ne!(sim.direction_vote(&arrows, arrows[3].world_yaw, &mut rng), 4);
        }
    }

    fn kp(index: u32, x: f64, y: f64) -> CandidatePoint {
        CandidatePoint { index, x, y, z: Some(0.5), visible_in: vec![ImageRole::KeypointRgb] }
    }

    #[test]
    fn measured_point_error_rate_matches() {
        let sim = SimulatedVlm::new(SimulatedVlmParams { point_error_rate: 0.25, ..Default::default() }, 3).unwrap();
        let kps: Vec<CandidatePoint> = (0..8).map(|i| kp(i, i as f64 * 0.1, 0.0)).collect();
        let n = 20_000;
        let wrong = (0..n)
            .filter(|q| {
                let mut rng = SplitMix64::for_query(3, &format!("p{q}"));
                sim.choose_point(&kps, [0.3, 0.01, 0.5], &mut rng).unwrap() != 3
            })
            .count();
        let w = wrong as f64 / n as f64;
        assert!((w - 0.25).abs() < tol(0.25, n), "point error rate {w}");
    }

    #[test]
    fn measured_perception_noise_matches() {
        let sim = SimulatedVlm::new(
            SimulatedVlmParams { semantic_angle_noise_deg: 15.0, distance_log_noise: 0.4, ..Default::default() },
            5,
        )
        .unwrap();
        let c = CandidatePoint { index: 0, x: 1.0, y: 0.0, z: None, visible_in: vec![ImageRole::ObstacleMapPlus] };
        let n = 20_000;
        let mut rng = SplitMix64::new(5);
        let samples: Vec<(f64, f64)> = (0..n).map(|_| sim.perceive(&c, [0.0, 0.0], 0.0, &mut rng)).collect();
        let sd = |xs: Vec<f64>| {
            let m = xs.iter().sum::<f64>() / xs.len() as f64;
            (xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / xs.len() as f64).sqrt()
        };
        let angle_sd = sd(samples.iter().map(|s| s.0).collect()).to_degrees();
        let log_sd = sd(samples.iter().map(|s| s.1.ln()).collect());
        // Standard error of a standard deviation is sd / sqrt(2n): 5 of them is under 2.5%.
        assert!((angle_sd - 15.0).abs() < 15.0 * 0.025, "angle sd {angle_sd}");
        assert!((log_sd - 0.4).abs() < 0.4 * 0.025, "log distance sd {log_sd}");
    }

    #[test]
    fn noiseless_ranking_prefers_the_front_at_the_preferred_distance() {
        let params =
            SimulatedVlmParams { semantic_angle_noise_deg: 0.0, distance_log_noise: 0.0, ..Default::default() };
        let sim = SimulatedVlm::new(params, 0).unwrap();
        let vis = vec![ImageRole::ObstacleMapPlus];
        let c = |index, x: f64, y: f64| CandidatePoint { index, x, y, z: None, visible_in: vis.clone() };
        // Approach yaw pi/2: stand at +y of the part.
        let cands = vec![c(0, 0.0, -0.65), c(1, 0.65, 0.0), c(2, 0.0, 0.65), c(3, 0.0, 1.2), c(4, 0.2, 0.6)];
        let order = sim.rank(&cands, [0.0, 0.0], std::f64::consts::FRAC_PI_2, &mut SplitMix64::new(0));
        assert_eq!(order, vec![2, 4, 3, 1, 0]);
    }

    #[test]
    fn invisible_candidates_are_ranked_at_random() {
        let sim = SimulatedVlm::new(SimulatedVlmParams::default(), 9).unwrap();
        let mut cands: Vec<CandidatePoint> = (0..10)
            .map(|i| CandidatePoint {
                index: i,
                x: 0.65 * (i as f64 * 0.3).cos(),
                y: 0.65 * (i as f64 * 0.3).sin(),
                z: None,
                visible_in: vec![ImageRole::PlainRgb],
            })
            .collect();
        cands[0].visible_in.clear(); // the best-placed candidate, but off-screen
        let n = 20_000;
        let in_top3 = (0..n)
            .filter(|q| {
                let mut rng = SplitMix64::for_query(9, &format!("r{q}"));
                sim.rank(&cands, [0.0, 0.0], 0.0, &mut rng)[..3].contains(&0)
            })
            .count();
        // Uniform position among 10: in the top 3 with probability 0.3.
        let p = in_top3 as f64 / n as f64;
        assert!((p - 0.3).abs() < tol(0.3, n), "unseen candidate in top 3: {p}");
    }

    #[test]
    fn bad_parameters_are_rejected() {
        for p in [
            SimulatedVlmParams { direction_error_rate: 1.5, ..Default::default() },
            SimulatedVlmParams { point_error_rate: f64::NAN, ..Default::default() },
            SimulatedVlmParams { distance_log_noise: -1.0, ..Default::default() },
            SimulatedVlmParams { preferred_distance_m: 0.0, ..Default::default() },
            SimulatedVlmParams { direction_error_rate: 0.6, direction_uncertain_rate: 0.6, ..Default::default() },
        ] {
            assert!(matches!(SimulatedVlm::new(p, 0), Err(VlmError::Config(_))));
        }
    }

    #[test]
    fn scaled_noise_multiplies_the_error_sources_and_stays_valid() {
        let d = SimulatedVlmParams::default();
        let zero = d.scaled(0.0).unwrap();
        assert_eq!(
            (zero.direction_error_rate, zero.point_error_rate, zero.semantic_angle_noise_deg, zero.distance_log_noise),
            (0.0, 0.0, 0.0, 0.0)
        );
        assert_eq!(zero.preferred_distance_m, d.preferred_distance_m);
        let two = d.scaled(2.0).unwrap();
        assert!((two.direction_error_rate - 0.30).abs() < 1e-12 && (two.semantic_angle_noise_deg - 40.0).abs() < 1e-12);
        let huge = d.scaled(10.0).unwrap();
        assert!((huge.direction_error_rate + huge.direction_uncertain_rate - 1.0).abs() < 1e-12);
        assert!((huge.direction_error_rate / huge.direction_uncertain_rate - 3.0).abs() < 1e-9, "kept in proportion");
        assert!(d.scaled(f64::NAN).is_err() && d.scaled(-1.0).is_err());
    }
}
