//! Prints the `ik` benchmark's JSON. Optional argument: a JSON object of parameters, e.g.
//! `cargo run --release -p dataflow-kinematics --example bench_ik -- '{"pybullet_subset": 50}'`.

fn main() {
    let params = match std::env::args().nth(1) {
        Some(a) => match serde_json::from_str(&a) {
            Ok(v) => v,
            Err(e) => {
                eprintln!("bad parameters JSON: {e}");
                std::process::exit(2);
            }
        },
        None => serde_json::Value::Null,
    };
    match dataflow_kinematics::bench::bench_ik(&params) {
        Ok(v) => println!("{}", serde_json::to_string_pretty(&v).expect("JSON")),
        Err(e) => {
            eprintln!("bench ik failed: {e}");
            std::process::exit(1);
        }
    }
}
