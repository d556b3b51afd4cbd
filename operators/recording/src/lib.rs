//! The recording file format, in one place: the runtime writes it (`dataflow run --record`),
//! the runtime's replay, the `recorded-sensors` operator and the VLM's replay backend read it.
//!
//! A recording is an MCAP file with one channel per recorded node output, topic
//! `/<node>/<output>`, whose messages are the bodies of that output's frames (log time = publish
//! time of the frame). Native channels carry [`META_KIND_ID`] (the message kind's id); each may
//! have a Foxglove view channel beside it, marked with [`META_VIEW_OF`], which readers of native
//! messages skip.

use std::path::{Path, PathBuf};

pub mod integrity;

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

/// The metadata record that says how the recording was made (`dataflow run --record`): the
/// keys below, every value a string.
pub const RUN_METADATA: &str = "dataflow.run";
/// [`RUN_METADATA`] keys: the run's seed (decimal), its `--set` overrides (a JSON array of
/// strings, in order), the graph file as given to `run`, the run id, the coordinator's machine,
/// the `dataflow` version, and the git commit of the graph's folder (`unknown` outside a git
/// checkout; with `-dirty` when it had uncommitted changes).
pub const RUN_SEED: &str = "seed";
pub const RUN_OVERRIDES: &str = "overrides";
pub const RUN_GRAPH: &str = "graph";
pub const RUN_ID: &str = "run_id";
pub const RUN_MACHINE: &str = "machine";
pub const RUN_VERSION: &str = "dataflow_version";
pub const RUN_GIT_COMMIT: &str = "git_commit";
/// The attachment holding the resolved plan the run ran (JSON: every node, its config after
/// `extends`, `nodes`, `remove`, `set` and `--set`, its edges and transports): what `dataflow
/// replay REC` replays when no graph is given.
pub const PLAN_ATTACHMENT: &str = "dataflow/plan.json";
/// The attachment holding the graph file given to `run`, as written (its name follows).
pub const GRAPH_ATTACHMENT_PREFIX: &str = "dataflow/graph/";

/// How a recording was made: its [`RUN_METADATA`] record and its attachments (name, media
/// type, bytes), in file order. Both are empty for a recording made before they existed.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunInfo {
    pub metadata: std::collections::BTreeMap<String, String>,
    pub attachments: Vec<(String, String, Vec<u8>)>,
}

impl RunInfo {
    /// The bytes of the attachment called `name`.
    pub fn attachment(&self, name: &str) -> Option<&[u8]> {
        self.attachments.iter().find(|(n, _, _)| n == name).map(|(_, _, b)| b.as_slice())
    }
}

/// Reads how a recording was made. Scans the file's records in order, so it works on a file
/// whose writer was killed too (the run's records are written first).
pub fn read_run_info(path: &Path) -> Result<RunInfo, RecordingError> {
    // `run_info_in` runs the integrity check.
    run_info_in(&magic_checked(path)?, path)
}

/// [`read_run_info`] of a recording already in memory (`path` names it in errors).
pub fn run_info_in(bytes: &[u8], path: &Path) -> Result<RunInfo, RecordingError> {
    undamaged(bytes, path)?;
    let reader = mcap::read::LinearReader::new_with_options(bytes, mcap::read::Options::IgnoreEndMagic.into())
        .map_err(|e| RecordingError::NotMcap { path: path.into(), reason: e.to_string() })?;
    let mut info = RunInfo::default();
    for record in reader {
        let record = record.map_err(|source| RecordingError::Damaged { path: path.into(), source })?;
        match record {
            mcap::records::Record::Metadata(m) if m.name == RUN_METADATA => info.metadata = m.metadata,
            mcap::records::Record::Attachment { header, data, .. } => {
                info.attachments.push((header.name, header.media_type, data.into_owned()))
            }
            // The run's records come first; a chunk means the messages began.
            mcap::records::Record::Chunk { .. } if !info.metadata.is_empty() => break,
            _ => {}
        }
    }
    Ok(info)
}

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
    /// Found by [`integrity::verify_bytes`] before any reader sees the file.
    #[error("{}: {}", path.display(), what)]
    Corrupt { path: PathBuf, what: String },
}

/// A file's bytes, if it is an MCAP file (by its magic) with no damage [`integrity`] finds.
fn mcap_bytes(path: &Path) -> Result<Vec<u8>, RecordingError> {
    let bytes = magic_checked(path)?;
    undamaged(&bytes, path)?;
    Ok(bytes)
}

/// A file's bytes, if it starts with MCAP's magic.
fn magic_checked(path: &Path) -> Result<Vec<u8>, RecordingError> {
    let bytes = std::fs::read(path).map_err(|source| RecordingError::Io { path: path.into(), source })?;
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(RecordingError::NotMcap {
            path: path.into(),
            reason: "it does not start with MCAP's magic".into(),
        });
    }
    Ok(bytes)
}

/// The integrity check before the `mcap` crate's readers: they trust the file's lengths (a
/// damaged chunk size made one ask for 40 PB and abort the process; found by
/// `testkit/tests/fuzz.rs`), and they name no chunk.
fn undamaged(bytes: &[u8], path: &Path) -> Result<(), RecordingError> {
    let check = integrity::verify_bytes(bytes);
    if check.corruption.is_empty() {
        Ok(())
    } else {
        Err(RecordingError::Corrupt { path: path.into(), what: check.describe() })
    }
}

/// Reads every message of the native (non-view) channels of a recording, in log-time order.
pub fn read_messages(path: &Path) -> Result<Vec<RecordedMessage>, RecordingError> {
    let bytes = mcap_bytes(path)?;
    // Chunk CRCs checked: a damaged chunk is an error, not messages that differ.
    let stream = mcap::MessageStream::new_with_options(&bytes, mcap::read::Options::ValidateChunkCrcs.into())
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

    /// A file as `dataflow run --record` starts it: the run's record and attachments, then
    /// messages. Read back whole, and from the first part only (a writer killed mid-run).
    #[test]
    fn run_info_reads_back_from_whole_and_cut_files() {
        let dir = std::env::temp_dir().join(format!("dataflow-runinfo-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("run.mcap");
        let mut w =
            mcap::WriteOptions::new().create(std::io::BufWriter::new(std::fs::File::create(&path).unwrap())).unwrap();
        let metadata = [(RUN_SEED, "7"), (RUN_OVERRIDES, r#"["a.b=1"]"#)].map(|(k, v)| (k.to_string(), v.to_string()));
        w.write_metadata(&mcap::records::Metadata { name: RUN_METADATA.into(), metadata: metadata.into() }).unwrap();
        let attachment = mcap::Attachment {
            log_time: 1,
            create_time: 1,
            name: PLAN_ATTACHMENT.into(),
            media_type: "application/json".into(),
            data: std::borrow::Cow::Borrowed(b"{\"nodes\": []}"),
        };
        w.attach(&attachment).unwrap();
        let schema = w.add_schema("Counter", "jsonschema", b"{}").unwrap();
        let channel = w.add_channel(schema, "/a/b", "json", &Default::default()).unwrap();
        for i in 0..100u64 {
            let header =
                mcap::records::MessageHeader { channel_id: channel, sequence: i as u32, log_time: i, publish_time: i };
            w.write_to_known_channel(&header, b"{\"value\": 1}").unwrap();
        }
        w.finish().unwrap();
        drop(w);
        let info = read_run_info(&path).unwrap();
        assert_eq!(info.metadata.get(RUN_SEED).map(String::as_str), Some("7"));
        assert_eq!(info.attachment(PLAN_ATTACHMENT), Some(&b"{\"nodes\": []}"[..]));
        // Cut after the attachment: no summary, no end magic.
        let bytes = std::fs::read(&path).unwrap();
        let cut = dir.join("cut.mcap");
        std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
        let info = read_run_info(&cut).unwrap();
        assert_eq!(info.metadata.get(RUN_OVERRIDES).map(String::as_str), Some(r#"["a.b=1"]"#));
        assert!(info.attachment(PLAN_ATTACHMENT).is_some());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn topics_are_node_slash_output() {
        assert_eq!(topic("sim", "rgb"), "/sim/rgb");
    }
}
