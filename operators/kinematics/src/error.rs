//! Errors of loading the robot model: each names the file, link or joint at fault, or the
//! config field when a setting does not fit the model.

use std::path::PathBuf;

use dataflow_api::ConfigError;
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
    /// A setting the config's own rules refuse, or one that does not fit the model (a
    /// configuration outside the joint limits, a joint the URDF does not have).
    #[error("{0}")]
    Config(#[from] ConfigError),
}

impl ModelError {
    /// The same error with a [`ModelError::Config`] path inside the config's field `prefix`.
    pub fn within(self, prefix: &str) -> Self {
        match self {
            ModelError::Config(e) => ModelError::Config(e.within(prefix)),
            other => other,
        }
    }

    /// This error as a node's config error. A fault of the URDF or its meshes is the config's
    /// `urdf_path` when the config names the file (`urdf_configured`); otherwise the file came
    /// from the environment (`$TIAGO_URDF`, the venv) and the error is the config's as a whole.
    pub fn into_config_error(self, urdf_configured: bool) -> ConfigError {
        match self {
            ModelError::Config(e) => e,
            e if urdf_configured => ConfigError::at("urdf_path", e.to_string()),
            e => ConfigError::new(e.to_string()),
        }
    }
}
