//! Backend `replay`: answers read from a recording, matched by query identity
//! ([`QueryId`]). The recorded answer is returned exactly
//! as recorded (same backend name, same `simulated` flag), so a replayed run publishes the same
//! bytes as the recorded one. The new query must equal the recorded query (prompt, images,
//! candidates, schema): a replay of a run whose inputs changed fails loudly instead of
//! answering a different question with an old answer.
//!
//! The crate reads no MCAP itself: [`ReplayVlm::from_frames`] takes `(kind id, body)` pairs,
//! which the runtime pulls out of its recording, in any order.

use std::collections::BTreeMap;

use dataflow_api::message::{Decode, Message};
use dataflow_api::messages::sim::StepTruth;
use dataflow_api::messages::vlm::{QueryId, VlmAnswer, VlmQuery};

use super::{QueryFailure, VlmBackend, VlmError};

/// Recorded (query, answer) pairs by query id.
#[derive(Debug, Clone, Default)]
pub struct ReplayVlm {
    recorded: BTreeMap<QueryId, (Option<VlmQuery>, VlmAnswer)>,
    simulated: bool,
}

impl ReplayVlm {
    /// From recorded pairs. Two answers for one query id are an error (an ambiguous recording).
    pub fn from_pairs(pairs: impl IntoIterator<Item = (VlmQuery, VlmAnswer)>) -> Result<Self, VlmError> {
        Self::build(pairs.into_iter().map(|(q, a)| (Some(q), a)))
    }

    fn build(items: impl Iterator<Item = (Option<VlmQuery>, VlmAnswer)>) -> Result<Self, VlmError> {
        let mut recorded = BTreeMap::new();
        let mut simulated = false;
        for (q, a) in items {
            if let Some(q) = &q
                && q.id != a.id
            {
                return Err(VlmError::ReplayRecording(format!("answer {} paired with query {}", a.id, q.id)));
            }
            simulated |= a.simulated;
            if recorded.insert(a.id.clone(), (q, a.clone())).is_some() {
                return Err(VlmError::ReplayRecording(format!("two recorded answers for query {}", a.id)));
            }
        }
        Ok(ReplayVlm { recorded, simulated })
    }

    /// From recorded frames `(kind id, body)`: every `VlmQuery` and `VlmAnswer` is decoded and
    /// paired by id; other kinds are skipped. An answer without its query is kept (and then
    /// not checked against the new query); a query without an answer is ignored.
    pub fn from_frames<'a>(frames: impl IntoIterator<Item = (u16, &'a [u8])>) -> Result<Self, VlmError> {
        let mut queries: BTreeMap<QueryId, VlmQuery> = BTreeMap::new();
        let mut answers: Vec<VlmAnswer> = Vec::new();
        for (kind, body) in frames {
            if kind == VlmQuery::KIND.id {
                let q = VlmQuery::decode_body(body).map_err(|e| VlmError::ReplayRecording(e.to_string()))?;
                queries.insert(q.id.clone(), q);
            } else if kind == VlmAnswer::KIND.id {
                answers.push(VlmAnswer::decode_body(body).map_err(|e| VlmError::ReplayRecording(e.to_string()))?);
            }
        }
        Self::build(answers.into_iter().map(|a| (queries.remove(&a.id), a)))
    }

    pub fn len(&self) -> usize {
        self.recorded.len()
    }
    pub fn is_empty(&self) -> bool {
        self.recorded.is_empty()
    }
}

/// The first field in which two queries differ.
fn first_difference(a: &VlmQuery, b: &VlmQuery) -> Option<&'static str> {
    if a.prompt != b.prompt {
        Some("prompt")
    } else if a.images != b.images {
        Some("images")
    } else if a.candidates != b.candidates {
        Some("candidates")
    } else if a.arrows != b.arrows {
        Some("arrows")
    } else if a.answer_schema != b.answer_schema {
        Some("answer_schema")
    } else if a.answer_count != b.answer_count {
        Some("answer_count")
    } else if a.object != b.object || a.instruction != b.instruction {
        Some("instruction")
    } else {
        None
    }
}

impl VlmBackend for ReplayVlm {
    fn name(&self) -> &'static str {
        "replay"
    }
    /// Whether the recording's answers were simulated.
    fn simulated(&self) -> bool {
        self.simulated
    }
    fn model(&self) -> String {
        "replay".into()
    }
    fn ask(&self, query: &VlmQuery, _truth: Option<&StepTruth>) -> Result<VlmAnswer, QueryFailure> {
        let (recorded_query, answer) = self
            .recorded
            .get(&query.id)
            .ok_or_else(|| QueryFailure::new(VlmError::ReplayMissing(query.id.to_string())))?;
        if let Some(rq) = recorded_query
            && let Some(field) = first_difference(rq, query)
        {
            return Err(QueryFailure::new(VlmError::ReplayMismatch { id: query.id.to_string(), field: field.into() }));
        }
        Ok(answer.clone())
    }
}
