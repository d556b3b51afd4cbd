//! Prints the `planner` benchmark's JSON: `cargo run --release -p dataflow-planner --example bench_planner`.

fn main() {
    match dataflow_planner::bench::bench_planner() {
        Ok(json) => println!("{}", serde_json::to_string_pretty(&json).expect("JSON")),
        Err(e) => {
            eprintln!("bench_planner failed: {e}");
            std::process::exit(1);
        }
    }
}
