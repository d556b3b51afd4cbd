//! `dataflow`: a declarative dataflow runtime for affordance-guided base placement.
//!
//! A YAML graph ([`spec`]) is validated into a [`plan`]; the [`supervisor`] runs one process
//! per node ([`node`] for built-in operators, any program for external nodes), moving frames
//! over iceoryx2 shared memory locally and Zenoh to other languages and machines
//! ([`transport`]), and records every edge to MCAP ([`record`]).
//!
//! The binary is a thin `main` around [`cli::main`], so the whole CLI is testable in-process.

pub mod bench;
pub mod bench_oracle;
pub mod bench_tasks;
pub mod cli;
pub mod graph;
pub mod node;
pub mod oracle;
pub mod plan;
pub mod record;
pub mod recorded_sensors;
pub mod replay;
pub mod spec;
pub mod supervisor;
pub mod test_ops;
pub mod transport;

/// Every built-in operator of this build.
pub fn registry() -> dataflow_api::Registry {
    let mut r = dataflow_api::Registry::new();
    test_ops::register(&mut r);
    dataflow_perception::register(&mut r);
    dataflow_projection::register(&mut r);
    dataflow_planner::register(&mut r);
    dataflow_vlm::register(&mut r);
    dataflow_kinematics::register(&mut r);
    dataflow_executor::register(&mut r);
    recorded_sensors::register(&mut r);
    oracle::register(&mut r);
    r
}
