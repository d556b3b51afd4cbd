//! The API key set in the environment is used (sent to the server) but appears nowhere else:
//! not in any output message (the recording), not in the operator's log, not in any error's
//! text or `Debug`, even when a hostile server echoes it back in its error bodies and replies.
//! Its own test binary, so setting the environment variable races with no other test.

use std::time::Duration;

use dataflow_api::BuiltinOperator;
use dataflow_api::operator::testing::Captured;
use dataflow_vlm::backend::openai::{OpenAiClient, OpenAiConfig};
use dataflow_vlm::bench::drive_decision;
use dataflow_vlm::mock::{MockReply, MockServer, valid_answers};
use dataflow_vlm::operator::{BackendKind, VlmRanker, VlmRankerConfig};

const VAR: &str = "DATAFLOW_VLM_TEST_API_KEY";
const KEY: &str = "sk-test-9f8e7d6c5b4a-DO-NOT-LEAK";

#[test]
fn the_key_is_sent_and_never_leaks() {
    // SAFETY: this test binary has one test; no other thread reads the environment now.
    unsafe { std::env::set_var(VAR, KEY) };
    // A hostile server: it echoes the Authorization header in errors and in replies.
    let server = MockServer::start(|req, i| {
        let auth = req.header("authorization").unwrap_or_default().to_string();
        match i {
            0 => MockReply::status(500, &format!("{{\"error\": \"bad request with {auth}\"}}")),
            1 => MockReply::status(429, &format!("{{\"error\": \"slow down {auth}\"}}")),
            2 => MockReply::content(&format!("your key is {auth}, no JSON here")),
            _ => valid_answers(Duration::ZERO)(req, i),
        }
    })
    .unwrap();
    let openai = OpenAiConfig {
        base_url: server.base_url(),
        model: "m".into(),
        api_key_env: Some(VAR.into()),
        max_retries: 3,
        backoff_ms: 1,
        max_backoff_ms: 5,
        ..Default::default()
    };
    let mut op =
        VlmRanker::new(VlmRankerConfig { backend: BackendKind::Openai, openai: openai.clone(), ..Default::default() })
            .unwrap();
    let mut out = Captured::default();
    drive_decision(&mut op, &mut out, 0, false, true, 4, &dataflow_vlm::mock::synthetic_png(8, 8, 0)).unwrap();

    let mut texts: Vec<String> =
        out.sent.iter().map(|(port, _, body)| format!("{port}: {}", String::from_utf8_lossy(body))).collect();
    texts.extend(op.log_lines.iter().cloned());
    texts.push(format!("{op:?}"));
    // Errors of every kind, Display and Debug: a failing server, a missing key, the client.
    let failing = MockServer::start(|req, _| {
        MockReply::status(401, &format!("{{\"error\": \"{}\"}}", req.header("authorization").unwrap_or_default()))
    })
    .unwrap();
    let client = OpenAiClient::new(OpenAiConfig { base_url: failing.base_url(), ..openai.clone() }).unwrap();
    texts.push(format!("{client:?}"));
    let q = dataflow_vlm::decision::instruction_query("t", 0, "open the dishwasher", &Default::default()).unwrap();
    let f = dataflow_vlm::backend::VlmBackend::ask(&client, &q, None).unwrap_err();
    texts.push(format!("{} / {:?}", f.error, f));
    let dead =
        OpenAiClient::new(OpenAiConfig { base_url: "http://127.0.0.1:9".into(), max_retries: 0, ..openai.clone() })
            .unwrap();
    let f = dataflow_vlm::backend::VlmBackend::ask(&dead, &q, None).unwrap_err();
    texts.push(format!("{} / {:?}", f.error, f));
    let bad_config = VlmRanker::new(VlmRankerConfig {
        backend: BackendKind::Openai,
        openai: OpenAiConfig { temperature: 9.0, ..openai },
        ..Default::default()
    })
    .expect_err("a temperature of 9 is refused");
    texts.push(format!("{bad_config} / {bad_config:?}"));

    // The key was used ...
    assert!(server.requests().iter().all(|r| r.header("authorization") == Some(&format!("Bearer {KEY}"))));
    assert!(failing.requests().iter().all(|r| r.header("authorization") == Some(&format!("Bearer {KEY}"))));
    // ... the server's echoes were recorded (redacted), so the check below is not vacuous ...
    assert!(texts.iter().any(|t| t.contains("Bearer <redacted>")), "the echoes should be there, redacted");
    // ... and it is nowhere in what we publish, log or report.
    for t in &texts {
        assert!(!t.contains(KEY), "the API key leaked into: {t}");
        assert!(!t.contains("9f8e7d6c5b4a"), "part of the API key leaked into: {t}");
    }
}
