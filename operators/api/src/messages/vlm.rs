//! Messages of the VLM ranker (`operators/vlm`, operator `vlm-ranker`), kind ids 250-299.
//!
//! Requests (inputs of the ranker, sent by the projection / sampler operators):
//! [`DirectionRequest`], [`PointRequest`], [`RankingRequest`]; their images travel separately as
//! `EncodedImage` PNGs on the ranker's image ports.
//!
//! Traffic (outputs, for the recording): every [`VlmQuery`] asked (prompt and images) and every
//! [`VlmAnswer`] received. Results (outputs, for the graph): [`ParsedInstruction`],
//! [`DirectionDecision`], [`PointChoice`], [`Ranking`], and one [`DecisionSummary`] per step.
//!
//! Conventions: world frame, metres, radians. Arrow indices are 1-12 as drawn, candidate and
//! keypoint indices are the numbers drawn on the images.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::json_message;
use crate::message::{KindInfo, Message};

pub(crate) const KINDS: &[KindInfo] = &[
    <DirectionRequest as Message>::KIND,
    <PointRequest as Message>::KIND,
    <RankingRequest as Message>::KIND,
    <VlmQuery as Message>::KIND,
    <VlmAnswer as Message>::KIND,
    <ParsedInstruction as Message>::KIND,
    <DirectionDecision as Message>::KIND,
    <PointChoice as Message>::KIND,
    <Ranking as Message>::KIND,
    <DecisionSummary as Message>::KIND,
];

/// Which of the VLM's questions a query is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum QueryKind {
    /// Approach direction: Affordance RGB with 12 numbered arrows -> an arrow 1-12 or -1.
    Direction,
    /// Affordance point: annotated keypoint image -> one keypoint index.
    AffordancePoint,
    /// Base ranking: Affordance RGB + Obstacle Map+ with numbered candidates -> the top K.
    Ranking,
    /// Instruction parsing (text only): instruction -> ordered (object, sub-instruction).
    Instruction,
}

/// What an image given to the VLM shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ImageRole {
    /// RGB with the 12 numbered direction arrows (no "A" yet): the direction query's image.
    DirectionRgb,
    /// RGB with numbered keypoint candidates: the affordance-point query's image.
    KeypointRgb,
    /// Affordance RGB I_aff: arrows plus the chosen direction "A".
    AffordanceRgb,
    /// Obstacle Map+ M_local^+ with the numbered base candidates.
    ObstacleMapPlus,
    /// A plain RGB image with candidates drawn on it (PIVOT(I), no-projection ablation).
    PlainRgb,
}

/// The identity of one query, stable across runs: replay matches answers by it.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct QueryId {
    /// Task id (`Task::task`).
    pub task: String,
    pub trial: u32,
    /// Index of the step (sub-instruction) in the task.
    pub step: u32,
    pub kind: QueryKind,
    /// Ranking round (1..=T as the sampler numbers them); 0 for the other kinds.
    pub round: u32,
    /// Direction vote (1..=3); 0 for the other kinds.
    pub vote: u32,
}

impl std::fmt::Display for QueryId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let kind = match self.kind {
            QueryKind::Direction => "direction",
            QueryKind::AffordancePoint => "affordance_point",
            QueryKind::Ranking => "ranking",
            QueryKind::Instruction => "instruction",
        };
        write!(f, "{}/{}/{}/{}/r{}/v{}", self.task, self.trial, self.step, kind, self.round, self.vote)
    }
}

/// One of the 12 direction arrows as drawn (sent by the arrow renderer).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Arrow {
    /// The number drawn on the arrow, 1-12.
    pub index: u32,
    /// World yaw (radians) of the arrow from the object's centroid outwards.
    pub world_yaw: f64,
    /// Whether the arrow is visible (drawn, not fully hidden) in the direction image.
    pub visible: bool,
}

/// A numbered point drawn on an image: a keypoint candidate or a base-placement candidate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CandidatePoint {
    /// The number drawn on the image.
    pub index: u32,
    /// World x, y (metres).
    pub x: f64,
    pub y: f64,
    /// World z (metres) for keypoints; absent for base candidates (on the floor).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub z: Option<f64>,
    /// The images of the query in which the point is drawn and visible. A point visible in
    /// none of them cannot be judged (the simulated VLM ranks it at random).
    pub visible_in: Vec<ImageRole>,
}

/// Input `direction_request`: ask for the approach direction of a step. The image (RGB with the
/// 12 numbered arrows) arrives on `direction_image`, in the same order as the requests.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DirectionRequest {
    /// Step (sub-instruction index) of the current task.
    pub step: u32,
    /// The 12 arrows as drawn, indices 1-12.
    pub arrows: Vec<Arrow>,
}
json_message!(DirectionRequest, 250, "DirectionRequest");

/// Input `point_request`: ask for the affordance point of a step. The annotated keypoint image
/// arrives on `keypoint_image`, in the same order as the requests.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PointRequest {
    pub step: u32,
    /// The numbered keypoints (world x, y, z) as drawn on the annotated image.
    pub keypoints: Vec<CandidatePoint>,
}
json_message!(PointRequest, 251, "PointRequest");

/// Input `ranking_request`: one round of the coarse-to-fine loop. The Obstacle Map+ with these
/// candidates arrives on `obstacle_map` (one per request, same order); the Affordance RGB on
/// `affordance_rgb` (at least once per step, before or with its first round).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RankingRequest {
    pub step: u32,
    /// Round t (the paper's 1..=T).
    pub round: u32,
    /// Whether this is the last round (t = T): the ranker then closes the step's decision.
    pub final_round: bool,
    /// How many candidates to return (K=3, or 5 in the final round).
    pub k: u32,
    /// The numbered candidates (world x, y) drawn on the Obstacle Map+.
    pub candidates: Vec<CandidatePoint>,
}
json_message!(RankingRequest, 252, "RankingRequest");

/// An image as sent to the VLM: PNG bytes, base64 (standard alphabet, padded).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct QueryImage {
    pub role: ImageRole,
    pub png_base64: String,
}

/// Output `queries`: one question put to the VLM, exactly as asked.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct VlmQuery {
    pub id: QueryId,
    /// The object name of the step.
    pub object: String,
    /// The sub-instruction (or, for `instruction`, the whole instruction).
    pub instruction: String,
    /// The prompt text as sent.
    pub prompt: String,
    /// The JSON schema the answer must follow.
    pub answer_schema: serde_json::Value,
    pub images: Vec<QueryImage>,
    /// How many indices the answer must hold (1 for direction / point, K for ranking).
    pub answer_count: u32,
    /// Direction queries: the arrows drawn.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub arrows: Vec<Arrow>,
    /// Point / ranking queries: the numbered points drawn.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub candidates: Vec<CandidatePoint>,
}
json_message!(VlmQuery, 253, "VlmQuery");

/// One (object, sub-instruction) pair of a parsed instruction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct InstructionStep {
    pub object: String,
    pub sub_instruction: String,
}

/// Output `answers`: the VLM's answer to one [`VlmQuery`], validated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct VlmAnswer {
    pub id: QueryId,
    /// Backend that answered: "openai", "simulated" (replay returns the recorded answer as is).
    pub backend: String,
    /// True when the answer comes from the simulated VLM (a noise model over ground truth).
    pub simulated: bool,
    /// Model name (the configured model, or "simulated-vlm").
    pub model: String,
    /// The raw reply text of each attempt that got a reply (real backends; empty if simulated).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub raw_replies: Vec<String>,
    /// Direction queries: the arrow chosen, 1-12, or -1 ("uncertain / none").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub direction: Option<i32>,
    /// Point / ranking queries: the indices chosen, best first.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub indices: Vec<u32>,
    /// Instruction queries: the parsed steps.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub steps: Vec<InstructionStep>,
    /// Requests made (HTTP calls, re-asks included; 1 for the simulated backend).
    pub attempts: u32,
    /// Whether a re-ask was needed after an invalid answer.
    pub reasked: bool,
    /// What went wrong along the way (retried HTTP errors, the invalid answer that caused the
    /// re-ask), in order. Empty when the first attempt was good.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub errors: Vec<String>,
    /// Set when no valid answer could be had: the typed error, as text. Then `direction`,
    /// `indices` and `steps` are empty.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failure: Option<String>,
}
json_message!(VlmAnswer, 254, "VlmAnswer");

/// Output `steps`: the instruction decomposed into ordered (object, sub-instruction) pairs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ParsedInstruction {
    pub task: String,
    pub trial: u32,
    pub instruction: String,
    /// "scene" (the task's own decomposition) or "openai" (a text LLM).
    pub backend: String,
    pub steps: Vec<InstructionStep>,
}
json_message!(ParsedInstruction, 255, "ParsedInstruction");

/// How the three direction votes ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum DirectionOutcome {
    /// At least 2 of the 3 votes agree on an arrow.
    Majority,
    /// No arrow has 2 votes (all different, or too many failed votes).
    NoMajority,
    /// The majority answer is -1 ("uncertain / none of the above").
    Uncertain,
}

/// Output `direction`: the approach direction "A" of a step, or none. Without a direction the
/// paper discards the selection and skips the trial: `skip_trial` is then true and the step
/// gets no ranking.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DirectionDecision {
    pub step: u32,
    /// The three votes in order (1-12, -1, or null for a vote whose query failed).
    pub votes: Vec<Option<i32>>,
    pub outcome: DirectionOutcome,
    /// The chosen arrow, 1-12 (only with `majority`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arrow: Option<u32>,
    /// World yaw of the chosen arrow (only with `majority`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub world_yaw: Option<f64>,
    /// True when there is no direction: the trial is skipped, as in the paper.
    pub skip_trial: bool,
    pub simulated: bool,
}
json_message!(DirectionDecision, 256, "DirectionDecision");

/// Output `affordance_point`: the keypoint chosen as g.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PointChoice {
    pub step: u32,
    /// The keypoint index chosen; absent when the query failed (`failure`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub index: Option<u32>,
    /// The chosen keypoint in the world frame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub point_in_world: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failure: Option<String>,
    pub simulated: bool,
}
json_message!(PointChoice, 257, "PointChoice");

/// Output `ranking`: the VLM's top K of one round, best first, for the sampler.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Ranking {
    pub step: u32,
    pub round: u32,
    pub final_round: bool,
    pub k: u32,
    /// Candidate indices, best first; exactly `k` of them unless `failure` is set (then empty).
    pub indices: Vec<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failure: Option<String>,
    pub simulated: bool,
}
json_message!(Ranking, 258, "Ranking");

/// Output `decisions`: what the VLM decided for one step, sent after the final round (or when
/// the step ends without a direction).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DecisionSummary {
    pub task: String,
    pub trial: u32,
    pub step: u32,
    pub object: String,
    pub backend: String,
    pub simulated: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub direction: Option<DirectionDecision>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub point: Option<PointChoice>,
    /// Each round's ranking, in order.
    pub rankings: Vec<Ranking>,
    /// VLM requests made for this step (re-asks and retries included).
    pub calls_total: u32,
    /// Requests on the critical path: concurrent queries count once (their longest chain).
    pub calls_on_critical_path: u32,
    /// Set when the step ended without a usable decision ("no direction: ...", "ranking
    /// failed: ...").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub skipped: Option<String>,
}
json_message!(DecisionSummary, 259, "DecisionSummary");

#[cfg(test)]
mod tests {
    use super::*;
    use crate::message::{Decode, Encode};

    #[test]
    fn kinds_are_in_range_and_unique() {
        let mut ids: Vec<u16> = KINDS.iter().map(|k| k.id).collect();
        assert!(ids.iter().all(|id| (250..300).contains(id)));
        ids.sort();
        ids.dedup();
        assert_eq!(ids.len(), KINDS.len());
    }

    #[test]
    fn query_round_trips_and_rejects_unknown_fields() {
        let q = VlmQuery {
            id: QueryId { task: "t".into(), trial: 1, step: 0, kind: QueryKind::Ranking, round: 2, vote: 0 },
            object: "mug".into(),
            instruction: "pick up the mug".into(),
            prompt: "p".into(),
            answer_schema: serde_json::json!({"type": "object"}),
            images: vec![QueryImage { role: ImageRole::ObstacleMapPlus, png_base64: "AA==".into() }],
            answer_count: 3,
            arrows: vec![],
            candidates: vec![CandidatePoint {
                index: 0,
                x: 1.0,
                y: 2.0,
                z: None,
                visible_in: vec![ImageRole::ObstacleMapPlus],
            }],
        };
        let body = q.encode_body().unwrap().to_vec();
        assert_eq!(VlmQuery::decode_body(&body).unwrap(), q);
        let mut v: serde_json::Value = serde_json::from_slice(&body).unwrap();
        v["extra"] = serde_json::json!(1);
        assert!(VlmQuery::decode_body(&serde_json::to_vec(&v).unwrap()).is_err());
        assert_eq!(q.id.to_string(), "t/1/0/ranking/r2/v0");
    }
}
