//! Prints the `backproject` benchmark's JSON: `cargo run --release -p dataflow-perception --example bench_backproject`.

fn main() {
    match dataflow_perception::bench::bench_backproject(&Default::default()) {
        Ok(v) => println!("{}", serde_json::to_string_pretty(&v).expect("JSON")),
        Err(e) => {
            eprintln!("bench_backproject: {e}");
            std::process::exit(1);
        }
    }
}
