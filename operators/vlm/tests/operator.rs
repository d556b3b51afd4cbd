//! The `vlm-ranker` operator: a whole decision with the simulated VLM, reproducibility, replay,
//! the no-direction path, failures, concurrency accounting and bad input.

use std::sync::Arc;
use std::time::Duration;

use dataflow_api::message::{Encode, Message};
use dataflow_api::messages::planning::CandidateRanking;
use dataflow_api::messages::sensor::{EncodedImage, ImageFormat};
use dataflow_api::messages::sim::Task;
use dataflow_api::messages::vlm::{
    DecisionSummary, DirectionDecision, DirectionOutcome, DirectionRequest, ParsedInstruction, PointChoice, QueryKind,
    Ranking, RankingRequest, VlmAnswer, VlmQuery,
};
use dataflow_api::operator::testing::{Captured, received};
use dataflow_api::{BuiltinOperator, Context, Flow, Operator, Registry};
use dataflow_vlm::backend::openai::OpenAiConfig;
use dataflow_vlm::backend::replay::ReplayVlm;
use dataflow_vlm::backend::simulated::SimulatedVlmParams;
use dataflow_vlm::bench::{arrows12, candidates, drive_decision, example_task};
use dataflow_vlm::mock::{MockReply, MockServer, synthetic_png, valid_answers};
use dataflow_vlm::operator::{BackendKind, RankingRequestKind, VlmRanker, VlmRankerConfig};
use serde_json::json;

fn png() -> Vec<u8> {
    synthetic_png(24, 16, 40)
}

fn run_simulated(seed: u64, params: SimulatedVlmParams) -> (VlmRanker, Captured) {
    let mut op = VlmRanker::new(VlmRankerConfig { simulated: params, ..Default::default() }).unwrap();
    let mut out = Captured::default();
    drive_decision(&mut op, &mut out, seed, true, true, 4, &png()).unwrap();
    (op, out)
}

#[test]
fn a_whole_simulated_decision() {
    let (op, out) = run_simulated(11, SimulatedVlmParams::default());
    let answers = out.decoded::<VlmAnswer>("answers");
    let queries = out.decoded::<VlmQuery>("queries");
    assert_eq!(queries.len(), 3 + 1 + 4);
    assert_eq!(answers.len(), 8);
    assert!(answers.iter().all(|a| a.simulated && a.backend == "simulated" && a.model == "simulated-vlm"));
    assert_eq!(answers.iter().filter(|a| a.id.kind == QueryKind::Direction).count(), 3);
    // Every query carries its images.
    assert!(queries.iter().all(|q| !q.images.is_empty()));
    assert_eq!(
        queries.iter().filter(|q| q.id.kind == QueryKind::Ranking).map(|q| q.images.len()).collect::<Vec<_>>(),
        vec![2; 4]
    );
    let dir = &out.decoded::<DirectionDecision>("direction")[0];
    assert!(dir.simulated && dir.votes.len() == 3);
    let point = &out.decoded::<PointChoice>("affordance_point")[0];
    assert!(point.index.is_some() && point.point_in_world.is_some());
    let rankings = out.decoded::<Ranking>("ranking");
    assert_eq!(rankings.iter().map(|r| r.indices.len()).collect::<Vec<_>>(), vec![3, 3, 3, 5]);
    let cr = out.decoded::<CandidateRanking>("candidate_ranking");
    assert_eq!(cr.len(), 4);
    assert!(cr.iter().all(|c| c.optimisation == 1 && c.backend.as_deref() == Some("simulated")));
    // Labels are the sampler's (1..=20).
    assert!(cr.iter().flat_map(|c| c.ranked.iter()).all(|i| (1..=20).contains(i)));
    let summary = &out.decoded::<DecisionSummary>("decisions")[0];
    assert_eq!((summary.calls_total, summary.calls_on_critical_path), (8, 5));
    assert!(summary.simulated);
    assert!(op.log_lines.iter().any(|l| l.contains("SIMULATED")), "{:?}", op.log_lines);
}

#[test]
fn simulated_answers_are_reproducible_for_a_seed() {
    let (_, a) = run_simulated(5, SimulatedVlmParams::default());
    let (_, b) = run_simulated(5, SimulatedVlmParams::default());
    assert_eq!(a.sent, b.sent, "same seed, same bytes");
    let rankings = |c: &Captured| c.decoded::<Ranking>("ranking").into_iter().map(|r| r.indices).collect::<Vec<_>>();
    let differs = (6..12).any(|seed| rankings(&run_simulated(seed, SimulatedVlmParams::default()).1) != rankings(&a));
    assert!(differs, "other seeds give other answers");
}

#[test]
fn a_recorded_decision_replays_to_identical_outputs() {
    let (_, recorded) = run_simulated(21, SimulatedVlmParams::default());
    let frames: Vec<(u16, &[u8])> = recorded.sent.iter().map(|(_, k, b)| (*k, b.as_slice())).collect();
    let replay = ReplayVlm::from_frames(frames).unwrap();
    assert_eq!(replay.len(), 8);
    let mut op = VlmRanker::with_backend(
        VlmRankerConfig { backend: BackendKind::Replay, ..Default::default() },
        Arc::new(replay),
    )
    .unwrap();
    let mut out = Captured::default();
    // No ground truth is needed to replay.
    drive_decision(&mut op, &mut out, 999, false, true, 4, &png()).unwrap();
    assert_eq!(out.sent, recorded.sent, "every output byte-identical");
}

#[test]
fn replay_refuses_a_changed_query() {
    let (_, recorded) = run_simulated(21, SimulatedVlmParams::default());
    let frames: Vec<(u16, &[u8])> = recorded.sent.iter().map(|(_, k, b)| (*k, b.as_slice())).collect();
    let mut op =
        VlmRanker::with_backend(VlmRankerConfig::default(), Arc::new(ReplayVlm::from_frames(frames).unwrap())).unwrap();
    let mut out = Captured::default();
    // Other images than recorded: every answer fails with a mismatch naming the field.
    drive_decision(&mut op, &mut out, 1, false, true, 4, &synthetic_png(24, 16, 41)).unwrap();
    let answers = out.decoded::<VlmAnswer>("answers");
    assert!(
        answers
            .iter()
            .all(|a| a.failure.as_deref().is_some_and(|f| f.contains("differs from the recorded one in `images`"))),
        "{answers:?}"
    );
}

#[test]
fn uncertain_majority_skips_the_trial() {
    let params = SimulatedVlmParams { direction_uncertain_rate: 1.0, direction_error_rate: 0.0, ..Default::default() };
    let mut op = VlmRanker::new(VlmRankerConfig { simulated: params, ..Default::default() }).unwrap();
    let mut out = Captured::default();
    drive_decision(&mut op, &mut out, 3, true, true, 0, &png()).unwrap();
    let dir = &out.decoded::<DirectionDecision>("direction")[0];
    assert_eq!(dir.votes, vec![Some(-1); 3]);
    assert_eq!((dir.outcome, dir.arrow, dir.skip_trial), (DirectionOutcome::Uncertain, None, true));
    let summary = &out.decoded::<DecisionSummary>("decisions")[0];
    assert!(summary.skipped.as_deref().is_some_and(|s| s.contains("-1") && s.contains("skipped")), "{summary:?}");
    assert!(op.log_lines.iter().any(|l| l.contains("no direction")));
    // The point was chosen, but carries the skip so that the sampler does not optimise.
    let point = &out.decoded::<PointChoice>("affordance_point")[0];
    assert!(
        point.index.is_some() && point.failure.as_deref().is_some_and(|f| f.contains("trial is skipped")),
        "{point:?}"
    );
}

fn openai_config(server: &MockServer) -> VlmRankerConfig {
    VlmRankerConfig {
        backend: BackendKind::Openai,
        openai: OpenAiConfig {
            base_url: server.base_url(),
            api_key_env: None,
            model: "m".into(),
            max_retries: 1,
            backoff_ms: 5,
            max_backoff_ms: 10,
            timeout_ms: 3000,
            ..Default::default()
        },
        ..Default::default()
    }
}

#[test]
fn all_different_votes_have_no_majority() {
    // Direction votes answer 1, 2, 3 by request order; the point query answers validly.
    let counter = std::sync::atomic::AtomicI64::new(0);
    let server = MockServer::start(move |req, _| {
        let body = req.json();
        if body["response_format"]["json_schema"]["name"] == "direction_answer" {
            let v = counter.fetch_add(1, std::sync::atomic::Ordering::SeqCst) + 1;
            MockReply::content(&json!({"part": "handle", "reasoning": "", "direction": v}).to_string())
        } else {
            valid_answers(Duration::ZERO)(req, 0)
        }
    })
    .unwrap();
    let mut op = VlmRanker::new(openai_config(&server)).unwrap();
    let mut out = Captured::default();
    drive_decision(&mut op, &mut out, 0, false, true, 0, &png()).unwrap();
    let dir = &out.decoded::<DirectionDecision>("direction")[0];
    let mut votes: Vec<i32> = dir.votes.iter().map(|v| v.unwrap()).collect();
    votes.sort();
    assert_eq!(votes, vec![1, 2, 3]);
    assert_eq!((dir.outcome, dir.skip_trial), (DirectionOutcome::NoMajority, true));
    assert!(out.decoded::<DecisionSummary>("decisions")[0].skipped.as_deref().unwrap().contains("no majority"));
}

#[test]
fn openai_decision_counts_five_calls_on_the_critical_path() {
    let server = MockServer::start(valid_answers(Duration::from_millis(20))).unwrap();
    let mut op = VlmRanker::new(openai_config(&server)).unwrap();
    let mut out = Captured::default();
    drive_decision(&mut op, &mut out, 0, false, true, 4, &png()).unwrap();
    let s = &out.decoded::<DecisionSummary>("decisions")[0];
    assert_eq!((s.calls_total, s.calls_on_critical_path, s.simulated, s.backend.as_str()), (8, 5, false, "openai"));
    assert_eq!(s.direction.as_ref().unwrap().arrow, Some(1));
    assert_eq!(server.requests().len(), 8);
}

#[test]
fn a_failed_ranking_is_reported_not_crashed() {
    // Rankings get HTTP 500 forever; direction and point answer.
    let server = MockServer::start(|req, i| {
        if req.json()["response_format"]["json_schema"]["name"] == "ranking_answer" {
            MockReply::status(500, "{}")
        } else {
            valid_answers(Duration::ZERO)(req, i)
        }
    })
    .unwrap();
    let mut op = VlmRanker::new(openai_config(&server)).unwrap();
    let mut out = Captured::default();
    drive_decision(&mut op, &mut out, 0, false, true, 1, &png()).unwrap();
    let r = &out.decoded::<Ranking>("ranking")[0];
    assert!(r.indices.is_empty() && r.failure.as_deref().unwrap().contains("HTTP 500"), "{r:?}");
    assert!(out.decoded::<CandidateRanking>("candidate_ranking")[0].ranked.is_empty());
    let s = &out.decoded::<DecisionSummary>("decisions")[0];
    assert!(s.skipped.as_deref().unwrap().contains("ranking of round 1 failed"));
    assert_eq!(s.calls_total, 4 + 2, "3 votes + point + a ranking tried twice");
}

fn body<M: Encode>(m: &M) -> Vec<u8> {
    m.encode_body().unwrap().to_vec()
}

/// Starts an operator with our own RankingRequest input and feeds it the task and truth.
fn started(config: VlmRankerConfig) -> (VlmRanker, Captured) {
    let mut op = VlmRanker::new(config).unwrap();
    let mut out = Captured::default();
    {
        let mut ctx = Context::new("vlm", 1, &mut out);
        op.on_start(&mut ctx).unwrap();
        let task = body(&example_task());
        op.on_input(received("task", &Task::KIND, &task), &mut ctx).unwrap();
        let truth = body(&dataflow_vlm::bench::example_truth());
        op.on_input(received("ground_truth", &dataflow_api::messages::sim::GroundTruth::KIND, &truth), &mut ctx)
            .unwrap();
    }
    (op, out)
}

#[test]
fn bad_input_is_a_typed_error_naming_the_cause() {
    let rr = VlmRankerConfig { ranking_input: RankingRequestKind::RankingRequest, ..Default::default() };
    let img = body(&EncodedImage { format: ImageFormat::Png, data: png() });
    type Input = (&'static str, &'static dataflow_api::KindInfo, Vec<u8>);
    let cases: Vec<(&str, Vec<Input>, &str)> = vec![
        (
            "duplicate candidate",
            vec![
                ("affordance_rgb", &EncodedImage::KIND, img.clone()),
                ("obstacle_map", &EncodedImage::KIND, img.clone()),
                (
                    "ranking_request",
                    &RankingRequest::KIND,
                    body(&RankingRequest {
                        step: 0,
                        round: 1,
                        final_round: false,
                        k: 3,
                        candidates: {
                            let mut c = candidates(1);
                            c[1].index = 0;
                            c
                        },
                    }),
                ),
            ],
            "appears twice",
        ),
        (
            "NaN candidate",
            vec![
                ("affordance_rgb", &EncodedImage::KIND, img.clone()),
                ("obstacle_map", &EncodedImage::KIND, img.clone()),
                (
                    "ranking_request",
                    &RankingRequest::KIND,
                    body(&RankingRequest {
                        step: 0,
                        round: 1,
                        final_round: false,
                        k: 3,
                        candidates: {
                            let mut c = candidates(1);
                            c[4].x = f64::NAN;
                            c
                        },
                    }),
                ),
            ],
            "expected f64",
        ),
        (
            "k too large",
            vec![
                ("affordance_rgb", &EncodedImage::KIND, img.clone()),
                ("obstacle_map", &EncodedImage::KIND, img.clone()),
                (
                    "ranking_request",
                    &RankingRequest::KIND,
                    body(&RankingRequest { step: 0, round: 1, final_round: false, k: 30, candidates: candidates(1) }),
                ),
            ],
            "top 30 of 20",
        ),
        (
            "unknown step",
            vec![(
                "ranking_request",
                &RankingRequest::KIND,
                body(&RankingRequest { step: 4, round: 1, final_round: false, k: 3, candidates: candidates(1) }),
            )],
            "step 4",
        ),
        (
            "not a PNG",
            vec![
                ("direction_request", &DirectionRequest::KIND, body(&DirectionRequest { step: 0, arrows: arrows12() })),
                (
                    "direction_image",
                    &EncodedImage::KIND,
                    body(&EncodedImage { format: ImageFormat::Png, data: b"garbage".to_vec() }),
                ),
                (
                    "point_request",
                    &dataflow_api::messages::vlm::PointRequest::KIND,
                    body(&dataflow_api::messages::vlm::PointRequest {
                        step: 0,
                        keypoints: dataflow_vlm::bench::keypoints(),
                    }),
                ),
                ("keypoint_image", &EncodedImage::KIND, img.clone()),
            ],
            "not a PNG",
        ),
        (
            "a JPEG",
            vec![(
                "direction_image",
                &EncodedImage::KIND,
                body(&EncodedImage { format: ImageFormat::Jpeg, data: vec![1, 2] }),
            )],
            "got jpeg",
        ),
        (
            "malformed JSON",
            vec![("ranking_request", &RankingRequest::KIND, b"{\"step\": ".to_vec())],
            "ranking_request",
        ),
        (
            "repeated arrow",
            vec![
                (
                    "direction_request",
                    &DirectionRequest::KIND,
                    body(&DirectionRequest {
                        step: 0,
                        arrows: {
                            let mut a = arrows12();
                            a[2].index = 2;
                            a
                        },
                    }),
                ),
                ("direction_image", &EncodedImage::KIND, img.clone()),
                (
                    "point_request",
                    &dataflow_api::messages::vlm::PointRequest::KIND,
                    body(&dataflow_api::messages::vlm::PointRequest {
                        step: 0,
                        keypoints: dataflow_vlm::bench::keypoints(),
                    }),
                ),
                ("keypoint_image", &EncodedImage::KIND, img.clone()),
            ],
            "repeated",
        ),
    ];
    for (name, inputs, expected) in cases {
        let (mut op, mut out) = started(rr.clone());
        let mut ctx = Context::new("vlm", 1, &mut out);
        let mut error = None;
        for (port, kind, bytes) in &inputs {
            if let Err(e) = op.on_input(received(port, kind, bytes), &mut ctx) {
                error = Some(e.to_string());
                break;
            }
        }
        let e = error.unwrap_or_else(|| panic!("{name}: no error"));
        assert!(e.contains(expected), "{name}: `{e}` lacks `{expected}`");
    }
}

#[test]
fn the_ranker_is_a_server_in_the_cycle() {
    let (mut op, mut out) = started(VlmRankerConfig::default());
    let mut ctx = Context::new("vlm", 1, &mut out);
    assert_eq!(op.on_upstream_closed(&mut ctx).unwrap(), Flow::Continue);
}

#[test]
fn ports_follow_the_config_and_the_descriptor_is_registered() {
    let mut reg = Registry::new();
    dataflow_vlm::register(&mut reg);
    let d = reg.get("vlm-ranker").unwrap();
    let ports = (d.ports)(&serde_json::Value::Null).unwrap();
    let names = |v: &[dataflow_api::PortSpec]| v.iter().map(|p| p.name.clone()).collect::<Vec<_>>();
    assert_eq!(
        names(&ports.inputs),
        [
            "task",
            "ground_truth",
            "direction_request",
            "direction_image",
            "point_request",
            "keypoint_image",
            "candidate_set",
            "affordance_rgb",
            "obstacle_map"
        ]
    );
    assert_eq!(
        names(&ports.outputs),
        ["steps", "queries", "answers", "direction", "affordance_point", "ranking", "candidate_ranking", "decisions"]
    );
    let pivot = (d.ports)(&json!({"backend": "openai", "ranking_images": ["plain_rgb"], "queries": {"direction": false, "affordance_point": false}})).unwrap();
    assert_eq!(
        names(&pivot.inputs),
        ["task", "ground_truth", "candidate_set", "ranking_rgb", "camera_info"],
        "ground truth is a port of every backend, read only by the simulated one"
    );
    assert!((d.ports)(&json!({"backend": "gpt"})).is_err());
    assert!((d.ports)(&json!({"simulated": {"direction_eror_rate": 0.1}})).is_err(), "typos are errors");
    assert!((d.ports)(&json!({"ranking_images": ["keypoint_rgb"]})).is_err());
    assert!((d.build)(&json!({"direction_votes": 0})).is_err());
    assert!((d.build)(&serde_json::Value::Null).is_ok());
    // A missing `config:` is an empty mapping: the same ports, kinds included, as the defaults'.
    assert_eq!((d.ports)(&json!({})).unwrap(), ports);
    assert_eq!(ports, <VlmRanker as BuiltinOperator>::ports(&VlmRankerConfig::default()));
    assert_eq!(
        ports.outputs.iter().map(|p| p.kind.map(|k| k.id)).collect::<Vec<_>>(),
        [
            ParsedInstruction::KIND.id,
            VlmQuery::KIND.id,
            VlmAnswer::KIND.id,
            DirectionDecision::KIND.id,
            PointChoice::KIND.id,
            Ranking::KIND.id,
            CandidateRanking::KIND.id,
            DecisionSummary::KIND.id
        ]
        .map(Some)
    );
}

/// Every rule of the config, as `dataflow check` reports it: by the path of the field at fault.
#[test]
fn each_config_error_names_its_field() {
    let d = dataflow_api::OperatorDescriptor::of::<VlmRanker>();
    let openai = |settings: serde_json::Value| json!({"backend": "openai", "openai": settings});
    let cases: Vec<(serde_json::Value, &str)> = vec![
        (json!({"backend": "gpt"}), "backend"),
        (json!({"direction_votes": -1}), "direction_votes"),
        (json!({"simulated": {"direction_error_rate": 1.5}}), "simulated.direction_error_rate"),
        (json!({"simulated": {"direction_neighbour_share": -0.1}}), "simulated.direction_neighbour_share"),
        (json!({"simulated": {"direction_uncertain_rate": 2.0}}), "simulated.direction_uncertain_rate"),
        (
            json!({"simulated": {"direction_error_rate": 0.6, "direction_uncertain_rate": 0.6}}),
            "simulated.direction_uncertain_rate",
        ),
        (json!({"simulated": {"point_error_rate": 1.01}}), "simulated.point_error_rate"),
        (json!({"simulated": {"semantic_angle_noise_deg": -1.0}}), "simulated.semantic_angle_noise_deg"),
        (json!({"simulated": {"distance_log_noise": -0.5}}), "simulated.distance_log_noise"),
        (json!({"simulated": {"preferred_distance_m": 0.0}}), "simulated.preferred_distance_m"),
        (json!({"simulated": {"angle_tolerance_deg": 0.0}}), "simulated.angle_tolerance_deg"),
        (json!({"simulated": {"distance_tolerance_m": -1.0}}), "simulated.distance_tolerance_m"),
        (openai(json!({"model": ""})), "openai.model"),
        (openai(json!({"model": "  "})), "openai.model"),
        (openai(json!({"temperature": 2.5})), "openai.temperature"),
        (openai(json!({"timeout_ms": 0})), "openai.timeout_ms"),
        (openai(json!({"base_url": ""})), "openai.base_url"),
        (openai(json!({"base_url": "ftp://example.org"})), "openai.base_url"),
        (openai(json!({"api_key_env": ""})), "openai.api_key_env"),
        (openai(json!({"max_tokens": -1})), "openai.max_tokens"),
        // The instruction parser uses the `openai` server and model too.
        (json!({"instruction_parser": "openai", "openai": {"model": ""}}), "openai.model"),
        (json!({"backend": "replay"}), "replay.recording"),
        (json!({"direction_votes": 0}), "direction_votes"),
        (json!({"ranking_images": []}), "ranking_images"),
        (json!({"ranking_images": ["affordance_rgb", "keypoint_rgb"]}), "ranking_images[1]"),
        (json!({"ranking_images": ["plain_rgb", "obstacle_map_plus", "plain_rgb"]}), "ranking_images[2]"),
        (json!({"queries": {"direction": false, "affordance_point": false, "ranking": false}}), "queries"),
    ];
    for (config, path) in cases {
        let e = (d.ports)(&config).expect_err(&format!("{config} is refused"));
        assert_eq!(e.path, path, "{config}: {e}");
        assert_eq!((d.build)(&config).err().map(|e| e.path), Some(path.to_string()), "{config}");
    }
    // What only construction can tell: the prompt templates named by the config.
    let missing = json!({"prompt_dir": "/nonexistent/prompts"});
    assert!((d.ports)(&missing).is_ok());
    let e = (d.build)(&missing).err().expect("a missing prompt directory is refused");
    assert!(e.path == "prompt_dir" && e.message.contains("/nonexistent/prompts"), "{e}");
    // Settings that are not used are not checked: unused `openai` settings, ranking images
    // without the ranking query.
    for unused in [
        json!({"openai": {"model": "", "base_url": ""}}),
        json!({"queries": {"ranking": false}, "ranking_images": []}),
        json!({"backend": "replay", "replay": {"recording": "r.mcap"}}),
    ] {
        assert!((d.build)(&unused).is_ok(), "{unused}");
    }
}

#[test]
fn missing_api_key_fails_at_start_with_the_variable_name() {
    let cfg = VlmRankerConfig {
        backend: BackendKind::Openai,
        openai: OpenAiConfig { api_key_env: Some("DATAFLOW_VLM_SURELY_UNSET_KEY_VAR".into()), ..Default::default() },
        ..Default::default()
    };
    // The key is the environment's, not the config's: `dataflow check` (which builds the node)
    // passes without it, and the node fails when it starts.
    let d = dataflow_api::OperatorDescriptor::of::<VlmRanker>();
    assert!((d.build)(&serde_json::to_value(&cfg).unwrap()).is_ok());
    let mut op = VlmRanker::new(cfg).unwrap();
    let mut out = Captured::default();
    let e = op.on_start(&mut Context::new("vlm", 0, &mut out)).unwrap_err().to_string();
    assert!(e.contains("DATAFLOW_VLM_SURELY_UNSET_KEY_VAR"), "{e}");
}

#[test]
fn replay_needs_exactly_one_source_and_reads_a_recording_itself() {
    use dataflow_api::Validate;
    let cfg = |recording: Option<&str>, cache: Option<&str>| VlmRankerConfig {
        backend: BackendKind::Replay,
        replay: dataflow_vlm::operator::ReplayConfig {
            recording: recording.map(Into::into),
            cache: cache.map(Into::into),
        },
        ..Default::default()
    };
    assert!(cfg(None, None).validate().unwrap_err().to_string().contains("replay.recording"));
    assert!(cfg(Some("a.mcap"), Some("c.jsonl")).validate().unwrap_err().to_string().contains("not both"));
    // A missing file is named when the node starts.
    let mut op = VlmRanker::new(cfg(Some("no-such.mcap"), None)).unwrap();
    let mut out = Captured::default();
    let e = op.on_start(&mut Context::new("vlm", 0, &mut out)).unwrap_err().to_string();
    assert!(e.contains("no-such.mcap"), "{e}");
    // A reference recording's answers load (its 8 queries per step).
    let rec = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../recordings/open_cabinet_t0_320x180.mcap");
    let mut op = VlmRanker::new(cfg(Some(rec.to_str().unwrap()), None)).unwrap();
    op.on_start(&mut Context::new("vlm", 0, &mut out)).unwrap();
}

/// Over many seeds, the 3-vote majority is right as often as the per-vote rates predict:
/// P(>= 2 of 3 right) with p = 1 - error - uncertain = 0.8 is 0.896.
#[test]
fn the_majority_over_seeds_matches_the_vote_model() {
    let n = 600;
    let mut right = 0;
    for seed in 0..n {
        let mut op = VlmRanker::new(VlmRankerConfig::default()).unwrap();
        let mut out = Captured::default();
        drive_decision(&mut op, &mut out, seed, true, true, 0, &png()).unwrap();
        // The example truth's approach yaw is pi: arrow 7.
        if out.decoded::<DirectionDecision>("direction")[0].arrow == Some(7) {
            right += 1;
        }
    }
    let p = right as f64 / n as f64;
    let tol = 4.5 * (0.896f64 * 0.104 / n as f64).sqrt();
    assert!((p - 0.896).abs() < tol, "majority right in {p} of decisions");
}

/// PIVOT(I): candidates of a CandidateSet drawn on the plain RGB count as visible only where
/// they project into the camera image (from `camera_info`).
#[test]
fn rgb_only_candidates_are_visible_where_they_project_into_the_image() {
    use dataflow_api::messages::planning::{CandidateSet, PromptImages};
    use dataflow_api::messages::sensor::{CameraInfo, Pose3};
    let cfg = VlmRankerConfig {
        ranking_images: vec![dataflow_api::messages::vlm::ImageRole::PlainRgb],
        ..Default::default()
    };
    let (mut op, mut out) = started(cfg);
    // Camera 1.2 m up at the origin, looking along world +x (optical z), image 64 x 48.
    let r = [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]];
    let camera = CameraInfo {
        width: 64,
        height: 48,
        fx: 40.0,
        fy: 40.0,
        cx: 32.0,
        cy: 24.0,
        depth_min: 0.1,
        depth_max: 10.0,
        base_from_camera: Pose3::from_rotation_matrix(r, [0.0, 0.0, 1.2]),
        world_from_base: Pose3::IDENTITY,
    };
    let mut set = dataflow_vlm::bench::candidate_set(1, 4);
    set.images = PromptImages::Rgb;
    set.candidates[0].x = 3.0; // in front, on the floor: in the image
    set.candidates[0].y = 0.0;
    set.candidates[1].x = -2.0; // behind the camera
    set.candidates[2].x = 3.0; // far to the side: outside the image
    set.candidates[2].y = 30.0;
    let img = body(&EncodedImage { format: ImageFormat::Png, data: png() });
    {
        let mut ctx = Context::new("vlm", 1, &mut out);
        op.on_input(received("candidate_set", &CandidateSet::KIND, &body(&set)), &mut ctx).unwrap();
        op.on_input(received("ranking_rgb", &EncodedImage::KIND, &img), &mut ctx).unwrap();
    }
    assert!(out.decoded::<Ranking>("ranking").is_empty(), "waits for the camera info");
    let mut ctx = Context::new("vlm", 1, &mut out);
    op.on_input(received("camera_info", &CameraInfo::KIND, &body(&camera)), &mut ctx).unwrap();
    let q = out.decoded::<VlmQuery>("queries").into_iter().find(|q| q.id.kind == QueryKind::Ranking).unwrap();
    assert_eq!(q.images.len(), 1);
    assert!(q.prompt.contains("camera view"), "the RGB-only prompt");
    let vis = |label: u32| !q.candidates.iter().find(|c| c.index == label).unwrap().visible_in.is_empty();
    assert!(vis(set.candidates[0].index));
    assert!(!vis(set.candidates[1].index));
    assert!(!vis(set.candidates[2].index));
    assert_eq!(out.decoded::<CandidateRanking>("candidate_ranking")[0].ranked.len(), 3);
}

#[test]
fn the_openai_instruction_parser_decomposes_the_instruction() {
    let server = MockServer::start(|_, _| {
        MockReply::content(r#"{"steps": [{"object": "mug", "sub_instruction": "pick up the mug."}, {"object": "shelf", "sub_instruction": "put the mug on the shelf."}]}"#)
    })
    .unwrap();
    let mut cfg = openai_config(&server);
    cfg.backend = BackendKind::Simulated;
    cfg.instruction_parser = dataflow_vlm::instruction::InstructionParser::Openai;
    let mut op = VlmRanker::new(cfg).unwrap();
    let mut out = Captured::default();
    let mut ctx = Context::new("vlm", 1, &mut out);
    op.on_start(&mut ctx).unwrap();
    let mut task = example_task();
    task.instruction = "put the mug on the shelf".into();
    op.on_input(received("task", &Task::KIND, &body(&task)), &mut ctx).unwrap();
    let parsed = &out.decoded::<dataflow_api::messages::vlm::ParsedInstruction>("steps")[0];
    assert_eq!(parsed.backend, "openai");
    assert_eq!(
        parsed.steps.iter().map(|s| (s.object.as_str(), s.sub_instruction.as_str())).collect::<Vec<_>>(),
        [("mug", "pick up the mug."), ("shelf", "put the mug on the shelf.")]
    );
    let q = &out.decoded::<VlmQuery>("queries")[0];
    assert_eq!(q.id.kind, QueryKind::Instruction);
    assert!(
        q.prompt.contains("put the mug on the shelf")
            && server.requests()[0].json()["messages"][0]["content"][0]["text"] == q.prompt
    );
    assert_eq!(out.decoded::<VlmAnswer>("answers")[0].steps.len(), 2);
}

#[test]
fn a_repeated_request_for_a_decided_step_gets_the_same_decision() {
    let (mut op, mut out) = run_simulated(4, SimulatedVlmParams::default());
    let asked_before = out.decoded::<VlmQuery>("queries").len();
    let img = body(&EncodedImage { format: ImageFormat::Png, data: png() });
    let mut ctx = Context::new("vlm", 4, &mut out);
    op.on_input(
        received(
            "direction_request",
            &DirectionRequest::KIND,
            &body(&DirectionRequest { step: 0, arrows: arrows12() }),
        ),
        &mut ctx,
    )
    .unwrap();
    op.on_input(received("direction_image", &EncodedImage::KIND, &img), &mut ctx).unwrap();
    let dirs = out.decoded::<DirectionDecision>("direction");
    assert_eq!(dirs.len(), 2);
    assert_eq!(dirs[0], dirs[1]);
    assert_eq!(out.decoded::<VlmQuery>("queries").len(), asked_before, "no new query");
}
