//! The `dataflow` command line: the runtime's commands over the product's registry, and
//! `bench`. `main` returns the process exit code (see `dataflow_runtime::cli` for the codes).

use anyhow::Result;
use clap::{Parser, Subcommand};
use dataflow_api::Registry;
use dataflow_bench::cli::BenchCmd;
use dataflow_runtime::cli::Command;

#[derive(Debug, Parser)]
#[command(
    name = "dataflow",
    version,
    about = "Run, check and record dataflow graphs of operator processes (iceoryx2 + Zenoh + MCAP)."
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    #[command(flatten)]
    Runtime(Command),
    /// Run a benchmark program; writes target/bench/<name>.json.
    Bench {
        #[command(subcommand)]
        bench: BenchCmd,
    },
    /// The transport bench's peer process.
    #[command(name = "__bench-peer", hide = true)]
    BenchPeer { mode: String, id: String, endpoint: String, frames: usize },
}

/// The `dataflow` binary.
pub fn main() -> i32 {
    main_with(crate::registry())
}

/// The `dataflow` command line over another registry (the test kit's binary adds its test
/// operators to the product's).
pub fn main_with(registry: Registry) -> i32 {
    let cli = Cli::parse();
    dataflow_runtime::cli::init();
    dataflow_runtime::cli::exit_code(dispatch(cli.command, &registry))
}

fn dispatch(cmd: Cmd, registry: &Registry) -> Result<i32> {
    match cmd {
        Cmd::Runtime(c) => dataflow_runtime::cli::dispatch(c, registry),
        Cmd::Bench { bench } => dataflow_bench::cli::run(bench),
        Cmd::BenchPeer { mode, id, endpoint, frames } => {
            dataflow_bench::programs::transport_peer(&mode, &id, &endpoint, frames)?;
            Ok(0)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn the_runtime_commands_and_bench_are_mounted() {
        let names: Vec<String> = Cli::command().get_subcommands().map(|c| c.get_name().to_string()).collect();
        for expected in ["run", "check", "graph", "replay", "record-info", "operators", "kinds", "bench", "__node"] {
            assert!(names.iter().any(|n| n == expected), "{expected} missing from {names:?}");
        }
        let cli = Cli::try_parse_from(["dataflow", "bench", "ik", "--trials", "3"]).unwrap();
        assert!(matches!(cli.command, Cmd::Bench { bench } if bench.name() == "ik"));
    }
}
