//! Prints the `surface` benchmark's JSON: `cargo run --release -p dataflow-perception --example bench_surface`.

fn main() {
    match dataflow_perception::bench::bench_surface(&Default::default()) {
        Ok(v) => println!("{}", serde_json::to_string_pretty(&v).expect("JSON")),
        Err(e) => {
            eprintln!("bench_surface: {e}");
            std::process::exit(1);
        }
    }
}
