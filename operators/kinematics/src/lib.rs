//! TIAGo++ kinematics for the IK validator (issue 7): the URDF model, FK, IK with joint
//! limits, arm collision checking with parry3d, the `ik-validator` and `ik-reachability`
//! operators, and the `ik` benchmark.
//!
//! * [`model`]: `tiago_dual.urdf` (found by [`model::find_tiago_urdf`]) parsed with urdf-rs
//!   0.10; the chain `torso_lift_joint`, `arm_left_1_joint` ... `arm_left_7_joint` to the
//!   fixed frame `hand_left_grasping_frame` (palm + 0.13 m), built from the URDF; limits are the
//!   URDF's, no tighter ones are applied.
//! * [`ik`]: damped least squares with an active set at the joint limits, seeded random
//!   restarts under a time budget, reach-bound early rejection; full 6-DoF or free rotation
//!   about the approach axis. The *tool frame* is the grasp frame turned so that its z is the
//!   approach axis (see [`ik::default_tip_from_tool`]), matching `StepTruth::grasps`.
//! * [`collision`]: convex hulls of the URDF collision meshes, one per connected part (the
//!   torso core is 10 boxes; the hull of the whole mesh gave false arm/torso self-collisions),
//!   checked against occupancy-grid
//!   boxes, object boxes and the robot's own base and torso (parry3d 0.31 on glam, converted
//!   from nalgebra at one boundary: [`collision::to_parry_pose`]).
//! * [`validator`]: the pure core of the `ik-validator` operator (pre-grasp, grasp, densified
//!   motion, one IK branch, collision-checked segments); [`reachability`]: the planner's
//!   reachability query; [`operators`]: the thin `Operator` impls; [`bench`]: `ik`.
//!
//! Checked against the simulator: `scripts/sim_check.py` validates each task at the scene's
//! reference base and executes our trajectory in `sim_bridge` (see README.md for the figures).

pub mod bench;
pub mod collision;
pub mod error;
pub mod ik;
pub mod mesh;
pub mod model;
pub mod operators;
pub mod reachability;
pub mod scene;
pub mod validator;

use dataflow_api::Registry;

/// Registers this crate's built-in operators (`ik-validator`, `ik-reachability`).
pub fn register(registry: &mut Registry) {
    operators::register(registry);
}
