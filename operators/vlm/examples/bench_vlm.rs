//! Prints the `vlm` benchmark's JSON: `cargo run --release -p dataflow-vlm --example bench_vlm`.
fn main() {
    match dataflow_vlm::bench::bench_vlm(200, 3) {
        Ok(v) => println!("{}", serde_json::to_string_pretty(&v).expect("JSON")),
        Err(e) => {
            eprintln!("bench_vlm failed: {e}");
            std::process::exit(1);
        }
    }
}
