//! Errors of loading the robot model: each names the file, link or joint at fault.

use std::path::PathBuf;

use thiserror::Error;

/// Why the kinematic / collision model could not be built.
#[derive(Debug, Error)]
pub enum ModelError {
    #[error("TIAGo++ URDF not found: {looked}")]
    UrdfNotFound { looked: String },
    #[error("cannot read URDF {path}: {reason}")]
    UrdfRead { path: PathBuf, reason: String },
    #[error("malformed URDF {path}: {reason}")]
    UrdfMalformed { path: PathBuf, reason: String },
    #[error("chain joint `{joint}` is not in the URDF {path}")]
    MissingJoint { joint: String, path: PathBuf },
    #[error("link `{link}` is not in the URDF {path}")]
    MissingLink { link: String, path: PathBuf },
    #[error("chain joint `{joint}` has type {kind}; only revolute and prismatic joints can be chain joints")]
    UnsupportedJoint { joint: String, kind: String },
    #[error("chain is not serial: {0}")]
    NotSerial(String),
    #[error("joint `{joint}`: {reason}")]
    BadJoint { joint: String, reason: String },
    #[error("mesh `{uri}` of link `{link}`: {reason}")]
    Mesh { link: String, uri: String, reason: String },
}
