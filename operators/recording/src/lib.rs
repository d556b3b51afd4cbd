//! The recording file format, in one place: the runtime writes it (`dataflow run --record`),
//! the runtime's replay, the `recorded-sensors` operator and the VLM's replay backend read it.
//!
//! A recording is an MCAP file with one channel per recorded node output, topic
//! `/<node>/<output>`, whose messages are the bodies of that output's frames (log time = publish
//! time of the frame). Native channels carry [`META_KIND_ID`] (the message kind's id); each may
//! have a Foxglove view channel beside it, marked with [`META_VIEW_OF`], which readers of native
//! messages skip.

use std::path::{Path, PathBuf};

/// Channel metadata: the node that published the channel.
pub const META_NODE: &str = "node";
/// Channel metadata: the node's output.
pub const META_OUTPUT: &str = "output";
/// Channel metadata: the node's operator (or program).
pub const META_OPERATOR: &str = "operator";
/// Channel metadata of a native channel: the message kind's id (decimal).
pub const META_KIND_ID: &str = "kind_id";
/// Channel metadata of a view channel: the native topic it shows.
pub const META_VIEW_OF: &str = "view_of";
/// Channel metadata: the machine whose node published the channel (`deploy.machine`).
pub const META_MACHINE: &str = "machine";
/// Channel metadata: that machine's clock minus the coordinator's, in nanoseconds, as measured
/// at the start of the run, and the bound of that estimate's error. Log times are on the
/// coordinator's clock (`log_time = publish_time - offset`); publish times are the machine's.
pub const META_CLOCK_OFFSET_NS: &str = "clock_offset_ns";
pub const META_CLOCK_UNCERTAINTY_NS: &str = "clock_uncertainty_ns";

/// The topic of a node's output.
pub fn topic(node: &str, output: &str) -> String {
    format!("/{node}/{output}")
}

/// One recorded message, read back.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedMessage {
    pub topic: String,
    pub kind_id: Option<u16>,
    pub log_time: u64,
    pub body: Vec<u8>,
}

/// Why a recording could not be read.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("cannot read {}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{} is not an MCAP file: {reason}", path.display())]
    NotMcap { path: PathBuf, reason: String },
    #[error("{}: damaged message: {source}", path.display())]
    Damaged { path: PathBuf, source: mcap::McapError },
}

/// Reads every message of the native (non-view) channels of a recording, in log-time order.
pub fn read_messages(path: &Path) -> Result<Vec<RecordedMessage>, RecordingError> {
    let bytes = std::fs::read(path).map_err(|source| RecordingError::Io { path: path.into(), source })?;
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(RecordingError::NotMcap {
            path: path.into(),
            reason: "it does not start with MCAP's magic".into(),
        });
    }
    let stream = mcap::MessageStream::new(&bytes)
        .map_err(|e| RecordingError::NotMcap { path: path.into(), reason: e.to_string() })?;
    let mut out = Vec::new();
    for m in stream {
        let m = m.map_err(|source| RecordingError::Damaged { path: path.into(), source })?;
        if m.channel.metadata.contains_key(META_VIEW_OF) {
            continue;
        }
        out.push(RecordedMessage {
            topic: m.channel.topic.clone(),
            kind_id: m.channel.metadata.get(META_KIND_ID).and_then(|k| k.parse().ok()),
            log_time: m.log_time,
            body: m.data.into_owned(),
        });
    }
    out.sort_by_key(|m| m.log_time);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_and_foreign_files_are_named_errors() {
        let missing = read_messages(Path::new("/nonexistent/run.mcap")).unwrap_err();
        assert!(missing.to_string().contains("cannot read /nonexistent/run.mcap"), "{missing}");
        let dir = std::env::temp_dir().join(format!("dataflow-recording-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let text = dir.join("not.mcap");
        std::fs::write(&text, b"nodes: []\n").unwrap();
        let e = read_messages(&text).unwrap_err();
        assert!(e.to_string().contains("is not an MCAP file"), "{e}");
    }

    #[test]
    fn topics_are_node_slash_output() {
        assert_eq!(topic("sim", "rgb"), "/sim/rgb");
    }
}
