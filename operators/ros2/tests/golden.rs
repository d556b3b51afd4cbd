//! CDR round trips against the Python `rosbags` package (`tests/golden/cdr.json`, made by
//! `tests/python/ros2_golden.py`): every payload, little and big endian, decodes to the fields
//! rosbags serialised, and encodes back to the same bytes.

use dataflow_ros2::msg::{
    CameraInfo, CompressedImage, GoalStatusArray, Image, JointState, JointTrajectory, OccupancyGrid, PoseStamped,
    StringMessage, TfMessage,
};
use dataflow_ros2::{CdrError, Endianness, RosMessage, decode, encode};
use serde::{Deserialize, Serialize};
use serde_json::Value;

fn golden() -> Value {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/cdr.json");
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

fn hex(s: &str) -> Vec<u8> {
    (0..s.len()).step_by(2).map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap()).collect()
}

/// JSON values equal, numbers within float32 rounding.
fn same(a: &Value, b: &Value) -> bool {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            x == y || (x - y).abs() <= 1e-6 * x.abs().max(y.abs())
        }
        (Value::Array(x), Value::Array(y)) => x.len() == y.len() && x.iter().zip(y).all(|(u, v)| same(u, v)),
        (Value::Object(x), Value::Object(y)) => {
            x.len() == y.len() && x.iter().all(|(k, u)| y.get(k).is_some_and(|v| same(u, v)))
        }
        _ => a == b,
    }
}

fn check<'a, T>(entry: &Value, le: &'a [u8], be: &'a [u8])
where
    T: Deserialize<'a> + Serialize + RosMessage + std::fmt::Debug + PartialEq,
{
    let name = entry["name"].as_str().unwrap();
    let from_le: T = decode(le).unwrap_or_else(|e| panic!("{name}: {e}"));
    let from_be: T = decode(be).unwrap_or_else(|e| panic!("{name}: {e}"));
    assert_eq!(from_le, from_be, "{name}: the byte orders disagree");
    let fields = serde_json::to_value(&from_le).unwrap();
    assert!(same(&fields, &entry["fields"]), "{name}: ours {fields}\nrosbags {}", entry["fields"]);
    assert_eq!(encode(&from_le, Endianness::Little).unwrap(), le, "{name}: little-endian bytes");
    assert_eq!(encode(&from_le, Endianness::Big).unwrap(), be, "{name}: big-endian bytes");
}

#[test]
fn every_message_type_round_trips_against_rosbags_in_both_byte_orders() {
    let g = golden();
    let mut types = std::collections::BTreeSet::new();
    for entry in g["entries"].as_array().unwrap() {
        let (le, be) = (hex(entry["le"].as_str().unwrap()), hex(entry["be"].as_str().unwrap()));
        let ty = entry["type"].as_str().unwrap();
        match ty {
            "sensor_msgs/msg/Image" => check::<Image>(entry, &le, &be),
            "sensor_msgs/msg/CompressedImage" => check::<CompressedImage>(entry, &le, &be),
            "sensor_msgs/msg/CameraInfo" => check::<CameraInfo>(entry, &le, &be),
            "tf2_msgs/msg/TFMessage" => check::<TfMessage>(entry, &le, &be),
            "nav_msgs/msg/OccupancyGrid" => check::<OccupancyGrid>(entry, &le, &be),
            "geometry_msgs/msg/PoseStamped" => check::<PoseStamped>(entry, &le, &be),
            "trajectory_msgs/msg/JointTrajectory" => check::<JointTrajectory>(entry, &le, &be),
            "std_msgs/msg/String" => check::<StringMessage>(entry, &le, &be),
            "action_msgs/msg/GoalStatusArray" => check::<GoalStatusArray>(entry, &le, &be),
            "sensor_msgs/msg/JointState" => check::<JointState>(entry, &le, &be),
            other => panic!("no type for {other}"),
        }
        types.insert(ty.to_string());
    }
    assert_eq!(types.len(), 10, "{types:?}");
}

/// Decoding borrows the pixels: the image's data is a slice of the payload.
#[test]
fn image_data_is_borrowed_from_the_payload() {
    let g = golden();
    let entry = g["entries"].as_array().unwrap().iter().find(|e| e["name"] == "rgb8 2x2").unwrap();
    let le = hex(entry["le"].as_str().unwrap());
    let image: Image = decode(&le).unwrap();
    let range = le.as_ptr_range();
    assert!(range.contains(&image.data.as_ptr()), "the data was copied");
    assert_eq!(image.data, (0u8..12).collect::<Vec<_>>());
}

/// Bad payloads are typed errors naming the message type: too short, another encapsulation,
/// truncated bodies at every length, bytes after the message.
#[test]
fn bad_payloads_are_named_errors() {
    let g = golden();
    let entry = g["entries"].as_array().unwrap().iter().find(|e| e["name"] == "xtion").unwrap();
    let le = hex(entry["le"].as_str().unwrap());
    assert!(matches!(decode::<CameraInfo>(&le[..3]), Err(CdrError::NoHeader { .. })));
    let mut pl = le.clone();
    pl[1] = 0x03; // PL_CDR_LE
    let e = decode::<CameraInfo>(&pl).unwrap_err();
    assert!(matches!(e, CdrError::Encapsulation { .. }), "{e}");
    assert!(e.to_string().contains("sensor_msgs/msg/CameraInfo"), "{e}");
    for cut in 4..le.len() {
        let e = decode::<CameraInfo>(&le[..cut]).unwrap_err();
        assert!(e.to_string().starts_with("sensor_msgs/msg/CameraInfo"), "cut at {cut}: {e}");
    }
    let mut long = le.clone();
    long.extend_from_slice(&[0; 8]);
    assert!(matches!(decode::<CameraInfo>(&long), Err(CdrError::Trailing { extra: 8, .. })));
    // A string length beyond the payload is an error, not an allocation.
    let mut hostile = le.clone();
    hostile[16..20].copy_from_slice(&u32::MAX.to_le_bytes());
    assert!(decode::<CameraInfo>(&hostile).is_err());
}

/// The checked-in vectors are what the pinned `rosbags` makes today (run where the venv is).
#[test]
fn the_golden_file_is_what_rosbags_makes() {
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let python = repo.join(".venv/bin/python");
    assert!(python.exists(), "{} is missing: run scripts/setup-python.sh", python.display());
    let out = std::env::temp_dir().join(format!("ros2-golden-{}.json", std::process::id()));
    let o =
        std::process::Command::new(&python).arg(repo.join("tests/python/ros2_golden.py")).arg(&out).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let made: Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    let _ = std::fs::remove_file(&out);
    assert_eq!(made, golden(), "tests/golden/cdr.json is stale: run tests/python/ros2_golden.py on it");
}
