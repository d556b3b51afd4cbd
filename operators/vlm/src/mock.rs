//! A local mock of an OpenAI-compatible chat-completions server (HTTP/1.1 on 127.0.0.1, one
//! thread per connection), for the tests and the `vlm` benchmark. It records every request and
//! answers through a handler, which may delay, fail, or hang.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use serde_json::json;

/// One request as received.
#[derive(Debug, Clone)]
pub struct RecordedRequest {
    pub method: String,
    pub path: String,
    /// Header names lower-cased.
    pub headers: Vec<(String, String)>,
    pub body: String,
}

impl RecordedRequest {
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers.iter().find(|(k, _)| k == name).map(|(_, v)| v.as_str())
    }
    pub fn json(&self) -> serde_json::Value {
        serde_json::from_str(&self.body).unwrap_or(serde_json::Value::Null)
    }
}

/// What the mock does with a request.
#[derive(Debug, Clone)]
pub enum MockReply {
    /// Status and body (JSON), with optional extra headers.
    Status { status: u16, body: String, headers: Vec<(String, String)> },
    /// Wait, then do the inner reply.
    Delay(Duration, Box<MockReply>),
    /// Close the connection without answering.
    Close,
}

impl MockReply {
    /// A 200 chat completion whose assistant content is `content`.
    pub fn content(content: &str) -> MockReply {
        let body = json!({
            "id": "chatcmpl-mock",
            "object": "chat.completion",
            "model": "mock",
            "choices": [{"index": 0, "message": {"role": "assistant", "content": content}, "finish_reason": "stop"}]
        });
        MockReply::Status { status: 200, body: body.to_string(), headers: vec![] }
    }
    pub fn status(status: u16, body: &str) -> MockReply {
        MockReply::Status { status, body: body.to_string(), headers: vec![] }
    }
    pub fn after(self, delay: Duration) -> MockReply {
        MockReply::Delay(delay, Box::new(self))
    }
}

type Handler = dyn Fn(&RecordedRequest, usize) -> MockReply + Send + Sync;

/// A running mock server; stops when dropped.
pub struct MockServer {
    addr: SocketAddr,
    requests: Arc<Mutex<Vec<RecordedRequest>>>,
    stop: Arc<AtomicBool>,
    accept: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for MockServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MockServer").field("addr", &self.addr).finish()
    }
}

impl MockServer {
    /// Starts a server on 127.0.0.1 (a free port). `handler(request, call_index)` decides each
    /// reply; `call_index` counts requests from 0 in arrival order.
    pub fn start(
        handler: impl Fn(&RecordedRequest, usize) -> MockReply + Send + Sync + 'static,
    ) -> std::io::Result<MockServer> {
        let listener = TcpListener::bind("127.0.0.1:0")?;
        let addr = listener.local_addr()?;
        let requests = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let handler: Arc<Handler> = Arc::new(handler);
        let counter = Arc::new(AtomicUsize::new(0));
        let (reqs, stop2) = (requests.clone(), stop.clone());
        let accept = std::thread::spawn(move || {
            for stream in listener.incoming() {
                if stop2.load(Ordering::SeqCst) {
                    break;
                }
                let Ok(stream) = stream else { continue };
                let (handler, reqs, counter) = (handler.clone(), reqs.clone(), counter.clone());
                std::thread::spawn(move || {
                    let _ = serve(stream, handler.as_ref(), &reqs, &counter);
                });
            }
        });
        Ok(MockServer { addr, requests, stop, accept: Some(accept) })
    }

    /// `http://127.0.0.1:<port>`.
    pub fn base_url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// Every request received so far, in arrival order.
    pub fn requests(&self) -> Vec<RecordedRequest> {
        self.requests.lock().map(|r| r.clone()).unwrap_or_default()
    }
}

impl Drop for MockServer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        let _ = TcpStream::connect(self.addr); // wake the accept loop
        if let Some(h) = self.accept.take() {
            let _ = h.join();
        }
    }
}

fn serve(
    stream: TcpStream,
    handler: &Handler,
    reqs: &Mutex<Vec<RecordedRequest>>,
    counter: &AtomicUsize,
) -> std::io::Result<()> {
    stream.set_read_timeout(Some(Duration::from_secs(10)))?;
    let mut reader = BufReader::new(stream.try_clone()?);
    let mut line = String::new();
    if reader.read_line(&mut line)? == 0 {
        return Ok(()); // a wake-up connection
    }
    let mut parts = line.split_whitespace();
    let method = parts.next().unwrap_or_default().to_string();
    let path = parts.next().unwrap_or_default().to_string();
    let mut headers = Vec::new();
    loop {
        let mut h = String::new();
        if reader.read_line(&mut h)? == 0 || h.trim().is_empty() {
            break;
        }
        if let Some((k, v)) = h.split_once(':') {
            headers.push((k.trim().to_ascii_lowercase(), v.trim().to_string()));
        }
    }
    let len: usize = headers.iter().find(|(k, _)| k == "content-length").and_then(|(_, v)| v.parse().ok()).unwrap_or(0);
    let mut body = vec![0; len];
    reader.read_exact(&mut body)?;
    // No copies of a megabytes-long body: converted in place, moved into the record.
    let body = String::from_utf8(body).unwrap_or_else(|e| String::from_utf8_lossy(e.as_bytes()).into_owned());
    let request = RecordedRequest { method, path, headers, body };
    let index = counter.fetch_add(1, Ordering::SeqCst);
    let mut reply = handler(&request, index);
    if let Ok(mut r) = reqs.lock() {
        r.push(request);
    }
    let mut out = stream;
    loop {
        match reply {
            MockReply::Delay(d, inner) => {
                std::thread::sleep(d);
                reply = *inner;
            }
            MockReply::Close => return Ok(()),
            MockReply::Status { status, body, headers } => {
                let mut head = format!(
                    "HTTP/1.1 {status} {}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n",
                    if status == 200 { "OK" } else { "Status" },
                    body.len()
                );
                for (k, v) in headers {
                    head.push_str(&format!("{k}: {v}\r\n"));
                }
                head.push_str("\r\n");
                out.write_all(head.as_bytes())?;
                out.write_all(body.as_bytes())?;
                return out.flush();
            }
        }
    }
}

/// A synthetic RGB PNG (a colour gradient with a seed-dependent tint) for tests and benches.
pub fn synthetic_png(width: u32, height: u32, tint: u8) -> Vec<u8> {
    textured_png(width, height, tint, 0)
}

/// Like [`synthetic_png`] with +/- `noise` of pixel noise, so the PNG compresses about as
/// badly as a camera image does.
pub fn textured_png(width: u32, height: u32, tint: u8, noise: u8) -> Vec<u8> {
    let mut rng = dataflow_api::rng::SplitMix64::new(tint as u64);
    let img = image::RgbImage::from_fn(width, height, |x, y| {
        let mut n = || if noise == 0 { 0 } else { rng.below(2 * noise as usize + 1) as i32 - noise as i32 };
        let c = |v: u32, n: i32| (v as i32 + n).clamp(0, 255) as u8;
        image::Rgb([c(x * 255 / width.max(1), n()), c(y * 255 / height.max(1), n()), c(tint as u32, n())])
    });
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).expect("PNG encoding into memory does not fail");
    out.into_inner()
}

/// A handler that answers every query validly from its `response_format` schema (the first
/// allowed arrow / point, the first K candidates), after `delay`.
pub fn valid_answers(delay: Duration) -> impl Fn(&RecordedRequest, usize) -> MockReply + Send + Sync + 'static {
    move |req, _| {
        // Parse only the response format: the images before it are megabytes of base64, and
        // the mock stands for a remote server whose work is not ours to count.
        let format = req
            .body
            .rfind("\"response_format\":")
            .and_then(|at| {
                let rest = &req.body[at + "\"response_format\":".len()..];
                serde_json::Deserializer::from_str(rest).into_iter::<serde_json::Value>().next()?.ok()
            })
            .unwrap_or(serde_json::Value::Null);
        let schema = &format["json_schema"]["schema"]["properties"];
        let content = if let Some(e) = schema["direction"]["enum"].as_array() {
            json!({"part": "handle", "reasoning": "mock", "direction": e.get(1).cloned().unwrap_or(json!(-1))})
        } else if let Some(e) = schema["point"]["enum"].as_array() {
            json!({"reasoning": "mock", "point": e[0]})
        } else if let Some(e) = schema["ranking"]["items"]["enum"].as_array() {
            let k = schema["ranking"]["minItems"].as_u64().unwrap_or(1) as usize;
            json!({"reasoning": "mock", "ranking": e.iter().take(k).cloned().collect::<Vec<_>>()})
        } else {
            json!({"steps": [{"object": "thing", "sub_instruction": "do the thing."}]})
        };
        MockReply::content(&content.to_string()).after(delay)
    }
}
