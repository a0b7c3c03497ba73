//! The Foxglove live view: a WebSocket server speaking `foxglove.websocket.v1` (the
//! Foxglove SDK's, `vendor/foxglove`) on which every heapflow topic is a channel with
//! its `ros2msg` schema and its CDR messages, the bytes the bag records. [`LiveServer`]
//! is the server; [`Bridge`] feeds it from the DDS graph (`launch` and `sim-node
//! --foxglove`), [`view`] from a bag (`heapflow view`), with the player's timing.
//!
//! A client gets only the channels it subscribes to. Each client has a queue of
//! [`BACKLOG`] messages: a client that reads too slowly loses the oldest (counted and
//! logged), and nothing upstream waits for it. A client that sends something that is
//! not a protocol message is disconnected. `/clock` is a channel, and the server's time
//! follows it, so Foxglove's clock is simulated time.

use super::player::{check_rate, paced, timeline};
use super::{spawn_spinner, subscription};
use crate::io::bag::BagReader;
use crate::io::msgs::{
    Clock, FlowEstimate, MsgDef, NdtFit, PointCloud2, ProfileScan, RosMessage, ShearBand,
    VelocityProfile, VibrationState, defs,
};
use crate::io::topics;
use anyhow::{Context as _, Result, bail};
use foxglove::websocket::{Capability, ChannelView, Client, ServerListener};
use foxglove::{PartialMetadata, RawChannel, Schema, WebSocketServer, WebSocketServerHandle};
use ros2_client::{Context, Node, NodeName, NodeOptions, Subscription};
use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Where `--foxglove` listens when no address is given: loopback only.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";

/// [1] messages queued per client before the oldest are dropped (the SDK's default):
/// 20 s of profiles and vibration states at 50 Hz.
pub const BACKLOG: usize = 1024;

/// The name the server gives itself, and the bridge node's name on the graph.
pub const NODE_NAME: &str = "heapflow_foxglove";

/// A channel of the live view only (not on the graph, not in bags): each `/profile` scan
/// as JSON arrays `x_mm` (pixel position along the line, 0 = the disk's centre) and
/// `h_mm` (height), the pixels with a return only, so that a Foxglove Plot draws h
/// against x (Fig. 1c) from the latest message. Computed only while a client subscribes.
pub const PROFILE_XY: &str = "/profile/xy";

/// The JSON Schema of [`PROFILE_XY`]'s messages.
pub const PROFILE_XY_SCHEMA: &str = r#"{"type":"object","title":"heapflow profile in mm","properties":{"stamp_ns":{"type":"integer","description":"scan time [ns], simulated"},"x_mm":{"type":"array","items":{"type":"number"},"description":"pixel position along the line [mm]"},"h_mm":{"type":"array","items":{"type":"number"},"description":"height above the disk [mm]"}},"required":["stamp_ns","x_mm","h_mm"]}"#;

/// [`PROFILE_XY`]'s message for `scan`: JSON text.
pub fn profile_xy(scan: &ProfileScan) -> String {
    let mut x = Vec::with_capacity(scan.heights.len());
    let mut h = Vec::with_capacity(scan.heights.len());
    for (i, z) in scan.heights.iter().enumerate() {
        if z.is_finite() {
            // f32 as the scan holds it, in mm; JSON has no NaN, so no-return pixels go.
            x.push(f64::from(scan.x_min + i as f32 * scan.x_increment) * 1e3);
            h.push(f64::from(*z) * 1e3);
        }
    }
    serde_json::json!({
        "stamp_ns": scan.header.stamp.to_nanos(),
        "x_mm": x,
        "h_mm": h,
    })
    .to_string()
}

/// Every topic heapflow publishes, with its type: what the live view advertises.
pub fn live_topics() -> Vec<(&'static str, &'static MsgDef)> {
    vec![
        (topics::PROFILE, &defs::PROFILE_SCAN),
        (topics::VIBRATION, &defs::VIBRATION_STATE),
        (topics::CLOCK, &defs::CLOCK),
        (topics::GRAINS, &defs::POINT_CLOUD2),
        (topics::PROFILE_POINTS, &defs::POINT_CLOUD2),
        (topics::FLOW, &defs::FLOW_ESTIMATE),
        (topics::NDT_FIT, &defs::NDT_FIT),
        (topics::VELOCITY_PROFILE, &defs::VELOCITY_PROFILE),
        (topics::SHEAR_BAND, &defs::SHEAR_BAND),
    ]
}

/// Parses `--foxglove`'s `ADDR:PORT` (e.g. `127.0.0.1:8765`, `0.0.0.0:8765`,
/// `[::1]:8765`).
pub fn parse_addr(s: &str) -> Result<SocketAddr> {
    s.trim().parse().map_err(|_| {
        anyhow::anyhow!(
            "--foxglove {s:?}: not ADDR:PORT (e.g. {DEFAULT_ADDR}, or 0.0.0.0:8765 to listen \
             on every interface)"
        )
    })
}

/// What the server counts, shared with its listener (which runs on the SDK's threads).
#[derive(Debug, Default)]
struct Stats {
    /// Messages dropped from full client queues.
    dropped: AtomicU64,
    /// Clients disconnected for sending something that does not parse.
    rejected: AtomicU64,
    /// When the last drop was logged, and the count then.
    last_drop_log: Mutex<Option<(Instant, u64)>>,
}

impl ServerListener for Stats {
    fn on_messages_dropped(&self, _client: Client, channel: ChannelView, count: usize) {
        let total = self.dropped.fetch_add(count as u64, Ordering::Relaxed) + count as u64;
        // One line a second at most: a stalled client drops every message.
        let mut last = self.last_drop_log.lock().unwrap();
        if last.is_none_or(|(t, _)| t.elapsed() > Duration::from_secs(1)) {
            let since = total - last.map_or(0, |(_, n)| n);
            eprintln!(
                "[{NODE_NAME}] warning: a Foxglove client reads too slowly: dropped {since} \
                 messages (the latest of {}) from its full queue of {BACKLOG}; {total} so far",
                channel.topic()
            );
            *last = Some((Instant::now(), total));
        }
    }

    fn on_invalid_message(&self, client: Client, error: &str) {
        self.rejected.fetch_add(1, Ordering::Relaxed);
        eprintln!(
            "[{NODE_NAME}] warning: disconnected a Foxglove client that sent an invalid \
             message ({error})"
        );
        client.disconnect();
    }
}

/// The WebSocket server and its channels, one per topic.
pub struct LiveServer {
    handle: Option<WebSocketServerHandle>,
    channels: BTreeMap<String, Arc<RawChannel>>,
    /// [`PROFILE_XY`], where `/profile` is served.
    profile_xy: Option<Arc<RawChannel>>,
    stats: Arc<Stats>,
    addr: SocketAddr,
    /// The channels' context: the server and the channels only hold weak references.
    _ctx: Arc<foxglove::Context>,
    /// The server's own thread pool: one worker, so the view never competes with the
    /// simulation for more than one core.
    runtime: Option<tokio::runtime::Runtime>,
}

impl std::fmt::Debug for LiveServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveServer")
            .field("addr", &self.addr)
            .field("topics", &self.channels.keys().collect::<Vec<_>>())
            .field("profile_xy", &self.profile_xy.is_some())
            .finish_non_exhaustive()
    }
}

impl LiveServer {
    /// Listens on `addr` and advertises `topics` (name, type name, full `ros2msg`
    /// definition), each with CDR messages. A taken port is an error naming it.
    pub fn start(addr: SocketAddr, topics: &[(String, String, String)]) -> Result<LiveServer> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("foxglove")
            .enable_all()
            .build()
            .context("starting the Foxglove server's runtime")?;
        let ctx = foxglove::Context::new();
        let mut channels = BTreeMap::new();
        for (topic, type_name, definition) in topics {
            let ch = ctx
                .channel_builder(topic.as_str())
                .message_encoding("cdr")
                .schema(Schema::new(
                    type_name.as_str(),
                    "ros2msg",
                    definition.as_bytes().to_vec(),
                ))
                .build_raw()
                .with_context(|| format!("advertising {topic}"))?;
            channels.insert(topic.clone(), ch);
        }
        let profile_xy = match channels.contains_key(topics::PROFILE) {
            true => Some(
                ctx.channel_builder(PROFILE_XY)
                    .message_encoding("json")
                    .schema(Schema::new(
                        "heapflow/ProfileXY",
                        "jsonschema",
                        PROFILE_XY_SCHEMA.as_bytes().to_vec(),
                    ))
                    .build_raw()
                    .with_context(|| format!("advertising {PROFILE_XY}"))?,
            ),
            false => None,
        };
        let stats = Arc::new(Stats::default());
        let handle = WebSocketServer::new()
            .name(NODE_NAME)
            .context(&ctx)
            .bind(addr.ip().to_string(), addr.port())
            .capabilities([Capability::Time])
            .message_backlog_size(BACKLOG)
            .listener(stats.clone())
            .tokio_runtime(runtime.handle())
            .start_blocking()
            .map_err(|e| match e {
                foxglove::FoxgloveError::Bind(io) => anyhow::anyhow!(
                    "--foxglove {addr}: cannot listen there: {io}{}",
                    if io.kind() == std::io::ErrorKind::AddrInUse {
                        " (another program, perhaps another heapflow --foxglove, holds the \
                         port; give another ADDR:PORT)"
                    } else {
                        ""
                    }
                ),
                e => anyhow::anyhow!("--foxglove {addr}: starting the server: {e}"),
            })?;
        let addr = SocketAddr::new(addr.ip(), handle.port());
        Ok(LiveServer {
            handle: Some(handle),
            channels,
            profile_xy,
            stats,
            addr,
            _ctx: ctx,
            runtime: Some(runtime),
        })
    }

    /// As [`LiveServer::start`], advertising every topic of [`live_topics`].
    pub fn start_live(addr: SocketAddr) -> Result<LiveServer> {
        let topics: Vec<(String, String, String)> = live_topics()
            .into_iter()
            .map(|(t, def)| (t.to_string(), def.type_name.to_string(), def.full_text()))
            .collect();
        Self::start(addr, &topics)
    }

    /// Where it listens (the port the system chose, when asked for port 0).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The URL a Foxglove client opens.
    pub fn url(&self) -> String {
        format!("ws://{}", self.addr)
    }

    /// Sends the CDR message `cdr` (encapsulation header included) of `topic`, logged
    /// at `log_time_ns` (simulated time), to the clients subscribed to it; never waits.
    /// A `/profile` scan also goes to [`PROFILE_XY`]'s subscribers.
    pub fn send(&self, topic: &str, log_time_ns: u64, cdr: &[u8]) {
        let meta = PartialMetadata {
            log_time: Some(log_time_ns),
        };
        if let Some(ch) = self.channels.get(topic) {
            ch.log_with_meta(cdr, meta);
        }
        if topic != topics::PROFILE {
            return;
        }
        if let Some(xy) = self.profile_xy.as_ref().filter(|c| c.has_sinks()) {
            // The bytes came from heapflow's own encoder or a bag it read; a scan that
            // does not decode has nothing to plot.
            if let Ok(scan) = crate::io::cdr::from_slice::<ProfileScan>(cdr) {
                xy.log_with_meta(profile_xy(&scan).as_bytes(), meta);
            }
        }
    }

    /// Sets the clients' clock to `ns` (simulated time).
    pub fn set_time(&self, ns: u64) {
        if let Some(h) = &self.handle {
            h.broadcast_time(ns);
        }
    }

    /// Whether some client subscribes to some channel.
    pub fn has_subscribers(&self) -> bool {
        self.channels.values().any(|c| c.has_sinks())
            || self.profile_xy.as_ref().is_some_and(|c| c.has_sinks())
    }

    /// Messages dropped so far from the queues of clients that read too slowly.
    pub fn dropped(&self) -> u64 {
        self.stats.dropped.load(Ordering::Relaxed)
    }

    /// Clients disconnected so far for sending what does not parse.
    pub fn rejected(&self) -> u64 {
        self.stats.rejected.load(Ordering::Relaxed)
    }

    /// Closes every connection and stops listening.
    pub fn stop(mut self) {
        self.stop_inner();
    }

    fn stop_inner(&mut self) {
        if let Some(h) = self.handle.take() {
            let done = h.stop();
            if let Some(rt) = &self.runtime {
                rt.block_on(done.wait());
            }
        }
        if let Some(rt) = self.runtime.take() {
            rt.shutdown_timeout(Duration::from_secs(1));
        }
        let dropped = self.dropped();
        if dropped > 0 {
            eprintln!(
                "[{NODE_NAME}] Foxglove clients that read too slowly lost {dropped} messages"
            );
        }
    }
}

impl Drop for LiveServer {
    fn drop(&mut self) {
        self.stop_inner();
    }
}

/// One topic the bridge takes from the graph.
struct Feed<T: RosMessage> {
    topic: &'static str,
    sub: Subscription<T>,
    bad: super::Undecodable,
    /// [ns] the log time of a message (its stamp, as the recorder logs it).
    stamp: fn(&T) -> u64,
}

fn ns(t: &crate::io::msgs::Time) -> u64 {
    t.to_nanos().max(0) as u64
}

/// A [`Feed`] of any type.
trait Pump: Send {
    /// Sends everything waiting to `server`; returns how many.
    fn pump(&mut self, server: &LiveServer, node: &Node, buf: &mut Vec<u8>) -> Result<u64>;
}

impl<T: RosMessage + Send + 'static> Pump for Feed<T> {
    fn pump(&mut self, server: &LiveServer, node: &Node, buf: &mut Vec<u8>) -> Result<u64> {
        let mut n = 0;
        while let Some(msg) =
            super::take_decodable(&self.sub, self.topic, &mut self.bad, (node, NODE_NAME))?
        {
            let t = (self.stamp)(&msg);
            // The bag writer's encoder, on the message as the recorder receives it: the
            // bytes the bag holds.
            crate::io::cdr::to_vec_into(&msg, buf)
                .with_context(|| format!("encoding {}", self.topic))?;
            server.send(self.topic, t, buf);
            if self.topic == topics::CLOCK {
                server.set_time(t);
            }
            n += 1;
        }
        Ok(n)
    }
}

fn feed<T: RosMessage + Send + 'static>(
    node: &mut Node,
    topic: &'static str,
    stamp: fn(&T) -> u64,
) -> Result<Box<dyn Pump>> {
    Ok(Box::new(Feed {
        topic,
        sub: subscription::<T>(node, topic)?,
        bad: super::Undecodable::default(),
        stamp,
    }))
}

/// The node `heapflow_foxglove`: subscribes to every heapflow topic on the graph, as
/// the recorder does, and hands each message to the server.
pub struct Bridge {
    node: Node,
    spinner: Option<JoinHandle<()>>,
    feeds: Vec<Box<dyn Pump>>,
    server: Arc<LiveServer>,
    buf: Vec<u8>,
    /// Messages handed to the server.
    pub forwarded: u64,
}

impl Bridge {
    /// Creates the node on `ctx`, feeding `server`.
    pub fn new(ctx: &Context, server: Arc<LiveServer>) -> Result<Bridge> {
        let mut node = ctx
            .new_node(
                NodeName::new("/", NODE_NAME).map_err(|e| anyhow::anyhow!("{e:?}"))?,
                NodeOptions::new().enable_rosout(true),
            )
            .context("creating node heapflow_foxglove")?;
        let n = &mut node;
        let feeds = vec![
            feed::<ProfileScan>(n, topics::PROFILE, |m| ns(&m.header.stamp))?,
            feed::<VibrationState>(n, topics::VIBRATION, |m| ns(&m.header.stamp))?,
            feed::<Clock>(n, topics::CLOCK, |m| ns(&m.clock))?,
            feed::<PointCloud2>(n, topics::GRAINS, |m| ns(&m.header.stamp))?,
            feed::<PointCloud2>(n, topics::PROFILE_POINTS, |m| ns(&m.header.stamp))?,
            feed::<FlowEstimate>(n, topics::FLOW, |m| ns(&m.header.stamp))?,
            feed::<NdtFit>(n, topics::NDT_FIT, |m| ns(&m.header.stamp))?,
            feed::<VelocityProfile>(n, topics::VELOCITY_PROFILE, |m| ns(&m.header.stamp))?,
            feed::<ShearBand>(n, topics::SHEAR_BAND, |m| ns(&m.header.stamp))?,
        ];
        debug_assert_eq!(feeds.len(), live_topics().len());
        let spinner = Some(spawn_spinner(&mut node)?);
        Ok(Bridge {
            node,
            spinner,
            feeds,
            server,
            buf: Vec::with_capacity(4096),
            forwarded: 0,
        })
    }

    /// Hands every message waiting to the server; returns how many.
    pub fn poll(&mut self) -> Result<u64> {
        let mut n = 0;
        for f in &mut self.feeds {
            n += f.pump(&self.server, &self.node, &mut self.buf)?;
        }
        self.forwarded += n;
        Ok(n)
    }

    /// Polls on a thread of its own until `stop` is set, then once more; the thread
    /// returns the bridge.
    pub fn spawn(mut self, stop: Arc<AtomicBool>) -> Result<JoinHandle<Result<Bridge>>> {
        Ok(std::thread::Builder::new()
            .name("foxglove-bridge".into())
            .spawn(move || -> Result<Bridge> {
                while !stop.load(Ordering::Acquire) {
                    if self.poll()? == 0 {
                        std::thread::sleep(Duration::from_millis(1));
                    }
                }
                self.poll()?;
                Ok(self)
            })?)
    }

    /// Leaves the graph.
    pub fn shutdown(mut self) {
        self.node.stop_spinner();
        if let Some(h) = self.spinner.take() {
            let _ = h.join();
        }
    }
}

/// A bridge polling on its own thread, and how to end it; dropped, it stops polling.
pub struct RunningBridge {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Result<Bridge>>>,
}

impl RunningBridge {
    /// Starts a [`Bridge`] on `ctx` feeding `server`, polling on its own thread.
    pub fn start(ctx: &Context, server: Arc<LiveServer>) -> Result<RunningBridge> {
        let stop = Arc::new(AtomicBool::new(false));
        let thread = Some(Bridge::new(ctx, server)?.spawn(stop.clone())?);
        Ok(RunningBridge { stop, thread })
    }

    /// Stops polling and leaves the graph; returns the messages forwarded.
    pub fn finish(mut self) -> Result<u64> {
        self.stop.store(true, Ordering::Release);
        let Some(thread) = self.thread.take() else {
            return Ok(0);
        };
        let b = thread
            .join()
            .map_err(|_| anyhow::anyhow!("the Foxglove bridge thread panicked"))??;
        let n = b.forwarded;
        b.shutdown();
        Ok(n)
    }
}

impl Drop for RunningBridge {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
    }
}

/// Options of `heapflow view`.
#[derive(Clone, Debug)]
pub struct ViewOptions {
    /// Where to listen.
    pub addr: SocketAddr,
    /// Speed factor: 2 plays twice as fast as recorded.
    pub rate: f64,
    /// Print nothing but warnings.
    pub quiet: bool,
}

/// Plays `bag` into a live server on `opts.addr`, with the timing of `heapflow play`,
/// once a client has subscribed to one of its topics; returns the messages sent. The
/// bytes sent are the bag's; topics of types heapflow does not know are left out (with
/// a note). A bag without `/clock` sets the clients' clock from the log times.
pub fn view(bag: &Path, opts: &ViewOptions, stop: &AtomicBool) -> Result<u64> {
    check_rate(opts.rate)?;
    let reader = BagReader::open(bag)?;
    let mut served = Vec::new();
    for t in reader.topics() {
        match defs::ALL.iter().find(|d| d.type_name == t.type_name) {
            Some(def) => served.push((t.name.clone(), t.type_name.clone(), def.full_text())),
            None => eprintln!(
                "[{NODE_NAME}] note: {} ({}) is not served: heapflow does not know its type",
                t.name, t.type_name
            ),
        }
    }
    if served.is_empty() {
        bail!("{}: no topic of a heapflow message type", bag.display());
    }
    let msgs = timeline(&reader, |name| served.iter().any(|(t, ..)| t == name))?;
    let server = LiveServer::start(opts.addr, &served)?;
    let has_clock = served.iter().any(|(t, ..)| t == topics::CLOCK);
    if !opts.quiet {
        eprintln!(
            "[{NODE_NAME}] serving {} ({} messages) on {}: in Foxglove, Open connection → \
             Foxglove WebSocket → {}; playing once a client subscribes (Ctrl-C to stop)",
            bag.display(),
            msgs.len(),
            server.addr(),
            server.url()
        );
    }
    while !server.has_subscribers() {
        if stop.load(Ordering::Relaxed) {
            return Ok(0);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let n = paced(&msgs, opts.rate, stop, |m| {
        server.send(&m.topic, m.log_time_ns, &m.data);
        if !has_clock {
            server.set_time(m.log_time_ns);
        } else if m.topic == topics::CLOCK {
            let c: Clock = crate::io::cdr::from_slice(&m.data)
                .with_context(|| format!("{} at {} ns", m.topic, m.log_time_ns))?;
            server.set_time(ns(&c.clock));
        }
        Ok(())
    })?;
    // What is queued reaches the clients before the connections close.
    std::thread::sleep(Duration::from_millis(200));
    server.stop();
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn addresses_parse_and_a_bad_one_names_the_flag() {
        assert_eq!(
            parse_addr(DEFAULT_ADDR).unwrap(),
            "127.0.0.1:8765".parse().unwrap()
        );
        assert!(parse_addr("[::1]:9000").unwrap().is_ipv6());
        let e = parse_addr("localhost").unwrap_err().to_string();
        assert!(e.contains("--foxglove") && e.contains("ADDR:PORT"), "{e}");
    }

    #[test]
    fn every_live_topic_has_a_heapflow_schema() {
        for (topic, def) in live_topics() {
            assert!(topic.starts_with('/'), "{topic}");
            assert!(defs::ALL.iter().any(|d| std::ptr::eq(*d, def)), "{topic}");
        }
    }
}
