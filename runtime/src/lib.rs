//! `dataflow-runtime`: a declarative dataflow runtime that knows no operator.
//!
//! A YAML graph ([`spec`]) is validated into a [`plan`] against a [`Registry`] of built-in
//! operators that the application brings; the [`supervisor`] runs one process per node ([`node`]
//! for built-in operators, any program for external nodes), moving frames over iceoryx2 shared
//! memory locally and Zenoh to other languages and machines ([`transport`]), and records every
//! edge to MCAP ([`record`]); [`replay`] re-runs built-in operators on a recording. Nodes
//! deployed on other machines run under a `dataflow daemon` there ([`remote`]).
//!
//! A program with its own operators is a `main` of a few lines around [`cli::main`]:
//!
//! ```no_run
//! // fn main() of a program with its own operators:
//! let mut registry = dataflow_api::Registry::new();
//! // registry.add::<MyOperator>(); for each operator type (see ARCHITECTURE.md)
//! std::process::exit(dataflow_runtime::cli::main(registry));
//! ```
//!
//! Node processes are the same executable started again (`<exe> __node ...`), so the registry a
//! program composes is the one its nodes run.

pub use dataflow_api::Registry;

pub mod cli;
pub mod compose;
pub mod config_schema;
pub mod graph;
pub mod live;
pub mod node;
pub mod plan;
pub mod record;
pub mod remote;
pub mod replay;
pub mod spec;
pub mod supervisor;
pub mod transport;
pub mod validate;
pub mod viewer_schema;
