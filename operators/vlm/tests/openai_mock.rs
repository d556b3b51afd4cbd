//! The `openai` backend against a local mock chat-completions server: what the request
//! carries, and what every kind of bad reply leads to (re-ask, retry, or a typed error).

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use base64::Engine as _;
use dataflow_api::messages::vlm::ImageRole;
use dataflow_vlm::answer::AnswerProblem;
use dataflow_vlm::backend::openai::{ImageLayout, OpenAiClient, OpenAiConfig, ResponseFormat};
use dataflow_vlm::backend::{VlmBackend, VlmError};
use dataflow_vlm::bench::{arrows12, candidates, example_task};
use dataflow_vlm::decision::{self, StepContext};
use dataflow_vlm::mock::{MockReply, MockServer, RecordedRequest, synthetic_png};
use dataflow_vlm::prompts::Templates;
use serde_json::{Value, json};

fn ctx() -> StepContext {
    let t = example_task();
    StepContext {
        task: t.task,
        trial: 0,
        step: 0,
        object: t.steps[0].object.clone(),
        sub_instruction: t.steps[0].sub_instruction.clone(),
    }
}

fn client(server: &MockServer, tweak: impl FnOnce(&mut OpenAiConfig)) -> OpenAiClient {
    let mut cfg = OpenAiConfig {
        base_url: server.base_url(),
        model: "test-model".into(),
        api_key_env: Some("TEST_KEY_VAR".into()),
        timeout_ms: 2_000,
        max_retries: 2,
        backoff_ms: 10,
        max_backoff_ms: 50,
        ..Default::default()
    };
    tweak(&mut cfg);
    OpenAiClient::with_key_lookup(cfg, |name| (name == "TEST_KEY_VAR").then(|| "sk-mock-key-0123".to_string()))
        .expect("client builds")
}

fn ranking_query(k: u32) -> dataflow_api::messages::vlm::VlmQuery {
    let rgb = synthetic_png(32, 24, 10);
    let map = synthetic_png(40, 40, 200);
    let imgs = [(ImageRole::AffordanceRgb, rgb.as_slice()), (ImageRole::ObstacleMapPlus, map.as_slice())];
    decision::ranking_query(&ctx(), 1, k, &candidates(1), &imgs, &Templates::default()).unwrap()
}

fn answering(contents: Vec<MockReply>) -> impl Fn(&RecordedRequest, usize) -> MockReply + Send + Sync + 'static {
    move |_, i| {
        contents.get(i).cloned().unwrap_or_else(|| MockReply::status(599, "{\"error\": \"no more scripted replies\"}"))
    }
}

/// Decodes every image data URL of a request into PNGs (and checks they decode as images).
fn images_of(req: &Value) -> Vec<(u32, u32)> {
    let mut out = vec![];
    for m in req["messages"].as_array().unwrap() {
        let Some(parts) = m["content"].as_array() else { continue };
        for p in parts {
            if p["type"] == "image_url" {
                let url = p["image_url"]["url"].as_str().unwrap();
                let (b64, format) = match url.strip_prefix("data:image/jpeg;base64,") {
                    Some(b) => (b, image::ImageFormat::Jpeg),
                    None => (
                        url.strip_prefix("data:image/png;base64,").expect("a PNG or JPEG data URL"),
                        image::ImageFormat::Png,
                    ),
                };
                let bytes = base64::engine::general_purpose::STANDARD.decode(b64).expect("valid base64");
                let img = image::load_from_memory_with_format(&bytes, format).expect("a valid image");
                out.push((img.width(), img.height()));
            }
        }
    }
    out
}

fn prompt_text(req: &Value) -> String {
    req["messages"][0]["content"][0]["text"].as_str().unwrap().to_string()
}

#[test]
fn good_answer_and_what_the_request_carries() {
    let server =
        MockServer::start(answering(vec![MockReply::content(r#"{"reasoning": "front", "ranking": [4, 7, 1]}"#)]))
            .unwrap();
    let c = client(&server, |_| {});
    let q = ranking_query(3);
    let a = c.ask(&q, None).unwrap();
    assert_eq!(a.indices, vec![4, 7, 1]);
    assert_eq!((a.attempts, a.reasked, a.simulated, a.backend.as_str()), (1, false, false, "openai"));
    let reqs = server.requests();
    assert_eq!(reqs.len(), 1);
    let r = &reqs[0];
    assert_eq!((r.method.as_str(), r.path.as_str()), ("POST", "/v1/chat/completions"));
    assert_eq!(r.header("authorization"), Some("Bearer sk-mock-key-0123"));
    let body = r.json();
    assert_eq!(body["model"], "test-model");
    assert_eq!(prompt_text(&body), q.prompt);
    assert!(q.prompt.contains("grasp the dishwasher handle") && q.prompt.contains("Obstacle Map+"));
    // Both images, in one user message, as valid PNG data URLs of the right sizes.
    assert_eq!(body["messages"].as_array().unwrap().len(), 1);
    assert_eq!(images_of(&body), vec![(32, 24), (40, 40)]);
    // The schema, as a strict JSON-schema response format.
    assert_eq!(body["response_format"]["type"], "json_schema");
    assert_eq!(body["response_format"]["json_schema"]["strict"], true);
    assert_eq!(body["response_format"]["json_schema"]["schema"], q.answer_schema);
}

#[test]
fn one_image_per_message_layout() {
    let server =
        MockServer::start(answering(vec![MockReply::content(r#"{"reasoning": "", "ranking": [1, 2, 3]}"#)])).unwrap();
    let c = client(&server, |c| c.images = Some(ImageLayout::MessagePerImage));
    c.ask(&ranking_query(3), None).unwrap();
    let body = server.requests()[0].json();
    let msgs = body["messages"].as_array().unwrap();
    assert_eq!(msgs.len(), 2);
    assert!(msgs.iter().all(|m| m["role"] == "user"));
    assert_eq!(images_of(&json!({"messages": [msgs[0].clone()]})), vec![(32, 24)]);
    assert_eq!(images_of(&json!({"messages": [msgs[1].clone()]})), vec![(40, 40)]);
}

#[test]
fn fenced_json_parses_without_response_format() {
    let reply =
        "Looking at the map, the best are:\n```json\n{\"reasoning\": \"in the fan\", \"ranking\": [3, 2, 9]}\n```";
    let server = MockServer::start(answering(vec![MockReply::content(reply)])).unwrap();
    let c = client(&server, |c| c.response_format = Some(ResponseFormat::None));
    let a = c.ask(&ranking_query(3), None).unwrap();
    assert_eq!(a.indices, vec![3, 2, 9]);
    assert!(server.requests()[0].json().get("response_format").is_none());
    assert_eq!(a.raw_replies, vec![reply.to_string()]);
}

/// Each bad first reply gets exactly one re-ask that names the problem; a good second reply
/// is accepted.
#[test]
fn invalid_answers_are_reasked_once_with_the_reason() {
    let cases: Vec<(&str, &str)> = vec![
        ("{\"ranking\": [1, 2,", "malformed"),
        ("no idea, sorry", "no JSON object"),
        ("{\"ranking\": [1, 2, 99]}", "99 in `ranking` is not one of the allowed numbers"),
        ("{\"ranking\": [1, 2, 2]}", "2 appears more than once"),
        ("{\"ranking\": [1, 2]}", "exactly 3 numbers, it holds 2"),
        ("{\"rank\": [1, 2, 3]}", "no field `ranking`"),
    ];
    for (bad, reason) in cases {
        let server = MockServer::start(answering(vec![
            MockReply::content(bad),
            MockReply::content(r#"{"reasoning": "fixed", "ranking": [5, 6, 7]}"#),
        ]))
        .unwrap();
        let a = client(&server, |_| {}).ask(&ranking_query(3), None).unwrap();
        assert_eq!(a.indices, vec![5, 6, 7], "{bad}");
        assert!(a.reasked && a.attempts == 2, "{bad}");
        assert!(a.errors[0].contains(reason), "{bad}: {:?}", a.errors);
        let reqs = server.requests();
        assert_eq!(reqs.len(), 2);
        let msgs = reqs[1].json()["messages"].as_array().unwrap().clone();
        assert_eq!(msgs.len(), 3);
        assert_eq!(msgs[1]["role"], "assistant");
        assert_eq!(msgs[1]["content"], bad);
        let reask = msgs[2]["content"].as_str().unwrap();
        assert!(reask.contains(reason), "re-ask `{reask}` lacks `{reason}`");
    }
}

#[test]
fn a_second_invalid_answer_is_a_typed_error() {
    let server = MockServer::start(answering(vec![
        MockReply::content("{\"ranking\": [1, 2, 2]}"),
        MockReply::content("{\"ranking\": [1, 2, 40]}"),
    ]))
    .unwrap();
    let f = client(&server, |_| {}).ask(&ranking_query(3), None).unwrap_err();
    let allowed = (0..20).map(|i| i.to_string()).collect::<Vec<_>>().join(", ");
    assert_eq!(
        f.error,
        VlmError::InvalidAnswer {
            problem: AnswerProblem::OutOfRange { field: "ranking", value: 40, allowed },
            reasked: true
        }
    );
    assert_eq!(f.attempts, 2);
    assert_eq!(server.requests().len(), 2, "exactly one re-ask");
}

#[test]
fn http_500_is_retried_then_a_typed_error() {
    let server = MockServer::start(|_, _| MockReply::status(500, "{\"error\": \"boom\"}")).unwrap();
    let f = client(&server, |c| c.max_retries = 2).ask(&ranking_query(3), None).unwrap_err();
    match &f.error {
        VlmError::RetriesExhausted { attempts: 3, last } => {
            assert!(matches!(**last, VlmError::Http { status: 500, .. }))
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(server.requests().len(), 3);
    assert_eq!(f.errors.len(), 2);
}

#[test]
fn http_429_then_success() {
    let server = MockServer::start(answering(vec![
        MockReply::Status {
            status: 429,
            body: "{\"error\": \"slow down\"}".into(),
            headers: vec![("Retry-After".into(), "0".into())],
        },
        MockReply::content(r#"{"reasoning": "", "ranking": [0, 1, 2]}"#),
    ]))
    .unwrap();
    let a = client(&server, |_| {}).ask(&ranking_query(3), None).unwrap();
    assert_eq!(a.indices, vec![0, 1, 2]);
    assert_eq!(a.attempts, 2);
    assert!(a.errors[0].contains("HTTP 429"), "{:?}", a.errors);
    assert!(!a.reasked);
}

#[test]
fn client_errors_are_not_retried() {
    let server = MockServer::start(|_, _| MockReply::status(401, "{\"error\": \"bad key\"}")).unwrap();
    let f = client(&server, |_| {}).ask(&ranking_query(3), None).unwrap_err();
    assert!(matches!(f.error, VlmError::Http { status: 401, .. }), "{:?}", f.error);
    assert_eq!(server.requests().len(), 1);
}

#[test]
fn a_timeout_is_bounded_and_typed() {
    let server = MockServer::start(|_, _| MockReply::content("{}").after(Duration::from_secs(3))).unwrap();
    let c = client(&server, |c| {
        c.timeout_ms = 200;
        c.max_retries = 1;
    });
    let t0 = Instant::now();
    let f = c.ask(&ranking_query(3), None).unwrap_err();
    assert!(t0.elapsed() < Duration::from_millis(2_500), "no hang: {:?}", t0.elapsed());
    match &f.error {
        VlmError::RetriesExhausted { attempts: 2, last } => {
            assert!(matches!(**last, VlmError::Timeout { timeout_ms: 200, .. }), "{last:?}")
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_dropped_connection_and_a_dead_server_are_connection_errors() {
    let server = MockServer::start(|_, _| MockReply::Close).unwrap();
    let f = client(&server, |c| c.max_retries = 1).ask(&ranking_query(3), None).unwrap_err();
    assert!(
        matches!(&f.error, VlmError::RetriesExhausted { last, .. } if matches!(**last, VlmError::Connection { .. })),
        "{:?}",
        f.error
    );
    let url = server.base_url();
    drop(server);
    let c = OpenAiClient::with_key_lookup(
        OpenAiConfig { base_url: url, api_key_env: None, max_retries: 0, ..Default::default() },
        |_| None,
    )
    .unwrap();
    let f = c.ask(&ranking_query(3), None).unwrap_err();
    assert!(
        matches!(&f.error, VlmError::RetriesExhausted { attempts: 1, last } if matches!(**last, VlmError::Connection { .. })),
        "{:?}",
        f.error
    );
}

#[test]
fn a_reply_that_is_not_a_chat_completion_is_a_typed_error() {
    let server = MockServer::start(|_, _| MockReply::status(200, "<html>proxy</html>")).unwrap();
    let f = client(&server, |_| {}).ask(&ranking_query(3), None).unwrap_err();
    assert!(matches!(f.error, VlmError::BadResponse(_)), "{:?}", f.error);
}

#[test]
fn direction_votes_run_in_parallel() {
    let calls = Arc::new(AtomicUsize::new(0));
    let calls2 = calls.clone();
    let server = MockServer::start(move |_, _| {
        calls2.fetch_add(1, Ordering::SeqCst);
        MockReply::content(r#"{"part": "handle", "reasoning": "", "direction": 7}"#).after(Duration::from_millis(300))
    })
    .unwrap();
    let c = client(&server, |_| {});
    let png = synthetic_png(16, 16, 0);
    let qs: Vec<_> = (1..=3)
        .map(|v| decision::direction_query(&ctx(), v, &arrows12(), &png, &Templates::default()).unwrap())
        .collect();
    let t0 = Instant::now();
    let asked = decision::ask_concurrently(&c, qs, None);
    let elapsed = t0.elapsed();
    assert_eq!(asked.iter().map(|a| a.answer.direction).collect::<Vec<_>>(), vec![Some(7); 3]);
    assert_eq!(calls.load(Ordering::SeqCst), 3);
    // Three 300 ms calls in parallel take well under the 900 ms they would take in sequence.
    assert!(elapsed < Duration::from_millis(800), "{elapsed:?}");
    let votes: Vec<u32> = asked.iter().map(|a| a.query.id.vote).collect();
    assert_eq!(votes, vec![1, 2, 3]);
}

#[test]
fn non_png_images_are_refused_before_sending() {
    let server = MockServer::start(|_, _| MockReply::content("{}")).unwrap();
    let mut q = ranking_query(3);
    q.images[0].png_base64 = base64::engine::general_purpose::STANDARD.encode(b"GIF89a....");
    let f = client(&server, |_| {}).ask(&q, None).unwrap_err();
    assert!(matches!(f.error, VlmError::BadQuery(_)));
    assert!(server.requests().is_empty());
}

/// Requests are bounded: a 1280x720 camera image goes as a 1024x576 JPEG by default (a small
/// fraction of its PNG's bytes); with `image_format: png` and no bound it goes as it is, the
/// query's own bytes; the bound and the quality are checked.
#[test]
fn images_are_bounded_and_encoded_for_the_wire() {
    use dataflow_vlm::backend::openai::{Part, WireImageFormat};
    let big = dataflow_vlm::mock::textured_png(1280, 720, 90, 8);
    let b64 = base64::engine::general_purpose::STANDARD.encode(&big);
    let server = MockServer::start(answering(vec![])).unwrap();
    let bounded = client(&server, |_| {});
    let Part::Image { mime, base64 } = bounded.wire_image(&b64).unwrap() else { panic!("an image part") };
    assert_eq!(mime, "image/jpeg");
    let jpeg = base64::engine::general_purpose::STANDARD.decode(base64.as_bytes()).unwrap();
    let img = image::load_from_memory_with_format(&jpeg, image::ImageFormat::Jpeg).unwrap();
    assert_eq!((img.width(), img.height()), (1024, 576));
    assert!(jpeg.len() * 4 < big.len(), "JPEG {} bytes vs PNG {}", jpeg.len(), big.len());
    let as_is = client(&server, |c| {
        c.image_max_side = None;
        c.image_format = WireImageFormat::Png;
    });
    let Part::Image { mime, base64 } = as_is.wire_image(&b64).unwrap() else { panic!("an image part") };
    assert_eq!((mime, base64.as_ref()), ("image/png", b64.as_str()));
    assert!(matches!(base64, std::borrow::Cow::Borrowed(_)), "not copied");
    // A query image that is not a PNG is a bad query, named.
    let e = bounded.wire_image("aGVsbG8=").map(|_| ()).unwrap_err();
    assert!(matches!(e, VlmError::BadQuery(_)) && e.to_string().contains("not a PNG"), "{e}");
    let bad = OpenAiConfig { image_max_side: Some(0), api_key_env: None, ..Default::default() };
    assert!(matches!(OpenAiClient::with_key_lookup(bad, |_| None), Err(VlmError::Config(_))));
    let bad = OpenAiConfig { jpeg_quality: 0, api_key_env: None, ..Default::default() };
    assert!(matches!(OpenAiClient::with_key_lookup(bad, |_| None), Err(VlmError::Config(_))));
}
