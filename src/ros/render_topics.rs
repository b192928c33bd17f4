//! The render service on the graph: `/stitch4d/render_request` in, `/stitch4d/render_result`
//! (and the colour on `/stitch4d/render/image`) out, served by a [`RenderServer`] from the
//! engine's snapshots on a thread of its own, so renders never wait for a training step.
//!
//! A malformed request (bytes our codec cannot decode) is logged with the decoder's field
//! and offset and counted; the loop keeps running.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use ros2_client::{Node, Publisher, Subscription};

use super::wire::{decode_body, RawBody, RawSeed, Wire};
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

struct Endpoints {
    requests: Subscription<RawBody>,
    results: Publisher<Wire<RenderResult>>,
    images: Publisher<Wire<Image>>,
}

fn endpoints(node: &mut Node) -> Result<Endpoints, RosError> {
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
    })
}

/// Publishes, retrying while the reliable writer's window is full (bounded: ~1 s).
fn publish<M: RosMessage>(p: &Publisher<Wire<M>>, m: M, what: &str) {
    let mut msg = Wire(m);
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
    node: &mut Node,
    mut server: RenderServer<B>,
    stop: Arc<AtomicBool>,
    counts: Arc<RenderLoopCounts>,
) -> Result<JoinHandle<RenderCounts>, RosError> {
    let ep = endpoints(node)?;
    let handle = std::thread::Builder::new()
        .name("render".into())
        .spawn(move || {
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
                if let Some(r) = server.serve_next() {
                    busy = true;
                    if r.status == RenderResult::STATUS_OK {
                        counts.ok.fetch_add(1, Ordering::Relaxed);
                        publish(&ep.images, r.image.clone(), RENDER_IMAGE_TOPIC);
                    } else {
                        counts.failed.fetch_add(1, Ordering::Relaxed);
                    }
                    tracing::info!(
                        "render {} answered: status {}, {:.1} ms {}",
                        r.id,
                        r.status,
                        r.latency_ms,
                        r.message
                    );
                    publish(&ep.results, r, RENDER_RESULT_TOPIC);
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
