//! The episode executor: runs trials of the simulated tasks through the paper's method and
//! reports each one on one line.
//!
//! * [`core`]: the pure state machine (reset -> per step: coarse navigation -> move_base ->
//!   the method -> base placement -> move_base -> IK validation -> execute -> judgement), its
//!   trial report and line, and the validation request that carries the arm's state (start
//!   configuration, held object) from step to step.
//! * [`operator`]: the `episode-executor` operator: ports, config, the sensor gate and the loop
//!   relays (why they exist is documented there).
//!
//! ```
//! use dataflow_episode::core::{Action, EpisodeExecutor, Episode, Event};
//! use dataflow_api::messages::sim::SimCommand;
//!
//! let mut ex = EpisodeExecutor::new(vec![Episode { task: "open_cabinet".into(), trial: 0 }], 50, 2);
//! let actions = ex.handle(Event::Start);
//! assert!(matches!(&actions[0], Action::Command(SimCommand::Reset { task, trial: 0, .. }) if task == "open_cabinet"));
//! ```

pub mod core;
pub mod operator;

use dataflow_api::Registry;

/// Registers `episode-executor`.
pub fn register(registry: &mut Registry) {
    registry.add::<operator::ExecutorOp>();
}
