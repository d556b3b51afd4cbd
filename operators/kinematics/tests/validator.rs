//! The validator core, the operators and the reachability query on synthetic steps whose
//! grasps come from FK of known arm poses (so a solution is known to exist).

use std::sync::OnceLock;

use dataflow_api::messages::kinematics::{ReachabilityQuery, ReachabilityResult, ValidationFailureKind, ValidationResult};
use dataflow_api::messages::sensor::{OccupancyGrid, Pose2, Pose3};
use dataflow_api::messages::sim::{GripperAction, GroundTruth, StepTruth};
use dataflow_api::operator::testing::{Captured, received};
use dataflow_api::{Context, Encode, Message, Operator, Registry};
use dataflow_kinematics::collision::SceneBox;
use dataflow_kinematics::model::{RobotModel, find_tiago_urdf};
use dataflow_kinematics::operators::{IkReachabilityOp, IkValidatorOp};
use dataflow_kinematics::reachability::Reachability;
use dataflow_kinematics::validator::{Validator, ValidatorConfig, pose2_to_iso};
use nalgebra::Isometry3;

fn model() -> RobotModel {
    static M: OnceLock<RobotModel> = OnceLock::new();
    M.get_or_init(|| RobotModel::tiago_left(&find_tiago_urdf(None, None).unwrap()).unwrap()).clone()
}

fn validator() -> Validator {
    Validator::from_model(model(), ValidatorConfig::default()).unwrap()
}

/// A grasp reached forward-left of the base, clear of the body.
const GRASP_Q: [f64; 8] = [0.2, 0.5, 0.3, 0.0, 1.2, 0.0, 0.0, 0.0];

fn to_pose3(t: &Isometry3<f64>) -> Pose3 {
    let c = t.rotation.coords;
    Pose3 { translation: [t.translation.x, t.translation.y, t.translation.z], rotation_xyzw: [c[0], c[1], c[2], c[3]] }
}

/// A pick step whose grasp is the tool pose of GRASP_Q with the base at `base`, lifted 8 cm.
fn pick_step(v: &Validator, base: &Pose2) -> StepTruth {
    let world_from_tool = pose2_to_iso(base).unwrap() * v.solver.fk_tool(&GRASP_Q);
    let lifted = Isometry3::translation(0.0, 0.0, 0.08) * world_from_tool;
    StepTruth {
        object: "mug".into(),
        part: "body".into(),
        primitive: "pick".into(),
        approach_yaw: 0.0,
        affordance_point: [world_from_tool.translation.x, world_from_tool.translation.y, world_from_tool.translation.z],
        grasps: vec![to_pose3(&world_from_tool)],
        motion: vec![to_pose3(&lifted)],
        free_axis_rotation: false,
        object_pose: dataflow_api::messages::sensor::Pose3::IDENTITY,
        free_yaw: false,
        held: None,
        release: vec![],
    }
}

fn empty_grid() -> OccupancyGrid {
    OccupancyGrid { width: 100, height: 100, resolution: 0.05, origin_x: -2.5, origin_y: -2.5, cells: vec![0; 10_000], heights: None }
}

#[test]
fn reachable_step_gives_a_collision_checked_trajectory() {
    let mut v = validator();
    let base = Pose2 { x: 0.4, y: -0.3, yaw: 0.7 };
    let step = pick_step(&v, &base);
    let r = v.validate(&base, 0, &step, Some(&empty_grid()), Vec::new());
    assert!(r.ok, "{:?}", r.failure);
    let t = r.trajectory.clone().unwrap();
    assert_eq!(t.joint_names, model().joint_names());
    // pre-grasp (open), approach in 2 cm steps (0.10 m: 5, the last is the grasp: close + attach),
    // lift in 2 cm steps (0.08 m: 4).
    assert_eq!(t.waypoints.len(), 1 + 5 + 4);
    assert_eq!(t.waypoints[0].gripper, Some(GripperAction::Open));
    let close = t.waypoints.iter().position(|w| w.gripper == Some(GripperAction::Close)).unwrap();
    assert_eq!(close, 5);
    assert_eq!(t.waypoints[close].attach.as_deref(), Some("mug"));
    assert_eq!(t.waypoints.iter().filter(|w| w.gripper.is_some() || w.attach.is_some()).count(), 2);
    let world_from_base = pose2_to_iso(&base).unwrap();
    let grasp = step.grasps[0].translation;
    let at_grasp = v.tool_in_world(&t.waypoints[close].positions, &world_from_base);
    assert!((at_grasp - nalgebra::Vector3::from(grasp)).norm() <= 0.005);
    let at_lift = v.tool_in_world(&t.waypoints.last().unwrap().positions, &world_from_base);
    assert!((at_lift.z - grasp[2] - 0.08).abs() <= 0.005);
    // Consecutive waypoints stay on one IK branch.
    for w in t.waypoints.windows(2) {
        let jump = w[0].positions.iter().zip(&w[1].positions).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(jump <= 0.5, "{jump}");
    }
    let at_pre = v.tool_in_world(&t.waypoints[0].positions, &world_from_base);
    assert!(((at_pre - nalgebra::Vector3::from(grasp)).norm() - 0.10).abs() <= 0.01);
    assert!(r.checked_configurations >= 4);
    // Deterministic: the same inputs give the same trajectory.
    let again = v.validate(&base, 0, &step, Some(&empty_grid()), Vec::new());
    assert_eq!(again, r);
}

#[test]
fn failures_name_the_first_reason() {
    let mut v = validator();
    let base = Pose2 { x: 0.0, y: 0.0, yaw: 0.0 };
    let step = pick_step(&v, &base);
    // Base 3 m away: out of reach at the pre-grasp.
    let far = Pose2 { x: -3.0, y: 0.0, yaw: 0.0 };
    let r = v.validate(&far, 0, &step, None, Vec::new());
    let f = r.failure.unwrap();
    assert_eq!((f.kind, f.waypoint, f.waypoint_label.as_deref()), (ValidationFailureKind::OutOfReach, Some(0), Some("pre_grasp")));
    // A small box at the grasp point lifted by 0.3 m: grasping is free, the lift collides.
    let mut high_lift = step.clone();
    high_lift.motion[0].translation[2] = step.grasps[0].translation[2] + 0.3;
    let lift = high_lift.motion[0].translation;
    let blocker = SceneBox { name: "shelf".into(), world_from_box: Isometry3::translation(lift[0], lift[1], lift[2]), half_extents: [0.03; 3] };
    let r = v.validate(&base, 0, &high_lift, None, vec![blocker]);
    let f = r.failure.unwrap();
    assert_eq!(f.kind, ValidationFailureKind::Collision, "{f:?}");
    assert_eq!(f.other.as_deref(), Some("object shelf"));
    assert!(f.waypoint_label.as_deref().is_some_and(|l| l.contains("motion 0")), "{:?}", f.waypoint_label);
    assert!(f.link.is_some());
    // A wall of grid cells through the arm's path (beyond the clearance around the target).
    let mut grid = empty_grid();
    let shoulder = v.solver.model.link_pose("arm_left_3_link", &GRASP_Q).unwrap().translation.vector;
    let (col, row) = (((shoulder.x + 2.5) / 0.05) as u32, ((shoulder.y + 2.5) / 0.05) as u32);
    for dr in 0..3 {
        for dc in 0..3 {
            grid.cells[((row + dr - 1) * 100 + col + dc - 1) as usize] = 100;
        }
    }
    let mut tall = v.config.clone();
    tall.grid_obstacle_height_m = 2.0;
    let mut v_tall = Validator::from_model(model(), tall).unwrap();
    let f = v_tall.validate(&base, 0, &step, Some(&grid), Vec::new()).failure.unwrap();
    assert_eq!(f.kind, ValidationFailureKind::Collision);
    assert!(f.other.unwrap().starts_with("grid cell"));
    // Bad input.
    let nan = Pose2 { x: f64::NAN, y: 0.0, yaw: 0.0 };
    assert_eq!(v.validate(&nan, 0, &step, None, Vec::new()).failure.unwrap().kind, ValidationFailureKind::InvalidInput);
    let mut no_grasps = step.clone();
    no_grasps.grasps.clear();
    let f = v.validate(&base, 0, &no_grasps, None, Vec::new()).failure.unwrap();
    assert!(f.kind == ValidationFailureKind::InvalidInput && f.detail.contains("no grasps"));
    let mut zero_quat = step.clone();
    zero_quat.grasps[0].rotation_xyzw = [0.0; 4];
    assert_eq!(v.validate(&base, 0, &zero_quat, None, Vec::new()).failure.unwrap().kind, ValidationFailureKind::InvalidInput);
}

#[test]
fn free_axis_grasp_is_solved_for_any_roll() {
    let mut v = validator();
    let base = Pose2 { x: 0.0, y: 0.0, yaw: 0.0 };
    let mut step = pick_step(&v, &base);
    step.free_axis_rotation = true;
    // Roll the grasps (and the lift) about their approach axis: full 6-DoF would be another target.
    let roll = nalgebra::UnitQuaternion::from_axis_angle(&nalgebra::Vector3::z_axis(), 2.5);
    for p in step.grasps.iter_mut().chain(step.motion.iter_mut()) {
        let t = dataflow_kinematics::validator::pose3_to_iso(p).unwrap() * roll;
        *p = to_pose3(&t);
    }
    let r = v.validate(&base, 0, &step, None, Vec::new());
    assert!(r.ok, "{:?}", r.failure);
}

fn send<M: Encode + Message>(op: &mut dyn Operator, input: &str, msg: &M, out: &mut Captured) {
    let body = msg.encode_body().unwrap().to_vec();
    let mut ctx = Context::new("ik", 1, out);
    op.on_input(received(input, &M::KIND, &body), &mut ctx).unwrap();
}

#[test]
fn validator_operator_waits_for_truth_and_grid_then_answers_in_order() {
    let v = validator();
    let base_a = Pose2 { x: 0.0, y: 0.0, yaw: 0.0 };
    let base_b = Pose2 { x: 5.0, y: 0.0, yaw: 0.0 };
    let step = pick_step(&v, &base_a);
    let truth = GroundTruth { task: "pick_mug".into(), trial: 0, steps: vec![step], objects: vec![], judge: dataflow_api::messages::sim::JudgeSettings { contact_tolerance_m: 0.005, joint_step: 0.03 } };
    let mut op = IkValidatorOp::new(v);
    let mut out = Captured::default();
    send(&mut op, "base_pose", &base_a, &mut out);
    send(&mut op, "base_pose", &base_b, &mut out);
    assert!(out.sent.is_empty(), "nothing before ground truth and grid");
    send(&mut op, "ground_truth", &truth, &mut out);
    assert!(out.sent.is_empty());
    send(&mut op, "occupancy", &empty_grid(), &mut out);
    let results: Vec<ValidationResult> = out.decoded("result");
    assert_eq!(results.len(), 2);
    assert!(results[0].ok && results[0].base_pose == base_a);
    assert!(!results[1].ok && results[1].failure.as_ref().unwrap().kind == ValidationFailureKind::OutOfReach);
    // A base pose left pending when the inputs end is an error naming what was missing.
    let mut op = IkValidatorOp::new(validator());
    let mut out = Captured::default();
    send(&mut op, "base_pose", &base_a, &mut out);
    let mut ctx = Context::new("ik", 1, &mut out);
    let e = op.on_upstream_closed(&mut ctx).expect_err("pending pose is an error").to_string();
    assert!(e.contains("ground_truth") && e.contains("occupancy"), "{e}");
}

#[test]
fn registry_knows_both_operators_and_rejects_bad_configs() {
    let mut r = Registry::new();
    dataflow_kinematics::register(&mut r);
    let d = r.get("ik-validator").unwrap();
    let ports = (d.ports)(&serde_json::Value::Null).unwrap();
    let names: Vec<&str> = ports.inputs.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(names, ["base_pose", "ground_truth", "occupancy"]);
    assert!((d.ports)(&serde_json::json!({"bogus": 1})).is_err());
    let e = (d.build)(&serde_json::json!({"urdf_path": "/nonexistent/t.urdf"})).err().expect("missing URDF refused").0;
    assert!(e.contains("/nonexistent/t.urdf"), "{e}");
    let q = r.get("ik-reachability").unwrap();
    assert_eq!((q.ports)(&serde_json::json!({"use_occupancy": true})).unwrap().inputs.len(), 2);
}

#[test]
fn reachability_query_finds_the_base_poses_that_reach_and_caches() {
    let v = validator();
    let base = Pose2 { x: 0.0, y: 0.0, yaw: 0.0 };
    let grasp = pick_step(&v, &base).grasps[0];
    let query = ReachabilityQuery { query_id: 1, grasp, free_axis_rotation: false, center: [0.0, 0.0], half_extent_m: 1.0, step_m: 0.25, yaws: vec![0.0] };
    let mut op = IkReachabilityOp::new(Reachability::new(v), false);
    let mut out = Captured::default();
    send(&mut op, "query", &query, &mut out);
    send(&mut op, "query", &ReachabilityQuery { query_id: 2, ..query.clone() }, &mut out);
    let r: Vec<ReachabilityResult> = out.decoded("result");
    assert_eq!(r.len(), 2);
    assert_eq!(r[0].cells.len(), 81);
    // The base pose the grasp was made from is reachable; corners 1.4 m away are not.
    let origin = r[0].cells.iter().find(|c| c.base_pose.x == 0.0 && c.base_pose.y == 0.0).unwrap();
    assert!(origin.reachable, "{origin:?}");
    let corner = &r[0].cells[0];
    assert_eq!(corner.reason, Some(ValidationFailureKind::OutOfReach));
    assert!(r[0].reachable_count >= 1 && (r[0].reachable_count as usize) < r[0].cells.len());
    assert!(!r[0].cached && r[1].cached && r[1].query_id == 2 && r[1].cells == r[0].cells);
    assert_eq!(op.core.cache_len(), 1);
    // Invalid query: a typed error.
    let bad = ReachabilityQuery { step_m: 0.0, ..query };
    assert!(op.core.query(&bad, None).is_err());
}

#[test]
fn the_start_configuration_is_free_and_tool_frame_matches_the_simulator() {
    let mut v = validator();
    let start = v.config.start_configuration.clone();
    let m = model();
    assert_eq!(v.collision.check(&m, &start, &Isometry3::identity(), &dataflow_kinematics::collision::Scene::default()), None);
    // sim_bridge/robot.py: world_from_grasp = grasping_frame @ [R | (0, 0.035, 0)], R columns
    // (grasp axes in the hand frame) x = hand z, y = hand x, z = hand y.
    let hand = m.fk_tip(&start);
    let tool = v.solver.fk_tool(&start);
    let hand_rot = hand.rotation.to_rotation_matrix();
    let tool_rot = tool.rotation.to_rotation_matrix();
    let (hx, hy, hz) = (hand_rot.matrix().column(0).into_owned(), hand_rot.matrix().column(1).into_owned(), hand_rot.matrix().column(2).into_owned());
    assert!((tool_rot.matrix().column(0) - hz).norm() < 1e-12);
    assert!((tool_rot.matrix().column(1) - hx).norm() < 1e-12);
    assert!((tool_rot.matrix().column(2) - hy).norm() < 1e-12);
    assert!((tool.translation.vector - (hand.translation.vector + hy * 0.035)).norm() < 1e-12);
    // A bad start configuration is refused.
    let bad = ValidatorConfig { start_configuration: vec![9.0; 8], ..ValidatorConfig::default() };
    assert!(Validator::from_model(m, bad).is_err());
}

#[test]
fn start_segment_check_is_optional_and_reports_the_transit() {
    let base = Pose2 { x: 0.0, y: 0.0, yaw: 0.0 };
    let config = ValidatorConfig { check_start_segment: true, ..ValidatorConfig::default() };
    let mut v = Validator::from_model(model(), config.clone()).unwrap();
    let step = pick_step(&v, &base);
    let free = v.validate(&base, 0, &step, None, Vec::new());
    assert!(free.ok, "{:?}", free.failure);
    // A box where the hand passes half way from the start to the pre-grasp.
    let q_pre = &free.trajectory.as_ref().unwrap().waypoints[0].positions;
    let q_mid: Vec<f64> = config.start_configuration.iter().zip(q_pre).map(|(a, b)| 0.5 * (a + b)).collect();
    let hand = v.solver.model.link_pose("hand_left_palm_link", &q_mid).unwrap() * nalgebra::Point3::new(0.06, 0.0, 0.0);
    let in_the_way = SceneBox { name: "in_the_way".into(), world_from_box: Isometry3::translation(hand.x, hand.y, hand.z), half_extents: [0.03; 3] };
    let r = v.validate(&base, 0, &step, None, vec![in_the_way.clone()]);
    let f = r.failure.expect("transit collides");
    assert_eq!((f.kind, f.waypoint, f.other.as_deref()), (ValidationFailureKind::Collision, Some(0), Some("object in_the_way")));
    assert!(f.detail.contains("on the way to it"), "{}", f.detail);
    // Without the transit check the same box does not matter (the trajectory starts at the pre-grasp).
    let mut v = validator();
    let r = v.validate(&base, 0, &step, None, vec![in_the_way]);
    assert!(r.ok, "{:?}", r.failure);
    assert!(r.checked_configurations < free.checked_configurations);
}
