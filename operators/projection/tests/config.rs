//! What `dataflow check` sees of the three operators: the ports a config gives, and every config
//! error, named by the path of the offending field. Both go through the descriptor's `ports`,
//! which is what `dataflow check` calls.

use dataflow_api::message::{KindInfo, Message};
use dataflow_api::messages::perception::Footprint;
use dataflow_api::messages::planning::{CandidateSet, RoundRecord};
use dataflow_api::messages::projection::{ArrowSet, Keypoints};
use dataflow_api::messages::sensor::{CameraInfo, DEPTH, ENCODED_IMAGE, IMAGE, MASK, OCCUPANCY_GRID, Pose2};
use dataflow_api::messages::sim::{Outcome, Task};
use dataflow_api::messages::vlm::{DirectionDecision, DirectionRequest, PointRequest};
use dataflow_api::{BuiltinOperator, ConfigError, OperatorDescriptor, PortSpec, Ports, Registry, Validate};
use dataflow_projection::arrows::ArrowLayoutConfig;
use dataflow_projection::heatmap::{HeatmapStyle, RoundHeatmapOp};
use dataflow_projection::keypoints::ClusterConfig;
use dataflow_projection::obstacle_map::MapStyle;
use dataflow_projection::operators::{ArrowRendererOp, KeypointClustererOp};
use serde_json::{Value, json};

fn ports<T: BuiltinOperator>(config: Value) -> Result<Ports, ConfigError> {
    (OperatorDescriptor::of::<T>().ports)(&config)
}

/// Ports spelt out as the operators declared them before their port constants existed: the
/// names and kinds recorded graphs are wired by.
fn spelt(inputs: &[(&str, &'static KindInfo)], outputs: &[(&str, &'static KindInfo)]) -> Ports {
    let specs = |ports: &[(&str, &'static KindInfo)]| ports.iter().map(|(n, k)| PortSpec::new(n, k)).collect();
    // The renderer works without a direction (the direction query's image only) and without
    // candidates (no map): those two are optional.
    let mut inputs: Vec<PortSpec> = specs(inputs);
    for p in inputs.iter_mut().filter(|p| matches!(p.name.as_str(), "direction" | "candidates")) {
        p.optional = true;
    }
    Ports { inputs, outputs: specs(outputs) }
}

/// Asserts that every config with a key the operator does not know is refused at that key's path.
fn assert_unknown_keys_refused<T: BuiltinOperator>(cases: &[(Value, &str, &str)]) {
    for (config, path, key) in cases {
        let e = ports::<T>(config.clone()).expect_err(&config.to_string());
        assert_eq!(e.path, *path, "{}: {config}: {e}", T::NAME);
        assert!(e.message.contains(&format!("unknown field `{key}`")), "{}: {config}: {e}", T::NAME);
    }
}

/// Asserts that every config is refused with an error at its path.
fn assert_refused<T: BuiltinOperator>(cases: &[(Value, &str)]) {
    for (config, path) in cases {
        match ports::<T>(config.clone()) {
            Ok(p) => panic!("{}: {config} accepted with {p:?}", T::NAME),
            Err(e) => assert_eq!(e.path, *path, "{}: {config}: {e}", T::NAME),
        }
        // Construction parses and validates the same way, so it refuses the same config.
        let built = (OperatorDescriptor::of::<T>().build)(config);
        assert_eq!(built.err().map(|e| e.path), Some(path.to_string()), "{}: build {config}", T::NAME);
    }
}

const RENDERER_INPUTS: [(&str, &KindInfo); 8] = [
    ("rgb", &IMAGE),
    ("depth", &DEPTH),
    ("camera_info", &<CameraInfo as Message>::KIND),
    ("occupancy", &OCCUPANCY_GRID),
    ("base_pose", &<Pose2 as Message>::KIND),
    ("footprint", &<Footprint as Message>::KIND),
    ("direction", &<DirectionDecision as Message>::KIND),
    ("candidates", &<CandidateSet as Message>::KIND),
];

const RENDERER_OUTPUTS: [(&str, &KindInfo); 5] = [
    ("direction_rgb", &ENCODED_IMAGE),
    ("affordance_rgb", &ENCODED_IMAGE),
    ("obstacle_map_plus", &ENCODED_IMAGE),
    ("candidate_rgb", &ENCODED_IMAGE),
    ("arrows", &<ArrowSet as Message>::KIND),
];

#[test]
fn arrow_renderer_ports_follow_vlm_requests_and_step() {
    let plain = spelt(&RENDERER_INPUTS, &RENDERER_OUTPUTS);
    for empty in [Value::Null, json!({})] {
        assert_eq!(ports::<ArrowRendererOp>(empty).unwrap(), plain);
    }
    // The ablation variants and the styles do not change the ports.
    assert_eq!(
        ports::<ArrowRendererOp>(json!({ "variant": "no_projection", "map": { "image_px": 64 } })).unwrap(),
        plain
    );
    // The step's `outcome` input exists only with `vlm_requests`.
    assert_eq!(ports::<ArrowRendererOp>(json!({ "step": { "advance_on_success": true } })).unwrap(), plain);

    let task = ("task", &<Task as Message>::KIND);
    let outcome = ("outcome", &<Outcome as Message>::KIND);
    let request = ("direction_request", &<DirectionRequest as Message>::KIND);
    let outputs = [&RENDERER_OUTPUTS[..], &[request]].concat();
    assert_eq!(
        ports::<ArrowRendererOp>(json!({ "vlm_requests": true })).unwrap(),
        spelt(&[&RENDERER_INPUTS[..], &[task]].concat(), &outputs)
    );
    assert_eq!(
        ports::<ArrowRendererOp>(json!({ "vlm_requests": true, "step": { "advance_on_success": true } })).unwrap(),
        spelt(&[&RENDERER_INPUTS[..], &[task, outcome]].concat(), &outputs)
    );
}

#[test]
fn arrow_renderer_config_errors_name_the_field() {
    assert_refused::<ArrowRendererOp>(&[
        (json!({ "layout": { "length_m": -1.0 } }), "layout.length_m"),
        (json!({ "layout": { "length_m": 0.0 } }), "layout.length_m"),
        (json!({ "layout": { "object_margin_m": -0.1 } }), "layout.object_margin_m"),
        (json!({ "layout": { "support_crossing_m": -1.0 } }), "layout.support_crossing_m"),
        (json!({ "layout": { "fan_half_angle_deg": 0.0 } }), "layout.fan_half_angle_deg"),
        (json!({ "layout": { "fan_half_angle_deg": 180.5 } }), "layout.fan_half_angle_deg"),
        (json!({ "map": { "view_size_m": 0.0 } }), "map.view_size_m"),
        (json!({ "map": { "image_px": 15 } }), "map.image_px"),
        (json!({ "map": { "image_px": 4097 } }), "map.image_px"),
        (json!({ "map": { "robot_radius_m": -0.27 } }), "map.robot_radius_m"),
        (json!({ "map": { "shaft_px": 0.0 } }), "map.shaft_px"),
        (json!({ "map": { "head_length_px": -16.0 } }), "map.head_length_px"),
        (json!({ "map": { "head_width_px": 0.0 } }), "map.head_width_px"),
        (json!({ "map": { "label_scale": 0 } }), "map.label_scale"),
        (json!({ "map": { "label_scale": 9 } }), "map.label_scale"),
        (json!({ "map": { "candidate_scale": 0 } }), "map.candidate_scale"),
        (json!({ "map": { "fan_alpha": 1.5 } }), "map.fan_alpha"),
        (json!({ "map": { "fan_alpha": -0.1 } }), "map.fan_alpha"),
        // The layout is checked before the map.
        (json!({ "layout": { "length_m": -1.0 }, "map": { "image_px": 1 } }), "layout.length_m"),
        // Parse errors name their field too.
        (json!({ "variant": "no_such" }), "variant"),
        (json!({ "step": { "first_step": -1 } }), "step.first_step"),
    ]);
    assert_unknown_keys_refused::<ArrowRendererOp>(&[
        (json!({ "colour": 1 }), "colour", "colour"),
        (json!({ "layout": { "length": 3.0 } }), "layout.length", "length"),
    ]);
    // The bounds themselves are allowed.
    for ok in [
        json!({ "layout": { "object_margin_m": 0.0, "support_crossing_m": 0.0, "fan_half_angle_deg": 180.0 } }),
        json!({ "map": { "image_px": 16, "robot_radius_m": 0.0, "label_scale": 8, "fan_alpha": 0.0 } }),
        json!({ "map": { "image_px": 4096, "candidate_scale": 8, "fan_alpha": 1.0 } }),
    ] {
        assert!(ports::<ArrowRendererOp>(ok.clone()).is_ok(), "{ok}");
    }
}

const CLUSTERER_INPUTS: [(&str, &KindInfo); 4] =
    [("rgb", &IMAGE), ("depth", &DEPTH), ("camera_info", &<CameraInfo as Message>::KIND), ("mask", &MASK)];

const CLUSTERER_OUTPUTS: [(&str, &KindInfo); 2] =
    [("keypoints", &<Keypoints as Message>::KIND), ("annotated", &ENCODED_IMAGE)];

#[test]
fn keypoint_clusterer_ports_follow_vlm_requests_and_step() {
    let plain = spelt(&CLUSTERER_INPUTS, &CLUSTERER_OUTPUTS);
    for empty in [Value::Null, json!({})] {
        assert_eq!(ports::<KeypointClustererOp>(empty).unwrap(), plain);
    }
    assert_eq!(ports::<KeypointClustererOp>(json!({ "step": { "advance_on_success": true } })).unwrap(), plain);
    let task = ("task", &<Task as Message>::KIND);
    let outcome = ("outcome", &<Outcome as Message>::KIND);
    let request = ("point_request", &<PointRequest as Message>::KIND);
    let outputs = [&CLUSTERER_OUTPUTS[..], &[request]].concat();
    assert_eq!(
        ports::<KeypointClustererOp>(json!({ "vlm_requests": true })).unwrap(),
        spelt(&[&CLUSTERER_INPUTS[..], &[task]].concat(), &outputs)
    );
    assert_eq!(
        ports::<KeypointClustererOp>(json!({ "vlm_requests": true, "step": { "advance_on_success": true } })).unwrap(),
        spelt(&[&CLUSTERER_INPUTS[..], &[task, outcome]].concat(), &outputs)
    );
}

#[test]
fn keypoint_clusterer_config_errors_name_the_field() {
    assert_refused::<KeypointClustererOp>(&[
        (json!({ "cluster": { "k": 0 } }), "cluster.k"),
        (json!({ "cluster": { "min_distance_m": -0.01 } }), "cluster.min_distance_m"),
        (json!({ "cluster": { "max_iterations": 0 } }), "cluster.max_iterations"),
        (json!({ "features": "dinov2" }), "features"),
        (json!({ "seed": "x" }), "seed"),
    ]);
    assert_unknown_keys_refused::<KeypointClustererOp>(&[
        (json!({ "sensor_features": { "depth_weight": 1.0 } }), "sensor_features.depth_weight", "depth_weight"),
        (json!({ "clusters": 20 }), "clusters", "clusters"),
    ]);
    assert!(
        ports::<KeypointClustererOp>(json!({ "cluster": { "k": 1, "min_distance_m": 0.0, "max_pixels": 0 } })).is_ok()
    );
}

#[test]
fn round_heatmap_ports_and_config_errors() {
    let plain = spelt(
        &[("x_free", &OCCUPANCY_GRID), ("rounds", &<RoundRecord as Message>::KIND)],
        &[("heatmap", &ENCODED_IMAGE)],
    );
    for config in [Value::Null, json!({}), json!({ "crop_radius_m": 1.5, "size_px": 200, "blur_cells": 0 })] {
        assert_eq!(ports::<RoundHeatmapOp>(config).unwrap(), plain);
    }
    assert_refused::<RoundHeatmapOp>(&[
        (json!({ "crop_radius_m": 0.0 }), "crop_radius_m"),
        (json!({ "crop_radius_m": -2.5 }), "crop_radius_m"),
        (json!({ "size_px": 31 }), "size_px"),
        (json!({ "size_px": 4097 }), "size_px"),
        (json!({ "blur_cells": 17 }), "blur_cells"),
        (json!({ "size_px": -1 }), "size_px"),
    ]);
    assert_unknown_keys_refused::<RoundHeatmapOp>(&[(json!({ "radius": 2.0 }), "radius", "radius")]);
    assert!(ports::<RoundHeatmapOp>(json!({ "size_px": 32, "blur_cells": 16 })).is_ok());
    assert!(ports::<RoundHeatmapOp>(json!({ "size_px": 4096 })).is_ok());
}

/// A missing `config:` is an empty mapping: it must give the configs the operators always had.
#[test]
fn an_empty_config_is_the_default_config() {
    let empty = json!({});
    let renderer: dataflow_projection::operators::ArrowRendererConfig =
        dataflow_api::operator::parse_config(&empty).unwrap();
    assert_eq!(renderer, Default::default());
    let clusterer: dataflow_projection::operators::KeypointClustererConfig =
        dataflow_api::operator::parse_config(&empty).unwrap();
    assert_eq!(clusterer, Default::default());
    let heatmap: HeatmapStyle = dataflow_api::operator::parse_config(&empty).unwrap();
    assert_eq!(heatmap, HeatmapStyle::default());
    assert_eq!((heatmap.crop_radius_m, heatmap.size_px, heatmap.blur_cells), (2.5, 400, 1));
}

/// JSON has no NaN or infinity, so the finiteness rules are reached only by callers that build a
/// config in code (the cores, the bench); they name the field too.
#[test]
fn non_finite_values_are_refused_at_their_field() {
    let nan = f64::NAN;
    let inf = f64::INFINITY;
    let layout = ArrowLayoutConfig::default();
    for (bad, path) in [
        (ArrowLayoutConfig { length_m: nan, ..layout.clone() }, "length_m"),
        (ArrowLayoutConfig { length_m: inf, ..layout.clone() }, "length_m"),
        (ArrowLayoutConfig { object_margin_m: nan, ..layout.clone() }, "object_margin_m"),
        (ArrowLayoutConfig { support_crossing_m: inf, ..layout.clone() }, "support_crossing_m"),
        (ArrowLayoutConfig { fan_half_angle_deg: nan, ..layout.clone() }, "fan_half_angle_deg"),
    ] {
        assert_eq!(bad.validate().unwrap_err().path, path);
    }
    let map = MapStyle::default();
    for (bad, path) in [
        (MapStyle { view_size_m: inf, ..map.clone() }, "view_size_m"),
        (MapStyle { robot_radius_m: nan, ..map.clone() }, "robot_radius_m"),
        (MapStyle { shaft_px: nan, ..map.clone() }, "shaft_px"),
        (MapStyle { fan_alpha: f32::NAN, ..map.clone() }, "fan_alpha"),
    ] {
        assert_eq!(bad.validate().unwrap_err().path, path);
    }
    let cluster = ClusterConfig { min_distance_m: nan, ..ClusterConfig::default() };
    assert_eq!(cluster.validate().unwrap_err().path, "min_distance_m");
    let style = HeatmapStyle { crop_radius_m: nan, ..HeatmapStyle::default() };
    assert_eq!(style.validate().unwrap_err().path, "crop_radius_m");
    // The defaults are valid.
    assert!(layout.validate().is_ok() && map.validate().is_ok() && HeatmapStyle::default().validate().is_ok());
    assert!(ClusterConfig::default().validate().is_ok());
}

#[test]
fn register_adds_the_three_operators() {
    let mut registry = Registry::new();
    dataflow_projection::register(&mut registry);
    assert_eq!(registry.names().collect::<Vec<_>>(), ["arrow-renderer", "keypoint-clusterer", "round-heatmap"]);
    for name in ["arrow-renderer", "keypoint-clusterer", "round-heatmap"] {
        let d = registry.get(name).unwrap();
        assert!(!d.summary.is_empty(), "{name}");
        assert!((d.build)(&Value::Null).is_ok(), "{name}");
    }
}
