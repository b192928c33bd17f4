//! The render service on the graph: `/stitch4d/render_request` in, `/stitch4d/render_result`
//! (and the colour on `/stitch4d/render/image`) out, and the service `/stitch4d/render`
//! (`stitch4d/srv/Render`), all served by one [`RenderServer`] (one queue, one limit) from
//! the engine's snapshots on a thread of its own, so renders never wait for a training step.
//!
//! **The service and RustDDS 0.15.1.** ros2-client's `Server` puts inline QoS on every
//! reply, and RustDDS 0.15.1 writes a malformed DATA_FRAG for a fragmented sample with
//! inline QoS, so a reply larger than one datagram (≈ 65 KB on loopback, ≈ 1.4 KB on a
//! 1500-MTU link: any rendered image) never arrives (notes/ros2.md, "Services measured
//! here"). We serve the service's DDS topics ourselves instead, in the Cyclone DDS request
//! mapping (`rmw_cyclonedds_cpp`): `rq/stitch4d/renderRequest` carries a 16-byte
//! `{u64 writer guid, i64 sequence}` prefix before the request, echoed unchanged before
//! the reply on `rr/stitch4d/renderReply`. No inline QoS, so large replies fragment like
//! any topic sample. Peers on the Fast DDS default RMW (request id in inline QoS only)
//! cannot be answered this way; that needs the RustDDS fix (not vendored yet).
//!
//! A malformed request (bytes our codec cannot decode) is logged with the decoder's field
//! and offset and counted; the loop keeps running.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use ros2_client::{Context, Node, Publisher, Subscription};

use super::wire::{decode_body, RawBody, RawSeed, Wire, WireBytes};
use super::{
    reliable_qos, topic_name, type_name, RosError, RENDER_IMAGE_TOPIC, RENDER_REQUEST_TOPIC,
    RENDER_RESULT_TOPIC,
};
use crate::msgs::sensor_msgs::Image;
use crate::msgs::stitch4d::{RenderRequest, RenderResult};
use crate::msgs::RosMessage;
use crate::nodes::{RenderCounts, RenderServer};
use crate::splat::Backend;

/// Live counters of the render loop (read by the status publisher).
#[derive(Debug, Default)]
pub struct RenderLoopCounts {
    pub ok: AtomicU64,
    pub failed: AtomicU64,
    pub malformed: AtomicU64,
}

/// DDS topics of the `/stitch4d/render` service (Cyclone mapping, see the module docs).
pub const RENDER_SERVICE_REQUEST_DDS: &str = "rq/stitch4d/renderRequest";
pub const RENDER_SERVICE_REPLY_DDS: &str = "rr/stitch4d/renderReply";
/// DDS type names of the service halves.
pub const RENDER_SERVICE_REQUEST_TYPE: &str = "stitch4d::srv::dds_::Render_Request_";
pub const RENDER_SERVICE_RESPONSE_TYPE: &str = "stitch4d::srv::dds_::Render_Response_";
/// Length of the Cyclone request-id prefix `{u64 guid, i64 seq}`.
pub const CYCLONE_REQUEST_ID_LEN: usize = 16;

struct Endpoints {
    requests: Subscription<RawBody>,
    results: Publisher<Wire<RenderResult>>,
    images: Publisher<Wire<Image>>,
    service_requests: Subscription<RawBody>,
    service_replies: Publisher<WireBytes>,
}

/// Where a queued request's answer goes.
enum Origin {
    Topic,
    /// The service: the request-id prefix to echo.
    Service([u8; CYCLONE_REQUEST_ID_LEN]),
}

fn endpoints(ctx: &Context, node: &mut Node) -> Result<Endpoints, RosError> {
    let qos = reliable_qos(16);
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
            &qos,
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
    let dp = ctx.domain_participant();
    let dds_qos: ros2_client::dds::rustdds::QosPolicies = (&qos).into();
    let raw_topic = |name: &str, ty: &str| {
        dp.create_topic(
            name.to_string(),
            ty.to_string(),
            &dds_qos,
            ros2_client::dds::rustdds::TopicKind::NoKey,
        )
        .map_err(|e| RosError::Create {
            what: name.to_string(),
            detail: format!("{e:?}"),
        })
    };
    let srq_t = raw_topic(RENDER_SERVICE_REQUEST_DDS, RENDER_SERVICE_REQUEST_TYPE)?;
    let srr_t = raw_topic(RENDER_SERVICE_REPLY_DDS, RENDER_SERVICE_RESPONSE_TYPE)?;
    Ok(Endpoints {
        requests: node
            .create_subscription(&req_t, None)
            .map_err(err(RENDER_REQUEST_TOPIC))?,
        results: node
            .create_publisher(&res_t, None)
            .map_err(err(RENDER_RESULT_TOPIC))?,
        images: node
            .create_publisher(&img_t, None)
            .map_err(err(RENDER_IMAGE_TOPIC))?,
        service_requests: node
            .create_subscription(&srq_t, None)
            .map_err(err(RENDER_SERVICE_REQUEST_DDS))?,
        service_replies: node
            .create_publisher(&srr_t, None)
            .map_err(err(RENDER_SERVICE_REPLY_DDS))?,
    })
}

/// Splits a Cyclone-mapping service request into its id prefix and the request.
pub fn parse_service_request(
    body: &[u8],
) -> Result<([u8; CYCLONE_REQUEST_ID_LEN], RenderRequest), String> {
    let Some((id, rest)) = body.split_first_chunk::<CYCLONE_REQUEST_ID_LEN>() else {
        return Err(format!(
            "service request of {} bytes is shorter than its {CYCLONE_REQUEST_ID_LEN}-byte request id",
            body.len()
        ));
    };
    // The prefix is 16 bytes, a multiple of every CDR alignment, so the request decodes
    // as if it started the body.
    decode_body::<RenderRequest>(rest)
        .map(|r| (*id, r))
        .map_err(|e| e.to_string())
}

/// A Cyclone-mapping service reply: the echoed id prefix, then the result.
pub fn service_reply(id: &[u8; CYCLONE_REQUEST_ID_LEN], result: &RenderResult) -> WireBytes {
    let enc = result.encode();
    let mut body = Vec::with_capacity(CYCLONE_REQUEST_ID_LEN + enc.len());
    body.extend_from_slice(id);
    body.extend_from_slice(enc.get(4..).unwrap_or_default());
    WireBytes(body)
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

/// Starts the render loop on its own thread; it ends when `stop` is set.
pub fn spawn_render_loop<B: Backend<f32> + Send + 'static>(
    ctx: &Context,
    node: &mut Node,
    mut server: RenderServer<B>,
    stop: Arc<AtomicBool>,
    counts: Arc<RenderLoopCounts>,
) -> Result<JoinHandle<RenderCounts>, RosError> {
    let ep = endpoints(ctx, node)?;
    let handle = std::thread::Builder::new()
        .name("render".into())
        .spawn(move || {
            let mut origins: std::collections::VecDeque<Origin> = Default::default();
            let answer = |origin: &Origin, r: RenderResult| match origin {
                Origin::Topic => publish(&ep.results, r, RENDER_RESULT_TOPIC),
                Origin::Service(id) => {
                    publish_raw(&ep.service_replies, service_reply(id, &r), RENDER_SERVICE_REPLY_DDS)
                }
            };
            while !stop.load(Ordering::Relaxed) {
                let mut busy = false;
                // Take every waiting request first (refusals are answered at once).
                loop {
                    match ep.requests.take_seed(RawSeed) {
                        Ok(Some((raw, _info))) => {
                            busy = true;
                            match decode_body::<RenderRequest>(&raw.0) {
                                Ok(req) => {
                                    if let Some(r) = server.submit(req, Instant::now()) {
                                        counts.failed.fetch_add(1, Ordering::Relaxed);
                                        tracing::info!(
                                            "render request {} refused: {}",
                                            r.id,
                                            r.message
                                        );
                                        publish(&ep.results, r, RENDER_RESULT_TOPIC);
                                    }
                                }
                                Err(e) => {
                                    counts.malformed.fetch_add(1, Ordering::Relaxed);
                                    tracing::warn!(
                                        "malformed {RENDER_REQUEST_TOPIC} sample ignored: {e}"
                                    );
                                }
                            }
                        }
                        Ok(None) => break,
                        Err(e) => {
                            counts.malformed.fetch_add(1, Ordering::Relaxed);
                            tracing::warn!(
                                "unreadable {RENDER_REQUEST_TOPIC} sample ignored: {e:?}"
                            );
                        }
                    }
                }
                loop {
                    match ep.service_requests.take_seed(RawSeed) {
                        Ok(Some((raw, _info))) => {
                            busy = true;
                            match parse_service_request(&raw.0) {
                                Ok((id, req)) => match server.submit(req, Instant::now()) {
                                    Some(r) => {
                                        counts.failed.fetch_add(1, Ordering::Relaxed);
                                        tracing::info!("service request {} refused: {}", r.id, r.message);
                                        answer(&Origin::Service(id), r);
                                    }
                                    None => origins.push_back(Origin::Service(id)),
                                },
                                Err(e) => {
                                    counts.malformed.fetch_add(1, Ordering::Relaxed);
                                    tracing::warn!("malformed {RENDER_SERVICE_REQUEST_DDS} sample ignored: {e}");
                                }
                            }
                        }
                        Ok(None) => break,
                        Err(e) => {
                            counts.malformed.fetch_add(1, Ordering::Relaxed);
                            tracing::warn!("unreadable {RENDER_SERVICE_REQUEST_DDS} sample ignored: {e:?}");
                        }
                    }
                }
                if let Some(r) = server.serve_next() {
                    busy = true;
                    let origin = origins.pop_front().unwrap_or(Origin::Topic);
                    if r.status == RenderResult::STATUS_OK {
                        counts.ok.fetch_add(1, Ordering::Relaxed);
                        publish(&ep.images, r.image.clone(), RENDER_IMAGE_TOPIC);
                    } else {
                        counts.failed.fetch_add(1, Ordering::Relaxed);
                    }
                    // one line per refusal; successes are counted in the 1 Hz status line
                    if r.status == RenderResult::STATUS_OK {
                        tracing::debug!("render {} answered in {:.1} ms", r.id, r.latency_ms);
                    } else {
                        tracing::info!(
                            "render {} refused (status {}, {:.1} ms): {}",
                            r.id,
                            r.status,
                            r.latency_ms,
                            r.message
                        );
                    }
                    answer(&origin, r);
                }
                if !busy {
                    std::thread::sleep(Duration::from_millis(2));
                }
            }
            server.counts()
        })
        .map_err(|e| RosError::Create {
            what: "render thread".into(),
            detail: e.to_string(),
        })?;
    Ok(handle)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::stitch4d::{RenderServiceRequest, RenderServiceResponse};

    /// The Cyclone mapping's bytes: prefix + the service struct's body, which for these
    /// one-field structs is the request's (result's) body.
    #[test]
    fn service_request_and_reply_layout() {
        let req = RenderRequest {
            id: 3,
            width: 8,
            height: 4,
            projection: RenderRequest::PROJECTION_EQUIRECTANGULAR,
            ..Default::default()
        };
        let mut body = vec![7u8; CYCLONE_REQUEST_ID_LEN];
        body.extend_from_slice(
            &RenderServiceRequest {
                request: req.clone(),
            }
            .encode()[4..],
        );
        let (id, got) = parse_service_request(&body).unwrap();
        assert_eq!((id, got), ([7u8; CYCLONE_REQUEST_ID_LEN], req));
        assert!(parse_service_request(&body[..10])
            .unwrap_err()
            .contains("shorter"));
        assert!(parse_service_request(&body[..20]).is_err());
        let res = RenderResult {
            id: 3,
            message: "m".into(),
            ..Default::default()
        };
        let reply = service_reply(&[9u8; CYCLONE_REQUEST_ID_LEN], &res);
        assert_eq!(
            &reply.0[..CYCLONE_REQUEST_ID_LEN],
            &[9u8; CYCLONE_REQUEST_ID_LEN]
        );
        let wrapped = RenderServiceResponse { result: res };
        assert_eq!(&reply.0[CYCLONE_REQUEST_ID_LEN..], &wrapped.encode()[4..]);
    }
}
