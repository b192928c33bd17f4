//! The render service on the graph: `/stitch4d/render_request` in, `/stitch4d/render_result`
//! (and the colour on `/stitch4d/render/image`) out, and the service `/stitch4d/render`
//! (`stitch4d/srv/Render`), all served from the engine's snapshots by two render lanes
//! ([`RenderServer`]s sharing one set of limits and one render memory) on threads of their
//! own: renders never wait for a training step, and a small render never waits for a
//! large one.
//!
//! **The service.** We serve the service's DDS topics (`rq/stitch4d/renderRequest`,
//! `rr/stitch4d/renderReply`) ourselves, with the project's codec, in the request mapping
//! the node's settings name ([`ServiceMapping`]): the Cyclone DDS mapping (a 16-byte
//! request-id prefix, [`cyclone_service`]; the default) or the Enhanced mapping of Fast
//! DDS peers (the id in sample identities and inline QoS; a fragmented reply with inline
//! QoS needs the vendored RustDDS's DATA_FRAG fix).
//!
//! A malformed request (bytes our codec cannot decode) is logged with the decoder's field
//! and offset and counted; the loop keeps running.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use ros2_client::{Context, Node, Publisher, Subscription};

use super::cyclone_service::{self, ServiceTopics};
use super::service_mapping::{
    decode_request, reply_to, ReplyTo, ReplyWriter, SendError, ServiceMapping,
};
use super::wire::{decode_body, RawBody, Wire};
use super::{
    reliable_qos, topic_name, type_name, RosError, RENDER_IMAGE_TOPIC, RENDER_REQUEST_TOPIC,
    RENDER_RESULT_TOPIC,
};
use crate::msgs::sensor_msgs::Image;
use crate::msgs::stitch4d::{
    RenderRequest, RenderResult, RenderServiceRequest, RenderServiceResponse,
};
use crate::msgs::RosMessage;
use crate::nodes::{RenderCounts, RenderServer};
use crate::splat::Backend;

/// Live counters of the render loop (read by the status publisher).
#[derive(Debug, Default)]
pub struct RenderLoopCounts {
    pub ok: AtomicU64,
    pub failed: AtomicU64,
    pub malformed: AtomicU64,
    /// Requests the transport lost before this node read them (gaps in a client's
    /// sequence numbers: a reader history that overflowed, a sample given up on).
    pub lost: AtomicU64,
    /// (snapshot step, wall clock ns) of answered renders not yet read by the node's
    /// latency tracker (`RenderLoopCounts::take_rendered`), the newest 1024.
    pub rendered: std::sync::Mutex<std::collections::VecDeque<(u64, i64)>>,
}

impl RenderLoopCounts {
    fn record_render(&self, step: u64) {
        let mut q = self.rendered.lock().unwrap_or_else(|e| e.into_inner());
        q.push_back((step, crate::nodes::bridge::wall_ns()));
        while q.len() > 1024 {
            q.pop_front();
        }
    }

    /// The answered renders since the last call, oldest first.
    pub fn take_rendered(&self) -> Vec<(u64, i64)> {
        let mut q = self.rendered.lock().unwrap_or_else(|e| e.into_inner());
        q.drain(..).collect()
    }
}

/// The `/stitch4d/render` service (in the mapping the settings name, see the module docs).
pub const RENDER_SERVICE: &str = "/stitch4d/render";
pub const RENDER_SERVICE_TYPE: &str = "stitch4d/srv/Render";

/// What the reader thread takes requests from.
struct Inputs {
    requests: Subscription<RawBody>,
    service: Subscription<RawBody>,
    mapping: ServiceMapping,
}

/// What answers go out on (shared by the reader thread, which answers a full inbox at
/// once, and the render thread). Each answer path has two writers on its topic: a reliable
/// writer delivers its samples in order, so a small reply written after a 29 MB one waited
/// for all of it (51 s, issue 32); replies of [`BULK_BYTES`] or more go through a writer
/// of their own, and everything else never queues behind them. The bulk writers and the
/// image topic keep one sample of history (a retained reply is memory the node holds).
struct Outputs {
    results: Publisher<Wire<RenderResult>>,
    results_bulk: Publisher<Wire<RenderResult>>,
    images: Publisher<Wire<Image>>,
    service: ReplyWriter,
    service_bulk: ReplyWriter,
    /// Bytes of the last sample in each one-sample history (results_bulk, service_bulk,
    /// images), and their sum, which the render server counts against its budget.
    last: [std::sync::atomic::AtomicU64; 3],
    held: Arc<std::sync::atomic::AtomicU64>,
}

/// Replies with at least this many image bytes go through the bulk writers.
const BULK_BYTES: usize = 256 << 10;

/// History of the writers of small replies (at most `QUICK_DEPTH × BULK_BYTES` held).
const QUICK_DEPTH: usize = 64;

impl Outputs {
    fn answer(&self, origin: &Origin, r: RenderResult) {
        let bytes = r.image.data.len() + r.depth.data.len() + r.compressed_image.data.len();
        let bulk = bytes >= BULK_BYTES;
        match origin {
            Origin::Topic if bulk => {
                publish(&self.results_bulk, r, RENDER_RESULT_TOPIC);
                self.holds(0, bytes);
            }
            Origin::Topic => publish(&self.results, r, RENDER_RESULT_TOPIC),
            Origin::Service(to) => {
                send_reply(
                    if bulk {
                        &self.service_bulk
                    } else {
                        &self.service
                    },
                    to,
                    &RenderServiceResponse { result: r },
                );
                if bulk {
                    self.holds(1, bytes);
                }
            }
        }
    }

    fn image(&self, image: Image) {
        let bytes = image.data.len();
        publish(&self.images, image, RENDER_IMAGE_TOPIC);
        self.holds(2, bytes);
    }

    /// One-sample history `i` now holds `bytes` (its previous sample replaced).
    fn holds(&self, i: usize, bytes: usize) {
        self.last[i].store(bytes as u64, Ordering::Relaxed);
        let sum = self.last.iter().map(|b| b.load(Ordering::Relaxed)).sum();
        self.held.store(sum, Ordering::Relaxed);
    }
}

/// Where a queued request's answer goes.
enum Origin {
    Topic,
    /// The service: whom the reply answers, in the service's mapping.
    Service(ReplyTo),
}

/// A request read off the graph: where its answer goes and when it arrived (the
/// transport's reception time), so that deadlines count from arrival.
struct Incoming {
    req: RenderRequest,
    origin: Origin,
    arrived: Instant,
}

/// Requests read but not yet taken by the render thread, at most: the reader thread reads
/// every sample as it comes (the DDS reader's history never overflows while a render
/// runs) and answers BUSY at once past this.
const INBOX: usize = 256;

/// History depth of the request readers (the reader thread empties them every ms).
const REQUEST_DEPTH: usize = 128;

fn endpoints(
    ctx: &Context,
    node: &mut Node,
    held: Arc<std::sync::atomic::AtomicU64>,
    mapping: ServiceMapping,
) -> Result<(Inputs, Outputs), RosError> {
    let qos = reliable_qos(16);
    let in_qos = reliable_qos(REQUEST_DEPTH);
    let err = |what: &str| {
        let what = what.to_string();
        move |e: ros2_client::CreateError| RosError::Create {
            what,
            detail: format!("{e:?}"),
        }
    };
    let req_t = node
        .create_topic(
            &topic_name(RENDER_REQUEST_TOPIC)?,
            type_name(RenderRequest::TYPE)?,
            &in_qos,
        )
        .map_err(err(RENDER_REQUEST_TOPIC))?;
    let res_t = node
        .create_topic(
            &topic_name(RENDER_RESULT_TOPIC)?,
            type_name(RenderResult::TYPE)?,
            &qos,
        )
        .map_err(err(RENDER_RESULT_TOPIC))?;
    let img_t = node
        .create_topic(
            &topic_name(RENDER_IMAGE_TOPIC)?,
            type_name(Image::TYPE)?,
            &qos,
        )
        .map_err(err(RENDER_IMAGE_TOPIC))?;
    let service_topics = ServiceTopics::new(RENDER_SERVICE, RENDER_SERVICE_TYPE)?;
    let service_in = cyclone_service::service_topic(
        ctx,
        &service_topics.request_topic,
        &service_topics.request_type,
    )?;
    let service_out = cyclone_service::service_topic(
        ctx,
        &service_topics.reply_topic,
        &service_topics.response_type,
    )?;
    let inputs = Inputs {
        requests: node
            .create_subscription(&req_t, None)
            .map_err(err(RENDER_REQUEST_TOPIC))?,
        service: node
            .create_subscription(&service_in, Some(in_qos.clone()))
            .map_err(err(RENDER_SERVICE))?,
        mapping,
    };
    let one = Some(reliable_qos(1));
    let outputs = Outputs {
        results: node
            .create_publisher(&res_t, Some(reliable_qos(QUICK_DEPTH)))
            .map_err(err(RENDER_RESULT_TOPIC))?,
        results_bulk: node
            .create_publisher(&res_t, one.clone())
            .map_err(err(RENDER_RESULT_TOPIC))?,
        images: node
            .create_publisher(&img_t, one.clone())
            .map_err(err(RENDER_IMAGE_TOPIC))?,
        service_bulk: ReplyWriter::new(ctx, node, &service_out, 1, mapping)?,
        service: ReplyWriter::new(ctx, node, &service_out, QUICK_DEPTH, mapping)?,
        last: Default::default(),
        held,
    };
    Ok((inputs, outputs))
}

/// Publishes, retrying while the reliable writer's window is full (bounded: ~1 s).
fn publish<M: RosMessage>(p: &Publisher<Wire<M>>, m: M, what: &str) {
    publish_raw(p, Wire(m), what)
}

fn publish_raw<T: serde::Serialize>(p: &Publisher<T>, msg: T, what: &str) {
    let mut msg = msg;
    for _ in 0..10 {
        match p.publish(msg) {
            Ok(()) => return,
            Err(ros2_client::WriteError::WouldBlock { data }) => {
                msg = data;
                std::thread::sleep(Duration::from_millis(100));
            }
            Err(e) => {
                tracing::warn!("publishing {what} failed: {e}");
                return;
            }
        }
    }
    tracing::warn!("publishing {what} gave up: the reliable writer stayed full for 1 s");
}

/// Sends a service reply, retrying while the reliable writer's window is full (bounded:
/// ~1 s, as [`publish_raw`]).
fn send_reply<M: RosMessage>(w: &ReplyWriter, to: &ReplyTo, msg: &M) {
    let mut body = ReplyWriter::body(to, msg);
    for _ in 0..10 {
        match w.try_send(to, body) {
            Ok(()) => return,
            Err(SendError::WouldBlock(b)) => {
                body = b;
                std::thread::sleep(Duration::from_millis(100));
            }
            Err(SendError::Failed(e)) => {
                tracing::warn!("publishing {RENDER_SERVICE} reply failed: {e}");
                return;
            }
        }
    }
    tracing::warn!(
        "publishing {RENDER_SERVICE} reply gave up: the reliable writer stayed full for 1 s"
    );
}

/// When the transport received a sample, as an `Instant` (now when it does not say).
fn arrival(info: &ros2_client::MessageInfo, now: Instant) -> Instant {
    let Some(t) = info.received_timestamp() else {
        return now;
    };
    let ago_ns = crate::nodes::bridge::wall_ns().saturating_sub(t.to_nanos());
    if ago_ns <= 0 {
        return now;
    }
    now.checked_sub(Duration::from_nanos(ago_ns as u64))
        .unwrap_or(now)
}

/// The reader thread: every request sample is taken as soon as it arrives, decoded, and
/// handed to the render thread through the bounded inbox; a full inbox is answered BUSY
/// here and now, a malformed sample and a transport gap are counted and logged.
/// Where the reader thread hands requests to: the lane of small renders, and the lane
/// of large ones.
struct Inboxes {
    quick: std::sync::mpsc::SyncSender<Incoming>,
    large: std::sync::mpsc::SyncSender<Incoming>,
}

fn read_requests(
    inputs: Inputs,
    outputs: Arc<Outputs>,
    inboxes: Inboxes,
    stop: Arc<AtomicBool>,
    counts: Arc<RenderLoopCounts>,
) {
    let mut gaps = super::Gaps::default();
    let mut service_gaps = super::Gaps::default();
    let rt = crate::nodes::runtime::Runtime::sharing(stop, Duration::from_millis(5));
    let deliver = |inc: Incoming| -> bool {
        let inbox = if crate::nodes::render::is_large_render(&inc.req) {
            &inboxes.large
        } else {
            &inboxes.quick
        };
        match inbox.try_send(inc) {
            Ok(()) => true,
            Err(std::sync::mpsc::TrySendError::Full(inc)) => {
                counts.failed.fetch_add(1, Ordering::Relaxed);
                let r = crate::nodes::render::refusal(
                    &inc.req,
                    RenderResult::STATUS_BUSY,
                    format!("render inbox full ({INBOX} requests waiting)"),
                    inc.arrived,
                );
                tracing::info!("render request {} refused: {}", r.id, r.message);
                outputs.answer(&inc.origin, r);
                true
            }
            Err(std::sync::mpsc::TrySendError::Disconnected(_)) => false,
        }
    };
    let lost = |what: &str, n: u64| {
        if n > 0 {
            counts.lost.fetch_add(n, Ordering::Relaxed);
            tracing::warn!("{n} {what} lost by the transport before this node read them (a gap in the client's sequence numbers)");
        }
    };
    let ran = rt.run(|turn| {
        let (topic, n) = super::take_with(
            &inputs.requests,
            RENDER_REQUEST_TOPIC,
            &counts.malformed,
            Some(&mut gaps),
            decode_body::<RenderRequest>,
        );
        lost("render requests", n);
        let (service, n) = super::take_with(
            &inputs.service,
            RENDER_SERVICE,
            &counts.malformed,
            Some(&mut service_gaps),
            |body: &[u8]| decode_request::<RenderServiceRequest>(inputs.mapping, body),
        );
        lost("service requests", n);
        let flow = if topic.is_empty() && service.is_empty() {
            crate::nodes::runtime::Flow::Idle
        } else {
            crate::nodes::runtime::Flow::Busy
        };
        let incoming = topic
            .into_iter()
            .map(|(req, info)| (req, Origin::Topic, info))
            .chain(service.into_iter().map(|((prefix, r), info)| {
                let to = reply_to(prefix, &info);
                (r.request, Origin::Service(to), info)
            }));
        for (req, origin, info) in incoming {
            let arrived = arrival(&info, turn.now);
            if !deliver(Incoming {
                req,
                origin,
                arrived,
            }) {
                return Ok(crate::nodes::runtime::Flow::Stop);
            }
        }
        Ok::<_, std::convert::Infallible>(flow)
    });
    if let Err(e) = ran {
        match e {}
    }
}

/// The render loop's threads; [`RenderLoop::join`] waits for both lanes.
pub struct RenderLoop {
    lanes: Vec<JoinHandle<RenderCounts>>,
}

impl RenderLoop {
    /// Waits for the lanes to end (after the node's stop) and sums what they answered.
    pub fn join(self) -> Result<RenderCounts, String> {
        let mut sum = RenderCounts::default();
        for lane in self.lanes {
            let c = lane
                .join()
                .map_err(|_| "a render thread panicked".to_string())?;
            sum.add(&c);
        }
        Ok(sum)
    }
}

/// Starts the render loop: a reader thread that takes every request as it arrives, and
/// two render lanes that serve them in order from the snapshots — `quick` for renders of
/// at most one tile, `large` for the others ([`crate::nodes::render::is_large_render`]),
/// so a small render never waits behind a large one (`large` is `quick.lane(…)`: they
/// share the limits and the render memory). All end when `stop` is set.
#[allow(clippy::too_many_arguments)]
pub fn spawn_render_loop<B: Backend<f32> + Send + 'static>(
    ctx: &Context,
    node: &mut Node,
    quick: RenderServer<B>,
    large: RenderServer<B>,
    mapping: ServiceMapping,
    stop: Arc<AtomicBool>,
    counts: Arc<RenderLoopCounts>,
) -> Result<RenderLoop, RosError> {
    let (inputs, outputs) = endpoints(ctx, node, quick.held_replies(), mapping)?;
    let outputs = Arc::new(outputs);
    let (quick_tx, quick_inbox) = std::sync::mpsc::sync_channel::<Incoming>(INBOX);
    let (large_tx, large_inbox) = std::sync::mpsc::sync_channel::<Incoming>(INBOX);
    let thread_err = |e: std::io::Error| RosError::Create {
        what: "render thread".into(),
        detail: e.to_string(),
    };
    {
        let (outputs, stop, counts) = (outputs.clone(), stop.clone(), counts.clone());
        let inboxes = Inboxes {
            quick: quick_tx,
            large: large_tx,
        };
        std::thread::Builder::new()
            .name("render-in".into())
            .spawn(move || read_requests(inputs, outputs, inboxes, stop, counts))
            .map_err(thread_err)?;
    }
    let mut lanes = Vec::new();
    for (name, server, inbox) in [
        ("render", quick, quick_inbox),
        ("render-large", large, large_inbox),
    ] {
        let (outputs, stop, counts) = (outputs.clone(), stop.clone(), counts.clone());
        lanes.push(
            std::thread::Builder::new()
                .name(name.into())
                .spawn(move || serve_lane(name, server, inbox, &outputs, stop, &counts))
                .map_err(thread_err)?,
        );
    }
    Ok(RenderLoop { lanes })
}

/// One render lane's thread: takes its inbox's requests into its server's queue
/// (refusals answered at once) and serves the queue in order, until `stop`.
fn serve_lane<B: Backend<f32> + Send>(
    name: &str,
    mut server: RenderServer<B>,
    inbox: std::sync::mpsc::Receiver<Incoming>,
    outputs: &Outputs,
    stop: Arc<AtomicBool>,
    counts: &RenderLoopCounts,
) -> RenderCounts {
    // Renders run on a rayon pool of their own: on the global pool a render's tasks
    // queue behind whatever parallel pass training has in flight (rayon workers drain
    // their own deques before the injector), so a render waited for a whole training
    // forward/backward; here the OS shares the cores.
    let threads = std::thread::available_parallelism().map_or(2, |n| n.get());
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name({
            let name = name.to_string();
            move |i| format!("{name}-{i}")
        })
        .build();
    if let Err(e) = &pool {
        tracing::warn!("{name} thread pool not created ({e}); rendering on the shared pool");
    }
    let mut origins: std::collections::VecDeque<Origin> = Default::default();
    // the node runtime's loop, on this thread, ending with the node's stop
    let rt = crate::nodes::runtime::Runtime::sharing(stop, Duration::from_millis(2));
    let ran = rt.run(|_| {
        let mut busy = false;
        // Take every request read so far (refusals are answered at once).
        while let Ok(inc) = inbox.try_recv() {
            busy = true;
            match server.submit(inc.req, inc.arrived) {
                Some(r) => {
                    counts.failed.fetch_add(1, Ordering::Relaxed);
                    tracing::info!("render request {} refused: {}", r.id, r.message);
                    outputs.answer(&inc.origin, r);
                }
                // queued: its answer goes back the way it came, in queue order
                None => origins.push_back(inc.origin),
            }
        }
        let next = match &pool {
            Ok(p) => p.install(|| server.serve_next()),
            Err(_) => server.serve_next(),
        };
        if let Some(r) = next {
            busy = true;
            let origin = origins.pop_front().unwrap_or(Origin::Topic);
            if r.status == RenderResult::STATUS_OK {
                counts.ok.fetch_add(1, Ordering::Relaxed);
                counts.record_render(r.model_step);
                outputs.image(r.image.clone());
                // one line per refusal; successes are counted in the 1 Hz status line
                tracing::debug!(
                    "render {} answered in {:.1} ms ({:.1} ms waiting, {name})",
                    r.id,
                    r.latency_ms,
                    r.waited_ms
                );
            } else {
                counts.failed.fetch_add(1, Ordering::Relaxed);
                tracing::info!(
                    "render {} refused (status {}, {:.1} ms): {}",
                    r.id,
                    r.status,
                    r.latency_ms,
                    r.message
                );
            }
            outputs.answer(&origin, r);
        }
        Ok::<_, std::convert::Infallible>(if busy {
            crate::nodes::runtime::Flow::Busy
        } else {
            crate::nodes::runtime::Flow::Idle
        })
    });
    if let Err(e) = ran {
        match e {}
    }
    server.counts()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::RosMessage;
    use crate::ros::cyclone_service::{self, split_request, with_request_id};
    use ros2_client::{Gid, MessageInfo, ROSTime};

    fn info(received_ns: Option<i64>, seq: i64, writer: u8) -> MessageInfo {
        MessageInfo::new(
            received_ns.map(ROSTime::from_nanos),
            None,
            seq,
            Gid::from([writer; 16]),
            None,
        )
    }

    /// A request's wait counts from the transport's reception, not from when the render
    /// loop took it (issue 32, item 8): one received 4 s ago has waited 4 s.
    #[test]
    fn a_request_has_waited_since_it_arrived() {
        let now = Instant::now();
        let wall = crate::nodes::bridge::wall_ns();
        let at = arrival(&info(Some(wall - 4_000_000_000), 1, 1), now);
        let waited = now.duration_since(at).as_secs_f64();
        assert!((waited - 4.0).abs() < 0.05, "{waited}");
        // no reception time, or one from the future (another host's clock): now
        assert_eq!(arrival(&info(None, 1, 1), now), now);
        assert_eq!(arrival(&info(Some(wall + 9_000_000_000), 1, 1), now), now);
    }

    /// Gaps in a client's sequence numbers are the requests the transport lost.
    #[test]
    fn sequence_gaps_count_what_the_transport_lost() {
        let mut g = crate::ros::Gaps::default();
        assert_eq!(g.skipped(&info(None, 1, 1)), 0);
        assert_eq!(g.skipped(&info(None, 2, 1)), 0);
        assert_eq!(g.skipped(&info(None, 7, 1)), 4);
        // per writer: another client's numbers are its own
        assert_eq!(g.skipped(&info(None, 1, 2)), 0);
        assert_eq!(g.skipped(&info(None, 8, 1)), 0);
    }

    /// The render service's halves are one-field structs: on the wire, after the request
    /// id, exactly the request's (result's) body, as the Cyclone mapping sends them.
    #[test]
    fn service_request_and_reply_layout() {
        let t = ServiceTopics::new(RENDER_SERVICE, RENDER_SERVICE_TYPE).unwrap();
        assert_eq!(
            (t.request_topic.as_str(), t.reply_topic.as_str()),
            ("rq/stitch4d/renderRequest", "rr/stitch4d/renderReply")
        );
        let req = RenderRequest {
            id: 3,
            width: 8,
            height: 4,
            projection: RenderRequest::PROJECTION_EQUIRECTANGULAR,
            ..Default::default()
        };
        let mut body = vec![7u8; cyclone_service::REQUEST_ID_LEN];
        body.extend_from_slice(&req.encode()[4..]);
        let (id, got) = split_request::<RenderServiceRequest>(&body).unwrap();
        assert_eq!((id, got.request), ([7u8; 16], req));
        assert!(split_request::<RenderServiceRequest>(&body[..20]).is_err());
        let res = RenderResult {
            id: 3,
            message: "m".into(),
            ..Default::default()
        };
        let reply = with_request_id(
            &[9u8; 16],
            &RenderServiceResponse {
                result: res.clone(),
            },
        );
        assert_eq!(&reply.0[..16], &[9u8; 16]);
        assert_eq!(&reply.0[16..], &res.encode()[4..]);
    }
}
