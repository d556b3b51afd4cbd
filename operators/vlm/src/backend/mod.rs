//! VLM backends: [`openai`] (any OpenAI-compatible chat-completions server), [`simulated`]
//! (a noise model over the simulator's ground truth, not a VLM), [`replay`] (recorded answers).

pub mod cache;
pub mod openai;
pub mod replay;
pub mod simulated;

use dataflow_api::messages::sim::StepTruth;
use dataflow_api::messages::vlm::{VlmAnswer, VlmQuery};
use thiserror::Error;

use crate::answer::AnswerProblem;

/// Why a query got no valid answer. Texts never contain the API key (see [`openai`]).
#[derive(Debug, Clone, Error, PartialEq)]
pub enum VlmError {
    #[error("the API key environment variable `{var}` is not set or is empty")]
    MissingApiKey { var: String },
    #[error("invalid VLM config: {0}")]
    Config(String),
    #[error("HTTP {status} from {url}: {body}")]
    Http { status: u16, url: String, body: String },
    #[error("request to {url} timed out after {timeout_ms} ms")]
    Timeout { url: String, timeout_ms: u64 },
    #[error("connection to {url} failed: {reason}")]
    Connection { url: String, reason: String },
    #[error("gave up after {attempts} attempts; last error: {last}")]
    RetriesExhausted { attempts: u32, last: Box<VlmError> },
    #[error("the server's reply is not a chat completion: {0}")]
    BadResponse(String),
    #[error("invalid answer{}: {problem}", if *.reasked { " after one re-ask" } else { "" })]
    InvalidAnswer { problem: AnswerProblem, reasked: bool },
    #[error("bad query: {0}")]
    BadQuery(String),
    #[error("the simulated VLM needs the ground truth of step {step} (input `ground_truth`), which it does not have")]
    MissingGroundTruth { step: u32 },
    #[error("replay: no recorded answer for query {0}")]
    ReplayMissing(String),
    #[error("replay: query {id} differs from the recorded one in `{field}`")]
    ReplayMismatch { id: String, field: String },
    #[error("replay: {0}")]
    ReplayRecording(String),
}

impl VlmError {
    /// Worth another try: rate limiting, server errors, timeouts, failed connections.
    pub fn is_retryable(&self) -> bool {
        match self {
            VlmError::Http { status, .. } => *status == 429 || (500..600).contains(status),
            VlmError::Timeout { .. } | VlmError::Connection { .. } => true,
            _ => false,
        }
    }
}

/// A query that got no valid answer, with what happened on the way.
#[derive(Debug, Clone, PartialEq)]
pub struct QueryFailure {
    pub error: VlmError,
    pub attempts: u32,
    pub errors: Vec<String>,
    pub raw_replies: Vec<String>,
}

impl QueryFailure {
    pub fn new(error: VlmError) -> Self {
        QueryFailure { error, attempts: 0, errors: Vec::new(), raw_replies: Vec::new() }
    }
}

/// A VLM: answers one query (validated), or fails with a typed error. Shared by the threads
/// that run a decision's concurrent queries.
pub trait VlmBackend: Send + Sync {
    /// "openai", "simulated", "replay".
    fn name(&self) -> &'static str;
    /// Whether its answers are simulated (marked `simulated: true`).
    fn simulated(&self) -> bool;
    /// The model name recorded in answers.
    fn model(&self) -> String;
    /// Answers `query`. `truth` is the step's ground truth, used by the simulated backend only.
    fn ask(&self, query: &VlmQuery, truth: Option<&StepTruth>) -> Result<VlmAnswer, QueryFailure>;
}

/// The answer message recording a failure (no indices, the error as text).
pub fn failed_answer(query: &VlmQuery, backend: &dyn VlmBackend, failure: &QueryFailure) -> VlmAnswer {
    VlmAnswer {
        id: query.id.clone(),
        backend: backend.name().to_string(),
        simulated: backend.simulated(),
        model: backend.model(),
        raw_replies: failure.raw_replies.clone(),
        direction: None,
        indices: vec![],
        steps: vec![],
        attempts: failure.attempts,
        reasked: failure.raw_replies.len() > 1,
        errors: failure.errors.clone(),
        failure: Some(failure.error.to_string()),
    }
}
