//! Reading rosbag2 logs: a small bag written here (MCAP, CDR, rosbag2's channel layout) gives
//! its observations; each kind of bad input is a typed error naming the topic and the stamp.

use std::path::{Path, PathBuf};

use dataflow_api::messages::sensor::DepthEncoding;
use dataflow_ros2::bag::{BagError, BagSettings, depth_image, observations, rgb_image};
use dataflow_ros2::msg::{
    CameraInfo, Header, Image, MapMetaData, OccupancyGrid, Pose, Quaternion, RegionOfInterest, TfMessage, Time,
    Transform, TransformStamped, Vector3,
};
use dataflow_ros2::{Endianness, RosMessage, encode};
use serde::Serialize;

const S: u64 = 1_700_000_000_000_000_000;

fn header(ns: u64, frame: &str) -> Header {
    Header { stamp: Time::from_nanos(ns), frame_id: frame.into() }
}

fn tf(ns: u64, parent: &str, child: &str, x: f64) -> TransformStamped {
    TransformStamped {
        header: header(ns, parent),
        child_frame_id: child.into(),
        transform: Transform { translation: Vector3 { x, y: 0.0, z: 0.0 }, rotation: Quaternion::default() },
    }
}

/// One message to write: topic, type name, log time, payload.
type Entry = (&'static str, &'static str, u64, Vec<u8>);

fn entry<T: Serialize + RosMessage>(topic: &'static str, ns: u64, m: &T) -> Entry {
    (topic, T::TYPE_NAME, ns, encode(m, Endianness::Little).unwrap())
}

fn rgb(ns: u64, encoding: &str, step: u32, len: usize) -> Vec<u8> {
    let data = vec![7u8; len];
    let img = Image {
        header: header(ns, "xtion_rgb_optical_frame"),
        height: 2,
        width: 3,
        encoding: encoding.into(),
        is_bigendian: 0,
        step,
        data: &data,
    };
    encode(&img, Endianness::Little).unwrap()
}

fn depth_mm(ns: u64, big_endian: bool) -> Vec<u8> {
    let mm: Vec<u8> = [1000u16, 0, 2500, 1, 2, 3]
        .iter()
        .flat_map(|v| if big_endian { v.to_be_bytes() } else { v.to_le_bytes() })
        .collect();
    let img = Image {
        header: header(ns, "xtion_rgb_optical_frame"),
        height: 2,
        width: 3,
        encoding: "16UC1".into(),
        is_bigendian: big_endian as u8,
        step: 6,
        data: &mm,
    };
    encode(&img, Endianness::Little).unwrap()
}

/// A consistent one-observation bag.
fn good() -> Vec<Entry> {
    let info = CameraInfo {
        header: header(S, "xtion_rgb_optical_frame"),
        height: 2,
        width: 3,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: [2.0, 0.0, 1.5, 0.0, 2.0, 1.0, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [0.0; 12],
        binning_x: 0,
        binning_y: 0,
        roi: RegionOfInterest::default(),
    };
    let cells = [0u8, 100, 0xFF, 50, 0, 0];
    let map = OccupancyGrid {
        header: header(S, "map"),
        info: MapMetaData {
            map_load_time: Time::default(),
            resolution: 0.5,
            width: 3,
            height: 2,
            origin: Pose {
                position: dataflow_ros2::msg::Point { x: -1.0, y: -2.0, z: 0.0 },
                orientation: Quaternion::default(),
            },
        },
        data: &cells,
    };
    vec![
        entry(
            "/tf_static",
            S,
            &TfMessage { transforms: vec![tf(S, "base_footprint", "xtion_rgb_optical_frame", 0.25)] },
        ),
        entry(
            "/tf",
            S,
            &TfMessage { transforms: vec![tf(S, "map", "odom", 1.0), tf(S, "odom", "base_footprint", 2.0)] },
        ),
        entry("/map", S, &map),
        entry("/xtion/rgb/camera_info", S, &info),
        ("/xtion/rgb/image_raw", Image::TYPE_NAME, S, rgb(S, "rgb8", 9, 18)),
        ("/xtion/depth_registered/image_raw", Image::TYPE_NAME, S, depth_mm(S + 1_000_000, false)),
    ]
}

fn write(name: &str, entries: &[Entry]) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ros2-bag-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    let mut w = mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(&path).unwrap())).unwrap();
    let mut channels = std::collections::BTreeMap::new();
    for (seq, (topic, ty, ns, data)) in entries.iter().enumerate() {
        let id = *channels.entry(*topic).or_insert_with(|| {
            let schema = w.add_schema(ty, "ros2msg", b"").unwrap();
            w.add_channel(schema, topic, "cdr", &Default::default()).unwrap()
        });
        let h = mcap::records::MessageHeader { channel_id: id, sequence: seq as u32, log_time: *ns, publish_time: *ns };
        w.write_to_known_channel(&h, data).unwrap();
    }
    w.finish().unwrap();
    path
}

fn read(path: &Path) -> Result<Vec<dataflow_ros2::bag::Observation>, BagError> {
    observations(path, &BagSettings::default())
}

#[test]
fn a_bag_gives_its_observations_in_the_methods_messages() {
    let obs = read(&write("good.mcap", &good())).unwrap();
    assert_eq!(obs.len(), 1);
    let o = &obs[0];
    assert_eq!(o.stamp_ns, S);
    // Packed rgb8 and 16UC1 millimetres sent as they are, from the payload; the millimetres
    // read as metres, 0 as no reading.
    assert_eq!(o.rgb.view().data, [7u8; 18]);
    assert!(o.rgb.pixels.in_payload());
    assert_eq!(o.depth.encoding, DepthEncoding::U16Millimetres);
    assert!(o.depth.pixels.in_payload());
    assert_eq!(o.depth.view().to_owned().data, vec![1.0, 0.0, 2.5, 0.001, 0.002, 0.003]);
    // map -> odom -> base_footprint: x 3; the camera 0.25 ahead of the base.
    assert!((o.base_pose.x - 3.0).abs() < 1e-12 && o.base_pose.y.abs() < 1e-12);
    assert_eq!(o.camera_info.base_from_camera.translation, [0.25, 0.0, 0.0]);
    assert_eq!((o.camera_info.fx, o.camera_info.cx, o.camera_info.cy), (2.0, 1.5, 1.0));
    // -1 unknown (255), 50 between the thresholds unknown, 100 occupied.
    assert_eq!(o.occupancy.cells, vec![0, 100, 255, 255, 0, 0]);
    assert_eq!((o.occupancy.origin_x, o.occupancy.origin_y, o.occupancy.resolution), (-1.0, -2.0, 0.5));
    assert!(o.occupancy.heights.is_none());
}

/// Packed rgb8 rows and packed little-endian depth are our messages' bodies as they are: the
/// views point into the CDR payload (nothing copied between the log and the transport); padded
/// rows and bgr8 are converted.
#[test]
fn packed_pixels_are_read_in_the_payload_and_the_rest_converted() {
    use std::borrow::Cow;
    let packed = rgb(S, "rgb8", 9, 18);
    let (_, frame, img) = rgb_image("/rgb", S, &packed).unwrap();
    assert_eq!(frame, "xtion_rgb_optical_frame");
    let Cow::Borrowed(pixels) = img.pixels else { panic!("packed rgb8 was copied") };
    let start = pixels.as_ptr() as usize - packed.as_ptr() as usize;
    assert_eq!(&packed[start..start + 18], pixels);
    assert!(matches!(rgb_image("/rgb", S, &rgb(S, "bgr8", 9, 18)).unwrap().2.pixels, Cow::Owned(_)));
    assert!(matches!(rgb_image("/rgb", S, &rgb(S, "rgb8", 12, 24)).unwrap().2.pixels, Cow::Owned(_)));
    let payload = depth_mm(S, false);
    let img: Image<'_> = dataflow_ros2::decode(&payload).unwrap();
    let depth = depth_image("/depth", &img).unwrap();
    assert!(matches!(depth.pixels, Cow::Borrowed(_)) && depth.encoding == DepthEncoding::U16Millimetres);
    assert_eq!(depth.view().iter().collect::<Vec<_>>(), [1.0, 0.0, 2.5, 0.001, 0.002, 0.003]);
}

#[test]
fn a_big_endian_depth_image_reads_the_same() {
    let mut entries = good();
    entries[5].3 = depth_mm(S, true);
    let o = &read(&write("be.mcap", &entries)).unwrap()[0];
    // Converted once, to f32 metres: the same values as the little-endian millimetres.
    assert_eq!((o.depth.encoding, o.depth.pixels.in_payload()), (DepthEncoding::F32Metres, false));
    assert_eq!(o.depth.view().to_owned().data, vec![1.0, 0.0, 2.5, 0.001, 0.002, 0.003]);
}

#[test]
fn each_bad_input_is_a_typed_error_naming_topic_and_stamp() {
    let named = |e: &BagError, topic: &str| {
        let s = e.to_string();
        assert!(s.contains(topic), "{s}");
        s
    };
    // An unknown encoding.
    let mut e = good();
    e[4].3 = rgb(S, "yuv422", 9, 18);
    let err = read(&write("enc.mcap", &e)).unwrap_err();
    assert!(matches!(err, BagError::Encoding { .. }), "{err}");
    assert!(named(&err, "/xtion/rgb/image_raw").contains(&S.to_string()));
    // Step and size disagree.
    let mut e = good();
    e[4].3 = rgb(S, "rgb8", 9, 17);
    let err = read(&write("step.mcap", &e)).unwrap_err();
    assert!(matches!(err, BagError::Image { .. }), "{err}");
    named(&err, "/xtion/rgb/image_raw");
    // A depth image without its RGB pair (40 ms away).
    let mut e = good();
    e[5].3 = depth_mm(S + 40_000_000, false);
    let err = read(&write("pair.mcap", &e)).unwrap_err();
    assert!(matches!(err, BagError::Unpaired { .. }), "{err}");
    assert!(named(&err, "/xtion/depth_registered/image_raw").contains(&(S + 40_000_000).to_string()));
    // A missing transform: no odometry.
    let mut e = good();
    e[1] = entry("/tf", S, &TfMessage { transforms: vec![tf(S, "map", "odom", 1.0)] });
    let err = read(&write("tf.mcap", &e)).unwrap_err();
    assert!(matches!(err, BagError::Transform { .. }), "{err}");
    assert!(err.to_string().contains("base_footprint"), "{err}");
    // No camera info before the image.
    let e: Vec<Entry> = good().into_iter().filter(|x| x.0 != "/xtion/rgb/camera_info").collect();
    let err = read(&write("info.mcap", &e)).unwrap_err();
    assert!(matches!(err, BagError::Missing { .. }), "{err}");
    // A channel of another type on a configured topic.
    let mut e = good();
    e[3].1 = "sensor_msgs/msg/Imu";
    let err = read(&write("type.mcap", &e)).unwrap_err();
    assert!(matches!(err, BagError::Channel { .. }), "{err}");
    // A truncated bag: every cut is an error, never a panic or a silent short read.
    let whole = std::fs::read(write("whole.mcap", &good())).unwrap();
    for cut in [8, whole.len() / 3, whole.len() / 2, whole.len() - 40] {
        let p = std::env::temp_dir().join(format!("ros2-bag-{}/cut-{cut}.mcap", std::process::id()));
        std::fs::write(&p, &whole[..cut]).unwrap();
        assert!(read(&p).is_err(), "a bag cut at {cut} of {} bytes read", whole.len());
    }
    // A folder without an MCAP file.
    let empty = std::env::temp_dir().join(format!("ros2-bag-{}/empty", std::process::id()));
    std::fs::create_dir_all(&empty).unwrap();
    assert!(matches!(read(&empty), Err(BagError::Layout { .. })));
}
