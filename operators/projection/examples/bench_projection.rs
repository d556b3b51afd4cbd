//! Prints the projection benchmark as JSON (see `dataflow_projection::bench`):
//!
//!     cargo run --release -p dataflow-projection --example bench_projection [-- CAPTURE_DIR [RUNS]]
//!
//! CAPTURE_DIR: a pybullet frame captured by `scripts/capture_pybullet_frame.py`; without it the
//! synthetic 1280x720 cabinet scene is used.

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let dir = args.get(1).map(std::path::PathBuf::from);
    let runs = args.get(2).and_then(|r| r.parse().ok()).unwrap_or(15);
    match dataflow_projection::bench::bench_projection(dir.as_deref(), runs) {
        Ok(v) => println!("{}", serde_json::to_string_pretty(&v).expect("JSON")),
        Err(e) => {
            eprintln!("bench_projection: {e}");
            std::process::exit(1);
        }
    }
}
