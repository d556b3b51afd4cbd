//! The keypoint clusterer (paper appendix C, after ReKep): per-pixel features inside the
//! object mask, spherical k-means (k = 20, cosine), one representative per cluster (its member
//! nearest the centre), back-projected to the world, pairs closer than 0.08 m pruned, numbered
//! on an annotated image.
//!
//! Features come from a [`FeatureExtractor`]. The paper uses DINOv2 patch features upsampled to
//! the image; those weights are not available here, so the default backend,
//! [`SensorFeatures`], builds a feature from what the sensors measure (colour, surface normal
//! from depth, 3-D position). A learned backbone implements the same trait: it gets the whole
//! frame (to run on the full image) and the pixels whose features are wanted.

use dataflow_api::messages::projection::{Keypoint, Keypoints};
use dataflow_api::messages::sensor::{CameraInfo, DepthView, ImageView, MaskView};
use dataflow_api::{ConfigError, Validate};
use serde::{Deserialize, Serialize};

use crate::canvas::{Canvas, LabelSpec, WHITE};
use crate::error::{ProjectionError, non_negative};
use crate::kmeans::spherical_kmeans;
use crate::labels::{
    Label, LabelLayout, Legibility, Referent, check as check_labels, draw as draw_labels, place as place_labels,
};

/// One camera frame as the feature extractors see it.
#[derive(Debug, Clone, Copy)]
pub struct FeatureFrame<'a> {
    pub rgb: ImageView<'a>,
    pub depth: DepthView<'a>,
    pub camera: &'a CameraInfo,
}

/// Computes a feature vector per pixel.
pub trait FeatureExtractor: Send {
    /// The backend's name, as reported in [`Keypoints::feature_backend`].
    fn name(&self) -> &str;
    /// Feature dimension.
    fn dim(&self) -> usize;
    /// Appends `pixels.len() * dim()` values (row-major) to `out`: the features of `pixels`
    /// (`[u, v]`, all inside the image, all with valid depth). Features are compared by cosine
    /// similarity; they need not be normalised.
    fn extract(&self, frame: &FeatureFrame<'_>, pixels: &[[u32; 2]], out: &mut Vec<f32>)
    -> Result<(), ProjectionError>;
}

/// Weights of the blocks of [`SensorFeatures`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorFeaturesConfig {
    pub colour_weight: f32,
    pub normal_weight: f32,
    pub position_weight: f32,
}

impl Default for SensorFeaturesConfig {
    fn default() -> Self {
        SensorFeaturesConfig { colour_weight: 1.0, normal_weight: 1.0, position_weight: 1.0 }
    }
}

/// Hand-built per-pixel features from the sensors, 9 values: colour (RGB), surface normal
/// (camera frame, from depth differences), 3-D position (camera frame). Each block is centred
/// on its mean over the pixels asked for and scaled to unit RMS, then weighted, so cosine
/// similarity compares how a pixel differs from the object's average in colour, orientation
/// and place. Not a learned feature: it separates parts that differ in colour, facing or
/// position (a handle, a door, a rim), not parts that only a semantic model tells apart.
#[derive(Debug, Clone, Default)]
pub struct SensorFeatures {
    pub config: SensorFeaturesConfig,
}

impl SensorFeatures {
    pub const NAME: &'static str = "sensor_features";
}

impl FeatureExtractor for SensorFeatures {
    fn name(&self) -> &str {
        Self::NAME
    }
    fn dim(&self) -> usize {
        9
    }
    fn extract(
        &self,
        frame: &FeatureFrame<'_>,
        pixels: &[[u32; 2]],
        out: &mut Vec<f32>,
    ) -> Result<(), ProjectionError> {
        let cam = frame.camera;
        let point = |u: u32, v: u32| -> Option<[f64; 3]> {
            let d = frame.depth.get(u, v);
            cam.depth_is_valid(d).then(|| cam.back_project_pixel(u, v, d as f64))
        };
        let (w, h) = (frame.depth.width, frame.depth.height);
        let mut raw = Vec::with_capacity(pixels.len() * 9);
        for &[u, v] in pixels {
            let px = frame.rgb.pixel(u, v);
            let rgb = if px.len() >= 3 { [px[0], px[1], px[2]] } else { [px[0]; 3] };
            let p = point(u, v).ok_or_else(|| ProjectionError::Features {
                backend: Self::NAME.into(),
                reason: format!("pixel [{u}, {v}] has no valid depth"),
            })?;
            // Normal from central differences where the neighbours are valid, else one-sided.
            let du = match (u.checked_sub(1).and_then(|a| point(a, v)), (u + 1 < w).then(|| point(u + 1, v)).flatten())
            {
                (Some(a), Some(b)) => sub(b, a),
                (None, Some(b)) => sub(b, p),
                (Some(a), None) => sub(p, a),
                (None, None) => [0.0; 3],
            };
            let dv = match (v.checked_sub(1).and_then(|a| point(u, a)), (v + 1 < h).then(|| point(u, v + 1)).flatten())
            {
                (Some(a), Some(b)) => sub(b, a),
                (None, Some(b)) => sub(b, p),
                (Some(a), None) => sub(p, a),
                (None, None) => [0.0; 3],
            };
            let mut n = cross(du, dv);
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            if len > 1e-12 {
                n = [n[0] / len, n[1] / len, n[2] / len];
                // Face the camera (optical z towards the viewer is negative).
                if n[2] > 0.0 {
                    n = [-n[0], -n[1], -n[2]];
                }
            }
            raw.extend([rgb[0] as f32 / 255.0, rgb[1] as f32 / 255.0, rgb[2] as f32 / 255.0]);
            raw.extend(n.map(|x| x as f32));
            raw.extend(p.map(|x| x as f32));
        }
        let weights = [self.config.colour_weight, self.config.normal_weight, self.config.position_weight];
        standardise_blocks(&mut raw, 9, &[(0, 3), (3, 6), (6, 9)], &weights);
        out.extend(raw);
        Ok(())
    }
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

/// Centres each block of columns on its mean and scales it to unit RMS norm, times its weight.
fn standardise_blocks(rows: &mut [f32], dim: usize, blocks: &[(usize, usize)], weights: &[f32]) {
    let n = rows.len() / dim;
    if n == 0 {
        return;
    }
    for (&(from, to), &weight) in blocks.iter().zip(weights) {
        let mut mean = vec![0f64; to - from];
        for r in rows.chunks_exact(dim) {
            for (m, x) in mean.iter_mut().zip(&r[from..to]) {
                *m += *x as f64;
            }
        }
        mean.iter_mut().for_each(|m| *m /= n as f64);
        let mut sq = 0f64;
        for r in rows.chunks_exact_mut(dim) {
            for (x, m) in r[from..to].iter_mut().zip(&mean) {
                *x -= *m as f32;
                sq += (*x as f64) * (*x as f64);
            }
        }
        let rms = (sq / n as f64).sqrt();
        let scale = if rms > 1e-9 { weight as f64 / rms } else { 0.0 };
        for r in rows.chunks_exact_mut(dim) {
            r[from..to].iter_mut().for_each(|x| *x = (*x as f64 * scale) as f32);
        }
    }
}

/// Settings of the clusterer (defaults: the paper's values).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClusterConfig {
    /// Number of clusters (the paper: 20).
    pub k: usize,
    /// Representatives closer than this are pruned, metres (the paper: 0.08).
    pub min_distance_m: f64,
    pub max_iterations: usize,
    /// At most this many masked pixels are clustered; larger masks are subsampled with a
    /// fixed stride in raster order (deterministic). 0 = all pixels.
    pub max_pixels: usize,
    /// Label font scale on the annotated image; 0 = from the image height (1 per 240 rows).
    pub label_scale: u32,
    /// How the keypoint numbers are laid out (`placed`: none covers another or a keypoint).
    pub labels: LabelLayout,
}

impl Default for ClusterConfig {
    fn default() -> Self {
        ClusterConfig {
            k: 20,
            min_distance_m: 0.08,
            max_iterations: 50,
            max_pixels: 20_000,
            label_scale: 0,
            labels: LabelLayout::Placed,
        }
    }
}

impl Validate for ClusterConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        if self.k == 0 {
            return Err(ConfigError::at("k", "must be >= 1, got 0"));
        }
        non_negative("min_distance_m", self.min_distance_m)?;
        if self.max_iterations == 0 {
            return Err(ConfigError::at("max_iterations", "must be >= 1, got 0"));
        }
        Ok(())
    }
}

/// The clusterer's result: the message and the annotated image.
#[derive(Debug, Clone)]
pub struct KeypointResult {
    pub keypoints: Keypoints,
    pub annotated: Canvas,
}

/// Proposes keypoints on the masked object.
pub fn cluster_keypoints(
    frame: &FeatureFrame<'_>,
    mask: &MaskView<'_>,
    features: &dyn FeatureExtractor,
    config: &ClusterConfig,
    seed: u64,
) -> Result<KeypointResult, ProjectionError> {
    config.validate()?;
    let cam = frame.camera;
    if !cam.is_valid() {
        return Err(ProjectionError::InvalidCamera(format!(
            "fx {} fy {} cx {} cy {} size {}x{}",
            cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height
        )));
    }
    for (what, w, h) in [
        ("the RGB image", frame.rgb.width, frame.rgb.height),
        ("the depth image", frame.depth.width, frame.depth.height),
        ("the mask", mask.width, mask.height),
    ] {
        if (w, h) != (cam.width, cam.height) {
            return Err(ProjectionError::SizeMismatch {
                what,
                got_width: w,
                got_height: h,
                want_width: cam.width,
                want_height: cam.height,
            });
        }
    }
    let width = mask.width as usize;
    let mut masked = 0u32;
    let mut valid: Vec<[u32; 2]> = Vec::new();
    for (i, &m) in mask.data.iter().enumerate() {
        if m != 0 {
            masked += 1;
            let (u, v) = ((i % width) as u32, (i / width) as u32);
            if cam.depth_is_valid(frame.depth.at(i)) {
                valid.push([u, v]);
            }
        }
    }
    if masked == 0 {
        return Err(ProjectionError::EmptyMask);
    }
    if valid.is_empty() {
        return Err(ProjectionError::NoValidDepth { masked });
    }
    let invalid = masked - valid.len() as u32;
    let pixels: Vec<[u32; 2]> = if config.max_pixels > 0 && valid.len() > config.max_pixels {
        let stride = valid.len().div_ceil(config.max_pixels);
        valid.iter().step_by(stride).copied().collect()
    } else {
        valid
    };

    let dim = features.dim();
    let mut feats = Vec::with_capacity(pixels.len() * dim);
    features.extract(frame, &pixels, &mut feats)?;
    if dim == 0 || feats.len() != pixels.len() * dim {
        return Err(ProjectionError::Features {
            backend: features.name().into(),
            reason: format!("returned {} values for {} pixels of dimension {dim}", feats.len(), pixels.len()),
        });
    }
    if let Some(bad) = feats.iter().find(|x| !x.is_finite()) {
        return Err(ProjectionError::Features {
            backend: features.name().into(),
            reason: format!("non-finite feature value {bad}"),
        });
    }
    for row in feats.chunks_exact_mut(dim) {
        let n = row.iter().map(|x| x * x).sum::<f32>().sqrt();
        if n > 1e-12 {
            row.iter_mut().for_each(|x| *x /= n);
        }
    }
    let clustering = spherical_kmeans(&feats, dim, config.k, config.max_iterations, seed);

    // Representative of each cluster: the member most similar to the centre (lowest pixel
    // index on ties).
    let mut best: Vec<Option<(usize, f32)>> = vec![None; clustering.k];
    let mut sizes = vec![0u32; clustering.k];
    for (i, &c) in clustering.assignment.iter().enumerate() {
        let c = c as usize;
        sizes[c] += 1;
        let s: f32 = feats[i * dim..(i + 1) * dim]
            .iter()
            .zip(&clustering.centres[c * dim..(c + 1) * dim])
            .map(|(a, b)| a * b)
            .sum();
        if best[c].is_none_or(|(_, bs)| s > bs) {
            best[c] = Some((i, s));
        }
    }
    let world_from_camera = cam.world_from_camera();
    let mut reps: Vec<(u32, [u32; 2], [f64; 3])> = best
        .iter()
        .enumerate()
        .filter_map(|(c, b)| b.map(|(i, _)| (c, i)))
        .map(|(c, i)| {
            let [u, v] = pixels[i];
            let p = cam.back_project_pixel(u, v, frame.depth.get(u, v) as f64);
            (sizes[c], [u, v], world_from_camera.transform_point(p))
        })
        .collect();
    let clusters = reps.len() as u32;
    // Prune: the larger clusters keep their representative first.
    reps.sort_by(|a, b| b.0.cmp(&a.0).then(a.1[1].cmp(&b.1[1])).then(a.1[0].cmp(&b.1[0])));
    let mut kept: Vec<(u32, [u32; 2], [f64; 3])> = Vec::new();
    for r in reps {
        let far_enough = kept.iter().all(|k| {
            let d = ((k.2[0] - r.2[0]).powi(2) + (k.2[1] - r.2[1]).powi(2) + (k.2[2] - r.2[2]).powi(2)).sqrt();
            d >= config.min_distance_m
        });
        if far_enough {
            kept.push(r);
        }
    }
    let pruned = clusters - kept.len() as u32;
    kept.sort_by(|a, b| a.1[1].cmp(&b.1[1]).then(a.1[0].cmp(&b.1[0])));
    let keypoints: Vec<Keypoint> = kept
        .iter()
        .enumerate()
        .map(|(i, &(size, pixel, p))| Keypoint { index: i as u32, pixel, point_in_world: p, cluster_size: size })
        .collect();

    let annotated = annotate(frame, mask, &keypoints, config)?;
    Ok(KeypointResult {
        keypoints: Keypoints {
            keypoints,
            feature_backend: features.name().to_string(),
            clusters,
            pruned,
            pixels_clustered: pixels.len() as u32,
            pixels_invalid_depth: invalid,
        },
        annotated,
    })
}

/// The RGB image with the mask's outline and the numbered keypoints.
fn annotate(
    frame: &FeatureFrame<'_>,
    mask: &MaskView<'_>,
    keypoints: &[Keypoint],
    config: &ClusterConfig,
) -> Result<Canvas, ProjectionError> {
    let mut canvas = Canvas::from_image(&frame.rgb);
    let (w, h) = (mask.width, mask.height);
    let inside = |u: i64, v: i64| u >= 0 && v >= 0 && u < w as i64 && v < h as i64 && mask.get(u as u32, v as u32);
    for v in 0..h as i64 {
        for u in 0..w as i64 {
            if inside(u, v) && !(inside(u - 1, v) && inside(u + 1, v) && inside(u, v - 1) && inside(u, v + 1)) {
                canvas.blend(u, v, [0, 255, 255], 1.0);
            }
        }
    }
    let scale = if config.label_scale > 0 { config.label_scale } else { (h / 240).max(1) };
    let mark = 2.0 * scale as f64 + 1.0;
    let mut labels = Vec::with_capacity(keypoints.len());
    for k in keypoints {
        let (u, v) = (k.pixel[0] as f64 + 0.5, k.pixel[1] as f64 + 0.5);
        canvas.fill_disc(u, v, mark, [0, 0, 0], 1.0);
        canvas.fill_disc(u, v, 2.0 * scale as f64, [255, 40, 40], 1.0);
        // The number is wanted just above-right of the point, so the point itself stays visible.
        let spec = LabelSpec { text: k.index.to_string(), at: [u, v], scale, fill: WHITE, rim: None };
        let r = spec.radius();
        let at = [(u + r).clamp(r, (w as f64 - r).max(r)), (v - r).clamp(r, (h as f64 - r).max(r))];
        labels.push(Label {
            spec: LabelSpec { at, ..spec },
            referent: Some(Referent { at: [u, v], mark_radius: mark, may_cover: false }),
        });
    }
    let placed = place_labels(w, h, &labels, config.labels)?;
    draw_labels(&mut canvas, &placed)?;
    let report = check_labels(&canvas, &placed, &Legibility::default())?;
    if config.labels == LabelLayout::Placed {
        report.require_legible("keypoint image")?;
    }
    Ok(canvas)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::affordance_rgb::tests::test_camera;
    use dataflow_api::messages::sensor::{DepthImage, Image, Mask, PixelEncoding};

    /// A frame of [`test_camera`] looking at a flat wall 2 m away (optical z = 2) whose left
    /// half is red and right half blue, with a masked rectangle over both halves.
    pub(crate) fn wall_scene(mask_rect: Option<(u32, u32, u32, u32)>) -> (CameraInfo, Image, DepthImage, Mask) {
        let camera = test_camera();
        let (w, h) = (camera.width, camera.height);
        let mut rgb = Vec::with_capacity((w * h * 3) as usize);
        for _v in 0..h {
            for u in 0..w {
                rgb.extend(if u < w / 2 { [200, 30, 30] } else { [30, 30, 200] });
            }
        }
        let depth = DepthImage { width: w, height: h, data: vec![2.0; (w * h) as usize] };
        let mut data = vec![0u8; (w * h) as usize];
        if let Some((u0, v0, u1, v1)) = mask_rect {
            for v in v0..v1 {
                for u in u0..u1 {
                    data[(v * w + u) as usize] = 1;
                }
            }
        }
        (
            camera,
            Image { width: w, height: h, encoding: PixelEncoding::Rgb8, data: rgb },
            depth,
            Mask { width: w, height: h, data },
        )
    }

    fn mask_view(m: &Mask) -> MaskView<'_> {
        MaskView { width: m.width, height: m.height, pixel_count: m.pixel_count(), bbox: m.bbox(), data: &m.data }
    }

    fn run(
        camera: &CameraInfo,
        rgb: &Image,
        depth: &DepthImage,
        mask: &Mask,
        seed: u64,
    ) -> Result<KeypointResult, ProjectionError> {
        let frame = FeatureFrame { rgb: rgb.as_view(), depth: depth.as_view(), camera };
        cluster_keypoints(&frame, &mask_view(mask), &SensorFeatures::default(), &ClusterConfig::default(), seed)
    }

    #[test]
    fn keypoints_are_deterministic_spread_and_inside_the_mask() {
        let (camera, rgb, depth, mask) = wall_scene(Some((100, 60, 220, 180)));
        let a = run(&camera, &rgb, &depth, &mask, 11).unwrap();
        let b = run(&camera, &rgb, &depth, &mask, 11).unwrap();
        assert_eq!(a.keypoints, b.keypoints, "same seed, same keypoints");
        assert_eq!(a.annotated, b.annotated);
        let kp = &a.keypoints.keypoints;
        assert!(kp.len() >= 5 && kp.len() <= 20, "{} keypoints", kp.len());
        assert_eq!(a.keypoints.clusters, 20);
        assert_eq!(a.keypoints.pruned as usize + kp.len(), 20);
        for (i, k) in kp.iter().enumerate() {
            assert_eq!(k.index as usize, i);
            assert!(mask.get(k.pixel[0], k.pixel[1]), "keypoint {i} at {:?} is outside the mask", k.pixel);
            for other in &kp[i + 1..] {
                let d = (0..3).map(|j| (k.point_in_world[j] - other.point_in_world[j]).powi(2)).sum::<f64>().sqrt();
                assert!(d >= 0.08, "keypoints {} and {} are {d:.3} m apart", k.index, other.index);
            }
            // Back-projection: the wall is 2 m along the optical axis.
            let p_cam = camera.world_from_camera().inverse().transform_point(k.point_in_world);
            assert!((p_cam[2] - 2.0).abs() < 1e-9);
        }
        // Both colour halves get keypoints.
        assert!(kp.iter().any(|k| k.pixel[0] < 160) && kp.iter().any(|k| k.pixel[0] >= 160));
        let other_seed = run(&camera, &rgb, &depth, &mask, 12).unwrap();
        assert!(other_seed.keypoints.keypoints.iter().all(|k| mask.get(k.pixel[0], k.pixel[1])));
    }

    #[test]
    fn empty_masks_invalid_depth_and_mismatched_sizes_are_typed_errors() {
        let (camera, rgb, depth, mask) = wall_scene(None);
        assert_eq!(run(&camera, &rgb, &depth, &mask, 1).unwrap_err(), ProjectionError::EmptyMask);
        let (camera, rgb, mut depth, mask) = wall_scene(Some((10, 10, 20, 20)));
        depth.data.iter_mut().enumerate().for_each(|(i, d)| *d = if i % 2 == 0 { f32::NAN } else { 0.0 });
        assert_eq!(run(&camera, &rgb, &depth, &mask, 1).unwrap_err(), ProjectionError::NoValidDepth { masked: 100 });
        let small = Mask { width: 4, height: 4, data: vec![1; 16] };
        assert!(matches!(
            run(&camera, &rgb, &depth, &small, 1),
            Err(ProjectionError::SizeMismatch { what: "the mask", .. })
        ));
        // A one-pixel mask: one keypoint, no panic.
        let (camera, rgb, depth, mask) = wall_scene(Some((50, 50, 51, 51)));
        let one = run(&camera, &rgb, &depth, &mask, 1).unwrap();
        assert_eq!(one.keypoints.keypoints.len(), 1);
        assert_eq!(one.keypoints.keypoints[0].pixel, [50, 50]);
        let bad = ClusterConfig { k: 0, ..Default::default() };
        let frame = FeatureFrame { rgb: rgb.as_view(), depth: depth.as_view(), camera: &camera };
        assert!(matches!(
            cluster_keypoints(&frame, &mask_view(&mask), &SensorFeatures::default(), &bad, 1),
            Err(ProjectionError::InvalidConfig(_))
        ));
    }
}
