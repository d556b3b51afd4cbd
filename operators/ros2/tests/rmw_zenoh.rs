//! The RIHS01 type hashes of the key expressions are the ones `rosbags` computes for ROS 2
//! Jazzy's type definitions.

use dataflow_ros2::rmw_zenoh::RIHS01;

#[test]
fn the_type_hashes_are_rosbags_ones() {
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let python = repo.join(".venv/bin/python");
    assert!(python.exists(), "{} is missing: run scripts/setup-python.sh", python.display());
    let types: Vec<&str> = RIHS01.iter().map(|(t, _)| *t).collect();
    let script = "import sys\nfrom rosbags.typesys import Stores, get_typestore\nts = get_typestore(Stores.ROS2_JAZZY)\nfor t in sys.argv[1:]:\n    print(t, ts.hash_rihs01(t))\n";
    let o = std::process::Command::new(&python).arg("-c").arg(script).args(&types).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let theirs: Vec<(String, String)> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| {
            let (t, h) = l.split_once(' ').unwrap();
            (t.to_string(), h.to_string())
        })
        .collect();
    let ours: Vec<(String, String)> = RIHS01.iter().map(|(t, h)| (t.to_string(), h.to_string())).collect();
    assert_eq!(ours, theirs);
}
