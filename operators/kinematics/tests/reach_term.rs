//! The reachability term (issue 13) on real scenes: the ground truth and the *perceived*
//! obstacle map (`local_map/obstacles`) of the reference recordings (`recordings/`), whose
//! steps carry the scene author's `reference_base` (used here as the known-good base, never by
//! the term).

use std::path::PathBuf;
use std::sync::OnceLock;

use dataflow_api::message::Decode;
use dataflow_api::messages::sensor::{OccupancyGrid, Pose2};
use dataflow_api::messages::sim::{GroundTruth, StepTruth, Task};
use dataflow_kinematics::ik::{IkError, IkSolver, IkTarget, default_tip_from_tool};
use dataflow_kinematics::model::{RobotModel, find_tiago_urdf};
use dataflow_kinematics::reach_term::{ReachError, ReachStep, ReachTerm, ReachTermConfig};
use dataflow_kinematics::validator::{pose2_to_iso, pose3_to_iso};

fn model() -> RobotModel {
    static M: OnceLock<RobotModel> = OnceLock::new();
    M.get_or_init(|| RobotModel::tiago_left(&find_tiago_urdf(None, None).unwrap()).unwrap()).clone()
}

fn term(threads: usize) -> ReachTerm {
    ReachTerm::from_model(model(), ReachTermConfig { threads, ..ReachTermConfig::default() }).unwrap()
}

/// One recorded trial: its task, ground truth and the perceived obstacle map of each step.
struct Recorded {
    task: Task,
    truth: GroundTruth,
    obstacles: Vec<OccupancyGrid>,
}

fn recorded(file: &str) -> Recorded {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../recordings").join(file);
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let (mut task, mut truth, mut obstacles) = (None, None, Vec::new());
    let mut messages: Vec<_> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| !m.channel.metadata.contains_key("view_of"))
        .collect();
    messages.sort_by_key(|m| m.log_time);
    for m in messages {
        match m.channel.topic.as_str() {
            "/sim/task" if task.is_none() => task = Some(Task::decode_body(&m.data).unwrap()),
            "/sim/ground_truth" if truth.is_none() => truth = Some(GroundTruth::decode_body(&m.data).unwrap()),
            "/local_map/obstacles" => obstacles.push(OccupancyGrid::decode_body(&m.data).unwrap()),
            _ => {}
        }
    }
    Recorded { task: task.expect("a task"), truth: truth.expect("ground truth"), obstacles }
}

fn open_cabinet() -> &'static Recorded {
    static R: OnceLock<Recorded> = OnceLock::new();
    R.get_or_init(|| recorded("open_cabinet_t0_320x180.mcap"))
}

fn throw_can() -> &'static Recorded {
    static R: OnceLock<Recorded> = OnceLock::new();
    R.get_or_init(|| recorded("throw_can_t0_320x180.mcap"))
}

/// The step's inputs as the sampler gives them: G_t and its flags, p_t, g (here the true
/// affordance point: the VLM's choice in a run).
fn step_of<'a>(r: &'a Recorded, k: usize, obstacles: &'a OccupancyGrid) -> ReachStep<'a> {
    let s: &StepTruth = &r.truth.steps[k];
    ReachStep {
        obstacles,
        grasps: &s.grasps,
        free_axis_rotation: s.free_axis_rotation,
        free_yaw: s.free_yaw,
        yaw_axis: r.task.steps[k].position,
        target_point: s.affordance_point,
        seed: 7,
    }
}

fn reference(r: &Recorded, k: usize) -> Pose2 {
    r.truth.steps[k].reference_base.expect("the scene's reference base")
}

/// The first grasp's IK at `base` with the term's settings, without collisions: why it fails.
fn ik_failure(r: &Recorded, k: usize, base: &Pose2) -> Option<IkError> {
    let s = &r.truth.steps[k];
    let mut solver = IkSolver::new(model(), default_tip_from_tool(), ReachTermConfig::default().ik, 7);
    let mid: Vec<f64> = model().joints.iter().map(|j| 0.5 * (j.lower + j.upper)).collect();
    let target = IkTarget {
        base_from_tool: pose2_to_iso(base).unwrap().inverse() * pose3_to_iso(&s.grasps[0]).unwrap(),
        free_axis_rotation: s.free_axis_rotation,
    };
    solver.solve(&target, &mid).err()
}

#[test]
fn a_base_beyond_the_arms_reach_scores_zero() {
    let r = open_cabinet();
    let mut t = term(1);
    t.begin_step(&step_of(r, 0, &r.obstacles[0])).unwrap();
    let g = r.truth.steps[0].grasps[0].translation;
    let reference = reference(r, 0);
    // 2 m from the handle, facing it: far beyond the arm's reach bound.
    let away = [reference.x - g[0], reference.y - g[1]];
    let n = away[0].hypot(away[1]);
    let far = Pose2 { x: g[0] + 2.0 * away[0] / n, y: g[1] + 2.0 * away[1] / n, yaw: reference.yaw };
    assert!(
        matches!(ik_failure(r, 0, &far), Some(IkError::OutOfReach { .. })),
        "the far base is beyond the reach bound"
    );
    assert_eq!(t.scores(&[far]).unwrap(), vec![0.0]);
}

#[test]
fn the_reference_base_scores_higher_than_a_base_at_the_joint_limits() {
    let r = open_cabinet();
    let mut t = term(2);
    t.begin_step(&step_of(r, 0, &r.obstacles[0])).unwrap();
    let good = reference(r, 0);
    // The same spot turned so that the handle is on the robot's right: the left arm's joints
    // run into their limits reaching across (checked below, not assumed).
    let turned = Pose2 { yaw: good.yaw + 100f64.to_radians(), ..good };
    assert!(matches!(ik_failure(r, 0, &turned), Some(IkError::JointLimits { .. })), "{:?}", ik_failure(r, 0, &turned));
    let s = t.scores(&[good, turned]).unwrap();
    assert!(s[0] > 0.5 && s[0] <= 1.0, "the reference base: every grasp solved, with room to the limits: {}", s[0]);
    assert!(s[0] > s[1], "reference {} vs joint limits {}", s[0], s[1]);
    assert_eq!(s[1], 0.0);
}

#[test]
fn scores_are_smooth_near_the_reference_and_fall_with_distance() {
    let r = open_cabinet();
    let mut t = term(2);
    t.begin_step(&step_of(r, 0, &r.obstacles[0])).unwrap();
    let good = reference(r, 0);
    let g = r.truth.steps[0].grasps[0].translation;
    // Bases on the line from the handle through the reference, facing the handle.
    let dir = [good.x - g[0], good.y - g[1]];
    let n = dir[0].hypot(dir[1]);
    let bases: Vec<Pose2> = (0..12)
        .map(|i| 0.4 + 0.05 * i as f64)
        .map(|d| Pose2 { x: g[0] + d * dir[0] / n, y: g[1] + d * dir[1] / n, yaw: good.yaw })
        .collect();
    let s = t.scores(&bases).unwrap();
    let distinct: std::collections::BTreeSet<u64> = s.iter().filter(|v| **v > 0.0).map(|v| v.to_bits()).collect();
    assert!(distinct.len() >= 3, "not a step function: {s:?}");
    assert_eq!(*s.last().unwrap(), 0.0, "0.95 m from the handle is out of reach: {s:?}");
    assert!(s.iter().all(|v| (0.0..=1.0).contains(v)));
}

#[test]
fn the_term_is_deterministic_for_a_seed_in_any_order_and_thread_count() {
    let r = open_cabinet();
    let good = reference(r, 0);
    // A 7 x 7 patch around the reference at 4 cm, a few yaws.
    let mut bases = Vec::new();
    for i in -3..=3 {
        for j in -3..=3 {
            for dyaw in [-0.3, 0.0, 0.3] {
                bases.push(Pose2 { x: good.x + 0.04 * i as f64, y: good.y + 0.04 * j as f64, yaw: good.yaw + dyaw });
            }
        }
    }
    let score = |threads: usize, order: &[usize]| {
        let mut t = term(threads);
        t.begin_step(&step_of(r, 0, &r.obstacles[0])).unwrap();
        let poses: Vec<Pose2> = order.iter().map(|&i| bases[i]).collect();
        let s = t.scores(&poses).unwrap();
        let mut by_index = vec![0.0; bases.len()];
        for (&i, v) in order.iter().zip(s) {
            by_index[i] = v;
        }
        by_index
    };
    let forward: Vec<usize> = (0..bases.len()).collect();
    let reversed: Vec<usize> = forward.iter().rev().copied().collect();
    // A fixed shuffle: every 5th index, round and round.
    let shuffled: Vec<usize> = (0..bases.len()).map(|k| (k * 5) % bases.len()).collect();
    assert_eq!(shuffled.iter().collect::<std::collections::BTreeSet<_>>().len(), bases.len());
    let one = score(1, &forward);
    assert!(one.iter().any(|v| *v > 0.5) && one.iter().any(|v| *v < 0.5), "both kinds of base: {one:?}");
    for (threads, order) in [(1, &reversed), (2, &forward), (3, &shuffled), (4, &reversed)] {
        assert_eq!(score(threads, order), one, "{threads} threads");
    }
    // Round by round: the cache answers what was scored, the same values.
    let mut t = term(2);
    t.begin_step(&step_of(r, 0, &r.obstacles[0])).unwrap();
    let first = t.scores(&bases[..40]).unwrap();
    let evaluated = t.stats().evaluated;
    assert_eq!(t.scores(&bases).unwrap(), one);
    assert_eq!(&t.scores(&bases[..40]).unwrap(), &first);
    assert_eq!(
        t.stats().evaluated,
        bases.len() as u64,
        "each quantised base scored once ({evaluated} in the first call)"
    );
    // A fresh term with the same seed: the same scores.
    let mut again = term(2);
    again.begin_step(&step_of(r, 0, &r.obstacles[0])).unwrap();
    assert_eq!(again.scores(&bases).unwrap(), one);
}

#[test]
fn a_place_step_is_scored_above_the_affordance_point() {
    // throw_can step 1: no grasps (the can is in the hand); the term scores the hand above g.
    let r = throw_can();
    assert!(r.truth.steps[1].grasps.is_empty());
    let mut t = term(2);
    t.begin_step(&step_of(r, 1, &r.obstacles[1])).unwrap();
    let good = reference(r, 1);
    let g = r.truth.steps[1].affordance_point;
    let far = Pose2 { x: g[0] + 2.0, y: g[1], yaw: std::f64::consts::PI };
    let s = t.scores(&[good, far]).unwrap();
    assert!(s[0] >= 0.5, "the reference base of the throw: the hand above g solved: {}", s[0]);
    assert_eq!(s[1], 0.0);
    // The pick of the same trial turns its grasp about the can (free yaw): its reference scores.
    t.begin_step(&step_of(r, 0, &r.obstacles[0])).unwrap();
    assert!(r.truth.steps[0].free_yaw);
    assert!(t.scores(&[reference(r, 0)]).unwrap()[0] >= 0.5);
}

#[test]
fn bad_input_gives_errors_that_name_the_cause() {
    let r = open_cabinet();
    let mut t = term(1);
    let good = reference(r, 0);
    assert_eq!(t.scores(&[good]), Err(ReachError::NoStep));
    // A grid without heights: the plain occupancy grid wired by mistake.
    let plain = OccupancyGrid { heights: None, ..r.obstacles[0].clone() };
    let err = t.begin_step(&step_of(r, 0, &plain)).unwrap_err();
    assert_eq!(err, ReachError::ObstaclesWithoutHeights);
    assert!(err.to_string().contains("no heights layer"), "{err}");
    // Heights of the wrong length; an empty grid.
    let short = OccupancyGrid { heights: Some(vec![0.0; 3]), ..r.obstacles[0].clone() };
    assert!(matches!(t.begin_step(&step_of(r, 0, &short)), Err(ReachError::BadObstacles(_))));
    let empty = OccupancyGrid { width: 0, height: 0, cells: vec![], heights: Some(vec![]), ..r.obstacles[0].clone() };
    assert!(matches!(t.begin_step(&step_of(r, 0, &empty)), Err(ReachError::BadObstacles(_))));
    // A NaN base, named by its index; the step stays usable.
    t.begin_step(&step_of(r, 0, &r.obstacles[0])).unwrap();
    let nan = Pose2 { x: f64::NAN, ..good };
    let err = t.scores(&[good, nan]).unwrap_err();
    assert!(matches!(err, ReachError::NonFiniteBase { index: 1, .. }), "{err}");
    assert!(t.scores(&[good]).unwrap()[0] > 0.5);
    // An empty grasp set is a place step: scored above g, so g must be finite.
    let mut no_grasps = step_of(r, 0, &r.obstacles[0]);
    no_grasps.grasps = &[];
    no_grasps.target_point = [f64::NAN, 0.0, 0.0];
    assert!(matches!(t.begin_step(&no_grasps), Err(ReachError::NonFinite { .. })));
    // A malformed grasp (zero quaternion) is named by its index.
    let mut bad = r.truth.steps[0].grasps.clone();
    bad[0].rotation_xyzw = [0.0; 4];
    let mut step = step_of(r, 0, &r.obstacles[0]);
    step.grasps = &bad;
    assert!(matches!(t.begin_step(&step), Err(ReachError::BadGrasp { index: 0, .. })));
    // Configs: a time budget would make scores depend on the machine.
    let timed = ReachTermConfig { ik: dataflow_kinematics::ik::IkConfig::default(), ..ReachTermConfig::default() };
    assert!(matches!(ReachTerm::from_model(model(), timed), Err(ReachError::Config(_))));
    assert!(matches!(
        ReachTerm::from_model(model(), ReachTermConfig { quantum_m: 0.0, ..ReachTermConfig::default() }),
        Err(ReachError::Config(_))
    ));
}
