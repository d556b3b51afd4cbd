//! The world the validator checks the arm against, built so that what it accepts the
//! simulator's judge (`sim_bridge/actuation.py`) executes without contact.
//!
//! * **Obstacle columns** from a 2.5-D obstacle map (an [`OccupancyGrid`] with a heights
//!   layer): every occupied cell is a box from the floor to the top of what stands in it, the
//!   cell widened by [`SceneSettings::cell_margin_m`] on each side (the bridge marks a cell
//!   from 2 x 2 sample rays a quarter cell in from its sides, so a body can reach that far past
//!   the cells it occupies). A cell whose height is unknown (NaN, or a grid without the layer)
//!   is as tall as [`SceneSettings::unknown_height_m`].
//! * **The task's objects**, modelled exactly from their geometry ([`ObjectGeometry`]: the
//!   primitives the simulator builds them from), as a robot's planning scene models the objects
//!   it has recognised; the cells under them are lowered to the height they stand on, so the
//!   map's column of an object does not stand in for it twice. A door turns about its hinge
//!   with the hand that holds it, as in the simulator.
//! * **The held object** moves rigidly with the tool.
//!
//! One margin for both (the judge's [`JudgeSettings::contact_tolerance_m`]): the arm's links
//! must keep that clearance from every obstacle (obstacles are inflated by it); the held object
//! may touch what it is set down on but not sink into it by more than half the tolerance (it
//! is shrunk by that), as the judge allows up to the tolerance. The hand may touch the object
//! it is about to grasp on the last segment into the grasp, the object it holds, and an object
//! it let go of; on the approach it may graze the object it reaches for by half the
//! tolerance; the arm never touches the held object (the judge skips those pairs too). The robot's self-collision
//! is checked by [`crate::collision::CollisionModel`], which the judge does not model.

use dataflow_api::geometry::{Cell, GridFrame};
use dataflow_api::messages::sensor::{CELL_OCCUPIED, CELL_UNKNOWN, OccupancyGrid, Pose3};
use dataflow_api::messages::sim::{ArticulationGeometry, JudgeSettings, ObjectGeometry, PartGeometry, PrimitiveShape};
use dataflow_api::{ConfigError, Validate};
use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use parry3d::bounding_volume::Aabb;
use parry3d::math::Pose;
use parry3d::shape::{Cuboid, Cylinder, SharedShape};
use serde::{Deserialize, Serialize};

use crate::collision::to_parry_pose;
use crate::rules::{non_negative, positive};

/// How the obstacle map is read.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct SceneSettings {
    /// How far a body may reach past the cells the map marks for it, metres. Default 0.0125: a
    /// quarter of the bridge's 0.05 m cell (its sample rays sit a quarter cell in from each side).
    pub cell_margin_m: f64,
    /// Height of an occupied cell whose height is unknown (NaN, or a map without heights),
    /// metres. Default 2.5: the top of the bridge's ray casts, taller than the robot can reach.
    pub unknown_height_m: f64,
    /// Treat unknown cells (255) as obstacles (of `unknown_height_m`). Default false: the
    /// simulator's map has none; a perceived map marks what it never saw unknown.
    pub unknown_is_obstacle: bool,
    /// When the step's object is not among the modelled objects (a map-only set-up, e.g. a real
    /// robot without object models): the cells within this radius of its grasp and motion
    /// targets are lowered to the height the object stands on (its pose's z), so the hand can
    /// reach it. Metres; default 0.15.
    pub target_clearance_radius_m: f64,
}

impl Default for SceneSettings {
    fn default() -> Self {
        SceneSettings {
            cell_margin_m: 0.0125,
            unknown_height_m: 2.5,
            unknown_is_obstacle: false,
            target_clearance_radius_m: 0.15,
        }
    }
}

impl Validate for SceneSettings {
    fn validate(&self) -> Result<(), ConfigError> {
        non_negative("cell_margin_m", self.cell_margin_m)?;
        positive("unknown_height_m", self.unknown_height_m)?;
        non_negative("target_clearance_radius_m", self.target_clearance_radius_m)
    }
}

/// Obstacle columns: per cell the top of the column, metres (0: no column).
#[derive(Debug, Clone)]
pub struct Columns {
    pub frame: GridFrame,
    pub top: Vec<f64>,
    /// Lateral widening of each cell, metres (the cell margin).
    pub cell_margin_m: f64,
}

impl Columns {
    /// From an occupancy grid with or without heights.
    pub fn from_grid(grid: &OccupancyGrid, settings: &SceneSettings) -> Result<Columns, String> {
        let frame = GridFrame::of(grid);
        if grid.cells.len() != frame.len() {
            return Err(format!("occupancy grid has {} cells for {}x{}", grid.cells.len(), grid.width, grid.height));
        }
        if !frame.is_valid() {
            return Err("occupancy grid resolution/origin not finite and positive".into());
        }
        if let Some(h) = &grid.heights
            && h.len() != grid.cells.len()
        {
            return Err(format!("occupancy grid has {} heights for {} cells", h.len(), grid.cells.len()));
        }
        let mut top = vec![0.0; grid.cells.len()];
        for (i, &c) in grid.cells.iter().enumerate() {
            let obstacle = c == CELL_OCCUPIED || (settings.unknown_is_obstacle && c == CELL_UNKNOWN);
            if !obstacle {
                continue;
            }
            let h = grid
                .height_at(i)
                .map(f64::from)
                .filter(|h| h.is_finite() && c == CELL_OCCUPIED)
                .unwrap_or(settings.unknown_height_m);
            // An occupied cell the bridge measured at the floor still holds something.
            top[i] = h.max(0.01);
        }
        Ok(Columns { frame, top, cell_margin_m: settings.cell_margin_m })
    }

    /// Lowers every cell whose widened square meets `region` to at most `z`.
    fn lower(&mut self, region: &Footprint, z: f64) {
        let res = self.frame.resolution;
        let m = self.cell_margin_m;
        let (lo, hi) = region.bounds();
        let (c0, r0) = self.frame.cell_coords(lo[0] - m, lo[1] - m);
        let (c1, r1) = self.frame.cell_coords(hi[0] + m, hi[1] + m);
        let (w, h) = (self.frame.width as i64, self.frame.height as i64);
        for row in r0.max(0)..=r1.min(h - 1) {
            for col in c0.max(0)..=c1.min(w - 1) {
                let [cx, cy] = self.frame.cell_center(Cell { col: col as u32, row: row as u32 });
                let half = res / 2.0 + m;
                if region.meets_square([cx, cy], half) {
                    let i = row as usize * self.frame.width as usize + col as usize;
                    self.top[i] = self.top[i].min(z);
                }
            }
        }
    }
}

/// The xy footprint of a set of primitives: rotated rectangles and discs.
#[derive(Debug, Clone, Default)]
struct Footprint {
    /// (centre, unit x axis, half extents) of rectangles.
    rects: Vec<([f64; 2], [f64; 2], [f64; 2])>,
    /// (centre, radius) of discs.
    discs: Vec<([f64; 2], f64)>,
}

impl Footprint {
    fn bounds(&self) -> ([f64; 2], [f64; 2]) {
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        for (c, ax, h) in &self.rects {
            let ex = (ax[0] * h[0]).abs() + (ax[1] * h[1]).abs();
            let ey = (ax[1] * h[0]).abs() + (ax[0] * h[1]).abs();
            lo = [lo[0].min(c[0] - ex), lo[1].min(c[1] - ey)];
            hi = [hi[0].max(c[0] + ex), hi[1].max(c[1] + ey)];
        }
        for (c, r) in &self.discs {
            lo = [lo[0].min(c[0] - r), lo[1].min(c[1] - r)];
            hi = [hi[0].max(c[0] + r), hi[1].max(c[1] + r)];
        }
        (lo, hi)
    }

    /// Whether the axis-aligned square (centre, half side) meets the footprint.
    fn meets_square(&self, c: [f64; 2], half: f64) -> bool {
        let disc_meets = |(p, r): &([f64; 2], f64)| {
            let dx = ((p[0] - c[0]).abs() - half).max(0.0);
            let dy = ((p[1] - c[1]).abs() - half).max(0.0);
            dx * dx + dy * dy <= r * r
        };
        // Separating axes: the square's two and the rectangle's two.
        let rect_meets = |(p, ax, h): &([f64; 2], [f64; 2], [f64; 2])| {
            let d = [p[0] - c[0], p[1] - c[1]];
            let ay = [-ax[1], ax[0]];
            let ex = (ax[0] * h[0]).abs() + (ay[0] * h[1]).abs();
            let ey = (ax[1] * h[0]).abs() + (ay[1] * h[1]).abs();
            if d[0].abs() > half + ex || d[1].abs() > half + ey {
                return false;
            }
            let sq = half * (ax[0].abs() + ax[1].abs());
            let sq_y = half * (ay[0].abs() + ay[1].abs());
            (d[0] * ax[0] + d[1] * ax[1]).abs() <= h[0] + sq && (d[0] * ay[0] + d[1] * ay[1]).abs() <= h[1] + sq_y
        };
        self.discs.iter().any(disc_meets) || self.rects.iter().any(rect_meets)
    }

    fn add_part(&mut self, world_from_part: &Isometry3<f64>, shape: PrimitiveShape, size: [f64; 3]) {
        let c = [world_from_part.translation.x, world_from_part.translation.y];
        let r = world_from_part.rotation;
        let z = r * Vector3::z();
        match shape {
            // A cylinder standing upright: a disc; tilted: its bounding rectangle below.
            PrimitiveShape::Cylinder if z.z.abs() > 0.999 => self.discs.push((c, size[0] / 2.0)),
            _ => {
                // The xy extent of the part's (possibly tilted) box: project its 3 axes.
                let (ax, ay, az) = (r * Vector3::x(), r * Vector3::y(), r * Vector3::z());
                let (hx, hy, hz) = (size[0] / 2.0, size[1] / 2.0, size[2] / 2.0);
                if az.z.abs() > 0.999 {
                    let n = (ax.x * ax.x + ax.y * ax.y).sqrt().max(1e-12);
                    self.rects.push((c, [ax.x / n, ax.y / n], [hx, hy]));
                } else {
                    let ex = (ax.x * hx).abs() + (ay.x * hy).abs() + (az.x * hz).abs();
                    let ey = (ax.y * hx).abs() + (ay.y * hy).abs() + (az.y * hz).abs();
                    self.rects.push((c, [1.0, 0.0], [ex, ey]));
                }
            }
        }
    }
}

/// One convex solid of an object: its shape (z-up part frame) and `world_from_part`.
#[derive(Debug, Clone)]
pub struct Solid {
    pub part: String,
    pub shape: SharedShape,
    /// The part frame -> the shape's own frame (parry cylinders stand along y).
    pub part_from_shape: Isometry3<f64>,
    pub local_aabb: Aabb,
}

/// The shape of a primitive grown (`grow` > 0) or shrunk (< 0) by `grow` on every side.
fn solid(part: &PartGeometry, grow: f64) -> Result<(Solid, Isometry3<f64>), String> {
    let world_from_part =
        crate::validator::pose3_to_iso(&part.pose).map_err(|e| format!("part `{}`: {e}", part.name))?;
    if !part.size.iter().all(|v| v.is_finite() && *v > 0.0) {
        return Err(format!("part `{}`: size {:?} must be finite and > 0", part.name, part.size));
    }
    let g = |v: f64| ((v + grow) as f32).max(1e-4);
    let (shape, part_from_shape) = match part.shape {
        PrimitiveShape::Box => (
            SharedShape::new(Cuboid::new(parry3d::math::Vec3::new(
                g(part.size[0] / 2.0),
                g(part.size[1] / 2.0),
                g(part.size[2] / 2.0),
            ))),
            Isometry3::identity(),
        ),
        PrimitiveShape::Cylinder => (
            SharedShape::new(Cylinder::new(g(part.size[2] / 2.0), g(part.size[0] / 2.0))),
            Isometry3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2),
            ),
        ),
    };
    let local_aabb = shape.compute_local_aabb();
    Ok((Solid { part: part.name.clone(), shape, part_from_shape, local_aabb }, world_from_part))
}

/// The parts of one object (or of its door) three ways: grown by the tolerance (what the arm
/// must keep clear of), exact (what the held object must not sink into) and shrunk by half
/// the tolerance (the object itself when it is held, and what the hand may graze: the judge
/// allows contact up to the tolerance; half of it is a band against the numerical difference
/// between its contact queries and ours), with `world_from_part` at the trial's start (a door:
/// at its `angle0`).
#[derive(Debug, Clone)]
pub struct SolidSet {
    pub grown: Vec<Solid>,
    pub exact: Vec<Solid>,
    pub shrunk: Vec<Solid>,
    pub world_from_part: Vec<Isometry3<f64>>,
}

impl SolidSet {
    fn of(parts: &[PartGeometry], tolerance: f64) -> Result<SolidSet, String> {
        let mut set =
            SolidSet { grown: Vec::new(), exact: Vec::new(), shrunk: Vec::new(), world_from_part: Vec::new() };
        for p in parts {
            let (grown, pose) = solid(p, tolerance)?;
            set.grown.push(grown);
            set.exact.push(solid(p, 0.0)?.0);
            set.shrunk.push(solid(p, -0.5 * tolerance)?.0);
            set.world_from_part.push(pose);
        }
        Ok(set)
    }
}

/// The one revolute link of an object.
#[derive(Debug, Clone)]
pub struct Door {
    pub link: String,
    pub hinge_point: Vector3<f64>,
    pub axis: Unit<Vector3<f64>>,
    pub limits: [f64; 2],
    /// The angle the parts are given at.
    pub angle0: f64,
    pub parts: SolidSet,
}

impl Door {
    fn of(a: &ArticulationGeometry, tolerance: f64) -> Result<Door, String> {
        let finite =
            a.hinge_point.iter().chain(&a.hinge_axis).chain(&a.limits).all(|v| v.is_finite()) && a.angle.is_finite();
        let axis = Vector3::from(a.hinge_axis);
        if !finite || axis.norm() < 1e-9 || a.limits[0] > a.limits[1] {
            return Err(format!(
                "articulation `{}`: hinge {:?} axis {:?} limits {:?} angle {} must be finite, the axis non-zero",
                a.link, a.hinge_point, a.hinge_axis, a.limits, a.angle
            ));
        }
        Ok(Door {
            link: a.link.clone(),
            hinge_point: Vector3::from(a.hinge_point),
            axis: Unit::new_normalize(axis),
            limits: a.limits,
            angle0: a.angle,
            parts: SolidSet::of(&a.parts, tolerance)?,
        })
    }

    /// `world_from_world'`: the door's parts at `angle` from their pose at `angle0`.
    pub fn turn(&self, angle: f64) -> Isometry3<f64> {
        let r = UnitQuaternion::from_axis_angle(&self.axis, angle - self.angle0);
        let c = self.hinge_point;
        Isometry3::from_parts(Translation3::from(c - r * c), r)
    }

    /// The door angle when the hand that grasped the handle at `grasp_point` is at `tool`: the
    /// grasp point turned about the hinge to the hand's bearing, clamped to the limits (the
    /// simulator's rule: the door follows the hand about its hinge).
    pub fn angle_following(&self, grasp_point: &Vector3<f64>, tool: &Vector3<f64>) -> f64 {
        let a = self.axis.into_inner();
        let flat = |v: Vector3<f64>| v - a * a.dot(&v);
        let (u, v) = (flat(grasp_point - self.hinge_point), flat(tool - self.hinge_point));
        let delta = a.dot(&u.cross(&v)).atan2(u.dot(&v));
        (self.angle0 + delta).clamp(self.limits[0], self.limits[1])
    }
}

/// A modelled object.
#[derive(Debug, Clone)]
pub struct SceneObject {
    pub name: String,
    pub world_from_object: Isometry3<f64>,
    pub movable: bool,
    pub body: SolidSet,
    pub door: Option<Door>,
}

/// The held object: its parts (shrunk by half the tolerance) in the tool frame.
#[derive(Debug, Clone)]
pub struct HeldSolids {
    /// Index into [`World::objects`].
    pub object: usize,
    pub solids: Vec<Solid>,
    pub tool_from_part: Vec<Isometry3<f64>>,
}

impl HeldSolids {
    /// Object `index` (at its pose of the trial's start) attached to a tool at `world_from_tool`.
    pub fn attach(world: &World, index: usize, world_from_tool: &Isometry3<f64>) -> HeldSolids {
        let body = &world.objects[index].body;
        let tool_from_world = world_from_tool.inverse();
        HeldSolids {
            object: index,
            solids: body.shrunk.clone(),
            tool_from_part: body.world_from_part.iter().map(|w| tool_from_world * w).collect(),
        }
    }
}

/// Everything the arm is checked against for one validation.
#[derive(Debug, Clone)]
pub struct World {
    pub columns: Option<Columns>,
    pub objects: Vec<SceneObject>,
    pub held: Option<HeldSolids>,
    /// The judge's contact tolerance (the one margin).
    pub tolerance: f64,
}

/// What may be touched, and where the door is, at one configuration.
#[derive(Debug, Clone, Default)]
pub struct Situation {
    /// Objects (indices) the hand links may touch.
    pub hand_may_touch: Vec<usize>,
    /// Objects the hand links may graze but not sink into by more than the tolerance (the
    /// judge's own rule, without the validator's margin): the object the hand reaches for,
    /// whose surface the palm passes close to by design.
    pub hand_grazes: Vec<usize>,
    /// Whether the held object is in the hand.
    pub holding: bool,
    /// A door held by its handle: (object index, the tool position at the grasp).
    pub door_held: Option<(usize, Vector3<f64>)>,
}

impl World {
    /// Builds the world: the map's columns (lowered under the modelled objects, and around the
    /// step's targets when its object is not modelled), the objects, the held object.
    #[allow(clippy::too_many_arguments)] // each is one input of a validation request
    pub fn build(
        grid: Option<&OccupancyGrid>,
        objects: &[ObjectGeometry],
        judge: &JudgeSettings,
        held: Option<(&str, &Pose3)>,
        step_object: &str,
        step_object_pose: &Isometry3<f64>,
        step_targets: &[Isometry3<f64>],
        settings: &SceneSettings,
    ) -> Result<World, String> {
        settings.validate().map_err(|e| format!("scene settings: {e}"))?;
        let tolerance = judge.contact_tolerance_m;
        if !(tolerance.is_finite() && (0.0..0.1).contains(&tolerance)) {
            return Err(format!("judge contact tolerance {tolerance} m must be finite, in [0, 0.1)"));
        }
        let mut world = World {
            columns: grid.map(|g| Columns::from_grid(g, settings)).transpose()?,
            objects: Vec::new(),
            held: None,
            tolerance,
        };
        for o in objects {
            if world.objects.iter().any(|x| x.name == o.name) {
                return Err(format!("object `{}` given twice", o.name));
            }
            let world_from_object =
                crate::validator::pose3_to_iso(&o.pose).map_err(|e| format!("object `{}`: {e}", o.name))?;
            let body = SolidSet::of(&o.parts, tolerance).map_err(|e| format!("object `{}`: {e}", o.name))?;
            let door = o
                .articulation
                .as_ref()
                .map(|a| Door::of(a, tolerance))
                .transpose()
                .map_err(|e| format!("object `{}`: {e}", o.name))?;
            world.objects.push(SceneObject { name: o.name.clone(), world_from_object, movable: o.movable, body, door });
        }
        if let Some((name, tool_from_object)) = held {
            let index = world
                .object_index(name)
                .ok_or_else(|| format!("the held object `{name}` is not among the modelled objects"))?;
            let tool_from_object =
                crate::validator::pose3_to_iso(tool_from_object).map_err(|e| format!("held `{name}`: {e}"))?;
            let world_from_tool = world.objects[index].world_from_object * tool_from_object.inverse();
            world.held = Some(HeldSolids::attach(&world, index, &world_from_tool));
        }
        if let Some(columns) = world.columns.as_mut() {
            for (i, o) in objects.iter().enumerate() {
                if world.held.as_ref().is_some_and(|h| h.object == i) {
                    continue; // carried away: the map no longer has it
                }
                let mut fp = Footprint::default();
                for p in o.parts.iter().chain(o.articulation.iter().flat_map(|a| &a.parts)) {
                    let pose = crate::validator::pose3_to_iso(&p.pose)?;
                    fp.add_part(&pose, p.shape, p.size);
                }
                columns.lower(&fp, world.objects[i].world_from_object.translation.z);
            }
            if !world.objects.iter().any(|o| o.name == step_object) {
                let mut fp = Footprint::default();
                for t in step_targets {
                    fp.discs.push(([t.translation.x, t.translation.y], settings.target_clearance_radius_m));
                }
                columns.lower(&fp, step_object_pose.translation.z);
            }
        }
        Ok(world)
    }

    pub fn object_index(&self, name: &str) -> Option<usize> {
        self.objects.iter().position(|o| o.name == name)
    }
}

/// A solid placed in the world for one check.
pub struct Placed<'a> {
    pub solid: &'a Solid,
    pub pose: Pose,
    pub aabb: Aabb,
}

impl<'a> Placed<'a> {
    pub fn new(solid: &'a Solid, world_from_part: &Isometry3<f64>) -> Placed<'a> {
        let pose = to_parry_pose(&(world_from_part * solid.part_from_shape));
        let aabb = solid.local_aabb.transform_by(&pose);
        Placed { solid, pose, aabb }
    }
}

/// Which of an object's solids a check uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sizing {
    /// Grown by the tolerance: what the arm keeps clear of.
    Grown,
    /// As built: what the held object must not sink into.
    Exact,
    /// Shrunk by half the tolerance: what the hand may graze.
    Shrunk,
}

/// The world's object solids at one situation: (object index, placed solid).
pub fn place_objects<'a>(
    world: &'a World,
    situation: &Situation,
    tool: &Isometry3<f64>,
    sizing: Sizing,
) -> Vec<(usize, Placed<'a>)> {
    let mut out = Vec::new();
    for (i, o) in world.objects.iter().enumerate() {
        if world.held.as_ref().is_some_and(|h| h.object == i) && situation.holding {
            continue;
        }
        let pick = |s: &'a SolidSet| match sizing {
            Sizing::Grown => &s.grown,
            Sizing::Exact => &s.exact,
            Sizing::Shrunk => &s.shrunk,
        };
        for (s, w) in pick(&o.body).iter().zip(&o.body.world_from_part) {
            out.push((i, Placed::new(s, w)));
        }
        if let Some(door) = &o.door {
            let turn = match situation.door_held {
                Some((d, grasp)) if d == i => door.turn(door.angle_following(&grasp, &tool.translation.vector)),
                _ => Isometry3::identity(),
            };
            for (s, w) in pick(&door.parts).iter().zip(&door.parts.world_from_part) {
                out.push((i, Placed::new(s, &(turn * w))));
            }
        }
    }
    out
}

/// The held object's solids for a tool pose.
pub fn place_held<'a>(world: &'a World, tool: &Isometry3<f64>) -> Vec<Placed<'a>> {
    match &world.held {
        Some(h) => h.solids.iter().zip(&h.tool_from_part).map(|(s, t)| Placed::new(s, &(tool * t))).collect(),
        None => Vec::new(),
    }
}

/// A column box (grown laterally by the cell margin plus `lateral`, and upwards by `up`).
pub fn column_solid(columns: &Columns, index: usize, lateral: f64, up: f64) -> (Cuboid, Pose) {
    let [x, y] = columns.frame.cell_center(columns.frame.cell_at(index));
    let half_xy = (columns.frame.resolution / 2.0 + columns.cell_margin_m + lateral) as f32;
    let top = columns.top[index] + up;
    let cuboid = Cuboid::new(parry3d::math::Vec3::new(half_xy, half_xy, (top / 2.0) as f32));
    (cuboid, to_parry_pose(&Isometry3::translation(x, y, top / 2.0)))
}

/// Cells whose column may meet `aabb` (grown by `lateral` + the cell margin): row-major indices.
pub fn cells_under<'a>(columns: &'a Columns, aabb: &Aabb, lateral: f64, up: f64) -> impl Iterator<Item = usize> + 'a {
    let m = columns.cell_margin_m + lateral;
    let (c0, r0) = columns.frame.cell_coords(aabb.mins.x as f64 - m, aabb.mins.y as f64 - m);
    let (c1, r1) = columns.frame.cell_coords(aabb.maxs.x as f64 + m, aabb.maxs.y as f64 + m);
    let (w, h) = (columns.frame.width as i64, columns.frame.height as i64);
    let zmin = aabb.mins.z as f64;
    let (c0, c1, r0, r1) = (c0.max(0), c1.min(w - 1), r0.max(0), r1.min(h - 1));
    (r0..=r1).flat_map(move |r| (c0..=c1).map(move |c| (r * w + c) as usize)).filter(move |&i| {
        let top = columns.top[i];
        top > 0.0 && zmin <= top + up
    })
}

/// A point of the world frame as a parry point (tests and diagnostics).
pub fn point(p: &Vector3<f64>) -> Point3<f32> {
    Point3::new(p.x as f32, p.y as f32, p.z as f32)
}
