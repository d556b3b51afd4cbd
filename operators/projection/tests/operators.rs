//! The `arrow-renderer` and `keypoint-clusterer` operators, driven without a transport.

use dataflow_api::geometry::GridFrame;
use dataflow_api::message::{Decode, Encode, Message};
use dataflow_api::messages::perception::Footprint;
use dataflow_api::messages::planning::{Candidate, CandidateSet, PlacementMethod, PromptImages};
use dataflow_api::messages::projection::{ArrowSet, Keypoints};
use dataflow_api::messages::sensor::{
    CameraInfo, DEPTH, ENCODED_IMAGE, EncodedImage, IMAGE, ImageFormat, MASK, OCCUPANCY_GRID, Pose2,
};
use dataflow_api::messages::sim::Task;
use dataflow_api::messages::vlm::{DirectionDecision, DirectionOutcome, DirectionRequest, PointRequest};
use dataflow_api::operator::testing::{Captured, received};
use dataflow_api::{Context, Operator, Registry};
use dataflow_projection::canvas::Canvas;
use dataflow_synthetic::cabinet::{SceneSpec, SyntheticFrame, render};

fn build(name: &str, config: serde_json::Value) -> Box<dyn Operator> {
    let mut registry = Registry::new();
    dataflow_projection::register(&mut registry);
    let d = registry.get(name).unwrap_or_else(|| panic!("{name} registered"));
    (d.ports)(&config).unwrap();
    (d.build)(&config).unwrap()
}

fn feed(
    op: &mut dyn Operator,
    out: &mut Captured,
    input: &str,
    kind: &dataflow_api::message::KindInfo,
    body: Vec<u8>,
) -> Result<(), String> {
    let mut ctx = Context::new("node", 1, out);
    op.on_input(received(input, kind, &body), &mut ctx).map(|_| ()).map_err(|e| e.to_string())
}

fn footprint_of(frame: &SyntheticFrame) -> Footprint {
    Footprint {
        object: "cabinet".into(),
        grid: GridFrame::of(&frame.occupancy),
        cells: frame.footprint.iter().map(|c| [c.col, c.row]).collect(),
        centroid: frame.centroid,
        points_mean: frame.points_mean,
        masked_pixel_count: frame.mask.pixel_count(),
        point_count: frame.mask.pixel_count(),
        invalid_count: 0,
        outside_map_count: 0,
    }
}

fn task() -> Task {
    Task { task: "open_cabinet".into(), trial: 0, seed: 0, instruction: "open the cabinet".into(), steps: vec![] }
}

fn body<M: Encode>(m: &M) -> Vec<u8> {
    m.encode_body().unwrap().to_vec()
}

fn sensors(op: &mut dyn Operator, out: &mut Captured, frame: &SyntheticFrame, with_grid: bool) {
    feed(op, out, "rgb", &IMAGE, body(&frame.rgb)).unwrap();
    feed(op, out, "depth", &DEPTH, body(&frame.depth)).unwrap();
    feed(op, out, "camera_info", &<CameraInfo as Message>::KIND, body(&frame.camera)).unwrap();
    if with_grid {
        feed(op, out, "occupancy", &OCCUPANCY_GRID, body(&frame.occupancy)).unwrap();
        feed(op, out, "base_pose", &<Pose2 as Message>::KIND, body(&SceneSpec::default().base)).unwrap();
    }
}

fn outputs(out: &Captured) -> Vec<&str> {
    out.sent.iter().map(|(o, _, _)| o.as_str()).collect()
}

fn decode_png(out: &Captured, output: &str) -> Vec<Canvas> {
    out.decoded::<EncodedImage>(output)
        .iter()
        .map(|e| {
            assert_eq!(e.format, ImageFormat::Png);
            Canvas::decode_png(&e.data).unwrap()
        })
        .collect()
}

#[test]
fn arrow_renderer_runs_a_step_direction_then_candidates() {
    let frame = render(&SceneSpec::default());
    let mut op = build("arrow-renderer", serde_json::json!({ "vlm_requests": true }));
    let mut out = Captured::default();
    feed(op.as_mut(), &mut out, "task", &<Task as Message>::KIND, body(&task())).unwrap();
    // The footprint arrives before the sensors: the renderer waits for them.
    feed(op.as_mut(), &mut out, "footprint", &<Footprint as Message>::KIND, body(&footprint_of(&frame))).unwrap();
    assert!(out.sent.is_empty());
    sensors(op.as_mut(), &mut out, &frame, true);
    assert_eq!(outputs(&out), ["direction_request", "direction_rgb", "arrows"]);
    let request = &out.decoded::<DirectionRequest>("direction_request")[0];
    assert_eq!(request.step, 0);
    assert_eq!(request.arrows.len(), 12);
    let set = &out.decoded::<ArrowSet>("arrows")[0];
    assert_eq!(set.selected, None);
    assert_eq!(decode_png(&out, "direction_rgb")[0].width, 320);

    let decision = DirectionDecision {
        step: 0,
        votes: vec![Some(6), Some(6), Some(5)],
        outcome: DirectionOutcome::Majority,
        arrow: Some(6),
        world_yaw: Some(std::f64::consts::PI),
        skip_trial: false,
        simulated: true,
    };
    feed(op.as_mut(), &mut out, "direction", &<DirectionDecision as Message>::KIND, body(&decision)).unwrap();
    assert_eq!(&outputs(&out)[3..], ["arrows", "affordance_rgb"]);
    assert_eq!(out.decoded::<ArrowSet>("arrows")[1].selected, Some(6));

    let candidates = CandidateSet {
        optimisation: 1,
        method: PlacementMethod::CoarseToFine,
        label: "alpha=sigmoid".into(),
        round: 1,
        rounds: 4,
        final_round: false,
        ranking_size: 3,
        images: PromptImages::MapAndAffordanceRgb,
        affordance_point: [1.5, 0.0],
        alpha: None,
        sigma_s: None,
        semantic_centre: None,
        sampling_mean: [1.5, 0.0],
        sampling_std: [1.0, 1.0],
        candidates: (1..=5)
            .map(|i| Candidate { index: i, x: 0.8, y: -0.4 + 0.2 * i as f64, weight: 1.0, probability: 0.2 })
            .collect(),
    };
    feed(op.as_mut(), &mut out, "candidates", &<CandidateSet as Message>::KIND, body(&candidates)).unwrap();
    let pivot = CandidateSet { images: PromptImages::Rgb, ..candidates.clone() };
    feed(op.as_mut(), &mut out, "candidates", &<CandidateSet as Message>::KIND, body(&pivot)).unwrap();
    assert_eq!(&outputs(&out)[5..], ["obstacle_map_plus", "candidate_rgb"]);
    assert_eq!(decode_png(&out, "obstacle_map_plus")[0].width, 448);
    assert!(out.sent.iter().all(|(o, k, _)| !o.ends_with("rgb") && !o.ends_with("plus") || *k == ENCODED_IMAGE.id));
}

#[test]
fn arrow_renderer_errors_name_the_cause() {
    let frame = render(&SceneSpec::default());
    // The object outside the map.
    let mut op = build("arrow-renderer", serde_json::Value::Null);
    let mut out = Captured::default();
    sensors(op.as_mut(), &mut out, &frame, true);
    let mut far = footprint_of(&frame);
    far.centroid = [40.0, 0.0];
    let err = feed(op.as_mut(), &mut out, "footprint", &<Footprint as Message>::KIND, body(&far)).unwrap_err();
    assert!(err.contains("outside the occupancy map"), "{err}");
    // The target outside the image (a camera looking the other way).
    let mut op = build("arrow-renderer", serde_json::Value::Null);
    let mut turned = frame.clone();
    turned.camera.world_from_base = Pose2 { x: 0.0, y: 0.0, yaw: std::f64::consts::PI }.to_pose3();
    sensors(op.as_mut(), &mut out, &turned, true);
    let err = feed(op.as_mut(), &mut out, "footprint", &<Footprint as Message>::KIND, body(&footprint_of(&frame)))
        .unwrap_err();
    assert!(err.contains("is not in the image"), "{err}");
    // A direction that is not an arrow; malformed bodies; unknown config fields.
    let mut op = build("arrow-renderer", serde_json::Value::Null);
    let bad = DirectionDecision {
        step: 0,
        votes: vec![],
        outcome: DirectionOutcome::Majority,
        arrow: Some(13),
        world_yaw: None,
        skip_trial: false,
        simulated: true,
    };
    let err = feed(op.as_mut(), &mut out, "direction", &<DirectionDecision as Message>::KIND, body(&bad)).unwrap_err();
    assert!(err.contains("13") && err.contains("1-12"), "{err}");
    assert!(feed(op.as_mut(), &mut out, "footprint", &<Footprint as Message>::KIND, b"{".to_vec()).is_err());
    let mut registry = Registry::new();
    dataflow_projection::register(&mut registry);
    let d = registry.get("arrow-renderer").unwrap();
    assert!((d.ports)(&serde_json::json!({ "variant": "no_such" })).is_err());
    assert!((d.ports)(&serde_json::json!({ "colour": 1 })).is_err());
    assert!((d.ports)(&serde_json::json!({ "variant": "no_arrows", "layout": { "length_m": -1.0 } })).is_err());
}

#[test]
fn keypoint_clusterer_publishes_keypoints_and_an_annotated_image() {
    let frame = render(&SceneSpec::default());
    let mut op = build("keypoint-clusterer", serde_json::json!({ "vlm_requests": true, "seed": 5 }));
    let mut out = Captured::default();
    feed(op.as_mut(), &mut out, "task", &<Task as Message>::KIND, body(&task())).unwrap();
    sensors(op.as_mut(), &mut out, &frame, false);
    feed(op.as_mut(), &mut out, "mask", &MASK, body(&frame.mask)).unwrap();
    assert_eq!(outputs(&out), ["keypoints", "point_request", "annotated"]);
    let kp = &out.decoded::<Keypoints>("keypoints")[0];
    assert_eq!(kp.feature_backend, "sensor_features");
    let request = &out.decoded::<PointRequest>("point_request")[0];
    assert_eq!(request.keypoints.len(), kp.keypoints.len());
    assert_eq!(request.step, 0);
    // Same seed, same answer.
    feed(op.as_mut(), &mut out, "mask", &MASK, body(&frame.mask)).unwrap();
    let again = &out.decoded::<Keypoints>("keypoints")[1];
    assert_eq!(again, kp);
    // An empty mask is an error naming the cause.
    let mut empty = frame.mask.clone();
    empty.data.iter_mut().for_each(|m| *m = 0);
    let err = feed(op.as_mut(), &mut out, "mask", &MASK, body(&empty)).unwrap_err();
    assert!(err.contains("mask is empty"), "{err}");
    assert!(Keypoints::decode_body(b"[]").is_err());
}

#[test]
fn every_variant_sends_its_rgb_when_the_direction_arrives_and_none_without_one() {
    let frame = render(&SceneSpec::default());
    let direction = DirectionDecision {
        step: 0,
        votes: vec![Some(6), Some(6), Some(3)],
        outcome: DirectionOutcome::Majority,
        arrow: Some(6),
        world_yaw: Some(0.0),
        skip_trial: false,
        simulated: true,
    };
    for variant in ["full", "no_arrows", "no_direction", "no_projection"] {
        let mut op = build("arrow-renderer", serde_json::json!({ "variant": variant }));
        let mut out = Captured::default();
        sensors(op.as_mut(), &mut out, &frame, true);
        feed(op.as_mut(), &mut out, "footprint", &<Footprint as Message>::KIND, body(&footprint_of(&frame))).unwrap();
        // Nothing before the direction: the executor holds the affordance point until I_aff.
        assert_eq!(outputs(&out), ["direction_rgb", "arrows"], "{variant}");
        feed(op.as_mut(), &mut out, "direction", &<DirectionDecision as Message>::KIND, body(&direction)).unwrap();
        assert_eq!(outputs(&out), ["direction_rgb", "arrows", "arrows", "affordance_rgb"], "{variant}");
        let selected = out.decoded::<ArrowSet>("arrows")[1].selected;
        let has_a = matches!(variant, "full" | "no_arrows");
        assert_eq!(selected, if has_a { Some(6) } else { None }, "{variant}");
        if variant == "no_projection" {
            assert_eq!(decode_png(&out, "affordance_rgb")[0].data, frame.rgb.data, "plain RGB");
        }
    }
    // The VLM had no direction (no majority): the full variant sends the arrows, no I_aff.
    let mut op = build("arrow-renderer", serde_json::Value::Null);
    let mut out = Captured::default();
    sensors(op.as_mut(), &mut out, &frame, true);
    feed(op.as_mut(), &mut out, "footprint", &<Footprint as Message>::KIND, body(&footprint_of(&frame))).unwrap();
    let none = DirectionDecision {
        step: 0,
        votes: vec![Some(1), Some(2), Some(3)],
        outcome: DirectionOutcome::NoMajority,
        arrow: None,
        world_yaw: None,
        skip_trial: true,
        simulated: true,
    };
    feed(op.as_mut(), &mut out, "direction", &<DirectionDecision as Message>::KIND, body(&none)).unwrap();
    assert_eq!(outputs(&out), ["direction_rgb", "arrows", "arrows"]);
    assert_eq!(out.decoded::<ArrowSet>("arrows")[1].selected, None);
}

#[test]
fn request_steps_follow_the_perception_rule() {
    use dataflow_api::messages::sim::Outcome;
    let frame = render(&SceneSpec::default());
    let mut op = build(
        "keypoint-clusterer",
        serde_json::json!({ "vlm_requests": true, "step": { "advance_on_success": true } }),
    );
    let mut out = Captured::default();
    feed(op.as_mut(), &mut out, "task", &<Task as Message>::KIND, body(&task())).unwrap();
    sensors(op.as_mut(), &mut out, &frame, false);
    feed(op.as_mut(), &mut out, "mask", &MASK, body(&frame.mask)).unwrap();
    let done = |success| Outcome {
        request_id: 3,
        command: "execute".into(),
        ok: true,
        success: Some(success),
        failure: None,
        measured: Default::default(),
    };
    feed(op.as_mut(), &mut out, "outcome", &<Outcome as Message>::KIND, body(&done(false))).unwrap();
    feed(op.as_mut(), &mut out, "mask", &MASK, body(&frame.mask)).unwrap();
    feed(op.as_mut(), &mut out, "outcome", &<Outcome as Message>::KIND, body(&done(true))).unwrap();
    feed(op.as_mut(), &mut out, "mask", &MASK, body(&frame.mask)).unwrap();
    feed(op.as_mut(), &mut out, "task", &<Task as Message>::KIND, body(&task())).unwrap();
    feed(op.as_mut(), &mut out, "mask", &MASK, body(&frame.mask)).unwrap();
    let steps: Vec<u32> = out.decoded::<PointRequest>("point_request").iter().map(|r| r.step).collect();
    assert_eq!(steps, [0, 0, 1, 0]);
}
