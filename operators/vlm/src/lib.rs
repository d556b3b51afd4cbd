//! The VLM ranker: the paper's three VLM questions (approach direction, affordance point,
//! base-placement ranking) and instruction parsing, over pluggable backends.
//!
//! * [`prompts`]: our own prompt templates (`prompts/*.txt`) and each answer's JSON schema.
//! * [`answer`]: JSON extraction and strict validation of replies.
//! * [`vote`]: the 3-vote direction majority.
//! * [`backend`]: `openai` (any OpenAI-compatible chat-completions server), `simulated` (a
//!   noise model over ground truth, **not a VLM**), `replay` (recorded answers).
//! * [`decision`]: building queries and asking them concurrently (5 VLM latencies per decision
//!   on the critical path, not 8).
//! * [`instruction`]: instruction -> ordered (object, sub-instruction), backends `scene` and
//!   `openai`.
//! * [`operator`]: the `vlm-ranker` operator; [`bench`](mod@bench): the `vlm` benchmark; [`mock`]: a local
//!   chat-completions server for tests and the benchmark.
//!
//! ```
//! use dataflow_api::messages::vlm::{DirectionOutcome, QueryKind};
//! use dataflow_vlm::answer::{Expected, Parsed, parse_answer};
//! use dataflow_vlm::vote::majority;
//!
//! // A reply is validated against what the query allows: here the top 2 of candidates 1-4.
//! let expected = Expected { kind: QueryKind::Ranking, allowed: vec![1, 2, 3, 4], count: 2 };
//! let reply = "Candidates 4 and 2 face the handle: {\"reasoning\": \"...\", \"ranking\": [4, 2]}";
//! assert_eq!(parse_answer(reply, &expected), Ok(Parsed::Ranking(vec![4, 2])));
//! assert!(parse_answer("{\"ranking\": [4, 4]}", &expected).is_err());
//!
//! // Three direction votes: 2-1 is a majority; -1 twice is "uncertain" (the trial is skipped).
//! assert_eq!(majority(&[Some(5), Some(6), Some(5)]).arrow, Some(5));
//! assert_eq!(majority(&[Some(-1), Some(-1), Some(5)]).outcome, DirectionOutcome::Uncertain);
//! ```
//!
//! # Operator `vlm-ranker`
//!
//! Config: [`operator::VlmRankerConfig`] (`backend: simulated | openai | replay`, default
//! simulated). Ports (inputs depend on the config):
//!
//! | input | kind | when | what |
//! |---|---|---|---|
//! | `task` | Task | always | the trial's task; its instruction is parsed into steps |
//! | `ground_truth` | GroundTruth | backend `simulated` | the truth the simulated VLM answers from |
//! | `direction_request` | DirectionRequest | `queries.direction` | step + the 12 arrows as drawn |
//! | `direction_image` | EncodedImage (PNG) | `queries.direction` | RGB with the 12 numbered arrows, one per request, same order |
//! | `point_request` | PointRequest | `queries.affordance_point` | step + the numbered keypoints (world x, y, z) |
//! | `keypoint_image` | EncodedImage (PNG) | `queries.affordance_point` | annotated keypoint image, one per request |
//! | `ranking_request` | RankingRequest | `queries.ranking` | step, round, K, the numbered candidates (world x, y) |
//! | `affordance_rgb` | EncodedImage (PNG) | `affordance_rgb` in `ranking_images` | Affordance RGB with "A": at least once per step, before or with round 1; later rounds reuse it unless a newer one arrives |
//! | `obstacle_map` | EncodedImage (PNG) | `obstacle_map_plus` in `ranking_images` | Obstacle Map+ with the request's candidates, one per request, same order |
//! | `ranking_rgb` | EncodedImage (PNG) | `plain_rgb` in `ranking_images` | plain RGB with candidates (PIVOT(I)), one per request |
//!
//! | output | kind | what |
//! |---|---|---|
//! | `steps` | ParsedInstruction | the task's ordered (object, sub-instruction) steps |
//! | `queries` | VlmQuery | every query, with its prompt and images (for the recording) |
//! | `answers` | VlmAnswer | every answer (each direction vote separately), `simulated` flag, failures |
//! | `direction` | DirectionDecision | the majority arrow "A" and its world yaw, or none with `skip_trial` |
//! | `affordance_point` | PointChoice | the keypoint chosen as g |
//! | `ranking` | Ranking | the round's top K, best first (for the sampler) |
//! | `decisions` | DecisionSummary | per step, after the final round or when the step is skipped |
//!
//! With `concurrent_direction_and_point` (default) the node waits until both the direction and
//! the point request (with images) of a step are in, then asks the three votes and the point at
//! once. Without a direction majority (no majority, or -1) the paper discards the selection and
//! skips the trial: the `direction` output says `skip_trial: true`, the step's `PointChoice`
//! (asked beside it) keeps its index but carries the skip as its `failure`, so a sampler that
//! fails on a failed point does not optimise the skipped trial, and a `DecisionSummary` with
//! `skipped` is sent at once.
//!
//! Wiring with the other operators (their port names on the left):
//!
//! | from | to `vlm-ranker` |
//! |---|---|
//! | `arrow-renderer.direction_request` (with `vlm_requests: true`) | `direction_request` |
//! | `arrow-renderer.direction_rgb` | `direction_image` |
//! | `keypoint-clusterer.point_request` (with `vlm_requests: true`) | `point_request` |
//! | `keypoint-clusterer.annotated` | `keypoint_image` |
//! | `arrow-renderer.affordance_rgb` | `affordance_rgb` |
//! | `arrow-renderer.obstacle_map_plus` | `obstacle_map` |
//! | `arrow-renderer.candidate_rgb` (PIVOT(I)) | `ranking_rgb` |
//! | sampler's `CandidateSet` | `candidate_set` |
//!
//! and back: `vlm-ranker.direction` -> `arrow-renderer.direction`, `vlm-ranker.candidate_ranking`
//! -> the sampler, `vlm-ranker.affordance_point` (g, `point_in_world`) -> the sampler's g.
//!
//! Query ids are (task, trial, step, kind, round, vote): one direction, one point and one
//! optimisation per step and trial. A repeated direction / point request for a decided step is
//! answered with the earlier decision (logged); a second optimisation of the same step would
//! reuse ranking ids, which the replay backend rejects as an ambiguous recording.
//!
//! In the sampler <-> VLM cycle the ranker is the server: it does not finish on
//! `on_upstream_closed`; it ends when its inputs end. A failed VLM query (after retries and the
//! one re-ask) is not a crash: it is published as an answer with `failure`, and the `Ranking` /
//! `PointChoice` carry the failure for the consumer to act on. A malformed request (duplicate
//! indices, NaN positions, a non-PNG image, an unknown step) is an operator error naming it.

pub mod answer;
pub mod backend;
pub mod bench;
pub mod decision;
pub mod instruction;
pub mod mock;
pub mod operator;
pub mod prompts;
pub mod vote;

use dataflow_api::Registry;

pub use operator::{VlmRanker, VlmRankerConfig};

/// Registers `vlm-ranker`.
pub fn register(registry: &mut Registry) {
    registry.add::<VlmRanker>();
}
