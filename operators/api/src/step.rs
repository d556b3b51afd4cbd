//! Which step of the [`Task`] is current: which object the perception operators look for, and
//! which step the renderer's and the clusterer's VLM requests are about.
//!
//! The rule, in this one place so that every operator agrees: the current step index is
//! `first_step` (config, default 0) plus the number of successful `execute` outcomes received
//! since the latest `Task` (only when `advance_on_success` is on, which adds an `outcome`
//! input). A new `Task` (a new trial) resets the count. The object is that step's `object`.

use crate::messages::sim::{Outcome, Task, TaskStep};
use crate::operator::Ports;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The input of the task, whose steps name the objects.
pub const TASK: &str = "task";
/// The input of the outcomes that advance the step (only with `advance_on_success`).
pub const OUTCOME: &str = "outcome";

/// How the current step is chosen (embedded in the operators' configs).
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StepConfig {
    /// The step index used right after a new task.
    pub first_step: u32,
    /// Advance one step per successful `execute` outcome (adds an `outcome` input).
    pub advance_on_success: bool,
}

impl StepConfig {
    /// Adds the inputs the rule needs to an operator's ports: `task`, and `outcome` with
    /// `advance_on_success`.
    pub fn inputs(&self, ports: Ports) -> Ports {
        let ports = ports.input::<Task>(TASK);
        if self.advance_on_success { ports.input::<Outcome>(OUTCOME) } else { ports }
    }
}

#[derive(Debug, Clone, PartialEq, Error)]
pub enum StepError {
    #[error("no task received yet: the object to look for is unknown")]
    NoTask,
    #[error(
        "task `{task}` has {steps} steps; the current step is {index} (first_step {first} + {completed} completed)"
    )]
    OutOfRange { task: String, steps: usize, index: u32, first: u32, completed: u32 },
}

/// Tracks the current task step.
#[derive(Debug, Clone, Default)]
pub struct StepTracker {
    config: StepConfig,
    task: Option<Task>,
    completed: u32,
}

impl StepTracker {
    pub fn new(config: StepConfig) -> Self {
        StepTracker { config, task: None, completed: 0 }
    }

    pub fn on_task(&mut self, task: Task) {
        self.task = Some(task);
        self.completed = 0;
    }

    /// Counts a successful `execute` outcome (when `advance_on_success`). Returns whether the
    /// current step changed.
    pub fn on_outcome(&mut self, outcome: &Outcome) -> bool {
        if self.config.advance_on_success && outcome.command == "execute" && outcome.success == Some(true) {
            self.completed += 1;
            return true;
        }
        false
    }

    pub fn has_task(&self) -> bool {
        self.task.is_some()
    }

    /// The current step's index (also before any task: `first_step`).
    pub fn index(&self) -> u32 {
        self.config.first_step.saturating_add(self.completed)
    }

    /// The current step.
    pub fn current(&self) -> Result<&TaskStep, StepError> {
        let task = self.task.as_ref().ok_or(StepError::NoTask)?;
        let index = self.index();
        task.steps.get(index as usize).ok_or_else(|| StepError::OutOfRange {
            task: task.task.clone(),
            steps: task.steps.len(),
            index,
            first: self.config.first_step,
            completed: self.completed,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::operator::testing::task;

    fn outcome(command: &str, success: Option<bool>) -> Outcome {
        Outcome {
            request_id: 1,
            command: command.into(),
            ok: true,
            success,
            failure: None,
            measured: Default::default(),
        }
    }

    #[test]
    fn steps_advance_on_successful_execution_and_reset_on_a_new_task() {
        let mut t = StepTracker::new(StepConfig { first_step: 0, advance_on_success: true });
        assert_eq!(t.current(), Err(StepError::NoTask));
        t.on_task(task(&["can", "bin"]));
        assert_eq!(t.current().unwrap().object, "can");
        assert!(!t.on_outcome(&outcome("execute", Some(false))));
        assert!(!t.on_outcome(&outcome("move_base", Some(true))));
        assert_eq!(t.current().unwrap().object, "can");
        assert!(t.on_outcome(&outcome("execute", Some(true))));
        assert_eq!(t.current().unwrap().object, "bin");
        assert!(t.on_outcome(&outcome("execute", Some(true))));
        assert!(matches!(t.current(), Err(StepError::OutOfRange { index: 2, steps: 2, .. })));
        t.on_task(task(&["dishwasher"]));
        assert_eq!(t.current().unwrap().object, "dishwasher");

        let mut fixed = StepTracker::new(StepConfig { first_step: 1, advance_on_success: false });
        fixed.on_task(task(&["can", "bin"]));
        assert!(!fixed.on_outcome(&outcome("execute", Some(true))));
        assert_eq!(fixed.current().unwrap().object, "bin");
    }
}
