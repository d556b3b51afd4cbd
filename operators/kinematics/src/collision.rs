//! Collision checking of the arm with parry3d.
//!
//! **Shapes.** Every `<collision>` element of every link becomes one body: meshes (STL / DAE,
//! `package://` resolved) as the **convex hulls of their connected parts** (faces sharing a
//! vertex; a flat part, e.g. a lone quad, padded by 1 mm), boxes as cuboids,
//! cylinders as circumscribed 16-gon prisms, spheres as balls, capsules as capsules. Convex hulls
//! rather than capsules because the TIAGo collision meshes are already coarse convex-ish
//! shells (48-600 vertices): the hull is conservative (it contains the mesh) yet much tighter
//! than a capsule around e.g. the flat palm or the wrist, and GJK on it is fast.
//!
//! **Bodies.** Links are grouped by the chain frame they ride on ([`Anchor`]). *Arm links* ride
//! on chain joints `first_arm_joint..` (the arm, hand and fingers, fingers held at zero); the
//! others (base, torso column, torso lift with shoulders and neck, head) are the *robot body*.
//! Links under `excluded_subtrees` (default: the right arm, whose pose this validator does not
//! control) are left out. Arm links are checked against the scene, the robot body and the arm
//! links two or more frames away; pairs in the same or adjacent frames are skipped (they touch
//! by design), and so are pairs in contact at a default configuration (the zero pose and the
//! simulator's tucked home: there the conservative hulls of the tucked hand overlap the torso
//! hull; MoveIt's "default" rule) or in at least 95% of `acm_samples` random configurations
//! (MoveIt's "always in collision" rule). Pairs are per collision element, so disabling the
//! palm against the torso core leaves it checked against the shoulder shells and the base.
//!
//! **Scene.** Occupied occupancy-grid cells as boxes from the floor to `grid_obstacle_height_m`
//! (the grid carries no heights), minus discs around the targets (the hand must touch the
//! target part, which the grid marks occupied like any obstacle), plus object boxes when given.
//!
//! **Math boundary.** parry3d 0.31 is built on glam f32 (`glamx`); the kinematics is nalgebra
//! f64. [`to_parry_pose`] is the one conversion.

use dataflow_api::geometry::{Cell, GridFrame};
use nalgebra::Isometry3;
use parry3d::bounding_volume::{Aabb, BoundingVolume};
use parry3d::math::{Pose, Vec3};
use parry3d::query::intersection_test;
use parry3d::shape::{Ball, Capsule, ConvexPolyhedron, Cuboid, SharedShape, Shape};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::error::ModelError;
use crate::mesh;
use crate::model::{Anchor, RobotModel, origin_to_iso};

/// The one nalgebra (f64) -> parry/glam (f32) conversion.
pub fn to_parry_pose(iso: &Isometry3<f64>) -> Pose {
    let t = iso.translation.vector;
    let q = iso.rotation.coords; // x, y, z, w
    Pose::from_parts(
        Vec3::new(t.x as f32, t.y as f32, t.z as f32),
        parry3d::math::Rot3::from_xyzw(q[0] as f32, q[1] as f32, q[2] as f32, q[3] as f32).normalize(),
    )
}

/// Settings of the collision model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct CollisionConfig {
    /// Chain index of the first arm joint (0 is the torso lift).
    pub first_arm_joint: usize,
    /// Joints whose child subtrees are left out of the model.
    pub excluded_subtrees: Vec<String>,
    /// Links left out: the virtual `*_safety_box` planning volumes around the hands (the finger
    /// links are modelled themselves; the simulator drops these boxes too).
    pub excluded_links: Vec<String>,
    /// Configurations whose contacts are treated as touching by design (MoveIt's "default"
    /// rule): the URDF zero pose and the simulator's tucked home, where the conservative hulls
    /// of the tucked hand and forearm overlap the torso hull.
    pub default_configurations: Vec<Vec<f64>>,
    /// Link pairs never checked. Default: the wrist's tool link against `arm_left_5_link`,
    /// whose convex hull fills the wrist fork the tool link turns inside (the joint limits
    /// keep the real parts apart; the hull overlaps in about 1% of random poses, typically
    /// with arm_left_6_joint near a limit, as in door-opening arcs).
    pub disabled_pairs: Vec<(String, String)>,
    /// Random configurations used to find always-colliding pairs.
    pub acm_samples: u32,
    /// Fraction of samples at which a pair counts as always colliding.
    pub acm_always_fraction: f64,
    /// Seed of the sampling.
    pub acm_seed: u64,
}

impl Default for CollisionConfig {
    fn default() -> Self {
        CollisionConfig {
            first_arm_joint: 1,
            excluded_subtrees: vec!["arm_right_1_joint".into()],
            excluded_links: vec!["hand_left_safety_box".into(), "hand_right_safety_box".into()],
            default_configurations: vec![vec![0.0; 8], vec![0.15, 0.2, -1.17, -0.2, 1.94, -1.57, 1.37, 0.0]],
            disabled_pairs: vec![("arm_left_tool_link".into(), "arm_left_5_link".into())],
            acm_samples: 200,
            acm_always_fraction: 0.95,
            acm_seed: 7,
        }
    }
}

/// One collision element of a link (named `link#i` when the link has several).
#[derive(Debug, Clone)]
pub struct CollisionLink {
    pub name: String,
    pub anchor: Anchor,
    /// Anchor frame -> shape frame, and the shape.
    pub shapes: Vec<(Isometry3<f64>, SharedShape)>,
    pub is_arm: bool,
}

/// A box in the scene.
#[derive(Debug, Clone)]
pub struct SceneBox {
    pub name: String,
    pub world_from_box: Isometry3<f64>,
    pub half_extents: [f64; 3],
}

/// Occupied cells of a world-aligned grid as boxes `[0, height_m]`. Cell geometry comes from
/// `dataflow_api::geometry::GridFrame` (the one place for world <-> cell conversions).
#[derive(Debug, Clone)]
pub struct GridObstacles {
    pub frame: GridFrame,
    pub width: usize,
    pub height: usize,
    /// Row-major (rows in increasing y), true = obstacle.
    pub occupied: Vec<bool>,
    pub height_m: f64,
}

impl GridObstacles {
    /// From an occupancy grid: cells == 100 (and 255 if `unknown_is_obstacle`) are obstacles,
    /// except those whose centre lies within a disc of `keep_free` (centre xy, radius).
    pub fn from_grid(grid: &dataflow_api::messages::sensor::OccupancyGrid, height_m: f64, unknown_is_obstacle: bool, keep_free: &[([f64; 2], f64)]) -> Result<GridObstacles, String> {
        let frame = GridFrame::of(grid);
        let (w, h) = (grid.width as usize, grid.height as usize);
        if grid.cells.len() != frame.len() {
            return Err(format!("occupancy grid has {} cells for {w}x{h}", grid.cells.len()));
        }
        if !frame.is_valid() {
            return Err("occupancy grid resolution/origin not finite and positive".into());
        }
        if !(height_m.is_finite() && height_m > 0.0) {
            return Err(format!("obstacle height {height_m} must be finite and > 0"));
        }
        let mut occupied = Vec::with_capacity(w * h);
        for row in 0..h {
            for col in 0..w {
                let c = grid.cells[row * w + col];
                let mut occ = c == dataflow_api::messages::sensor::CELL_OCCUPIED || (unknown_is_obstacle && c == dataflow_api::messages::sensor::CELL_UNKNOWN);
                if occ {
                    let [x, y] = frame.cell_center(Cell { col: col as u32, row: row as u32 });
                    if keep_free.iter().any(|(p, r)| (x - p[0]).hypot(y - p[1]) <= *r) {
                        occ = false;
                    }
                }
                occupied.push(occ);
            }
        }
        Ok(GridObstacles { frame, width: w, height: h, occupied, height_m })
    }
}

/// What the arm is checked against.
#[derive(Debug, Clone, Default)]
pub struct Scene {
    pub grid: Option<GridObstacles>,
    pub boxes: Vec<SceneBox>,
}

/// A collision found.
#[derive(Debug, Clone, PartialEq)]
pub struct Contact {
    /// The arm link.
    pub link: String,
    /// What it hits: a robot link name, `grid cell (col, row)` or `object NAME`.
    pub other: String,
    pub self_collision: bool,
}

/// The collision model of the robot.
#[derive(Debug, Clone)]
pub struct CollisionModel {
    pub links: Vec<CollisionLink>,
    /// Index pairs (arm link, other link) that are checked.
    pub pairs: Vec<(usize, usize)>,
    /// Pairs disabled as always colliding, by name (for the docs and the report).
    pub always_colliding: Vec<(String, String)>,
    /// Anchor frame index: 0 = base, k + 1 = chain joint k.
    arm_links: Vec<usize>,
    // scratch
    poses: Vec<Vec<Pose>>,
    aabbs: Vec<Vec<Aabb>>,
    link_aabb: Vec<Aabb>,
    /// Shape-local AABBs (transformed per check: much cheaper than a hull's exact AABB).
    local_aabbs: Vec<Vec<Aabb>>,
    /// Per anchor frame: the AABB of all its links (a first, coarse filter).
    anchor_aabb: Vec<Aabb>,
    anchor_of: Vec<usize>,
}

fn anchor_index(a: Anchor) -> usize {
    match a {
        Anchor::Base => 0,
        Anchor::Joint(k) => k + 1,
    }
}

/// Half-size of the cube added around each vertex of a flat mesh part (a single quad or
/// triangle, which has no 3-D hull): the part is kept, 1 mm thicker than it is.
const FLAT_PART_PAD_M: f32 = 0.001;

/// The convex hull of one mesh part; a flat part is padded by [`FLAT_PART_PAD_M`].
fn part_hull(pts: &[Vec3]) -> Option<ConvexPolyhedron> {
    ConvexPolyhedron::from_convex_hull(pts).or_else(|| {
        let d = FLAT_PART_PAD_M;
        let padded: Vec<Vec3> = pts.iter().flat_map(|p| (0..8).map(move |k| *p + Vec3::new(if k & 1 == 0 { -d } else { d }, if k & 2 == 0 { -d } else { d }, if k & 4 == 0 { -d } else { d }))).collect();
        ConvexPolyhedron::from_convex_hull(&padded)
    })
}

/// The shapes of one collision element: one, or for a mesh one convex hull per connected part.
fn geometry_shapes(g: &urdf_rs::Geometry, link: &str, model: &RobotModel) -> Result<Vec<SharedShape>, ModelError> {
    let bad = |uri: &str, reason: String| ModelError::Mesh { link: link.to_string(), uri: uri.to_string(), reason };
    Ok(vec![match g {
        urdf_rs::Geometry::Box { size } => SharedShape::new(Cuboid::new(Vec3::new(size[0] as f32 / 2.0, size[1] as f32 / 2.0, size[2] as f32 / 2.0))),
        urdf_rs::Geometry::Sphere { radius } => SharedShape::new(Ball::new(*radius as f32)),
        urdf_rs::Geometry::Capsule { radius, length } => SharedShape::new(Capsule::new_z(*length as f32 / 2.0, *radius as f32)),
        urdf_rs::Geometry::Cylinder { radius, length } => {
            // Circumscribed prism: contains the cylinder.
            let n = 16;
            let r = *radius / (std::f64::consts::PI / n as f64).cos();
            let mut pts = Vec::with_capacity(2 * n);
            for i in 0..n {
                let a = 2.0 * std::f64::consts::PI * i as f64 / n as f64;
                for z in [-length / 2.0, length / 2.0] {
                    pts.push(Vec3::new((r * a.cos()) as f32, (r * a.sin()) as f32, z as f32));
                }
            }
            SharedShape::new(ConvexPolyhedron::from_convex_hull(&pts).ok_or_else(|| bad("cylinder", "degenerate cylinder".into()))?)
        }
        urdf_rs::Geometry::Mesh { filename, scale } => {
            let path = mesh::resolve_uri(filename, &model.urdf_path).map_err(|e| bad(filename, e))?;
            let s = scale.as_ref().map(|s| [s[0], s[1], s[2]]).unwrap_or([1.0; 3]);
            let parts = mesh::read_parts(&path).map_err(|e| bad(filename, e))?;
            let mut shapes = Vec::with_capacity(parts.len());
            for (i, part) in parts.iter().enumerate() {
                let pts: Vec<Vec3> = part.iter().map(|v| Vec3::new((v[0] * s[0]) as f32, (v[1] * s[1]) as f32, (v[2] * s[2]) as f32)).collect();
                let hull = part_hull(&pts).ok_or_else(|| bad(filename, format!("convex hull of part {i} ({} vertices) failed (degenerate)", pts.len())))?;
                shapes.push(SharedShape::new(hull));
            }
            return Ok(shapes);
        }
    }])
}

impl CollisionModel {
    /// Builds the model from the URDF's collision elements.
    pub fn build(model: &RobotModel, config: &CollisionConfig) -> Result<CollisionModel, ModelError> {
        // Links under excluded subtrees.
        let mut excluded: Vec<String> = Vec::new();
        for j in &config.excluded_subtrees {
            let joint = model.urdf.joints.iter().find(|x| &x.name == j).ok_or_else(|| ModelError::MissingJoint { joint: j.clone(), path: model.urdf_path.clone() })?;
            excluded.push(joint.child.link.clone());
        }
        let is_excluded = |name: &str| -> bool {
            let mut cur = Some(name.to_string());
            while let Some(n) = cur {
                if excluded.contains(&n) {
                    return true;
                }
                cur = model.links.iter().find(|l| l.name == n).and_then(|l| l.parent.clone());
            }
            false
        };
        let mut links = Vec::new();
        for placed in &model.links {
            let Some(ul) = model.urdf.links.iter().find(|l| l.name == placed.name) else { continue };
            if ul.collision.is_empty() || is_excluded(&placed.name) || config.excluded_links.contains(&placed.name) {
                continue;
            }
            let is_arm = matches!(placed.anchor, Anchor::Joint(k) if k >= config.first_arm_joint);
            // One entry per collision element, so that always-colliding pairs are disabled per
            // element (the torso's shoulder shell, not the whole torso).
            for (i, c) in ul.collision.iter().enumerate() {
                let anchor_from_shape = placed.anchor_from_link * origin_to_iso(&c.origin);
                let shapes = geometry_shapes(&c.geometry, &placed.name, model)?.into_iter().map(|shape| (anchor_from_shape, shape)).collect();
                let name = if ul.collision.len() > 1 { format!("{}#{i}", placed.name) } else { placed.name.clone() };
                links.push(CollisionLink { name, anchor: placed.anchor, shapes, is_arm });
            }
        }
        let arm_links: Vec<usize> = (0..links.len()).filter(|&i| links[i].is_arm).collect();
        let mut candidate_pairs = Vec::new();
        for &a in &arm_links {
            for b in 0..links.len() {
                let (ia, ib) = (anchor_index(links[a].anchor), anchor_index(links[b].anchor));
                // Same or adjacent frames touch by design; arm-arm pairs once (a on the higher frame).
                if a == b || ia.abs_diff(ib) <= 1 || (links[b].is_arm && ib > ia) {
                    continue;
                }
                let base = |n: &str| n.split('#').next().unwrap_or("").to_string();
                let (na, nb) = (base(&links[a].name), base(&links[b].name));
                if config.disabled_pairs.iter().any(|(x, y)| (x == &na && y == &nb) || (x == &nb && y == &na)) {
                    continue;
                }
                candidate_pairs.push((a, b));
            }
        }
        let n = links.len();
        let mut cm = CollisionModel {
            poses: links.iter().map(|l| vec![Pose::IDENTITY; l.shapes.len()]).collect(),
            aabbs: links.iter().map(|l| vec![Aabb::new_invalid(); l.shapes.len()]).collect(),
            link_aabb: vec![Aabb::new_invalid(); n],
            local_aabbs: links.iter().map(|l| l.shapes.iter().map(|(_, sh)| sh.compute_local_aabb()).collect()).collect(),
            anchor_aabb: vec![Aabb::new_invalid(); model.dof() + 1],
            anchor_of: links.iter().map(|l| anchor_index(l.anchor)).collect(),
            links,
            pairs: candidate_pairs.clone(),
            always_colliding: Vec::new(),
            arm_links,
        };
        // Pairs colliding at a default configuration (MoveIt's "default" rule) or almost always.
        let mut frames = vec![Isometry3::identity(); model.dof()];
        let mut at_zero = vec![false; candidate_pairs.len()];
        for q in &config.default_configurations {
            if q.len() != model.dof() || !model.within_limits(q, 1e-9) {
                return Err(ModelError::BadJoint { joint: "default_configurations".into(), reason: format!("{q:?} is not {} values within the joint limits", model.dof()) });
            }
            model.chain_frames(q, &mut frames);
            cm.place(&frames, &Isometry3::identity());
            for (i, &(a, b)) in candidate_pairs.iter().enumerate() {
                at_zero[i] |= cm.pair_intersects(a, b);
            }
        }
        let mut rng = StdRng::seed_from_u64(config.acm_seed);
        let mut hits = vec![0u32; candidate_pairs.len()];
        for _ in 0..config.acm_samples {
            let q: Vec<f64> = model.joints.iter().map(|j| rng.random_range(j.lower..=j.upper)).collect();
            model.chain_frames(&q, &mut frames);
            cm.place(&frames, &Isometry3::identity());
            for (i, &(a, b)) in candidate_pairs.iter().enumerate() {
                if cm.pair_intersects(a, b) {
                    hits[i] += 1;
                }
            }
        }
        let limit = (config.acm_always_fraction * config.acm_samples as f64).ceil() as u32;
        let mut pairs = Vec::new();
        for (i, &(a, b)) in candidate_pairs.iter().enumerate() {
            if at_zero[i] || (config.acm_samples > 0 && hits[i] >= limit) {
                cm.always_colliding.push((cm.links[a].name.clone(), cm.links[b].name.clone()));
            } else {
                pairs.push((a, b));
            }
        }
        cm.pairs = pairs;
        Ok(cm)
    }

    /// Computes world poses and AABBs of every shape.
    fn place(&mut self, base_from_frame: &[Isometry3<f64>], world_from_base: &Isometry3<f64>) {
        for a in self.anchor_aabb.iter_mut() {
            *a = Aabb::new_invalid();
        }
        for (li, l) in self.links.iter().enumerate() {
            let world_from_anchor = match l.anchor {
                Anchor::Base => *world_from_base,
                Anchor::Joint(k) => world_from_base * base_from_frame[k],
            };
            let mut acc = Aabb::new_invalid();
            for (si, (anchor_from_shape, _)) in l.shapes.iter().enumerate() {
                let pose = to_parry_pose(&(world_from_anchor * anchor_from_shape));
                let aabb = self.local_aabbs[li][si].transform_by(&pose);
                acc.merge(&aabb);
                self.poses[li][si] = pose;
                self.aabbs[li][si] = aabb;
            }
            self.link_aabb[li] = acc;
            self.anchor_aabb[self.anchor_of[li]].merge(&acc);
        }
    }

    fn pair_intersects(&self, a: usize, b: usize) -> bool {
        if !self.anchor_aabb[self.anchor_of[a]].intersects(&self.anchor_aabb[self.anchor_of[b]]) || !self.link_aabb[a].intersects(&self.link_aabb[b]) {
            return false;
        }
        for (sa, (_, shape_a)) in self.links[a].shapes.iter().enumerate() {
            for (sb, (_, shape_b)) in self.links[b].shapes.iter().enumerate() {
                if self.aabbs[a][sa].intersects(&self.aabbs[b][sb])
                    && intersection_test(&self.poses[a][sa], shape_a.as_ref(), &self.poses[b][sb], shape_b.as_ref()).is_ok_and(|r| r.intersecting)
                {
                    return true;
                }
            }
        }
        false
    }

    fn link_hits(&self, a: usize, pose: &Pose, shape: &dyn Shape, aabb: &Aabb) -> bool {
        if !self.anchor_aabb[self.anchor_of[a]].intersects(aabb) || !self.link_aabb[a].intersects(aabb) {
            return false;
        }
        self.links[a].shapes.iter().enumerate().any(|(sa, (_, s))| {
            self.aabbs[a][sa].intersects(aabb) && intersection_test(&self.poses[a][sa], s.as_ref(), pose, shape).is_ok_and(|r| r.intersecting)
        })
    }

    /// Checks joint vector `q` with the base at `world_from_base`. Returns the first contact:
    /// scene objects, then grid cells, then self-collision.
    /// Every contact (for diagnostics), self-collision pairs only, `q` at the base frame.
    pub fn self_contacts(&mut self, model: &RobotModel, q: &[f64]) -> Vec<(String, String)> {
        let mut frames = vec![Isometry3::identity(); model.dof()];
        model.chain_frames(q, &mut frames);
        self.place(&frames, &Isometry3::identity());
        self.pairs.iter().filter(|&&(a, b)| self.pair_intersects(a, b)).map(|&(a, b)| (self.links[a].name.clone(), self.links[b].name.clone())).collect()
    }

    pub fn check(&mut self, model: &RobotModel, q: &[f64], world_from_base: &Isometry3<f64>, scene: &Scene) -> Option<Contact> {
        let mut frames = [Isometry3::identity(); 16];
        let frames = &mut frames[..model.dof()];
        model.chain_frames(q, frames);
        self.place(frames, world_from_base);
        for b in &scene.boxes {
            let shape = Cuboid::new(Vec3::new(b.half_extents[0] as f32, b.half_extents[1] as f32, b.half_extents[2] as f32));
            let pose = to_parry_pose(&b.world_from_box);
            let aabb = shape.compute_aabb(&pose);
            for &a in &self.arm_links {
                if self.link_hits(a, &pose, &shape, &aabb) {
                    return Some(Contact { link: self.links[a].name.clone(), other: format!("object {}", b.name), self_collision: false });
                }
            }
        }
        if let Some(g) = &scene.grid {
            let res = g.frame.resolution;
            let cell = Cuboid::new(Vec3::new(res as f32 / 2.0, res as f32 / 2.0, g.height_m as f32 / 2.0));
            // Inclusive cell range under an AABB, None when it misses the grid or is above the boxes.
            let range = |bb: &Aabb| -> Option<(usize, usize, usize, usize)> {
                if bb.mins.z as f64 > g.height_m || g.width == 0 || g.height == 0 {
                    return None;
                }
                let (c0, r0) = g.frame.cell_coords(bb.mins.x as f64, bb.mins.y as f64);
                let (c1, r1) = g.frame.cell_coords(bb.maxs.x as f64, bb.maxs.y as f64);
                if c1 < 0 || r1 < 0 || c0 >= g.width as i64 || r0 >= g.height as i64 {
                    return None;
                }
                Some((c0.max(0) as usize, r0.max(0) as usize, (c1 as usize).min(g.width - 1), (r1 as usize).min(g.height - 1)))
            };
            let any_occupied = |(c0, r0, c1, r1): (usize, usize, usize, usize)| (r0..=r1).any(|row| g.occupied[row * g.width + c0..=row * g.width + c1].iter().any(|&o| o));
            let mut anchor_clear = vec![false; self.anchor_aabb.len()];
            for (i, bb) in self.anchor_aabb.iter().enumerate() {
                anchor_clear[i] = range(bb).is_none_or(|r| !any_occupied(r));
            }
            for &a in &self.arm_links {
                if anchor_clear[self.anchor_of[a]] {
                    continue;
                }
                let Some((c0, r0, c1, r1)) = range(&self.link_aabb[a]) else { continue };
                for row in r0..=r1 {
                    for col in c0..=c1 {
                        if !g.occupied[row * g.width + col] {
                            continue;
                        }
                        let [x, y] = g.frame.cell_center(Cell { col: col as u32, row: row as u32 });
                        let pose = to_parry_pose(&Isometry3::translation(x, y, g.height_m / 2.0));
                        let aabb = cell.compute_aabb(&pose);
                        if self.link_hits(a, &pose, &cell, &aabb) {
                            return Some(Contact { link: self.links[a].name.clone(), other: format!("grid cell ({col}, {row})"), self_collision: false });
                        }
                    }
                }
            }
        }
        for &(a, b) in &self.pairs {
            if self.pair_intersects(a, b) {
                return Some(Contact { link: self.links[a].name.clone(), other: self.links[b].name.clone(), self_collision: true });
            }
        }
        None
    }
}
