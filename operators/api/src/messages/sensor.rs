//! Sensor tensors and geometry: images, depth, masks, instance segmentation, occupancy grids,
//! point sets (binary bodies, read in place), and camera info / poses (JSON bodies).
//!
//! Conventions: metres, radians, right-handed, z up in world and base frames. The camera frame
//! is the optical frame: x right, y down, z forward (out of the lens). Pixel (u, v) has u along
//! the row (column index) and v down the image (row index); rows are stored top to bottom.

use std::borrow::Cow;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::json_message;
use crate::message::{
    Body, BodyEncoding, Decode, DecodeError, Encode, EncodeAs, EncodeError, KindInfo, Message, Reader, View,
};

const fn binary(id: u16, name: &'static str) -> KindInfo {
    KindInfo { id, name, encoding: BodyEncoding::Binary, json_schema: || None }
}

pub const IMAGE: KindInfo = binary(1, "Image");
pub const DEPTH: KindInfo = binary(2, "DepthImage");
pub const MASK: KindInfo = binary(3, "Mask");
pub const SEGMENTATION: KindInfo = binary(4, "Segmentation");
pub const OCCUPANCY_GRID: KindInfo = binary(5, "OccupancyGrid");
pub const POINTS: KindInfo = binary(6, "Points");
pub const ENCODED_IMAGE: KindInfo = binary(7, "EncodedImage");

pub(crate) const KINDS: &[KindInfo] = &[
    IMAGE,
    DEPTH,
    MASK,
    SEGMENTATION,
    OCCUPANCY_GRID,
    POINTS,
    ENCODED_IMAGE,
    <CameraInfo as Message>::KIND,
    <Pose2 as Message>::KIND,
];

fn u32s(values: &[u32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

fn dims_check(what: &'static str, width: u32, height: u32, bytes_per_px: usize, got: usize) -> Result<(), DecodeError> {
    let needed = (width as usize)
        .checked_mul(height as usize)
        .and_then(|n| n.checked_mul(bytes_per_px))
        .ok_or_else(|| DecodeError::Invalid(format!("{what}: {width}x{height} overflows")))?;
    if needed != got {
        return Err(DecodeError::Truncated { what, needed, got });
    }
    Ok(())
}

// ---------------------------------------------------------------- Image

/// Pixel encodings of [`Image`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
#[repr(u32)]
pub enum PixelEncoding {
    Rgb8 = 1,
    Rgba8 = 2,
    Mono8 = 3,
}

impl PixelEncoding {
    pub fn bytes_per_pixel(self) -> usize {
        match self {
            PixelEncoding::Rgb8 => 3,
            PixelEncoding::Rgba8 => 4,
            PixelEncoding::Mono8 => 1,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            PixelEncoding::Rgb8 => "rgb8",
            PixelEncoding::Rgba8 => "rgba8",
            PixelEncoding::Mono8 => "mono8",
        }
    }
    fn from_u32(v: u32) -> Result<Self, DecodeError> {
        match v {
            1 => Ok(PixelEncoding::Rgb8),
            2 => Ok(PixelEncoding::Rgba8),
            3 => Ok(PixelEncoding::Mono8),
            other => Err(DecodeError::Invalid(format!(
                "unknown pixel encoding {other}, expected 1 (rgb8), 2 (rgba8) or 3 (mono8)"
            ))),
        }
    }
}

/// An 8-bit image. Body: `width u32, height u32, encoding u32, step u32` (16 bytes), then
/// `height * step` bytes of rows, top to bottom, `step = width * bytes_per_pixel`.
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub encoding: PixelEncoding,
    pub data: Vec<u8>,
}

/// A borrowed view of an [`Image`] body.
#[derive(Debug, Clone, Copy)]
pub struct ImageView<'a> {
    pub width: u32,
    pub height: u32,
    pub encoding: PixelEncoding,
    pub data: &'a [u8],
}

impl Image {
    pub fn as_view(&self) -> ImageView<'_> {
        ImageView { width: self.width, height: self.height, encoding: self.encoding, data: &self.data }
    }
}

impl<'a> ImageView<'a> {
    pub fn to_owned(&self) -> Image {
        Image { width: self.width, height: self.height, encoding: self.encoding, data: self.data.to_vec() }
    }
    /// The bytes of pixel (u, v).
    pub fn pixel(&self, u: u32, v: u32) -> &'a [u8] {
        let bpp = self.encoding.bytes_per_pixel();
        let i = (v as usize * self.width as usize + u as usize) * bpp;
        &self.data[i..i + bpp]
    }
}

impl Message for Image {
    const KIND: KindInfo = IMAGE;
}
impl Encode for Image {
    fn encode_body(&self) -> Result<Body<'_>, EncodeError> {
        image_body(self.width, self.height, self.encoding, &self.data)
    }
}
impl EncodeAs<Image> for ImageView<'_> {
    fn encode_as(&self) -> Result<Body<'_>, EncodeError> {
        image_body(self.width, self.height, self.encoding, self.data)
    }
}
fn image_body(width: u32, height: u32, encoding: PixelEncoding, data: &[u8]) -> Result<Body<'_>, EncodeError> {
    let step = width * encoding.bytes_per_pixel() as u32;
    if data.len() != step as usize * height as usize {
        return Err(EncodeError::Invalid {
            kind: "Image",
            reason: format!("{} bytes for {}x{} {}", data.len(), width, height, encoding.name()),
        });
    }
    let header = u32s(&[width, height, encoding as u32, step]);
    Ok(Body { parts: vec![Cow::Owned(header), Cow::Borrowed(data)] })
}
impl<'a> View<'a> for ImageView<'a> {
    const KIND: KindInfo = IMAGE;
    fn view_body(body: &'a [u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::new(body, "Image");
        let (width, height) = (r.u32()?, r.u32()?);
        let encoding = PixelEncoding::from_u32(r.u32()?)?;
        let step = r.u32()?;
        if step as usize != width as usize * encoding.bytes_per_pixel() {
            return Err(DecodeError::Invalid(format!(
                "Image step {step} != width {width} * {}",
                encoding.bytes_per_pixel()
            )));
        }
        let data = r.rest();
        dims_check("Image pixels", width, height, encoding.bytes_per_pixel(), data.len())?;
        Ok(ImageView { width, height, encoding, data })
    }
}
impl Decode for Image {
    fn decode_body(body: &[u8]) -> Result<Self, DecodeError> {
        ImageView::view_body(body).map(|v| v.to_owned())
    }
}

// ---------------------------------------------------------------- Depth

/// How a [`DepthImage`] body stores its values: in the sensor's own units, so a depth camera's
/// 16-bit millimetres (ROS 2's `16UC1`, what most RGB-D drivers publish) travel and are recorded
/// as they came, at half the bytes, and are read as metres where they are used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
#[repr(u32)]
pub enum DepthEncoding {
    /// Little-endian f32 metres; 0, NaN and infinities mean "no measurement".
    F32Metres = 0,
    /// Little-endian u16 millimetres; 0 means "no measurement". Read as `mm as f32 * 0.001`.
    U16Millimetres = 1,
}

impl DepthEncoding {
    pub fn bytes_per_pixel(self) -> usize {
        match self {
            DepthEncoding::F32Metres => 4,
            DepthEncoding::U16Millimetres => 2,
        }
    }
    /// The encoding's name in ROS 2 and Foxglove (`32FC1`, `16UC1`).
    pub fn name(self) -> &'static str {
        match self {
            DepthEncoding::F32Metres => "32FC1",
            DepthEncoding::U16Millimetres => "16UC1",
        }
    }
    fn from_u32(v: u32) -> Result<Self, DecodeError> {
        match v {
            0 => Ok(DepthEncoding::F32Metres),
            1 => Ok(DepthEncoding::U16Millimetres),
            other => Err(DecodeError::Invalid(format!(
                "unknown depth encoding {other}, expected 0 (f32 metres) or 1 (u16 millimetres)"
            ))),
        }
    }
}

/// One stored depth value, read as metres: the two [`DepthEncoding`]s as types, so a hot loop
/// over a [`DepthView`] is written once, generic over `S: DepthSample`, and compiled for each:
/// `view.row(v).chunks_exact(S::ENCODING.bytes_per_pixel()).map(S::metres)` (back-projection
/// does this).
pub trait DepthSample {
    const ENCODING: DepthEncoding;
    /// Metres from the value's `ENCODING.bytes_per_pixel()` little-endian bytes.
    fn metres(bytes: &[u8]) -> f32;
}

/// [`DepthEncoding::F32Metres`] as a type.
pub struct F32Metres;
/// [`DepthEncoding::U16Millimetres`] as a type.
pub struct U16Millimetres;

impl DepthSample for F32Metres {
    const ENCODING: DepthEncoding = DepthEncoding::F32Metres;
    #[inline(always)]
    fn metres(b: &[u8]) -> f32 {
        f32::from_le_bytes([b[0], b[1], b[2], b[3]])
    }
}

impl DepthSample for U16Millimetres {
    const ENCODING: DepthEncoding = DepthEncoding::U16Millimetres;
    #[inline(always)]
    fn metres(b: &[u8]) -> f32 {
        u16::from_le_bytes([b[0], b[1]]) as f32 * 0.001
    }
}

/// Metric depth along the optical axis (z in the camera frame), f32 metres.
/// 0, NaN and infinities mean "no measurement". Body: `width u32, height u32, encoding u32
/// (0 = f32 metres, 1 = u16 millimetres: [`DepthEncoding`]), 0u32`, then `width * height`
/// little-endian values, rows top to bottom. The owned form is always metres: decoding a
/// millimetre body converts it; a [`DepthView`] reads either in place.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<f32>,
}

/// A borrowed view of a [`DepthImage`] body in either encoding. Values are read from the bytes
/// with explicit little-endian loads, so the view works at any alignment; every accessor gives
/// metres. A view is itself sendable ([`crate::message::EncodeAs`]): a sensor's buffer goes
/// out without an owned copy.
#[derive(Debug, Clone, Copy)]
pub struct DepthView<'a> {
    pub width: u32,
    pub height: u32,
    pub encoding: DepthEncoding,
    pub bytes: &'a [u8],
}

impl DepthImage {
    pub fn get(&self, u: u32, v: u32) -> f32 {
        self.data[v as usize * self.width as usize + u as usize]
    }
    /// The image as a view (its values' memory is the wire layout on little-endian targets).
    #[cfg(target_endian = "little")]
    pub fn as_view(&self) -> DepthView<'_> {
        DepthView::metres(self.width, self.height, f32_memory_bytes(&self.data))
    }
}

impl<'a> DepthView<'a> {
    /// A view of little-endian f32 metres (`bytes` must be `width * height * 4` long to send).
    pub fn metres(width: u32, height: u32, bytes: &'a [u8]) -> Self {
        DepthView { width, height, encoding: DepthEncoding::F32Metres, bytes }
    }
    /// A view of little-endian u16 millimetres (`bytes` must be `width * height * 2` long).
    pub fn millimetres(width: u32, height: u32, bytes: &'a [u8]) -> Self {
        DepthView { width, height, encoding: DepthEncoding::U16Millimetres, bytes }
    }
    /// The body length this view's size and encoding need.
    pub fn expected_bytes(&self) -> usize {
        self.width as usize * self.height as usize * self.encoding.bytes_per_pixel()
    }
    /// Depth at pixel (u, v), metres.
    #[inline]
    pub fn get(&self, u: u32, v: u32) -> f32 {
        self.at(v as usize * self.width as usize + u as usize)
    }
    /// Depth at linear pixel index `i`, metres.
    #[inline]
    pub fn at(&self, i: usize) -> f32 {
        match self.encoding {
            DepthEncoding::F32Metres => F32Metres::metres(&self.bytes[i * 4..i * 4 + 4]),
            DepthEncoding::U16Millimetres => U16Millimetres::metres(&self.bytes[i * 2..i * 2 + 2]),
        }
    }
    /// Row `v`'s stored bytes, for a loop compiled per encoding: with `S::ENCODING ==
    /// self.encoding`, `row.chunks_exact(S::ENCODING.bytes_per_pixel()).map(S::metres)`.
    #[inline]
    pub fn row(&self, v: usize) -> &'a [u8] {
        let n = self.width as usize * self.encoding.bytes_per_pixel();
        &self.bytes[v * n..(v + 1) * n]
    }
    /// All depths, row-major, metres.
    pub fn iter(&self) -> impl Iterator<Item = f32> + 'a {
        let view = *self;
        (0..self.bytes.len() / self.encoding.bytes_per_pixel()).map(move |i| view.at(i))
    }
    /// The depths as an owned image in metres.
    pub fn to_owned(&self) -> DepthImage {
        let data = match self.encoding {
            DepthEncoding::F32Metres => self.bytes.chunks_exact(4).map(F32Metres::metres).collect(),
            DepthEncoding::U16Millimetres => self.bytes.chunks_exact(2).map(U16Millimetres::metres).collect(),
        };
        DepthImage { width: self.width, height: self.height, data }
    }
}

/// The little-endian bytes of f32s: borrowed on a little-endian target (the wire layout is the
/// memory layout), converted otherwise.
fn f32_bytes(values: &[f32]) -> Cow<'_, [u8]> {
    #[cfg(target_endian = "little")]
    return Cow::Borrowed(f32_memory_bytes(values));
    #[cfg(not(target_endian = "little"))]
    Cow::Owned(values.iter().flat_map(|v| v.to_le_bytes()).collect())
}

/// The in-memory bytes of f32s: on a little-endian target, their little-endian wire bytes.
#[cfg(target_endian = "little")]
fn f32_memory_bytes(values: &[f32]) -> &[u8] {
    // SAFETY: f32 has no padding or invalid bit patterns, so reading its bytes is sound.
    unsafe { std::slice::from_raw_parts(values.as_ptr().cast::<u8>(), std::mem::size_of_val(values)) }
}

fn depth_header(width: u32, height: u32, encoding: DepthEncoding) -> Vec<u8> {
    u32s(&[width, height, encoding as u32, 0])
}

impl Message for DepthImage {
    const KIND: KindInfo = DEPTH;
}
impl Encode for DepthImage {
    fn encode_body(&self) -> Result<Body<'_>, EncodeError> {
        if self.data.len() != self.width as usize * self.height as usize {
            return Err(EncodeError::Invalid {
                kind: "DepthImage",
                reason: format!("{} values for {}x{}", self.data.len(), self.width, self.height),
            });
        }
        let header = depth_header(self.width, self.height, DepthEncoding::F32Metres);
        Ok(Body { parts: vec![Cow::Owned(header), f32_bytes(&self.data)] })
    }
}
impl EncodeAs<DepthImage> for DepthView<'_> {
    fn encode_as(&self) -> Result<Body<'_>, EncodeError> {
        if self.bytes.len() != self.expected_bytes() {
            return Err(EncodeError::Invalid {
                kind: "DepthImage",
                reason: format!(
                    "{} bytes for {}x{} {}",
                    self.bytes.len(),
                    self.width,
                    self.height,
                    self.encoding.name()
                ),
            });
        }
        let header = depth_header(self.width, self.height, self.encoding);
        Ok(Body { parts: vec![Cow::Owned(header), Cow::Borrowed(self.bytes)] })
    }
}
impl<'a> View<'a> for DepthView<'a> {
    const KIND: KindInfo = DEPTH;
    fn view_body(body: &'a [u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::new(body, "DepthImage");
        let (width, height) = (r.u32()?, r.u32()?);
        let encoding = DepthEncoding::from_u32(r.u32()?)?;
        r.u32()?;
        let bytes = r.rest();
        let what = match encoding {
            DepthEncoding::F32Metres => "DepthImage values (f32 metres)",
            DepthEncoding::U16Millimetres => "DepthImage values (u16 millimetres)",
        };
        dims_check(what, width, height, encoding.bytes_per_pixel(), bytes.len())?;
        Ok(DepthView { width, height, encoding, bytes })
    }
}
impl Decode for DepthImage {
    fn decode_body(body: &[u8]) -> Result<Self, DecodeError> {
        DepthView::view_body(body).map(|v| v.to_owned())
    }
}

// ---------------------------------------------------------------- Mask

/// Inclusive pixel bounding box.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct PixelBox {
    pub u_min: u32,
    pub v_min: u32,
    pub u_max: u32,
    pub v_max: u32,
}

/// A binary mask at image resolution. Body: `width u32, height u32, pixel_count u32, 0u32,
/// u_min u32, v_min u32, u_max u32, v_max u32` (32 bytes; the box is all zero when the mask is
/// empty), then `width * height` bytes, 1 = inside, 0 = outside.
#[derive(Debug, Clone, PartialEq)]
pub struct Mask {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

/// A borrowed view of a [`Mask`] body, with the stored count and box.
#[derive(Debug, Clone, Copy)]
pub struct MaskView<'a> {
    pub width: u32,
    pub height: u32,
    pub pixel_count: u32,
    pub bbox: Option<PixelBox>,
    pub data: &'a [u8],
}

impl Mask {
    /// Number of pixels inside the mask.
    pub fn pixel_count(&self) -> u32 {
        self.data.iter().filter(|&&m| m != 0).count() as u32
    }
    /// Bounding box of the inside pixels, `None` when empty.
    pub fn bbox(&self) -> Option<PixelBox> {
        let w = self.width as usize;
        let mut b: Option<PixelBox> = None;
        for (i, _) in self.data.iter().enumerate().filter(|(_, m)| **m != 0) {
            let (u, v) = ((i % w) as u32, (i / w) as u32);
            b = Some(match b {
                None => PixelBox { u_min: u, v_min: v, u_max: u, v_max: v },
                Some(b) => PixelBox {
                    u_min: b.u_min.min(u),
                    v_min: b.v_min.min(v),
                    u_max: b.u_max.max(u),
                    v_max: b.v_max.max(v),
                },
            });
        }
        b
    }
    pub fn get(&self, u: u32, v: u32) -> bool {
        self.data[v as usize * self.width as usize + u as usize] != 0
    }
}

impl<'a> MaskView<'a> {
    pub fn get(&self, u: u32, v: u32) -> bool {
        self.data[v as usize * self.width as usize + u as usize] != 0
    }
    pub fn to_owned(&self) -> Mask {
        Mask { width: self.width, height: self.height, data: self.data.to_vec() }
    }
}

impl Message for Mask {
    const KIND: KindInfo = MASK;
}
impl Encode for Mask {
    fn encode_body(&self) -> Result<Body<'_>, EncodeError> {
        if self.data.len() != self.width as usize * self.height as usize {
            return Err(EncodeError::Invalid {
                kind: "Mask",
                reason: format!("{} bytes for {}x{}", self.data.len(), self.width, self.height),
            });
        }
        if let Some(bad) = self.data.iter().find(|&&m| m > 1) {
            return Err(EncodeError::Invalid { kind: "Mask", reason: format!("mask byte {bad}, expected 0 or 1") });
        }
        let b = self.bbox().unwrap_or(PixelBox { u_min: 0, v_min: 0, u_max: 0, v_max: 0 });
        let header = u32s(&[self.width, self.height, self.pixel_count(), 0, b.u_min, b.v_min, b.u_max, b.v_max]);
        Ok(Body { parts: vec![Cow::Owned(header), Cow::Borrowed(&self.data)] })
    }
}
impl<'a> View<'a> for MaskView<'a> {
    const KIND: KindInfo = MASK;
    fn view_body(body: &'a [u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::new(body, "Mask");
        let (width, height, pixel_count) = (r.u32()?, r.u32()?, r.u32()?);
        r.take(4)?;
        let b = PixelBox { u_min: r.u32()?, v_min: r.u32()?, u_max: r.u32()?, v_max: r.u32()? };
        let data = r.rest();
        dims_check("Mask pixels", width, height, 1, data.len())?;
        Ok(MaskView { width, height, pixel_count, bbox: (pixel_count > 0).then_some(b), data })
    }
}
impl Decode for Mask {
    fn decode_body(body: &[u8]) -> Result<Self, DecodeError> {
        MaskView::view_body(body).map(|v| v.to_owned())
    }
}

// ---------------------------------------------------------------- Segmentation

/// Instance segmentation: one u32 instance id per pixel (0 = background / unlabelled) and a
/// table from object names to ids. Body: `width u32, height u32, table_len u32, 0u32`, then
/// `width * height` little-endian u32 ids, then `table_len` bytes of UTF-8 JSON:
/// `{"<object name>": <id>, ...}`.
#[derive(Debug, Clone, PartialEq)]
pub struct Segmentation {
    pub width: u32,
    pub height: u32,
    pub ids: Vec<u32>,
    pub names: std::collections::BTreeMap<String, u32>,
}

/// A borrowed view of a [`Segmentation`] body (ids read in place, table parsed).
#[derive(Debug, Clone)]
pub struct SegmentationView<'a> {
    pub width: u32,
    pub height: u32,
    pub id_bytes: &'a [u8],
    pub names: std::collections::BTreeMap<String, u32>,
}

impl<'a> SegmentationView<'a> {
    #[inline]
    pub fn id_at(&self, i: usize) -> u32 {
        let b = &self.id_bytes[i * 4..i * 4 + 4];
        u32::from_le_bytes([b[0], b[1], b[2], b[3]])
    }
    pub fn to_owned(&self) -> Segmentation {
        Segmentation {
            width: self.width,
            height: self.height,
            ids: self.id_bytes.chunks_exact(4).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect(),
            names: self.names.clone(),
        }
    }
}

impl Message for Segmentation {
    const KIND: KindInfo = SEGMENTATION;
}
impl Encode for Segmentation {
    fn encode_body(&self) -> Result<Body<'_>, EncodeError> {
        if self.ids.len() != self.width as usize * self.height as usize {
            return Err(EncodeError::Invalid {
                kind: "Segmentation",
                reason: format!("{} ids for {}x{}", self.ids.len(), self.width, self.height),
            });
        }
        let table = serde_json::to_vec(&self.names)
            .map_err(|e| EncodeError::Invalid { kind: "Segmentation", reason: e.to_string() })?;
        let ids: Vec<u8> = self.ids.iter().flat_map(|v| v.to_le_bytes()).collect();
        Ok(Body {
            parts: vec![
                Cow::Owned(u32s(&[self.width, self.height, table.len() as u32, 0])),
                Cow::Owned(ids),
                Cow::Owned(table),
            ],
        })
    }
}
impl<'a> View<'a> for SegmentationView<'a> {
    const KIND: KindInfo = SEGMENTATION;
    fn view_body(body: &'a [u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::new(body, "Segmentation");
        let (width, height, table_len) = (r.u32()?, r.u32()?, r.u32()?);
        r.take(4)?;
        let n = (width as usize)
            .checked_mul(height as usize)
            .and_then(|n| n.checked_mul(4))
            .ok_or_else(|| DecodeError::Invalid(format!("Segmentation {width}x{height} overflows")))?;
        let id_bytes = r.take(n)?;
        let table = r.take(table_len as usize)?;
        let rest = r.rest();
        if !rest.is_empty() {
            return Err(DecodeError::Invalid(format!("Segmentation has {} trailing bytes", rest.len())));
        }
        let names = serde_json::from_slice(table)
            .map_err(|e| DecodeError::Json { kind: "Segmentation table", reason: e.to_string() })?;
        Ok(SegmentationView { width, height, id_bytes, names })
    }
}
impl Decode for Segmentation {
    fn decode_body(body: &[u8]) -> Result<Self, DecodeError> {
        SegmentationView::view_body(body).map(|v| v.to_owned())
    }
}

// ---------------------------------------------------------------- OccupancyGrid

/// Cell values of [`OccupancyGrid`].
pub const CELL_FREE: u8 = 0;
pub const CELL_OCCUPIED: u8 = 100;
pub const CELL_UNKNOWN: u8 = 255;

/// Bit 0 of the `layers` header word of an [`OccupancyGrid`] body: a heights layer follows the cells.
pub const GRID_LAYER_HEIGHTS: u32 = 1;

/// A world-aligned 2-D occupancy grid, optionally with the height of what stands in each cell
/// (a 2.5-D obstacle map). Cell (col, row) covers world x in
/// `[origin_x + col*res, origin_x + (col+1)*res)` and y likewise with row; rows are stored in
/// increasing y.
///
/// Body: `width u32, height u32, resolution f32, layers u32, origin_x f64, origin_y f64`
/// (32 bytes), then `width * height` cells (0 free, 100 occupied, 255 unknown). With bit 0 of
/// `layers` ([`GRID_LAYER_HEIGHTS`]): zero bytes up to the next multiple of 8 of the body
/// offset, then `width * height` f32 heights in the same order. Other `layers` bits are
/// reserved and refused. A body written before the heights existed has `layers` = 0.
#[derive(Debug, Clone, PartialEq)]
pub struct OccupancyGrid {
    pub width: u32,
    pub height: u32,
    pub resolution: f32,
    pub origin_x: f64,
    pub origin_y: f64,
    pub cells: Vec<u8>,
    /// Per cell, the world z (metres above the floor) of the top of what stands in it: 0 for a
    /// cell with nothing above the floor, NaN where the height is not known (an unknown cell, or
    /// an occupied cell nobody measured; consumers treat NaN as "as tall as anything"). `None`:
    /// a plain 2-D grid.
    pub heights: Option<Vec<f32>>,
}

impl OccupancyGrid {
    /// A plain 2-D grid (no heights layer).
    pub fn new(
        width: u32,
        height: u32,
        resolution: f32,
        origin_x: f64,
        origin_y: f64,
        cells: Vec<u8>,
    ) -> OccupancyGrid {
        OccupancyGrid { width, height, resolution, origin_x, origin_y, cells, heights: None }
    }

    /// The height of cell `index`, if the grid has a heights layer.
    pub fn height_at(&self, index: usize) -> Option<f32> {
        self.heights.as_ref().and_then(|h| h.get(index).copied())
    }
}

/// Padding after the cells of an [`OccupancyGrid`] body so that its heights start 8-aligned.
fn grid_cells_padding(cells: usize) -> usize {
    (8 - (32 + cells) % 8) % 8
}

impl Message for OccupancyGrid {
    const KIND: KindInfo = OCCUPANCY_GRID;
}
impl Encode for OccupancyGrid {
    fn encode_body(&self) -> Result<Body<'_>, EncodeError> {
        let n = self.width as usize * self.height as usize;
        if self.cells.len() != n {
            return Err(EncodeError::Invalid {
                kind: "OccupancyGrid",
                reason: format!("{} cells for {}x{}", self.cells.len(), self.width, self.height),
            });
        }
        if !(self.resolution.is_finite()
            && self.resolution > 0.0
            && self.origin_x.is_finite()
            && self.origin_y.is_finite())
        {
            return Err(EncodeError::Invalid {
                kind: "OccupancyGrid",
                reason: "resolution must be finite and > 0, origin finite".into(),
            });
        }
        if let Some(h) = &self.heights {
            if h.len() != n {
                return Err(EncodeError::Invalid {
                    kind: "OccupancyGrid",
                    reason: format!("{} heights for {} cells", h.len(), n),
                });
            }
            if let Some(bad) = h.iter().find(|v| v.is_infinite()) {
                return Err(EncodeError::Invalid {
                    kind: "OccupancyGrid",
                    reason: format!("height {bad} is infinite (NaN marks an unknown height)"),
                });
            }
        }
        let layers = if self.heights.is_some() { GRID_LAYER_HEIGHTS } else { 0 };
        let mut header = u32s(&[self.width, self.height]);
        header.extend(self.resolution.to_le_bytes());
        header.extend(layers.to_le_bytes());
        header.extend(self.origin_x.to_le_bytes());
        header.extend(self.origin_y.to_le_bytes());
        let mut parts = vec![Cow::Owned(header), Cow::Borrowed(&self.cells[..])];
        if let Some(h) = &self.heights {
            let mut tail = vec![0u8; grid_cells_padding(n)];
            tail.extend(h.iter().flat_map(|v| v.to_le_bytes()));
            parts.push(Cow::Owned(tail));
        }
        Ok(Body { parts })
    }
}
impl Decode for OccupancyGrid {
    fn decode_body(body: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::new(body, "OccupancyGrid");
        let (width, height, resolution) = (r.u32()?, r.u32()?, r.f32()?);
        let layers = r.u32()?;
        let (origin_x, origin_y) = (r.f64()?, r.f64()?);
        if !(resolution.is_finite() && resolution > 0.0 && origin_x.is_finite() && origin_y.is_finite()) {
            return Err(DecodeError::Invalid(format!(
                "OccupancyGrid resolution {resolution} / origin ({origin_x}, {origin_y}) not finite and positive"
            )));
        }
        if layers & !GRID_LAYER_HEIGHTS != 0 {
            return Err(DecodeError::Invalid(format!(
                "OccupancyGrid layers word {layers:#x}: only bit 0 (heights) is defined"
            )));
        }
        let n = (width as usize)
            .checked_mul(height as usize)
            .ok_or_else(|| DecodeError::Invalid(format!("OccupancyGrid cells: {width}x{height} overflows")))?;
        if layers & GRID_LAYER_HEIGHTS == 0 {
            let cells = r.rest();
            dims_check("OccupancyGrid cells", width, height, 1, cells.len())?;
            return Ok(OccupancyGrid::new(width, height, resolution, origin_x, origin_y, cells.to_vec()));
        }
        let cells = r.take(n)?.to_vec();
        r.take(grid_cells_padding(n))?;
        let rest = r.rest();
        dims_check("OccupancyGrid heights", width, height, 4, rest.len())?;
        let heights: Vec<f32> = rest.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
        if let Some(bad) = heights.iter().position(|v| v.is_infinite()) {
            return Err(DecodeError::Invalid(format!(
                "OccupancyGrid height of cell {bad} is infinite (NaN marks an unknown height)"
            )));
        }
        Ok(OccupancyGrid { width, height, resolution, origin_x, origin_y, cells, heights: Some(heights) })
    }
}

// ---------------------------------------------------------------- Points

/// 3-D points in a stated frame. Body: `count u32, invalid_count u32, frame u32, 0u32`, then
/// `count` times `x f32, y f32, z f32`. `invalid_count` is how many inputs were skipped
/// (invalid depth) when producing the set. `frame`: 0 = world, 1 = base, 2 = camera.
#[derive(Debug, Clone, PartialEq)]
pub struct Points {
    pub frame: PointFrame,
    pub invalid_count: u32,
    pub points: Vec<[f32; 3]>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum PointFrame {
    World = 0,
    Base = 1,
    Camera = 2,
}

impl Message for Points {
    const KIND: KindInfo = POINTS;
}
impl Encode for Points {
    fn encode_body(&self) -> Result<Body<'_>, EncodeError> {
        let mut out = u32s(&[self.points.len() as u32, self.invalid_count, self.frame as u32, 0]);
        out.reserve(self.points.len() * 12);
        for p in &self.points {
            for c in p {
                out.extend(c.to_le_bytes());
            }
        }
        Ok(Body { parts: vec![Cow::Owned(out)] })
    }
}
impl Decode for Points {
    fn decode_body(body: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::new(body, "Points");
        let (count, invalid_count, frame) = (r.u32()?, r.u32()?, r.u32()?);
        r.take(4)?;
        let frame = match frame {
            0 => PointFrame::World,
            1 => PointFrame::Base,
            2 => PointFrame::Camera,
            f => {
                return Err(DecodeError::Invalid(format!(
                    "Points frame {f}, expected 0 (world), 1 (base) or 2 (camera)"
                )));
            }
        };
        let data = r.rest();
        if data.len() != count as usize * 12 {
            return Err(DecodeError::Truncated { what: "Points values", needed: count as usize * 12, got: data.len() });
        }
        let points = data
            .chunks_exact(12)
            .map(|c| {
                let f = |i: usize| f32::from_le_bytes([c[i], c[i + 1], c[i + 2], c[i + 3]]);
                [f(0), f(4), f(8)]
            })
            .collect();
        Ok(Points { frame, invalid_count, points })
    }
}

// ---------------------------------------------------------------- EncodedImage

/// A compressed image (PNG for the VLM and the recording). Body: `format u32` (1 = png,
/// 2 = jpeg), `0u32`, then the file bytes.
#[derive(Debug, Clone, PartialEq)]
pub struct EncodedImage {
    pub format: ImageFormat,
    pub data: Vec<u8>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum ImageFormat {
    Png = 1,
    Jpeg = 2,
}

impl ImageFormat {
    pub fn name(self) -> &'static str {
        match self {
            ImageFormat::Png => "png",
            ImageFormat::Jpeg => "jpeg",
        }
    }
}

impl Message for EncodedImage {
    const KIND: KindInfo = ENCODED_IMAGE;
}
impl Encode for EncodedImage {
    fn encode_body(&self) -> Result<Body<'_>, EncodeError> {
        Ok(Body { parts: vec![Cow::Owned(u32s(&[self.format as u32, 0])), Cow::Borrowed(&self.data)] })
    }
}
impl Decode for EncodedImage {
    fn decode_body(body: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::new(body, "EncodedImage");
        let format = match r.u32()? {
            1 => ImageFormat::Png,
            2 => ImageFormat::Jpeg,
            f => return Err(DecodeError::Invalid(format!("EncodedImage format {f}, expected 1 (png) or 2 (jpeg)"))),
        };
        r.take(4)?;
        Ok(EncodedImage { format, data: r.rest().to_vec() })
    }
}

// ---------------------------------------------------------------- JSON geometry

/// A rigid transform `parent_from_child`: `point_in_parent = R * point_in_child + t`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Pose3 {
    /// Translation t, metres.
    pub translation: [f64; 3],
    /// Rotation R as a unit quaternion, `[x, y, z, w]`.
    pub rotation_xyzw: [f64; 4],
}

impl Pose3 {
    pub const IDENTITY: Pose3 = Pose3 { translation: [0.0; 3], rotation_xyzw: [0.0, 0.0, 0.0, 1.0] };

    /// A planar pose (x, y, yaw about z) as a 3-D transform.
    pub fn from_planar(x: f64, y: f64, yaw: f64) -> Pose3 {
        Pose3 { translation: [x, y, 0.0], rotation_xyzw: [0.0, 0.0, (yaw / 2.0).sin(), (yaw / 2.0).cos()] }
    }

    /// Rotation matrix (row-major).
    pub fn rotation_matrix(&self) -> [[f64; 3]; 3] {
        let [x, y, z, w] = self.rotation_xyzw;
        let n = (x * x + y * y + z * z + w * w).sqrt();
        let (x, y, z, w) = (x / n, y / n, z / n, w / n);
        [
            [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
            [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
            [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
        ]
    }

    /// Applies the transform to a point: `point_in_parent = self * point_in_child`.
    pub fn transform_point(&self, p: [f64; 3]) -> [f64; 3] {
        let r = self.rotation_matrix();
        let t = self.translation;
        [
            r[0][0] * p[0] + r[0][1] * p[1] + r[0][2] * p[2] + t[0],
            r[1][0] * p[0] + r[1][1] * p[1] + r[1][2] * p[2] + t[1],
            r[2][0] * p[0] + r[2][1] * p[1] + r[2][2] * p[2] + t[2],
        ]
    }

    /// Whether every component is finite and the quaternion has a usable norm.
    pub fn is_valid(&self) -> bool {
        let n: f64 = self.rotation_xyzw.iter().map(|c| c * c).sum();
        self.translation.iter().chain(self.rotation_xyzw.iter()).all(|c| c.is_finite()) && n > 1e-12
    }
}

/// A planar pose in the world frame: position (x, y) and heading yaw about z.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Pose2 {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
}
json_message!(Pose2, 9, "Pose2");

/// Pinhole camera intrinsics and extrinsics of one frame. The camera frame is the optical
/// frame (x right, y down, z forward). A pixel (u, v) with depth d back-projects to
/// `point_in_camera = ((u + 0.5 - cx) d / fx, (v + 0.5 - cy) d / fy, d)`, i.e. pixel centres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CameraInfo {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// Valid depth range, metres: depths outside `[depth_min, depth_max]` are invalid.
    pub depth_min: f64,
    pub depth_max: f64,
    pub base_from_camera: Pose3,
    pub world_from_base: Pose3,
}
json_message!(CameraInfo, 8, "CameraInfo");

#[cfg(test)]
mod tests {
    use super::*;
    use crate::message::Decode;

    /// A view is sent as it is (its encoding in the header, its bytes borrowed); a body whose
    /// length or encoding word is wrong is refused naming it; the owned image is metres.
    #[test]
    fn depth_views_send_in_their_encoding_and_bad_bodies_are_named() {
        let mm: Vec<u8> = [2500u16, 0].iter().flat_map(|v| v.to_le_bytes()).collect();
        let view = DepthView::millimetres(2, 1, &mm);
        let body = EncodeAs::<DepthImage>::encode_as(&view).unwrap();
        assert!(matches!(body.parts[1], Cow::Borrowed(b) if std::ptr::eq(b, &mm[..])), "sent without a copy");
        let body = body.to_vec();
        assert_eq!(&body[8..12], &1u32.to_le_bytes());
        assert_eq!(DepthImage::decode_body(&body).unwrap().data, [2.5, 0.0]);
        assert_eq!(DepthView::view_body(&body).unwrap().get(0, 0), 2.5);

        let err = EncodeAs::<DepthImage>::encode_as(&DepthView::millimetres(3, 1, &mm)).unwrap_err();
        assert!(err.to_string().contains("4 bytes for 3x1 16UC1"), "{err}");
        let mut bad = body.clone();
        bad[8] = 9;
        let err = DepthView::view_body(&bad).unwrap_err();
        assert!(err.to_string().contains("unknown depth encoding 9"), "{err}");
        let err = DepthView::view_body(&body[..body.len() - 1]).unwrap_err();
        assert!(err.to_string().contains("u16 millimetres"), "{err}");
        // An f32 body read as the old layout: encoding word 0.
        let metres = DepthImage { width: 1, height: 1, data: vec![2.0] };
        let body = metres.encode_body().unwrap().to_vec();
        assert_eq!(&body[8..16], &[0u8; 8]);
        assert_eq!(DepthView::view_body(&body).unwrap().encoding, DepthEncoding::F32Metres);
        assert_eq!(metres.as_view().get(0, 0), 2.0);
    }

    #[test]
    fn tensors_round_trip_and_views_borrow() {
        let img = Image { width: 2, height: 1, encoding: PixelEncoding::Rgb8, data: vec![1, 2, 3, 4, 5, 6] };
        let body = img.encode_body().unwrap().to_vec();
        let view = ImageView::view_body(&body).unwrap();
        assert_eq!(view.pixel(1, 0), &[4, 5, 6]);
        assert!(std::ptr::eq(view.data.as_ptr(), body[16..].as_ptr()), "view reads in place");
        assert_eq!(Image::decode_body(&body).unwrap(), img);

        let depth = DepthImage { width: 2, height: 2, data: vec![1.0, f32::NAN, 0.0, 2.5] };
        let body = depth.encode_body().unwrap().to_vec();
        let v = DepthView::view_body(&body).unwrap();
        assert_eq!(v.get(1, 1), 2.5);
        assert!(v.get(1, 0).is_nan());

        let mask = Mask { width: 3, height: 2, data: vec![0, 1, 0, 0, 1, 1] };
        let body = mask.encode_body().unwrap().to_vec();
        let v = MaskView::view_body(&body).unwrap();
        assert_eq!(v.pixel_count, 3);
        assert_eq!(v.bbox, Some(PixelBox { u_min: 1, v_min: 0, u_max: 2, v_max: 1 }));

        let grid = OccupancyGrid::new(2, 1, 0.05, -5.0, -5.0, vec![0, 100]);
        assert_eq!(OccupancyGrid::decode_body(&grid.encode_body().unwrap().to_vec()).unwrap(), grid);
    }

    #[test]
    fn occupancy_heights_layer_round_trips_aligned_and_old_bodies_still_decode() {
        // 3 cells: the heights start after 32 + 3 bytes, padded to 40.
        let grid = OccupancyGrid {
            heights: Some(vec![0.0, 0.74, 1.25]),
            ..OccupancyGrid::new(3, 1, 0.05, -5.0, -5.0, vec![0, 100, 100])
        };
        let body = grid.encode_body().unwrap().to_vec();
        assert_eq!(body.len(), 40 + 12);
        assert_eq!(&body[12..16], &1u32.to_le_bytes(), "layers word says heights");
        assert_eq!(&body[35..40], &[0u8; 5], "zero padding");
        assert_eq!(OccupancyGrid::decode_body(&body).unwrap(), grid);
        // NaN (unknown height) survives; infinity is refused both ways.
        let nan =
            OccupancyGrid { heights: Some(vec![f32::NAN]), ..OccupancyGrid::new(1, 1, 0.05, 0.0, 0.0, vec![255]) };
        let back = OccupancyGrid::decode_body(&nan.encode_body().unwrap().to_vec()).unwrap();
        assert!(back.heights.unwrap()[0].is_nan());
        let inf = OccupancyGrid { heights: Some(vec![f32::INFINITY]), ..nan.clone() };
        assert!(inf.encode_body().is_err());
        let mut inf_body = nan.encode_body().unwrap().to_vec();
        let at = inf_body.len() - 4;
        inf_body[at..].copy_from_slice(&f32::INFINITY.to_le_bytes());
        assert!(OccupancyGrid::decode_body(&inf_body).unwrap_err().to_string().contains("infinite"));
        // A heights layer of the wrong length, a truncated one, reserved bits: errors.
        let short = OccupancyGrid { heights: Some(vec![0.0]), ..grid.clone() };
        assert!(short.encode_body().is_err());
        assert!(OccupancyGrid::decode_body(&body[..body.len() - 1]).is_err());
        let mut reserved = body.clone();
        reserved[12] = 3;
        assert!(OccupancyGrid::decode_body(&reserved).unwrap_err().to_string().contains("layers"));
        // A body without the layer (written before it existed) decodes with `heights: None`.
        let plain = OccupancyGrid::new(3, 1, 0.05, -5.0, -5.0, vec![0, 100, 100]);
        assert_eq!(OccupancyGrid::decode_body(&plain.encode_body().unwrap().to_vec()).unwrap().heights, None);
    }

    #[test]
    fn hostile_bodies_are_errors_not_panics() {
        // Huge dimensions with no data.
        let mut body = u32s(&[u32::MAX, u32::MAX, 1, u32::MAX.wrapping_mul(3)]);
        assert!(ImageView::view_body(&body).is_err());
        body = u32s(&[1000, 1000, 0, 0]);
        assert!(matches!(DepthView::view_body(&body), Err(DecodeError::Truncated { .. })));
        assert!(Mask::decode_body(&[1, 2, 3]).is_err());
        assert!(Segmentation::decode_body(&u32s(&[1, 1, 999, 0, 5])).is_err());
        let bad_res = {
            let mut h = u32s(&[1, 1]);
            h.extend(f32::NAN.to_le_bytes());
            h.extend([0; 20]);
            h.push(0);
            h
        };
        assert!(OccupancyGrid::decode_body(&bad_res).is_err());
        assert!(CameraInfo::decode_body(b"{not json").is_err());
    }
}
