//! The Affordance RGB I_aff: the floor arrows drawn into the camera image.
//!
//! Each arrow is a flat polygon on the floor plane (`z = floor_z_m`, world frame): a shaft and a
//! head. Its vertices go world -> camera with `camera_from_world = (world_from_base *
//! base_from_camera)^-1` (from [`CameraInfo::world_from_camera`]), are clipped against a near
//! plane, and projected with the pinhole intrinsics; the projected polygon is filled. Because a
//! plane maps to the image by a homography, this is the exact perspective image of the arrow.
//!
//! Occlusion: for every covered pixel the renderer intersects the pixel's ray with the floor
//! plane and compares that depth (optical z) with the depth image there. The arrow is hidden
//! where the measured depth is closer by more than
//! `occlusion_tolerance_m + occlusion_tolerance_rel * z`; where the depth is invalid (no measurement) nothing is known to be in front, and the
//! arrow is drawn.

use dataflow_api::messages::sensor::{CameraInfo, DepthView, ImageView, Pose3};
use serde::{Deserialize, Serialize};

use crate::arrows::{FloorArrow, Variant};
use crate::canvas::{BLACK, Canvas, LabelSpec, WHITE};
use crate::error::{ProjectionError, finite};
use crate::labels::{
    Label, LabelLayout, Legibility, Referent, check as check_labels, draw as draw_labels, place as place_labels,
};

/// How arrows look in the RGB image (sizes on the floor, metres).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RgbStyle {
    pub shaft_width_m: f64,
    pub head_length_m: f64,
    pub head_width_m: f64,
    /// Black rim around each arrow, metres.
    pub outline_m: f64,
    /// Height of the floor in the world frame, metres.
    pub floor_z_m: f64,
    /// Occlusion test slack: absolute (metres) and relative to the arrow's depth.
    pub occlusion_tolerance_m: f64,
    pub occlusion_tolerance_rel: f64,
    /// Label font scale; 0 = from the image height (1 per 240 rows).
    pub label_scale: u32,
    /// How the arrow numbers and candidates are laid out (`placed`: none covers another).
    pub labels: LabelLayout,
}

impl Default for RgbStyle {
    fn default() -> Self {
        RgbStyle {
            shaft_width_m: 0.05,
            head_length_m: 0.22,
            head_width_m: 0.16,
            outline_m: 0.012,
            floor_z_m: 0.0,
            occlusion_tolerance_m: 0.03,
            occlusion_tolerance_rel: 0.02,
            label_scale: 0,
            labels: LabelLayout::Placed,
        }
    }
}

/// Near clipping plane, metres in front of the camera.
const NEAR_M: f64 = 0.05;
/// Spacing of the visibility samples along an arrow, metres.
const SAMPLE_STEP_M: f64 = 0.02;

/// One camera frame: image, depth and camera info.
#[derive(Debug, Clone, Copy)]
pub struct RgbFrame<'a> {
    pub rgb: ImageView<'a>,
    pub depth: DepthView<'a>,
    pub camera: &'a CameraInfo,
}

/// Which arrows a rendering draws and how.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ArrowDrawing {
    /// Draw the 12 arrows with their numbers.
    pub numbered: bool,
    /// The arrow labelled "A" (drawn even when `numbered` is false).
    pub selected: Option<u8>,
}

impl ArrowDrawing {
    /// The direction-query image: 12 numbered arrows, no "A".
    pub const DIRECTION_QUERY: ArrowDrawing = ArrowDrawing { numbered: true, selected: None };

    /// What a variant's final images draw, given the chosen direction.
    pub fn for_variant(variant: Variant, selected: Option<u8>) -> ArrowDrawing {
        ArrowDrawing {
            numbered: variant.draws_arrows(),
            selected: if variant.draws_direction() { selected } else { None },
        }
    }
}

/// How one arrow shows in the image.
#[derive(Debug, Clone, PartialEq)]
pub struct ArrowVisibility {
    pub index: u8,
    /// Projection of the arrow's tip (may lie outside the image); `None` behind the camera.
    pub tip_pixel: Option<[f64; 2]>,
    /// Where the number is drawn: the farthest visible part of the arrow, else (arrow hidden
    /// or out of view all along) its last point that projects into the image; `None` when no
    /// part of it projects into the image.
    pub label_pixel: Option<[f64; 2]>,
    /// Fraction of the centreline in view and not occluded.
    pub visible_fraction: f64,
}

/// The rendered image and what was visible.
#[derive(Debug, Clone)]
pub struct RgbRendering {
    pub canvas: Canvas,
    pub visibility: Vec<ArrowVisibility>,
}

/// The camera projection of the floor, precomputed once per frame.
struct FloorCamera<'a> {
    camera: &'a CameraInfo,
    camera_from_world: Pose3,
    /// Floor plane in the camera frame: `normal . p = offset`.
    normal: [f64; 3],
    offset: f64,
    depth: DepthView<'a>,
    style: &'a RgbStyle,
}

impl<'a> FloorCamera<'a> {
    fn new(frame: &RgbFrame<'a>, style: &'a RgbStyle) -> FloorCamera<'a> {
        let world_from_camera = frame.camera.world_from_camera();
        let r = world_from_camera.rotation_matrix();
        FloorCamera {
            camera: frame.camera,
            camera_from_world: world_from_camera.inverse(),
            normal: r[2],
            offset: style.floor_z_m - world_from_camera.translation[2],
            depth: frame.depth,
            style,
        }
    }

    fn to_camera(&self, p: [f64; 2]) -> [f64; 3] {
        self.camera_from_world.transform_point([p[0], p[1], self.style.floor_z_m])
    }

    /// Whether something measured is closer than the floor point at optical depth `z`.
    fn occluded(&self, u: u32, v: u32, z: f64) -> bool {
        let measured = self.depth.get(u, v);
        if !self.camera.depth_is_valid(measured) {
            return false;
        }
        (measured as f64) + self.style.occlusion_tolerance_m + self.style.occlusion_tolerance_rel * z < z
    }

    /// The floor's optical depth seen through pixel (u, v)'s centre, if the ray meets it ahead.
    fn floor_depth_at(&self, u: u32, v: u32) -> Option<f64> {
        let c = self.camera;
        let d = [(u as f64 + 0.5 - c.cx) / c.fx, (v as f64 + 0.5 - c.cy) / c.fy, 1.0];
        let denom = self.normal[0] * d[0] + self.normal[1] * d[1] + self.normal[2] * d[2];
        let z = self.offset / denom;
        (z.is_finite() && z > 0.0).then_some(z)
    }

    /// Fills a floor polygon (world x, y) where it is visible.
    fn fill(&self, canvas: &mut Canvas, polygon_on_floor: &[[f64; 2]], colour: [u8; 3]) {
        let in_camera: Vec<[f64; 3]> = polygon_on_floor.iter().map(|&p| self.to_camera(p)).collect();
        let clipped = clip_near(&in_camera, NEAR_M);
        let pixels: Vec<[f64; 2]> = clipped.iter().filter_map(|&p| self.camera.project(p)).collect();
        if pixels.len() != clipped.len() {
            return;
        }
        canvas.fill_polygon(&pixels, colour, 1.0, |u, v| match self.floor_depth_at(u, v) {
            Some(z) => !self.occluded(u, v, z),
            None => false,
        });
    }

    /// The pixel of a floor point if it is in the image and not occluded.
    fn visible_pixel(&self, p: [f64; 2]) -> Option<[f64; 2]> {
        let pc = self.to_camera(p);
        let uv = self.camera.project(pc)?;
        if !self.camera.in_image(uv) {
            return None;
        }
        (!self.occluded(uv[0] as u32, uv[1] as u32, pc[2])).then_some(uv)
    }
}

/// Sutherland-Hodgman clipping of a polygon (camera frame) against `z >= near`.
fn clip_near(polygon: &[[f64; 3]], near: f64) -> Vec<[f64; 3]> {
    let mut out = Vec::with_capacity(polygon.len() + 2);
    for i in 0..polygon.len() {
        let (a, b) = (polygon[i], polygon[(i + 1) % polygon.len()]);
        let (ina, inb) = (a[2] >= near, b[2] >= near);
        if ina {
            out.push(a);
        }
        if ina != inb {
            let t = (near - a[2]) / (b[2] - a[2]);
            out.push([a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), near]);
        }
    }
    out
}

/// The floor polygons of an arrow (shaft quad, head triangle), widened by `grow` metres.
pub(crate) fn arrow_polygons(
    arrow: &FloorArrow,
    shaft_width: f64,
    head_length: f64,
    head_width: f64,
    grow: f64,
) -> Vec<Vec<[f64; 2]>> {
    let [dx, dy] = arrow.direction();
    let (nx, ny) = (-dy, dx);
    let length = arrow.length_m;
    let head = head_length.min(length);
    let at = |s: f64, w: f64| [arrow.start[0] + s * dx + w * nx, arrow.start[1] + s * dy + w * ny];
    let mut polys = Vec::with_capacity(2);
    let shaft_end = length - head;
    if shaft_end > 0.0 {
        let w = shaft_width / 2.0 + grow;
        polys.push(vec![at(-grow, w), at(shaft_end, w), at(shaft_end, -w), at(-grow, -w)]);
    }
    if head > 0.0 {
        let w = head_width / 2.0 + 2.0 * grow;
        polys.push(vec![at(shaft_end - grow, w), at(length + 2.0 * grow, 0.0), at(shaft_end - grow, -w)]);
    }
    polys
}

fn check_frame(frame: &RgbFrame<'_>) -> Result<(), ProjectionError> {
    let c = frame.camera;
    if !c.is_valid() {
        return Err(ProjectionError::InvalidCamera(format!(
            "fx {} fy {} cx {} cy {} size {}x{} (focal lengths must be finite and > 0, poses finite)",
            c.fx, c.fy, c.cx, c.cy, c.width, c.height
        )));
    }
    let size = |what, w, h| {
        if (w, h) == (c.width, c.height) {
            Ok(())
        } else {
            Err(ProjectionError::SizeMismatch {
                what,
                got_width: w,
                got_height: h,
                want_width: c.width,
                want_height: c.height,
            })
        }
    };
    size("the RGB image", frame.rgb.width, frame.rgb.height)?;
    size("the depth image", frame.depth.width, frame.depth.height)
}

/// Label scale for an image: `style.label_scale`, or 1 per 240 rows.
fn label_scale(style: &RgbStyle, height: u32) -> u32 {
    if style.label_scale > 0 { style.label_scale } else { (height / 240).max(1) }
}

/// Checks that the target (a world point of the object) is in front of the camera and inside
/// the image.
pub fn check_target_in_image(
    camera: &CameraInfo,
    target_point_in_world: [f64; 3],
) -> Result<[f64; 2], ProjectionError> {
    finite("target point", &target_point_in_world)?;
    let pc = camera.world_from_camera().inverse().transform_point(target_point_in_world);
    let pixel = camera.project(pc);
    match pixel {
        Some(uv) if camera.in_image(uv) => Ok(uv),
        _ => Err(ProjectionError::TargetOutsideImage {
            point: target_point_in_world,
            pixel,
            width: camera.width,
            height: camera.height,
        }),
    }
}

/// Renders the Affordance RGB (or, with [`ArrowDrawing::DIRECTION_QUERY`], the direction
/// query's image). `target_point_in_world` is a point of the object (the mean of its points):
/// it must project into the image. Visibility is reported for all 12 arrows, drawn or not.
pub fn render_affordance_rgb(
    frame: &RgbFrame<'_>,
    target_point_in_world: [f64; 3],
    arrows: &[FloorArrow],
    drawing: ArrowDrawing,
    style: &RgbStyle,
) -> Result<RgbRendering, ProjectionError> {
    check_frame(frame)?;
    check_target_in_image(frame.camera, target_point_in_world)?;
    if let Some(s) = drawing.selected
        && !(1..=12).contains(&s)
    {
        return Err(ProjectionError::BadDirection(s as u32));
    }
    let floor = FloorCamera::new(frame, style);
    let mut canvas = Canvas::from_image(&frame.rgb);
    let visibility: Vec<ArrowVisibility> = arrows.iter().map(|a| arrow_visibility(&floor, a)).collect();

    let drawn: Vec<&FloorArrow> = arrows
        .iter()
        .filter(|a| drawing.numbered && Some(a.index) != drawing.selected)
        .chain(arrows.iter().filter(|a| Some(a.index) == drawing.selected))
        .collect();
    for arrow in &drawn {
        let widen = if Some(arrow.index) == drawing.selected { 1.6 } else { 1.0 };
        let (sw, hl, hw) = (style.shaft_width_m * widen, style.head_length_m * widen, style.head_width_m * widen);
        for poly in arrow_polygons(arrow, sw, hl, hw, style.outline_m) {
            floor.fill(&mut canvas, &poly, BLACK);
        }
        for poly in arrow_polygons(arrow, sw, hl, hw, 0.0) {
            floor.fill(&mut canvas, &poly, arrow.colour);
        }
    }

    let scale = label_scale(style, frame.camera.height);
    let mut labels: Vec<LabelSpec> = Vec::new();
    // Which arrow's number each label is (to report where it was drawn).
    let mut number_of: Vec<Option<usize>> = Vec::new();
    for arrow in &drawn {
        let slot = (arrow.index - 1) as usize % visibility.len().max(1);
        let Some(anchor) = visibility[slot].label_pixel else { continue };
        let number = LabelSpec { text: arrow.index.to_string(), at: anchor, scale, fill: arrow.colour, rim: None };
        if Some(arrow.index) == drawing.selected {
            labels.push(LabelSpec {
                text: "A".into(),
                at: anchor,
                scale: (scale * 3).div_ceil(2),
                fill: WHITE,
                rim: Some(arrow.colour),
            });
            number_of.push(None);
            if drawing.numbered
                && let Some(mid) = visible_midpoint(&floor, arrow)
            {
                labels.push(LabelSpec { at: mid, ..number });
                number_of.push(Some(slot));
            }
        } else {
            labels.push(number);
            number_of.push(Some(slot));
        }
    }
    // Placed: "A" first (placed first); before, in drawing order.
    let mut order: Vec<usize> = (0..labels.len()).collect();
    if style.labels == LabelLayout::Placed {
        order.sort_by_key(|&i| labels[i].text != "A");
    }
    let ordered: Vec<Label> = order.iter().map(|&i| Label::near(labels[i].clone())).collect();
    let placed = place_labels(canvas.width, canvas.height, &ordered, style.labels)?;
    draw_labels(&mut canvas, &placed)?;
    let report = check_labels(&canvas, &placed, &Legibility::default())?;
    if style.labels == LabelLayout::Placed {
        report.require_legible("Affordance RGB")?;
    }
    let mut visibility = visibility;
    for (&i, p) in order.iter().zip(&placed) {
        if let Some(slot) = number_of[i] {
            visibility[slot].label_pixel = Some(p.centre);
        }
    }
    Ok(RgbRendering { canvas, visibility })
}

/// The plain RGB image with numbered candidate base positions drawn where they stand on the
/// floor (the PIVOT(I) prompt image). Returns the image and, per candidate, whether it was
/// drawn (in view and not hidden behind closer geometry).
pub fn render_candidates_rgb(
    frame: &RgbFrame<'_>,
    candidates: &[(u32, [f64; 2])],
    style: &RgbStyle,
) -> Result<(Canvas, Vec<bool>), ProjectionError> {
    check_frame(frame)?;
    if let Some(&(i, p)) = candidates.iter().find(|(_, p)| !(p[0].is_finite() && p[1].is_finite())) {
        return Err(ProjectionError::NonFinite { what: "candidate position", value: format!("{i}: {p:?}") });
    }
    let floor = FloorCamera::new(frame, style);
    let mut canvas = Canvas::from_image(&frame.rgb);
    let scale = label_scale(style, frame.camera.height);
    let mut drawn = Vec::with_capacity(candidates.len());
    let mut labels = Vec::new();
    let mark = 2.0 * scale as f64 + 1.0;
    for &(index, p) in candidates {
        match floor.visible_pixel(p) {
            Some(uv) => {
                canvas.fill_disc(uv[0], uv[1], mark, BLACK, 1.0);
                // Wanted just above its point, inside the image; the point stays visible.
                let spec = LabelSpec { text: index.to_string(), at: uv, scale, fill: WHITE, rim: None };
                let r = spec.radius();
                let at = [
                    uv[0].clamp(r, (canvas.width as f64 - r).max(r)),
                    (uv[1] - 6.0 * scale as f64).clamp(r, (canvas.height as f64 - r).max(r)),
                ];
                labels.push(Label {
                    spec: LabelSpec { at, ..spec },
                    referent: Some(Referent { at: uv, mark_radius: mark, may_cover: false }),
                });
                drawn.push(true);
            }
            None => drawn.push(false),
        }
    }
    if style.labels == LabelLayout::Placed {
        labels.sort_by_key(|l| l.spec.text.parse::<u32>().unwrap_or(u32::MAX));
    }
    let placed = place_labels(canvas.width, canvas.height, &labels, style.labels)?;
    draw_labels(&mut canvas, &placed)?;
    let report = check_labels(&canvas, &placed, &Legibility::default())?;
    if style.labels == LabelLayout::Placed {
        report.require_legible("candidate RGB")?;
    }
    Ok((canvas, drawn))
}

fn arrow_visibility(floor: &FloorCamera<'_>, arrow: &FloorArrow) -> ArrowVisibility {
    let tip_pixel = floor.camera.project(floor.to_camera(arrow.end));
    let n = ((arrow.length_m / SAMPLE_STEP_M).ceil() as usize).max(1);
    let mut visible = 0usize;
    let (mut last_visible, mut last_in_image) = (None, None);
    for i in 0..=n {
        let s = arrow.length_m * i as f64 / n as f64;
        let p = arrow.at(s);
        if let Some(uv) = floor.visible_pixel(p) {
            visible += 1;
            last_visible = Some(uv);
        }
        if let Some(uv) = floor.camera.project(floor.to_camera(p)).filter(|uv| floor.camera.in_image(*uv)) {
            last_in_image = Some(uv);
        }
    }
    // The number goes at the farthest visible part of the arrow; an arrow hidden all along
    // (behind the object, or running out of the view) still gets its number where its last
    // in-image point projects, so every direction that points into the view is labelled.
    let label_pixel = last_visible.or(last_in_image);
    ArrowVisibility { index: arrow.index, tip_pixel, label_pixel, visible_fraction: visible as f64 / (n + 1) as f64 }
}

/// The visible sample nearest the middle of the arrow's visible stretch.
fn visible_midpoint(floor: &FloorCamera<'_>, arrow: &FloorArrow) -> Option<[f64; 2]> {
    let n = ((arrow.length_m / SAMPLE_STEP_M).ceil() as usize).max(1);
    let seen: Vec<[f64; 2]> =
        (0..=n).filter_map(|i| floor.visible_pixel(arrow.at(arrow.length_m * i as f64 / n as f64))).collect();
    seen.get(seen.len() / 2).copied()
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::arrows::{ArrowLayoutConfig, ArrowScene, layout_arrows};
    use dataflow_api::geometry::Cell;
    use dataflow_api::messages::sensor::{CELL_FREE, DepthImage, Image, OccupancyGrid, PixelEncoding};

    /// A camera 1.2 m above the floor at world (0, 0), looking along world +x, pitched down by
    /// 30 deg; 320x240, f = 250 px. The base is at the origin, heading +x.
    pub(crate) fn test_camera() -> CameraInfo {
        let pitch = 30f64.to_radians();
        // Optical axes in the base frame: z (forward, pitched down), x (right = -y), y = z cross x.
        let z = [pitch.cos(), 0.0, -pitch.sin()];
        let x = [0.0, -1.0, 0.0];
        let y = [z[1] * x[2] - z[2] * x[1], z[2] * x[0] - z[0] * x[2], z[0] * x[1] - z[1] * x[0]];
        let m = [[x[0], y[0], z[0]], [x[1], y[1], z[1]], [x[2], y[2], z[2]]];
        CameraInfo {
            width: 320,
            height: 240,
            fx: 250.0,
            fy: 250.0,
            cx: 160.0,
            cy: 120.0,
            depth_min: 0.05,
            depth_max: 20.0,
            base_from_camera: Pose3::from_rotation_matrix(m, [0.0, 0.0, 1.2]),
            world_from_base: Pose3::IDENTITY,
        }
    }

    /// Analytic pinhole projection of a floor point for [`test_camera`], written out by hand
    /// (not through the crate's transforms): camera at (0, 0, 1.2), pitched down 30 deg.
    pub(crate) fn analytic_pixel(p: [f64; 2]) -> [f64; 2] {
        let (s, c) = 30f64.to_radians().sin_cos();
        let (dx, dy, dz) = (p[0], p[1], -1.2);
        let x_opt = -dy;
        let z_opt = c * dx - s * dz;
        let y_opt = -(s * dx + c * dz);
        [250.0 * x_opt / z_opt + 160.0, 250.0 * y_opt / z_opt + 120.0]
    }

    /// Depth of the bare floor for [`test_camera`] at each pixel (optical z), with an optional
    /// box: pixels whose ray hits the vertical face x = `wall_x` (|y| < 0.3, z < 0.6) see it.
    pub(crate) fn floor_depth(camera: &CameraInfo, wall_x: Option<f64>) -> DepthImage {
        let (s, c) = 30f64.to_radians().sin_cos();
        let mut data = Vec::with_capacity((camera.width * camera.height) as usize);
        for v in 0..camera.height {
            for u in 0..camera.width {
                // Ray in the camera frame with optical z = 1, turned into the world frame.
                let (xo, yo) = ((u as f64 + 0.5 - camera.cx) / camera.fx, (v as f64 + 0.5 - camera.cy) / camera.fy);
                let dir = [c - s * yo, -xo, -s - c * yo];
                let mut z = if dir[2] < 0.0 { 1.2 / -dir[2] } else { f32::INFINITY as f64 };
                if let Some(wx) = wall_x
                    && dir[0] > 0.0
                {
                    let t = wx / dir[0];
                    let (y, h) = (t * dir[1], 1.2 + t * dir[2]);
                    if y.abs() < 0.3 && (0.0..0.6).contains(&h) && t < z {
                        z = t;
                    }
                }
                data.push(z as f32);
            }
        }
        DepthImage { width: camera.width, height: camera.height, data }
    }

    pub(crate) fn grey_image(camera: &CameraInfo) -> Image {
        Image {
            width: camera.width,
            height: camera.height,
            encoding: PixelEncoding::Rgb8,
            data: vec![128; (camera.width * camera.height * 3) as usize],
        }
    }

    fn open_floor() -> OccupancyGrid {
        OccupancyGrid {
            width: 200,
            height: 200,
            resolution: 0.05,
            origin_x: -5.0,
            origin_y: -5.0,
            cells: vec![CELL_FREE; 40_000],
            heights: None,
        }
    }

    #[test]
    fn arrow_tips_land_on_the_analytic_projection() {
        let camera = test_camera();
        let (depth, rgb) = (floor_depth(&camera, None), grey_image(&camera));
        let grid = open_floor();
        let footprint = [Cell { col: 150, row: 100 }];
        let centroid = [2.525, 0.025];
        let config = ArrowLayoutConfig { length_m: 0.8, ..Default::default() };
        let arrows =
            layout_arrows(&ArrowScene { centroid, footprint: &footprint, occupancy: &grid, heading_yaw: 0.0 }, &config)
                .unwrap();
        let frame = RgbFrame { rgb: rgb.as_view(), depth: depth.as_view(), camera: &camera };
        let style = RgbStyle { outline_m: 0.0, ..Default::default() };
        let out = render_affordance_rgb(
            &frame,
            [2.5, 0.0, 0.0],
            &arrows,
            ArrowDrawing { numbered: false, selected: Some(3) },
            &style,
        )
        .unwrap();
        for (a, vis) in arrows.iter().zip(&out.visibility) {
            let want = analytic_pixel(a.end);
            let got = vis.tip_pixel.unwrap();
            assert!((got[0] - want[0]).hypot(got[1] - want[1]) < 1.0, "arrow {}: {got:?} vs {want:?}", a.index);
        }
        // In the raster: fill arrow 3 (pointing to the robot's right, -y) alone, without labels.
        // Its shaft ends (a square edge) within 1 px of the analytic projection of the shaft's
        // end, and no head pixel lies more than 1 px beyond the analytic tip. (The last few
        // pixels of a sharp tip are thinner than a pixel, so the tip itself is checked above, on
        // the reported projection.)
        let a3 = &arrows[2];
        let floor = FloorCamera::new(&frame, &style);
        let polys = arrow_polygons(a3, style.shaft_width_m, style.head_length_m, style.head_width_m, 0.0);
        let farthest_along = |poly: &[[f64; 2]], end: [f64; 2]| {
            let mut canvas = Canvas::from_image(&frame.rgb);
            floor.fill(&mut canvas, poly, a3.colour);
            let (from, to) = (analytic_pixel(a3.start), analytic_pixel(end));
            let dir = [to[0] - from[0], to[1] - from[1]];
            let norm = dir[0].hypot(dir[1]);
            let mut best = f64::NEG_INFINITY;
            for v in 0..camera.height {
                for u in 0..camera.width {
                    if canvas.get(u, v) == a3.colour {
                        best = best
                            .max(((u as f64 + 0.5 - from[0]) * dir[0] + (v as f64 + 0.5 - from[1]) * dir[1]) / norm);
                    }
                }
            }
            (best, norm)
        };
        let shaft_end = a3.at(a3.length_m - style.head_length_m);
        let (best, norm) = farthest_along(&polys[0], shaft_end);
        assert!((norm - best).abs() <= 1.0, "shaft end: raster {best:.2} px along, analytic {norm:.2} px");
        let (best, norm) = farthest_along(&polys[1], a3.end);
        assert!(best <= norm + 1.0 && best > norm - 6.0, "head: raster {best:.2} px along, analytic tip {norm:.2} px");
    }

    #[test]
    fn an_arrow_behind_an_obstacle_is_hidden() {
        let camera = test_camera();
        let rgb = grey_image(&camera);
        let grid = open_floor();
        let footprint = [Cell { col: 140, row: 100 }];
        let centroid = [2.025, 0.025];
        let arrows = layout_arrows(
            &ArrowScene { centroid, footprint: &footprint, occupancy: &grid, heading_yaw: 0.0 },
            &ArrowLayoutConfig::default(),
        )
        .unwrap();
        let draw = ArrowDrawing::DIRECTION_QUERY;
        let style = RgbStyle::default();
        // Arrow 12 runs from x = 2.0 to 5.0 along +x. A 0.6 m box face at x = 2.6 hides its far part.
        let bare = floor_depth(&camera, None);
        let boxed = floor_depth(&camera, Some(2.6));
        let render = |d: &DepthImage| {
            let frame = RgbFrame { rgb: rgb.as_view(), depth: d.as_view(), camera: &camera };
            render_affordance_rgb(&frame, [2.0, 0.0, 0.3], &arrows, draw, &style).unwrap()
        };
        let (open, hidden) = (render(&bare), render(&boxed));
        let far = analytic_pixel([3.5, 0.025]);
        let (u, v) = (far[0] as u32, far[1] as u32);
        assert_eq!(open.canvas.get(u, v), arrows[11].colour, "visible on the bare floor");
        assert_ne!(hidden.canvas.get(u, v), arrows[11].colour, "hidden behind the box");
        assert_eq!(hidden.canvas.get(u, v), [128, 128, 128]);
        // The near part, in front of the box, still shows.
        let near = analytic_pixel([2.2, 0.025]);
        assert_eq!(hidden.canvas.get(near[0] as u32, near[1] as u32), arrows[11].colour);
        assert!(hidden.visibility[11].visible_fraction < open.visibility[11].visible_fraction);
    }

    #[test]
    fn invalid_depth_hides_nothing() {
        // NaN, 0 and out-of-range depth are "no measurement": nothing is known to be in front,
        // so the arrows are drawn as on the bare floor; no panic.
        let camera = test_camera();
        let rgb = grey_image(&camera);
        let grid = open_floor();
        let footprint = [Cell { col: 140, row: 100 }];
        let arrows = layout_arrows(
            &ArrowScene { centroid: [2.025, 0.025], footprint: &footprint, occupancy: &grid, heading_yaw: 0.0 },
            &ArrowLayoutConfig::default(),
        )
        .unwrap();
        let bare = floor_depth(&camera, None);
        let mut invalid = bare.clone();
        for (i, d) in invalid.data.iter_mut().enumerate() {
            *d = [f32::NAN, 0.0, f32::INFINITY, 1e6][i % 4];
        }
        let render = |d: &DepthImage| {
            let frame = RgbFrame { rgb: rgb.as_view(), depth: d.as_view(), camera: &camera };
            render_affordance_rgb(&frame, [2.0, 0.0, 0.3], &arrows, ArrowDrawing::DIRECTION_QUERY, &RgbStyle::default())
                .unwrap()
        };
        let (a, b) = (render(&bare), render(&invalid));
        assert_eq!(a.canvas, b.canvas);
        for (x, y) in a.visibility.iter().zip(&b.visibility) {
            assert_eq!(x.visible_fraction, y.visible_fraction);
        }
    }

    #[test]
    fn bad_frames_are_typed_errors() {
        let camera = test_camera();
        let depth = floor_depth(&camera, None);
        let rgb = grey_image(&camera);
        let dv = depth.as_view();
        let frame = RgbFrame { rgb: rgb.as_view(), depth: dv, camera: &camera };
        let draw = ArrowDrawing::DIRECTION_QUERY;
        let style = RgbStyle::default();
        // Behind the camera, and off to the side.
        for target in [[-2.0, 0.0, 0.0], [2.0, 9.0, 0.0]] {
            assert!(matches!(
                render_affordance_rgb(&frame, target, &[], draw, &style),
                Err(ProjectionError::TargetOutsideImage { .. })
            ));
        }
        assert!(matches!(
            render_affordance_rgb(&frame, [f64::NAN, 0.0, 0.0], &[], draw, &style),
            Err(ProjectionError::NonFinite { .. })
        ));
        let small = Image { width: 10, height: 10, encoding: PixelEncoding::Rgb8, data: vec![0; 300] };
        let bad = RgbFrame { rgb: small.as_view(), ..frame };
        assert!(matches!(
            render_affordance_rgb(&bad, [2.0, 0.0, 0.0], &[], draw, &style),
            Err(ProjectionError::SizeMismatch { what: "the RGB image", .. })
        ));
        let mut broken = camera.clone();
        broken.fx = f64::NAN;
        let bad = RgbFrame { camera: &broken, ..frame };
        assert!(matches!(
            render_affordance_rgb(&bad, [2.0, 0.0, 0.0], &[], draw, &style),
            Err(ProjectionError::InvalidCamera(_))
        ));
        let bad_sel = ArrowDrawing { numbered: true, selected: Some(13) };
        assert_eq!(
            render_affordance_rgb(&frame, [2.0, 0.0, 0.0], &[], bad_sel, &style).unwrap_err(),
            ProjectionError::BadDirection(13)
        );
    }
}
