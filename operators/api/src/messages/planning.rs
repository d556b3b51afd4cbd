//! Messages of the planning operators (`operators/planner`): the coarse-to-fine sampler's loop
//! with the VLM ranker, the final base placement, the per-round record for the recording, and
//! navigation plans. Kind ids 200-249 (see `crate::message`). All JSON.
//!
//! The sampler <-> VLM loop (one optimisation, rounds `t = 1..=T`):
//!
//! ```text
//! sampler --CandidateSet(round t)--> [renderer, vlm-ranker] --CandidateRanking(round t)--> sampler
//!         ... after round T: sampler --BasePlacement--> (IK validator, sim)
//!         every answered round:  sampler --RoundRecord--> (recording, heat maps)
//! ```
//!
//! Candidate indices are the labels drawn on the image (1-based, unique within a set); a
//! ranking answers with those labels, best first.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::sensor::Pose2;
use crate::json_message;
use crate::message::{KindInfo, Message};

pub(crate) const KINDS: &[KindInfo] = &[
    <CandidateSet as Message>::KIND,
    <CandidateRanking as Message>::KIND,
    <BasePlacement as Message>::KIND,
    <RoundRecord as Message>::KIND,
    <NavigationPlan as Message>::KIND,
];

/// Which algorithm produced a candidate set or a placement.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum PlacementMethod {
    /// The paper's method (Algorithm 1), with its alpha schedule or a fixed alpha (ablation).
    CoarseToFine,
    /// The PIVOT baselines (iterative visual prompting restricted to X_free).
    Pivot,
    /// Object Center / Affordance Point + A* / RRT*: a free pose at r* from a target point.
    FixedDistance,
}

/// The images a ranker must show the VLM with a candidate set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum PromptImages {
    /// Candidates drawn on the Obstacle Map+ (M_local^+), shown with the Affordance RGB (I_aff):
    /// the paper's method and PIVOT(M+, I_aff).
    MapAndAffordanceRgb,
    /// Candidates drawn on the plain RGB image only: PIVOT(I).
    Rgb,
}

/// One candidate base position shown to the VLM.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Candidate {
    /// The label drawn on the image (1-based, unique within the set).
    pub index: u32,
    /// World position, metres.
    pub x: f64,
    pub y: f64,
    /// Unnormalised score w(x) (coarse-to-fine) or the sampling density (PIVOT); finite, >= 0.
    pub weight: f64,
    /// Normalised probability p(x) among all scored candidates of the round (coarse-to-fine);
    /// 0 where not defined.
    pub probability: f64,
}

/// A round's candidates, sent to the renderer and the VLM ranker, which must answer with a
/// [`CandidateRanking`] of `ranking_size` indices.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CandidateSet {
    /// Identifies one optimisation (one base placement problem) of this node.
    pub optimisation: u64,
    pub method: PlacementMethod,
    /// Free-form variant label from the config, e.g. "alpha=sigmoid", "alpha=0.5", "pivot(I)".
    pub label: String,
    /// Round t, 1-based; `rounds` = T.
    pub round: u32,
    pub rounds: u32,
    /// Whether this is the last round (the answer decides the placement).
    pub final_round: bool,
    /// How many ranked indices the answer must hold (K, or 5 in the last round; never more
    /// than the number of candidates).
    pub ranking_size: u32,
    pub images: PromptImages,
    /// The affordance point g (PIVOT, fixed distance: the target point), world x, y.
    pub affordance_point: [f64; 2],
    /// alpha_t used to score this round (coarse-to-fine only).
    pub alpha: Option<f64>,
    /// sigma_s used to score this round (coarse-to-fine only).
    pub sigma_s: Option<f64>,
    /// The semantic centre mu used to score this round (`None` before the first ranking).
    pub semantic_centre: Option<[f64; 2]>,
    /// The Gaussian the candidates were drawn from: mean and per-axis standard deviation.
    pub sampling_mean: [f64; 2],
    pub sampling_std: [f64; 2],
    pub candidates: Vec<Candidate>,
}
json_message!(CandidateSet, 200, "CandidateSet");

/// The VLM ranker's answer to a [`CandidateSet`]: candidate indices, best first.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CandidateRanking {
    pub optimisation: u64,
    pub round: u32,
    /// Candidate indices (the drawn labels), best first, at least `ranking_size` of them.
    pub ranked: Vec<u32>,
    /// The backend that answered ("openai", "simulated", "replay", ...), for the recording.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub backend: Option<String>,
}
json_message!(CandidateRanking, 201, "CandidateRanking");

/// Why a planner could not produce a result.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum PlanningFailureKind {
    /// NaN or infinite coordinates in an input.
    NonFiniteInput,
    /// A grid with no cells or a malformed georeference.
    EmptyMap,
    /// The operator's config is out of range (e.g. a negative radius).
    InvalidConfig,
    /// X_free has no free cell within r_max of g.
    NoFreeCellWithinRadius,
    /// Free cells exist, but the draw budget ended before any candidate was accepted.
    NoCandidateAccepted,
    /// The ranking holds fewer indices than the candidate set asked for.
    RankingTooShort,
    /// The ranking names an index that is not in the candidate set.
    RankingUnknownIndex,
    /// The ranking names an index twice.
    RankingDuplicateIndex,
    /// The ranking answers another round or optimisation.
    RankingOutOfOrder,
    /// The VLM ranker reported a failed query instead of a ranking.
    VlmFailure,
    /// The start pose is outside the map or not in free space (after inflation).
    StartNotFree,
    /// No free cell satisfies the goal (e.g. none within 1.5 m of the object).
    NoGoalCell,
    /// Goal cells exist but none is connected to the start.
    GoalUnreachable,
    /// The placement would have no heading (it coincides with g).
    DegenerateHeading,
    /// A new problem arrived before this one finished.
    Superseded,
    /// An input the operator needs never arrived.
    MissingInput,
}

/// A failure with its kind and a human-readable detail naming the cause.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PlanningFailure {
    pub kind: PlanningFailureKind,
    pub detail: String,
}

/// Why the placement is not the raw result of the final rule.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum FallbackReason {
    /// The average of the kept candidates lies in a cell that is not in X_free.
    AverageNotInXFree,
    /// The average of the kept candidates lies outside the X_free grid.
    AverageOutsideMap,
}

/// The fallback to the nearest selected candidate that is in X_free.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PlacementFallback {
    pub reason: FallbackReason,
    /// The rejected average, world x, y.
    pub rejected: [f64; 2],
    /// The index of the candidate used instead.
    pub candidate_index: u32,
}

/// A successful placement.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Placed {
    /// The base pose in the world, facing g (yaw = direction from the base to g).
    pub pose: Pose2,
    /// The indices the final rule kept (coarse-to-fine: 3 of the top 5; PIVOT: the top pick).
    pub kept: Vec<u32>,
    /// The indices it dropped (coarse-to-fine: the 2 farthest from the mean of the top 5).
    pub dropped: Vec<u32>,
    /// Set when the final point was replaced by the nearest kept candidate in X_free.
    pub fallback: Option<PlacementFallback>,
    /// Whether g itself lies in X_free (it usually does not: g is on the object).
    pub affordance_point_in_x_free: bool,
}

/// The outcome of a placement problem.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum PlacementOutcome {
    Placed(Placed),
    Failed(PlanningFailure),
}

/// TIAGo++'s base footprint radius, metres: the disc a placement's base is drawn as (the
/// Obstacle Map+, the recordings' 3-D view).
pub const TIAGO_BASE_RADIUS_M: f64 = 0.27;

/// The final base placement of one optimisation (or its typed failure).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct BasePlacement {
    pub optimisation: u64,
    pub method: PlacementMethod,
    pub label: String,
    /// g (or the target point), world x, y; `None` when it never arrived.
    pub affordance_point: Option<[f64; 2]>,
    /// Rounds answered by the VLM.
    pub rounds_done: u32,
    pub outcome: PlacementOutcome,
}
json_message!(BasePlacement, 202, "BasePlacement");

/// Everything about one answered round, for the recording and the paper's heat-map figures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RoundRecord {
    pub optimisation: u64,
    pub method: PlacementMethod,
    pub label: String,
    pub round: u32,
    pub rounds: u32,
    pub affordance_point: [f64; 2],
    pub alpha: Option<f64>,
    pub sigma_s: Option<f64>,
    /// mu used to score this round (`None` in round 1).
    pub semantic_centre_before: Option<[f64; 2]>,
    /// mu after this round's ranking (`None` after the last round, which does not update it).
    pub semantic_centre_after: Option<[f64; 2]>,
    pub sampling_mean: [f64; 2],
    pub sampling_std: [f64; 2],
    /// Gaussian draws made and accepted (within r_max and in X_free) this round.
    pub drawn: u64,
    pub accepted: u32,
    /// Every accepted candidate as `[x, y, w(x)]`, for heat maps.
    pub scored: Vec<[f64; 3]>,
    /// The reachability term R(x) in [0, 1] of each `scored` candidate, same order; empty when
    /// the weight has no reachability term (the paper's method, PIVOT).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub reach: Vec<f64>,
    /// The candidates shown to the VLM.
    pub candidates: Vec<Candidate>,
    /// The VLM's picks, best first, as received.
    pub ranked: Vec<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub backend: Option<String>,
}
json_message!(RoundRecord, 203, "RoundRecord");

/// The path planner of a [`NavigationPlan`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum PathPlanner {
    /// 8-connected A* on the inflated grid.
    Astar,
    /// RRT* with rewiring on the inflated grid.
    RrtStar,
}

/// A planned path.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PlannedPath {
    /// The pose at the end of the path, facing the target.
    pub goal: Pose2,
    /// World x, y from the start position to the goal.
    pub waypoints: Vec<[f64; 2]>,
    pub length_m: f64,
    /// A*: nodes expanded; RRT*: iterations run (both searches are bounded by counts only,
    /// so a result does not depend on the machine's speed or load).
    pub effort: u64,
}

/// The outcome of a navigation request.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum NavigationOutcome {
    Reached(PlannedPath),
    Failed(PlanningFailure),
}

/// A navigation plan: coarse navigation to within reach of the object, or a baseline's path to
/// its fixed-distance placement.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct NavigationPlan {
    /// Counts the requests of this node.
    pub request: u64,
    pub planner: PathPlanner,
    pub label: String,
    /// The start pose; `None` when it never arrived.
    pub start: Option<Pose2>,
    /// The point the goal region is defined around (p_t, c_t or g), world x, y.
    pub target: [f64; 2],
    pub outcome: NavigationOutcome,
}
json_message!(NavigationPlan, 204, "NavigationPlan");

#[cfg(test)]
mod tests {
    use super::*;
    use crate::message::{Decode, Encode};

    #[test]
    fn placement_round_trips_and_rejects_unknown_fields() {
        let msg = BasePlacement {
            optimisation: 3,
            method: PlacementMethod::CoarseToFine,
            label: "alpha=sigmoid".into(),
            affordance_point: Some([1.0, 2.0]),
            rounds_done: 4,
            outcome: PlacementOutcome::Placed(Placed {
                pose: Pose2 { x: 0.3, y: 2.0, yaw: 0.0 },
                kept: vec![1, 4, 7],
                dropped: vec![2, 9],
                fallback: Some(PlacementFallback {
                    reason: FallbackReason::AverageNotInXFree,
                    rejected: [0.1, 0.2],
                    candidate_index: 4,
                }),
                affordance_point_in_x_free: false,
            }),
        };
        let body = msg.encode_body().unwrap().to_vec();
        assert_eq!(BasePlacement::decode_body(&body).unwrap(), msg);
        let text = String::from_utf8(body).unwrap().replacen("\"label\"", "\"lable\"", 1);
        assert!(BasePlacement::decode_body(text.as_bytes()).is_err());
        let ranking = br#"{"optimisation":1,"round":2,"ranked":[3,1,2]}"#;
        assert_eq!(CandidateRanking::decode_body(ranking).unwrap().ranked, vec![3, 1, 2]);
    }

    #[test]
    fn kinds_are_in_the_planning_range() {
        assert!(KINDS.iter().all(|k| (200..250).contains(&k.id)));
        assert!(KINDS.iter().all(|k| (k.json_schema)().is_some()));
    }
}
