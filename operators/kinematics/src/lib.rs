//! TIAGo++ kinematics for the IK validator (issues 7 and 12): the URDF model, FK, IK with
//! joint limits, arm collision checking with parry3d, the world the simulator's judge sees,
//! the `ik-validator` and `ik-reachability` operators, and the `ik` benchmark.
//!
//! * [`model`]: `tiago_dual.urdf` (found by [`model::find_tiago_urdf`]) parsed with urdf-rs
//!   0.10; the chain `torso_lift_joint`, `arm_left_1_joint` ... `arm_left_7_joint` to the
//!   fixed frame `hand_left_grasping_frame` (palm + 0.13 m), built from the URDF; limits are the
//!   URDF's, no tighter ones are applied.
//! * [`ik`]: damped least squares with an active set at the joint limits, seeded random
//!   restarts bounded by attempts, restarts near a seed that keep its branch, reach-bound early
//!   rejection; full 6-DoF or free rotation about the approach axis. The *tool frame* is the
//!   grasp frame turned so that its z is the approach axis (see [`ik::default_tip_from_tool`]),
//!   matching `StepTruth::grasps`.
//! * [`collision`]: convex hulls of the URDF collision meshes, one per connected part (the
//!   torso core is 10 boxes; the hull of the whole mesh gave false arm/torso self-collisions),
//!   checked against the [`scene`] and the robot's own body (parry3d 0.31 on glam, converted
//!   from nalgebra at one boundary: [`collision::to_parry_pose`]).
//! * [`scene`]: the obstacle map's columns at their heights, the task's objects exact, doors
//!   turning with the hand, the held object, with the judge's one contact tolerance.
//! * [`validator`]: the pure core of the `ik-validator` operator (one request: pre-grasp, grasp,
//!   motion, carry, or release; free-yaw and branch search; the judge's joint steps checked);
//!   [`reachability`]: the planner's reachability query; [`reach_term`]: the sampler's
//!   reachability term (issue 13: a score in [0, 1] per candidate base, from the perceived map); [`operators`]: the thin `Operator`
//!   impls; [`bench`]: `ik`.
//!
//! Checked against the simulator by `dataflow bench agreement` and `dataflow bench oracle`
//! (see README.md).

pub mod bench;
pub mod collision;
pub mod error;
pub mod ik;
pub mod mesh;
pub mod model;
pub mod operators;
pub mod reach_term;
pub mod reachability;
mod rules;
pub mod scene;
pub mod shapes;
pub mod validator;

use dataflow_api::Registry;

/// Registers this crate's built-in operators (`ik-validator`, `ik-reachability`).
pub fn register(registry: &mut Registry) {
    operators::register(registry);
}
