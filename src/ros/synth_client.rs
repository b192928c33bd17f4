//! Owns the remote view synthesizer: a [`ViewSynthesizer`] that asks a service
//! `stitch4d/srv/SynthesizeView` (default `/stitch4d/synthesize_view`) for each bridge
//! panorama, so a generative view model (the paper's SEVA, or any other) can run on a GPU
//! host while the bridge node runs next to the cameras.
//!
//! The service is called in the Cyclone DDS request mapping ([`cyclone_service`]): every
//! request carries whole panoramas, far larger than one datagram. Requests of one frame
//! set go out together (the bridge stage synthesizes in parallel) and replies are matched
//! to them by sequence number.
//!
//! Losing nothing: a bridge the service does not deliver (refused, malformed, or no reply
//! within the timeout) is synthesized locally by the depth warp, with a warning naming the
//! service and the reason. After a timeout the service is not asked again for
//! `retry_after` (one warning, not one per bridge), then it is tried again.

use std::collections::HashMap;
use std::hash::{Hash, Hasher};
use std::sync::atomic::{AtomicI64, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use ros2_client::{Context, Node};

use super::cyclone_service::{self, request_id, split_request, with_request_id, ServiceTopics};
use super::wire::RawSeed;
use super::RosError;
use crate::bridge::{
    BridgeError, BridgeRequest, BridgeView, DepthWarpSynthesizer, ViewSynthesizer,
};
use crate::msgs::stitch4d::SynthesizeViewResponse;
use crate::nodes::synth_msgs::{bridge_view_from_response, synthesis_request_msg};

/// Default name of the service.
pub const SYNTHESIZE_VIEW_SERVICE: &str = "/stitch4d/synthesize_view";
/// Its type.
pub const SYNTHESIZE_VIEW_TYPE: &str = "stitch4d/srv/SynthesizeView";

/// Settings of the remote synthesizer.
#[derive(Clone, Debug, PartialEq)]
pub struct RemoteSettings {
    /// Full ROS name of the service.
    pub service: String,
    /// Longest wait for one bridge's reply.
    pub timeout: Duration,
    /// After a timeout, how long bridges go straight to the fallback.
    pub retry_after: Duration,
}

impl Default for RemoteSettings {
    fn default() -> Self {
        Self {
            service: SYNTHESIZE_VIEW_SERVICE.into(),
            timeout: Duration::from_secs(30),
            retry_after: Duration::from_secs(10),
        }
    }
}

/// How the remote synthesizer has fared (read by the node's periodic log line).
#[derive(Debug, Default)]
pub struct RemoteCounts {
    /// Requests sent to the service.
    pub asked: AtomicU64,
    /// Bridges the service delivered.
    pub remote: AtomicU64,
    /// Bridges the fallback synthesized (service failed or paused).
    pub fallback: AtomicU64,
    /// Replies that could not be read.
    pub malformed: AtomicU64,
}

struct Inner {
    ep: cyclone_service::ServiceEndpoints,
    /// Replies received for requests still being waited for (by sequence number).
    inbox: HashMap<i64, SynthesizeViewResponse>,
    /// No requests until then (after a timeout).
    paused_until: Option<Instant>,
}

/// A [`ViewSynthesizer`] that asks a `SynthesizeView` service, with the depth warp as
/// its fallback.
pub struct RemoteSynthesizer {
    settings: RemoteSettings,
    label: String,
    guid: u64,
    seq: AtomicI64,
    inner: Mutex<Inner>,
    fallback: DepthWarpSynthesizer,
    counts: Arc<RemoteCounts>,
}

/// Why one call did not give a bridge.
enum CallError {
    /// The server answered, but not with a usable bridge.
    Refused(String),
    /// No answer in time (server absent, busy or unreachable).
    Timeout,
    /// Our side could not send.
    Local(String),
}

impl RemoteSynthesizer {
    /// The client's endpoints on `node`; the service need not exist yet.
    pub fn new(ctx: &Context, node: &mut Node, settings: RemoteSettings) -> Result<Self, RosError> {
        if settings.timeout.is_zero() {
            return Err(RosError::Config("the synthesis timeout must be > 0".into()));
        }
        let topics = ServiceTopics::new(&settings.service, SYNTHESIZE_VIEW_TYPE)?;
        let ep = cyclone_service::client(ctx, node, &topics)?;
        // The request id's client part: our request writer's GUID, folded to 64 bits.
        let mut h = std::collections::hash_map::DefaultHasher::new();
        format!("{:?}", ep.writer.guid()).hash(&mut h);
        Ok(Self {
            label: format!("remote {}", settings.service),
            settings,
            guid: h.finish(),
            seq: AtomicI64::new(1),
            inner: Mutex::new(Inner {
                ep,
                inbox: HashMap::new(),
                paused_until: None,
            }),
            fallback: DepthWarpSynthesizer::default(),
            counts: Arc::new(RemoteCounts::default()),
        })
    }

    pub fn counts(&self) -> Arc<RemoteCounts> {
        self.counts.clone()
    }

    /// Whether a server's request reader is matched (`node` created this client).
    pub fn server_matched(&self, node: &Node) -> bool {
        self.inner
            .lock()
            .map(|i| i.ep.writer.get_subscription_count(node) > 0)
            .unwrap_or(false)
    }

    fn call(&self, req: &BridgeRequest) -> Result<BridgeView, CallError> {
        let msg = synthesis_request_msg(req).map_err(CallError::Local)?;
        let seq = self.seq.fetch_add(1, Ordering::Relaxed);
        let mut body = Some(with_request_id(&request_id(self.guid, seq), &msg));
        let deadline = Instant::now() + self.settings.timeout;
        loop {
            {
                let mut inner = self
                    .inner
                    .lock()
                    .map_err(|_| CallError::Local("client state poisoned".into()))?;
                if let Some(b) = body.take() {
                    match inner.ep.writer.publish(b) {
                        Ok(()) => {
                            self.counts.asked.fetch_add(1, Ordering::Relaxed);
                        }
                        // the reliable writer's window is full: try again on the next round
                        Err(ros2_client::WriteError::WouldBlock { data }) => body = Some(data),
                        Err(e) => return Err(CallError::Local(format!("sending failed: {e}"))),
                    }
                }
                self.drain(&mut inner);
                if let Some(resp) = inner.inbox.remove(&seq) {
                    return bridge_view_from_response(&resp, req.erp).map_err(CallError::Refused);
                }
            }
            if Instant::now() >= deadline {
                return Err(CallError::Timeout);
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// Moves every waiting reply of ours into the inbox; replies to other clients (the
    /// reply topic is shared) are dropped, unreadable ones counted.
    fn drain(&self, inner: &mut Inner) {
        loop {
            match inner.ep.reader.take_seed(RawSeed) {
                Ok(Some((raw, _))) => match split_request::<SynthesizeViewResponse>(&raw.0) {
                    Ok((id, resp)) => {
                        let (guid, seq) = id.split_at(8);
                        let ours = guid == self.guid.to_le_bytes();
                        let seq = i64::from_le_bytes(seq.try_into().unwrap_or([0; 8]));
                        if ours {
                            inner.inbox.insert(seq, resp);
                        }
                    }
                    Err(e) => {
                        self.counts.malformed.fetch_add(1, Ordering::Relaxed);
                        tracing::warn!("malformed {} reply ignored: {e}", self.settings.service);
                    }
                },
                Ok(None) => break,
                Err(e) => {
                    self.counts.malformed.fetch_add(1, Ordering::Relaxed);
                    tracing::warn!("unreadable {} reply ignored: {e:?}", self.settings.service);
                }
            }
        }
        // Replies that came after their request gave up are never taken: keep the newest.
        if inner.inbox.len() > 256 {
            let newest = self.seq.load(Ordering::Relaxed);
            inner.inbox.retain(|s, _| newest - *s < 256);
        }
    }

    fn paused(&self) -> bool {
        match self.inner.lock() {
            Ok(mut i) => match i.paused_until {
                Some(t) if Instant::now() < t => true,
                Some(_) => {
                    i.paused_until = None;
                    tracing::info!("asking {} again", self.settings.service);
                    false
                }
                None => false,
            },
            Err(_) => true,
        }
    }

    fn local(&self, req: &BridgeRequest) -> Result<BridgeView, BridgeError> {
        self.counts.fallback.fetch_add(1, Ordering::Relaxed);
        self.fallback.synthesize(req)
    }
}

impl ViewSynthesizer for RemoteSynthesizer {
    fn name(&self) -> &str {
        &self.label
    }

    fn synthesize(&self, req: &BridgeRequest) -> Result<BridgeView, BridgeError> {
        if self.paused() {
            return self.local(req);
        }
        match self.call(req) {
            Ok(v) => {
                self.counts.remote.fetch_add(1, Ordering::Relaxed);
                Ok(v)
            }
            Err(CallError::Refused(why)) | Err(CallError::Local(why)) => {
                tracing::warn!(
                    "{} gave no bridge: {why}; the depth warp synthesizes it",
                    self.settings.service
                );
                self.local(req)
            }
            Err(CallError::Timeout) => {
                let newly = match self.inner.lock() {
                    Ok(mut i) => i
                        .paused_until
                        .replace(Instant::now() + self.settings.retry_after)
                        .is_none(),
                    Err(_) => false,
                };
                if newly {
                    tracing::warn!(
                        "{} did not answer within {:.1} s; bridges come from the depth warp for the next {:.0} s",
                        self.settings.service,
                        self.settings.timeout.as_secs_f64(),
                        self.settings.retry_after.as_secs_f64()
                    );
                }
                self.local(req)
            }
        }
    }
}
