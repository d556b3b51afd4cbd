//! The answer cache against a mock server: a hit sends nothing, a changed image is a miss, the
//! replay backend answers from the cache and names what differs, the file never holds the key.

use std::sync::Arc;

use dataflow_api::messages::vlm::ImageRole;
use dataflow_vlm::backend::cache::CachedVlm;
use dataflow_vlm::backend::openai::{OpenAiClient, OpenAiConfig};
use dataflow_vlm::backend::{VlmBackend, VlmError};
use dataflow_vlm::bench::{candidates, example_task};
use dataflow_vlm::decision::{self, StepContext};
use dataflow_vlm::mock::{MockServer, synthetic_png, valid_answers};
use dataflow_vlm::prompts::Templates;

const KEY: &str = "sk-cache-test-secret-42";

fn query(tint: u8, round: u32) -> dataflow_api::messages::vlm::VlmQuery {
    let t = example_task();
    let ctx = StepContext {
        task: t.task,
        trial: 0,
        step: 0,
        object: t.steps[0].object.clone(),
        sub_instruction: t.steps[0].sub_instruction.clone(),
    };
    let rgb = synthetic_png(32, 24, tint);
    let map = synthetic_png(40, 40, 200);
    let imgs = [(ImageRole::AffordanceRgb, rgb.as_slice()), (ImageRole::ObstacleMapPlus, map.as_slice())];
    decision::ranking_query(&ctx, round, 3, &candidates(round), &imgs, &Templates::default()).unwrap()
}

fn config(server: &MockServer) -> OpenAiConfig {
    OpenAiConfig {
        base_url: server.base_url(),
        model: "m".into(),
        api_key_env: Some("K".into()),
        timeout_ms: 2_000,
        max_retries: 0,
        ..Default::default()
    }
}

fn cached(server: &MockServer, path: &std::path::Path) -> CachedVlm {
    let cfg = config(server);
    let client = OpenAiClient::with_key_lookup(cfg.clone(), |_| Some(KEY.into())).unwrap();
    CachedVlm::new(path, Arc::new(client), cfg.model.clone(), cfg.request_parameters()).unwrap()
}

#[test]
fn hits_misses_replay_and_no_key_in_the_file() {
    let dir = std::env::temp_dir().join(format!("vlm-cache-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let path = dir.join("answers.jsonl");
    let server = MockServer::start(valid_answers(std::time::Duration::ZERO)).unwrap();
    let first = cached(&server, &path);
    let a1 = first.ask(&query(10, 1), None).unwrap();
    let a2 = first.ask(&query(10, 2), None).unwrap();
    assert_eq!(server.requests().len(), 2);
    // A new run on the same cache: the same answers, nothing sent.
    let again = cached(&server, &path);
    assert_eq!(again.len(), 2);
    assert_eq!(again.ask(&query(10, 1), None).unwrap(), a1);
    assert_eq!(again.ask(&query(10, 2), None).unwrap(), a2);
    assert_eq!(server.requests().len(), 2, "a hit sends nothing");
    // A changed image is a miss: asked, and stored.
    again.ask(&query(11, 1), None).unwrap();
    assert_eq!(server.requests().len(), 3);
    // The file never holds the key (it is only in the Authorization header).
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(!text.contains(KEY), "the API key reached the cache file");
    assert_eq!(text.lines().count(), 3);
    // Replay from the cache: hits answer with no server; a changed image is named.
    let cfg = config(&server);
    let replay = CachedVlm::replay(&path, cfg.model.clone(), cfg.request_parameters()).unwrap();
    assert_eq!(replay.ask(&query(10, 2), None).unwrap(), a2);
    let e = replay.ask(&query(12, 2), None).unwrap_err().error;
    assert!(matches!(&e, VlmError::ReplayMismatch { field, .. } if field == "images[0]"), "{e}");
    // Other request parameters are named too.
    let warmer = OpenAiConfig { temperature: 0.9, ..cfg.clone() };
    let replay = CachedVlm::replay(&path, cfg.model.clone(), warmer.request_parameters()).unwrap();
    let e = replay.ask(&query(10, 2), None).unwrap_err().error;
    assert!(matches!(&e, VlmError::ReplayMismatch { field, .. } if field == "parameters"), "{e}");
    // A query no entry has.
    let e = CachedVlm::replay(&path, cfg.model.clone(), cfg.request_parameters()).unwrap().ask(&query(10, 4), None);
    assert!(matches!(e.unwrap_err().error, VlmError::ReplayMissing(_)));
    // A damaged line is an error naming it, not skipped.
    std::fs::write(&path, format!("{text}{{not json\n")).unwrap();
    let e = CachedVlm::replay(&path, cfg.model.clone(), cfg.request_parameters()).unwrap_err();
    assert!(e.to_string().contains(":4: not a cache entry"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}
