//! The live view: [`LiveView`] serves the stream over the Foxglove WebSocket protocol (the
//! `foxglove` crate's own server), on the same topics as a recording, so Foxglove can watch a
//! run while it goes on.
//!
//! - **Never slows the run.** It is the one consumer that may skip messages
//!   ([`Consumer::may_skip`]): when it falls behind, the hub drops what it cannot take and counts
//!   it; a slow or vanished client only fills the server's own per-client queue. Recorder and
//!   analyses still get every message.
//! - **Only what is asked for is sent.** A message is encoded only when a client subscribes to
//!   its topic: the full frames go only to subscribers of `/granflow/frame`. The 3D scene
//!   (`/viz/particles`) is drawn at most [`LiveOptions::scene_hz`] times per wall-clock second,
//!   a rate a browser can draw; `/granflow/thermo` carries every thermo sample.
//! - **Loopback by default.** The stream has no authentication; another address is the user's
//!   explicit choice, with a warning ([`LiveOptions::bind`]).
//!
//! Message log times are simulation times (1 τ = 1 s), as in a recording; the run header is sent
//! again to each client that subscribes to `/granflow/header`.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{ChannelBuilder, Context, PartialMetadata, RawChannel, Schema, WebSocketServer};
use prost::Message as _;

use super::viz::SceneBuilder;
use super::{sim_time_ns, ENCODING, TOPIC_FRAME, TOPIC_HEADER, TOPIC_THERMO, TOPIC_VIZ};
use crate::stream::proto;
use crate::stream::{Consumer, ConsumerError, Message};

/// The default address: loopback, Foxglove's usual port.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";

/// Where and how fast the live view serves.
#[derive(Debug, Clone)]
pub struct LiveOptions {
    /// The address to serve on (port 0: any free port).
    pub addr: SocketAddr,
    /// At most this many 3D scenes per wall-clock second.
    pub scene_hz: f64,
}

impl LiveOptions {
    /// Options for `addr` ("host:port"); an address off the loopback is allowed, with a warning
    /// that the stream has no authentication.
    pub fn bind(addr: &str) -> Result<LiveOptions, ConsumerError> {
        let addr: SocketAddr = addr.parse().map_err(|e| {
            ConsumerError::Invalid(format!("--live {addr:?}: not an address host:port ({e})"))
        })?;
        if !addr.ip().is_loopback() {
            log::warn!(
                "the live view serves on {addr}, off the loopback: anyone who reaches it can \
                 watch the run (the stream has no authentication)"
            );
        }
        Ok(LiveOptions {
            addr,
            scene_hz: 10.0,
        })
    }
}

/// How long the end of a run waits for the server to close its connections.
const STOP_WAIT: Duration = Duration::from_secs(2);

/// Stops the server, waiting at most `limit` for it: a client that stopped reading (a suspended
/// tab, a vanished peer) must not hold up the end of the run.
fn stop_within(server: foxglove::WebSocketServerHandle, limit: Duration) {
    let (tx, rx) = crossbeam_channel::bounded(1);
    let spawned = std::thread::Builder::new()
        .name("granflow-live-stop".into())
        .spawn(move || {
            server.stop().wait_blocking();
            let _ = tx.send(());
        });
    if spawned.is_err() || rx.recv_timeout(limit).is_err() {
        log::warn!("the live view's server did not close its connections within {limit:?}");
    }
}

/// Notes that a client subscribed to the header, so that it is sent again.
struct HeaderOnSubscribe(Arc<AtomicBool>);

impl ServerListener for HeaderOnSubscribe {
    fn on_subscribe(&self, _client: Client, channel: ChannelView) {
        if channel.topic() == TOPIC_HEADER {
            self.0.store(true, Ordering::Relaxed);
        }
    }
}

/// The live view's channels on its own [`Context`], and the running server.
struct Serving {
    /// The channels' context: they stay open while it lives.
    _ctx: Arc<Context>,
    server: foxglove::WebSocketServerHandle,
    header_bytes: Vec<u8>,
    header_wanted: Arc<AtomicBool>,
    header: Arc<RawChannel>,
    frame: Arc<RawChannel>,
    thermo: Arc<RawChannel>,
    viz: Arc<RawChannel>,
    scene: SceneBuilder,
    dt: f64,
    last_scene: Option<Instant>,
    scenes: u64,
}

/// The live-view consumer (name "live"); see the [module documentation](self).
pub struct LiveView {
    opts: LiveOptions,
    serving: Option<Serving>,
    port: Arc<std::sync::OnceLock<u16>>,
}

impl LiveView {
    /// A live view with these options (nothing is served before [`Consumer::start`]).
    pub fn new(opts: LiveOptions) -> LiveView {
        LiveView {
            opts,
            serving: None,
            port: Arc::new(std::sync::OnceLock::new()),
        }
    }

    /// The port the server listens on, once started (useful with port 0).
    pub fn port_handle(&self) -> Arc<std::sync::OnceLock<u16>> {
        self.port.clone()
    }
}

/// A channel of `topic` with the protobuf schema `name` from `descriptors`, on `ctx`.
fn channel(
    ctx: &Arc<Context>,
    topic: &str,
    name: &str,
    descriptors: &[u8],
) -> Result<Arc<RawChannel>, ConsumerError> {
    ChannelBuilder::new(topic)
        .message_encoding(ENCODING)
        .schema(Schema::new(name, ENCODING, descriptors.to_vec()))
        .context(ctx)
        .build_raw()
        .map_err(|e| ConsumerError::Other(format!("live view: channel {topic}: {e}")))
}

impl Serving {
    /// Starts the server on `opts.addr` with the header, frame, thermo and scene channels.
    fn start(opts: &LiveOptions, header: &proto::RunHeader) -> Result<Serving, ConsumerError> {
        let ctx = Context::new();
        let fds = proto::FILE_DESCRIPTOR_SET;
        let scene_schema = <foxglove::messages::SceneUpdate as foxglove::Encode>::get_schema()
            .ok_or_else(|| ConsumerError::Other("foxglove SceneUpdate has no schema".into()))?;
        let header_wanted = Arc::new(AtomicBool::new(false));
        let serving = Serving {
            header: channel(&ctx, TOPIC_HEADER, proto::RUN_HEADER_NAME, fds)?,
            frame: channel(&ctx, TOPIC_FRAME, proto::FRAME_NAME, fds)?,
            thermo: channel(&ctx, TOPIC_THERMO, proto::THERMO_NAME, fds)?,
            viz: channel(&ctx, TOPIC_VIZ, &scene_schema.name, &scene_schema.data)?,
            server: WebSocketServer::new()
                .name(format!("granflow {}", header.granflow_version))
                .bind(opts.addr.ip().to_string(), opts.addr.port())
                .context(&ctx)
                .listener(Arc::new(HeaderOnSubscribe(header_wanted.clone())))
                // a slow client holds at most this many messages (full frames are MBs)
                .message_backlog_size(64)
                .start_blocking()
                .map_err(|e| ConsumerError::Other(format!("live view on {}: {e}", opts.addr)))?,
            header_bytes: header.encode_to_vec(),
            header_wanted,
            _ctx: ctx,
            scene: SceneBuilder::new(header)?,
            dt: header.dt,
            last_scene: None,
            scenes: 0,
        };
        Ok(serving)
    }

    /// Log time of `step` [ns of simulation time].
    fn meta(&self, step: u64) -> PartialMetadata {
        PartialMetadata {
            log_time: sim_time_ns(step, self.dt),
        }
    }

    /// Sends the header again if a client subscribed to it since.
    fn header_if_wanted(&self) {
        if self.header_wanted.swap(false, Ordering::Relaxed) {
            self.header
                .log_with_meta(&self.header_bytes, PartialMetadata { log_time: Some(0) });
        }
    }

    /// Sends a frame to its subscribers, and its scene when one is due.
    fn frame(&mut self, f: &proto::Frame, scene_hz: f64) -> Result<(), ConsumerError> {
        let meta = self.meta(f.step);
        if self.frame.has_sinks() {
            self.frame.log_with_meta(&f.encode_to_vec(), meta);
        }
        let due = self
            .last_scene
            .is_none_or(|t| t.elapsed() >= Duration::from_secs_f64(1.0 / scene_hz.max(1e-3)));
        if due && self.viz.has_sinks() {
            let update = self.scene.scene(f, meta.log_time.unwrap_or(0))?;
            self.viz.log_with_meta(&update.encode_to_vec(), meta);
            self.last_scene = Some(Instant::now());
            self.scenes += 1;
        }
        Ok(())
    }
}

impl Consumer for LiveView {
    fn name(&self) -> &str {
        "live"
    }

    fn start(&mut self, header: &proto::RunHeader) -> Result<(), ConsumerError> {
        let serving = Serving::start(&self.opts, header)?;
        let port = serving.server.port();
        let _ = self.port.set(port);
        log::info!(
            "live view on ws://{} (Foxglove: Open connection, Foxglove WebSocket)",
            SocketAddr::new(self.opts.addr.ip(), port)
        );
        serving
            .header
            .log_with_meta(&serving.header_bytes, PartialMetadata { log_time: Some(0) });
        self.serving = Some(serving);
        Ok(())
    }

    fn message(&mut self, msg: &Message) -> Result<(), ConsumerError> {
        let Some(s) = self.serving.as_mut() else {
            return Err(ConsumerError::Invalid(
                "live view: message before start".into(),
            ));
        };
        s.header_if_wanted();
        match msg {
            Message::Frame(f) => s.frame(f, self.opts.scene_hz)?,
            Message::Thermo(t) => {
                if s.thermo.has_sinks() {
                    s.thermo.log_with_meta(&t.encode_to_vec(), s.meta(t.step));
                }
            }
            Message::Contacts(_) => {}
        }
        Ok(())
    }

    fn finish(&mut self) -> Result<String, ConsumerError> {
        let Some(s) = self.serving.take() else {
            return Ok("never started".into());
        };
        let clients = s.server.client_count();
        let addr = SocketAddr::new(self.opts.addr.ip(), s.server.port());
        stop_within(s.server, STOP_WAIT);
        Ok(format!(
            "served on ws://{addr}: {} scenes drawn, {clients} client(s) at the end",
            s.scenes
        ))
    }

    fn may_skip(&self) -> bool {
        true
    }
}
