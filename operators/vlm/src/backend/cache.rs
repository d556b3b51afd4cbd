//! The VLM answer cache: an on-disk file of answers keyed by the exact request, so that a re-run
//! against a real endpoint costs nothing and answers the same, and a run can be replayed from it
//! with no endpoint at all (`backend: replay`, `replay.cache`).
//!
//! **Key.** The SHA-256 of the query's identity (task, trial, step, kind, vote or round: the
//! three direction votes ask the same question and must keep their own answers), the model,
//! the prompt, each image's PNG, the answer schema and the request parameters (temperature,
//! token budget and field, response format, image layout, wire image size and format). The
//! API key is in none of them: it travels in an HTTP header, never in the cache file.
//!
//! **File.** JSON lines, one entry per answered query: the key, the digests of each of its
//! parts, and the answer. Entries are appended as answers come (a killed run keeps what it got);
//! a line that does not parse is an error naming its line, never skipped.
//!
//! **A miss when replaying** names what differs: the first part (`prompt`, `images[1]`,
//! `answer_schema`, `model`, `parameters`) whose digest is not the cached entry's for the same
//! query, or that no entry has the query at all.

use std::collections::BTreeMap;
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use dataflow_api::messages::sim::StepTruth;
use dataflow_api::messages::vlm::{VlmAnswer, VlmQuery};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use sha2::{Digest, Sha256};

use super::{QueryFailure, VlmBackend, VlmError};

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn digest(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

/// The digests of a request's parts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RequestDigests {
    pub model: String,
    pub prompt: String,
    pub images: Vec<String>,
    pub answer_schema: String,
    pub parameters: String,
}

impl RequestDigests {
    /// Of `query` as a server of `model` with `parameters` gets it.
    pub fn of(query: &VlmQuery, model: &str, parameters: &Value) -> RequestDigests {
        RequestDigests {
            model: digest(model.as_bytes()),
            prompt: digest(query.prompt.as_bytes()),
            images: query.images.iter().map(|i| digest(i.png_base64.as_bytes())).collect(),
            answer_schema: digest(query.answer_schema.to_string().as_bytes()),
            parameters: digest(parameters.to_string().as_bytes()),
        }
    }

    /// The cache key: the query's identity and every part.
    fn key(&self, query: &VlmQuery) -> String {
        let id = serde_json::to_string(&query.id).expect("a query id serialises");
        let parts = serde_json::to_string(self).expect("digests serialise");
        digest(format!("{id}\n{parts}").as_bytes())
    }

    /// The first part in which `self` differs from `other`.
    fn first_difference(&self, other: &RequestDigests) -> String {
        if self.model != other.model {
            return "model".into();
        }
        if self.prompt != other.prompt {
            return "prompt".into();
        }
        if self.images.len() != other.images.len() {
            return format!("images (the cached request has {}, this one {})", other.images.len(), self.images.len());
        }
        if let Some(i) = self.images.iter().zip(&other.images).position(|(a, b)| a != b) {
            return format!("images[{i}]");
        }
        if self.answer_schema != other.answer_schema {
            return "answer_schema".into();
        }
        "parameters".into()
    }
}

/// One line of the cache file.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Entry {
    key: String,
    query: String,
    digests: RequestDigests,
    answer: VlmAnswer,
}

/// The cache, over a backend that answers its misses (or none: replay only).
pub struct CachedVlm {
    inner: Option<Arc<dyn VlmBackend>>,
    model: String,
    parameters: Value,
    path: PathBuf,
    entries: Mutex<BTreeMap<String, Entry>>,
    file: Option<Mutex<std::fs::File>>,
}

impl std::fmt::Debug for CachedVlm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CachedVlm").field("path", &self.path).field("model", &self.model).finish()
    }
}

fn read_entries(path: &Path) -> Result<BTreeMap<String, Entry>, VlmError> {
    let mut entries = BTreeMap::new();
    let file = match std::fs::File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(entries),
        Err(e) => return Err(VlmError::Config(format!("answer cache {}: {e}", path.display()))),
    };
    for (n, line) in std::io::BufReader::new(file).lines().enumerate() {
        let line = line.map_err(|e| VlmError::Config(format!("answer cache {}: {e}", path.display())))?;
        if line.trim().is_empty() {
            continue;
        }
        let entry: Entry = serde_json::from_str(&line).map_err(|e| {
            VlmError::Config(format!("answer cache {}:{}: not a cache entry: {e}", path.display(), n + 1))
        })?;
        entries.insert(entry.key.clone(), entry);
    }
    Ok(entries)
}

impl CachedVlm {
    /// A cache at `path` (created when the first answer is stored) in front of `inner`.
    /// `model` and `parameters` are the request's (what the server is asked with).
    pub fn new(path: &Path, inner: Arc<dyn VlmBackend>, model: String, parameters: Value) -> Result<Self, VlmError> {
        let entries = read_entries(path)?;
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)
                .map_err(|e| VlmError::Config(format!("answer cache {}: {e}", path.display())))?;
        }
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(|e| VlmError::Config(format!("answer cache {}: {e}", path.display())))?;
        Ok(CachedVlm {
            inner: Some(inner),
            model,
            parameters,
            path: path.into(),
            entries: Mutex::new(entries),
            file: Some(Mutex::new(file)),
        })
    }

    /// Answers from the cache at `path` only: a request not in it is an error naming what
    /// differs.
    pub fn replay(path: &Path, model: String, parameters: Value) -> Result<Self, VlmError> {
        if !path.exists() {
            return Err(VlmError::ReplayRecording(format!("answer cache {} does not exist", path.display())));
        }
        let entries = read_entries(path)?;
        Ok(CachedVlm { inner: None, model, parameters, path: path.into(), entries: Mutex::new(entries), file: None })
    }

    pub fn len(&self) -> usize {
        self.entries.lock().unwrap_or_else(|p| p.into_inner()).len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn miss(&self, query: &VlmQuery, digests: &RequestDigests) -> VlmError {
        let id = query.id.to_string();
        let entries = self.entries.lock().unwrap_or_else(|p| p.into_inner());
        match entries.values().find(|e| e.query == id) {
            Some(cached) => VlmError::ReplayMismatch { id, field: digests.first_difference(&cached.digests) },
            None => VlmError::ReplayMissing(format!("{id} (answer cache {})", self.path.display())),
        }
    }
}

impl VlmBackend for CachedVlm {
    fn name(&self) -> &'static str {
        self.inner.as_ref().map_or("replay", |b| b.name())
    }
    fn simulated(&self) -> bool {
        self.inner.as_ref().is_some_and(|b| b.simulated())
    }
    fn model(&self) -> String {
        self.model.clone()
    }
    fn ask(&self, query: &VlmQuery, truth: Option<&StepTruth>) -> Result<VlmAnswer, QueryFailure> {
        let digests = RequestDigests::of(query, &self.model, &self.parameters);
        let key = digests.key(query);
        if let Some(e) = self.entries.lock().unwrap_or_else(|p| p.into_inner()).get(&key) {
            return Ok(e.answer.clone());
        }
        let Some(inner) = &self.inner else { return Err(QueryFailure::new(self.miss(query, &digests))) };
        let answer = inner.ask(query, truth)?;
        let entry = Entry { key: key.clone(), query: query.id.to_string(), digests, answer: answer.clone() };
        let line = serde_json::to_string(&entry).map_err(|e| QueryFailure::new(VlmError::Config(e.to_string())))?;
        if let Some(file) = &self.file {
            let mut f = file.lock().unwrap_or_else(|p| p.into_inner());
            writeln!(f, "{line}").and_then(|_| f.flush()).map_err(|e| {
                QueryFailure::new(VlmError::Config(format!("answer cache {}: {e}", self.path.display())))
            })?;
        }
        self.entries.lock().unwrap_or_else(|p| p.into_inner()).insert(key, entry);
        Ok(answer)
    }
}
