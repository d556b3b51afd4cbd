//! Every config error the kinematics operators can raise, as `dataflow check` sees it: the
//! descriptor's `ports` (parse + validate) for the config's own rules, its `build` for what
//! only the robot model can tell, each naming the field at fault.

use dataflow_api::messages::kinematics::{
    ReachabilityQuery, ReachabilityResult, RobotShapes, ValidationRequest, ValidationResult,
};
use dataflow_api::messages::sensor::OccupancyGrid;
use dataflow_api::{Message, OperatorDescriptor, PortSpec, Ports, Validate};
use dataflow_kinematics::operators::{IkReachabilityOp, IkValidatorOp};
use dataflow_kinematics::reach_term::ReachTermConfig;
use serde_json::{Value, json};

/// Rules of the validator's config, by the path each error names (relative to `ValidatorConfig`).
fn validator_config_errors() -> Vec<(Value, &'static str)> {
    vec![
        (json!({"max_joint_step": "far"}), "max_joint_step"),
        (json!({"pregrasp_distance_m": -0.1}), "pregrasp_distance_m"),
        (json!({"max_cartesian_step_m": 0.0}), "max_cartesian_step_m"),
        (json!({"max_cartesian_step_rad": -1.0}), "max_cartesian_step_rad"),
        (json!({"max_joint_step": 0.0}), "max_joint_step"),
        (json!({"tracking_spread": -0.1}), "tracking_spread"),
        (json!({"yaw_step_deg": 0.0}), "yaw_step_deg"),
        (json!({"yaw_step_deg": 181.0}), "yaw_step_deg"),
        (json!({"carry_distance_m": -1.0}), "carry_distance_m"),
        (json!({"carry_radius_m": -0.5}), "carry_radius_m"),
        (json!({"carry_height_m": [1.0, 0.9]}), "carry_height_m"),
        (json!({"pregrasp_candidates": 0}), "pregrasp_candidates"),
        (json!({"ik": {"max_attempts": 0}}), "ik.max_attempts"),
        (json!({"scene": {"cell_margin_m": -0.01}}), "scene.cell_margin_m"),
        (json!({"scene": {"unknown_height_m": 0.0}}), "scene.unknown_height_m"),
        (json!({"scene": {"target_clearance_radius_m": -1.0}}), "scene.target_clearance_radius_m"),
        (
            json!({"grasp_frame_from_tool": {"translation": [0.0, 0.0, 0.0], "rotation_xyzw": [0.0, 0.0, 0.0, 0.0]}}),
            "grasp_frame_from_tool",
        ),
    ]
}

/// What only the robot model can tell: checked when the node is built.
fn validator_model_errors() -> Vec<(Value, &'static str)> {
    vec![
        (json!({"urdf_path": "/nonexistent/tiago_dual.urdf"}), "urdf_path"),
        (json!({"start_configuration": [9.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]}), "start_configuration"),
        (json!({"start_configuration": [0.15, 0.2]}), "start_configuration"),
        (json!({"collision": {"default_configurations": [[0.0]]}}), "collision.default_configurations[0]"),
        (json!({"collision": {"excluded_subtrees": ["no_such_joint"]}}), "collision.excluded_subtrees[0]"),
    ]
}

#[test]
fn ik_validator_reports_each_config_error_at_its_field() {
    let d = OperatorDescriptor::of::<IkValidatorOp>();
    for (config, path) in validator_config_errors() {
        let e = (d.ports)(&config).expect_err(&format!("{config} is refused"));
        assert_eq!(e.path, path, "{config}: {e}");
    }
    for (config, path) in validator_model_errors() {
        (d.ports)(&config).unwrap_or_else(|e| panic!("{config} passes the config's own rules: {e}"));
        let e = (d.build)(&config).err().unwrap_or_else(|| panic!("{config} is refused"));
        assert_eq!(e.path, path, "{config}: {e}");
    }
}

#[test]
fn ik_validator_ports_are_the_same_for_a_missing_or_empty_config() {
    let d = OperatorDescriptor::of::<IkValidatorOp>();
    let expected = Ports {
        inputs: vec![
            PortSpec::new("request", &<ValidationRequest as Message>::KIND),
            PortSpec::new("occupancy", &<OccupancyGrid as Message>::KIND),
        ],
        outputs: vec![
            PortSpec::new("result", &<ValidationResult as Message>::KIND),
            PortSpec::new("robot", &<RobotShapes as Message>::KIND),
        ],
    };
    for config in [Value::Null, json!({})] {
        assert_eq!((d.ports)(&config).unwrap(), expected, "{config}");
    }
    assert!((d.build)(&Value::Null).is_ok());
}

#[test]
fn ik_reachability_reports_each_config_error_at_its_field() {
    let d = OperatorDescriptor::of::<IkReachabilityOp>();
    let e = (d.ports)(&json!({"use_occupancy": 1})).expect_err("a number is not a flag");
    assert_eq!(e.path, "use_occupancy");
    for (model, path) in validator_config_errors() {
        let config = json!({ "model": model });
        let e = (d.ports)(&config).expect_err(&format!("{config} is refused"));
        assert_eq!(e.path, format!("model.{path}"), "{config}: {e}");
    }
    for (model, path) in validator_model_errors() {
        let config = json!({ "model": model });
        (d.ports)(&config).unwrap_or_else(|e| panic!("{config} passes the config's own rules: {e}"));
        let e = (d.build)(&config).err().unwrap_or_else(|| panic!("{config} is refused"));
        assert_eq!(e.path, format!("model.{path}"), "{config}: {e}");
    }
}

#[test]
fn ik_reachability_ports_follow_use_occupancy() {
    let d = OperatorDescriptor::of::<IkReachabilityOp>();
    let query = PortSpec::new("query", &<ReachabilityQuery as Message>::KIND);
    let result = vec![PortSpec::new("result", &<ReachabilityResult as Message>::KIND)];
    for config in [Value::Null, json!({}), json!({"use_occupancy": false})] {
        assert_eq!(
            (d.ports)(&config).unwrap(),
            Ports { inputs: vec![query.clone()], outputs: result.clone() },
            "{config}"
        );
    }
    let with_map = (d.ports)(&json!({"use_occupancy": true})).unwrap();
    assert_eq!(
        with_map,
        Ports {
            inputs: vec![query.clone(), PortSpec::new("occupancy", &<OccupancyGrid as Message>::KIND)],
            outputs: result
        }
    );
}

/// The sampler's reachability term is a nested config (the planner prefixes its field).
#[test]
fn reach_term_config_reports_each_error_at_its_field() {
    let cases: Vec<(Value, &str)> = vec![
        (json!({"yaw_step_deg": 200.0}), "yaw_step_deg"),
        (json!({"max_turns": 0}), "max_turns"),
        (json!({"quantum_m": 0.0}), "quantum_m"),
        (json!({"quantum_rad": -0.01}), "quantum_rad"),
        (json!({"contact_tolerance_m": 0.1}), "contact_tolerance_m"),
        (json!({"ik": {"max_attempts": 0}}), "ik.max_attempts"),
        (json!({"ik": {"time_budget_us": 5000}}), "ik.time_budget_us"),
        (json!({"transit_step_rad": 1.5}), "transit_step_rad"),
        (json!({"scene": {"unknown_height_m": -1.0}}), "scene.unknown_height_m"),
    ];
    for (config, path) in cases {
        let c: ReachTermConfig = serde_json::from_value(config.clone()).unwrap();
        let e = c.validate().expect_err(&format!("{config} is refused"));
        assert_eq!(e.path, path, "{config}: {e}");
    }
    let c: ReachTermConfig = serde_json::from_value(json!({})).unwrap();
    assert_eq!(c, ReachTermConfig::default());
    assert_eq!(c.validate(), Ok(()));
}

/// A URDF the config does not name came from the environment (`$TIAGO_URDF`, the venv): no
/// field of the config is to blame.
#[test]
fn a_urdf_from_the_environment_is_the_config_s_as_a_whole() {
    use dataflow_kinematics::error::ModelError;
    let missing = || ModelError::UrdfNotFound { looked: "$TIAGO_URDF unset".into() };
    assert_eq!(missing().into_config_error(false).path, "");
    assert_eq!(missing().into_config_error(true).path, "urdf_path");
    let field = ModelError::from(dataflow_api::ConfigError::at("default_configurations[0]", "out of limits"));
    assert_eq!(field.within("collision").into_config_error(false).path, "collision.default_configurations[0]");
}
