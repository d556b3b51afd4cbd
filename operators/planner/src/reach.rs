//! The seam between the sampler and the arm's reachability (issue 13, "Ours + reachability").
//!
//! **Why a trait here and the implementation in `dataflow-kinematics`.** The sampler's core is
//! Algorithm 1: it needs a number in [0, 1] per candidate base, not a robot model. With the
//! term behind [`ReachScorer`] the core and its tests (the combined weight, the schedules, the
//! semantic-off ranking) run on a stand-in without a URDF, and the kinematics crate knows
//! nothing of planning. The `coarse-to-fine-sampler` operator, which has the step's inputs,
//! injects the real term (`dataflow_kinematics::reach_term::ReachTerm`, adapted in
//! [`crate::operators`]): so `dataflow-planner` depends on `dataflow-kinematics`, one way.

use dataflow_api::messages::sensor::Pose2;
/// What the term may use of one step: the inputs every method is given. One struct for the
/// seam and the term (`dataflow_kinematics::reach_term` says how each field is used).
pub use dataflow_kinematics::reach_term::ReachStep as ReachInputs;

/// The reachability term of candidate bases.
pub trait ReachScorer: Send {
    /// Begins a step (builds what does not change within it).
    fn begin_step(&mut self, inputs: &ReachInputs<'_>) -> Result<(), String>;
    /// One score in [0, 1] per base (each with the yaw the placement would take there); 0:
    /// the arm cannot act from there. Must not depend on the order of `bases`.
    fn scores(&mut self, bases: &[Pose2]) -> Result<Vec<f64>, String>;
}
