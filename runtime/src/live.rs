//! The live view (`dataflow run --view [ADDR]`): the recorder's channels served over the
//! Foxglove WebSocket protocol (`foxglove.websocket.v1`) while the run goes on, so Foxglove or
//! Lichtblick ("Open connection", Foxglove WebSocket, `ws://ADDR`) shows it as it happens.
//!
//! The server is the Foxglove SDK's (crate `foxglove`): the protocol is theirs to keep right.
//! It is a [`Sink`] of the recorder beside the MCAP file, so the view shows exactly the channels
//! and messages a recording would hold, interpreted once: every JSON channel (the domain
//! messages and the Foxglove views: images, depth, grids, point clouds, transforms, the 3-D
//! scene). Binary (`dataflow.binary`) channels are not advertised: no viewer decodes them, and
//! each has its view (or is named raw only by `record-info`).
//!
//! Every channel whose kind the plan names is advertised when the run starts, before any frame,
//! so a viewer connected then misses nothing (`run --view-wait` starts the graph only once a
//! viewer has subscribed). A client that connects later sees what is published from then on.
//! A slow client does not slow the run: the SDK queues up to its backlog per client and drops
//! beyond it.
//!
//! The protocol's subprotocol is `foxglove.sdk.v1` (the SDK's name for what was
//! `foxglove.websocket.v1`): current Foxglove and Lichtblick releases speak it; a viewer that
//! offers only the old name is refused with HTTP 400 by the SDK.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Result, anyhow};
use foxglove::websocket::{Capability, ChannelView, Client, ServerListener};
use foxglove::{Context, PartialMetadata, RawChannel, Schema, WebSocketServer, WebSocketServerHandle};

use crate::record::{BINARY_ENCODING, ChannelDef, NativeChannel, Provenance, Sink, Topic, view_channels};

/// The default address of `run --view` with no value: loopback only.
pub const DEFAULT_VIEW_ADDR: &str = "127.0.0.1:8765";

/// How long the server stays up after the run's last message when a viewer is connected: the
/// SDK drops what is still queued for a client when it stops, so the last messages (the
/// placement, the trial's report) would be lost to a viewer a little behind.
pub const LINGER: Duration = Duration::from_secs(1);

/// A started live view server.
pub struct LiveView {
    context: Arc<Context>,
    server: Option<WebSocketServerHandle>,
    addr: SocketAddr,
    /// A [`ChannelDef::index`] -> its channel, or `None` for one not served (binary).
    channels: Vec<Option<Arc<RawChannel>>>,
    /// Channels advertised at the start (topic -> channel), taken when the recorder declares them.
    advertised: HashMap<String, Arc<RawChannel>>,
    /// The latest time broadcast to clients (the run's clock: messages' log times).
    latest_time: u64,
    subscriptions: Arc<Subscriptions>,
}

/// Counts the clients' subscriptions (for `--view-wait`).
#[derive(Default)]
struct Subscriptions(AtomicUsize);

impl ServerListener for Subscriptions {
    fn on_subscribe(&self, _client: Client, _channel: ChannelView) {
        self.0.fetch_add(1, Ordering::SeqCst);
    }
}

impl LiveView {
    /// Binds `addr` (port 0: any free port) and starts serving; nothing is advertised until the
    /// recorder declares channels. The server info carries the run's provenance (run id, seed,
    /// graph, commit).
    pub fn start(addr: SocketAddr, made: &Provenance) -> Result<LiveView> {
        let context = Context::new();
        let info: HashMap<String, String> = made.metadata.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        let host = match addr {
            SocketAddr::V4(a) => a.ip().to_string(),
            SocketAddr::V6(a) => format!("[{}]", a.ip()),
        };
        let subscriptions = Arc::new(Subscriptions::default());
        let server = WebSocketServer::new()
            .name("dataflow")
            .listener(subscriptions.clone())
            .context(&context)
            .bind(host, addr.port())
            .capabilities([Capability::Time])
            .server_info(info)
            .start_blocking()
            .map_err(|e| anyhow!("live view: cannot serve on {addr}: {e}"))?;
        let addr = SocketAddr::new(addr.ip(), server.port());
        Ok(LiveView {
            context,
            server: Some(server),
            addr,
            channels: Vec::new(),
            advertised: HashMap::new(),
            latest_time: 0,
            subscriptions,
        })
    }

    /// Advertises the channels of every output whose kind the plan names: its own (JSON kinds)
    /// and its views, as the recorder will declare them.
    pub(crate) fn advertise(&mut self, topics: &[Topic]) -> Result<()> {
        for topic in topics {
            let Some(kind) = topic.kind else { continue };
            let name = dataflow_recording::topic(&topic.node, &topic.output);
            let native = NativeChannel::of_kind(kind);
            if native.message_encoding != BINARY_ENCODING {
                let meta = topic.channel_metadata(kind);
                let channel = self.channel(
                    &name,
                    native.message_encoding,
                    native.schema_name,
                    native.schema_encoding,
                    native.schema.as_bytes(),
                    &meta,
                )?;
                self.advertised.insert(name.clone(), channel);
            }
            for (suffix, schema_name, schema) in view_channels(kind) {
                let view = format!("{name}/{suffix}");
                let mut meta = std::collections::BTreeMap::new();
                meta.insert(dataflow_recording::META_VIEW_OF.to_string(), name.clone());
                let channel = self.channel(&view, "json", schema_name, "jsonschema", schema.as_bytes(), &meta)?;
                self.advertised.insert(view, channel);
            }
        }
        Ok(())
    }

    fn channel(
        &self,
        topic: &str,
        message_encoding: &str,
        schema_name: &str,
        schema_encoding: &str,
        schema: &[u8],
        metadata: &std::collections::BTreeMap<String, String>,
    ) -> Result<Arc<RawChannel>> {
        self.context
            .channel_builder(topic)
            .message_encoding(message_encoding)
            .schema(Schema::new(schema_name, schema_encoding, schema.to_vec()))
            .metadata(metadata.clone())
            .build_raw()
            .map_err(|e| anyhow!("live view: channel {topic}: {e}"))
    }

    /// Waits until a viewer has subscribed to a channel (`run --view-wait`), at most `limit`.
    pub fn wait_for_viewer(&self, limit: Duration) -> Result<()> {
        let start = Instant::now();
        while self.subscriptions.0.load(Ordering::SeqCst) == 0 {
            if start.elapsed() > limit {
                return Err(anyhow!(
                    "live view: no viewer subscribed to {} within {} s (--view-wait)",
                    self.url(),
                    limit.as_secs()
                ));
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        Ok(())
    }

    /// The address it listens on (the actual port when 0 was asked for).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The URL a viewer opens.
    pub fn url(&self) -> String {
        format!("ws://{}", self.addr)
    }
}

impl Sink for LiveView {
    fn add_channel(&mut self, c: &ChannelDef<'_>) -> Result<()> {
        debug_assert_eq!(c.index, self.channels.len(), "channels are declared in index order");
        if c.message_encoding == BINARY_ENCODING {
            self.channels.push(None);
            return Ok(());
        }
        let channel = match self.advertised.remove(c.topic) {
            Some(ch) if ch.schema().is_some_and(|s| s.name == c.schema_name) => ch,
            // Not advertised, or as another kind than its frames turned out to be.
            other => {
                if let Some(stale) = other {
                    stale.close();
                }
                self.channel(c.topic, c.message_encoding, c.schema_name, c.schema_encoding, c.schema, c.metadata)?
            }
        };
        self.channels.push(Some(channel));
        Ok(())
    }

    fn write(&mut self, channel: usize, header: &mcap::records::MessageHeader, data: &[u8]) -> Result<()> {
        let Some(Some(ch)) = self.channels.get(channel) else { return Ok(()) };
        if header.log_time > self.latest_time {
            self.latest_time = header.log_time;
            if let Some(server) = &self.server {
                server.broadcast_time(header.log_time);
            }
        }
        ch.log_with_meta(data, PartialMetadata { log_time: Some(header.log_time) });
        Ok(())
    }

    /// Closes the server [`LINGER`] after the run's last message: clients see the connection
    /// end when the run ends, with what was queued for them delivered.
    fn finish(mut self: Box<Self>) -> Result<()> {
        if self.server.as_ref().is_some_and(|s| s.client_count() > 0) {
            std::thread::sleep(LINGER);
        }
        for ch in self.channels.iter().flatten().chain(self.advertised.values()) {
            ch.close();
        }
        if let Some(server) = self.server.take() {
            server.stop().wait_blocking();
        }
        Ok(())
    }
}

/// `--view`'s value: an address, loopback unless the user names another.
pub fn parse_view_addr(s: &str) -> Result<SocketAddr, String> {
    s.parse::<SocketAddr>()
        .map_err(|_| format!("`{s}`: expected HOST:PORT with a numeric host, for example {DEFAULT_VIEW_ADDR}"))
}
