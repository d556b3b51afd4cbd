//! The robot model from the URDF: link tree, the serial chain (torso + left arm) to the grasp
//! frame, forward kinematics and the geometric Jacobian.
//!
//! Every link of the URDF gets an *anchor*: the chain frame it rides on (the base, or the
//! child frame of chain joint k) and a constant transform from that frame. Links that hang off
//! non-chain movable joints (head, right arm, fingers, wheels) are placed with those joints at
//! zero. Link frames are URDF link frames: `parent_from_child = origin * motion(q)`.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix6xX, Translation3, Unit, UnitQuaternion, Vector3};

use crate::error::ModelError;

/// The default chain: torso lift + left arm.
pub const TIAGO_LEFT_CHAIN: [&str; 8] = [
    "torso_lift_joint",
    "arm_left_1_joint",
    "arm_left_2_joint",
    "arm_left_3_joint",
    "arm_left_4_joint",
    "arm_left_5_joint",
    "arm_left_6_joint",
    "arm_left_7_joint",
];
/// The default tip: the left hand's grasping frame (a fixed frame 0.13 m ahead of the palm,
/// `hand_left_palm_link` -> `hand_left_grasping_fixed_joint`; its +x points out of the palm
/// between the fingers).
pub const TIAGO_LEFT_TIP: &str = "hand_left_grasping_frame";

/// Where the URDF lives inside the venv of the repository (example-robot-data 6.0.0, cmeel).
const URDF_IN_VENV: &str = "cmeel.prefix/share/example-robot-data/robots/tiago_description/robots/tiago_dual.urdf";

/// Finds `tiago_dual.urdf`: `explicit` if given, else `$TIAGO_URDF`, else
/// `<repo>/.venv/lib/python3*/site-packages/<URDF_IN_VENV>` with `repo` given or found from
/// this crate's `CARGO_MANIFEST_DIR` (two levels up). The error names every place it looked.
pub fn find_tiago_urdf(explicit: Option<&Path>, repo: Option<&Path>) -> Result<PathBuf, ModelError> {
    if let Some(p) = explicit {
        return if p.is_file() {
            Ok(p.to_path_buf())
        } else {
            Err(ModelError::UrdfNotFound { looked: format!("configured path {} (no such file)", p.display()) })
        };
    }
    if let Some(env) = std::env::var_os("TIAGO_URDF") {
        let p = PathBuf::from(env);
        return if p.is_file() {
            Ok(p)
        } else {
            Err(ModelError::UrdfNotFound { looked: format!("$TIAGO_URDF={} (no such file)", p.display()) })
        };
    }
    let repo = repo.map(Path::to_path_buf).unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../.."));
    let lib = repo.join(".venv/lib");
    let pattern = format!("{}/python3*/site-packages/{URDF_IN_VENV}", lib.display());
    let mut found = Vec::new();
    if let Ok(entries) = std::fs::read_dir(&lib) {
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().to_string();
            if name.starts_with("python3") {
                let p = e.path().join("site-packages").join(URDF_IN_VENV);
                if p.is_file() {
                    found.push(p);
                }
            }
        }
    }
    found.sort();
    found.pop().ok_or(ModelError::UrdfNotFound { looked: format!("$TIAGO_URDF unset; nothing matches {pattern}") })
}

/// A chain joint's motion.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    Revolute,
    Prismatic,
}

/// One movable joint of the chain.
#[derive(Debug, Clone)]
pub struct ChainJoint {
    pub name: String,
    /// The URDF link this joint moves (its child).
    pub child_link: String,
    pub kind: JointKind,
    /// `prev_from_joint`: from the previous chain frame (the base for joint 0) to this joint's
    /// frame at q = 0, fixed joints in between folded in.
    pub prev_from_joint: Isometry3<f64>,
    /// Unit axis in the joint frame.
    pub axis: Unit<Vector3<f64>>,
    pub lower: f64,
    pub upper: f64,
}

/// Which frame a link rides on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Anchor {
    /// The robot's root link (`base_footprint`).
    Base,
    /// The child frame of chain joint k.
    Joint(usize),
}

/// A link of the URDF placed on an anchor.
#[derive(Debug, Clone)]
pub struct PlacedLink {
    pub name: String,
    pub anchor: Anchor,
    pub anchor_from_link: Isometry3<f64>,
    /// Name of the parent link (None for the root).
    pub parent: Option<String>,
}

/// The kinematic model: the chain and every link placed on it.
#[derive(Debug, Clone)]
pub struct RobotModel {
    pub urdf_path: PathBuf,
    pub root_link: String,
    pub joints: Vec<ChainJoint>,
    pub tip_link: String,
    /// Last chain frame -> tip link.
    pub last_from_tip: Isometry3<f64>,
    pub links: Vec<PlacedLink>,
    /// The URDF as parsed (collision elements are read from it).
    pub urdf: urdf_rs::Robot,
}

/// Pose of an URDF `<origin>`: translation xyz, rotation from fixed-axis roll-pitch-yaw.
pub fn origin_to_iso(o: &urdf_rs::Pose) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(o.xyz[0], o.xyz[1], o.xyz[2]),
        UnitQuaternion::from_euler_angles(o.rpy[0], o.rpy[1], o.rpy[2]),
    )
}

fn kind_name(k: &urdf_rs::JointType) -> &'static str {
    use urdf_rs::JointType::*;
    match k {
        Revolute => "revolute",
        Continuous => "continuous",
        Prismatic => "prismatic",
        Fixed => "fixed",
        Floating => "floating",
        Planar => "planar",
        Spherical => "spherical",
    }
}

fn joint_motion(kind: JointKind, axis: &Unit<Vector3<f64>>, q: f64) -> Isometry3<f64> {
    match kind {
        JointKind::Revolute => {
            Isometry3::from_parts(Translation3::identity(), UnitQuaternion::from_axis_angle(axis, q))
        }
        JointKind::Prismatic => {
            Isometry3::from_parts(Translation3::from(axis.into_inner() * q), UnitQuaternion::identity())
        }
    }
}

impl RobotModel {
    /// Loads the URDF file and builds the chain `chain` (movable joints, root to tip) ending at `tip_link`.
    pub fn load(path: &Path, chain: &[&str], tip_link: &str) -> Result<RobotModel, ModelError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| ModelError::UrdfRead { path: path.to_path_buf(), reason: e.to_string() })?;
        Self::from_urdf_str(&text, path, chain, tip_link)
    }

    /// Builds the model from URDF text (`path` is used in errors and to resolve meshes).
    pub fn from_urdf_str(text: &str, path: &Path, chain: &[&str], tip_link: &str) -> Result<RobotModel, ModelError> {
        let urdf = urdf_rs::read_from_string(text)
            .map_err(|e| ModelError::UrdfMalformed { path: path.to_path_buf(), reason: e.to_string() })?;
        if urdf.links.is_empty() {
            return Err(ModelError::UrdfMalformed { path: path.to_path_buf(), reason: "no <link> elements".into() });
        }
        for name in chain {
            if !urdf.joints.iter().any(|j| j.name == *name) {
                return Err(ModelError::MissingJoint { joint: name.to_string(), path: path.to_path_buf() });
            }
        }
        if !urdf.links.iter().any(|l| l.name == tip_link) {
            return Err(ModelError::MissingLink { link: tip_link.to_string(), path: path.to_path_buf() });
        }
        // child link -> joint index
        let mut parent_joint: HashMap<&str, usize> = HashMap::new();
        for (i, j) in urdf.joints.iter().enumerate() {
            if parent_joint.insert(j.child.link.as_str(), i).is_some() {
                return Err(ModelError::UrdfMalformed {
                    path: path.to_path_buf(),
                    reason: format!("link `{}` is the child of two joints", j.child.link),
                });
            }
            for end in [&j.parent.link, &j.child.link] {
                if !urdf.links.iter().any(|l| &l.name == end) {
                    return Err(ModelError::UrdfMalformed {
                        path: path.to_path_buf(),
                        reason: format!("joint `{}` names link `{}` that does not exist", j.name, end),
                    });
                }
            }
        }
        let roots: Vec<&str> =
            urdf.links.iter().map(|l| l.name.as_str()).filter(|n| !parent_joint.contains_key(n)).collect();
        if roots.len() != 1 {
            return Err(ModelError::UrdfMalformed {
                path: path.to_path_buf(),
                reason: format!("expected one root link, found {roots:?}"),
            });
        }
        let root_link = roots[0].to_string();

        // Chain joints with their axes and limits.
        let chain_index: HashMap<&str, usize> = chain.iter().enumerate().map(|(i, n)| (*n, i)).collect();
        let mut joints: Vec<Option<ChainJoint>> = vec![None; chain.len()];
        for (k, name) in chain.iter().enumerate() {
            let j = urdf.joints.iter().find(|j| j.name == *name).expect("checked above");
            let kind = match j.joint_type {
                urdf_rs::JointType::Revolute => JointKind::Revolute,
                urdf_rs::JointType::Prismatic => JointKind::Prismatic,
                ref other => {
                    return Err(ModelError::UnsupportedJoint { joint: j.name.clone(), kind: kind_name(other).into() });
                }
            };
            let a = Vector3::new(j.axis.xyz[0], j.axis.xyz[1], j.axis.xyz[2]);
            if !(a.norm() > 1e-9 && a.iter().all(|v| v.is_finite())) {
                return Err(ModelError::BadJoint {
                    joint: j.name.clone(),
                    reason: format!("axis {a:?} is not a direction"),
                });
            }
            let (lower, upper) = (j.limit.lower, j.limit.upper);
            if !(lower.is_finite() && upper.is_finite() && lower < upper) {
                return Err(ModelError::BadJoint {
                    joint: j.name.clone(),
                    reason: format!("limits [{lower}, {upper}] are not a finite interval"),
                });
            }
            joints[k] = Some(ChainJoint {
                name: j.name.clone(),
                child_link: j.child.link.clone(),
                kind,
                prev_from_joint: Isometry3::identity(),
                axis: Unit::new_normalize(a),
                lower,
                upper,
            });
        }
        let mut joints: Vec<ChainJoint> = joints.into_iter().map(|j| j.expect("all set")).collect();

        // Place every link (memoised walk to the root).
        let mut placed: HashMap<String, (Anchor, Isometry3<f64>)> = HashMap::new();
        placed.insert(root_link.clone(), (Anchor::Base, Isometry3::identity()));
        let mut chain_seen = vec![false; chain.len()];
        let names: Vec<String> = urdf.links.iter().map(|l| l.name.clone()).collect();
        for name in &names {
            // Collect the path up to a placed ancestor.
            let mut path_up: Vec<usize> = Vec::new();
            let mut cur = name.as_str();
            while !placed.contains_key(cur) {
                let ji = parent_joint[cur];
                path_up.push(ji);
                cur = urdf.joints[ji].parent.link.as_str();
                if path_up.len() > urdf.joints.len() {
                    return Err(ModelError::UrdfMalformed { path: path.to_path_buf(), reason: "joint loop".into() });
                }
            }
            for &ji in path_up.iter().rev() {
                let j = &urdf.joints[ji];
                let (anchor, anchor_from_parent) = placed[j.parent.link.as_str()];
                let origin = origin_to_iso(&j.origin);
                let entry = if let Some(&k) = chain_index.get(j.name.as_str()) {
                    let expected = if k == 0 { Anchor::Base } else { Anchor::Joint(k - 1) };
                    if anchor != expected {
                        return Err(ModelError::NotSerial(format!(
                            "joint `{}` (chain position {k}) hangs off {anchor:?}, expected {expected:?}: the chain joints must be in root-to-tip order on one path",
                            j.name
                        )));
                    }
                    joints[k].prev_from_joint = anchor_from_parent * origin;
                    chain_seen[k] = true;
                    (Anchor::Joint(k), Isometry3::identity())
                } else {
                    // Fixed joints, and movable non-chain joints held at zero.
                    (anchor, anchor_from_parent * origin)
                };
                placed.insert(j.child.link.clone(), entry);
            }
        }
        if let Some(k) = chain_seen.iter().position(|s| !s) {
            return Err(ModelError::NotSerial(format!("joint `{}` was not reached from the root", chain[k])));
        }
        // Every movable joint between the root and the tip must be a chain joint: holding one
        // at zero silently would give a wrong model.
        let mut cur = tip_link;
        while let Some(&ji) = parent_joint.get(cur) {
            let j = &urdf.joints[ji];
            if !matches!(j.joint_type, urdf_rs::JointType::Fixed) && !chain_index.contains_key(j.name.as_str()) {
                return Err(ModelError::NotSerial(format!(
                    "movable joint `{}` lies between the root and the tip `{tip_link}` but is not in the chain",
                    j.name
                )));
            }
            cur = j.parent.link.as_str();
        }
        let (tip_anchor, last_from_tip) = placed[tip_link];
        if !chain.is_empty() && tip_anchor != Anchor::Joint(chain.len() - 1) {
            return Err(ModelError::NotSerial(format!(
                "tip `{tip_link}` rides on {tip_anchor:?}, not on the last chain joint `{}` (a movable joint between them?)",
                chain[chain.len() - 1]
            )));
        }
        let links = names
            .iter()
            .map(|n| {
                let (anchor, anchor_from_link) = placed[n.as_str()];
                let parent = parent_joint.get(n.as_str()).map(|&ji| urdf.joints[ji].parent.link.clone());
                PlacedLink { name: n.clone(), anchor, anchor_from_link, parent }
            })
            .collect();
        Ok(RobotModel {
            urdf_path: path.to_path_buf(),
            root_link,
            joints,
            tip_link: tip_link.to_string(),
            last_from_tip,
            links,
            urdf,
        })
    }

    /// Loads the default TIAGo++ model (torso + left arm to the grasping frame).
    pub fn tiago_left(path: &Path) -> Result<RobotModel, ModelError> {
        Self::load(path, &TIAGO_LEFT_CHAIN, TIAGO_LEFT_TIP)
    }

    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    pub fn joint_names(&self) -> Vec<String> {
        self.joints.iter().map(|j| j.name.clone()).collect()
    }

    pub fn lower(&self) -> Vec<f64> {
        self.joints.iter().map(|j| j.lower).collect()
    }

    pub fn upper(&self) -> Vec<f64> {
        self.joints.iter().map(|j| j.upper).collect()
    }

    /// Whether `q` is within the joint limits (with slack `eps`).
    pub fn within_limits(&self, q: &[f64], eps: f64) -> bool {
        q.len() == self.dof() && self.joints.iter().zip(q).all(|(j, &v)| v >= j.lower - eps && v <= j.upper + eps)
    }

    /// Chain frames: `base_from_frame[k]` = child frame of chain joint k (its URDF link frame).
    /// `out` must have `dof()` entries.
    pub fn chain_frames(&self, q: &[f64], out: &mut [Isometry3<f64>]) {
        let mut t = Isometry3::identity();
        for (k, j) in self.joints.iter().enumerate() {
            t = t * j.prev_from_joint * joint_motion(j.kind, &j.axis, q[k]);
            out[k] = t;
        }
    }

    /// `base_from_tip` (the grasp frame) for joint vector `q`.
    pub fn fk_tip(&self, q: &[f64]) -> Isometry3<f64> {
        let mut t = Isometry3::identity();
        for (k, j) in self.joints.iter().enumerate() {
            t = t * j.prev_from_joint * joint_motion(j.kind, &j.axis, q[k]);
        }
        t * self.last_from_tip
    }

    /// `base_from_link` of any URDF link (non-chain movable joints at zero).
    pub fn link_pose(&self, link: &str, q: &[f64]) -> Option<Isometry3<f64>> {
        let l = self.links.iter().find(|l| l.name == link)?;
        let mut frames = vec![Isometry3::identity(); self.dof()];
        self.chain_frames(q, &mut frames);
        Some(match l.anchor {
            Anchor::Base => l.anchor_from_link,
            Anchor::Joint(k) => frames[k] * l.anchor_from_link,
        })
    }

    /// Tip pose and the geometric Jacobian (rows: linear velocity, angular velocity, base frame).
    pub fn fk_jacobian(&self, q: &[f64], frames: &mut [Isometry3<f64>], jac: &mut Matrix6xX<f64>) -> Isometry3<f64> {
        self.chain_frames(q, frames);
        let tip = frames[self.dof() - 1] * self.last_from_tip;
        let p_tip = tip.translation.vector;
        for (k, j) in self.joints.iter().enumerate() {
            let z = frames[k].rotation * j.axis.into_inner();
            let mut col = jac.column_mut(k);
            match j.kind {
                JointKind::Revolute => {
                    let v = z.cross(&(p_tip - frames[k].translation.vector));
                    col[0] = v.x;
                    col[1] = v.y;
                    col[2] = v.z;
                    col[3] = z.x;
                    col[4] = z.y;
                    col[5] = z.z;
                }
                JointKind::Prismatic => {
                    col[0] = z.x;
                    col[1] = z.y;
                    col[2] = z.z;
                    col[3] = 0.0;
                    col[4] = 0.0;
                    col[5] = 0.0;
                }
            }
        }
        tip
    }

    /// A conservative reach bound: every tip position lies within `radius` of the segment
    /// `[start, end]` (base frame), the positions the first revolute joint's origin takes as
    /// the prismatic joints before it sweep their ranges. By the triangle inequality the tip is
    /// no farther from that origin than the sum of the translation lengths after it.
    pub fn reach_bound(&self) -> ReachBound {
        let first_rev = self.joints.iter().position(|j| j.kind == JointKind::Revolute).unwrap_or(self.dof());
        let origin_at = |q: &[f64]| -> Vector3<f64> {
            let mut t = Isometry3::identity();
            for (k, j) in self.joints.iter().enumerate().take(first_rev) {
                t = t * j.prev_from_joint * joint_motion(j.kind, &j.axis, q[k]);
            }
            if first_rev < self.dof() {
                t *= self.joints[first_rev].prev_from_joint;
            } else {
                t *= self.last_from_tip;
            }
            t.translation.vector
        };
        let lo: Vec<f64> = self.lower();
        let hi: Vec<f64> = self.upper();
        // Prismatic joints before the first revolute one move the origin linearly in q: the
        // extreme points are at the limits (one prismatic joint here: the torso).
        let start = origin_at(&lo);
        let end = origin_at(&hi);
        let mut radius = 0.0;
        for j in self.joints.iter().skip(first_rev + 1) {
            radius += j.prev_from_joint.translation.vector.norm();
            if j.kind == JointKind::Prismatic {
                radius += j.lower.abs().max(j.upper.abs());
            }
        }
        if first_rev < self.dof() {
            radius += self.last_from_tip.translation.vector.norm();
        }
        ReachBound { start, end, radius }
    }
}

/// See [`RobotModel::reach_bound`].
#[derive(Debug, Clone, Copy)]
pub struct ReachBound {
    pub start: Vector3<f64>,
    pub end: Vector3<f64>,
    pub radius: f64,
}

impl ReachBound {
    /// Distance from `p` (base frame) to the segment.
    pub fn distance_to_axis(&self, p: &Vector3<f64>) -> f64 {
        let d = self.end - self.start;
        let len2 = d.norm_squared();
        let s = if len2 > 0.0 { ((p - self.start).dot(&d) / len2).clamp(0.0, 1.0) } else { 0.0 };
        (p - (self.start + d * s)).norm()
    }
}
