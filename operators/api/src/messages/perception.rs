//! Messages of the perception operators (`dataflow-perception`): the object footprint R_t with
//! its centroid c_t, what the segmentation adapter produced, and the egocentric local map
//! M_local. Kind ids 150-199.
//!
//! Besides these, the perception operators publish the sensor kinds: the object mask as
//! [`Mask`](super::sensor::Mask), the object points as [`Points`](super::sensor::Points) (world
//! frame), and X_free as an [`OccupancyGrid`](super::sensor::OccupancyGrid) with the global
//! map's georeference (0 = in X_free, 100 = not in X_free).

use std::borrow::Cow;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::sensor::{PixelBox, Pose2};
use crate::geometry::{Cell, GridFrame, LocalGridFrame};
use crate::json_message;
use crate::message::{Body, BodyEncoding, Decode, DecodeError, Encode, EncodeError, KindInfo, Message, Reader, View};

pub const LOCAL_MAP: KindInfo =
    KindInfo { id: 152, name: "LocalMap", encoding: BodyEncoding::Binary, json_schema: || None };

pub(crate) const KINDS: &[KindInfo] = &[<Footprint as Message>::KIND, <MaskInfo as Message>::KIND, LOCAL_MAP];

// ---------------------------------------------------------------- Footprint

/// The object footprint R_t: the cells of the global map grid that contain at least one
/// back-projected object point, and its centroid c_t.
///
/// `centroid` follows the paper (appendix B, step 1): the mean of the footprint *cells*, each
/// counted once, taken at the cell centres and expressed in world metres:
/// `c_t = (1/|R_t|) sum_{cell in R_t} cell_center(cell)`. It is not the mean of the points
/// (that is `points_mean`), so a densely sampled near face does not pull c_t towards the camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Footprint {
    /// The object's name (the task step's `object`).
    pub object: String,
    /// The grid the cells index: the global map's georeference.
    pub grid: GridFrame,
    /// R_t as `[col, row]` pairs, unique, sorted by row then column.
    pub cells: Vec<[u32; 2]>,
    /// c_t, world `[x, y]`, metres: the mean of the cells' centres.
    pub centroid: [f64; 2],
    /// The mean of the object points (world `[x, y, z]`, metres), for reference.
    pub points_mean: [f64; 3],
    /// Masked pixels in the mask.
    pub masked_pixel_count: u32,
    /// Masked pixels with a valid depth whose point falls inside the map (the points used).
    pub point_count: u32,
    /// Masked pixels skipped for invalid depth (0, NaN, inf, outside `[depth_min, depth_max]`).
    pub invalid_count: u32,
    /// Masked pixels with a valid depth whose point falls outside the map grid.
    pub outside_map_count: u32,
}
json_message!(Footprint, 150, "Footprint");

impl Footprint {
    /// The footprint cells as [`Cell`]s.
    pub fn cells(&self) -> impl Iterator<Item = Cell> + '_ {
        self.cells.iter().map(|&[col, row]| Cell { col, row })
    }
}

// ---------------------------------------------------------------- MaskInfo

/// What the segmentation adapter produced with each [`Mask`](super::sensor::Mask): which
/// object, from which backend, with what confidence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct MaskInfo {
    /// The object segmented (the task step's `object`).
    pub object: String,
    /// The text prompt sent to the backend (the object name for `sim`).
    pub prompt: String,
    /// `"sim"` or `"http"`.
    pub backend: String,
    /// True when the mask is the simulator's ground truth (backend `sim`), not a perception result.
    pub simulated: bool,
    /// The backend's confidence in [0, 1]; `None` for ground truth.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub score: Option<f64>,
    pub width: u32,
    pub height: u32,
    pub pixel_count: u32,
    /// Inclusive bounding box of the mask; `None` when empty.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bbox: Option<PixelBox>,
}
json_message!(MaskInfo, 151, "MaskInfo");

// ---------------------------------------------------------------- LocalMap

/// M_local: the global occupancy map resampled into the robot's egocentric, heading-aligned
/// frame (see [`LocalGridFrame`] for the layout: centred on the base, forward = row 0 side,
/// robot's left = column 0 side), with X_free alongside.
///
/// Each local cell takes the value of the global cell containing its centre (nearest
/// neighbour); local cells whose centre falls outside the global map are unknown (255).
///
/// Body (binary): `width u32, height u32, 0u32, 0u32, resolution f64, base_x f64, base_y f64,
/// base_yaw f64` (48 bytes), then `width * height` occupancy cells (0 free, 100 occupied, 255
/// unknown), then `width * height` X_free cells (0 = in X_free, 100 = not), both row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct LocalMap {
    pub frame: LocalGridFrame,
    pub occupancy: Vec<u8>,
    pub x_free: Vec<u8>,
}

/// A borrowed view of a [`LocalMap`] body.
#[derive(Debug, Clone, Copy)]
pub struct LocalMapView<'a> {
    pub frame: LocalGridFrame,
    pub occupancy: &'a [u8],
    pub x_free: &'a [u8],
}

impl<'a> LocalMapView<'a> {
    pub fn to_owned(&self) -> LocalMap {
        LocalMap { frame: self.frame, occupancy: self.occupancy.to_vec(), x_free: self.x_free.to_vec() }
    }
}

impl Message for LocalMap {
    const KIND: KindInfo = LOCAL_MAP;
}

impl Encode for LocalMap {
    fn encode_body(&self) -> Result<Body<'_>, EncodeError> {
        let n = self.frame.len();
        if self.occupancy.len() != n || self.x_free.len() != n {
            return Err(EncodeError::Invalid {
                kind: "LocalMap",
                reason: format!(
                    "{} occupancy and {} x_free cells for {}x{}",
                    self.occupancy.len(),
                    self.x_free.len(),
                    self.frame.width,
                    self.frame.height
                ),
            });
        }
        if !self.frame.is_valid() {
            return Err(EncodeError::Invalid {
                kind: "LocalMap",
                reason: "resolution must be finite and > 0, base pose finite".into(),
            });
        }
        let f = &self.frame;
        let mut header = Vec::with_capacity(48);
        for v in [f.width, f.height, 0, 0] {
            header.extend(v.to_le_bytes());
        }
        for v in [f.resolution, f.world_from_base.x, f.world_from_base.y, f.world_from_base.yaw] {
            header.extend(v.to_le_bytes());
        }
        Ok(Body { parts: vec![Cow::Owned(header), Cow::Borrowed(&self.occupancy), Cow::Borrowed(&self.x_free)] })
    }
}

impl<'a> View<'a> for LocalMapView<'a> {
    const KIND: KindInfo = LOCAL_MAP;
    fn view_body(body: &'a [u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::new(body, "LocalMap");
        let (width, height) = (r.u32()?, r.u32()?);
        r.take(8)?;
        let (resolution, x, y, yaw) = (r.f64()?, r.f64()?, r.f64()?, r.f64()?);
        let frame = LocalGridFrame { width, height, resolution, world_from_base: Pose2 { x, y, yaw } };
        if !frame.is_valid() {
            return Err(DecodeError::Invalid(format!(
                "LocalMap resolution {resolution} / base ({x}, {y}, {yaw}) not finite and positive"
            )));
        }
        let n = (width as usize)
            .checked_mul(height as usize)
            .ok_or_else(|| DecodeError::Invalid(format!("LocalMap {width}x{height} overflows")))?;
        let occupancy = r.take(n)?;
        let x_free = r.take(n)?;
        let rest = r.rest();
        if !rest.is_empty() {
            return Err(DecodeError::Invalid(format!("LocalMap has {} trailing bytes", rest.len())));
        }
        Ok(LocalMapView { frame, occupancy, x_free })
    }
}

impl Decode for LocalMap {
    fn decode_body(body: &[u8]) -> Result<Self, DecodeError> {
        LocalMapView::view_body(body).map(|v| v.to_owned())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinds_are_in_the_perception_range_and_unique() {
        let ids: Vec<u16> = KINDS.iter().map(|k| k.id).collect();
        assert!(ids.iter().all(|id| (150..200).contains(id)), "{ids:?}");
        let all = crate::message::kinds();
        for k in KINDS {
            assert_eq!(all.iter().filter(|o| o.id == k.id).count(), 1, "kind id {} is taken twice", k.id);
        }
    }

    #[test]
    fn local_map_round_trips_and_rejects_hostile_bodies() {
        let frame = LocalGridFrame {
            width: 3,
            height: 2,
            resolution: 0.05,
            world_from_base: Pose2 { x: 1.0, y: -2.0, yaw: 0.5 },
        };
        let map = LocalMap { frame, occupancy: vec![0, 100, 255, 0, 0, 100], x_free: vec![0, 100, 100, 0, 100, 100] };
        let body = map.encode_body().unwrap().to_vec();
        assert_eq!(body.len(), 48 + 12);
        let view = LocalMapView::view_body(&body).unwrap();
        assert_eq!(view.frame, frame);
        assert_eq!(LocalMap::decode_body(&body).unwrap(), map);
        assert!(matches!(LocalMap::decode_body(&body[..50]), Err(DecodeError::Truncated { .. })));
        let mut longer = body.clone();
        longer.push(0);
        assert!(LocalMap::decode_body(&longer).is_err());
        let mut nan = body.clone();
        nan[16..24].copy_from_slice(&f64::NAN.to_le_bytes());
        assert!(LocalMap::decode_body(&nan).is_err());
        let mut huge = body;
        huge[0..8].copy_from_slice(&[0xff; 8]);
        assert!(LocalMap::decode_body(&huge).is_err());
        let short = LocalMap { frame, occupancy: vec![0; 5], x_free: vec![0; 6] };
        assert!(short.encode_body().is_err());
    }

    #[test]
    fn footprint_json_round_trips_and_rejects_unknown_fields() {
        let f = Footprint {
            object: "dishwasher".into(),
            grid: GridFrame { width: 200, height: 200, resolution: 0.05, origin_x: -5.0, origin_y: -5.0 },
            cells: vec![[3, 4], [4, 4]],
            centroid: [-4.8, -4.775],
            points_mean: [-4.8, -4.78, 0.3],
            masked_pixel_count: 10,
            point_count: 8,
            invalid_count: 2,
            outside_map_count: 0,
        };
        let body = f.encode_body().unwrap().to_vec();
        assert_eq!(Footprint::decode_body(&body).unwrap(), f);
        assert_eq!(f.cells().collect::<Vec<_>>(), vec![Cell { col: 3, row: 4 }, Cell { col: 4, row: 4 }]);
        let mut v: serde_json::Value = serde_json::from_slice(&body).unwrap();
        v["surprise"] = 1.into();
        assert!(Footprint::decode_body(&serde_json::to_vec(&v).unwrap()).is_err());
    }
}
