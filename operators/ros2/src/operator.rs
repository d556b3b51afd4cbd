//! `ros2-bag-sensors`: a rosbag2 log of a robot as the sensor source. It answers the k-th
//! command of the episode executor (every command but `shutdown`, which ends it) with the bag's
//! k-th observation ([`crate::bag`]), on the simulator bridge's sensor ports: `camera_info`,
//! `rgb`, `depth`, `base_pose`, `occupancy`, in the bridge's order. What a bag has no topic for
//! (the task, segmentation, the outcome of a command) comes from elsewhere in the graph
//! (`graphs/ours-ros2-bag.yml` takes them from the recording of the run the bag was made from).

use std::collections::VecDeque;
use std::path::PathBuf;

use dataflow_api::messages::sensor::{CameraInfo, DepthImage, Image, OccupancyGrid, Pose2};
use dataflow_api::messages::sim::SimCommand;
use dataflow_api::operator::{ConfigError, Validate};
use dataflow_api::{BuiltinOperator, Context, Flow, Operator, OperatorError, Output, Ports, Received, Registry};
use serde::{Deserialize, Serialize};

use crate::bag::{BagSettings, Observation, observations};

/// Config of `ros2-bag-sensors`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Ros2BagConfig {
    /// The rosbag2 folder (or one of its `.mcap` files), relative to the graph's folder.
    pub bag: PathBuf,
    #[serde(flatten)]
    pub settings: BagSettings,
}

impl Validate for Ros2BagConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        let s = &self.settings;
        for (field, v) in [("pair_tolerance_ms", s.pair_tolerance_ms), ("tf_tolerance_ms", s.tf_tolerance_ms)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(ConfigError::at(field, format!("{v}: expected a non-negative number of milliseconds")));
            }
        }
        if !(s.depth_min_m.is_finite()
            && s.depth_max_m.is_finite()
            && 0.0 <= s.depth_min_m
            && s.depth_min_m < s.depth_max_m)
        {
            return Err(ConfigError::at(
                "depth_min_m",
                format!("[{}, {}]: expected 0 <= min < max metres", s.depth_min_m, s.depth_max_m),
            ));
        }
        if !(0 <= s.free_threshold && s.free_threshold < s.occupied_threshold && s.occupied_threshold <= 100) {
            return Err(ConfigError::at(
                "occupied_threshold",
                format!(
                    "free {} / occupied {}: expected 0 <= free < occupied <= 100",
                    s.free_threshold, s.occupied_threshold
                ),
            ));
        }
        for (field, topic) in [
            ("topics.rgb", &s.topics.rgb),
            ("topics.depth", &s.topics.depth),
            ("topics.camera_info", &s.topics.camera_info),
            ("topics.tf", &s.topics.tf),
            ("topics.tf_static", &s.topics.tf_static),
            ("topics.map", &s.topics.map),
        ] {
            if !topic.starts_with('/') {
                return Err(ConfigError::at(field, format!("`{topic}`: a ROS 2 topic name starts with `/`")));
            }
        }
        Ok(())
    }
}

/// The operator.
pub struct Ros2BagSensors {
    observations: VecDeque<Observation>,
    total: usize,
    answered: usize,
}

impl Ros2BagSensors {
    pub const COMMAND: &str = "command";
}

/// The simulator bridge's sensor ports, which `ros2-bag-sensors` and `ros2-bridge` both have.
pub mod sensor_port {
    use super::{CameraInfo, DepthImage, Image, OccupancyGrid, Output, Pose2};

    pub const CAMERA_INFO: Output<CameraInfo> = Output::new("camera_info");
    pub const RGB: Output<Image> = Output::new("rgb");
    pub const DEPTH: Output<DepthImage> = Output::new("depth");
    pub const BASE_POSE: Output<Pose2> = Output::new("base_pose");
    pub const OCCUPANCY: Output<OccupancyGrid> = Output::new("occupancy");
}

/// The sensor ports of a node (after its inputs).
pub(crate) fn with_sensor_outputs(ports: Ports) -> Ports {
    ports
        .output(&sensor_port::CAMERA_INFO)
        .output(&sensor_port::RGB)
        .output(&sensor_port::DEPTH)
        .output(&sensor_port::BASE_POSE)
        .output(&sensor_port::OCCUPANCY)
}

/// Sends an observation on the sensor ports, in the bridge's order.
pub(crate) fn send_observation(o: &Observation, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
    ctx.send(&sensor_port::CAMERA_INFO, &o.camera_info)?;
    ctx.send(&sensor_port::RGB, &o.rgb.view())?;
    ctx.send(&sensor_port::DEPTH, &o.depth.view())?;
    ctx.send(&sensor_port::BASE_POSE, &o.base_pose)?;
    ctx.send(&sensor_port::OCCUPANCY, &o.occupancy)?;
    Ok(())
}

impl BuiltinOperator for Ros2BagSensors {
    const NAME: &'static str = "ros2-bag-sensors";
    const SUMMARY: &'static str = "a rosbag2 log (MCAP, CDR) as the sensor source: RGB-D pairs, camera info, the camera and base poses from tf, the map; one observation per command";
    type Config = Ros2BagConfig;

    fn ports(_: &Ros2BagConfig) -> Ports {
        with_sensor_outputs(Ports::new().input::<SimCommand>(Self::COMMAND))
    }

    /// Reads the whole bag: a bag that cannot give every observation is refused before the run.
    fn new(config: Ros2BagConfig) -> Result<Self, ConfigError> {
        let list = observations(&config.bag, &config.settings).map_err(|e| ConfigError::at("bag", e.to_string()))?;
        if list.is_empty() {
            return Err(ConfigError::at(
                "bag",
                format!("{}: no RGB image on {}", config.bag.display(), config.settings.topics.rgb),
            ));
        }
        Ok(Ros2BagSensors { total: list.len(), observations: list.into(), answered: 0 })
    }
}

impl Operator for Ros2BagSensors {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        if msg.input != Self::COMMAND {
            return Err(OperatorError::failed(format!("{} has no input `{}`", Self::NAME, msg.input)));
        }
        let command: SimCommand = msg.decode()?;
        if matches!(command, SimCommand::Shutdown { .. }) {
            if !self.observations.is_empty() {
                eprintln!(
                    "[{}] shutdown after {} of the bag's {} observations; {} left unused",
                    Self::NAME,
                    self.answered,
                    self.total,
                    self.observations.len()
                );
            }
            return Ok(Flow::Finish);
        }
        let Some(o) = self.observations.pop_front() else {
            return Err(OperatorError::failed(format!(
                "command {} ({:?}) has no observation: the bag has {}",
                self.answered + 1,
                command,
                self.total
            )));
        };
        self.answered += 1;
        send_observation(&o, ctx)?;
        Ok(Flow::Continue)
    }

    fn on_upstream_closed(&mut self, _ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        Ok(Flow::Finish)
    }
}

/// Registers `ros2-bag-sensors`.
pub fn register(registry: &mut Registry) {
    registry.add::<Ros2BagSensors>();
}
