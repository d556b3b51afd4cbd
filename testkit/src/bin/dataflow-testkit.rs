//! `dataflow-testkit`: the `dataflow` command line with the test operators added to the
//! product's registry. The whole-system tests run their graphs with it; nodes it starts are this
//! same executable, so they know the test operators too.

fn main() {
    let mut registry = dataflow::registry();
    dataflow_testkit::register(&mut registry);
    std::process::exit(dataflow::cli::main_with(registry));
}
