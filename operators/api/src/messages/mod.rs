//! Message types, one module per domain. Each module owns a range of kind ids
//! (see [`crate::message`]) and lists its kinds in `KINDS`.

pub mod executor;
pub mod kinematics;
pub mod perception;
pub mod planning;
pub mod projection;
pub mod sensor;
pub mod sim;
pub mod test;
pub mod vlm;
