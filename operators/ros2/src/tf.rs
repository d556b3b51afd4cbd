//! A tf tree from `/tf` and `/tf_static` (tf2's model: each frame has one parent; static edges
//! hold forever, dynamic ones at their stamps) and lookups of `parent_from_child` at a stamp.
//!
//! A dynamic edge at stamp `t` is its latest transform at or before `t`, or its first if that
//! comes at most `tolerance` after `t` (a camera frame stamped a little before the first
//! odometry). No interpolation: the bag's transforms are used as they were logged.

use std::collections::BTreeMap;

use crate::msg::{TfMessage, Transform};

/// A rigid transform: `translation` then the unit quaternion `rotation` (x, y, z, w).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid {
    pub translation: [f64; 3],
    pub rotation: [f64; 4],
}

impl Default for Rigid {
    fn default() -> Self {
        Rigid::IDENTITY
    }
}

impl Rigid {
    pub const IDENTITY: Rigid = Rigid { translation: [0.0; 3], rotation: [0.0, 0.0, 0.0, 1.0] };

    fn of(t: &Transform) -> Rigid {
        let (p, q) = (t.translation, t.rotation);
        let n = (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w).sqrt();
        Rigid { translation: [p.x, p.y, p.z], rotation: [q.x / n, q.y / n, q.z / n, q.w / n] }
    }

    fn rotate(&self, v: [f64; 3]) -> [f64; 3] {
        let [x, y, z, w] = self.rotation;
        // v + 2 w (q x v) + 2 q x (q x v)
        let c = [y * v[2] - z * v[1], z * v[0] - x * v[2], x * v[1] - y * v[0]];
        let cc = [y * c[2] - z * c[1], z * c[0] - x * c[2], x * c[1] - y * c[0]];
        [v[0] + 2.0 * (w * c[0] + cc[0]), v[1] + 2.0 * (w * c[1] + cc[1]), v[2] + 2.0 * (w * c[2] + cc[2])]
    }

    /// `self * other` (apply `other`, then `self`).
    pub fn then(&self, other: &Rigid) -> Rigid {
        let [ax, ay, az, aw] = self.rotation;
        let [bx, by, bz, bw] = other.rotation;
        let t = self.rotate(other.translation);
        Rigid {
            translation: [self.translation[0] + t[0], self.translation[1] + t[1], self.translation[2] + t[2]],
            rotation: [
                aw * bx + ax * bw + ay * bz - az * by,
                aw * by - ax * bz + ay * bw + az * bx,
                aw * bz + ax * by - ay * bx + az * bw,
                aw * bw - ax * bx - ay * by - az * bz,
            ],
        }
    }

    pub fn inverse(&self) -> Rigid {
        let [x, y, z, w] = self.rotation;
        let inv = Rigid { translation: [0.0; 3], rotation: [-x, -y, -z, w] };
        let t = inv.rotate(self.translation);
        Rigid { translation: [-t[0], -t[1], -t[2]], rotation: inv.rotation }
    }

    /// The heading about z of this transform's x axis.
    pub fn yaw(&self) -> f64 {
        let [x, y, z, w] = self.rotation;
        (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
    }
}

/// Why a lookup failed.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TfError {
    #[error("no transform chain from `{from}` to `{to}` in the tf tree (frames: {known})")]
    Unconnected { from: String, to: String, known: String },
    #[error("transform `{parent}` -> `{child}`: none at or before stamp {stamp_ns} ns (its first is at {first_ns} ns)")]
    TooEarly { parent: String, child: String, stamp_ns: u64, first_ns: u64 },
    #[error("frame `{child}` has two parents in the tf tree: `{first}` and `{second}`")]
    TwoParents { child: String, first: String, second: String },
}

#[derive(Debug, Default)]
struct Edge {
    parent: String,
    /// `None` for a static edge's stamps: it holds at every stamp.
    stamped: Option<Vec<(u64, Rigid)>>,
    fixed: Rigid,
}

/// The tree.
#[derive(Debug, Default)]
pub struct TfBuffer {
    /// child frame -> its edge to its parent.
    edges: BTreeMap<String, Edge>,
    tolerance_ns: u64,
}

impl TfBuffer {
    pub fn new(tolerance_ns: u64) -> TfBuffer {
        TfBuffer { edges: BTreeMap::new(), tolerance_ns }
    }

    fn edge(&mut self, parent: &str, child: &str) -> Result<&mut Edge, TfError> {
        let edge = self
            .edges
            .entry(child.to_string())
            .or_insert_with(|| Edge { parent: parent.to_string(), ..Edge::default() });
        if edge.parent != parent {
            return Err(TfError::TwoParents { child: child.into(), first: edge.parent.clone(), second: parent.into() });
        }
        Ok(edge)
    }

    /// Adds a `/tf_static` message.
    pub fn add_static(&mut self, msg: &TfMessage) -> Result<(), TfError> {
        for t in &msg.transforms {
            let e = self.edge(&t.header.frame_id, &t.child_frame_id)?;
            e.stamped = None;
            e.fixed = Rigid::of(&t.transform);
        }
        Ok(())
    }

    /// Adds a `/tf` message (its transforms at their own stamps).
    pub fn add(&mut self, msg: &TfMessage) -> Result<(), TfError> {
        for t in &msg.transforms {
            let stamp = t.header.stamp.as_nanos();
            let e = self.edge(&t.header.frame_id, &t.child_frame_id)?;
            let list = e.stamped.get_or_insert_with(Vec::new);
            let at = list.partition_point(|(s, _)| *s <= stamp);
            list.insert(at, (stamp, Rigid::of(&t.transform)));
        }
        Ok(())
    }

    fn edge_at(&self, child: &str, e: &Edge, stamp: u64) -> Result<Rigid, TfError> {
        let Some(list) = &e.stamped else { return Ok(e.fixed) };
        let at = list.partition_point(|(s, _)| *s <= stamp);
        if at > 0 {
            return Ok(list[at - 1].1);
        }
        match list.first() {
            Some((first, t)) if *first - stamp <= self.tolerance_ns => Ok(*t),
            first => Err(TfError::TooEarly {
                parent: e.parent.clone(),
                child: child.into(),
                stamp_ns: stamp,
                first_ns: first.map_or(0, |f| f.0),
            }),
        }
    }

    /// The chain from `frame` up to its root: (frame, root_from_frame) for each ancestor.
    fn to_root(&self, frame: &str, stamp: u64) -> Result<Vec<(String, Rigid)>, TfError> {
        let mut chain = vec![(frame.to_string(), Rigid::IDENTITY)];
        let mut current = frame.to_string();
        let mut ancestor_from_frame = Rigid::IDENTITY;
        while let Some(e) = self.edges.get(&current) {
            let parent_from_current = self.edge_at(&current, e, stamp)?;
            ancestor_from_frame = parent_from_current.then(&ancestor_from_frame);
            current = e.parent.clone();
            chain.push((current.clone(), ancestor_from_frame));
            if chain.len() > self.edges.len() + 1 {
                break; // a cycle: two-parent checks keep it from happening; never loop forever
            }
        }
        Ok(chain)
    }

    /// `parent_from_child` at `stamp`: through their nearest common ancestor.
    pub fn lookup(&self, parent: &str, child: &str, stamp: u64) -> Result<Rigid, TfError> {
        let up_child = self.to_root(child, stamp)?;
        let up_parent = self.to_root(parent, stamp)?;
        for (frame, ancestor_from_child) in &up_child {
            if let Some((_, ancestor_from_parent)) = up_parent.iter().find(|(f, _)| f == frame) {
                return Ok(ancestor_from_parent.inverse().then(ancestor_from_child));
            }
        }
        let mut known: Vec<&str> = self.edges.keys().map(String::as_str).collect();
        known.extend(self.edges.values().map(|e| e.parent.as_str()));
        known.sort();
        known.dedup();
        Err(TfError::Unconnected { from: parent.into(), to: child.into(), known: known.join(", ") })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{Header, Quaternion, Time, TransformStamped, Vector3};

    fn t(parent: &str, child: &str, stamp_ns: u64, x: f64, yaw: f64) -> TransformStamped {
        TransformStamped {
            header: Header { stamp: Time::from_nanos(stamp_ns), frame_id: parent.into() },
            child_frame_id: child.into(),
            transform: Transform {
                translation: Vector3 { x, y: 0.0, z: 0.0 },
                rotation: Quaternion { x: 0.0, y: 0.0, z: (yaw / 2.0).sin(), w: (yaw / 2.0).cos() },
            },
        }
    }

    #[test]
    fn a_chain_composes_and_a_sibling_lookup_goes_through_the_common_ancestor() {
        let mut tf = TfBuffer::new(0);
        tf.add_static(&TfMessage { transforms: vec![t("base", "camera", 0, 0.5, 0.0)] }).unwrap();
        tf.add(&TfMessage { transforms: vec![t("map", "odom", 10, 1.0, std::f64::consts::FRAC_PI_2)] }).unwrap();
        tf.add(&TfMessage { transforms: vec![t("odom", "base", 10, 2.0, 0.0), t("odom", "base", 20, 3.0, 0.0)] })
            .unwrap();
        // map <- odom (x 1, turned 90 deg) <- base (x 2 in odom) <- camera (x 0.5 in base).
        let m = tf.lookup("map", "camera", 15).unwrap();
        assert!((m.translation[0] - 1.0).abs() < 1e-12 && (m.translation[1] - 2.5).abs() < 1e-12, "{m:?}");
        assert!((m.yaw() - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        // The later odometry from its stamp on.
        assert!((tf.lookup("map", "base", 25).unwrap().translation[1] - 3.0).abs() < 1e-12);
        // camera -> base is the inverse of base -> camera.
        let inv = tf.lookup("camera", "base", 15).unwrap();
        assert!((inv.translation[0] + 0.5).abs() < 1e-12);
        assert!(matches!(tf.lookup("map", "base", 5), Err(TfError::TooEarly { .. })));
        assert!(matches!(tf.lookup("map", "nowhere", 15), Err(TfError::Unconnected { .. })));
        let e = tf.add(&TfMessage { transforms: vec![t("map", "base", 30, 0.0, 0.0)] }).unwrap_err();
        assert!(matches!(e, TfError::TwoParents { .. }), "{e}");
    }
}
