//! Backend `openai`: any OpenAI-compatible `/v1/chat/completions` server (OpenAI GPT-4o, vLLM,
//! Ollama). Blocking HTTP (ureq, rustls with ring: no system OpenSSL); concurrency comes from
//! the caller's threads, which share one connection pool.
//!
//! * Images go as `data:image/png;base64,...` URLs in `image_url` content parts, all in the one
//!   user message after the prompt text (`images: one_message`, default), or each in its own
//!   user message (`images: message_per_image`, for servers such as some Ollama models that
//!   accept one image per message).
//! * `response_format: json_schema` (default) sends the answer's schema as a strict JSON-schema
//!   response format; `json_object` asks for any JSON object; `none` sends nothing and the JSON
//!   is extracted from the text (bare or in a Markdown fence). The schema is in the prompt in
//!   every case.
//! * Model families differ in the request fields they take ([`ModelPreset`]): `preset: gpt-4o`
//!   (and vLLM, Ollama) sends `max_tokens` and `temperature`; `preset: o-series` (o1, o3,
//!   o4-mini), which refuses both, sends `max_completion_tokens` and no temperature. Each field
//!   can be set on its own (`token_limit`, `send_temperature`, `response_format`, `images`),
//!   over the preset.
//! * Every answer is validated ([`crate::answer`]); an invalid one gets exactly one re-ask that
//!   says what was wrong, then a typed [`VlmError::InvalidAnswer`].
//! * Proxies from the environment (`HTTPS_PROXY`, `ALL_PROXY`, `NO_PROXY`) are used, except
//!   for a server on this machine (`localhost`, 127.0.0.0/8, `::1`).
//! * HTTP 429, 5xx, timeouts and connection failures are retried `max_retries` times with
//!   exponential backoff (`Retry-After` honoured up to `max_backoff_ms`); other statuses fail
//!   at once. Each request has a global timeout, so nothing hangs.
//! * The API key is read from the environment variable *named* in the config when the client
//!   is built. It is sent only in the `Authorization` header: it is never stored in a message,
//!   an answer, an error or a log line, and the client's `Debug` output redacts it. Any text
//!   that leaves the client (errors, the server's replies) is scrubbed of it too, in case a
//!   server echoes it back.

use std::time::Duration;

use base64::Engine as _;
use dataflow_api::messages::sim::StepTruth;
use dataflow_api::messages::vlm::{QueryKind, VlmAnswer, VlmQuery};
use dataflow_api::{ConfigError, Validate};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use super::{QueryFailure, VlmBackend, VlmError};
use crate::answer::{Expected, Parsed, parse_answer};

/// How the answer's JSON is requested from the server.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ResponseFormat {
    /// `response_format: {type: json_schema, json_schema: {strict: true, schema}}`.
    JsonSchema,
    /// `response_format: {type: json_object}`.
    JsonObject,
    /// No `response_format`; JSON is extracted from the reply text.
    None,
}

/// Where the images go in the request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ImageLayout {
    /// The prompt and every image in one user message.
    OneMessage,
    /// The prompt with the first image, then one user message per further image.
    MessagePerImage,
}

/// How the answer's length bound is sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TokenLimit {
    /// `max_tokens` (GPT-4o, vLLM, Ollama; deprecated by OpenAI for newer models).
    MaxTokens,
    /// `max_completion_tokens` (OpenAI's o-series requires it; it also counts their reasoning
    /// tokens, so give them a larger `max_tokens` budget).
    MaxCompletionTokens,
    /// No bound sent: the server's default.
    None,
}

/// The request fields of a model family, so that a request is one its server accepts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ModelPreset {
    /// OpenAI GPT-4o (the paper's model): `max_tokens`, `temperature`, a strict JSON schema.
    #[serde(rename = "gpt-4o")]
    Gpt4o,
    /// OpenAI o1 / o3 / o4-mini: `max_completion_tokens`, no `temperature` (only its default, 1,
    /// is accepted: the three direction votes can still differ), a strict JSON schema.
    #[serde(rename = "o-series")]
    OSeries,
    /// vLLM's OpenAI server: `max_tokens`, `temperature`, the JSON schema as guided decoding.
    #[serde(rename = "vllm")]
    Vllm,
    /// Ollama's OpenAI endpoint: `max_tokens`, `temperature`, a JSON schema (structured outputs,
    /// Ollama >= 0.5), and one image per message (llama3.2-vision refuses more).
    #[serde(rename = "ollama")]
    Ollama,
}

/// The request fields in effect: each set field of the config, else its preset's, else GPT-4o's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RequestFields {
    pub token_limit: TokenLimit,
    pub send_temperature: bool,
    pub response_format: ResponseFormat,
    pub images: ImageLayout,
}

impl ModelPreset {
    pub fn fields(self) -> RequestFields {
        let (token_limit, send_temperature, images) = match self {
            ModelPreset::Gpt4o | ModelPreset::Vllm => (TokenLimit::MaxTokens, true, ImageLayout::OneMessage),
            ModelPreset::OSeries => (TokenLimit::MaxCompletionTokens, false, ImageLayout::OneMessage),
            ModelPreset::Ollama => (TokenLimit::MaxTokens, true, ImageLayout::MessagePerImage),
        };
        RequestFields { token_limit, send_temperature, response_format: ResponseFormat::JsonSchema, images }
    }
}

/// Config of the `openai` backend.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OpenAiConfig {
    /// Server root, e.g. `https://api.openai.com`, `http://127.0.0.1:8000` (vLLM) or
    /// `http://127.0.0.1:11434` (Ollama). Requests go to `<base_url>/v1/chat/completions`;
    /// a base URL that already ends in `/v1` gets `/chat/completions` only.
    pub base_url: String,
    /// Model name, e.g. "gpt-4o" (the paper's).
    pub model: String,
    /// Sampling temperature. Not 0: the three direction votes are only worth taking if they
    /// can differ.
    pub temperature: f64,
    /// The answer's token budget, sent as `token_limit` says.
    pub max_tokens: u32,
    /// The model family whose request fields are sent (`gpt-4o`, `o-series`, `vllm`, `ollama`);
    /// default `gpt-4o`'s.
    pub preset: Option<ModelPreset>,
    /// Over the preset: `max_tokens`, `max_completion_tokens` or `none`.
    pub token_limit: Option<TokenLimit>,
    /// Over the preset: whether `temperature` is sent.
    pub send_temperature: Option<bool>,
    /// Per-request timeout (connect, send, wait, read), milliseconds.
    pub timeout_ms: u64,
    /// Retries after the first request on 429 / 5xx / timeout / connection failure.
    pub max_retries: u32,
    /// First backoff; doubles per retry.
    pub backoff_ms: u64,
    pub max_backoff_ms: u64,
    /// *Name* of the environment variable holding the API key; `null` for servers without
    /// authentication (a local vLLM or Ollama).
    pub api_key_env: Option<String>,
    /// Over the preset: how the answer's JSON is requested.
    pub response_format: Option<ResponseFormat>,
    /// Over the preset: where the images go.
    pub images: Option<ImageLayout>,
    /// Images larger than this (their longer side, pixels) are scaled down to it before they
    /// are sent (`null`: as rendered). GPT-4o scales a 1280x720 image to 1365x768 itself, so
    /// 1024 costs it little detail, and a request a fraction of the bytes.
    pub image_max_side: Option<u32>,
    /// How images are sent: `jpeg` (default, at `jpeg_quality`) or `png` (lossless, about
    /// 10x the bytes of a camera image).
    pub image_format: WireImageFormat,
    /// JPEG quality, 1-100.
    pub jpeg_quality: u8,
}

/// The encoding of the images in a request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WireImageFormat {
    Png,
    Jpeg,
}

impl OpenAiConfig {
    /// Everything of a request that is not the query's own (the answer cache's key has it):
    /// sampling, length, format, layout and how images are sent.
    pub fn request_parameters(&self) -> Value {
        let f = self.request_fields();
        json!({
            "temperature": f.send_temperature.then_some(self.temperature),
            "max_tokens": self.max_tokens,
            "token_limit": f.token_limit,
            "response_format": f.response_format,
            "images": f.images,
            "image_max_side": self.image_max_side,
            "image_format": self.image_format,
            "jpeg_quality": self.jpeg_quality,
        })
    }

    /// The request fields in effect.
    pub fn request_fields(&self) -> RequestFields {
        let preset = self.preset.unwrap_or(ModelPreset::Gpt4o).fields();
        RequestFields {
            token_limit: self.token_limit.unwrap_or(preset.token_limit),
            send_temperature: self.send_temperature.unwrap_or(preset.send_temperature),
            response_format: self.response_format.unwrap_or(preset.response_format),
            images: self.images.unwrap_or(preset.images),
        }
    }
}

impl Default for OpenAiConfig {
    fn default() -> Self {
        OpenAiConfig {
            base_url: "https://api.openai.com".into(),
            model: "gpt-4o".into(),
            temperature: 0.5,
            max_tokens: 1024,
            timeout_ms: 60_000,
            max_retries: 3,
            backoff_ms: 500,
            max_backoff_ms: 8_000,
            api_key_env: Some("OPENAI_API_KEY".into()),
            preset: None,
            token_limit: None,
            send_temperature: None,
            response_format: None,
            images: None,
            image_max_side: Some(1024),
            image_format: WireImageFormat::Jpeg,
            jpeg_quality: 90,
        }
    }
}

impl Validate for OpenAiConfig {
    /// The server and model must be named; the API key is not checked here: it is read from
    /// the environment when the client is built (the node's start), not from the config.
    fn validate(&self) -> Result<(), ConfigError> {
        if self.model.trim().is_empty() {
            return Err(ConfigError::at("model", "is empty; name the served model (e.g. gpt-4o)"));
        }
        if !(self.temperature.is_finite() && (0.0..=2.0).contains(&self.temperature)) {
            return Err(ConfigError::at("temperature", format!("must be in [0, 2], got {}", self.temperature)));
        }
        if self.image_max_side.is_some_and(|side| !(16..=8192).contains(&side)) {
            return Err(ConfigError::at(
                "image_max_side",
                format!("must be in 16..=8192 pixels, got {:?}", self.image_max_side),
            ));
        }
        if !(1..=100).contains(&self.jpeg_quality) {
            return Err(ConfigError::at("jpeg_quality", format!("must be in 1..=100, got {}", self.jpeg_quality)));
        }
        if self.timeout_ms == 0 {
            return Err(ConfigError::at("timeout_ms", "must be > 0, got 0"));
        }
        if !(self.base_url.starts_with("http://") || self.base_url.starts_with("https://")) {
            return Err(ConfigError::at("base_url", format!("`{}` is not an http(s) URL", self.base_url)));
        }
        if self.api_key_env.as_deref().is_some_and(|var| var.trim().is_empty()) {
            return Err(ConfigError::at(
                "api_key_env",
                "is empty; name the environment variable that holds the key, or null for a server without authentication",
            ));
        }
        Ok(())
    }
}

/// The API key. Its `Debug` prints nothing of it and it has no `Display`.
struct ApiKey(String);

impl std::fmt::Debug for ApiKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ApiKey(<redacted>)")
    }
}

/// An OpenAI-compatible chat-completions client.
pub struct OpenAiClient {
    config: OpenAiConfig,
    fields: RequestFields,
    /// Images as sent, by their PNG's digest: a decision sends one image in several queries
    /// (the three direction votes, every ranking round's Affordance RGB), encoded once; the
    /// concurrent queries wait for the one encoding.
    wire_images: std::sync::Mutex<WireCache>,
    url: String,
    key: Option<ApiKey>,
    agent: ureq::Agent,
}

impl std::fmt::Debug for OpenAiClient {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OpenAiClient")
            .field("url", &self.url)
            .field("model", &self.config.model)
            .field("key", &self.key)
            .finish()
    }
}

type WireSlot = std::sync::Arc<std::sync::OnceLock<Result<(&'static str, String), VlmError>>>;

/// The wire images of the most recent PNGs ([`OpenAiClient::wire_image`]).
#[derive(Default)]
struct WireCache {
    slots: std::collections::VecDeque<([u8; 32], WireSlot)>,
}

/// How many encoded images are kept: a decision's distinct images, with room.
const WIRE_CACHE_LEN: usize = 16;

impl WireCache {
    fn slot(&mut self, digest: [u8; 32]) -> WireSlot {
        if let Some((_, slot)) = self.slots.iter().find(|(d, _)| *d == digest) {
            return slot.clone();
        }
        let slot = WireSlot::default();
        self.slots.push_back((digest, slot.clone()));
        if self.slots.len() > WIRE_CACHE_LEN {
            self.slots.pop_front();
        }
        slot
    }
}

/// The chat-completions URL for a base URL.
pub fn completions_url(base_url: &str) -> String {
    let base = base_url.trim_end_matches('/');
    if base.ends_with("/v1") { format!("{base}/chat/completions") } else { format!("{base}/v1/chat/completions") }
}

/// Whether a base URL names this machine (127.0.0.0/8, ::1, localhost).
fn is_loopback(base_url: &str) -> bool {
    let rest = base_url.split_once("://").map(|(_, r)| r).unwrap_or(base_url);
    let host = rest.split(['/', '?']).next().unwrap_or_default();
    let host = if let Some(v6) = host.strip_prefix('[') {
        v6.split(']').next().unwrap_or_default()
    } else {
        host.rsplit_once(':').map(|(h, _)| h).unwrap_or(host)
    };
    host == "localhost" || host.parse::<std::net::IpAddr>().is_ok_and(|ip| ip.is_loopback())
}

/// What one conversation produced.
#[derive(Debug, Clone, PartialEq)]
pub struct ChatOutcome {
    pub parsed: Parsed,
    pub attempts: u32,
    pub reasked: bool,
    pub errors: Vec<String>,
    pub raw_replies: Vec<String>,
}

impl OpenAiClient {
    /// Builds the client, reading the key from the environment variable named in the config.
    pub fn new(config: OpenAiConfig) -> Result<Self, VlmError> {
        Self::with_key_lookup(config, |name| std::env::var(name).ok())
    }

    /// Builds the client with `lookup` standing in for the environment (tests).
    pub fn with_key_lookup(config: OpenAiConfig, lookup: impl Fn(&str) -> Option<String>) -> Result<Self, VlmError> {
        config.validate().map_err(|e| VlmError::Config(e.to_string()))?;
        let key = match &config.api_key_env {
            None => None,
            Some(var) => match lookup(var) {
                Some(k) if !k.trim().is_empty() => Some(ApiKey(k.trim().to_string())),
                _ => return Err(VlmError::MissingApiKey { var: var.clone() }),
            },
        };
        // ring rather than aws-lc-rs: no CMake/NASM build. rustls deprecates ring's provider
        // only for lacking post-quantum key exchange, which chat-completion calls do not need.
        #[allow(deprecated)]
        let provider = rustls::crypto::ring::default_provider();
        let tls = ureq::tls::TlsConfig::builder()
            .provider(ureq::tls::TlsProvider::Rustls)
            .unversioned_rustls_crypto_provider(std::sync::Arc::new(provider))
            .build();
        let mut builder = ureq::Agent::config_builder();
        if is_loopback(&config.base_url) {
            // A server on this machine is never reached through a proxy from the environment.
            builder = builder.proxy(None);
        }
        let agent: ureq::Agent = builder
            .timeout_global(Some(Duration::from_millis(config.timeout_ms)))
            .http_status_as_error(false)
            .max_redirects(0)
            .tls_config(tls)
            .build()
            .into();
        let url = completions_url(&config.base_url);
        let fields = config.request_fields();
        Ok(OpenAiClient { config, fields, wire_images: Default::default(), url, key, agent })
    }

    pub fn config(&self) -> &OpenAiConfig {
        &self.config
    }

    /// Removes the key from a text that leaves the client.
    fn redact(&self, text: &str) -> String {
        match &self.key {
            Some(ApiKey(k)) if !k.is_empty() => text.replace(k.as_str(), "<redacted>"),
            _ => text.to_string(),
        }
    }

    fn redact_error(&self, e: VlmError) -> VlmError {
        match e {
            VlmError::Http { status, url, body } => {
                VlmError::Http { status, url: self.redact(&url), body: self.redact(&body) }
            }
            VlmError::Connection { url, reason } => {
                VlmError::Connection { url: self.redact(&url), reason: self.redact(&reason) }
            }
            VlmError::BadResponse(s) => VlmError::BadResponse(self.redact(&s)),
            VlmError::Timeout { url, timeout_ms } => VlmError::Timeout { url: self.redact(&url), timeout_ms },
            other => other,
        }
    }

    /// One HTTP request: the reply's text content, or an error (with `Retry-After`, if any).
    fn post_once(&self, body: &[u8]) -> Result<String, (VlmError, Option<Duration>)> {
        let mut req = self.agent.post(&self.url).header("Content-Type", "application/json");
        if let Some(ApiKey(k)) = &self.key {
            req = req.header("Authorization", &format!("Bearer {k}"));
        }
        let mut resp = req.send(body).map_err(|e| (self.map_transport(e), None))?;
        let status = resp.status().as_u16();
        let retry_after = resp
            .headers()
            .get("retry-after")
            .and_then(|v| v.to_str().ok())
            .and_then(|s| s.trim().parse::<u64>().ok())
            .map(Duration::from_secs);
        let text = resp
            .body_mut()
            .with_config()
            .limit(16 * 1024 * 1024)
            .read_to_string()
            .map_err(|e| (self.map_transport(e), None))?;
        if status != 200 {
            let excerpt: String = text.chars().take(300).collect();
            return Err((VlmError::Http { status, url: self.url.clone(), body: self.redact(&excerpt) }, retry_after));
        }
        reply_content(&text).map_err(|e| (self.redact_error(e), None))
    }

    fn map_transport(&self, e: ureq::Error) -> VlmError {
        let url = self.url.clone();
        let timeout = VlmError::Timeout { url: url.clone(), timeout_ms: self.config.timeout_ms };
        match e {
            ureq::Error::Timeout(_) => timeout,
            ureq::Error::Io(io)
                if matches!(io.kind(), std::io::ErrorKind::TimedOut | std::io::ErrorKind::WouldBlock) =>
            {
                timeout
            }
            other => VlmError::Connection { url, reason: self.redact(&other.to_string()) },
        }
    }

    /// One request with bounded retries; counts every request in `attempts`.
    fn post_with_retries(&self, body: &[u8], attempts: &mut u32, errors: &mut Vec<String>) -> Result<String, VlmError> {
        let mut retry = 0;
        loop {
            *attempts += 1;
            match self.post_once(body) {
                Ok(text) => return Ok(text),
                Err((e, retry_after)) if e.is_retryable() && retry < self.config.max_retries => {
                    errors.push(e.to_string());
                    let backoff =
                        self.config.backoff_ms.saturating_mul(1 << retry.min(20)).min(self.config.max_backoff_ms);
                    let wait = retry_after
                        .map(|d| d.max(Duration::from_millis(backoff)))
                        .unwrap_or(Duration::from_millis(backoff))
                        .min(Duration::from_millis(self.config.max_backoff_ms));
                    std::thread::sleep(wait);
                    retry += 1;
                }
                Err((e, _)) if e.is_retryable() => {
                    return Err(VlmError::RetriesExhausted { attempts: retry + 1, last: Box::new(e) });
                }
                Err((e, _)) => return Err(e),
            }
        }
    }

    /// The request body. Written by hand around the images so that megabytes of base64 are
    /// copied once and not scanned for JSON escapes (base64 needs none); everything else goes
    /// through serde_json. Key order matches serde_json's (sorted).
    fn request_body(&self, messages: &[ChatMessage<'_>], schema_name: &str, schema: &Value) -> Vec<u8> {
        let image_bytes: usize = messages.iter().map(ChatMessage::image_len).sum();
        let mut out = Vec::with_capacity(image_bytes + 16 * 1024);
        let json = |out: &mut Vec<u8>, v: &dyn erased::Ser| v.write(out);
        // Keys in sorted order, as serde_json writes them: max_completion_tokens < max_tokens <
        // messages < model < response_format < temperature.
        out.push(b'{');
        match self.fields.token_limit {
            TokenLimit::MaxCompletionTokens => {
                out.extend_from_slice(b"\"max_completion_tokens\":");
                json(&mut out, &self.config.max_tokens);
                out.push(b',');
            }
            TokenLimit::MaxTokens => {
                out.extend_from_slice(b"\"max_tokens\":");
                json(&mut out, &self.config.max_tokens);
                out.push(b',');
            }
            TokenLimit::None => {}
        }
        out.extend_from_slice(b"\"messages\":");
        write_messages(&mut out, messages);
        out.extend_from_slice(b",\"model\":");
        json(&mut out, &self.config.model);
        match self.fields.response_format {
            ResponseFormat::JsonSchema => {
                out.extend_from_slice(b",\"response_format\":");
                json(
                    &mut out,
                    &json!({"type": "json_schema", "json_schema": {"name": schema_name, "strict": true, "schema": schema}}),
                );
            }
            ResponseFormat::JsonObject => {
                out.extend_from_slice(b",\"response_format\":");
                json(&mut out, &json!({"type": "json_object"}));
            }
            ResponseFormat::None => {}
        }
        if self.fields.send_temperature {
            out.extend_from_slice(b",\"temperature\":");
            json(&mut out, &self.config.temperature);
        }
        out.push(b'}');
        out
    }

    /// Runs a conversation: the request, and one re-ask if the answer is invalid.
    pub fn chat(
        &self,
        mut messages: Vec<ChatMessage<'_>>,
        schema_name: &str,
        schema: &Value,
        expected: &Expected,
    ) -> Result<ChatOutcome, QueryFailure> {
        let mut attempts = 0;
        let mut errors = Vec::new();
        let mut raw_replies: Vec<String> = Vec::new();
        for ask in 0..2 {
            let body = self.request_body(&messages, schema_name, schema);
            let reply = match self.post_with_retries(&body, &mut attempts, &mut errors) {
                Ok(r) => self.redact(&r),
                Err(error) => {
                    return Err(QueryFailure { error: self.redact_error(error), attempts, errors, raw_replies });
                }
            };
            raw_replies.push(reply.clone());
            match parse_answer(&reply, expected) {
                Ok(parsed) => return Ok(ChatOutcome { parsed, attempts, reasked: ask == 1, errors, raw_replies }),
                Err(problem) if ask == 0 => {
                    errors.push(format!("invalid answer, re-asked: {problem}"));
                    messages.push(ChatMessage::text("assistant", reply));
                    messages.push(ChatMessage::text(
                        "user",
                        format!("Your previous answer was not valid: {problem}. Answer again with JSON only, following the JSON schema given above."),
                    ));
                }
                Err(problem) => {
                    let error = VlmError::InvalidAnswer { problem, reasked: true };
                    return Err(QueryFailure { error, attempts, errors, raw_replies });
                }
            }
        }
        unreachable!("the loop returns on its second pass")
    }

    /// The chat messages of a query: text, then its images per the configured layout, each
    /// bounded and encoded for the wire ([`OpenAiClient::wire_image`]).
    pub fn query_messages<'q>(&self, query: &'q VlmQuery) -> Result<Vec<ChatMessage<'q>>, VlmError> {
        let label = |i: usize, role| Part::Text(format!("Image {}: {}", i + 1, role_name(role)));
        let mut first = vec![Part::Text(query.prompt.clone())];
        let mut out = Vec::new();
        for (i, img) in query.images.iter().enumerate() {
            let parts = [label(i, img.role), self.wire_image(&img.png_base64)?];
            if i == 0 || self.fields.images == ImageLayout::OneMessage {
                first.extend(parts);
            } else {
                out.push(ChatMessage { role: "user", content: Content::Parts(parts.into()) });
            }
        }
        out.insert(0, ChatMessage { role: "user", content: Content::Parts(first) });
        Ok(out)
    }

    /// A query's PNG as sent: as it is when it fits `image_max_side` and PNG is asked for,
    /// else scaled down (its aspect kept, bilinear: the scale is at most a few times)
    /// and encoded as `image_format`; each distinct PNG once ([`WireCache`]).
    pub fn wire_image<'q>(&self, png_base64: &'q str) -> Result<Part<'q>, VlmError> {
        let bad =
            |what: &str, e: &dyn std::fmt::Display| VlmError::BadQuery(format!("an image of the query: {what}: {e}"));
        // The size from the PNG's header (its first 24 bytes: 32 base64 characters), so that an
        // image sent as it is, or one already encoded, is not decoded.
        let head = base64::engine::general_purpose::STANDARD
            .decode(png_base64.get(..32).unwrap_or(png_base64))
            .map_err(|e| bad("not base64", &e))?;
        let (w, h) = match head.get(..24) {
            Some(b) if b.starts_with(b"\x89PNG\r\n\x1a\n") && &b[12..16] == b"IHDR" => {
                (u32::from_be_bytes([b[16], b[17], b[18], b[19]]), u32::from_be_bytes([b[20], b[21], b[22], b[23]]))
            }
            _ => return Err(bad("not a PNG", &"no PNG signature and IHDR header")),
        };
        let side = self.config.image_max_side.unwrap_or(u32::MAX);
        let fits = w.max(h) <= side;
        if fits && self.config.image_format == WireImageFormat::Png {
            return Ok(Part::png(png_base64));
        }
        let digest: [u8; 32] = {
            use sha2::Digest as _;
            sha2::Sha256::digest(png_base64.as_bytes()).into()
        };
        let slot = self.wire_images.lock().unwrap_or_else(|p| p.into_inner()).slot(digest);
        let encoded = slot.get_or_init(|| {
            let png =
                base64::engine::general_purpose::STANDARD.decode(png_base64).map_err(|e| bad("not base64", &e))?;
            let img = image::load_from_memory_with_format(&png, image::ImageFormat::Png)
                .map_err(|e| bad("not a PNG", &e))?
                .to_rgb8();
            let (nw, nh) = if fits {
                (w, h)
            } else {
                let scale = side as f64 / w.max(h) as f64;
                (((w as f64 * scale).round() as u32).max(1), ((h as f64 * scale).round() as u32).max(1))
            };
            let pixels = if fits {
                img.into_raw()
            } else {
                use fast_image_resize as fr;
                let src = fr::images::ImageRef::new(w, h, img.as_raw(), fr::PixelType::U8x3)
                    .map_err(|e| bad("resizing", &e))?;
                let mut dst = fr::images::Image::new(nw, nh, fr::PixelType::U8x3);
                let options = fr::ResizeOptions::new().resize_alg(fr::ResizeAlg::Convolution(fr::FilterType::Bilinear));
                fr::Resizer::new().resize(&src, &mut dst, &options).map_err(|e| bad("resizing", &e))?;
                dst.into_vec()
            };
            let mut bytes = Vec::new();
            let mime = match self.config.image_format {
                WireImageFormat::Png => {
                    let img = image::RgbImage::from_raw(nw, nh, pixels).ok_or_else(|| bad("resizing", &"size"))?;
                    img.write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png)
                        .map_err(|e| bad("PNG encoding", &e))?;
                    "image/png"
                }
                WireImageFormat::Jpeg => {
                    let (jw, jh) = (u16::try_from(nw), u16::try_from(nh));
                    let (Ok(jw), Ok(jh)) = (jw, jh) else { return Err(bad("JPEG encoding", &"wider than 65535 px")) };
                    jpeg_encoder::Encoder::new(&mut bytes, self.config.jpeg_quality)
                        .encode(&pixels, jw, jh, jpeg_encoder::ColorType::Rgb)
                        .map_err(|e| bad("JPEG encoding", &e))?;
                    "image/jpeg"
                }
            };
            Ok((mime, base64::engine::general_purpose::STANDARD.encode(bytes)))
        });
        let (mime, b64) = encoded.clone()?;
        Ok(Part::Image { mime, base64: std::borrow::Cow::Owned(b64) })
    }
}

/// One part of a user message.
#[derive(Debug, Clone)]
pub enum Part<'a> {
    Text(String),
    /// An image, base64, sent as a `data:<mime>;base64,` URL: the query's own PNG (borrowed)
    /// or its re-encoding for the wire.
    Image {
        mime: &'static str,
        base64: std::borrow::Cow<'a, str>,
    },
}

impl<'a> Part<'a> {
    /// A PNG, as it is.
    pub fn png(base64: &'a str) -> Part<'a> {
        Part::Image { mime: "image/png", base64: std::borrow::Cow::Borrowed(base64) }
    }
}

#[derive(Debug, Clone)]
pub enum Content<'a> {
    Text(String),
    Parts(Vec<Part<'a>>),
}

/// One chat message of a request.
#[derive(Debug, Clone)]
pub struct ChatMessage<'a> {
    pub role: &'static str,
    pub content: Content<'a>,
}

impl<'a> ChatMessage<'a> {
    pub fn text(role: &'static str, text: impl Into<String>) -> Self {
        ChatMessage { role, content: Content::Text(text.into()) }
    }
    fn image_len(&self) -> usize {
        match &self.content {
            Content::Parts(ps) => {
                ps.iter().map(|p| if let Part::Image { base64, .. } = p { base64.len() + 64 } else { 0 }).sum()
            }
            Content::Text(_) => 0,
        }
    }
}

/// serde_json into a byte buffer, behind one object-safe call.
mod erased {
    pub trait Ser {
        fn write(&self, out: &mut Vec<u8>);
    }
    impl<T: serde::Serialize> Ser for T {
        fn write(&self, out: &mut Vec<u8>) {
            serde_json::to_writer(out, self).expect("serialising into memory does not fail");
        }
    }
}

fn is_base64(s: &str) -> bool {
    s.bytes().all(|b| b.is_ascii_alphanumeric() || matches!(b, b'+' | b'/' | b'='))
}

fn write_messages(out: &mut Vec<u8>, messages: &[ChatMessage<'_>]) {
    use erased::Ser;
    out.push(b'[');
    for (i, m) in messages.iter().enumerate() {
        if i > 0 {
            out.push(b',');
        }
        out.extend_from_slice(b"{\"content\":");
        match &m.content {
            Content::Text(t) => t.write(out),
            Content::Parts(parts) => {
                out.push(b'[');
                for (j, p) in parts.iter().enumerate() {
                    if j > 0 {
                        out.push(b',');
                    }
                    match p {
                        Part::Text(t) => {
                            out.extend_from_slice(b"{\"text\":");
                            t.write(out);
                            out.extend_from_slice(b",\"type\":\"text\"}");
                        }
                        Part::Image { mime, base64: b64 } => {
                            out.extend_from_slice(b"{\"image_url\":{\"url\":");
                            if is_base64(b64) {
                                out.extend_from_slice(b"\"data:");
                                out.extend_from_slice(mime.as_bytes());
                                out.extend_from_slice(b";base64,");
                                out.extend_from_slice(b64.as_bytes());
                                out.push(b'"');
                            } else {
                                // Not base64 (a hostile recording): escape it like any string.
                                format!("data:{mime};base64,{b64}").write(out);
                            }
                            out.extend_from_slice(b"},\"type\":\"image_url\"}");
                        }
                    }
                }
                out.push(b']');
            }
        }
        out.extend_from_slice(b",\"role\":");
        m.role.write(out);
        out.push(b'}');
    }
    out.push(b']');
}

/// How an image is named to the model, matching the prompts' wording.
fn role_name(role: dataflow_api::messages::vlm::ImageRole) -> &'static str {
    use dataflow_api::messages::vlm::ImageRole::*;
    match role {
        DirectionRgb => "camera view with the 12 numbered arrows",
        KeypointRgb => "camera view with the numbered candidate points",
        AffordanceRgb => "Affordance RGB",
        ObstacleMapPlus => "Obstacle Map+",
        PlainRgb => "camera view with the numbered candidates",
    }
}

/// The assistant's text from a chat-completions response body.
pub fn reply_content(body: &str) -> Result<String, VlmError> {
    let v: Value = serde_json::from_str(body).map_err(|e| VlmError::BadResponse(format!("body is not JSON ({e})")))?;
    let message = v
        .get("choices")
        .and_then(|c| c.get(0))
        .and_then(|c| c.get("message"))
        .ok_or_else(|| VlmError::BadResponse("no `choices[0].message`".into()))?;
    match message.get("content") {
        Some(Value::String(s)) => Ok(s.clone()),
        // Some servers send content as a list of parts.
        Some(Value::Array(parts)) => {
            Ok(parts.iter().filter_map(|p| p.get("text").and_then(Value::as_str)).collect::<Vec<_>>().join(""))
        }
        // A refusal or an empty message: no JSON, which the re-ask handles.
        Some(Value::Null) | None => Ok(message.get("refusal").and_then(Value::as_str).unwrap_or("").to_string()),
        Some(other) => Err(VlmError::BadResponse(format!("`content` is {other}"))),
    }
}

/// The validation rule of a query.
pub fn expected_of(query: &VlmQuery) -> Expected {
    let allowed = match query.id.kind {
        QueryKind::Direction => query.arrows.iter().map(|a| a.index).collect(),
        _ => query.candidates.iter().map(|c| c.index).collect(),
    };
    Expected { kind: query.id.kind, allowed, count: query.answer_count as usize }
}

/// The answer message of a successful conversation.
pub fn answer_message(query: &VlmQuery, backend: &str, simulated: bool, model: &str, out: ChatOutcome) -> VlmAnswer {
    let mut answer = VlmAnswer {
        id: query.id.clone(),
        backend: backend.to_string(),
        simulated,
        model: model.to_string(),
        raw_replies: out.raw_replies,
        direction: None,
        indices: vec![],
        steps: vec![],
        attempts: out.attempts,
        reasked: out.reasked,
        errors: out.errors,
        failure: None,
    };
    match out.parsed {
        Parsed::Direction(d) => answer.direction = Some(d),
        Parsed::Point(i) => answer.indices = vec![i],
        Parsed::Ranking(r) => answer.indices = r,
        Parsed::Steps(s) => answer.steps = s,
    }
    answer
}

impl VlmBackend for OpenAiClient {
    fn name(&self) -> &'static str {
        "openai"
    }
    fn simulated(&self) -> bool {
        false
    }
    fn model(&self) -> String {
        self.config.model.clone()
    }
    fn ask(&self, query: &VlmQuery, _truth: Option<&StepTruth>) -> Result<VlmAnswer, QueryFailure> {
        for img in &query.images {
            let ok = base64::engine::general_purpose::STANDARD
                .decode(&img.png_base64)
                .map(|b| b.starts_with(b"\x89PNG\r\n\x1a\n"))
                .unwrap_or(false);
            if !ok {
                return Err(QueryFailure::new(VlmError::BadQuery(format!("image {:?} is not base64 PNG", img.role))));
            }
        }
        let name = match query.id.kind {
            QueryKind::Direction => "direction_answer",
            QueryKind::AffordancePoint => "affordance_point_answer",
            QueryKind::Ranking => "ranking_answer",
            QueryKind::Instruction => "instruction_answer",
        };
        let messages = self.query_messages(query).map_err(QueryFailure::new)?;
        let out = self.chat(messages, name, &query.answer_schema, &expected_of(query))?;
        Ok(answer_message(query, "openai", false, &self.config.model, out))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_and_content() {
        assert_eq!(completions_url("http://h:1"), "http://h:1/v1/chat/completions");
        assert_eq!(completions_url("http://h:1/v1/"), "http://h:1/v1/chat/completions");
        assert_eq!(reply_content(r#"{"choices":[{"message":{"content":"hi"}}]}"#).unwrap(), "hi");
        assert_eq!(
            reply_content(r#"{"choices":[{"message":{"content":[{"type":"text","text":"a"},{"text":"b"}]}}]}"#)
                .unwrap(),
            "ab"
        );
        assert!(matches!(reply_content("<html>"), Err(VlmError::BadResponse(_))));
        assert!(matches!(reply_content(r#"{"error":"x"}"#), Err(VlmError::BadResponse(_))));
    }

    #[test]
    fn loopback_hosts() {
        for (url, lo) in [
            ("http://127.0.0.1:8000", true),
            ("http://localhost:11434/v1", true),
            ("http://[::1]:80/", true),
            ("https://api.openai.com", false),
            ("http://10.0.0.2:8000", false),
        ] {
            assert_eq!(is_loopback(url), lo, "{url}");
        }
    }

    #[test]
    fn config_errors_are_typed() {
        let lookup = |_: &str| None;
        let e = OpenAiClient::with_key_lookup(OpenAiConfig::default(), lookup).unwrap_err();
        assert_eq!(e, VlmError::MissingApiKey { var: "OPENAI_API_KEY".into() });
        let bad = OpenAiConfig { temperature: f64::NAN, api_key_env: None, ..Default::default() };
        assert!(matches!(OpenAiClient::with_key_lookup(bad, lookup), Err(VlmError::Config(_))));
        let bad = OpenAiConfig { base_url: "ftp://x".into(), api_key_env: None, ..Default::default() };
        assert!(matches!(OpenAiClient::with_key_lookup(bad, lookup), Err(VlmError::Config(_))));
    }

    #[test]
    fn the_hand_written_request_body_is_the_json_it_should_be() {
        let c =
            OpenAiClient::with_key_lookup(OpenAiConfig { api_key_env: None, ..Default::default() }, |_| None).unwrap();
        let msgs = vec![
            ChatMessage {
                role: "user",
                content: Content::Parts(vec![
                    Part::Text("say \"hi\"\n\u{e9}\u{0}".into()),
                    Part::png("iVBORw0K+/=="),
                    Part::png("not\"base64"),
                ]),
            },
            ChatMessage::text("assistant", "{\"x\": 1}"),
        ];
        let schema = json!({"type": "object"});
        let body: Value = serde_json::from_slice(&c.request_body(&msgs, "n", &schema)).expect("valid JSON");
        let expected = json!({
            "model": "gpt-4o",
            "temperature": 0.5,
            "max_tokens": 1024,
            "messages": [
                {"role": "user", "content": [
                    {"type": "text", "text": "say \"hi\"\n\u{e9}\u{0}"},
                    {"type": "image_url", "image_url": {"url": "data:image/png;base64,iVBORw0K+/=="}},
                    {"type": "image_url", "image_url": {"url": "data:image/png;base64,not\"base64"}}
                ]},
                {"role": "assistant", "content": "{\"x\": 1}"}
            ],
            "response_format": {"type": "json_schema", "json_schema": {"name": "n", "strict": true, "schema": {"type": "object"}}}
        });
        assert_eq!(body, expected);
    }

    #[test]
    fn debug_output_redacts_the_key() {
        let cfg = OpenAiConfig { api_key_env: Some("K".into()), ..Default::default() };
        let c = OpenAiClient::with_key_lookup(cfg, |_| Some("sk-very-secret-123".into())).unwrap();
        let dbg = format!("{c:?}");
        assert!(!dbg.contains("sk-very-secret-123") && dbg.contains("redacted"), "{dbg}");
        assert_eq!(c.redact("echo sk-very-secret-123!"), "echo <redacted>!");
    }
}
