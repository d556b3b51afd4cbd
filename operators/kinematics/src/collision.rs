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
//! on chain joints `first_arm_joint..` (the arm and hand; the fingers are left out by default, as the simulator builds none); the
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
//! **World.** [`crate::scene::World`]: the obstacle map's columns at their heights, the task's
//! objects modelled exactly, the held object; [`CollisionModel::check_world`] tests the arm
//! (and the held object) against it with the judge's margin, then the robot against itself.
//!
//! **Math boundary.** parry3d 0.31 is built on glam f32 (`glamx`); the kinematics is nalgebra
//! f64. [`to_parry_pose`] is the one conversion.

use dataflow_api::ConfigError;
use dataflow_api::rng::SplitMix64;
use nalgebra::Isometry3;
use parry3d::bounding_volume::{Aabb, BoundingVolume};
use parry3d::math::{Pose, Vec3};
use parry3d::query::intersection_test;
use parry3d::shape::{Ball, Capsule, ConvexPolyhedron, Cuboid, Shape, SharedShape};
use serde::{Deserialize, Serialize};

use crate::error::ModelError;
use crate::mesh;
use crate::model::{Anchor, RobotModel, origin_to_iso};
use crate::scene::{self, Situation, Sizing, World};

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
    /// Links left out by name prefix. Default: the Hey5 fingers, which the simulator does not
    /// build (`sim_bridge/robot.py` strips them: grasping is an attachment there), so a finger
    /// touching something is no contact for the judge; modelled, they refused motions the
    /// simulator executes (a finger of the open hand past a cabinet handle on the way to it).
    pub excluded_link_prefixes: Vec<String>,
    /// Configurations whose contacts are treated as touching by design (MoveIt's "default"
    /// rule): the URDF zero pose and the simulator's tucked home, where the conservative hulls
    /// of the tucked hand and forearm overlap the torso hull.
    pub default_configurations: Vec<Vec<f64>>,
    /// Link pairs never checked. Default: the wrist's tool link against `arm_left_5_link`,
    /// whose convex hull fills the wrist fork the tool link turns inside (the joint limits
    /// keep the real parts apart; the hull overlaps in about 1% of random poses, typically
    /// with arm_left_6_joint near a limit, as in door-opening arcs).
    pub disabled_pairs: Vec<(String, String)>,
    /// Links that may touch the object being grasped, held or just released (the judge's
    /// `HAND_LINK_PATTERN` in `sim_bridge/robot.py`): exact names, or prefixes ending in `_`.
    pub hand_links: Vec<String>,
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
            excluded_link_prefixes: ["thumb", "index", "mrl", "middle", "ring", "little"]
                .iter()
                .flat_map(|f| [format!("hand_left_{f}"), format!("hand_right_{f}")])
                .collect(),
            default_configurations: vec![vec![0.0; 8], vec![0.15, 0.2, -1.17, -0.2, 1.94, -1.57, 1.37, 0.0]],
            disabled_pairs: vec![("arm_left_tool_link".into(), "arm_left_5_link".into())],
            hand_links: vec![
                "arm_left_7_link".into(),
                "arm_left_tool_link".into(),
                "wrist_left_".into(),
                "hand_left_".into(),
            ],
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
    /// A hand link (see [`CollisionConfig::hand_links`]).
    pub is_hand: bool,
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

/// How far a convex shape at `pose` reaches horizontally from the vertical through (x, y):
/// its support points in 16 horizontal directions (within 2 % of the exact reach).
pub fn horizontal_reach(shape: &dyn Shape, pose: &Pose, x: f64, y: f64) -> f64 {
    let Some(support) = shape.as_support_map() else {
        let b = shape.compute_aabb(pose);
        let dx = (b.mins.x as f64 - x).abs().max((b.maxs.x as f64 - x).abs());
        let dy = (b.mins.y as f64 - y).abs().max((b.maxs.y as f64 - y).abs());
        return dx.hypot(dy);
    };
    (0..16)
        .map(|k| {
            let a = k as f32 * std::f32::consts::TAU / 16.0;
            let d = Vec3::new(a.cos(), a.sin(), 0.0);
            let p = support.support_point(pose, d);
            (p.x as f64 - x) * d.x as f64 + (p.y as f64 - y) * d.y as f64
        })
        .fold(0.0, f64::max)
}

/// Half-size of the cube added around each vertex of a flat mesh part (a single quad or
/// triangle, which has no 3-D hull): the part is kept, 1 mm thicker than it is.
const FLAT_PART_PAD_M: f32 = 0.001;

/// The convex hull of one mesh part; a flat part is padded by [`FLAT_PART_PAD_M`].
fn part_hull(pts: &[Vec3]) -> Option<ConvexPolyhedron> {
    ConvexPolyhedron::from_convex_hull(pts).or_else(|| {
        let d = FLAT_PART_PAD_M;
        let padded: Vec<Vec3> = pts
            .iter()
            .flat_map(|p| {
                (0..8).map(move |k| {
                    *p + Vec3::new(
                        if k & 1 == 0 { -d } else { d },
                        if k & 2 == 0 { -d } else { d },
                        if k & 4 == 0 { -d } else { d },
                    )
                })
            })
            .collect();
        ConvexPolyhedron::from_convex_hull(&padded)
    })
}

/// The shapes of one collision element: one, or for a mesh one convex hull per connected part.
fn geometry_shapes(g: &urdf_rs::Geometry, link: &str, model: &RobotModel) -> Result<Vec<SharedShape>, ModelError> {
    let bad = |uri: &str, reason: String| ModelError::Mesh { link: link.to_string(), uri: uri.to_string(), reason };
    Ok(vec![match g {
        urdf_rs::Geometry::Box { size } => {
            SharedShape::new(Cuboid::new(Vec3::new(size[0] as f32 / 2.0, size[1] as f32 / 2.0, size[2] as f32 / 2.0)))
        }
        urdf_rs::Geometry::Sphere { radius } => SharedShape::new(Ball::new(*radius as f32)),
        urdf_rs::Geometry::Capsule { radius, length } => {
            SharedShape::new(Capsule::new_z(*length as f32 / 2.0, *radius as f32))
        }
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
            SharedShape::new(
                ConvexPolyhedron::from_convex_hull(&pts)
                    .ok_or_else(|| bad("cylinder", "degenerate cylinder".into()))?,
            )
        }
        urdf_rs::Geometry::Mesh { filename, scale } => {
            let path = mesh::resolve_uri(filename, &model.urdf_path).map_err(|e| bad(filename, e))?;
            let s = scale.as_ref().map(|s| [s[0], s[1], s[2]]).unwrap_or([1.0; 3]);
            let parts = mesh::read_parts(&path).map_err(|e| bad(filename, e))?;
            let mut shapes = Vec::with_capacity(parts.len());
            for (i, part) in parts.iter().enumerate() {
                let pts: Vec<Vec3> = part
                    .iter()
                    .map(|v| Vec3::new((v[0] * s[0]) as f32, (v[1] * s[1]) as f32, (v[2] * s[2]) as f32))
                    .collect();
                let hull = part_hull(&pts).ok_or_else(|| {
                    bad(filename, format!("convex hull of part {i} ({} vertices) failed (degenerate)", pts.len()))
                })?;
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
        for (i, j) in config.excluded_subtrees.iter().enumerate() {
            let joint = model.urdf.joints.iter().find(|x| &x.name == j).ok_or_else(|| {
                ConfigError::at(
                    format!("excluded_subtrees[{i}]"),
                    format!("joint `{j}` is not in the URDF {}", model.urdf_path.display()),
                )
            })?;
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
            let by_prefix = config.excluded_link_prefixes.iter().any(|p| placed.name.starts_with(p.as_str()));
            if ul.collision.is_empty()
                || is_excluded(&placed.name)
                || config.excluded_links.contains(&placed.name)
                || by_prefix
            {
                continue;
            }
            let is_arm = matches!(placed.anchor, Anchor::Joint(k) if k >= config.first_arm_joint);
            // One entry per collision element, so that always-colliding pairs are disabled per
            // element (the torso's shoulder shell, not the whole torso).
            for (i, c) in ul.collision.iter().enumerate() {
                let anchor_from_shape = placed.anchor_from_link * origin_to_iso(&c.origin);
                let shapes = geometry_shapes(&c.geometry, &placed.name, model)?
                    .into_iter()
                    .map(|shape| (anchor_from_shape, shape))
                    .collect();
                let name = if ul.collision.len() > 1 { format!("{}#{i}", placed.name) } else { placed.name.clone() };
                let is_hand = is_arm
                    && config.hand_links.iter().any(|h| {
                        if h.ends_with('_') { placed.name.starts_with(h.as_str()) } else { placed.name == *h }
                    });
                links.push(CollisionLink { name, anchor: placed.anchor, shapes, is_arm, is_hand });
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
            local_aabbs: links
                .iter()
                .map(|l| l.shapes.iter().map(|(_, sh)| sh.compute_local_aabb()).collect())
                .collect(),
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
        for (i, q) in config.default_configurations.iter().enumerate() {
            if q.len() != model.dof() || !model.within_limits(q, 1e-9) {
                return Err(ConfigError::at(
                    format!("default_configurations[{i}]"),
                    format!("{q:?} is not {} values within the joint limits", model.dof()),
                )
                .into());
            }
            model.chain_frames(q, &mut frames);
            cm.place(&frames, &Isometry3::identity());
            for (i, &(a, b)) in candidate_pairs.iter().enumerate() {
                at_zero[i] |= cm.pair_intersects(a, b);
            }
        }
        let mut rng = SplitMix64::new(config.acm_seed);
        let mut hits = vec![0u32; candidate_pairs.len()];
        for _ in 0..config.acm_samples {
            let q: Vec<f64> = model.joints.iter().map(|j| rng.range(j.lower, j.upper)).collect();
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
        if !self.anchor_aabb[self.anchor_of[a]].intersects(&self.anchor_aabb[self.anchor_of[b]])
            || !self.link_aabb[a].intersects(&self.link_aabb[b])
        {
            return false;
        }
        for (sa, (_, shape_a)) in self.links[a].shapes.iter().enumerate() {
            for (sb, (_, shape_b)) in self.links[b].shapes.iter().enumerate() {
                if self.aabbs[a][sa].intersects(&self.aabbs[b][sb])
                    && intersection_test(&self.poses[a][sa], shape_a.as_ref(), &self.poses[b][sb], shape_b.as_ref())
                        .is_ok_and(|r| r.intersecting)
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
            self.aabbs[a][sa].intersects(aabb)
                && intersection_test(&self.poses[a][sa], s.as_ref(), pose, shape).is_ok_and(|r| r.intersecting)
        })
    }

    /// Checks joint vector `q` with the base at `world_from_base`. Returns the first contact:
    /// scene objects, then grid cells, then self-collision.
    /// Every contact (for diagnostics), self-collision pairs only, `q` at the base frame.
    pub fn self_contacts(&mut self, model: &RobotModel, q: &[f64]) -> Vec<(String, String)> {
        let mut frames = vec![Isometry3::identity(); model.dof()];
        model.chain_frames(q, &mut frames);
        self.place(&frames, &Isometry3::identity());
        self.pairs
            .iter()
            .filter(|&&(a, b)| self.pair_intersects(a, b))
            .map(|&(a, b)| (self.links[a].name.clone(), self.links[b].name.clone()))
            .collect()
    }

    /// How far the arm (its links' shapes) reaches out horizontally from the base's vertical
    /// axis at `q`, metres (the shapes' support points in 16 horizontal directions).
    pub fn arm_reach(&mut self, model: &RobotModel, q: &[f64], world_from_base: &Isometry3<f64>) -> f64 {
        let mut frames = [Isometry3::identity(); 16];
        let frames = &mut frames[..model.dof()];
        model.chain_frames(q, frames);
        self.place(frames, world_from_base);
        let c = world_from_base.translation.vector;
        let mut reach = 0.0f64;
        for &a in &self.arm_links {
            for (si, (_, shape)) in self.links[a].shapes.iter().enumerate() {
                reach = reach.max(horizontal_reach(shape.as_ref(), &self.poses[a][si], c.x, c.y));
            }
        }
        reach
    }

    /// Checks joint vector `q` with the base at `world_from_base` against `world` in
    /// `situation` (`tool` = `world_from_tool` at `q`, which moves the held object and a held
    /// door), and against itself when `self_collision`. Returns the first contact: the arm
    /// against the map's columns, then against the objects, the held object against both, then
    /// the robot against itself.
    #[allow(clippy::too_many_arguments)] // the configuration, where it stands, and what it may touch
    pub fn check_world(
        &mut self,
        model: &RobotModel,
        q: &[f64],
        world_from_base: &Isometry3<f64>,
        tool: &Isometry3<f64>,
        world: &World,
        situation: &Situation,
        self_collision: bool,
    ) -> Option<Contact> {
        let mut frames = [Isometry3::identity(); 16];
        let frames = &mut frames[..model.dof()];
        model.chain_frames(q, frames);
        self.place(frames, world_from_base);
        let tol = world.tolerance;
        if let Some(columns) = &world.columns {
            for &a in &self.arm_links {
                for i in scene::cells_under(columns, &self.link_aabb[a], tol, tol) {
                    let (cuboid, pose) = scene::column_solid(columns, i, tol, tol);
                    let aabb = cuboid.compute_aabb(&pose);
                    if self.link_hits(a, &pose, &cuboid, &aabb) {
                        let c = columns.frame.cell_at(i);
                        return Some(Contact {
                            link: self.links[a].name.clone(),
                            other: format!("grid cell ({}, {}) to {:.2} m", c.col, c.row, columns.top[i]),
                            self_collision: false,
                        });
                    }
                }
            }
        }
        let placed = scene::place_objects(world, situation, tool, Sizing::Grown);
        let grazed = if situation.hand_grazes.is_empty() {
            Vec::new()
        } else {
            scene::place_objects(world, situation, tool, Sizing::Shrunk)
        };
        for &a in &self.arm_links {
            let hand = self.links[a].is_hand;
            let hit = |(o, p): &&(usize, scene::Placed<'_>)| {
                self.link_hits(a, &p.pose, p.solid.shape.as_ref(), &p.aabb).then(|| (*o, p.solid.part.clone()))
            };
            let found = if hand {
                let grazes = |o: &usize| situation.hand_grazes.contains(o);
                placed
                    .iter()
                    .filter(|(o, _)| !situation.hand_may_touch.contains(o) && !grazes(o))
                    .find_map(|x| hit(&x))
                    .or_else(|| {
                        grazed
                            .iter()
                            .filter(|(o, _)| grazes(o) && !situation.hand_may_touch.contains(o))
                            .find_map(|x| hit(&x))
                    })
            } else {
                placed.iter().find_map(|x| hit(&x))
            };
            if let Some((o, part)) = found {
                return Some(Contact {
                    link: self.links[a].name.clone(),
                    other: format!("object {} ({part})", world.objects[o].name),
                    self_collision: false,
                });
            }
        }
        if let Some(held_object) = world.held.as_ref().filter(|_| situation.holding) {
            let held = scene::place_held(world, tool);
            let name = &world.objects[held_object.object].name;
            let exact = scene::place_objects(world, situation, tool, Sizing::Exact);
            for h in &held {
                if let Some(columns) = &world.columns {
                    for i in scene::cells_under(columns, &h.aabb, 0.0, 0.0) {
                        let (cuboid, pose) = scene::column_solid(columns, i, 0.0, 0.0);
                        if intersection_test(&h.pose, h.solid.shape.as_ref(), &pose, &cuboid)
                            .is_ok_and(|r| r.intersecting)
                        {
                            let c = columns.frame.cell_at(i);
                            return Some(Contact {
                                link: format!("held {name}"),
                                other: format!("grid cell ({}, {}) to {:.2} m", c.col, c.row, columns.top[i]),
                                self_collision: false,
                            });
                        }
                    }
                }
                for (o, p) in &exact {
                    if h.aabb.intersects(&p.aabb)
                        && intersection_test(&h.pose, h.solid.shape.as_ref(), &p.pose, p.solid.shape.as_ref())
                            .is_ok_and(|r| r.intersecting)
                    {
                        return Some(Contact {
                            link: format!("held {name}"),
                            other: format!("object {} ({})", world.objects[*o].name, p.solid.part),
                            self_collision: false,
                        });
                    }
                }
            }
        }
        if self_collision {
            for &(a, b) in &self.pairs {
                if self.pair_intersects(a, b) {
                    return Some(Contact {
                        link: self.links[a].name.clone(),
                        other: self.links[b].name.clone(),
                        self_collision: true,
                    });
                }
            }
        }
        None
    }
}
