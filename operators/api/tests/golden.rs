//! Golden byte vectors shared with the Python side (`sim_bridge/tests/test_wire.py`).
//!
//! For a handful of small deterministic messages this test encodes each one and compares the
//! body with the committed `tests/golden/<name>.bin`, then decodes the file back. Binary
//! bodies must match byte for byte; JSON bodies are compared as parsed JSON values (key
//! order may differ between languages). Regenerate with `GOLDEN_REGENERATE=1 cargo test -p
//! dataflow-api --test golden` after an intended format change, and say so in the commit.

use std::collections::BTreeMap;
use std::path::PathBuf;

use dataflow_api::messages::sensor::{
    CameraInfo, DepthEncoding, DepthImage, DepthView, Image, OccupancyGrid, PixelEncoding, Pose2, Pose3, Segmentation,
};
use dataflow_api::messages::sim::{
    ArmTrajectory, ArmWaypoint, ArticulationGeometry, Failure, GripperAction, GroundTruth, JudgeSettings,
    ObjectGeometry, Outcome, PartGeometry, PrimitiveShape, SimCommand, StepTruth, Task, TaskStep,
};
use dataflow_api::{Decode, Encode, EncodeAs, View};

fn golden_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests").join("golden")
}

fn regenerate() -> bool {
    std::env::var_os("GOLDEN_REGENERATE").is_some_and(|v| v == "1")
}

fn read_or_write(name: &str, body: &[u8]) -> Vec<u8> {
    let path = golden_dir().join(format!("{name}.bin"));
    if regenerate() {
        std::fs::create_dir_all(golden_dir()).unwrap();
        std::fs::write(&path, body).unwrap();
    }
    std::fs::read(&path)
        .unwrap_or_else(|e| panic!("{}: {e} (run with GOLDEN_REGENERATE=1 to create it)", path.display()))
}

/// Binary bodies: exact bytes, and the file decodes back to the message.
fn check_binary<T: Encode + Decode + PartialEq + std::fmt::Debug>(name: &str, msg: &T) {
    let body = msg.encode_body().unwrap().to_vec();
    let file = read_or_write(name, &body);
    assert_eq!(body, file, "{name}: encoded bytes differ from the golden file");
    let back = T::decode_body(&file).unwrap();
    assert_eq!(&back, msg, "{name}: golden file decodes to a different message");
}

/// JSON bodies: equal as JSON values, and the file decodes back to the message. Values are
/// chosen to round-trip exactly through serde_json (its default float parsing is not exact).
fn check_json<T: Encode + Decode + PartialEq + std::fmt::Debug>(name: &str, msg: &T) {
    let body = msg.encode_body().unwrap().to_vec();
    let file = read_or_write(name, &body);
    let ours: serde_json::Value = serde_json::from_slice(&body).unwrap();
    let theirs: serde_json::Value = serde_json::from_slice(&file).unwrap();
    assert_eq!(ours, theirs, "{name}: encoded JSON differs from the golden file");
    let back = T::decode_body(&file).unwrap();
    assert_eq!(&back, msg, "{name}: golden file decodes to a different message");
}

fn pose3() -> Pose3 {
    Pose3 { translation: [0.5, -0.25, 1.125], rotation_xyzw: [0.0, 0.0, 0.6, 0.8] }
}

fn arm_trajectory() -> ArmTrajectory {
    ArmTrajectory {
        joint_names: vec!["torso_lift_joint".into(), "arm_left_1_joint".into()],
        waypoints: vec![
            ArmWaypoint { positions: vec![0.15, 0.2], gripper: None, attach: None, detach: false },
            ArmWaypoint {
                positions: vec![0.25, -0.5],
                gripper: Some(GripperAction::Close),
                attach: Some("can".into()),
                detach: false,
            },
            ArmWaypoint { positions: vec![0.3, 0.0], gripper: Some(GripperAction::Open), attach: None, detach: true },
        ],
    }
}

#[test]
fn binary_goldens() {
    check_binary(
        "image_rgb8_3x2",
        &Image { width: 3, height: 2, encoding: PixelEncoding::Rgb8, data: (0u8..18).collect() },
    );
    // NaN != NaN, so compare the depth through its bytes and decode separately.
    let depth = DepthImage { width: 3, height: 2, data: vec![1.0, f32::NAN, 0.0, 2.5, f32::INFINITY, 0.25] };
    let body = depth.encode_body().unwrap().to_vec();
    let file = read_or_write("depth_3x2", &body);
    assert_eq!(body, file, "depth_3x2: encoded bytes differ from the golden file");
    let back = DepthImage::decode_body(&file).unwrap();
    assert_eq!(
        back.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
        depth.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
    );
    // Millimetres (a ROS 2 camera's 16UC1, sent as it came): 0 = no reading; read as
    // `mm as f32 * 0.001`, the same f32 in Rust and in Python.
    let mm: Vec<u8> = [1000u16, 0, 65535, 2500, 1, 250].iter().flat_map(|v| v.to_le_bytes()).collect();
    let view = DepthView::millimetres(3, 2, &mm);
    let body = EncodeAs::<DepthImage>::encode_as(&view).unwrap().to_vec();
    let file = read_or_write("depth_mm_3x2", &body);
    assert_eq!(body, file, "depth_mm_3x2: encoded bytes differ from the golden file");
    let back = DepthView::view_body(&file).unwrap();
    assert_eq!((back.width, back.height, back.encoding), (3, 2, DepthEncoding::U16Millimetres));
    let metres: Vec<f32> = back.iter().collect();
    assert_eq!(metres, [1.0, 0.0, 65.535, 2.5, 0.001, 0.25]);
    assert_eq!(DepthImage::decode_body(&file).unwrap().data, metres, "decoding converts to metres");
    let names: BTreeMap<String, u32> = [("table".to_string(), 1), ("can".to_string(), 2)].into_iter().collect();
    check_binary("segmentation_3x2", &Segmentation { width: 3, height: 2, ids: vec![0, 1, 1, 2, 2, 0], names });
    let cells = vec![0, 0, 100, 255, 0, 100, 100, 0, 255, 0, 0, 100];
    check_binary("occupancy_4x3", &OccupancyGrid::new(4, 3, 0.05, -5.0, -2.5, cells.clone()));
    // With the heights layer (bit 0 of the layers word; 12 cells, 4 bytes of padding). NaN is
    // an unknown height; compared through the bits.
    let nan = f32::NAN;
    let with_heights = OccupancyGrid {
        heights: Some(vec![0.0, 0.0, 0.75, nan, 0.0, 1.25, 0.4375, 0.0, nan, 0.0, 0.0, 2.5]),
        ..OccupancyGrid::new(4, 3, 0.05, -5.0, -2.5, cells)
    };
    let body = with_heights.encode_body().unwrap().to_vec();
    let file = read_or_write("occupancy_heights_4x3", &body);
    assert_eq!(body, file, "occupancy_heights_4x3: encoded bytes differ from the golden file");
    let back = OccupancyGrid::decode_body(&file).unwrap();
    let bits = |g: &OccupancyGrid| g.heights.as_ref().unwrap().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    assert_eq!((back.cells.clone(), bits(&back)), (with_heights.cells.clone(), bits(&with_heights)));
}

#[test]
fn json_goldens() {
    check_json(
        "camera_info",
        &CameraInfo {
            width: 1280,
            height: 720,
            fx: 869.25,
            fy: 869.25,
            cx: 640.0,
            cy: 360.0,
            depth_min: 0.1,
            depth_max: 8.0,
            base_from_camera: pose3(),
            world_from_base: Pose3 { translation: [1.0, -2.0, 0.0], rotation_xyzw: [0.0, 0.0, 0.28, 0.96] },
        },
    );
    check_json("pose2", &Pose2 { x: 1.5, y: -0.25, yaw: 3.0 });
    check_json(
        "task",
        &Task {
            task: "open_cabinet".into(),
            trial: 3,
            seed: 2026,
            instruction: "open the cabinet".into(),
            steps: vec![TaskStep {
                object: "cabinet".into(),
                sub_instruction: "grasp the cabinet handle and pull the door open".into(),
                position: [0.25, 1.5],
            }],
        },
    );
    let part = |name: &str, shape: PrimitiveShape, size: [f64; 3]| PartGeometry {
        name: name.into(),
        shape,
        size,
        pose: pose3(),
    };
    check_json(
        "ground_truth",
        &GroundTruth {
            task: "open_cabinet".into(),
            trial: 3,
            steps: vec![
                StepTruth {
                    object: "cabinet".into(),
                    part: "handle".into(),
                    primitive: "open_revolute".into(),
                    approach_yaw: -1.5,
                    affordance_point: [0.5, 1.25, 0.7],
                    object_pose: pose3(),
                    grasps: vec![pose3()],
                    motion: vec![pose3(), Pose3::IDENTITY],
                    free_axis_rotation: false,
                    free_yaw: false,
                    held: None,
                    release: vec![],
                    reference_base: None,
                },
                StepTruth {
                    object: "bin".into(),
                    part: "opening".into(),
                    primitive: "throw".into(),
                    approach_yaw: 0.25,
                    affordance_point: [1.0, 1.5, 0.625],
                    object_pose: Pose3::IDENTITY,
                    grasps: vec![],
                    motion: vec![],
                    free_axis_rotation: false,
                    free_yaw: true,
                    held: Some("can".into()),
                    release: vec![pose3(), Pose3::IDENTITY],
                    reference_base: Some(Pose2 { x: 0.5, y: 1.25, yaw: -2.5 }),
                },
            ],
            objects: vec![
                ObjectGeometry {
                    name: "cabinet".into(),
                    pose: pose3(),
                    movable: false,
                    parts: vec![part("carcass", PrimitiveShape::Box, [0.45, 0.5, 0.875])],
                    articulation: Some(ArticulationGeometry {
                        link: "door".into(),
                        hinge_point: [0.25, 1.5, 0.0625],
                        hinge_axis: [0.0, 0.0, 1.0],
                        limits: [0.0, 1.875],
                        angle: 0.0,
                        parts: vec![part("handle", PrimitiveShape::Cylinder, [0.025, 0.025, 0.25])],
                    }),
                },
                ObjectGeometry {
                    name: "can".into(),
                    pose: Pose3::IDENTITY,
                    movable: true,
                    parts: vec![part("body", PrimitiveShape::Cylinder, [0.0625, 0.0625, 0.15625])],
                    articulation: None,
                },
            ],
            judge: JudgeSettings { contact_tolerance_m: 0.005, joint_step: 0.03 },
        },
    );
    check_json("sim_command_reset", &SimCommand::Reset { request_id: 1, task: "throw_can".into(), trial: 7 });
    check_json(
        "sim_command_move_base",
        &SimCommand::MoveBase { request_id: 2, pose: Pose2 { x: 0.5, y: -1.0, yaw: 1.25 } },
    );
    check_json("sim_command_execute", &SimCommand::Execute { request_id: 3, step: 1, trajectory: arm_trajectory() });
    check_json("sim_command_observe", &SimCommand::Observe { request_id: 4 });
    check_json("sim_command_shutdown", &SimCommand::Shutdown { request_id: 5 });
    check_json(
        "outcome",
        &Outcome {
            request_id: 3,
            command: "execute".into(),
            ok: true,
            success: Some(false),
            failure: Some(Failure {
                kind: "arm_collision".into(),
                detail: "at waypoint 2 (step 3/10): robot link arm_left_4_link penetrates table (body) by 0.009 m"
                    .into(),
            }),
            measured: [("lift_height_m".to_string(), 0.0), ("opening_m".to_string(), 0.375)].into_iter().collect(),
        },
    );
}

#[test]
fn golden_files_have_no_strays() {
    let expected = [
        "camera_info",
        "depth_3x2",
        "depth_mm_3x2",
        "ground_truth",
        "image_rgb8_3x2",
        "occupancy_4x3",
        "occupancy_heights_4x3",
        "outcome",
        "pose2",
        "segmentation_3x2",
        "sim_command_execute",
        "sim_command_move_base",
        "sim_command_observe",
        "sim_command_reset",
        "sim_command_shutdown",
        "task",
    ];
    let mut found: Vec<String> = std::fs::read_dir(golden_dir())
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter_map(|n| n.strip_suffix(".bin").map(str::to_string))
        .collect();
    found.sort();
    assert_eq!(found, expected, "tests/golden/ holds exactly the vectors this test and the Python test check");
}

/// Real messages written by the Python bridge (`sim_bridge/tests/test_wire.py`, throw_can trial 0,
/// 32x18 camera) decode with the Rust types, and their contents are consistent.
#[test]
fn python_bridge_messages_decode() {
    use dataflow_api::messages::sensor::{ImageView, SegmentationView};
    let dir = golden_dir().join("from_python");
    let read = |name: &str| {
        std::fs::read(dir.join(format!("{name}.bin"))).unwrap_or_else(|e| panic!("from_python/{name}.bin: {e}"))
    };

    let rgb = read("rgb");
    let image = ImageView::view_body(&rgb).unwrap();
    assert_eq!((image.width, image.height, image.encoding), (32, 18, PixelEncoding::Rgb8));
    let depth = read("depth");
    let depth = DepthView::view_body(&depth).unwrap();
    assert_eq!((depth.width, depth.height), (32, 18));
    let seg = read("segmentation");
    let seg = SegmentationView::view_body(&seg).unwrap();
    assert!(seg.names.contains_key("can") && seg.names.contains_key("trash_bin") && seg.names.contains_key("robot"));
    let grid = OccupancyGrid::decode_body(&read("occupancy")).unwrap();
    assert_eq!((grid.width, grid.height, grid.resolution, grid.origin_x), (200, 200, 0.05, -5.0));
    assert!(grid.cells.contains(&100) && grid.cells.iter().all(|&c| c == 0 || c == 100));
    // The heights layer: every occupied cell has a finite top above the floor, every free one 0;
    // the table top (0.74 m) and the can on it (0.89 m) are among them.
    let heights = grid.heights.as_ref().expect("the bridge sends a heights layer");
    for (c, h) in grid.cells.iter().zip(heights) {
        assert!(if *c == 100 { h.is_finite() && *h > 0.0 } else { *h == 0.0 }, "cell {c} with height {h}");
    }
    let near = |v: f32| heights.iter().any(|h| (h - v).abs() < 0.01);
    assert!(near(0.74) && near(0.89), "table top and can top among the heights");

    let info = CameraInfo::decode_body(&read("camera_info")).unwrap();
    assert_eq!((info.width, info.height, info.cx, info.cy), (32, 18, 16.0, 9.0));
    assert!(info.base_from_camera.is_valid() && info.world_from_base.is_valid());
    let pose = Pose2::decode_body(&read("base_pose")).unwrap();
    assert!((info.world_from_base.translation[0] - pose.x).abs() < 1e-9);

    let task = Task::decode_body(&read("task")).unwrap();
    assert_eq!((task.task.as_str(), task.trial, task.steps.len()), ("throw_can", 0, 2));
    let truth = GroundTruth::decode_body(&read("ground_truth")).unwrap();
    assert!(
        !truth.steps[0].grasps.is_empty() && truth.steps[0].free_yaw,
        "the can's grasp may turn about the vertical"
    );
    assert!(
        truth.steps.iter().all(|s| s
            .grasps
            .iter()
            .chain(&s.motion)
            .chain(&s.release)
            .chain([&s.object_pose])
            .all(Pose3::is_valid))
    );
    assert_eq!((truth.steps[1].held.as_deref(), truth.steps[1].release.len()), (Some("can"), 2));
    let names: Vec<&str> = truth.objects.iter().map(|o| o.name.as_str()).collect();
    assert_eq!(names, ["can", "trash_bin"]);
    assert!(truth.objects[0].movable && !truth.objects[1].movable && truth.objects[1].parts.len() == 5);
    assert!(
        truth.judge.contact_tolerance_m > 0.0 && truth.judge.contact_tolerance_m < 0.02 && truth.judge.joint_step > 0.0
    );

    let reset = Outcome::decode_body(&read("outcome")).unwrap();
    assert!(reset.ok && reset.command == "reset");
    let executed = Outcome::decode_body(&read("outcome_execute")).unwrap();
    assert_eq!((executed.command.as_str(), executed.success), ("execute", Some(true)));
    assert!(executed.measured["lift_height_m"] >= 0.08);
    let bad = Outcome::decode_body(&read("sim_command_bad_reply")).unwrap();
    assert_eq!(bad.failure.unwrap().kind, "bad_command");
}
