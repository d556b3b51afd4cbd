//! The planners' typed errors. Each names its cause and maps to a wire
//! [`PlanningFailureKind`] so a failure travels to the recording as data.

use dataflow_api::messages::planning::{PlanningFailure, PlanningFailureKind};
use thiserror::Error;

/// Why a planner could not produce a result.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PlannerError {
    #[error("non-finite input: {what}")]
    NonFinite { what: &'static str },
    #[error("{what} is unusable: {detail}")]
    EmptyMap { what: &'static str, detail: String },
    #[error("invalid planner config: {0}")]
    InvalidConfig(String),
    #[error("X_free has no free cell within r_max = {r_max} m of g = ({:.3}, {:.3})", g[0], g[1])]
    NoFreeCellWithinRadius { g: [f64; 2], r_max: f64 },
    #[error("no candidate accepted in {drawn} Gaussian draws around ({:.3}, {:.3}) (free space within reach is too small for the draw budget)", centre[0], centre[1])]
    NoCandidateAccepted { centre: [f64; 2], drawn: u64 },
    #[error("round {round}: the ranking holds {got} indices, {needed} are needed")]
    RankingTooShort { round: u32, got: usize, needed: usize },
    #[error("round {round}: the ranking names index {index}, the candidate set has indices 1..={max}")]
    RankingUnknownIndex { round: u32, index: u32, max: usize },
    #[error("round {round}: the ranking names index {index} twice")]
    RankingDuplicateIndex { round: u32, index: u32 },
    #[error(
        "ranking for optimisation {got_optimisation} round {got_round}, expected optimisation {expected_optimisation} round {expected_round}"
    )]
    RankingOutOfOrder { expected_optimisation: u64, expected_round: u32, got_optimisation: u64, got_round: u32 },
    #[error("a ranking arrived but no optimisation is in flight")]
    NotInFlight,
    #[error("the start ({:.3}, {:.3}) is {why}", start[0], start[1])]
    StartNotFree { start: [f64; 2], why: &'static str },
    #[error("no goal cell: {0}")]
    NoGoalCell(String),
    #[error("the goal region is unreachable from the start ({searched} after a full search)")]
    GoalUnreachable { searched: String },
    /// RRT* ran its whole iteration budget without a tree node in the goal. Not a proof that
    /// the goal is unreachable (its wire kind is still `goal_unreachable`, the nearest one).
    #[error(
        "RRT* found no path to the goal region: stopped by iterations after {iterations} (max_iterations), {nodes} tree nodes, {goal_cells} goal cells; the goal may still be reachable"
    )]
    NoPathWithinIterations { iterations: u64, nodes: usize, goal_cells: usize },
    #[error("the placement ({:.3}, {:.3}) coincides with g: no heading", at[0], at[1])]
    DegenerateHeading { at: [f64; 2] },
    /// The reachability term (issue 13) could not score: its inputs or its model.
    #[error("{0}")]
    Reachability(String),
}

impl PlannerError {
    /// The wire kind of this error.
    pub fn kind(&self) -> PlanningFailureKind {
        use PlanningFailureKind as K;
        match self {
            PlannerError::NonFinite { .. } => K::NonFiniteInput,
            PlannerError::EmptyMap { .. } => K::EmptyMap,
            PlannerError::InvalidConfig(_) => K::InvalidConfig,
            PlannerError::NoFreeCellWithinRadius { .. } => K::NoFreeCellWithinRadius,
            PlannerError::NoCandidateAccepted { .. } => K::NoCandidateAccepted,
            PlannerError::RankingTooShort { .. } => K::RankingTooShort,
            PlannerError::RankingUnknownIndex { .. } => K::RankingUnknownIndex,
            PlannerError::RankingDuplicateIndex { .. } => K::RankingDuplicateIndex,
            PlannerError::RankingOutOfOrder { .. } | PlannerError::NotInFlight => K::RankingOutOfOrder,
            PlannerError::StartNotFree { .. } => K::StartNotFree,
            PlannerError::NoGoalCell(_) => K::NoGoalCell,
            PlannerError::GoalUnreachable { .. } | PlannerError::NoPathWithinIterations { .. } => K::GoalUnreachable,
            PlannerError::DegenerateHeading { .. } => K::DegenerateHeading,
            PlannerError::Reachability(_) => K::MissingInput,
        }
    }

    /// The failure as it travels on the wire.
    pub fn to_failure(&self) -> PlanningFailure {
        PlanningFailure { kind: self.kind(), detail: self.to_string() }
    }
}

/// Checks that every coordinate is finite.
pub(crate) fn finite(what: &'static str, values: &[f64]) -> Result<(), PlannerError> {
    if values.iter().all(|v| v.is_finite()) { Ok(()) } else { Err(PlannerError::NonFinite { what }) }
}
