//! Fuzzing of every parser of outside input, on stable Rust, in the test suite: seeded
//! mutations (bit flips, cuts, insertions, repeated and dropped spans, splices of other inputs)
//! of real inputs, bounded by a number of cases, never by time. Target: no panic; every
//! rejection a typed error. A failure prints the seed and the case to reproduce it.
//!
//! Our own mutator on the workspace's seeded generator (`dataflow_api::rng::SplitMix64`) rather
//! than `proptest` or `bolero`: a dev-dependency is built with the test binaries, and a crate
//! that turns on a feature of a shared dependency changes the product binaries the whole-graph
//! tests run (the `jsonschema` crate's `serde_json/float_roundtrip` changed every parsed JSON
//! float by up to one ulp, and with it the recorded trials).
//!
//! `FUZZ_CASES=N` sets the cases per target (CI: the default below); the longer run is
//! `FUZZ_CASES=20000 cargo test --release -p dataflow-testkit --test fuzz -- --nocapture`, which
//! prints the count of inputs of each target.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};

use dataflow_api::message::{BodyEncoding, Decode, kinds};
use dataflow_api::messages::*;
use dataflow_api::rng::SplitMix64;

const DEFAULT_CASES: usize = 300;

fn cases() -> usize {
    std::env::var("FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(DEFAULT_CASES)
}

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A mutation of `seed_input`: 1-4 edits, or a splice with `other`.
fn mutate(rng: &mut SplitMix64, input: &[u8], other: &[u8]) -> Vec<u8> {
    let mut out = input.to_vec();
    let edits = 1 + rng.below(4);
    for _ in 0..edits {
        let len = out.len();
        let at = if len == 0 { 0 } else { rng.below(len) };
        match rng.below(7) {
            0 if len > 0 => out[at] ^= 1 << rng.below(8),
            1 if len > 0 => out[at] = rng.next_u64() as u8,
            2 => out.truncate(at),
            3 => {
                let n = 1 + rng.below(8);
                for _ in 0..n {
                    out.insert(
                        at.min(out.len()),
                        [b'{', b'}', b'[', b']', b':', b',', b'"', b'-', b'9', 0xFF, b'\n', b' '][rng.below(12)],
                    );
                }
            }
            4 if len > 1 => {
                let end = (at + 1 + rng.below(64)).min(len);
                out.drain(at..end);
            }
            5 if len > 1 => {
                let end = (at + 1 + rng.below(64)).min(len);
                let span = out[at..end].to_vec();
                let to = rng.below(out.len());
                out.splice(to..to, span);
            }
            _ if !other.is_empty() => {
                let from = rng.below(other.len());
                let end = (from + 1 + rng.below(256)).min(other.len());
                out.splice(at.min(out.len())..at.min(out.len()), other[from..end].iter().copied());
            }
            _ => {}
        }
    }
    out
}

/// Runs `check` on `cases()` mutations of the corpus; a panic fails with the seed and case.
fn fuzz(target: &str, corpus: &[Vec<u8>], check: impl FnMut(&[u8])) -> usize {
    fuzz_n(target, corpus, cases(), check)
}

/// [`fuzz`] with `n` cases.
fn fuzz_n(target: &str, corpus: &[Vec<u8>], n: usize, mut check: impl FnMut(&[u8])) -> usize {
    assert!(!corpus.is_empty(), "{target}: empty corpus");
    for case in 0..n {
        let mut rng = SplitMix64::for_query(case as u64, target);
        let input = &corpus[rng.below(corpus.len())];
        let other = &corpus[rng.below(corpus.len())];
        let bytes = if case < corpus.len() { corpus[case].clone() } else { mutate(&mut rng, input, other) };
        if catch_unwind(AssertUnwindSafe(|| check(&bytes))).is_err() {
            panic!("{target}: case {case} panicked on {} bytes: {:?}", bytes.len(), String::from_utf8_lossy(&bytes));
        }
    }
    eprintln!("fuzz {target}: {n} inputs, 0 panics");
    n
}

fn files(dir: &Path, ext: &str) -> Vec<Vec<u8>> {
    let mut out: Vec<Vec<u8>> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == ext))
        .map(|p| std::fs::read(p).unwrap())
        .collect();
    out.sort();
    out
}

#[test]
fn graph_files_and_overrides() {
    let registry = dataflow::registry();
    let mut corpus = files(&repo().join("tests/graphs"), "yml");
    corpus.extend(files(&repo().join("graphs"), "yml"));
    corpus.push(std::fs::read(repo().join("dataflow.yml")).unwrap());
    fuzz("graph file", &corpus, |bytes| {
        let text = String::from_utf8_lossy(bytes);
        // A plan or diagnostics, each with a message.
        if let Err(diags) = dataflow_runtime::validate::validate_text(&text, &repo(), &registry) {
            assert!(diags.iter().all(|d| !d.message.is_empty()));
        }
    });
    // `--set` strings and extensions on the default graph.
    let dir = std::env::temp_dir().join(format!("dataflow-fuzz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let sets: Vec<Vec<u8>> = [
        "sim.width=320",
        "executor.episodes=[{task: open_cabinet, trial: 3}]",
        "sampler.sampler.alpha={fixed: 0.5}",
        "vlm.openai.base_url=http://127.0.0.1:8000",
        "renderer.map.labels=at_points",
    ]
    .iter()
    .map(|s| s.as_bytes().to_vec())
    .collect();
    let main = repo().join("dataflow.yml");
    fuzz("--set override", &sets, |bytes| {
        let set = String::from_utf8_lossy(bytes).into_owned();
        let _ = dataflow_runtime::plan::load_with_overrides(&main, &registry, &[set]);
    });
    let extensions: Vec<Vec<u8>> = files(&repo().join("graphs"), "yml")
        .into_iter()
        .filter(|t| t.starts_with(b"#") || t.windows(8).any(|w| w == b"extends:"))
        .map(|t| String::from_utf8_lossy(&t).replace("../dataflow.yml", &main.display().to_string()).into_bytes())
        .collect();
    let file = dir.join("extension.yml");
    fuzz("graph extension", &extensions, |bytes| {
        std::fs::write(&file, bytes).unwrap();
        let _ = dataflow_runtime::compose::compose(&file, &[]);
    });
    let _ = std::fs::remove_dir_all(&dir);
}

/// Decodes `body` as the message type of kind `id`: a typed error or a value, never a panic.
fn decode_kind(id: u16, body: &[u8]) {
    macro_rules! try_types {
        ($($t:ty),* $(,)?) => {
            $(if <$t as dataflow_api::message::Message>::KIND.id == id { let _ = <$t>::decode_body(body); return; })*
        };
    }
    use executor::*;
    use kinematics::*;
    use perception::*;
    use planning::*;
    use projection::*;
    use sensor::*;
    use sim::*;
    use test::*;
    use vlm::*;
    try_types!(
        ArrowSet,
        BasePlacement,
        CameraInfo,
        CandidateRanking,
        CandidateSet,
        Counter,
        DecisionSummary,
        DepthImage,
        DirectionDecision,
        DirectionRequest,
        EncodedImage,
        Footprint,
        FrameDigest,
        GroundTruth,
        Image,
        Keypoints,
        LocalMap,
        Mask,
        MaskInfo,
        NavigationPlan,
        OccupancyGrid,
        Outcome,
        ParsedInstruction,
        PointChoice,
        PointRequest,
        Points,
        Pose2,
        Ranking,
        RankingRequest,
        ReachabilityQuery,
        ReachabilityResult,
        RobotShapes,
        RoundRecord,
        Segmentation,
        SimCommand,
        Task,
        TrialReport,
        ValidationRequest,
        ValidationResult,
        VlmAnswer,
        VlmQuery,
    );
    panic!("kind {id} has no type in this fuzz list: add it");
}

#[test]
fn wire_frames_of_every_kind() {
    // Real bodies of every recorded kind, from the reference recordings.
    let mut by_kind: std::collections::BTreeMap<u16, Vec<Vec<u8>>> = Default::default();
    for f in ["open_cabinet_t0_320x180.mcap", "throw_can_t0_320x180.mcap"] {
        for m in dataflow_recording::read_messages(&repo().join("recordings").join(f)).unwrap() {
            if let Some(k) = m.kind_id {
                let list = by_kind.entry(k).or_default();
                if list.len() < 3 {
                    list.push(m.body);
                }
            }
        }
    }
    let mut total = 0;
    for kind in kinds() {
        let mut corpus = by_kind.remove(&kind.id).unwrap_or_default();
        if corpus.is_empty() {
            corpus.push(match kind.encoding {
                BodyEncoding::Json => b"{}".to_vec(),
                _ => vec![0u8; 32],
            });
        }
        let id = kind.id;
        total += fuzz(&format!("{} body", kind.name), &corpus, |body| decode_kind(id, body));
        // Framed: the header parsed first, as every receiver does.
        let framed: Vec<Vec<u8>> = corpus
            .iter()
            .map(|b| {
                let h = dataflow_api::frame::FrameHeader { kind: id, flags: 0, seq: 1, publish_time_ns: 1 };
                dataflow_api::frame::encode_frame(&h, b)
            })
            .collect();
        total += fuzz(&format!("{} frame", kind.name), &framed, |frame| {
            if let Ok((h, body)) = dataflow_api::frame::FrameHeader::parse(frame)
                && !h.is_end_of_stream()
                && h.kind == id
            {
                decode_kind(id, body);
            }
        });
    }
    assert!(total > 0);
}

#[test]
fn recordings_in_every_reading_path() {
    let corpus: Vec<Vec<u8>> = ["throw_can_t0_320x180.mcap"]
        .iter()
        .map(|f| std::fs::read(repo().join("recordings").join(f)).unwrap())
        .collect();
    let dir = std::env::temp_dir().join(format!("dataflow-fuzz-mcap-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (file, out) = (dir.join("in.mcap"), dir.join("out.mcap"));
    // Whole files are slow to rewrite: a tenth of the cases.
    let n = (cases() / 10).max(20);
    fuzz_n("recording", &corpus, n, |bytes| {
        let i = dataflow_recording::integrity::verify_bytes(bytes);
        assert!(!i.describe().is_empty());
        std::fs::write(&file, bytes).unwrap();
        let _ = dataflow_recording::read_messages(&file);
        let _ = dataflow_recording::read_run_info(&file);
        let _ = std::fs::remove_file(&out);
        let _ = dataflow_recording::integrity::recover(&file, &out);
        if out.exists() {
            assert!(
                dataflow_recording::integrity::verify(&out).unwrap().corruption.is_empty(),
                "a recovered copy is intact"
            );
        }
        let _ = dataflow_runtime::record::info(&file);
    });
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn vlm_answers() {
    use dataflow_api::messages::vlm::QueryKind;
    use dataflow_vlm::answer::{Expected, parse_answer};
    let corpus: Vec<Vec<u8>> = [
        r#"{"part": "handle", "reasoning": "the handle faces the robot", "direction": 6}"#,
        r#"```json
{"reasoning": "closest to the handle", "point": 3}
```"#,
        r#"{"reasoning": "near and reachable", "ranking": [4, 1, 7]}"#,
        r#"{"steps": [{"object": "cabinet", "sub_instruction": "open the cabinet."}]}"#,
        r#"Sure! {"direction": -1, "part": "door", "reasoning": "unsure"}"#,
    ]
    .iter()
    .map(|s| s.as_bytes().to_vec())
    .collect();
    let expected = [
        Expected { kind: QueryKind::Direction, allowed: (1..=12).collect(), count: 1 },
        Expected { kind: QueryKind::AffordancePoint, allowed: (0..20).collect(), count: 1 },
        Expected { kind: QueryKind::Ranking, allowed: (0..20).collect(), count: 3 },
        Expected { kind: QueryKind::Instruction, allowed: vec![], count: 0 },
    ];
    fuzz("VLM answer", &corpus, |bytes| {
        let text = String::from_utf8_lossy(bytes);
        for e in &expected {
            if let Err(problem) = parse_answer(&text, e) {
                assert!(!format!("{problem:?}").is_empty());
            }
        }
    });
}

#[test]
fn segmentation_service_answers() {
    use base64::Engine as _;
    let mut png = Vec::new();
    let mask = image::GrayImage::from_fn(8, 6, |x, y| image::Luma([if x > 2 && y > 1 { 255 } else { 0 }]));
    mask.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png).unwrap();
    let b64 = base64::engine::general_purpose::STANDARD.encode(&png);
    let corpus: Vec<Vec<u8>> = [
        format!(r#"{{"mask_png_base64": "{b64}", "score": 0.9}}"#),
        r#"{"mask_rle": {"size": [6, 8], "counts": [10, 20, 18]}, "score": 0.5}"#.to_string(),
        r#"{"mask_rle": {"size": [2, 2], "counts": [0, 4]}}"#.to_string(),
    ]
    .into_iter()
    .map(String::into_bytes)
    .collect();
    fuzz("segmentation answer", &corpus, |bytes| {
        if let Ok(m) = dataflow_perception::segmentation::parse_response(&String::from_utf8_lossy(bytes)) {
            assert_eq!(m.data.len(), m.width as usize * m.height as usize);
        }
    });
}
