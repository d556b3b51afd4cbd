//! FK against pybullet, IK round trips, reach rejection, joint limits, collisions, bad URDFs.
// `.err().expect(..)` rather than `expect_err`: on failure the latter would print the whole
// robot model (hundreds of kB).
#![allow(clippy::err_expect)]

use std::path::Path;
use std::sync::OnceLock;

use dataflow_api::messages::sensor::{OccupancyGrid, Pose3};
use dataflow_api::messages::sim::{JudgeSettings, ObjectGeometry, PartGeometry, PrimitiveShape};
use dataflow_kinematics::collision::{CollisionConfig, CollisionModel, Contact};
use dataflow_kinematics::error::ModelError;
use dataflow_kinematics::ik::{IkConfig, IkError, IkSolver, IkTarget, default_tip_from_tool};
use dataflow_kinematics::model::{RobotModel, TIAGO_LEFT_CHAIN, TIAGO_LEFT_TIP, find_tiago_urdf};
use dataflow_kinematics::scene::{SceneSettings, Situation, World};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

fn model() -> &'static RobotModel {
    static M: OnceLock<RobotModel> = OnceLock::new();
    M.get_or_init(|| {
        RobotModel::tiago_left(&find_tiago_urdf(None, None).expect("URDF installed")).expect("model loads")
    })
}

fn collision() -> CollisionModel {
    static C: OnceLock<CollisionModel> = OnceLock::new();
    C.get_or_init(|| CollisionModel::build(model(), &CollisionConfig::default()).expect("collision model")).clone()
}

fn pose(v: &serde_json::Value) -> Isometry3<f64> {
    let t: Vec<f64> = serde_json::from_value(v["translation"].clone()).unwrap();
    let r: Vec<f64> = serde_json::from_value(v["rotation_xyzw"].clone()).unwrap();
    Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_quaternion(Quaternion::new(r[3], r[0], r[1], r[2])),
    )
}

#[test]
fn fk_matches_pybullet_fixture() {
    let text =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/fk_pybullet.json")).unwrap();
    let fixture: serde_json::Value = serde_json::from_str(&text).unwrap();
    let m = model();
    let samples = fixture["samples"].as_array().unwrap();
    assert!(samples.len() >= 10);
    let mut worst = (0.0f64, 0.0f64);
    for s in samples {
        let q: Vec<f64> = serde_json::from_value(s["q"].clone()).unwrap();
        for (link, want) in s["links"].as_object().unwrap() {
            let want = pose(want);
            let got = if link == TIAGO_LEFT_TIP { m.fk_tip(&q) } else { m.link_pose(link, &q).unwrap() };
            let dp = (got.translation.vector - want.translation.vector).norm();
            let dr = got.rotation.angle_to(&want.rotation);
            worst = (worst.0.max(dp), worst.1.max(dr));
            assert!(dp < 1e-6 && dr < 1e-6, "{link}: {dp} m, {dr} rad at q = {q:?}");
        }
    }
    eprintln!("worst FK difference vs pybullet: {:.2e} m, {:.2e} rad", worst.0, worst.1);
}

fn solver(seed: u64) -> IkSolver {
    IkSolver::new(model().clone(), default_tip_from_tool(), IkConfig::default(), seed)
}

#[test]
fn ik_round_trip_on_random_reachable_targets() {
    let mut s = solver(11);
    for free in [false, true] {
        for _ in 0..40 {
            let q_true = s.random_q();
            let seed = s.random_q();
            let mut base_from_tool = s.fk_tool(&q_true);
            if free {
                // Any rotation about the approach axis must be accepted.
                base_from_tool *= UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 1.1);
            }
            let target = IkTarget { base_from_tool, free_axis_rotation: free };
            let sol = s.solve(&target, &seed).unwrap_or_else(|e| panic!("q_true {q_true:?}: {e}"));
            let (dp, dr) = IkSolver::pose_error(&target, &s.fk_tool(&sol.q));
            assert!(dp <= 0.005 && dr <= 5f64.to_radians(), "{dp} m {dr} rad");
            assert!(model().within_limits(&sol.q, 0.0), "{:?} outside limits", sol.q);
            if !free {
                // The full pose is met, not just the axis.
                let full = IkTarget { base_from_tool, free_axis_rotation: false };
                assert!(IkSolver::pose_error(&full, &s.fk_tool(&sol.q)).1 <= 5f64.to_radians());
            }
        }
    }
}

#[test]
fn target_3m_away_is_out_of_reach() {
    let mut s = solver(1);
    let seed = s.random_q();
    for (x, y, z) in [(3.0, 0.0, 1.0), (0.0, 3.0, 0.8), (-2.1, -2.1, 1.0)] {
        let target = IkTarget { base_from_tool: Isometry3::translation(x, y, z), free_axis_rotation: false };
        match s.solve(&target, &seed) {
            Err(IkError::OutOfReach { distance_m, reach_m }) => {
                assert!(distance_m > reach_m && reach_m < 1.5, "{distance_m} {reach_m}")
            }
            other => panic!("expected out of reach, got {other:?}"),
        }
    }
    // NaN targets and bad seeds are typed errors, not panics.
    let nan = IkTarget { base_from_tool: Isometry3::translation(f64::NAN, 0.0, 1.0), free_axis_rotation: false };
    assert!(matches!(s.solve(&nan, &seed), Err(IkError::InvalidTarget(_))));
    let ok = IkTarget { base_from_tool: s.fk_tool(&seed), free_axis_rotation: false };
    assert!(matches!(s.solve(&ok, &[0.0; 3]), Err(IkError::InvalidSeed(_))));
}

#[test]
fn targets_at_the_joint_limits_are_solved_within_limits() {
    let m = model();
    let mut s = solver(5);
    let (lo, hi) = (m.lower(), m.upper());
    // Alternate every joint between its limits, and pin one joint at a time at each limit.
    let mut cases: Vec<Vec<f64>> = vec![
        (0..8).map(|k| if k % 2 == 0 { lo[k] } else { hi[k] }).collect(),
        (0..8).map(|k| if k % 2 == 0 { hi[k] } else { lo[k] }).collect(),
    ];
    for k in 0..8 {
        for limit in [lo[k], hi[k]] {
            let mut q = s.random_q();
            q[k] = limit;
            cases.push(q);
        }
    }
    for q_true in cases {
        let target = IkTarget { base_from_tool: s.fk_tool(&q_true), free_axis_rotation: false };
        let seed = s.random_q();
        let sol = s.solve(&target, &seed).unwrap_or_else(|e| panic!("q_true {q_true:?}: {e}"));
        assert!(m.within_limits(&sol.q, 0.0));
        let (dp, dr) = IkSolver::pose_error(&target, &s.fk_tool(&sol.q));
        assert!(dp <= 0.005 && dr <= 5f64.to_radians());
    }
}

/// An arm pose reaching forward and to the left, clear of the body (checked below).
const FREE_Q: [f64; 8] = [0.2, 0.5, 0.3, 0.0, 1.2, 0.0, 0.0, 0.0];

const JUDGE: JudgeSettings = JudgeSettings { contact_tolerance_m: 0.005, joint_step: 0.03 };

/// A box object (one part) centred at `c` with half extents `h`.
fn box_object(name: &str, c: [f64; 3], h: f64) -> ObjectGeometry {
    let at = |t: [f64; 3]| Pose3 { translation: t, rotation_xyzw: [0.0, 0.0, 0.0, 1.0] };
    ObjectGeometry {
        name: name.into(),
        pose: at([c[0], c[1], c[2] - h]),
        movable: false,
        parts: vec![PartGeometry { name: "body".into(), shape: PrimitiveShape::Box, size: [2.0 * h; 3], pose: at(c) }],
        articulation: None,
    }
}

fn world(grid: Option<&OccupancyGrid>, objects: &[ObjectGeometry]) -> World {
    let nowhere = Isometry3::translation(50.0, 50.0, 0.0);
    World::build(grid, objects, &JUDGE, None, "none", &nowhere, &[], &SceneSettings::default()).expect("world")
}

fn check(c: &mut CollisionModel, q: &[f64], base: &Isometry3<f64>, world: &World) -> Option<Contact> {
    let tool = base * solver(0).fk_tool(q);
    c.check_world(model(), q, base, &tool, world, &Situation::default(), true)
}

#[test]
fn hand_inside_a_box_collides_and_a_free_pose_is_free() {
    let m = model();
    let mut c = collision();
    let base = Isometry3::identity();
    assert_eq!(check(&mut c, &FREE_Q, &base, &world(None, &[])), None, "FREE_Q must be free of self-collision");
    let hand = m.link_pose("hand_left_palm_link", &FREE_Q).unwrap();
    let far = box_object("far", [3.0, 3.0, 0.5], 0.2);
    assert_eq!(check(&mut c, &FREE_Q, &base, &world(None, std::slice::from_ref(&far))), None);
    // A 4 cm box in the middle of the palm (6 cm out of the palm frame along the fingers).
    let palm_centre = hand * nalgebra::Point3::new(0.06, 0.0, 0.0);
    let around_hand = box_object("box", [palm_centre.x, palm_centre.y, palm_centre.z], 0.02);
    let both = world(None, &[far, around_hand.clone()]);
    let contact = check(&mut c, &FREE_Q, &base, &both).expect("hand in a box collides");
    assert_eq!(contact.other, "object box (body)");
    assert!(contact.link.starts_with("hand_left"), "{}", contact.link);
    // The hand may touch it when it is what the hand grasps (the judge's rule).
    let tool = base * solver(0).fk_tool(&FREE_Q);
    let grasping = Situation { hand_may_touch: vec![1], ..Situation::default() };
    assert_eq!(c.check_world(m, &FREE_Q, &base, &tool, &both, &grasping, true), None);
    // The same box moved with the base: a base 1 m further along x moves the hand out of it.
    assert_eq!(
        check(
            &mut c,
            &FREE_Q,
            &Isometry3::translation(1.0, 0.0, 0.0),
            &world(None, std::slice::from_ref(&around_hand))
        ),
        None
    );
    // One contact tolerance: moved up out of the hand, the box is free from some height d0
    // without a margin; with the judge's 5 mm it is still hit at d0 and free 6 mm higher.
    let raised = |d: f64| box_object("near", [palm_centre.x, palm_centre.y, palm_centre.z + d], 0.02);
    let free_with = |tol: f64, d: f64| {
        let judge = JudgeSettings { contact_tolerance_m: tol, ..JUDGE };
        let w = World::build(
            None,
            &[raised(d)],
            &judge,
            None,
            "none",
            &Isometry3::translation(50.0, 50.0, 0.0),
            &[],
            &SceneSettings::default(),
        )
        .unwrap();
        check(&mut collision(), &FREE_Q, &base, &w).is_none()
    };
    let d0 = (0..400).map(|k| 0.001 * k as f64).find(|&d| free_with(0.0, d)).expect("a box high enough is free");
    assert!(!free_with(0.005, d0 + 0.001), "within the margin at {d0} m");
    assert!(free_with(0.005, d0 + 0.006), "clear of the margin");
    // Self-collision: the arm folded into the torso is found.
    let mut folded = None;
    let mut s = solver(3);
    for _ in 0..200 {
        let q = s.random_q();
        if let Some(k) = check(&mut c, &q, &base, &world(None, &[])) {
            folded = Some(k);
            break;
        }
    }
    assert!(folded.is_some_and(|k| k.self_collision), "random poses include self-collisions");
}

/// arm_left_1 at its upper limit, arm_left_2 at 1.29 rad: arm_left_2 sits in the concave space
/// of the torso core (a union of 10 boxes). pybullet (`getClosestPoints`, the core as its real
/// triangle mesh, arm_left_2 as its hull): 15.5 mm apart; against the hull of the whole core
/// mesh: 6.0 mm deep.
const TORSO_GAP_Q: [f64; 8] = [0.0, 1.57, 1.29, 0.0, 0.0, 0.0, 0.0, 0.0];

#[test]
fn the_torso_core_is_checked_as_its_parts_not_as_their_hull() {
    use dataflow_kinematics::collision::to_parry_pose;
    use dataflow_kinematics::mesh;
    use parry3d::math::Vec3;
    use parry3d::shape::ConvexPolyhedron;
    let m = model();
    let mut c = collision();
    let core = c.links.iter().find(|l| l.name == "torso_lift_link#0").expect("the torso core element");
    assert_eq!(core.shapes.len(), 10, "the core DAE is 10 separate boxes / quads");
    let meshes = "package://example-robot-data/robots/tiago_description/meshes";
    let hull = |file: &str, scale: [f64; 3], parts: bool| -> Vec<ConvexPolyhedron> {
        let path = mesh::resolve_uri(&format!("{meshes}/{file}"), &m.urdf_path).unwrap();
        let groups = if parts { mesh::read_parts(&path).unwrap() } else { vec![mesh::read_vertices(&path).unwrap()] };
        groups
            .iter()
            .filter_map(|g| {
                let pts: Vec<Vec3> = g
                    .iter()
                    .map(|v| Vec3::new((v[0] * scale[0]) as f32, (v[1] * scale[1]) as f32, (v[2] * scale[2]) as f32))
                    .collect();
                ConvexPolyhedron::from_convex_hull(&pts)
            })
            .collect()
    };
    let arm_2 = &hull("arm/arm_2_collision.dae", [1.0, 1.0, -1.0], false)[0];
    let hits = |torso: &[ConvexPolyhedron]| {
        let (t, a) = (
            to_parry_pose(&m.link_pose("torso_lift_link", &TORSO_GAP_Q).unwrap()),
            to_parry_pose(&m.link_pose("arm_left_2_link", &TORSO_GAP_Q).unwrap()),
        );
        torso.iter().any(|s| parry3d::query::intersection_test(&t, s, &a, arm_2).is_ok_and(|r| r.intersecting))
    };
    assert!(
        hits(&hull("torso/torso_lift_collision_core.dae", [1.0; 3], false)),
        "the hull of the whole core swallows arm_left_2 here"
    );
    assert!(!hits(&hull("torso/torso_lift_collision_core.dae", [1.0; 3], true)), "its parts do not");
    let checked =
        c.pairs.iter().any(|&(a, b)| c.links[a].name == "arm_left_2_link" && c.links[b].name == "torso_lift_link#0");
    assert!(checked, "the pair stays checked (no exclusion)");
    let contacts = c.self_contacts(m, &TORSO_GAP_Q);
    assert!(!contacts.iter().any(|(a, b)| a == "arm_left_2_link" && b.starts_with("torso_lift_link")), "{contacts:?}");
}

/// A grid with one occupied cell under the palm, its column `top` metres high (or no heights).
fn one_cell_grid(top: Option<f32>) -> (OccupancyGrid, u32, u32) {
    let hand = model().link_pose("hand_left_palm_link", &FREE_Q).unwrap().translation.vector;
    let (w, h, res) = (40u32, 40u32, 0.05f32);
    let mut cells = vec![0u8; (w * h) as usize];
    let col = ((hand.x + 1.0) / res as f64).floor() as u32;
    let row = ((hand.y + 1.0) / res as f64).floor() as u32;
    cells[(row * w + col) as usize] = 100;
    let heights = top.map(|t| cells.iter().map(|&c| if c == 100 { t } else { 0.0 }).collect());
    (OccupancyGrid { width: w, height: h, resolution: res, origin_x: -1.0, origin_y: -1.0, cells, heights }, col, row)
}

#[test]
fn occupied_grid_cell_under_the_hand_collides_up_to_its_height() {
    let m = model();
    let mut c = collision();
    let base = Isometry3::identity();
    let hand = m.link_pose("hand_left_palm_link", &FREE_Q).unwrap().translation.vector;
    let (tall, col, row) = one_cell_grid(Some((hand.z + 0.2) as f32));
    let hit = check(&mut c, &FREE_Q, &base, &world(Some(&tall), &[])).expect("column through the hand");
    assert!(hit.other.starts_with(&format!("grid cell ({col}, {row})")), "{}", hit.other);
    let (low, _, _) = one_cell_grid(Some((hand.z - 0.25) as f32));
    assert_eq!(
        check(&mut c, &FREE_Q, &base, &world(Some(&low), &[])),
        None,
        "a low obstacle under the hand is not hit"
    );
    // Without heights (or NaN) a column is as tall as anything.
    let (plain, _, _) = one_cell_grid(None);
    assert!(check(&mut c, &FREE_Q, &base, &world(Some(&plain), &[])).is_some());
    let (unknown, _, _) = one_cell_grid(Some(f32::NAN));
    assert!(check(&mut c, &FREE_Q, &base, &world(Some(&unknown), &[])).is_some());
    // The cells under a modelled object stand at the height it stands on: the object's own
    // geometry replaces its column (here: a 4 cm box standing on a 0.3 m high cell, beside the hand).
    let beside = box_object("beside", [hand.x + 0.3, hand.y, 0.32], 0.02);
    let (column, _, _) = one_cell_grid(Some((hand.z + 0.2) as f32));
    let mut grid = column.clone();
    let i = ((hand.y + 1.0) / 0.05).floor() as usize * 40 + ((hand.x + 0.3 + 1.0) / 0.05).floor() as usize;
    grid.cells[i] = 100;
    grid.heights.as_mut().unwrap()[i] = 2.0;
    let w = world(Some(&grid), &[beside]);
    assert_eq!(w.columns.as_ref().unwrap().top[i], 0.3, "lowered to the object's base");
}

#[test]
fn bad_urdfs_give_clear_errors() {
    let missing = find_tiago_urdf(Some(Path::new("/nonexistent/tiago_dual.urdf")), None).unwrap_err();
    assert!(
        matches!(missing, ModelError::UrdfNotFound { .. })
            && missing.to_string().contains("/nonexistent/tiago_dual.urdf"),
        "{missing}"
    );
    let no_repo = find_tiago_urdf(None, Some(Path::new("/nonexistent-repo")));
    if std::env::var_os("TIAGO_URDF").is_none() {
        let e = no_repo.unwrap_err().to_string();
        assert!(e.contains("/nonexistent-repo/.venv/lib/python3*/site-packages"), "{e}");
    }
    let unreadable = RobotModel::tiago_left(Path::new("/nonexistent/x.urdf")).err().expect("refused");
    assert!(matches!(unreadable, ModelError::UrdfRead { .. }), "{unreadable}");

    let p = Path::new("bad.urdf");
    let malformed = RobotModel::from_urdf_str("<robot name='x'><link name='a'>", p, &TIAGO_LEFT_CHAIN, TIAGO_LEFT_TIP)
        .err()
        .expect("refused");
    assert!(
        matches!(malformed, ModelError::UrdfMalformed { .. }) && malformed.to_string().contains("bad.urdf"),
        "{malformed}"
    );
    let not_xml =
        RobotModel::from_urdf_str("this is not xml", p, &TIAGO_LEFT_CHAIN, TIAGO_LEFT_TIP).err().expect("refused");
    assert!(matches!(not_xml, ModelError::UrdfMalformed { .. }), "{not_xml}");

    let text = std::fs::read_to_string(&model().urdf_path).unwrap();
    let mut chain = TIAGO_LEFT_CHAIN.to_vec();
    chain[3] = "arm_left_9_joint";
    let e = RobotModel::from_urdf_str(&text, p, &chain, TIAGO_LEFT_TIP).err().expect("missing joint refused");
    assert!(matches!(&e, ModelError::MissingJoint { joint, .. } if joint == "arm_left_9_joint"), "{e}");
    // A joint renamed away in the file itself.
    let renamed = text.replace("\"arm_left_4_joint\"", "\"arm_left_4_joint_renamed\"");
    let e =
        RobotModel::from_urdf_str(&renamed, p, &TIAGO_LEFT_CHAIN, TIAGO_LEFT_TIP).err().expect("renamed joint refused");
    assert!(e.to_string().contains("arm_left_4_joint"), "{e}");
    // Chain out of order, and a tip that does not ride on the last joint.
    let mut swapped = TIAGO_LEFT_CHAIN.to_vec();
    swapped.swap(2, 3);
    assert!(matches!(
        RobotModel::from_urdf_str(&text, p, &swapped, TIAGO_LEFT_TIP).err(),
        Some(ModelError::NotSerial(_))
    ));
    match RobotModel::from_urdf_str(&text, p, &TIAGO_LEFT_CHAIN[..7], TIAGO_LEFT_TIP) {
        Err(ModelError::NotSerial(e)) => assert!(e.contains("arm_left_7_joint"), "{e}"),
        Err(e) => panic!("wrong error {e}"),
        Ok(_) => panic!("a chain without arm_left_7_joint must be refused"),
    }
    let e = RobotModel::from_urdf_str(&text, p, &TIAGO_LEFT_CHAIN, "no_such_link").err().expect("missing tip refused");
    assert!(matches!(e, ModelError::MissingLink { .. }), "{e}");
}

#[test]
fn reach_bound_is_conservative() {
    let m = model();
    let bound = m.reach_bound();
    let mut s = solver(9);
    for _ in 0..2000 {
        let q = s.random_q();
        let p = m.fk_tip(&q).translation.vector;
        assert!(bound.distance_to_axis(&p) <= bound.radius + 1e-9);
    }
}
