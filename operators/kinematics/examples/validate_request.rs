//! Validates one `ValidationRequest` JSON (stdin) without a map and prints the result JSON, then
//! the same motion planned by IK alone with its first contact (a diagnostic for the judge's rules).
use std::io::Read;

use dataflow_api::messages::kinematics::ValidationRequest;
use dataflow_kinematics::validator::{Validator, ValidatorConfig};

fn main() {
    let mut text = String::new();
    std::io::stdin().read_to_string(&mut text).expect("stdin");
    let req: ValidationRequest = serde_json::from_str(&text).expect("a ValidationRequest");
    let mut v = Validator::new(ValidatorConfig::default()).expect("validator");
    let r = v.validate(&req, None);
    println!("{}", serde_json::to_string(&r).expect("JSON"));
    // How far the arm reaches out horizontally at the end of the motion (the carry posture).
    if let Some(t) = &r.trajectory {
        let q = &t.waypoints.last().expect("waypoints").positions;
        let far = v
            .solver
            .model
            .links
            .iter()
            .filter(|l| ["arm_left", "hand_left", "wrist_left"].iter().any(|p| l.name.starts_with(p)))
            .filter_map(|l| {
                v.solver.model.link_pose(&l.name, q).map(|p| (l.name.clone(), p.translation.x.hypot(p.translation.y)))
            })
            .fold((String::new(), 0.0), |m, (n, d)| if d > m.1 { (n, d) } else { m });
        println!("end posture: farthest link origin {} at {:.3} m from the base axis", far.0, far.1);
    }
    let free = v.plan_ignoring_collisions(&req, None, None);
    if let Some(t) = &free.trajectory {
        println!("ik-only: {} waypoints; first contact: {:?}", t.waypoints.len(), v.first_contact(&req, None, t));
    } else {
        println!("ik-only: {:?}", free.failure);
    }
}
