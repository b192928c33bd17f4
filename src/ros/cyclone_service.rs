//! Owns ROS 2 services in the Cyclone DDS request mapping (`rmw_cyclonedds_cpp`), served
//! and called on raw DDS topics instead of through ros2-client's `Server`/`Client`.
//!
//! Why: ros2-client puts inline QoS (the request id) on every service sample, and RustDDS
//! 0.15.1 writes a malformed DATA_FRAG for a fragmented sample with inline QoS, so a
//! sample larger than one datagram never arrives (notes/ros2.md, "Services measured
//! here"): any image, in either direction. The Cyclone mapping carries the request id in
//! the payload instead, so large samples fragment like any topic sample.
//!
//! The mapping (read from rmw_cyclonedds_cpp's docs and behaviour, not its code): a
//! service `/a/b` is the topic pair `rq/a/bRequest` (type `pkg::srv::dds_::Srv_Request_`)
//! and `rr/a/bReply` (`…_Response_`); each request body starts with a 16-byte
//! `{u64 client guid, i64 sequence number}` id, echoed unchanged before the reply's fields.
//! The 16 bytes are a multiple of every CDR alignment, so the fields after them decode as
//! if they started the body.

use ros2_client::{Context, Node, Publisher, Subscription};

use super::wire::{decode_body, RawBody, WireBytes};
use super::{reliable_qos, RosError};
use crate::msgs::RosMessage;

/// Length of the request-id prefix `{u64 guid, i64 seq}`.
pub const REQUEST_ID_LEN: usize = 16;

/// A request id as it travels.
pub type RequestId = [u8; REQUEST_ID_LEN];

/// The request id of `guid` and `seq` (little endian, as our codec writes).
pub fn request_id(guid: u64, seq: i64) -> RequestId {
    let mut id = [0u8; REQUEST_ID_LEN];
    id[..8].copy_from_slice(&guid.to_le_bytes());
    id[8..].copy_from_slice(&seq.to_le_bytes());
    id
}

/// The DDS topic names and type names of service `service` (a full ROS name such as
/// `/stitch4d/render`) of type `srv_type` (`pkg/srv/Type`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceTopics {
    pub request_topic: String,
    pub reply_topic: String,
    pub request_type: String,
    pub response_type: String,
}

impl ServiceTopics {
    pub fn new(service: &str, srv_type: &str) -> Result<Self, RosError> {
        let name = super::params::remapped(service);
        let rel = name.strip_prefix('/').unwrap_or(&name);
        if rel.is_empty() || rel.contains("//") || rel.ends_with('/') {
            return Err(RosError::Config(format!(
                "{service:?} is not a service name"
            )));
        }
        let mut it = srv_type.split('/');
        let (pkg, ty) = match (it.next(), it.next(), it.next(), it.next()) {
            (Some(pkg), Some("srv"), Some(ty), None) if !pkg.is_empty() && !ty.is_empty() => {
                (pkg, ty)
            }
            _ => {
                return Err(RosError::Config(format!(
                    "{srv_type:?} is not a pkg/srv/Type name"
                )))
            }
        };
        Ok(Self {
            request_topic: format!("rq/{rel}Request"),
            reply_topic: format!("rr/{rel}Reply"),
            request_type: format!("{pkg}::srv::dds_::{ty}_Request_"),
            response_type: format!("{pkg}::srv::dds_::{ty}_Response_"),
        })
    }
}

/// Splits a request body into its id and the request.
pub fn split_request<M: RosMessage>(body: &[u8]) -> Result<(RequestId, M), String> {
    let Some((id, rest)) = body.split_first_chunk::<REQUEST_ID_LEN>() else {
        return Err(format!(
            "service sample of {} bytes is shorter than its {REQUEST_ID_LEN}-byte request id",
            body.len()
        ));
    };
    decode_body::<M>(rest)
        .map(|m| (*id, m))
        .map_err(|e| e.to_string())
}

/// A body of `id` followed by `msg`'s fields (a request or a reply).
pub fn with_request_id<M: RosMessage>(id: &RequestId, msg: &M) -> WireBytes {
    let enc = msg.encode();
    let fields = enc.get(4..).unwrap_or_default();
    let mut body = Vec::with_capacity(REQUEST_ID_LEN + fields.len());
    body.extend_from_slice(id);
    body.extend_from_slice(fields);
    WireBytes(body)
}

/// A reliable writer and reader on raw DDS topics: the server's (requests in, replies
/// out) or the client's (requests out, replies in).
pub struct ServiceEndpoints {
    pub writer: Publisher<WireBytes>,
    pub reader: Subscription<RawBody>,
    /// The topic `writer` writes (a server may add writers of its own on it).
    pub writer_topic: ros2_client::dds::rustdds::Topic,
}

/// The server's endpoints of `topics`.
pub fn server(
    ctx: &Context,
    node: &mut Node,
    topics: &ServiceTopics,
) -> Result<ServiceEndpoints, RosError> {
    endpoints(
        ctx,
        node,
        (&topics.reply_topic, &topics.response_type),
        (&topics.request_topic, &topics.request_type),
    )
}

/// The client's endpoints of `topics`.
pub fn client(
    ctx: &Context,
    node: &mut Node,
    topics: &ServiceTopics,
) -> Result<ServiceEndpoints, RosError> {
    endpoints(
        ctx,
        node,
        (&topics.request_topic, &topics.request_type),
        (&topics.reply_topic, &topics.response_type),
    )
}

/// The raw DDS topic `name` of type `ty` a service's endpoints are made on (reliable, keep
/// last 16; the endpoints set their own depths).
pub fn service_topic(
    ctx: &Context,
    name: &str,
    ty: &str,
) -> Result<ros2_client::dds::rustdds::Topic, RosError> {
    let dds_qos: ros2_client::dds::rustdds::QosPolicies = (&reliable_qos(16)).into();
    ctx.domain_participant()
        .create_topic(
            name.to_string(),
            ty.to_string(),
            &dds_qos,
            ros2_client::dds::rustdds::TopicKind::NoKey,
        )
        .map_err(|e| RosError::Create {
            what: name.to_string(),
            detail: format!("{e:?}"),
        })
}

fn endpoints(
    ctx: &Context,
    node: &mut Node,
    write: (&str, &str),
    read: (&str, &str),
) -> Result<ServiceEndpoints, RosError> {
    let err = |name: &str| {
        let what = name.to_string();
        move |e: String| RosError::Create { what, detail: e }
    };
    let wt = service_topic(ctx, write.0, write.1)?;
    let rt = service_topic(ctx, read.0, read.1)?;
    Ok(ServiceEndpoints {
        writer: node
            .create_publisher(&wt, None)
            .map_err(|e| err(write.0)(format!("{e:?}")))?,
        reader: node
            .create_subscription(&rt, None)
            .map_err(|e| err(read.0)(format!("{e:?}")))?,
        writer_topic: wt,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::stitch4d::{RenderRequest, RenderServiceRequest};

    #[test]
    fn service_names_map_like_rmw_cyclonedds() {
        let t =
            ServiceTopics::new("/stitch4d/synthesize_view", "stitch4d/srv/SynthesizeView").unwrap();
        assert_eq!(t.request_topic, "rq/stitch4d/synthesize_viewRequest");
        assert_eq!(t.reply_topic, "rr/stitch4d/synthesize_viewReply");
        assert_eq!(
            t.request_type,
            "stitch4d::srv::dds_::SynthesizeView_Request_"
        );
        assert_eq!(
            t.response_type,
            "stitch4d::srv::dds_::SynthesizeView_Response_"
        );
        for bad in ["", "/", "/a//b", "/a/"] {
            assert!(ServiceTopics::new(bad, "p/srv/T").is_err(), "{bad:?}");
        }
        for bad in ["p/msg/T", "p/srv", "p/srv/T/x", "/srv/T"] {
            let e = ServiceTopics::new("/a", bad).unwrap_err().to_string();
            assert!(e.contains(bad), "{e}");
        }
    }

    #[test]
    fn the_request_id_goes_before_the_fields_and_comes_back() {
        let id = request_id(0x0102_0304_0506_0708, -3);
        assert_eq!(id[0], 0x08);
        assert_eq!(id[8..], (-3i64).to_le_bytes());
        let req = RenderServiceRequest {
            request: RenderRequest {
                id: 9,
                width: 4,
                height: 2,
                ..Default::default()
            },
        };
        let body = with_request_id(&id, &req);
        assert_eq!(body.0.len(), REQUEST_ID_LEN + req.encode().len() - 4);
        let (back_id, back) = split_request::<RenderServiceRequest>(&body.0).unwrap();
        assert_eq!((back_id, back), (id, req));
        let e = split_request::<RenderServiceRequest>(&body.0[..10]).unwrap_err();
        assert!(e.contains("10 bytes"), "{e}");
    }
}
