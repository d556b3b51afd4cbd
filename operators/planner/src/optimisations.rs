//! The bookkeeping the sampler and PIVOT share: optimisation ids and the one in flight.

use dataflow_api::messages::planning::{CandidateSet, PlacementMethod, PromptImages};

use crate::error::PlannerError;

/// A running optimisation of a loop core: its round's candidate set carries its id.
pub(crate) trait InFlight {
    fn set(&self) -> &CandidateSet;
}

/// Ids count from 1, one per `begin` (a start that fails keeps its id, so its failure can be
/// reported under it); at most one optimisation is in flight, waiting for a ranking.
pub(crate) struct Optimisations<R> {
    started: u64,
    running: Option<R>,
}

impl<R: InFlight> Optimisations<R> {
    pub(crate) fn new() -> Self {
        Optimisations { started: 0, running: None }
    }

    pub(crate) fn in_flight(&self) -> bool {
        self.running.is_some()
    }

    /// The id of the optimisation in flight.
    pub(crate) fn current(&self) -> Option<u64> {
        self.running.as_ref().map(|r| r.set().optimisation)
    }

    /// The id of the latest `begin` (0 before any).
    pub(crate) fn last(&self) -> u64 {
        self.started
    }

    /// Abandons the optimisation in flight, if any; returns its id.
    pub(crate) fn abort(&mut self) -> Option<u64> {
        self.running.take().map(|r| r.set().optimisation)
    }

    /// Abandons what is in flight and returns the id of a new attempt.
    pub(crate) fn begin(&mut self) -> u64 {
        self.running = None;
        self.started += 1;
        self.started
    }

    /// The optimisation in flight, for reading (the ranking is validated against it).
    pub(crate) fn running(&self) -> Result<&R, PlannerError> {
        self.running.as_ref().ok_or(PlannerError::NotInFlight)
    }

    /// Takes the optimisation in flight out (to run its next round or end it).
    pub(crate) fn take(&mut self) -> Result<R, PlannerError> {
        self.running.take().ok_or(PlannerError::NotInFlight)
    }

    /// Puts an optimisation in flight (after its round was drawn).
    pub(crate) fn resume(&mut self, r: R) {
        self.running = Some(r);
    }
}

/// The candidate set of an optimisation before its first round is drawn: every field the
/// round fills is empty.
pub(crate) fn unstarted_set(
    optimisation: u64,
    method: PlacementMethod,
    label: &str,
    rounds: u32,
    images: PromptImages,
    point: [f64; 2],
    std: f64,
) -> CandidateSet {
    CandidateSet {
        optimisation,
        method,
        label: label.to_string(),
        round: 0,
        rounds,
        final_round: false,
        ranking_size: 0,
        images,
        affordance_point: point,
        alpha: None,
        sigma_s: None,
        semantic_centre: None,
        sampling_mean: point,
        sampling_std: [std; 2],
        candidates: Vec::new(),
    }
}
