//! The robot as the validator models it, posed for the 3-D view ([`RobotShapes`]): each
//! collision body's triangle mesh and its world pose at a configuration of a validated
//! trajectory. The runtime's recorder turns it into a `foxglove.SceneUpdate`; it knows no
//! kinematics, so the poses are computed here, where the model is.

use dataflow_api::messages::kinematics::{RobotBody, RobotShapes};
use dataflow_api::messages::sensor::Pose2;
use dataflow_api::messages::sim::{ArmTrajectory, GripperAction};
use nalgebra::Isometry3;
use parry3d::shape::{Ball, Capsule, ConvexPolyhedron, Cuboid, SharedShape};

use crate::collision::CollisionModel;
use crate::model::{Anchor, RobotModel};
use crate::validator::{iso_to_pose3, pose2_to_iso};

/// A body's mesh: vertices (body frame) and triangles.
type Mesh = (Vec<[f32; 3]>, Vec<[u32; 3]>);

/// The triangle mesh of a collision shape (hulls exactly; balls and capsules as coarse
/// tessellations, enough to see them).
fn mesh_of(shape: &SharedShape) -> Option<Mesh> {
    let (vertices, triangles) = if let Some(hull) = shape.as_shape::<ConvexPolyhedron>() {
        hull.to_trimesh()
    } else if let Some(cuboid) = shape.as_shape::<Cuboid>() {
        cuboid.to_trimesh()
    } else if let Some(ball) = shape.as_shape::<Ball>() {
        ball.to_trimesh(8, 6)
    } else if let Some(capsule) = shape.as_shape::<Capsule>() {
        capsule.to_trimesh(8, 4)
    } else {
        return None;
    };
    Some((vertices.iter().map(|v| [v.x, v.y, v.z]).collect(), triangles))
}

/// The configuration of a trajectory that the view shows: the grasp (the first waypoint that
/// closes the hand or attaches an object; the hand opens before it, at the pre-grasp), else the
/// release (the first that detaches, else that opens the hand: a place step), else the last.
pub fn shown_waypoint(trajectory: &ArmTrajectory) -> Option<(&'static str, &[f64])> {
    let w = &trajectory.waypoints;
    let grasp = w.iter().find(|w| w.gripper == Some(GripperAction::Close) || w.attach.is_some());
    let release = || w.iter().find(|w| w.detach).or_else(|| w.iter().find(|w| w.gripper == Some(GripperAction::Open)));
    match (grasp, release()) {
        (Some(g), _) => Some(("grasp", g.positions.as_slice())),
        (None, Some(r)) => Some(("release", r.positions.as_slice())),
        (None, None) => w.last().map(|l| ("last", l.positions.as_slice())),
    }
}

/// Every collision body posed at configuration `q` (model joint order) on base `base_pose`.
pub fn robot_shapes(
    model: &RobotModel,
    collision: &CollisionModel,
    request: u64,
    base_pose: &Pose2,
    trajectory: &ArmTrajectory,
) -> Result<RobotShapes, String> {
    let (waypoint, positions) = shown_waypoint(trajectory).ok_or("the trajectory has no waypoint")?;
    // The trajectory's joints by name, into the model's order.
    let names = model.joint_names();
    let mut q = vec![0.0; model.dof()];
    for (k, name) in names.iter().enumerate() {
        let at = trajectory
            .joint_names
            .iter()
            .position(|n| n == name)
            .ok_or_else(|| format!("the trajectory has no joint `{name}`"))?;
        q[k] = *positions.get(at).ok_or_else(|| format!("waypoint has no position for `{name}`"))?;
    }
    let world_from_base = pose2_to_iso(base_pose)?;
    let mut frames = vec![Isometry3::identity(); model.dof()];
    model.chain_frames(&q, &mut frames);
    let mut bodies = Vec::new();
    for link in &collision.links {
        let base_from_anchor = match link.anchor {
            Anchor::Base => Isometry3::identity(),
            Anchor::Joint(k) => frames[k],
        };
        for (anchor_from_shape, shape) in &link.shapes {
            let Some((vertices, triangles)) = mesh_of(shape) else { continue };
            bodies.push(RobotBody {
                link: link.name.clone(),
                is_arm: link.is_arm,
                world_from_body: iso_to_pose3(&(world_from_base * base_from_anchor * anchor_from_shape)),
                vertices,
                triangles,
            });
        }
    }
    Ok(RobotShapes {
        request,
        base_pose: *base_pose,
        joint_names: names,
        positions: q,
        waypoint: waypoint.to_string(),
        bodies,
    })
}

#[cfg(test)]
mod tests {
    use dataflow_api::messages::sim::ArmWaypoint;

    use super::*;
    use crate::validator::{Validator, ValidatorConfig};

    fn waypoint(positions: Vec<f64>, gripper: Option<GripperAction>) -> ArmWaypoint {
        ArmWaypoint { positions, gripper, attach: None, detach: false }
    }

    /// The grasp's configuration is drawn: the tool body sits where forward kinematics puts the
    /// tool, on the given base; every body has a closed, non-empty mesh.
    #[test]
    fn bodies_are_posed_at_the_grasp_configuration() {
        let v = Validator::new(ValidatorConfig::default()).unwrap();
        let model = &v.solver.model;
        let home = v.config.start_configuration.clone();
        let grasp = v.mid_range();
        let trajectory = ArmTrajectory {
            joint_names: model.joint_names(),
            waypoints: vec![
                waypoint(home.clone(), Some(GripperAction::Open)),
                waypoint(grasp.clone(), Some(GripperAction::Close)),
                waypoint(home, None),
            ],
        };
        let base = Pose2 { x: 1.0, y: -2.0, yaw: 0.5 };
        let shapes = robot_shapes(model, &v.collision, 7, &base, &trajectory).unwrap();
        assert_eq!(shapes.waypoint, "grasp");
        assert_eq!(shapes.positions, grasp);
        assert!(shapes.bodies.len() >= 10, "{} bodies", shapes.bodies.len());
        for b in &shapes.bodies {
            assert!(!b.triangles.is_empty() && b.vertices.len() >= 4, "{}", b.link);
            assert!(b.triangles.iter().flatten().all(|&i| (i as usize) < b.vertices.len()), "{}", b.link);
        }
        // The palm is near the tool (within the hand's size) on that base.
        let tool = v.tool_in_world(&grasp, &pose2_to_iso(&base).unwrap());
        let hand = shapes.bodies.iter().find(|b| b.link == "hand_left_palm_link").expect("hand_left_palm_link");
        let [x, y, z] = hand.world_from_body.translation;
        let d = ((x - tool.x).powi(2) + (y - tool.y).powi(2) + (z - tool.z).powi(2)).sqrt();
        assert!(d < 0.3, "the hand body is {d} m from the tool");
    }

    #[test]
    fn a_trajectory_without_the_models_joints_is_refused() {
        let v = Validator::new(ValidatorConfig::default()).unwrap();
        let trajectory = ArmTrajectory { joint_names: vec!["x".into()], waypoints: vec![waypoint(vec![0.0], None)] };
        let e = robot_shapes(&v.solver.model, &v.collision, 1, &Pose2 { x: 0.0, y: 0.0, yaw: 0.0 }, &trajectory)
            .unwrap_err();
        assert!(e.contains("has no joint"), "{e}");
    }
}
