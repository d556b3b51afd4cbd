//! The segmentation adapter: a binary object mask at image resolution, from one of two
//! backends.
//!
//! * **`sim`: simulated, ground truth.** The simulator's instance segmentation
//!   ([`SegmentationView`]: one id per pixel and a name -> id table); the mask is the pixels
//!   whose id is the object's. It stands in for a segmentation model and says so: its
//!   [`MaskInfo`] has `backend: "sim"`, `simulated: true` and no score.
//! * **`http`: a Grounded-SAM-style service.** One `POST` per image, JSON in and out:
//!
//!   Request (`Content-Type: application/json`):
//!   ```json
//!   {"prompt": "dishwasher", "width": 1280, "height": 720, "image_png_base64": "<base64 PNG, RGB8>"}
//!   ```
//!   Response `200` (extra fields are ignored), with exactly one of the two mask forms:
//!   ```json
//!   {"mask_png_base64": "<base64 PNG, any colour type; nonzero = object>", "score": 0.92}
//!   {"mask_rle": {"size": [720, 1280], "counts": [1234, 56, ...]}, "score": 0.92}
//!   ```
//!   `mask_rle` is COCO's *uncompressed* RLE: `size` is `[height, width]`, the runs alternate
//!   outside / inside starting with outside, and run over the pixels in **column-major**
//!   order (down each column, then the next column), summing to `height * width`.
//!   `score` (optional, in [0, 1]) is the service's confidence.
//!   The mask must have the image's size. Every other outcome is an error naming the URL and
//!   the cause: a non-2xx status (with the start of the body), a timeout (one overall
//!   deadline per request, `timeout_ms`), a connection failure, a body that is not that JSON,
//!   a bad base64 / PNG / RLE, a size mismatch, an empty mask (the object was not found).
//!   The client ignores `HTTP(S)_PROXY` (the service is addressed directly) and speaks TLS
//!   (rustls, webpki roots) for `https://` URLs.

use std::sync::Arc;
use std::time::Duration;

use base64::Engine as _;
use base64::engine::general_purpose::STANDARD as BASE64;
use dataflow_api::messages::perception::MaskInfo;
use dataflow_api::messages::sensor::{ImageView, Mask, PixelEncoding, SegmentationView};
use dataflow_api::operator::{ConfigError, Validate};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Why no mask was produced. Every variant names the cause.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SegmentationError {
    #[error("object `{object}` is not in the simulator's segmentation table (known: {known:?})")]
    UnknownObject { object: String, known: Vec<String> },
    #[error("object `{object}` (instance id {id}) has no pixel in this frame: it is not visible")]
    NotVisible { object: String, id: u32 },
    #[error("segmentation has {ids} ids for {width}x{height}")]
    SegmentationSize { width: u32, height: u32, ids: usize },
    #[error("image is {width}x{height} {encoding} with {bytes} bytes; expected rgb8/rgba8/mono8 of that size")]
    BadImage { width: u32, height: u32, encoding: &'static str, bytes: usize },
    #[error("segmentation service {url} timed out after {timeout_ms} ms")]
    Timeout { url: String, timeout_ms: u64 },
    #[error("segmentation service {url} unreachable: {reason}")]
    Transport { url: String, reason: String },
    #[error("segmentation service {url} answered HTTP {status}: {body}")]
    Status { url: String, status: u16, body: String },
    #[error("segmentation service {url} sent a malformed answer: {reason}")]
    Malformed { url: String, reason: String },
    #[error("segmentation service {url} returned a {got_width}x{got_height} mask for a {width}x{height} image")]
    MaskSize { url: String, width: u32, height: u32, got_width: u32, got_height: u32 },
    #[error("segmentation service {url} found no `{prompt}` (empty mask)")]
    NotFound { url: String, prompt: String },
    #[error("cannot encode the image as PNG: {0}")]
    Encode(String),
}

/// A mask and what produced it.
#[derive(Debug, Clone, PartialEq)]
pub struct Segmented {
    pub mask: Mask,
    pub info: MaskInfo,
}

fn info(object: &str, prompt: &str, backend: &str, simulated: bool, score: Option<f64>, mask: &Mask) -> MaskInfo {
    MaskInfo {
        object: object.to_string(),
        prompt: prompt.to_string(),
        backend: backend.to_string(),
        simulated,
        score,
        width: mask.width,
        height: mask.height,
        pixel_count: mask.pixel_count(),
        bbox: mask.bbox(),
    }
}

// ---------------------------------------------------------------- sim

/// The `sim` backend (simulated, ground truth): the object's instance mask.
pub fn sim_mask(seg: &SegmentationView<'_>, object: &str) -> Result<Segmented, SegmentationError> {
    let n = seg.width as usize * seg.height as usize;
    if seg.id_bytes.len() != n * 4 {
        return Err(SegmentationError::SegmentationSize {
            width: seg.width,
            height: seg.height,
            ids: seg.id_bytes.len() / 4,
        });
    }
    let id = *seg.names.get(object).ok_or_else(|| SegmentationError::UnknownObject {
        object: object.to_string(),
        known: seg.names.keys().cloned().collect(),
    })?;
    let data: Vec<u8> =
        seg.id_bytes.chunks_exact(4).map(|b| (u32::from_le_bytes([b[0], b[1], b[2], b[3]]) == id) as u8).collect();
    let mask = Mask { width: seg.width, height: seg.height, data };
    if mask.data.iter().all(|&m| m == 0) {
        return Err(SegmentationError::NotVisible { object: object.to_string(), id });
    }
    let info = info(object, object, "sim", true, None, &mask);
    Ok(Segmented { mask, info })
}

// ---------------------------------------------------------------- http

/// Settings of the `http` backend.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HttpConfig {
    /// The service endpoint, e.g. `http://127.0.0.1:8000/segment`.
    pub url: String,
    /// Overall deadline of one request (connect, send, receive), milliseconds.
    pub timeout_ms: u64,
    /// The text prompt; `{object}` is replaced by the step's object name.
    pub prompt: String,
    /// Largest accepted response body, bytes.
    pub max_response_bytes: u64,
}

impl Default for HttpConfig {
    fn default() -> Self {
        HttpConfig { url: String::new(), timeout_ms: 10_000, prompt: "{object}".into(), max_response_bytes: 64 << 20 }
    }
}

impl Validate for HttpConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        if self.url.is_empty() {
            return Err(ConfigError::at("url", "required: the service endpoint, e.g. `http://127.0.0.1:8000/segment`"));
        }
        if !(self.url.starts_with("http://") || self.url.starts_with("https://")) {
            return Err(ConfigError::at("url", format!("`{}` must start with http:// or https://", self.url)));
        }
        if self.timeout_ms == 0 {
            return Err(ConfigError::at("timeout_ms", "must be > 0"));
        }
        Ok(())
    }
}

#[derive(Debug, Serialize)]
struct Request<'a> {
    prompt: &'a str,
    width: u32,
    height: u32,
    image_png_base64: String,
}

#[derive(Debug, Deserialize)]
struct Response {
    #[serde(default)]
    mask_png_base64: Option<String>,
    #[serde(default)]
    mask_rle: Option<Rle>,
    #[serde(default)]
    score: Option<f64>,
}

#[derive(Debug, Deserialize)]
struct Rle {
    size: [u32; 2],
    counts: Vec<u64>,
}

/// A blocking client of a Grounded-SAM-style service.
#[derive(Debug)]
pub struct HttpSegmenter {
    config: HttpConfig,
    agent: ureq::Agent,
}

impl HttpSegmenter {
    /// A client of the service `config` names; refuses a config that does not
    /// [validate](Validate::validate) (paths relative to the [`HttpConfig`]).
    pub fn new(config: HttpConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        // ring's provider is deprecated in rustls 0.23.4x only for lacking post-quantum key
        // exchange; it is what keeps the build free of aws-lc's C toolchain.
        #[allow(deprecated)]
        let provider = Arc::new(rustls::crypto::ring::default_provider());
        let tls = ureq::tls::TlsConfig::builder()
            .provider(ureq::tls::TlsProvider::Rustls)
            .unversioned_rustls_crypto_provider(provider)
            .build();
        let agent: ureq::Agent = ureq::Agent::config_builder()
            .timeout_global(Some(Duration::from_millis(config.timeout_ms)))
            .http_status_as_error(false)
            // Address the service directly: an HTTP(S)_PROXY from the environment would
            // otherwise capture a loopback or LAN service.
            .proxy(None)
            .tls_config(tls)
            .build()
            .into();
        Ok(HttpSegmenter { config, agent })
    }

    pub fn prompt_for(&self, object: &str) -> String {
        self.config.prompt.replace("{object}", object)
    }

    /// Segments `object` in `image`.
    pub fn segment(&self, image: &ImageView<'_>, object: &str) -> Result<Segmented, SegmentationError> {
        let url = &self.config.url;
        let prompt = self.prompt_for(object);
        let png = encode_png(image)?;
        let body = serde_json::to_string(&Request {
            prompt: &prompt,
            width: image.width,
            height: image.height,
            image_png_base64: BASE64.encode(png),
        })
        .map_err(|e| SegmentationError::Encode(e.to_string()))?;
        let transport = |e: ureq::Error| match e {
            ureq::Error::Timeout(_) => {
                SegmentationError::Timeout { url: url.clone(), timeout_ms: self.config.timeout_ms }
            }
            ureq::Error::Io(io)
                if matches!(io.kind(), std::io::ErrorKind::TimedOut | std::io::ErrorKind::WouldBlock) =>
            {
                SegmentationError::Timeout { url: url.clone(), timeout_ms: self.config.timeout_ms }
            }
            other => SegmentationError::Transport { url: url.clone(), reason: other.to_string() },
        };
        let mut response =
            self.agent.post(url).header("Content-Type", "application/json").send(&body).map_err(transport)?;
        let status = response.status().as_u16();
        let text = response
            .body_mut()
            .with_config()
            .limit(self.config.max_response_bytes)
            .read_to_string()
            .map_err(transport)?;
        if !(200..300).contains(&status) {
            let head: String = text.chars().take(200).collect();
            return Err(SegmentationError::Status { url: url.clone(), status, body: head });
        }
        let ServiceMask { score, width: w, height: h, data } =
            parse_response(&text).map_err(|reason| SegmentationError::Malformed { url: url.clone(), reason })?;
        if (w, h) != (image.width, image.height) {
            return Err(SegmentationError::MaskSize {
                url: url.clone(),
                width: image.width,
                height: image.height,
                got_width: w,
                got_height: h,
            });
        }
        let mask = Mask { width: w, height: h, data };
        if mask.data.iter().all(|&m| m == 0) {
            return Err(SegmentationError::NotFound { url: url.clone(), prompt });
        }
        let info = info(object, &prompt, "http", false, score, &mask);
        Ok(Segmented { mask, info })
    }
}

/// A segmentation service's answer, decoded.
#[derive(Debug, Clone, PartialEq)]
pub struct ServiceMask {
    pub score: Option<f64>,
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

/// Decodes a segmentation service's JSON answer (a PNG or an RLE mask, an optional score in
/// [0, 1]); the error says what is wrong with it. Pure, so that it is fuzzed on its own.
pub fn parse_response(text: &str) -> Result<ServiceMask, String> {
    let answer: Response = serde_json::from_str(text).map_err(|e| format!("not the expected JSON: {e}"))?;
    if let Some(score) = answer.score
        && !(0.0..=1.0).contains(&score)
    {
        return Err(format!("score {score} outside [0, 1]"));
    }
    let (width, height, data) = match (answer.mask_png_base64, answer.mask_rle) {
        (Some(b64), None) => {
            let png = BASE64.decode(b64.as_bytes()).map_err(|e| format!("mask_png_base64: {e}"))?;
            decode_png_mask(&png).map_err(|e| format!("mask PNG: {e}"))?
        }
        (None, Some(rle)) => decode_rle(&rle).map_err(|e| format!("mask_rle: {e}"))?,
        (Some(_), Some(_)) => return Err("both mask_png_base64 and mask_rle given".into()),
        (None, None) => return Err("no mask_png_base64 or mask_rle".into()),
    };
    Ok(ServiceMask { score: answer.score, width, height, data })
}

fn check_image(image: &ImageView<'_>) -> Result<(), SegmentationError> {
    let expected = image.width as usize * image.height as usize * image.encoding.bytes_per_pixel();
    if image.data.len() != expected || image.width == 0 || image.height == 0 {
        return Err(SegmentationError::BadImage {
            width: image.width,
            height: image.height,
            encoding: image.encoding.name(),
            bytes: image.data.len(),
        });
    }
    Ok(())
}

/// PNG bytes of an image (for the request).
pub fn encode_png(image: &ImageView<'_>) -> Result<Vec<u8>, SegmentationError> {
    use image::ImageEncoder as _;
    check_image(image)?;
    let color = match image.encoding {
        PixelEncoding::Rgb8 => image::ExtendedColorType::Rgb8,
        PixelEncoding::Rgba8 => image::ExtendedColorType::Rgba8,
        PixelEncoding::Mono8 => image::ExtendedColorType::L8,
    };
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(image.data, image.width, image.height, color)
        .map_err(|e| SegmentationError::Encode(e.to_string()))?;
    Ok(out)
}

/// A mask from PNG bytes: any colour type, nonzero luma (or any nonzero channel) = inside.
fn decode_png_mask(png: &[u8]) -> Result<(u32, u32, Vec<u8>), String> {
    let img = image::load_from_memory_with_format(png, image::ImageFormat::Png).map_err(|e| e.to_string())?;
    let (w, h) = (img.width(), img.height());
    let rgba = img.to_rgba8();
    let data = rgba.pixels().map(|p| (p.0[0] != 0 || p.0[1] != 0 || p.0[2] != 0) as u8).collect();
    Ok((w, h, data))
}

/// COCO uncompressed RLE (column-major, starting with an outside run) to a row-major mask.
fn decode_rle(rle: &Rle) -> Result<(u32, u32, Vec<u8>), String> {
    let [h, w] = rle.size;
    let n = (w as u64) * (h as u64);
    if n == 0 || n > 1 << 28 {
        return Err(format!("size [{h}, {w}] is empty or too large"));
    }
    let total: u64 = rle.counts.iter().try_fold(0u64, |a, &c| a.checked_add(c)).ok_or("counts overflow")?;
    if total != n {
        return Err(format!("counts sum to {total}, expected height * width = {n}"));
    }
    let mut data = vec![0u8; n as usize];
    let mut at = 0u64;
    for (k, &run) in rle.counts.iter().enumerate() {
        if k % 2 == 1 {
            for i in at..at + run {
                // Column-major index i -> (row, col).
                let (col, row) = (i / h as u64, i % h as u64);
                data[(row * w as u64 + col) as usize] = 1;
            }
        }
        at += run;
    }
    Ok((w, h, data))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;
    use std::io::{Read, Write};
    use std::net::TcpListener;

    fn seg(ids: Vec<u32>, w: u32, h: u32) -> (Vec<u8>, BTreeMap<String, u32>) {
        assert_eq!(w * h, ids.len() as u32);
        let names = BTreeMap::from([("can".to_string(), 7), ("bin".to_string(), 9), ("ghost".to_string(), 11)]);
        (ids.iter().flat_map(|i| i.to_le_bytes()).collect(), names)
    }

    #[test]
    fn sim_backend_is_the_ground_truth_instance_mask() {
        let (bytes, names) = seg(vec![0, 7, 7, 9, 0, 7], 3, 2);
        let view = SegmentationView { width: 3, height: 2, id_bytes: &bytes, names };
        let out = sim_mask(&view, "can").unwrap();
        assert_eq!(out.mask.data, vec![0, 1, 1, 0, 0, 1]);
        assert_eq!((out.info.backend.as_str(), out.info.simulated, out.info.score), ("sim", true, None));
        assert_eq!(out.info.pixel_count, 3);
        assert_eq!(out.info.bbox.map(|b| (b.u_min, b.v_min, b.u_max, b.v_max)), Some((1, 0, 2, 1)));
        let err = sim_mask(&view, "dishwasher").unwrap_err();
        assert!(matches!(&err, SegmentationError::UnknownObject { known, .. } if known.len() == 3));
        assert!(err.to_string().contains("dishwasher"));
        assert!(matches!(sim_mask(&view, "ghost"), Err(SegmentationError::NotVisible { id: 11, .. })));
        let short = SegmentationView { width: 4, height: 2, id_bytes: &bytes, names: view.names.clone() };
        assert!(matches!(sim_mask(&short, "can"), Err(SegmentationError::SegmentationSize { .. })));
    }

    /// A one-shot HTTP server on 127.0.0.1:0 answering with `status` and `body` after `delay`.
    /// Returns the URL and a handle yielding the request body it received.
    fn serve_once(status: u16, body: String, delay: Duration) -> (String, std::thread::JoinHandle<String>) {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let url = format!("http://{}/segment", listener.local_addr().unwrap());
        let handle = std::thread::spawn(move || {
            let (mut stream, _) = listener.accept().unwrap();
            let mut buf = Vec::new();
            let mut chunk = [0u8; 65536];
            // Read headers, then Content-Length bytes of body.
            let (head_end, length) = loop {
                let n = stream.read(&mut chunk).unwrap();
                assert!(n > 0, "client closed early");
                buf.extend_from_slice(&chunk[..n]);
                if let Some(p) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
                    let head = String::from_utf8_lossy(&buf[..p]).to_lowercase();
                    let len = head
                        .lines()
                        .find_map(|l| l.strip_prefix("content-length:").map(|v| v.trim().parse::<usize>().unwrap()))
                        .unwrap_or(0);
                    break (p + 4, len);
                }
            };
            while buf.len() < head_end + length {
                let n = stream.read(&mut chunk).unwrap();
                if n == 0 {
                    break;
                }
                buf.extend_from_slice(&chunk[..n]);
            }
            std::thread::sleep(delay);
            let reason = if status == 200 { "OK" } else { "Internal Server Error" };
            let _ = write!(
                stream,
                "HTTP/1.1 {status} {reason}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
                body.len()
            );
            let _ = stream.flush();
            String::from_utf8_lossy(&buf[head_end..]).into_owned()
        });
        (url, handle)
    }

    fn rgb(w: u32, h: u32) -> Vec<u8> {
        (0..w * h * 3).map(|i| (i * 37 % 251) as u8).collect()
    }

    fn client(url: String, timeout_ms: u64) -> HttpSegmenter {
        HttpSegmenter::new(HttpConfig { url, timeout_ms, prompt: "the {object}".into(), ..Default::default() }).unwrap()
    }

    fn mask_png(w: u32, h: u32, inside: impl Fn(u32, u32) -> bool) -> String {
        let data: Vec<u8> =
            (0..h).flat_map(|v| (0..w).map(move |u| (u, v))).map(|(u, v)| if inside(u, v) { 255 } else { 0 }).collect();
        let png = encode_png(&ImageView { width: w, height: h, encoding: PixelEncoding::Mono8, data: &data }).unwrap();
        BASE64.encode(png)
    }

    #[test]
    fn http_backend_good_answer_png_and_rle() {
        let (w, h) = (8u32, 6u32);
        let pixels = rgb(w, h);
        let image = ImageView { width: w, height: h, encoding: PixelEncoding::Rgb8, data: &pixels };
        let body = serde_json::json!({ "mask_png_base64": mask_png(w, h, |u, v| (2..5).contains(&u) && v == 3), "score": 0.875, "label": "ignored" }).to_string();
        let (url, server) = serve_once(200, body, Duration::ZERO);
        let out = client(url, 5_000).segment(&image, "can").unwrap();
        let request: serde_json::Value = serde_json::from_str(&server.join().unwrap()).unwrap();
        assert_eq!(request["prompt"], "the can");
        assert_eq!((request["width"].as_u64(), request["height"].as_u64()), (Some(8), Some(6)));
        // The request carries the image as a PNG that decodes to the same pixels.
        let png = BASE64.decode(request["image_png_base64"].as_str().unwrap()).unwrap();
        assert_eq!(image::load_from_memory(&png).unwrap().to_rgb8().into_raw(), pixels);
        assert_eq!(out.mask.pixel_count(), 3);
        assert!(out.mask.get(2, 3) && out.mask.get(4, 3) && !out.mask.get(5, 3));
        assert_eq!((out.info.backend.as_str(), out.info.simulated, out.info.score), ("http", false, Some(0.875)));

        // RLE, column-major: 3 x 2 image, inside = (u=1, v=0) and (u=1, v=1) and (u=2, v=1).
        // Column-major order: (0,0) (0,1) | (1,0) (1,1) | (2,0) (2,1) -> 0 0 1 1 0 1.
        let small = rgb(3, 2);
        let image = ImageView { width: 3, height: 2, encoding: PixelEncoding::Rgb8, data: &small };
        let body = serde_json::json!({ "mask_rle": { "size": [2, 3], "counts": [2, 2, 1, 1] } }).to_string();
        let (url, server) = serve_once(200, body, Duration::ZERO);
        let out = client(url, 5_000).segment(&image, "bin").unwrap();
        server.join().unwrap();
        assert_eq!(out.mask.data, vec![0, 1, 0, 0, 1, 1]);
        assert_eq!(out.info.score, None);
    }

    #[test]
    fn http_backend_errors_name_the_cause() {
        let (w, h) = (8u32, 6u32);
        let pixels = rgb(w, h);
        let image = ImageView { width: w, height: h, encoding: PixelEncoding::Rgb8, data: &pixels };
        let good_png = mask_png(w, h, |u, _| u == 1);
        type Check = fn(&SegmentationError) -> bool;
        let cases: Vec<(&str, u16, String, Check)> = vec![
            (
                "malformed JSON",
                200,
                "{\"mask_png_base64\": ".into(),
                |e| matches!(e, SegmentationError::Malformed { reason, .. } if reason.contains("JSON")),
            ),
            (
                "not base64",
                200,
                r#"{"mask_png_base64": "***"}"#.into(),
                |e| matches!(e, SegmentationError::Malformed { reason, .. } if reason.contains("base64")),
            ),
            (
                "not a PNG",
                200,
                format!(r#"{{"mask_png_base64": "{}"}}"#, BASE64.encode(b"hello")),
                |e| matches!(e, SegmentationError::Malformed { reason, .. } if reason.contains("PNG")),
            ),
            ("no mask", 200, r#"{"score": 0.5}"#.into(), |e| matches!(e, SegmentationError::Malformed { .. })),
            (
                "bad RLE sum",
                200,
                r#"{"mask_rle": {"size": [6, 8], "counts": [3, 4]}}"#.into(),
                |e| matches!(e, SegmentationError::Malformed { reason, .. } if reason.contains("sum")),
            ),
            (
                "score out of range",
                200,
                format!(r#"{{"mask_png_base64": "{good_png}", "score": 7}}"#),
                |e| matches!(e, SegmentationError::Malformed { reason, .. } if reason.contains("score")),
            ),
            ("wrong size", 200, format!(r#"{{"mask_png_base64": "{}"}}"#, mask_png(4, 4, |_, _| true)), |e| {
                matches!(e, SegmentationError::MaskSize { got_width: 4, .. })
            }),
            ("empty mask", 200, format!(r#"{{"mask_png_base64": "{}"}}"#, mask_png(w, h, |_, _| false)), |e| {
                matches!(e, SegmentationError::NotFound { .. })
            }),
            (
                "server error",
                500,
                r#"{"error": "CUDA out of memory"}"#.into(),
                |e| matches!(e, SegmentationError::Status { status: 500, body, .. } if body.contains("CUDA")),
            ),
        ];
        for (name, status, body, check) in cases {
            let (url, server) = serve_once(status, body, Duration::ZERO);
            let err = client(url.clone(), 5_000).segment(&image, "can").unwrap_err();
            server.join().unwrap();
            assert!(check(&err), "{name}: {err:?}");
            assert!(err.to_string().contains(&url), "{name}: the error names the service: {err}");
        }
    }

    #[test]
    fn http_backend_times_out() {
        let pixels = rgb(4, 4);
        let image = ImageView { width: 4, height: 4, encoding: PixelEncoding::Rgb8, data: &pixels };
        let (url, server) = serve_once(200, r#"{"score": 1}"#.into(), Duration::from_millis(1500));
        let t0 = std::time::Instant::now();
        let err = client(url, 200).segment(&image, "can").unwrap_err();
        assert!(matches!(err, SegmentationError::Timeout { timeout_ms: 200, .. }), "{err:?}");
        assert!(t0.elapsed() < Duration::from_millis(1400), "gave up at the deadline, not after the server");
        server.join().unwrap();
    }

    #[test]
    fn http_backend_connection_refused_and_bad_config() {
        // A port with nobody listening: bind, read the port, close.
        let port = TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let pixels = rgb(2, 2);
        let image = ImageView { width: 2, height: 2, encoding: PixelEncoding::Rgb8, data: &pixels };
        let err = client(format!("http://127.0.0.1:{port}/segment"), 2_000).segment(&image, "can").unwrap_err();
        assert!(matches!(err, SegmentationError::Transport { .. }), "{err:?}");
        // The client refuses what the config's `validate` refuses, naming the field.
        let refused = |config: HttpConfig| HttpSegmenter::new(config).unwrap_err().path;
        assert_eq!(refused(HttpConfig::default()), "url", "no url");
        assert_eq!(refused(HttpConfig { url: "ftp://x".into(), ..Default::default() }), "url");
        assert_eq!(refused(HttpConfig { url: "http://x".into(), timeout_ms: 0, ..Default::default() }), "timeout_ms");
        let short = ImageView { width: 3, height: 2, encoding: PixelEncoding::Rgb8, data: &pixels };
        assert!(matches!(
            client("http://127.0.0.1:9/".into(), 100).segment(&short, "can"),
            Err(SegmentationError::BadImage { .. })
        ));
    }
}
