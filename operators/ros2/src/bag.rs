//! A rosbag2 log (MCAP storage, CDR messages: ROS 2 Iron's default, and what `ros2 bag record
//! -s mcap` writes on Humble) read into the method's sensor observations: each RGB image with
//! its depth image, camera info, the camera's and the base's poses from the tf tree, and the
//! map.
//!
//! Every message of the configured topics is used or refused, never dropped: a depth image with
//! no RGB image within the pairing tolerance, an unknown encoding, a missing transform, an image
//! whose step and size disagree, a truncated bag are typed errors naming the topic and stamp.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use dataflow_api::messages::sensor::{
    CELL_FREE, CELL_OCCUPIED, CELL_UNKNOWN, CameraInfo, DepthEncoding, DepthView, ImageView, OccupancyGrid,
    PixelEncoding, Pose2, Pose3,
};
use serde::{Deserialize, Serialize};

use crate::cdr::{CdrError, RosMessage, decode};
use crate::msg;
use crate::tf::{Rigid, TfBuffer, TfError};

/// Topic names, TIAGo's by default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Topics {
    /// sensor_msgs/Image (rgb8, bgr8) or sensor_msgs/CompressedImage (png, jpeg).
    pub rgb: String,
    /// sensor_msgs/Image, 16UC1 millimetres or 32FC1 metres, registered to the RGB camera.
    pub depth: String,
    /// sensor_msgs/CameraInfo of the RGB camera.
    pub camera_info: String,
    pub tf: String,
    pub tf_static: String,
    /// nav_msgs/OccupancyGrid.
    pub map: String,
    /// Optional sensor_msgs/Image 32FC1, the map's heights (metres, NaN unknown), stamped as
    /// the map it belongs to; empty: none (a plain 2-D map).
    pub map_heights: String,
}

impl Default for Topics {
    fn default() -> Self {
        Topics {
            rgb: "/xtion/rgb/image_raw".into(),
            depth: "/xtion/depth_registered/image_raw".into(),
            camera_info: "/xtion/rgb/camera_info".into(),
            tf: "/tf".into(),
            tf_static: "/tf_static".into(),
            map: "/map".into(),
            map_heights: "/map_heights".into(),
        }
    }
}

/// Frame names, TIAGo's by default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Frames {
    /// The world: the map's frame.
    pub map: String,
    pub base: String,
    /// The RGB camera's optical frame (x right, y down, z forward).
    pub camera: String,
}

impl Default for Frames {
    fn default() -> Self {
        Frames { map: "map".into(), base: "base_footprint".into(), camera: "xtion_rgb_optical_frame".into() }
    }
}

/// How a bag is read.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct BagSettings {
    pub topics: Topics,
    pub frames: Frames,
    /// A depth image belongs to the RGB image stamped within this many milliseconds of it.
    pub pair_tolerance_ms: f64,
    /// A transform logged at most this long after an image still places it (ms).
    pub tf_tolerance_ms: f64,
    /// The depth camera's valid range, metres (the Xtion's: 0.8 to 3.5 m by its data sheet).
    pub depth_min_m: f64,
    pub depth_max_m: f64,
    /// Map cells at or above this occupancy (0-100) are occupied, at or below `free_threshold`
    /// free, others unknown (map_server's `occupied_thresh` 0.65 and `free_thresh` 0.25).
    pub occupied_threshold: i8,
    pub free_threshold: i8,
}

impl Default for BagSettings {
    fn default() -> Self {
        BagSettings {
            topics: Topics::default(),
            frames: Frames::default(),
            pair_tolerance_ms: 10.0,
            tf_tolerance_ms: 50.0,
            depth_min_m: 0.8,
            depth_max_m: 3.5,
            occupied_threshold: 65,
            free_threshold: 25,
        }
    }
}

/// An RGB image as our `Image` (rgb8): its pixels `B`, borrowed from the CDR payload they came
/// in where they are packed rgb8, converted once otherwise ([`rgb_image`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Rgb<B> {
    pub width: u32,
    pub height: u32,
    pub pixels: B,
}

/// A depth image as our `DepthImage`, in its camera's units: packed little-endian 16UC1 as
/// millimetres and 32FC1 as metres, both read in place; anything else converted once to
/// metres ([`depth_image`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Depth<B> {
    pub width: u32,
    pub height: u32,
    pub encoding: DepthEncoding,
    pub pixels: B,
}

impl<B: AsRef<[u8]>> Rgb<B> {
    /// The message sent: a view of the pixels (sent without another copy).
    pub fn view(&self) -> ImageView<'_> {
        ImageView { width: self.width, height: self.height, encoding: PixelEncoding::Rgb8, data: self.pixels.as_ref() }
    }
}

impl<B: AsRef<[u8]>> Depth<B> {
    /// The message sent: a view of the values (sent without another copy).
    pub fn view(&self) -> DepthView<'_> {
        DepthView { width: self.width, height: self.height, encoding: self.encoding, bytes: self.pixels.as_ref() }
    }
}

/// An RGB image just read from its payload (pixels borrowed where they can be).
pub type RgbOf<'a> = Rgb<Cow<'a, [u8]>>;
/// A depth image just read from its payload (values borrowed where they can be).
pub type DepthOf<'a> = Depth<Cow<'a, [u8]>>;

/// Pixels kept for later sending: the range of a message's CDR payload they lie in (shared,
/// not copied), or the converted bytes.
#[derive(Debug, Clone, PartialEq)]
pub struct Pixels {
    buffer: Arc<Vec<u8>>,
    range: Range<usize>,
    in_payload: bool,
}

impl Pixels {
    /// `pixels` as decoded from `payload`: a borrowed slice must lie inside it.
    fn of(payload: &Arc<Vec<u8>>, pixels: Cow<'_, [u8]>) -> Pixels {
        match pixels {
            Cow::Borrowed(slice) => {
                // Where the CDR decoder's borrowed slice starts in the payload.
                let start = (slice.as_ptr() as usize).wrapping_sub(payload.as_ptr() as usize);
                assert!(start <= payload.len() && slice.len() <= payload.len() - start, "pixels outside their payload");
                Pixels { buffer: Arc::clone(payload), range: start..start + slice.len(), in_payload: true }
            }
            Cow::Owned(bytes) => Pixels { range: 0..bytes.len(), buffer: Arc::new(bytes), in_payload: false },
        }
    }
    /// Whether the pixels are read in place in their message's payload (no conversion).
    pub fn in_payload(&self) -> bool {
        self.in_payload
    }
}

impl AsRef<[u8]> for Pixels {
    fn as_ref(&self) -> &[u8] {
        &self.buffer[self.range.clone()]
    }
}

/// One observation in the method's messages.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// The RGB image's stamp (ns).
    pub stamp_ns: u64,
    pub camera_info: CameraInfo,
    pub rgb: Rgb<Pixels>,
    pub depth: Depth<Pixels>,
    pub base_pose: Pose2,
    pub occupancy: OccupancyGrid,
}

/// Why a bag could not be read.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    #[error("cannot read {}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{}: {reason}", path.display())]
    Layout { path: PathBuf, reason: String },
    #[error("{}: not a readable MCAP file (truncated or damaged?): {reason}", path.display())]
    Mcap { path: PathBuf, reason: String },
    #[error("{topic} at stamp {stamp_ns} ns: {source}")]
    Cdr { topic: String, stamp_ns: u64, source: CdrError },
    #[error("{topic}: channel is `{found}`, expected {expected}")]
    Channel { topic: String, found: String, expected: String },
    #[error("{topic} at stamp {stamp_ns} ns: encoding `{encoding}` is not one of {supported}")]
    Encoding { topic: String, stamp_ns: u64, encoding: String, supported: &'static str },
    #[error("{topic} at stamp {stamp_ns} ns: {reason}")]
    Image { topic: String, stamp_ns: u64, reason: String },
    #[error("{topic} at stamp {stamp_ns} ns: no {other} within {tolerance_ms} ms")]
    Unpaired { topic: String, stamp_ns: u64, other: String, tolerance_ms: f64 },
    #[error("{topic} at stamp {stamp_ns} ns: {source}")]
    Transform { topic: String, stamp_ns: u64, source: TfError },
    #[error("{topic} at stamp {stamp_ns} ns: no {what} at or before it")]
    Missing { topic: String, stamp_ns: u64, what: String },
    #[error("{topic} at stamp {stamp_ns} ns: {source}")]
    Tf { topic: String, stamp_ns: u64, source: TfError },
}

/// A message as logged or received: its log time (receive time, live) and CDR payload.
#[derive(Debug, Clone)]
pub struct Raw {
    pub stamp_ns: u64,
    pub data: Vec<u8>,
}

/// How [`assemble`] treats what does not make an observation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// A finished log: every message must be used; anything unpaired or unplaced is an error.
    Bag,
    /// Live topics: the newest images may still lack their depth pair or their transform, and
    /// an old one may have lost its pair to a dropped message; those are left out, with why.
    Live,
}

/// The MCAP files of a bag: a file, or a rosbag2 folder (its `*.mcap` splits in name order).
fn files(path: &Path) -> Result<Vec<PathBuf>, BagError> {
    if path.is_file() {
        return Ok(vec![path.to_path_buf()]);
    }
    let entries = std::fs::read_dir(path).map_err(|source| BagError::Io { path: path.into(), source })?;
    let mut found: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    found.sort();
    if found.is_empty() {
        return Err(BagError::Layout {
            path: path.into(),
            reason: "no .mcap file in this rosbag2 folder (sqlite3 bags: convert with `ros2 bag convert`)".into(),
        });
    }
    Ok(found)
}

/// The messages of the wanted topics, by topic, in log order.
fn read_topics(path: &Path, wanted: &[(&str, &[&str])]) -> Result<BTreeMap<String, Vec<Raw>>, BagError> {
    let mut out: BTreeMap<String, Vec<Raw>> = BTreeMap::new();
    for file in files(path)? {
        let bytes = std::fs::read(&file).map_err(|source| BagError::Io { path: file.clone(), source })?;
        let stream = mcap::MessageStream::new(&bytes)
            .map_err(|e| BagError::Mcap { path: file.clone(), reason: e.to_string() })?;
        for m in stream {
            let m = m.map_err(|e| BagError::Mcap { path: file.clone(), reason: e.to_string() })?;
            let topic = m.channel.topic.as_str();
            let Some((_, types)) = wanted.iter().find(|(t, _)| *t == topic) else { continue };
            let schema = m.channel.schema.as_ref().map_or("", |s| s.name.as_str());
            if m.channel.message_encoding != "cdr" || !types.contains(&schema) {
                return Err(BagError::Channel {
                    topic: topic.into(),
                    found: format!("{schema} in {}", m.channel.message_encoding),
                    expected: format!("{} in cdr", types.join(" or ")),
                });
            }
            out.entry(topic.to_string()).or_default().push(Raw { stamp_ns: m.log_time, data: m.data.into_owned() });
        }
    }
    Ok(out)
}

fn cdr<'a, T: Deserialize<'a> + RosMessage>(topic: &str, raw: &'a Raw) -> Result<T, BagError> {
    cdr_at(topic, raw.stamp_ns, &raw.data)
}

fn cdr_at<'a, T: Deserialize<'a> + RosMessage>(topic: &str, log_ns: u64, data: &'a [u8]) -> Result<T, BagError> {
    decode(data).map_err(|source| BagError::Cdr { topic: topic.into(), stamp_ns: log_ns, source })
}

fn pose3(r: &Rigid) -> Pose3 {
    Pose3 { translation: r.translation, rotation_xyzw: r.rotation }
}

/// The header stamp of an Image or CompressedImage payload.
pub fn image_stamp(payload: &[u8]) -> Option<u64> {
    decode::<msg::Image>(payload)
        .map(|i| i.header.stamp.as_nanos())
        .ok()
        .or_else(|| decode::<msg::CompressedImage>(payload).ok().map(|i| i.header.stamp.as_nanos()))
}

/// Checks an image's step and size: `step >= width * bpp`, `data == step * height`.
fn check_size(topic: &str, stamp_ns: u64, img: &msg::Image<'_>, bpp: usize) -> Result<(), BagError> {
    let (w, h, step) = (img.width as usize, img.height as usize, img.step as usize);
    if step < w * bpp || img.data.len() != step * h {
        return Err(BagError::Image {
            topic: topic.into(),
            stamp_ns,
            reason: format!(
                "{}x{} {} with step {} and {} data bytes: step must be >= {} and the data step x height = {}",
                w,
                h,
                img.encoding,
                step,
                img.data.len(),
                w * bpp,
                step * h
            ),
        });
    }
    Ok(())
}

/// An RGB image (rgb8, bgr8, or a PNG / JPEG CompressedImage) as our rgb8 image: (its stamp,
/// its frame, the image). Packed rgb8 pixels are borrowed from `payload`, not copied. `log_ns`
/// names the message in errors before its header is read.
pub fn rgb_image<'a>(topic: &str, log_ns: u64, payload: &'a [u8]) -> Result<(u64, String, RgbOf<'a>), BagError> {
    if let Ok(img) = decode::<msg::Image>(payload) {
        let stamp = img.header.stamp.as_nanos();
        let swap = match img.encoding.as_str() {
            "rgb8" => false,
            "bgr8" => true,
            other => {
                return Err(BagError::Encoding {
                    topic: topic.into(),
                    stamp_ns: stamp,
                    encoding: other.into(),
                    supported: "rgb8, bgr8",
                });
            }
        };
        check_size(topic, stamp, &img, 3)?;
        let (w, h) = (img.width as usize, img.height as usize);
        let pixels = if !swap && img.step as usize == w * 3 {
            Cow::Borrowed(img.data) // packed rgb8 rows: our Image's body as it is
        } else {
            let mut data = Vec::with_capacity(w * h * 3);
            for row in img.data.chunks_exact(img.step as usize) {
                let row = &row[..w * 3];
                if swap {
                    data.extend(row.chunks_exact(3).flat_map(|p| [p[2], p[1], p[0]]));
                } else {
                    data.extend_from_slice(row);
                }
            }
            Cow::Owned(data)
        };
        return Ok((stamp, img.header.frame_id, Rgb { width: img.width, height: img.height, pixels }));
    }
    let img: msg::CompressedImage = cdr_at(topic, log_ns, payload)?;
    let stamp = img.header.stamp.as_nanos();
    let format = if img.format.contains("png") {
        image::ImageFormat::Png
    } else if img.format.contains("jpeg") || img.format.contains("jpg") {
        image::ImageFormat::Jpeg
    } else {
        return Err(BagError::Encoding {
            topic: topic.into(),
            stamp_ns: stamp,
            encoding: img.format,
            supported: "png, jpeg",
        });
    };
    let decoded = image::load_from_memory_with_format(img.data, format)
        .map_err(|e| BagError::Image { topic: topic.into(), stamp_ns: stamp, reason: e.to_string() })?
        .to_rgb8();
    let rgb = Rgb { width: decoded.width(), height: decoded.height(), pixels: Cow::Owned(decoded.into_raw()) };
    Ok((stamp, img.header.frame_id, rgb))
}

/// A depth image (16UC1 millimetres, 0 = no reading; 32FC1 metres) as our depth image. Packed
/// little-endian values are borrowed from the payload as they are, in their units (the
/// consumers read millimetres as `mm as f32 * 0.001` metres); padded rows and big-endian
/// payloads are converted to f32 metres.
pub fn depth_image<'a>(topic: &str, img: &msg::Image<'a>) -> Result<DepthOf<'a>, BagError> {
    let stamp = img.header.stamp.as_nanos();
    let bytes = match img.encoding.as_str() {
        "16UC1" | "mono16" => 2,
        "32FC1" => 4,
        other => {
            return Err(BagError::Encoding {
                topic: topic.into(),
                stamp_ns: stamp,
                encoding: other.into(),
                supported: "16UC1 (mm), 32FC1 (m)",
            });
        }
    };
    check_size(topic, stamp, img, bytes)?;
    let (w, h) = (img.width as usize, img.height as usize);
    let big = img.is_bigendian != 0;
    if !big && img.step as usize == w * bytes {
        // The common case: packed little-endian values are our body as they are.
        let encoding = if bytes == 2 { DepthEncoding::U16Millimetres } else { DepthEncoding::F32Metres };
        return Ok(Depth { width: img.width, height: img.height, encoding, pixels: Cow::Borrowed(img.data) });
    }
    // Our body's bytes: little-endian f32 metres.
    let mut metres = Vec::with_capacity(w * h * 4);
    for row in img.data.chunks_exact(img.step as usize) {
        let row = &row[..w * bytes];
        if bytes == 2 {
            metres.extend(row.chunks_exact(2).flat_map(|b| {
                let mm = if big { u16::from_be_bytes([b[0], b[1]]) } else { u16::from_le_bytes([b[0], b[1]]) };
                (mm as f32 * 0.001).to_le_bytes()
            }));
        } else {
            metres.extend(row.chunks_exact(4).flat_map(|b| {
                let b = [b[0], b[1], b[2], b[3]];
                if big { f32::from_be_bytes(b) } else { f32::from_le_bytes(b) }.to_le_bytes()
            }));
        }
    }
    let pixels = Cow::Owned(metres);
    Ok(Depth { width: img.width, height: img.height, encoding: DepthEncoding::F32Metres, pixels })
}

/// A map (and its heights, when a heights image has its stamp) as our grid.
fn grid(
    settings: &BagSettings,
    map: &msg::OccupancyGrid<'_>,
    heights: Option<&msg::Image<'_>>,
) -> Result<OccupancyGrid, BagError> {
    let topic = &settings.topics.map;
    let stamp = map.header.stamp.as_nanos();
    let (w, h) = (map.info.width as usize, map.info.height as usize);
    if map.data.len() != w * h {
        return Err(BagError::Image {
            topic: topic.clone(),
            stamp_ns: stamp,
            reason: format!("{w}x{h} map with {} cells", map.data.len()),
        });
    }
    let o = map.info.origin;
    let r = Rigid { translation: [o.position.x, o.position.y, o.position.z], rotation: [0.0, 0.0, 0.0, 1.0] };
    let turned = (o.orientation.x, o.orientation.y, o.orientation.z, o.orientation.w) != (0.0, 0.0, 0.0, 1.0);
    if turned {
        return Err(BagError::Image {
            topic: topic.clone(),
            stamp_ns: stamp,
            reason: "a map origin turned about z is not supported (the grid is axis-aligned)".into(),
        });
    }
    let cells = map
        .data
        .iter()
        .map(|&v| match v as i8 {
            v if v < 0 => CELL_UNKNOWN,
            v if v >= settings.occupied_threshold => CELL_OCCUPIED,
            v if v <= settings.free_threshold => CELL_FREE,
            _ => CELL_UNKNOWN,
        })
        .collect();
    let mut grid = OccupancyGrid::new(
        map.info.width,
        map.info.height,
        map.info.resolution,
        r.translation[0],
        r.translation[1],
        cells,
    );
    if let Some(img) = heights {
        if img.encoding != "32FC1" || img.width as usize != w || img.height as usize != h {
            return Err(BagError::Image {
                topic: settings.topics.map_heights.clone(),
                stamp_ns: img.header.stamp.as_nanos(),
                reason: format!("{}x{} {}: expected the map's {w}x{h} in 32FC1", img.width, img.height, img.encoding),
            });
        }
        check_size(&settings.topics.map_heights, img.header.stamp.as_nanos(), img, 4)?;
        let big = img.is_bigendian != 0;
        let heights = img
            .data
            .chunks_exact(img.step as usize)
            .flat_map(|row| row[..w * 4].chunks_exact(4))
            .map(|b| {
                let b = [b[0], b[1], b[2], b[3]];
                if big { f32::from_be_bytes(b) } else { f32::from_le_bytes(b) }
            })
            .collect();
        grid.heights = Some(heights);
    }
    Ok(grid)
}

/// The topics a bag or a live bridge reads, with their accepted types.
pub fn wanted_topics(t: &Topics) -> Vec<(String, Vec<&'static str>)> {
    let mut wanted = vec![
        (t.rgb.clone(), vec![msg::Image::TYPE_NAME, msg::CompressedImage::TYPE_NAME]),
        (t.depth.clone(), vec![msg::Image::TYPE_NAME]),
        (t.camera_info.clone(), vec![msg::CameraInfo::TYPE_NAME]),
        (t.tf.clone(), vec![msg::TfMessage::TYPE_NAME]),
        (t.tf_static.clone(), vec![msg::TfMessage::TYPE_NAME]),
        (t.map.clone(), vec![msg::OccupancyGrid::TYPE_NAME]),
    ];
    if !t.map_heights.is_empty() {
        wanted.push((t.map_heights.clone(), vec![msg::Image::TYPE_NAME]));
    }
    wanted
}

/// Reads a bag into its observations, in RGB stamp order.
pub fn observations(path: &Path, settings: &BagSettings) -> Result<Vec<Observation>, BagError> {
    let wanted = wanted_topics(&settings.topics);
    let wanted: Vec<(&str, &[&str])> = wanted.iter().map(|(t, types)| (t.as_str(), types.as_slice())).collect();
    let by_topic = read_topics(path, &wanted)?;
    Ok(assemble(by_topic, settings, Mode::Bag)?.0)
}

/// Messages by topic into observations, in RGB stamp order; in [`Mode::Live`] also the reasons
/// the images left out were left out.
pub fn assemble(
    mut by_topic: BTreeMap<String, Vec<Raw>>,
    settings: &BagSettings,
    mode: Mode,
) -> Result<(Vec<Observation>, Vec<BagError>), BagError> {
    let t = &settings.topics;
    let mut take = |topic: &str| by_topic.remove(topic).unwrap_or_default();
    // The images' payloads are shared by the observations that read their pixels in place.
    let shared = |raws: Vec<Raw>| raws.into_iter().map(|r| (r.stamp_ns, Arc::new(r.data))).collect::<Vec<_>>();
    let (rgb_raw, depth_raw, info_raw) = (shared(take(&t.rgb)), shared(take(&t.depth)), take(&t.camera_info));
    let (tf_raw, static_raw, map_raw, heights_raw) =
        (take(&t.tf), take(&t.tf_static), take(&t.map), take(&t.map_heights));
    let mut left_out = Vec::new();

    let tolerance = |ms: f64| (ms * 1e6) as u64;
    let mut tf = TfBuffer::new(tolerance(settings.tf_tolerance_ms));
    for raw in &static_raw {
        tf.add_static(&cdr(&t.tf_static, raw)?).map_err(|source| BagError::Tf {
            topic: t.tf_static.clone(),
            stamp_ns: raw.stamp_ns,
            source,
        })?;
    }
    for raw in &tf_raw {
        tf.add(&cdr(&t.tf, raw)?).map_err(|source| BagError::Tf {
            topic: t.tf.clone(),
            stamp_ns: raw.stamp_ns,
            source,
        })?;
    }
    let infos: Vec<msg::CameraInfo> = info_raw.iter().map(|r| cdr(&t.camera_info, r)).collect::<Result<_, _>>()?;
    let maps: Vec<msg::OccupancyGrid<'_>> = map_raw.iter().map(|r| cdr(&t.map, r)).collect::<Result<_, _>>()?;
    let heights: Vec<msg::Image<'_>> = heights_raw.iter().map(|r| cdr(&t.map_heights, r)).collect::<Result<_, _>>()?;
    let depths: Vec<msg::Image<'_>> =
        depth_raw.iter().map(|(log_ns, data)| cdr_at(&t.depth, *log_ns, data)).collect::<Result<_, _>>()?;
    let mut rgbs = rgb_raw
        .iter()
        .map(|(log_ns, data)| {
            let (stamp, frame_id, rgb) = rgb_image(&t.rgb, *log_ns, data)?;
            let rgb = Rgb { width: rgb.width, height: rgb.height, pixels: Pixels::of(data, rgb.pixels) };
            Ok((stamp, frame_id, rgb))
        })
        .collect::<Result<Vec<_>, BagError>>()?;
    rgbs.sort_by_key(|(stamp, _, _)| *stamp);

    // Pair each depth image with the nearest RGB image; every one must find its pair.
    let pair_ns = tolerance(settings.pair_tolerance_ms);
    let mut depth_of: Vec<Option<usize>> = vec![None; rgbs.len()];
    for (d, depth) in depths.iter().enumerate() {
        let s = depth.header.stamp.as_nanos();
        let nearest = rgbs
            .iter()
            .enumerate()
            .min_by_key(|(_, (r, _, _))| r.abs_diff(s))
            .filter(|(_, (r, _, _))| r.abs_diff(s) <= pair_ns);
        match nearest {
            Some((i, _)) if depth_of[i].is_none() => depth_of[i] = Some(d),
            _ => {
                let e = BagError::Unpaired {
                    topic: t.depth.clone(),
                    stamp_ns: s,
                    other: format!("{} image (not already paired)", t.rgb),
                    tolerance_ms: settings.pair_tolerance_ms,
                };
                match mode {
                    Mode::Bag => return Err(e),
                    Mode::Live => left_out.push(e),
                }
            }
        }
    }
    let f = &settings.frames;
    let mut out = Vec::new();
    let one = |i: usize, stamp: u64, frame_id: String, rgb: Rgb<Pixels>| -> Result<Observation, BagError> {
        let Some(d) = depth_of[i] else {
            return Err(BagError::Unpaired {
                topic: t.rgb.clone(),
                stamp_ns: stamp,
                other: format!("{} image", t.depth),
                tolerance_ms: settings.pair_tolerance_ms,
            });
        };
        let depth = depth_image(&t.depth, &depths[d])?;
        let depth = Depth {
            width: depth.width,
            height: depth.height,
            encoding: depth.encoding,
            pixels: Pixels::of(&depth_raw[d].1, depth.pixels),
        };
        if (depth.width, depth.height) != (rgb.width, rgb.height) {
            return Err(BagError::Image {
                topic: t.depth.clone(),
                stamp_ns: depths[d].header.stamp.as_nanos(),
                reason: format!(
                    "{}x{}, but its RGB image is {}x{}: a registered depth image has the RGB camera's size",
                    depth.width, depth.height, rgb.width, rgb.height
                ),
            });
        }
        let latest_before = |stamps: &mut dyn Iterator<Item = u64>| {
            stamps.enumerate().filter(|(_, s)| *s <= stamp).max_by_key(|(_, s)| *s).map(|(k, _)| k)
        };
        let info = latest_before(&mut infos.iter().map(|c| c.header.stamp.as_nanos())).map(|k| &infos[k]).ok_or_else(
            || BagError::Missing { topic: t.rgb.clone(), stamp_ns: stamp, what: format!("{} message", t.camera_info) },
        )?;
        let map =
            latest_before(&mut maps.iter().map(|m| m.header.stamp.as_nanos())).map(|k| &maps[k]).ok_or_else(|| {
                BagError::Missing { topic: t.rgb.clone(), stamp_ns: stamp, what: format!("{} message", t.map) }
            })?;
        let camera = if frame_id.is_empty() { f.camera.as_str() } else { frame_id.as_str() };
        let lookup = |parent: &str, child: &str| {
            tf.lookup(parent, child, stamp).map_err(|source| BagError::Transform {
                topic: t.rgb.clone(),
                stamp_ns: stamp,
                source,
            })
        };
        let world_from_base = lookup(&f.map, &f.base)?;
        let base_from_camera = lookup(&f.base, camera)?;
        let map_heights = heights.iter().find(|h| h.header.stamp == map.header.stamp);
        let camera_info = CameraInfo {
            width: rgb.width,
            height: rgb.height,
            fx: info.k[0],
            fy: info.k[4],
            cx: info.k[2],
            cy: info.k[5],
            depth_min: settings.depth_min_m,
            depth_max: settings.depth_max_m,
            base_from_camera: pose3(&base_from_camera),
            world_from_base: pose3(&world_from_base),
        };
        if (info.width, info.height) != (rgb.width, rgb.height) {
            return Err(BagError::Image {
                topic: t.camera_info.clone(),
                stamp_ns: info.header.stamp.as_nanos(),
                reason: format!("{}x{}, but the RGB image is {}x{}", info.width, info.height, rgb.width, rgb.height),
            });
        }
        let base_pose =
            Pose2 { x: world_from_base.translation[0], y: world_from_base.translation[1], yaw: world_from_base.yaw() };
        Ok(Observation {
            stamp_ns: stamp,
            camera_info,
            rgb,
            depth,
            base_pose,
            occupancy: grid(settings, map, map_heights)?,
        })
    };
    for (i, (stamp, frame_id, rgb)) in rgbs.into_iter().enumerate() {
        match (one(i, stamp, frame_id, rgb), mode) {
            (Ok(o), _) => out.push(o),
            (Err(e), Mode::Bag) => return Err(e),
            (Err(e), Mode::Live) => left_out.push(e),
        }
    }
    Ok((out, left_out))
}
