//! Is a recording whole, and what of it can be read: every chunk's CRC checked, the data
//! section's CRC, the attachments', and whether the writer finalised the file (summary, footer,
//! end magic) or was killed. Then [`recover`]: a finalised copy with every message of the
//! complete, intact chunks.
//!
//! Why our own walk over the records: the streaming readers check chunk CRCs only on request and
//! name neither the chunk nor its offset, and the summary-based reader (`record-info`) never
//! reads the chunks at all. A file with three flipped bytes was then blamed on an operator by
//! `replay` ("backproject DIFFERS"), and a file whose writer was killed was "Bad magic number".
//! The format is the MCAP spec's: magic, then records `opcode u8, length u64 LE, body`.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Record};

const OP_MESSAGE: u8 = 0x05;
const OP_CHUNK: u8 = 0x06;
const OP_ATTACHMENT: u8 = 0x09;
const OP_DATA_END: u8 = 0x0F;
const OP_FOOTER: u8 = 0x02;

/// What is wrong with a recording's bytes, with where.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Corruption {
    #[error("chunk {chunk} at byte {offset}: its CRC is {saved:#010x}, its content's is {computed:#010x}")]
    ChunkCrc { chunk: usize, offset: u64, saved: u32, computed: u32 },
    #[error("chunk {chunk} at byte {offset}: {reason}")]
    ChunkUnreadable { chunk: usize, offset: u64, reason: String },
    #[error("attachment `{name}` at byte {offset}: its CRC is {saved:#010x}, its content's is {computed:#010x}")]
    AttachmentCrc { name: String, offset: u64, saved: u32, computed: u32 },
    #[error("record at byte {offset} (opcode {opcode:#04x}): {reason}")]
    Record { offset: u64, opcode: u8, reason: String },
    #[error("the data section's CRC is {saved:#010x}, its bytes' is {computed:#010x}")]
    DataSectionCrc { saved: u32, computed: u32 },
}

/// The check of a recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Integrity {
    /// Summary, footer and end magic written: the writer finished.
    pub finalised: bool,
    /// Chunks that are complete and intact.
    pub chunks: usize,
    /// Messages in them (and outside chunks).
    pub messages: u64,
    /// Where the file stops being readable, when it is cut short (a killed writer): the byte
    /// offset of its incomplete record.
    pub cut_at: Option<u64>,
    /// Every damage found.
    pub corruption: Vec<Corruption>,
}

impl Integrity {
    /// One line for a terminal.
    pub fn describe(&self) -> String {
        if let Some(c) = self.corruption.first() {
            let more = if self.corruption.len() > 1 {
                format!(" (and {} more)", self.corruption.len() - 1)
            } else {
                String::new()
            };
            return format!("CORRUPT: {c}{more}: the file is damaged (not a difference of any operator)");
        }
        if !self.finalised {
            return format!(
                "NOT FINALISED (its writer was killed or is still writing{}): {} messages in {} complete chunks are readable; \
                 `dataflow recover IN OUT` writes a finalised copy of them",
                self.cut_at.map(|o| format!("; cut at byte {o}")).unwrap_or_default(),
                self.messages,
                self.chunks
            );
        }
        format!("intact: {} messages in {} chunks, every CRC checked", self.messages, self.chunks)
    }

    pub fn is_whole(&self) -> bool {
        self.finalised && self.corruption.is_empty()
    }
}

/// One top-level record: where, what, its body.
struct RawRecord<'a> {
    offset: u64,
    opcode: u8,
    body: &'a [u8],
}

/// The top-level records of `bytes` (after the magic) up to the first that is cut short, and
/// that offset if any. The end magic after the footer stops the walk.
fn records(bytes: &[u8]) -> (Vec<RawRecord<'_>>, Option<u64>) {
    let mut out = Vec::new();
    let mut pos = mcap::MAGIC.len();
    loop {
        if pos == bytes.len() {
            return (out, Some(pos as u64));
        }
        if bytes.len() - pos == mcap::MAGIC.len() && &bytes[pos..] == mcap::MAGIC {
            return (out, None);
        }
        if bytes.len() - pos < 9 {
            return (out, Some(pos as u64));
        }
        let opcode = bytes[pos];
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().expect("8 bytes"));
        let start = pos + 9;
        let Some(end) = usize::try_from(len).ok().and_then(|l| start.checked_add(l)).filter(|&e| e <= bytes.len())
        else {
            return (out, Some(pos as u64));
        };
        out.push(RawRecord { offset: pos as u64, opcode, body: &bytes[start..end] });
        pos = end;
    }
}

/// The largest uncompressed chunk read (1 GiB).
pub const MAX_CHUNK_BYTES: usize = 1 << 30;

/// The records inside a chunk body, decompressed and CRC-checked.
fn chunk_records(body: &[u8]) -> Result<(Vec<u8>, u32, u32), String> {
    let mut r = Reader { b: body, at: 0 };
    let _start = r.u64()?;
    let _end = r.u64()?;
    let uncompressed_size = r.u64()?;
    let saved = r.u32()?;
    let compression = r.string()?;
    let len = r.u64()?;
    let data = r.take(usize::try_from(len).map_err(|_| "records length overflows".to_string())?)?;
    let size = usize::try_from(uncompressed_size).map_err(|_| "uncompressed size overflows".to_string())?;
    // Our chunks are 4 MiB; other writers' are rarely more than tens. A damaged size is not
    // allocated.
    if size > MAX_CHUNK_BYTES {
        return Err(format!("uncompressed size {size} is more than this reader takes ({MAX_CHUNK_BYTES} bytes)"));
    }
    let plain = match compression.as_str() {
        "" => data.to_vec(),
        "zstd" => zstd::bulk::decompress(data, size).map_err(|e| format!("zstd: {e}"))?,
        other => return Err(format!("compression `{other}` is not one this reader takes (zstd or none)")),
    };
    if plain.len() != size {
        return Err(format!("{} bytes uncompressed, its header says {size}", plain.len()));
    }
    let computed = crc32fast::hash(&plain);
    Ok((plain, saved, computed))
}

struct Reader<'a> {
    b: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.b.len()).ok_or("record ends early")?;
        let out = &self.b[self.at..end];
        self.at = end;
        Ok(out)
    }
    fn u64(&mut self) -> Result<u64, String> {
        Ok(u64::from_le_bytes(self.take(8)?.try_into().expect("8 bytes")))
    }
    fn u32(&mut self) -> Result<u32, String> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().expect("4 bytes")))
    }
    fn string(&mut self) -> Result<String, String> {
        let n = self.u32()? as usize;
        String::from_utf8(self.take(n)?.to_vec()).map_err(|_| "a string is not UTF-8".to_string())
    }
}

/// Inner records of a decompressed chunk: (opcode, body).
fn inner(plain: &[u8]) -> Result<Vec<(u8, &[u8])>, String> {
    let mut out = Vec::new();
    let mut pos = 0;
    while pos < plain.len() {
        if plain.len() - pos < 9 {
            return Err("a record inside is cut short".into());
        }
        let op = plain[pos];
        let len = u64::from_le_bytes(plain[pos + 1..pos + 9].try_into().expect("8 bytes"));
        let end = usize::try_from(len).ok().and_then(|l| (pos + 9).checked_add(l)).filter(|&e| e <= plain.len());
        let end = end.ok_or("a record inside overruns the chunk")?;
        out.push((op, &plain[pos + 9..end]));
        pos = end;
    }
    Ok(out)
}

/// Checks a recording in memory.
pub fn verify_bytes(bytes: &[u8]) -> Integrity {
    let mut report = Integrity { finalised: false, chunks: 0, messages: 0, cut_at: None, corruption: Vec::new() };
    if !bytes.starts_with(mcap::MAGIC) {
        report.corruption.push(Corruption::Record {
            offset: 0,
            opcode: 0,
            reason: "no MCAP magic at the start".into(),
        });
        return report;
    }
    let (recs, cut) = records(bytes);
    report.cut_at = cut;
    let (mut data_end, mut footer) = (false, false);
    let mut chunk = 0;
    for rec in &recs {
        match rec.opcode {
            OP_CHUNK => {
                match chunk_records(rec.body) {
                    Err(reason) => {
                        report.corruption.push(Corruption::ChunkUnreadable { chunk, offset: rec.offset, reason })
                    }
                    Ok((_, saved, computed)) if saved != 0 && saved != computed => {
                        report.corruption.push(Corruption::ChunkCrc { chunk, offset: rec.offset, saved, computed })
                    }
                    Ok((plain, _, _)) => match inner(&plain) {
                        Err(reason) => {
                            report.corruption.push(Corruption::ChunkUnreadable { chunk, offset: rec.offset, reason })
                        }
                        Ok(list) => {
                            report.chunks += 1;
                            report.messages += list.iter().filter(|(op, _)| *op == OP_MESSAGE).count() as u64;
                        }
                    },
                }
                chunk += 1;
            }
            OP_MESSAGE => report.messages += 1,
            OP_ATTACHMENT if rec.body.len() >= 4 => {
                let (content, crc) = rec.body.split_at(rec.body.len() - 4);
                let saved = u32::from_le_bytes(crc.try_into().expect("4 bytes"));
                let computed = crc32fast::hash(content);
                if saved != 0 && saved != computed {
                    let name = mcap::parse_record(rec.opcode, rec.body)
                        .ok()
                        .and_then(|r| match r {
                            Record::Attachment { header, .. } => Some(header.name),
                            _ => None,
                        })
                        .unwrap_or_else(|| "?".into());
                    report.corruption.push(Corruption::AttachmentCrc { name, offset: rec.offset, saved, computed });
                }
            }
            OP_DATA_END => {
                data_end = true;
                if rec.body.len() >= 4 {
                    let saved = u32::from_le_bytes(rec.body[..4].try_into().expect("4 bytes"));
                    let computed = crc32fast::hash(&bytes[..rec.offset as usize]);
                    if saved != 0 && saved != computed {
                        report.corruption.push(Corruption::DataSectionCrc { saved, computed });
                    }
                }
            }
            OP_FOOTER => footer = true,
            _ => {}
        }
    }
    // A killed writer never wrote the end magic: a file that ends with it but cannot be walked
    // to it has a damaged record length.
    if let Some(at) = cut
        && bytes.len() >= 2 * mcap::MAGIC.len()
        && bytes.ends_with(mcap::MAGIC)
    {
        let opcode = bytes.get(at as usize).copied().unwrap_or(0);
        report.corruption.push(Corruption::Record {
            offset: at,
            opcode,
            reason: "its length runs past the records that follow it, in a file with its end magic: a damaged length"
                .into(),
        });
    }
    report.finalised = data_end && footer && cut.is_none();
    report
}

/// Checks the recording at `path`.
pub fn verify(path: &Path) -> Result<Integrity, crate::RecordingError> {
    let bytes = std::fs::read(path).map_err(|source| crate::RecordingError::Io { path: path.into(), source })?;
    Ok(verify_bytes(&bytes))
}

/// What [`recover`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct Recovered {
    pub messages: u64,
    pub chunks: usize,
    /// Chunks left out: damaged.
    pub chunks_dropped: usize,
    pub out: PathBuf,
}

/// Writes a finalised copy of the recording at `input` to `output` (which must not exist): its
/// metadata and attachments, and every message of its complete, intact chunks (and those
/// outside chunks), with their channels and schemas; a summary the official readers open.
pub fn recover(input: &Path, output: &Path) -> Result<Recovered, String> {
    let bytes = std::fs::read(input).map_err(|e| format!("cannot read {}: {e}", input.display()))?;
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(format!("{} is not an MCAP file: it does not start with MCAP's magic", input.display()));
    }
    if output.exists() {
        return Err(format!("{} exists: recover writes a new file", output.display()));
    }
    let file = std::fs::File::create(output).map_err(|e| format!("cannot create {}: {e}", output.display()))?;
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .profile("dataflow")
        .library(concat!("dataflow recover ", env!("CARGO_PKG_VERSION")))
        .create(std::io::BufWriter::new(file))
        .map_err(|e| format!("starting the copy: {e}"))?;
    let mut copy = Copy::default();
    let mut report = Recovered { messages: 0, chunks: 0, chunks_dropped: 0, out: output.to_path_buf() };
    let (recs, _cut) = records(&bytes);
    let fail = |e: mcap::McapError| format!("writing {}: {e}", output.display());
    for rec in &recs {
        match rec.opcode {
            OP_CHUNK => {
                let intact =
                    chunk_records(rec.body).ok().filter(|(_, saved, computed)| *saved == 0 || saved == computed);
                let list = intact.as_ref().and_then(|(plain, _, _)| inner(plain).ok());
                match list {
                    None => report.chunks_dropped += 1,
                    Some(list) => {
                        report.chunks += 1;
                        for (op, body) in list {
                            if let Ok(r) = mcap::parse_record(op, body) {
                                report.messages += copy.record(&mut w, r).map_err(fail)?;
                            }
                        }
                    }
                }
            }
            OP_DATA_END | OP_FOOTER => break,
            _ => {
                if let Ok(r) = mcap::parse_record(rec.opcode, rec.body) {
                    report.messages += copy.record(&mut w, r).map_err(fail)?;
                }
            }
        }
    }
    w.finish().map_err(fail)?;
    Ok(report)
}

/// The copy's schema and channel ids, by the original's.
#[derive(Default)]
struct Copy {
    schemas: BTreeMap<u16, u16>,
    channels: BTreeMap<u16, u16>,
}

impl Copy {
    /// Writes one record of the original to the copy; 1 if it was a message.
    fn record<W: std::io::Write + std::io::Seek>(
        &mut self,
        w: &mut mcap::Writer<W>,
        r: Record<'_>,
    ) -> mcap::McapResult<u64> {
        match r {
            Record::Schema { header, data } => {
                let id = w.add_schema(&header.name, &header.encoding, &data)?;
                self.schemas.insert(header.id, id);
            }
            Record::Channel(c) => {
                let schema = if c.schema_id == 0 { 0 } else { self.schemas.get(&c.schema_id).copied().unwrap_or(0) };
                let id = w.add_channel(schema, &c.topic, &c.message_encoding, &c.metadata)?;
                self.channels.insert(c.id, id);
            }
            Record::Message { header, data } => {
                // A message before its channel cannot be placed: the writer wrote channels first.
                if let Some(&channel_id) = self.channels.get(&header.channel_id) {
                    w.write_to_known_channel(&MessageHeader { channel_id, ..header }, &data)?;
                    return Ok(1);
                }
            }
            Record::Metadata(m) => w.write_metadata(&m)?,
            Record::Attachment { header, data, .. } => w.attach(&mcap::Attachment {
                log_time: header.log_time,
                create_time: header.create_time,
                name: header.name,
                media_type: header.media_type,
                data: Cow::Borrowed(&data),
            })?,
            _ => {}
        }
        Ok(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A recording as the recorder writes it: run metadata, then messages in several chunks.
    fn recording(path: &Path, messages: u32) {
        let mut w = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(2048))
            .create(std::io::BufWriter::new(std::fs::File::create(path).unwrap()))
            .unwrap();
        let metadata = [("seed", "7")].map(|(k, v)| (k.to_string(), v.to_string()));
        w.write_metadata(&mcap::records::Metadata { name: crate::RUN_METADATA.into(), metadata: metadata.into() })
            .unwrap();
        let schema = w.add_schema("Counter", "jsonschema", b"{}").unwrap();
        let channel = w.add_channel(schema, "/a/value", "json", &Default::default()).unwrap();
        for i in 0..messages {
            let h = MessageHeader { channel_id: channel, sequence: i, log_time: i as u64, publish_time: i as u64 };
            w.write_to_known_channel(
                &h,
                format!("{{\"value\": {i}, \"pad\": \"{}\"}}", "x".repeat(i as usize % 50)).as_bytes(),
            )
            .unwrap();
        }
        w.finish().unwrap();
    }

    fn dir() -> PathBuf {
        let d = std::env::temp_dir().join(format!(
            "dataflow-integrity-{}-{:?}",
            std::process::id(),
            std::thread::current().id()
        ));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn an_intact_file_checks_and_flipped_bytes_are_found_in_their_chunk() {
        let d = dir();
        let path = d.join("run.mcap");
        recording(&path, 400);
        let ok = verify(&path).unwrap();
        assert!(ok.is_whole(), "{ok:?}");
        assert_eq!(ok.messages, 400);
        assert!(ok.chunks > 3, "{ok:?}");
        // Three bytes flipped anywhere in the data section: found (the data section's CRC at
        // least), never a panic.
        let original = std::fs::read(&path).unwrap();
        let data_end = records(&original).0.iter().find(|r| r.opcode == OP_DATA_END).unwrap().offset as usize;
        for at in (16..data_end - 3).step_by(97) {
            let mut bytes = original.clone();
            bytes[at..at + 3].iter_mut().for_each(|b| *b ^= 0xFF);
            let i = verify_bytes(&bytes);
            assert!(!i.corruption.is_empty(), "flipped at {at}: {i:?}");
        }
        // Three bytes flipped inside a chunk's compressed data: that chunk, by number and offset.
        let mut bytes = original.clone();
        let chunk = records(&original)
            .0
            .iter()
            .filter(|r| r.opcode == OP_CHUNK)
            .nth(3)
            .map(|r| (r.offset, r.body.len()))
            .unwrap();
        let mid = chunk.0 as usize + 9 + chunk.1 / 2;
        for b in &mut bytes[mid..mid + 3] {
            *b ^= 0xFF;
        }
        let bad = verify_bytes(&bytes);
        assert!(!bad.corruption.is_empty(), "{bad:?}");
        assert!(
            matches!(bad.corruption[0], Corruption::ChunkCrc { .. } | Corruption::ChunkUnreadable { .. }),
            "{bad:?}"
        );
        assert!(bad.describe().starts_with(&format!("CORRUPT: chunk 3 at byte {}", chunk.0)), "{}", bad.describe());
        assert!(bad.describe().contains("not a difference of any operator"));
        // Recovery keeps every intact chunk.
        let flipped = d.join("flipped.mcap");
        std::fs::write(&flipped, &bytes).unwrap();
        let out = d.join("flipped-recovered.mcap");
        let r = recover(&flipped, &out).unwrap();
        assert_eq!(r.chunks_dropped, 1, "{r:?}");
        assert!(r.messages > 300 && r.messages < 400, "{r:?}");
        assert!(verify(&out).unwrap().is_whole());
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_cut_file_is_not_finalised_and_recovers_its_complete_chunks() {
        let d = dir();
        let path = d.join("run.mcap");
        recording(&path, 400);
        let bytes = std::fs::read(&path).unwrap();
        let whole = verify_bytes(&bytes);
        // Cut at every tenth of the file: never a panic, never corruption, the count never grows.
        let mut last = 0;
        for tenth in 1..10 {
            let cut = &bytes[..bytes.len() * tenth / 10];
            let i = verify_bytes(cut);
            assert!(!i.finalised && i.corruption.is_empty(), "{tenth}: {i:?}");
            assert!(i.messages >= last && i.messages <= whole.messages, "{tenth}: {i:?}");
            assert!(i.describe().starts_with("NOT FINALISED"), "{}", i.describe());
            last = i.messages;
        }
        let cut_path = d.join("cut.mcap");
        std::fs::write(&cut_path, &bytes[..bytes.len() * 7 / 10]).unwrap();
        let before = verify(&cut_path).unwrap();
        let out = d.join("recovered.mcap");
        let r = recover(&cut_path, &out).unwrap();
        assert_eq!((r.messages, r.chunks), (before.messages, before.chunks));
        let after = verify(&out).unwrap();
        assert!(after.is_whole() && after.messages == before.messages, "{after:?}");
        // The run's records survive; the copy reads like any recording.
        assert_eq!(crate::read_run_info(&out).unwrap().metadata.get("seed").map(String::as_str), Some("7"));
        assert_eq!(crate::read_messages(&out).unwrap().len() as u64, before.messages);
        // Not over an existing file; not from a file that is no MCAP.
        assert!(recover(&cut_path, &out).unwrap_err().contains("exists"));
        std::fs::write(d.join("x.mcap"), b"hello").unwrap();
        assert!(recover(&d.join("x.mcap"), &d.join("y.mcap")).unwrap_err().contains("not an MCAP file"));
        assert!(verify_bytes(b"hello").corruption.len() == 1);
        let _ = std::fs::remove_dir_all(&d);
    }
}
