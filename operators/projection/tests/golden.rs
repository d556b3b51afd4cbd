//! Golden images of the Affordance RGB and the Obstacle Map+ in every ablation variant, and of
//! the keypoint clusterer's annotated image, on the synthetic cabinet scene.
//!
//! The fixtures are `tests/golden/*.png`; pixels are compared exactly. To regenerate them after
//! an intended change: `UPDATE_GOLDEN=1 cargo test -p dataflow-projection --test golden`, then
//! look at the new PNGs before committing them.

use std::path::PathBuf;

use dataflow_api::messages::sensor::DepthView;
use dataflow_api::messages::sensor::Pose2;
use dataflow_projection::affordance_rgb::{ArrowDrawing, RgbFrame};
use dataflow_projection::arrows::Variant;
use dataflow_projection::canvas::Canvas;
use dataflow_projection::keypoints::{ClusterConfig, FeatureFrame, SensorFeatures, cluster_keypoints};
use dataflow_projection::obstacle_map::MapStyle;
use dataflow_projection::operators::{ArrowRenderer, ArrowRendererConfig, RenderInputs};
use dataflow_synthetic::cabinet::{SceneSpec, SyntheticFrame, render};

fn golden_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/golden")
}

fn check(name: &str, canvas: &Canvas) {
    let path = golden_dir().join(format!("{name}.png"));
    if std::env::var_os("UPDATE_GOLDEN").is_some() {
        std::fs::create_dir_all(golden_dir()).unwrap();
        std::fs::write(&path, canvas.encode_png().unwrap()).unwrap();
        return;
    }
    let bytes =
        std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e} (regenerate with UPDATE_GOLDEN=1)", path.display()));
    let want = Canvas::decode_png(&bytes).unwrap();
    assert_eq!((canvas.width, canvas.height), (want.width, want.height), "{name}: size");
    let differing = canvas.data.chunks_exact(3).zip(want.data.chunks_exact(3)).filter(|(a, b)| a != b).count();
    assert_eq!(
        differing,
        0,
        "{name}: {differing} pixels differ from {} (regenerate with UPDATE_GOLDEN=1 if intended)",
        path.display()
    );
}

/// The renderer's inputs for the synthetic scene `frame` (its depth as bytes, the robot at `base`).
fn scene_inputs<'a>(frame: &'a SyntheticFrame, depth: &'a [u8], base: &'a Pose2) -> RenderInputs<'a> {
    RenderInputs {
        frame: RgbFrame {
            rgb: frame.rgb.as_view(),
            depth: DepthView::metres(frame.depth.width, frame.depth.height, depth),
            camera: &frame.camera,
        },
        occupancy: &frame.occupancy,
        base,
        footprint_cells: &frame.footprint,
        centroid: frame.centroid,
        target_point_in_world: frame.points_mean,
    }
}

/// The chosen direction in the golden scene: arrow 6 points back at the robot, towards the
/// cabinet's front (handle) side.
const SELECTED: u8 = 6;

#[test]
fn affordance_rgb_and_obstacle_map_in_every_variant() {
    let frame = render(&SceneSpec::default());
    let depth = frame.depth_bytes();
    let base = SceneSpec::default().base;
    let inputs = scene_inputs(&frame, &depth, &base);
    let candidates = [(1, [1.0, 0.0]), (2, [0.9, 0.4]), (3, [1.1, -0.45]), (4, [0.6, 0.1])];
    let map = MapStyle::default();
    for variant in [Variant::Full, Variant::NoArrows, Variant::NoDirection, Variant::NoProjection] {
        let core = ArrowRenderer { config: ArrowRendererConfig { variant, map: map.clone(), ..Default::default() } };
        let arrows = core.arrows(&inputs).unwrap();
        let rgb = core.affordance_rgb(&inputs, &arrows, Some(SELECTED)).unwrap();
        check(&format!("affordance_rgb_{}", variant.name()), &rgb.canvas);
        let m = core.obstacle_map(&inputs, &arrows, Some(SELECTED), &candidates).unwrap();
        check(&format!("obstacle_map_plus_{}", variant.name()), &m.canvas);
        if variant == Variant::Full {
            let query = core.rgb(&inputs, &arrows, ArrowDrawing::DIRECTION_QUERY).unwrap();
            check("direction_rgb", &query.canvas);
            // The arrow towards the robot is visible in the image; the one behind the cabinet
            // (12, away from the robot) is hidden by the cabinet and clipped at the wall.
            assert!(query.visibility[5].visible_fraction > 0.15, "{:?}", query.visibility[5]);
            assert!(query.visibility[11].visible_fraction < query.visibility[5].visible_fraction);
            assert!(arrows[11].clipped && arrows[11].length_m < 1.0, "{:?}", arrows[11]);
        }
        if variant == Variant::Full {
            // The RGB image and the map agree: arrow 3 (robot's right) and 9 (robot's left) are
            // labelled on the right and left of both images.
            let map_view = core.config.map.view(inputs.centroid, base.yaw);
            for (index, right) in [(3usize, true), (9, false)] {
                let in_rgb = rgb.visibility[index - 1].label_pixel.unwrap();
                let in_map = map_view.pixel_of_world(arrows[index - 1].end);
                assert_eq!(
                    in_rgb[0] > frame.camera.width as f64 / 2.0,
                    right,
                    "arrow {index} in the RGB image: {in_rgb:?}"
                );
                assert_eq!(in_map[0] > map_view.width as f64 / 2.0, right, "arrow {index} in the map: {in_map:?}");
            }
        }
        if variant == Variant::NoProjection {
            assert_eq!(rgb.canvas.data, frame.rgb.data, "no projection: the plain RGB image");
        }
    }
}

#[test]
fn keypoints_annotated_image() {
    let frame = render(&SceneSpec::default());
    let depth = frame.depth_bytes();
    let ff = FeatureFrame {
        rgb: frame.rgb.as_view(),
        depth: DepthView::metres(frame.depth.width, frame.depth.height, &depth),
        camera: &frame.camera,
    };
    let mask = dataflow_api::messages::sensor::MaskView {
        width: frame.mask.width,
        height: frame.mask.height,
        pixel_count: frame.mask.pixel_count(),
        bbox: frame.mask.bbox(),
        data: &frame.mask.data,
    };
    let out = cluster_keypoints(&ff, &mask, &SensorFeatures::default(), &ClusterConfig::default(), 7).unwrap();
    assert!(out.keypoints.keypoints.len() >= 5);
    check("keypoints", &out.annotated);
}

/// A crowded late round: 20 candidates drawn around one point with the spread of round 4's
/// sigma_s (0.2 m x 0.8^4 = 0.08 m), seeded. Placed, every label passes the legibility check
/// (the renderer refuses the image otherwise); drawn at their points, as before, most are
/// covered.
#[test]
fn a_crowded_round_keeps_every_label_legible() {
    use dataflow_api::rng::SplitMix64;
    use dataflow_projection::labels::LabelLayout;

    let frame = render(&SceneSpec::default());
    let depth = frame.depth_bytes();
    let base = SceneSpec::default().base;
    let inputs = scene_inputs(&frame, &depth, &base);
    let mut rng = SplitMix64::new(4);
    let candidates: Vec<(u32, [f64; 2])> =
        (1..=20).map(|i| (i, [0.95 + 0.08 * rng.normal(), 0.05 + 0.08 * rng.normal()])).collect();
    let mut covered = Vec::new();
    for labels in [LabelLayout::AtPoints, LabelLayout::Placed] {
        let map = MapStyle { labels, ..MapStyle::default() };
        let core = ArrowRenderer { config: ArrowRendererConfig { map, ..Default::default() } };
        let arrows = core.arrows(&inputs).unwrap();
        let m = core.obstacle_map(&inputs, &arrows, Some(SELECTED), &candidates).unwrap();
        // 12 arrow numbers, "A" and 20 candidates.
        assert_eq!(m.labels.shown, 12 + 1 + 20, "{labels:?}");
        covered.push(m.labels.covered());
        if labels == LabelLayout::Placed {
            assert_eq!(m.labels.illegible, vec![], "placed: every label legible");
            check("obstacle_map_plus_crowded", &m.canvas);
        }
    }
    eprintln!("crowded round: {} of 33 labels covered at their points, {} placed", covered[0], covered[1]);
    assert!(covered[0] >= 10, "drawn at their points, most candidate labels are covered: {}", covered[0]);
    assert_eq!(covered[1], 0);
}
