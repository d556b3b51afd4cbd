//! Runs the validator core once on JSON from stdin and prints the `ValidationResult` JSON:
//! `{"base_pose": Pose2, "ground_truth": GroundTruth, "step": 0, "occupancy": {"width", "height",
//! "resolution", "origin_x", "origin_y", "cells": [u8...]}}` (occupancy optional).
//! Used by `scripts/sim_check.py` to execute our trajectories in the simulator.

use std::io::Read;

use dataflow_api::messages::sensor::{OccupancyGrid, Pose2};
use dataflow_api::messages::sim::GroundTruth;
use dataflow_kinematics::validator::{Validator, ValidatorConfig};

#[derive(serde::Deserialize)]
struct Grid {
    width: u32,
    height: u32,
    resolution: f32,
    origin_x: f64,
    origin_y: f64,
    cells: Vec<u8>,
}

#[derive(serde::Deserialize)]
struct Input {
    base_pose: Pose2,
    ground_truth: GroundTruth,
    #[serde(default)]
    step: u32,
    occupancy: Option<Grid>,
    #[serde(default)]
    config: Option<ValidatorConfig>,
}

fn main() {
    let mut text = String::new();
    if let Err(e) = std::io::stdin().read_to_string(&mut text) {
        eprintln!("stdin: {e}");
        std::process::exit(2);
    }
    let input: Input = match serde_json::from_str(&text) {
        Ok(v) => v,
        Err(e) => {
            eprintln!("bad input JSON: {e}");
            std::process::exit(2);
        }
    };
    let mut v = match Validator::new(input.config.unwrap_or_default()) {
        Ok(v) => v,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    };
    let grid = input.occupancy.map(|g| OccupancyGrid { width: g.width, height: g.height, resolution: g.resolution, origin_x: g.origin_x, origin_y: g.origin_y, cells: g.cells, heights: None });
    let Some(step) = input.ground_truth.steps.get(input.step as usize) else {
        eprintln!("ground truth has no step {}", input.step);
        std::process::exit(2);
    };
    let r = v.validate(&input.base_pose, input.step, step, grid.as_ref(), Vec::new());
    println!("{}", serde_json::to_string(&r).expect("JSON"));
}
