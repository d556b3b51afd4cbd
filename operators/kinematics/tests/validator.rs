//! The validator core, the operators and the reachability query on synthetic steps whose
//! grasps come from FK of known arm poses (so a solution is known to exist).

use std::sync::OnceLock;

use dataflow_api::messages::kinematics::{
    HeldObject, ReachabilityQuery, ReachabilityResult, ValidationFailureKind, ValidationRequest, ValidationResult,
};
use dataflow_api::messages::sensor::{OccupancyGrid, Pose2, Pose3};
use dataflow_api::messages::sim::{
    GripperAction, JudgeSettings, ObjectGeometry, PartGeometry, PrimitiveShape, StepTruth,
};
use dataflow_api::operator::testing::{Captured, received};
use dataflow_api::{Context, Encode, Message, Operator, Registry};
use dataflow_kinematics::model::{RobotModel, find_tiago_urdf};
use dataflow_kinematics::operators::{IkReachabilityOp, IkValidatorOp};
use dataflow_kinematics::reachability::Reachability;
use dataflow_kinematics::validator::{HOME, Validator, ValidatorConfig, pose2_to_iso, pose3_to_iso};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

fn model() -> RobotModel {
    static M: OnceLock<RobotModel> = OnceLock::new();
    M.get_or_init(|| RobotModel::tiago_left(&find_tiago_urdf(None, None).unwrap()).unwrap()).clone()
}

fn validator() -> Validator {
    Validator::from_model(model(), ValidatorConfig::default()).unwrap()
}

/// A grasp reached forward-left of the base, clear of the body.
const GRASP_Q: [f64; 8] = [0.2, 0.5, 0.3, 0.0, 1.2, 0.0, 0.0, 0.0];

const JUDGE: JudgeSettings = JudgeSettings { contact_tolerance_m: 0.005, joint_step: 0.03 };

fn to_pose3(t: &Isometry3<f64>) -> Pose3 {
    let c = t.rotation.coords;
    Pose3 { translation: [t.translation.x, t.translation.y, t.translation.z], rotation_xyzw: [c[0], c[1], c[2], c[3]] }
}

fn at(t: [f64; 3]) -> Pose3 {
    Pose3 { translation: t, rotation_xyzw: [0.0, 0.0, 0.0, 1.0] }
}

/// A pick step whose grasp is the tool pose of GRASP_Q with the base at `base`, lifted 8 cm.
/// The object is not modelled (no geometry): the map's cells around it are lowered.
fn pick_step(v: &Validator, base: &Pose2) -> StepTruth {
    let world_from_tool = pose2_to_iso(base).unwrap() * v.solver.fk_tool(&GRASP_Q);
    let lifted = Isometry3::translation(0.0, 0.0, 0.08) * world_from_tool;
    let p = world_from_tool.translation;
    StepTruth {
        object: "mug".into(),
        part: "body".into(),
        primitive: "pick".into(),
        approach_yaw: 0.0,
        affordance_point: [p.x, p.y, p.z],
        object_pose: at([p.x, p.y, (p.z - 0.1).max(0.0)]),
        grasps: vec![to_pose3(&world_from_tool)],
        motion: vec![to_pose3(&lifted)],
        free_axis_rotation: false,
        free_yaw: false,
        held: None,
        release: vec![],
        reference_base: None,
    }
}

fn request(base: Pose2, step: StepTruth) -> ValidationRequest {
    ValidationRequest {
        request: 7,
        base_pose: base,
        step_index: 0,
        step,
        objects: vec![],
        judge: JUDGE,
        start_configuration: None,
        held: None,
    }
}

fn empty_grid() -> OccupancyGrid {
    OccupancyGrid {
        width: 100,
        height: 100,
        resolution: 0.05,
        origin_x: -2.5,
        origin_y: -2.5,
        cells: vec![0; 10_000],
        heights: Some(vec![0.0; 10_000]),
    }
}

/// `grid` with the cells whose centres lie within `r` of (x, y) occupied up to `top`.
fn with_block(mut grid: OccupancyGrid, x: f64, y: f64, r: f64, top: f32) -> OccupancyGrid {
    for row in 0..grid.height {
        for col in 0..grid.width {
            let (cx, cy) = (grid.origin_x + (col as f64 + 0.5) * 0.05, grid.origin_y + (row as f64 + 0.5) * 0.05);
            if (cx - x).hypot(cy - y) <= r {
                let i = (row * grid.width + col) as usize;
                grid.cells[i] = 100;
                grid.heights.as_mut().unwrap()[i] = top;
            }
        }
    }
    grid
}

#[test]
fn reachable_pick_gives_a_trajectory_that_ends_in_the_carry_posture() {
    let mut v = validator();
    let base = Pose2 { x: 0.4, y: -0.3, yaw: 0.7 };
    let step = pick_step(&v, &base);
    let r = v.validate(&request(base, step.clone()), Some(&empty_grid()));
    assert!(r.ok, "{:?}", r.failure);
    assert_eq!(r.request, 7);
    let t = r.trajectory.clone().unwrap();
    assert_eq!(t.joint_names, model().joint_names());
    // pre-grasp (open), approach in 2 cm steps (0.10 m: 5, the last is the grasp: close +
    // attach), lift in 2 cm steps (0.08 m: 4), then the carry back over the base.
    assert_eq!(t.waypoints[0].gripper, Some(GripperAction::Open));
    let close = t.waypoints.iter().position(|w| w.gripper == Some(GripperAction::Close)).unwrap();
    assert_eq!(close, 5);
    assert_eq!(t.waypoints[close].attach.as_deref(), Some("mug"));
    assert_eq!(t.waypoints.iter().filter(|w| w.gripper.is_some() || w.attach.is_some() || w.detach).count(), 2);
    let world_from_base = pose2_to_iso(&base).unwrap();
    let grasp = step.grasps[0].translation;
    let at_grasp = v.tool_in_world(&t.waypoints[close].positions, &world_from_base);
    assert!((at_grasp - Vector3::from(grasp)).norm() <= 0.005);
    let at_lift = v.tool_in_world(&t.waypoints[close + 4].positions, &world_from_base);
    assert!((at_lift.z - grasp[2] - 0.08).abs() <= 0.005);
    // The carry: the arm folded over the base, no wider than the tucked home, the object upright.
    let q_end = &t.waypoints.last().unwrap().positions;
    let reach = v.collision.arm_reach(&v.solver.model, q_end, &world_from_base);
    assert!(
        reach <= v.carry_radius_m + 1e-9 && v.carry_radius_m < 0.6,
        "carry reach {reach} (radius {})",
        v.carry_radius_m
    );
    let up = |q: &[f64]| (world_from_base * v.solver.fk_tool(q)).rotation * Vector3::z();
    let (lift_axis, end_axis) = (up(&t.waypoints[close + 4].positions), up(q_end));
    assert!((lift_axis.z - end_axis.z).abs() < 0.02, "turned about the vertical only: {lift_axis:?} vs {end_axis:?}");
    // Consecutive waypoints of the Cartesian motion stay on one IK branch (the fold to the
    // carry is one joint-space move, checked at the judge's steps).
    for w in t.waypoints[..t.waypoints.len() - 1].windows(2) {
        let jump = w[0].positions.iter().zip(&w[1].positions).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(jump <= 0.5, "{jump}");
    }
    let at_pre = v.tool_in_world(&t.waypoints[0].positions, &world_from_base);
    assert!(((at_pre - Vector3::from(grasp)).norm() - 0.10).abs() <= 0.01);
    // What the hand holds afterwards: the object at its pose in the tool frame at the grasp.
    let held = r.held_after.clone().expect("a pick holds its object");
    assert_eq!(held.object, "mug");
    let tool_at_grasp = world_from_base * v.solver.fk_tool(&t.waypoints[close].positions);
    let object = tool_at_grasp * pose3_to_iso(&held.tool_from_object).unwrap();
    assert!((object.translation.vector - Vector3::from(step.object_pose.translation)).norm() < 1e-9);
    // Deterministic: the same inputs give the same trajectory.
    let again = v.validate(&request(base, step), Some(&empty_grid()));
    assert_eq!(again, r);
}

/// Issue 12: a reach over a low box is judged on its height: over a 0.45 m box it is accepted,
/// through a 1.0 m wall at the same cells refused.
#[test]
fn a_reach_over_a_low_box_is_accepted_and_through_a_wall_refused() {
    let mut v = validator();
    let base = Pose2 { x: 0.0, y: 0.0, yaw: 0.0 };
    // The grasp 0.75 m up, reached over the cells between the shoulder and the hand.
    let world_from_base = pose2_to_iso(&base).unwrap();
    let tool = world_from_base * v.solver.fk_tool(&GRASP_Q);
    let elbow = world_from_base * v.solver.model.link_pose("arm_left_4_link", &GRASP_Q).unwrap();
    let (bx, by) = (0.5 * (tool.translation.x + elbow.translation.x), 0.5 * (tool.translation.y + elbow.translation.y));
    let step = pick_step(&v, &base);
    let low = with_block(empty_grid(), bx, by, 0.08, 0.45);
    let r = v.validate(&request(base, step.clone()), Some(&low));
    assert!(r.ok, "over a 0.45 m box: {:?}", r.failure);
    let wall = with_block(empty_grid(), bx, by, 0.08, 1.0);
    let f = v.validate(&request(base, step), Some(&wall)).failure.expect("through a 1.0 m wall");
    assert_eq!(f.kind, ValidationFailureKind::Collision, "{f:?}");
    assert!(f.other.as_deref().is_some_and(|o| o.starts_with("grid cell")), "{f:?}");
}

/// A box object at a pose, one part.
fn box_object(name: &str, movable: bool, c: [f64; 3], size: [f64; 3]) -> ObjectGeometry {
    ObjectGeometry {
        name: name.into(),
        pose: at([c[0], c[1], c[2] - size[2] / 2.0]),
        movable,
        parts: vec![PartGeometry { name: "body".into(), shape: PrimitiveShape::Box, size, pose: at(c) }],
        articulation: None,
    }
}

#[test]
fn failures_name_the_first_reason() {
    let mut v = validator();
    let base = Pose2 { x: 0.0, y: 0.0, yaw: 0.0 };
    let step = pick_step(&v, &base);
    // Base 3 m away: out of reach at the pre-grasp.
    let far = Pose2 { x: -3.0, y: 0.0, yaw: 0.0 };
    let f = v.validate(&request(far, step.clone()), None).failure.unwrap();
    assert_eq!(
        (f.kind, f.waypoint, f.waypoint_label.as_deref()),
        (ValidationFailureKind::OutOfReach, Some(0), Some("pre_grasp"))
    );
    // A small modelled box where the lift ends: grasping is free, the lift collides.
    let mut high_lift = step.clone();
    high_lift.motion[0].translation[2] = step.grasps[0].translation[2] + 0.3;
    let lift = high_lift.motion[0].translation;
    let mut req = request(base, high_lift);
    req.objects = vec![box_object("shelf", false, lift, [0.06; 3])];
    let f = v.validate(&req, None).failure.unwrap();
    assert_eq!(f.kind, ValidationFailureKind::Collision, "{f:?}");
    assert_eq!(f.other.as_deref(), Some("object shelf (body)"));
    assert!(f.waypoint_label.as_deref().is_some_and(|l| l.contains("motion 0")), "{:?}", f.waypoint_label);
    assert!(f.link.is_some());
    // Bad input: NaN pose, no grasps, a zero quaternion, a bad start, a place with nothing held.
    let nan = Pose2 { x: f64::NAN, y: 0.0, yaw: 0.0 };
    assert_eq!(
        v.validate(&request(nan, step.clone()), None).failure.unwrap().kind,
        ValidationFailureKind::InvalidInput
    );
    let mut no_grasps = step.clone();
    no_grasps.grasps.clear();
    let f = v.validate(&request(base, no_grasps), None).failure.unwrap();
    assert!(f.kind == ValidationFailureKind::InvalidInput && f.detail.contains("no grasps"), "{f:?}");
    let mut zero_quat = step.clone();
    zero_quat.grasps[0].rotation_xyzw = [0.0; 4];
    assert_eq!(v.validate(&request(base, zero_quat), None).failure.unwrap().kind, ValidationFailureKind::InvalidInput);
    let mut bad_start = request(base, step.clone());
    bad_start.start_configuration = Some(vec![9.0; 8]);
    let f = v.validate(&bad_start, None).failure.unwrap();
    assert!(f.kind == ValidationFailureKind::InvalidInput && f.detail.contains("start configuration"), "{f:?}");
    let mut place = step.clone();
    place.held = Some("mug".into());
    let f = v.validate(&request(base, place), None).failure.unwrap();
    assert!(f.kind == ValidationFailureKind::InvalidInput && f.detail.contains("holds nothing"), "{f:?}");
    let mut hostile = request(base, step);
    hostile.judge.contact_tolerance_m = f64::NAN;
    assert_eq!(v.validate(&hostile, None).failure.unwrap().kind, ValidationFailureKind::InvalidInput);
}

/// Issue 12: a release that may turn about the vertical is accepted where the fixed yaw is
/// refused. The held box sits 4 cm in front of the tool; its release pose is turned half round
/// about its own vertical, so that at the nominal yaw the hand would have to reach in from the
/// far side, facing the robot.
#[test]
fn a_yaw_free_release_is_accepted_where_the_fixed_yaw_is_refused() {
    let mut v = validator();
    let base = Pose2 { x: 0.0, y: 0.0, yaw: 0.0 };
    let world_from_base = pose2_to_iso(&base).unwrap();
    let tool = world_from_base * v.solver.fk_tool(&GRASP_Q);
    let tool_from_object = Isometry3::translation(0.0, 0.0, 0.04);
    let good = tool * tool_from_object;
    let p = good.translation.vector;
    let half_turn = Isometry3::from_parts(
        Translation3::from(
            Vector3::new(p.x, p.y, 0.0)
                - UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::PI) * Vector3::new(p.x, p.y, 0.0),
        ),
        UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::PI),
    );
    let release_at = half_turn * good;
    let above = Isometry3::translation(0.0, 0.0, 0.06) * release_at;
    let object = box_object("block", true, [p.x, p.y, p.z], [0.04, 0.04, 0.04]);
    let step = StepTruth {
        object: "target".into(),
        part: "top".into(),
        primitive: "place".into(),
        approach_yaw: 0.0,
        affordance_point: [p.x, p.y, p.z],
        object_pose: at([p.x, p.y, 0.0]),
        grasps: vec![],
        motion: vec![],
        free_axis_rotation: false,
        free_yaw: false,
        held: Some("block".into()),
        release: vec![to_pose3(&above), to_pose3(&release_at)],
        reference_base: None,
    };
    let mut req = request(base, step);
    req.objects = vec![object];
    req.held = Some(HeldObject { object: "block".into(), tool_from_object: to_pose3(&tool_from_object) });
    let fixed = v.validate(&req, Some(&empty_grid()));
    assert!(!fixed.ok, "the half-turned release at its fixed yaw must be refused");
    req.step.free_yaw = true;
    let free = v.validate(&req, Some(&empty_grid()));
    assert!(free.ok, "{:?}", free.failure);
    assert!(free.yaw_offset_rad.abs() >= 15f64.to_radians() - 1e-9, "turned: {}", free.yaw_offset_rad);
    let t = free.trajectory.unwrap();
    // Turned about the vertical through the release point: the block is let go where it should be.
    let released = world_from_base * v.solver.fk_tool(&t.waypoints.last().unwrap().positions) * tool_from_object;
    assert!((released.translation.vector - release_at.translation.vector).norm() < 0.006, "{:?}", released.translation);
    let last = t.waypoints.last().unwrap();
    assert!(last.detach && last.gripper == Some(GripperAction::Open) && t.waypoints.iter().all(|w| w.attach.is_none()));
    assert!(free.held_after.is_none(), "released");
}

/// Issue 12: a door arc that a plain seed-from-the-previous-solution loses (the Cartesian step
/// is coarse on purpose: one 0.7 rad step) is solved continuously once restarts near the
/// previous solution and halved steps keep the branch.
#[test]
fn a_door_arc_that_needs_a_reseed_is_solved_on_one_branch() {
    let base = Pose2 { x: 0.0, y: 0.0, yaw: 0.0 };
    let v0 = validator();
    let world_from_base = pose2_to_iso(&base).unwrap();
    let grasp = world_from_base * v0.solver.fk_tool(&GRASP_Q);
    // A vertical hinge 0.45 m to the side of the handle, the handle swinging towards the robot.
    let hinge = grasp.translation.vector + Vector3::new(0.05, 0.45, 0.0);
    let arc: Vec<Pose3> = (1..=4)
        .map(|k| {
            let r = UnitQuaternion::from_euler_angles(0.0, 0.0, -0.7 * k as f64 / 4.0);
            to_pose3(&(Isometry3::from_parts(Translation3::from(hinge - r * hinge), r) * grasp))
        })
        .collect();
    let mut step = pick_step(&v0, &base);
    step.primitive = "open_revolute".into();
    step.motion = arc;
    let coarse = ValidatorConfig {
        max_cartesian_step_m: 1.0,
        max_cartesian_step_rad: 1.0,
        max_joint_step: 0.3,
        ..ValidatorConfig::default()
    };
    let plain = ValidatorConfig { tracking_restarts: 0, tracking_halvings: 0, ..coarse.clone() };
    let mut v = Validator::from_model(model(), plain).unwrap();
    let f =
        v.validate(&request(base, step.clone()), Some(&empty_grid())).failure.expect("plain seeding loses the branch");
    assert!(f.detail.contains("no continuous IK branch"), "{f:?}");
    let mut v = Validator::from_model(model(), coarse).unwrap();
    let r = v.validate(&request(base, step), Some(&empty_grid()));
    assert!(r.ok, "{:?}", r.failure);
    for w in r.trajectory.unwrap().waypoints.windows(2) {
        let jump = w[0].positions.iter().zip(&w[1].positions).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(jump <= 0.3 + 1e-9, "{jump}");
    }
}

#[test]
fn free_axis_grasp_is_solved_for_any_roll() {
    let mut v = validator();
    let base = Pose2 { x: 0.0, y: 0.0, yaw: 0.0 };
    let mut step = pick_step(&v, &base);
    step.free_axis_rotation = true;
    // Roll the grasps (and the lift) about their approach axis: full 6-DoF would be another target.
    let roll = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 2.5);
    for p in step.grasps.iter_mut().chain(step.motion.iter_mut()) {
        let t = pose3_to_iso(p).unwrap() * roll;
        *p = to_pose3(&t);
    }
    let r = v.validate(&request(base, step), None);
    assert!(r.ok, "{:?}", r.failure);
}

fn send<M: Encode + Message>(op: &mut dyn Operator, input: &str, msg: &M, out: &mut Captured) {
    let body = msg.encode_body().unwrap().to_vec();
    let mut ctx = Context::new("ik", 1, out);
    op.on_input(received(input, &M::KIND, &body), &mut ctx).unwrap();
}

#[test]
fn validator_operator_waits_for_the_map_then_answers_in_order() {
    let v = validator();
    let base_a = Pose2 { x: 0.0, y: 0.0, yaw: 0.0 };
    let base_b = Pose2 { x: 5.0, y: 0.0, yaw: 0.0 };
    let step = pick_step(&v, &base_a);
    let mut op = IkValidatorOp::with_validator(v);
    let mut out = Captured::default();
    send(&mut op, "request", &ValidationRequest { request: 1, ..request(base_a, step.clone()) }, &mut out);
    send(&mut op, "request", &ValidationRequest { request: 2, ..request(base_b, step.clone()) }, &mut out);
    assert!(out.sent.is_empty(), "nothing before the map");
    send(&mut op, "occupancy", &empty_grid(), &mut out);
    let results: Vec<ValidationResult> = out.decoded("result");
    assert_eq!(results.len(), 2);
    assert!(results[0].ok && results[0].request == 1 && results[0].base_pose == base_a);
    assert!(
        !results[1].ok
            && results[1].request == 2
            && results[1].failure.as_ref().unwrap().kind == ValidationFailureKind::OutOfReach
    );
    // A request left pending when the inputs end is an error naming what was missing.
    let mut op = IkValidatorOp::with_validator(validator());
    let mut out = Captured::default();
    send(&mut op, "request", &request(base_a, step), &mut out);
    let mut ctx = Context::new("ik", 1, &mut out);
    let e = op.on_upstream_closed(&mut ctx).expect_err("pending request is an error").to_string();
    assert!(e.contains("occupancy"), "{e}");
}

#[test]
fn registry_knows_both_operators_and_rejects_bad_configs() {
    let mut r = Registry::new();
    dataflow_kinematics::register(&mut r);
    let d = r.get("ik-validator").unwrap();
    let ports = (d.ports)(&serde_json::Value::Null).unwrap();
    let names: Vec<&str> = ports.inputs.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(names, ["request", "occupancy"]);
    assert!((d.ports)(&serde_json::json!({"bogus": 1})).is_err());
    let e = (d.build)(&serde_json::json!({"urdf_path": "/nonexistent/t.urdf"})).err().expect("missing URDF refused");
    assert!(e.path == "urdf_path" && e.message.contains("/nonexistent/t.urdf"), "{e}");
    let e = (d.build)(&serde_json::json!({"max_joint_step": -1.0})).err().expect("a negative step refused");
    assert_eq!(e.path, "max_joint_step", "{e}");
    let q = r.get("ik-reachability").unwrap();
    assert_eq!((q.ports)(&serde_json::json!({"use_occupancy": true})).unwrap().inputs.len(), 2);
}

#[test]
fn reachability_query_finds_the_base_poses_that_reach_and_caches() {
    let v = validator();
    let base = Pose2 { x: 0.0, y: 0.0, yaw: 0.0 };
    let grasp = pick_step(&v, &base).grasps[0];
    let query = ReachabilityQuery {
        query_id: 1,
        grasp,
        free_axis_rotation: false,
        center: [0.0, 0.0],
        half_extent_m: 1.0,
        step_m: 0.25,
        yaws: vec![0.0],
    };
    let mut op = IkReachabilityOp::with_core(Reachability::new(v), false);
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
fn the_home_configuration_is_free_and_tool_frame_matches_the_simulator() {
    let v = validator();
    assert_eq!(v.config.start_configuration, HOME);
    let m = model();
    assert!(v.collision.clone().self_contacts(&m, &HOME).is_empty());
    // sim_bridge/robot.py: world_from_grasp = grasping_frame @ [R | (0, 0.035, 0)], R columns
    // (grasp axes in the hand frame) x = hand z, y = hand x, z = hand y.
    let hand = m.fk_tip(&HOME);
    let tool = v.solver.fk_tool(&HOME);
    let hand_rot = hand.rotation.to_rotation_matrix();
    let tool_rot = tool.rotation.to_rotation_matrix();
    let (hx, hy, hz) = (
        hand_rot.matrix().column(0).into_owned(),
        hand_rot.matrix().column(1).into_owned(),
        hand_rot.matrix().column(2).into_owned(),
    );
    assert!((tool_rot.matrix().column(0) - hz).norm() < 1e-12);
    assert!((tool_rot.matrix().column(1) - hx).norm() < 1e-12);
    assert!((tool_rot.matrix().column(2) - hy).norm() < 1e-12);
    assert!((tool.translation.vector - (hand.translation.vector + hy * 0.035)).norm() < 1e-12);
    // A bad start configuration is refused.
    let bad = ValidatorConfig { start_configuration: vec![9.0; 8], ..ValidatorConfig::default() };
    assert!(Validator::from_model(m, bad).is_err());
}

/// The transit from where the arm is to the first waypoint is checked against the world, as
/// the judge moves the arm along it.
#[test]
fn the_transit_from_the_start_configuration_is_checked_against_the_world() {
    let base = Pose2 { x: 0.0, y: 0.0, yaw: 0.0 };
    // One branch, so that the box cannot be avoided by starting on another.
    let mut v = Validator::from_model(
        model(),
        ValidatorConfig { pregrasp_candidates: 1, carry_distance_m: 0.0, ..ValidatorConfig::default() },
    )
    .unwrap();
    let step = pick_step(&v, &base);
    let free = v.validate(&request(base, step.clone()), None);
    assert!(free.ok, "{:?}", free.failure);
    // A box where the hand passes half way from the start to the pre-grasp.
    let q_pre = &free.trajectory.as_ref().unwrap().waypoints[0].positions;
    let q_mid: Vec<f64> = HOME.iter().zip(q_pre).map(|(a, b)| 0.5 * (a + b)).collect();
    let hand = v.solver.model.link_pose("hand_left_palm_link", &q_mid).unwrap() * nalgebra::Point3::new(0.06, 0.0, 0.0);
    let mut req = request(base, step);
    req.objects = vec![box_object("in_the_way", false, [hand.x, hand.y, hand.z], [0.06; 3])];
    let f = v.validate(&req, None).failure.expect("transit collides");
    assert_eq!(
        (f.kind, f.waypoint, f.other.as_deref()),
        (ValidationFailureKind::Collision, Some(0), Some("object in_the_way (body)"))
    );
    assert!(f.detail.contains("on the way to it"), "{}", f.detail);
    // From another start the same box is not on the way.
    let mut from_elsewhere = req.clone();
    from_elsewhere.start_configuration = Some(q_pre.clone());
    let r = v.validate(&from_elsewhere, None);
    assert!(r.ok, "{:?}", r.failure);
}
