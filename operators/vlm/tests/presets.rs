//! Model presets: each preset's request against a mock server that enforces that model family's
//! rules (the ones its real server applies), and a mismatched preset refused by it.
//!
//! * o-series (OpenAI o1 / o3 / o4-mini): `max_tokens` is refused (HTTP 400,
//!   `unsupported_parameter`, "Use 'max_completion_tokens' instead"), and so is a
//!   `temperature` other than 1 (`unsupported_value`).
//! * GPT-4o: `max_tokens` or `max_completion_tokens`, `temperature` in [0, 2].
//! * vLLM: a `response_format` JSON schema (its guided decoding) and `max_tokens`.
//! * Ollama with llama3.2-vision: at most one image per message ("this model only supports one
//!   image while more than one image requested").

use dataflow_api::messages::vlm::ImageRole;
use dataflow_vlm::backend::VlmBackend;
use dataflow_vlm::backend::openai::{ModelPreset, OpenAiClient, OpenAiConfig, TokenLimit};
use dataflow_vlm::bench::{candidates, example_task};
use dataflow_vlm::decision::{self, StepContext};
use dataflow_vlm::mock::{MockReply, MockServer, RecordedRequest, synthetic_png, valid_answers};
use dataflow_vlm::prompts::Templates;
use serde_json::{Value, json};

#[derive(Debug, Clone, Copy, PartialEq)]
enum Family {
    OSeries,
    Gpt4o,
    Vllm,
    Ollama,
}

fn refuse(param: &str, code: &str, message: &str) -> MockReply {
    MockReply::status(
        400,
        &json!({"error": {"message": message, "type": "invalid_request_error", "param": param, "code": code}})
            .to_string(),
    )
}

/// The family's rules on a request body, then a valid answer.
fn enforcing(family: Family) -> impl Fn(&RecordedRequest, usize) -> MockReply + Send + Sync + 'static {
    let answer = valid_answers(std::time::Duration::ZERO);
    move |req, i| {
        let body: Value = req.json();
        let has = |k: &str| body.get(k).is_some();
        match family {
            Family::OSeries => {
                if has("max_tokens") {
                    return refuse(
                        "max_tokens",
                        "unsupported_parameter",
                        "Unsupported parameter: 'max_tokens' is not supported with this model. Use 'max_completion_tokens' instead.",
                    );
                }
                if body.get("temperature").is_some_and(|t| t.as_f64() != Some(1.0)) {
                    return refuse(
                        "temperature",
                        "unsupported_value",
                        "Unsupported value: 'temperature' does not support this value with this model. Only the default (1) value is supported.",
                    );
                }
            }
            Family::Gpt4o => {
                if body.get("temperature").is_some_and(|t| !(0.0..=2.0).contains(&t.as_f64().unwrap_or(-1.0))) {
                    return refuse("temperature", "invalid_value", "temperature out of range");
                }
            }
            Family::Vllm => {
                if body["response_format"]["type"] != "json_schema" || !has("max_tokens") {
                    return refuse(
                        "response_format",
                        "invalid_value",
                        "expected a json_schema response format and max_tokens",
                    );
                }
            }
            Family::Ollama => {
                for m in body["messages"].as_array().into_iter().flatten() {
                    let images =
                        m["content"].as_array().map_or(0, |p| p.iter().filter(|p| p["type"] == "image_url").count());
                    if images > 1 {
                        return MockReply::status(
                            500,
                            r#"{"error":{"message":"this model only supports one image while more than one image requested","type":"api_error"}}"#,
                        );
                    }
                }
            }
        }
        answer(req, i)
    }
}

fn ranking_query() -> dataflow_api::messages::vlm::VlmQuery {
    let t = example_task();
    let ctx = StepContext {
        task: t.task,
        trial: 0,
        step: 0,
        object: t.steps[0].object.clone(),
        sub_instruction: t.steps[0].sub_instruction.clone(),
    };
    let rgb = synthetic_png(32, 24, 10);
    let map = synthetic_png(40, 40, 200);
    let imgs = [(ImageRole::AffordanceRgb, rgb.as_slice()), (ImageRole::ObstacleMapPlus, map.as_slice())];
    decision::ranking_query(&ctx, 1, 3, &candidates(1), &imgs, &Templates::default()).unwrap()
}

fn client(server: &MockServer, preset: ModelPreset) -> OpenAiClient {
    let cfg = OpenAiConfig {
        base_url: server.base_url(),
        model: "m".into(),
        api_key_env: None,
        timeout_ms: 2_000,
        max_retries: 0,
        preset: Some(preset),
        ..Default::default()
    };
    OpenAiClient::with_key_lookup(cfg, |_| None).unwrap()
}

#[test]
fn each_preset_is_accepted_by_its_family_and_sends_its_fields() {
    for (preset, family) in [
        (ModelPreset::Gpt4o, Family::Gpt4o),
        (ModelPreset::OSeries, Family::OSeries),
        (ModelPreset::Vllm, Family::Vllm),
        (ModelPreset::Ollama, Family::Ollama),
    ] {
        let server = MockServer::start(enforcing(family)).unwrap();
        let answer = client(&server, preset).ask(&ranking_query(), None);
        let a = answer.unwrap_or_else(|f| panic!("{preset:?} refused by {family:?}: {}", f.error));
        assert_eq!(a.indices.len(), 3, "{preset:?}");
        let body = server.requests()[0].json();
        let sent = |k: &str| body.get(k).is_some();
        match preset {
            ModelPreset::OSeries => {
                assert!(sent("max_completion_tokens") && !sent("max_tokens") && !sent("temperature"), "{body}");
            }
            _ => assert!(sent("max_tokens") && sent("temperature") && !sent("max_completion_tokens"), "{preset:?}"),
        }
        let messages = body["messages"].as_array().unwrap().len();
        assert_eq!(messages, if preset == ModelPreset::Ollama { 2 } else { 1 }, "{preset:?}");
    }
}

#[test]
fn a_mismatched_preset_is_refused_with_the_servers_reason() {
    let server = MockServer::start(enforcing(Family::OSeries)).unwrap();
    let failure = client(&server, ModelPreset::Gpt4o).ask(&ranking_query(), None).unwrap_err();
    let e = failure.error.to_string();
    assert!(e.contains("400") && e.contains("max_completion_tokens"), "{e}");
    // A field set over the preset wins: GPT-4o's fields with the o-series token field and no
    // temperature are accepted.
    let server = MockServer::start(enforcing(Family::OSeries)).unwrap();
    let cfg = OpenAiConfig {
        base_url: server.base_url(),
        model: "m".into(),
        api_key_env: None,
        timeout_ms: 2_000,
        max_retries: 0,
        preset: Some(ModelPreset::Gpt4o),
        token_limit: Some(TokenLimit::MaxCompletionTokens),
        send_temperature: Some(false),
        ..Default::default()
    };
    let c = OpenAiClient::with_key_lookup(cfg, |_| None).unwrap();
    assert!(c.ask(&ranking_query(), None).is_ok());
    // And the Ollama rule: two images in one message are refused.
    let server = MockServer::start(enforcing(Family::Ollama)).unwrap();
    let failure = client(&server, ModelPreset::Gpt4o).ask(&ranking_query(), None).unwrap_err();
    assert!(failure.error.to_string().contains("only supports one image"), "{}", failure.error);
}
