//! `dataflow bench <name>`: the benchmark programs, each writing `target/bench/<name>.json`.
//!
//! * [`programs`]: transport (iceoryx2 and Zenoh against a child process), the planner with its
//!   rendering, and the summary files every bench writes;
//! * [`tasks`]: `bench tasks`, every method's graph over the same simulator trials (Tables 1
//!   and 2, the reachability ablation, the noise sweep);
//! * [`oracle`]: the `manipulation-oracle` operator (the stack's ceiling), and
//!   [`oracle_bench`]: `bench oracle` / `bench agreement` over it;
//! * [`cli`]: the `bench` subcommand, one subcommand per bench with its own flags.
//!
//! The simulator benches run graphs as child processes of the same executable (`<exe> run`),
//! so they need the application's registry only through that executable.

pub mod cli;
pub mod oracle;
pub mod oracle_bench;
pub mod programs;
pub mod tasks;

/// Registers the operators the benches' graphs use beyond the product's: `manipulation-oracle`.
pub fn register(registry: &mut dataflow_api::Registry) {
    oracle::register(registry);
}
