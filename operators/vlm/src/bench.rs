//! Benchmark `vlm`: one full decision (3 direction votes, the affordance point, T=4 ranking
//! rounds) through the `vlm-ranker` operator against the local mock server answering after
//! `latency_ms` per call. Target: wall time <= 5 x latency + 150 ms. The same queries asked one
//! after the other are timed in the same run as the peer (8 latencies).
//!
//! Also the fixtures of that decision ([`example_task`], ...), shared with the tests.

use std::time::{Duration, Instant};

use dataflow_api::message::{Encode, Message};
use dataflow_api::messages::planning::{Candidate, CandidateSet, PlacementMethod, PromptImages};
use dataflow_api::messages::sensor::{EncodedImage, ImageFormat};
use dataflow_api::messages::sim::{GroundTruth, StepTruth, Task, TaskStep};
use dataflow_api::messages::vlm::{
    Arrow, CandidatePoint, DecisionSummary, DirectionRequest, ImageRole, PointRequest, RankingRequest,
};
use dataflow_api::operator::testing::{Captured, received};
use dataflow_api::{BuiltinOperator, Context, Operator};
use serde_json::json;

use crate::backend::openai::{OpenAiClient, OpenAiConfig};
use crate::decision::{self, StepContext};
use crate::mock::{MockServer, textured_png, valid_answers};
use crate::operator::{BackendKind, VlmRanker, VlmRankerConfig, input, output};
use crate::prompts::Templates;

/// A one-step task: open the dishwasher (object at (2, 0)).
pub fn example_task() -> Task {
    Task {
        task: "open_dishwasher".into(),
        trial: 0,
        seed: 7,
        instruction: "open the dishwasher".into(),
        steps: vec![TaskStep {
            object: "dishwasher".into(),
            sub_instruction: "grasp the dishwasher handle and pull the door down".into(),
            position: [2.0, 0.0],
        }],
    }
}

/// Its ground truth: stand at -x of the handle (approach yaw pi), handle at (1.7, 0, 0.8).
pub fn example_truth() -> GroundTruth {
    GroundTruth {
        task: "open_dishwasher".into(),
        trial: 0,
        steps: vec![StepTruth {
            object: "dishwasher".into(),
            part: "handle".into(),
            primitive: "open_drop_down".into(),
            approach_yaw: std::f64::consts::PI,
            affordance_point: [1.7, 0.0, 0.8],
            object_pose: dataflow_api::messages::sensor::Pose3::from_planar(2.0, 0.0, std::f64::consts::PI),
            grasps: vec![],
            motion: vec![],
            free_axis_rotation: false,
            free_yaw: false,
            held: None,
            release: vec![],
            reference_base: None,
        }],
        objects: vec![],
        judge: dataflow_api::messages::sim::JudgeSettings { contact_tolerance_m: 0.005, joint_step: 0.03 },
    }
}

/// The 12 arrows, arrow i at world yaw (i - 1) x 30 deg, all visible.
pub fn arrows12() -> Vec<Arrow> {
    (0..12)
        .map(|i| Arrow {
            index: i + 1,
            world_yaw: dataflow_api::geometry::wrap_angle((i as f64 * 30.0).to_radians()),
            visible: true,
        })
        .collect()
}

/// Eight keypoints along the dishwasher front; number 3 is nearest the handle.
pub fn keypoints() -> Vec<CandidatePoint> {
    (0..8)
        .map(|i| CandidatePoint {
            index: i,
            x: 1.7 + 0.05 * (i as f64 - 3.0).abs(),
            y: -0.35 + 0.1 * i as f64,
            z: Some(0.8),
            visible_in: vec![ImageRole::KeypointRgb],
        })
        .collect()
}

/// 20 numbered candidates on a ring around the handle (round-dependent radius).
pub fn candidates(round: u32) -> Vec<CandidatePoint> {
    (0..20)
        .map(|i| {
            let a = i as f64 * std::f64::consts::TAU / 20.0;
            let r = 0.5 + 0.05 * round as f64;
            CandidatePoint {
                index: i,
                x: 1.7 + r * a.cos(),
                y: r * a.sin(),
                z: None,
                visible_in: vec![ImageRole::ObstacleMapPlus],
            }
        })
        .collect()
}

/// The sampler's candidate set of `round` (labels 1..=20, as the sampler numbers them).
pub fn candidate_set(round: u32, rounds: u32) -> CandidateSet {
    let last = round == rounds;
    CandidateSet {
        optimisation: 1,
        method: PlacementMethod::CoarseToFine,
        label: "alpha=sigmoid".into(),
        round,
        rounds,
        final_round: last,
        ranking_size: if last { 5 } else { 3 },
        images: PromptImages::MapAndAffordanceRgb,
        affordance_point: [1.7, 0.0],
        alpha: None,
        sigma_s: None,
        semantic_centre: None,
        sampling_mean: [1.7, 0.0],
        sampling_std: [1.0, 1.0],
        candidates: candidates(round)
            .into_iter()
            .map(|c| Candidate { index: c.index + 1, x: c.x, y: c.y, weight: 1.0, probability: 0.05 })
            .collect(),
    }
}

fn encoded(png: &[u8]) -> Vec<u8> {
    EncodedImage { format: ImageFormat::Png, data: png.to_vec() }.encode_body().expect("encodes").to_vec()
}

fn body<M: Encode>(m: &M) -> Vec<u8> {
    m.encode_body().expect("encodes").to_vec()
}

/// Feeds one whole decision of [`example_task`] to `op` (ground truth included when
/// `with_truth`), T = `rounds` rounds asked as the sampler's `CandidateSet`s (or as our
/// `RankingRequest`s), every image `png`.
pub fn drive_decision(
    op: &mut VlmRanker,
    out: &mut Captured,
    seed: u64,
    with_truth: bool,
    use_candidate_set: bool,
    rounds: u32,
    png: &[u8],
) -> Result<(), String> {
    let mut ctx = Context::new("vlm", seed, out);
    let e = |e: dataflow_api::OperatorError| e.to_string();
    op.on_start(&mut ctx).map_err(e)?;
    let task = body(&example_task());
    op.on_input(received(input::TASK, &Task::KIND, &task), &mut ctx).map_err(e)?;
    if with_truth {
        let truth = body(&example_truth());
        op.on_input(received(input::GROUND_TRUTH, &GroundTruth::KIND, &truth), &mut ctx).map_err(e)?;
    }
    let img = encoded(png);
    let dir = body(&DirectionRequest { step: 0, arrows: arrows12() });
    op.on_input(received(input::DIRECTION_REQUEST, &DirectionRequest::KIND, &dir), &mut ctx).map_err(e)?;
    op.on_input(received(input::DIRECTION_IMAGE, &EncodedImage::KIND, &img), &mut ctx).map_err(e)?;
    let pt = body(&PointRequest { step: 0, keypoints: keypoints() });
    op.on_input(received(input::POINT_REQUEST, &PointRequest::KIND, &pt), &mut ctx).map_err(e)?;
    op.on_input(received(input::KEYPOINT_IMAGE, &EncodedImage::KIND, &img), &mut ctx).map_err(e)?;
    op.on_input(received(input::AFFORDANCE_RGB, &EncodedImage::KIND, &img), &mut ctx).map_err(e)?;
    for round in 1..=rounds {
        let last = round == rounds;
        if use_candidate_set {
            let set = body(&candidate_set(round, rounds));
            op.on_input(received(input::CANDIDATE_SET, &CandidateSet::KIND, &set), &mut ctx).map_err(e)?;
        } else {
            let req = body(&RankingRequest {
                step: 0,
                round,
                final_round: last,
                k: if last { 5 } else { 3 },
                candidates: candidates(round),
            });
            op.on_input(received(input::RANKING_REQUEST, &RankingRequest::KIND, &req), &mut ctx).map_err(e)?;
        }
        op.on_input(received(input::OBSTACLE_MAP, &EncodedImage::KIND, &img), &mut ctx).map_err(e)?;
    }
    Ok(())
}

fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(f64::total_cmp);
    xs[xs.len() / 2]
}

/// One measurement: `repeats` decisions through the operator, then the same queries asked one
/// after the other (the peer), all against a mock answering after `latency`.
fn measure(
    latency: Duration,
    repeats: usize,
    png: &[u8],
    tweak: impl Fn(&mut OpenAiConfig),
) -> Result<serde_json::Value, String> {
    let server = MockServer::start(valid_answers(latency)).map_err(|e| e.to_string())?;
    let mut openai = OpenAiConfig {
        base_url: server.base_url(),
        api_key_env: None,
        model: "mock".into(),
        timeout_ms: 10_000,
        ..Default::default()
    };
    tweak(&mut openai);
    let config = VlmRankerConfig { backend: BackendKind::Openai, openai: openai.clone(), ..Default::default() };
    let rounds = 4;
    let mut walls = Vec::new();
    let mut summary: Option<DecisionSummary> = None;
    for _ in 0..repeats.max(1) {
        let mut op = VlmRanker::new(config.clone()).map_err(|e| e.to_string())?;
        let mut out = Captured::default();
        let t0 = Instant::now();
        drive_decision(&mut op, &mut out, 1, false, true, rounds, png)?;
        walls.push(t0.elapsed().as_secs_f64() * 1e3);
        let s = out.decoded::<DecisionSummary>(output::DECISIONS.name);
        summary = Some(s.into_iter().next().ok_or("the decision produced no summary")?);
    }
    let summary = summary.expect("at least one run");
    if summary.skipped.is_some() {
        return Err(format!("the benchmark decision was skipped: {:?}", summary.skipped));
    }
    // Peer: the same 3 + 1 + 4 queries, one after the other, through the same client.
    let client = OpenAiClient::new(openai.clone()).map_err(|e| e.to_string())?;
    let t = Templates::default();
    let task = example_task();
    let sc = StepContext {
        task: task.task.clone(),
        trial: 0,
        step: 0,
        object: task.steps[0].object.clone(),
        sub_instruction: task.steps[0].sub_instruction.clone(),
    };
    let t0 = Instant::now();
    for vote in 1..=3 {
        decision::ask(
            &client,
            decision::direction_query(&sc, vote, &arrows12(), png, &t).map_err(|e| e.to_string())?,
            None,
        );
    }
    decision::ask(&client, decision::point_query(&sc, &keypoints(), png, &t).map_err(|e| e.to_string())?, None);
    for round in 1..=rounds {
        let imgs = [(ImageRole::AffordanceRgb, png), (ImageRole::ObstacleMapPlus, png)];
        let k = if round == rounds { 5 } else { 3 };
        decision::ask(
            &client,
            decision::ranking_query(&sc, round, k, &candidates(round), &imgs, &t).map_err(|e| e.to_string())?,
            None,
        );
    }
    let sequential_ms = t0.elapsed().as_secs_f64() * 1e3;
    let wall = median(walls.clone());
    // Bytes per request, by query kind: a ranking request carries two images.
    let bodies: Vec<usize> = server.requests().iter().map(|r| r.body.len()).collect();
    let ranking: Vec<usize> =
        server.requests().iter().filter(|r| r.body.contains("Obstacle Map+")).map(|r| r.body.len()).collect();
    let budget = 5.0 * latency.as_secs_f64() * 1e3 + 150.0;
    Ok(json!({
        "calls_total": summary.calls_total,
        "calls_on_critical_path": summary.calls_on_critical_path,
        "decision_wall_ms": wall,
        "decision_wall_ms_runs": walls,
        "budget_ms": budget,
        "within_budget": wall <= budget,
        "sequential_peer_wall_ms": sequential_ms,
        "speedup_vs_sequential": sequential_ms / wall,
        "image_png_bytes": png.len(),
        "request_bytes_max": bodies.iter().max(),
        "request_bytes_median": median(bodies.iter().map(|&b| b as f64).collect()),
        "ranking_request_bytes_median": median(ranking.iter().map(|&b| b as f64).collect()),
        "image_max_side": openai.image_max_side,
        "image_format": openai.image_format,
    }))
}

/// Runs the benchmark. The top-level fields measure the decision with small (320x240) images,
/// where the VLM latency is all that should count: the target. `camera_images` repeats it
/// with camera-size (1280x720, camera-noisy, ~1.9 MB) PNGs sent as the client's default bound
/// makes them (1024 px JPEG, q90), `camera_images_unbounded` as rendered (~5 MB of base64 per
/// ranking request through JSON and loopback TCP, which adds to every call). Each reports its
/// bytes per request.
pub fn bench_vlm(latency_ms: u64, repeats: usize) -> Result<serde_json::Value, String> {
    let latency = Duration::from_millis(latency_ms);
    let mut small = measure(latency, repeats, &textured_png(320, 240, 90, 8), |_| {})?;
    let camera_png = textured_png(1280, 720, 90, 8);
    let camera = measure(latency, repeats, &camera_png, |_| {})?;
    // The same with the images as rendered (PNG, no bound): what requests cost before the bound.
    let unbounded = measure(latency, repeats, &camera_png, |c| {
        c.image_max_side = None;
        c.image_format = crate::backend::openai::WireImageFormat::Png;
    })?;
    small["latency_per_call_ms"] = json!(latency_ms);
    small["image"] = json!("320x240 textured PNG in every query (ranking queries carry two)");
    small["server"] = json!("local mock chat-completions server on 127.0.0.1, in the same process");
    small["camera_images"] = camera;
    small["camera_images_unbounded"] = unbounded;
    Ok(small)
}
