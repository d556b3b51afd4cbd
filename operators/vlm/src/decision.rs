//! Building the queries of one decision and asking them, concurrently where the method allows:
//! the three direction votes run in parallel, and the affordance-point query runs beside them,
//! so a whole decision (direction, point, T=4 ranking rounds) costs 1 + 4 = 5 VLM latencies on
//! its critical path instead of 3 + 1 + 4 = 8.

use std::collections::BTreeSet;

use base64::Engine as _;
use dataflow_api::messages::sim::StepTruth;
use dataflow_api::messages::vlm::{
    Arrow, CandidatePoint, ImageRole, QueryId, QueryImage, QueryKind, VlmAnswer, VlmQuery,
};
use serde_json::Value;

use crate::backend::{QueryFailure, VlmBackend, VlmError, failed_answer};
use crate::prompts::{self, Templates};

/// Who and what a step's queries are about.
#[derive(Debug, Clone, PartialEq)]
pub struct StepContext {
    pub task: String,
    pub trial: u32,
    pub step: u32,
    pub object: String,
    pub sub_instruction: String,
}

impl StepContext {
    fn id(&self, kind: QueryKind, round: u32, vote: u32) -> QueryId {
        QueryId { task: self.task.clone(), trial: self.trial, step: self.step, kind, round, vote }
    }
}

const PNG_SIGNATURE: &[u8] = b"\x89PNG\r\n\x1a\n";

fn image(role: ImageRole, png: &[u8]) -> Result<QueryImage, VlmError> {
    if !png.starts_with(PNG_SIGNATURE) {
        return Err(VlmError::BadQuery(format!("the {role:?} image is not a PNG")));
    }
    Ok(QueryImage { role, png_base64: base64::engine::general_purpose::STANDARD.encode(png) })
}

fn check_points(what: &str, points: &[CandidatePoint]) -> Result<Vec<u32>, VlmError> {
    if points.is_empty() {
        return Err(VlmError::BadQuery(format!("no {what}")));
    }
    let mut seen = BTreeSet::new();
    for p in points {
        if !(p.x.is_finite() && p.y.is_finite() && p.z.is_none_or(f64::is_finite)) {
            return Err(VlmError::BadQuery(format!("{what} {} has a non-finite position", p.index)));
        }
        if !seen.insert(p.index) {
            return Err(VlmError::BadQuery(format!("{what} index {} appears twice", p.index)));
        }
    }
    Ok(points.iter().map(|p| p.index).collect())
}

fn slots<'a>(ctx: &'a StepContext, ids: &'a str, k: &'a str, schema: &'a str) -> [(&'static str, &'a str); 5] {
    [
        ("object", &ctx.object),
        ("instruction", &ctx.sub_instruction),
        ("candidate_ids", ids),
        ("k", k),
        ("schema", schema),
    ]
}

fn pretty(schema: &Value) -> String {
    serde_json::to_string_pretty(schema).expect("a JSON value serialises")
}

/// The direction query of vote `vote` (1..=votes).
pub fn direction_query(
    ctx: &StepContext,
    vote: u32,
    arrows: &[Arrow],
    png: &[u8],
    templates: &Templates,
) -> Result<VlmQuery, VlmError> {
    if arrows.is_empty() {
        return Err(VlmError::BadQuery("no arrows".into()));
    }
    let mut seen = BTreeSet::new();
    for a in arrows {
        if !(1..=12).contains(&a.index) || !seen.insert(a.index) || !a.world_yaw.is_finite() {
            return Err(VlmError::BadQuery(format!(
                "arrow {} is out of 1-12, repeated, or has a non-finite yaw",
                a.index
            )));
        }
    }
    let ids: Vec<u32> = arrows.iter().map(|a| a.index).collect();
    let schema = prompts::direction_schema(&ids);
    let (id_text, schema_text) = (prompts::id_list(&ids), pretty(&schema));
    let prompt = prompts::render("direction", &templates.direction, &slots(ctx, &id_text, "1", &schema_text))
        .map_err(|e| VlmError::Config(e.to_string()))?;
    Ok(VlmQuery {
        id: ctx.id(QueryKind::Direction, 0, vote),
        object: ctx.object.clone(),
        instruction: ctx.sub_instruction.clone(),
        prompt,
        answer_schema: schema,
        images: vec![image(ImageRole::DirectionRgb, png)?],
        answer_count: 1,
        arrows: arrows.to_vec(),
        candidates: vec![],
    })
}

/// The affordance-point query.
pub fn point_query(
    ctx: &StepContext,
    keypoints: &[CandidatePoint],
    png: &[u8],
    templates: &Templates,
) -> Result<VlmQuery, VlmError> {
    let ids = check_points("keypoint", keypoints)?;
    let schema = prompts::point_schema(&ids);
    let (id_text, schema_text) = (prompts::id_list(&ids), pretty(&schema));
    let prompt =
        prompts::render("affordance_point", &templates.affordance_point, &slots(ctx, &id_text, "1", &schema_text))
            .map_err(|e| VlmError::Config(e.to_string()))?;
    Ok(VlmQuery {
        id: ctx.id(QueryKind::AffordancePoint, 0, 0),
        object: ctx.object.clone(),
        instruction: ctx.sub_instruction.clone(),
        prompt,
        answer_schema: schema,
        images: vec![image(ImageRole::KeypointRgb, png)?],
        answer_count: 1,
        arrows: vec![],
        candidates: keypoints.to_vec(),
    })
}

/// The ranking query of round `round`: the top `k` of `candidates`, with `images` in order.
/// Two images use the `ranking` prompt (Affordance RGB + Obstacle Map+); one image the
/// `ranking_rgb_only` prompt.
pub fn ranking_query(
    ctx: &StepContext,
    round: u32,
    k: u32,
    candidates: &[CandidatePoint],
    images: &[(ImageRole, &[u8])],
    templates: &Templates,
) -> Result<VlmQuery, VlmError> {
    let ids = check_points("candidate", candidates)?;
    if k == 0 || k as usize > ids.len() {
        return Err(VlmError::BadQuery(format!("cannot rank the top {k} of {} candidates", ids.len())));
    }
    if images.is_empty() {
        return Err(VlmError::BadQuery("a ranking query needs at least one image".into()));
    }
    let schema = prompts::ranking_schema(&ids, k);
    let (id_text, k_text, schema_text) = (prompts::id_list(&ids), k.to_string(), pretty(&schema));
    let (name, template) = if images.len() >= 2 {
        ("ranking", &templates.ranking)
    } else {
        ("ranking_rgb_only", &templates.ranking_rgb_only)
    };
    let prompt = prompts::render(name, template, &slots(ctx, &id_text, &k_text, &schema_text))
        .map_err(|e| VlmError::Config(e.to_string()))?;
    Ok(VlmQuery {
        id: ctx.id(QueryKind::Ranking, round, 0),
        object: ctx.object.clone(),
        instruction: ctx.sub_instruction.clone(),
        prompt,
        answer_schema: schema,
        images: images.iter().map(|(role, png)| image(*role, png)).collect::<Result<_, _>>()?,
        answer_count: k,
        arrows: vec![],
        candidates: candidates.to_vec(),
    })
}

/// The instruction-parsing query (text only).
pub fn instruction_query(
    task: &str,
    trial: u32,
    instruction: &str,
    templates: &Templates,
) -> Result<VlmQuery, VlmError> {
    if instruction.trim().is_empty() {
        return Err(VlmError::BadQuery("the instruction is empty".into()));
    }
    let schema = prompts::instruction_schema();
    let schema_text = pretty(&schema);
    let prompt = prompts::render(
        "instruction",
        &templates.instruction,
        &[("instruction", instruction), ("schema", &schema_text)],
    )
    .map_err(|e| VlmError::Config(e.to_string()))?;
    Ok(VlmQuery {
        id: QueryId { task: task.to_string(), trial, step: 0, kind: QueryKind::Instruction, round: 0, vote: 0 },
        object: String::new(),
        instruction: instruction.to_string(),
        prompt,
        answer_schema: schema,
        images: vec![],
        answer_count: 0,
        arrows: vec![],
        candidates: vec![],
    })
}

/// One query asked: the answer message (a failure is an answer with `failure` set) and the
/// typed failure, if any.
#[derive(Debug, Clone)]
pub struct Asked {
    pub query: VlmQuery,
    pub answer: VlmAnswer,
    pub failure: Option<QueryFailure>,
}

impl Asked {
    /// Requests made (1 for a simulated answer).
    pub fn attempts(&self) -> u32 {
        self.answer.attempts.max(1)
    }
}

/// Asks one query.
pub fn ask(backend: &dyn VlmBackend, query: VlmQuery, truth: Option<&StepTruth>) -> Asked {
    match backend.ask(&query, truth) {
        Ok(answer) => Asked { query, answer, failure: None },
        Err(f) => {
            let answer = failed_answer(&query, backend, &f);
            Asked { query, answer, failure: Some(f) }
        }
    }
}

/// Asks all `queries` at once, one thread each; results in the order given.
pub fn ask_concurrently(backend: &dyn VlmBackend, queries: Vec<VlmQuery>, truth: Option<&StepTruth>) -> Vec<Asked> {
    if queries.len() <= 1 {
        return queries.into_iter().map(|q| ask(backend, q, truth)).collect();
    }
    std::thread::scope(|s| {
        let handles: Vec<_> = queries.into_iter().map(|q| s.spawn(move || ask(backend, q, truth))).collect();
        // A backend returns errors; a panic inside one is a bug, re-raised here as is.
        handles.into_iter().map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e))).collect()
    })
}

/// Requests on the critical path of concurrent queries: the longest chain among them.
pub fn critical_attempts(asked: &[Asked]) -> u32 {
    asked.iter().map(Asked::attempts).max().unwrap_or(0)
}
