//! Owns the choice of ROS 2 service request mapping for the services this suite serves,
//! and what differs between the two: where the request id travels.
//!
//! - **Cyclone** (`rmw_cyclonedds_cpp`): a 16-byte `{u64 guid, i64 seq}` prefix in the
//!   payload of request and reply ([`super::cyclone_service`]).
//! - **Enhanced** (DDS-RPC 1.0 §7.2.4 "Enhanced Service Mapping"; `rmw_fastrtps_cpp`, the
//!   default RMW of Humble and Jazzy): no prefix; the request is identified by its own
//!   sample identity (the client writer's GUID and the sample's sequence number), and the
//!   reply carries that identity as `PID_RELATED_SAMPLE_IDENTITY` inline QoS. A fragmented
//!   sample with inline QoS needs the vendored RustDDS (patch 1 of
//!   vendor/rustdds/STITCH4D_PATCHES.md).
//!
//! Both mappings use the same topic names and types, and nothing in a request says which
//! one its client speaks (a Cyclone prefix is 16 arbitrary bytes), so a server speaks one
//! mapping, chosen by the node's settings.
//!
//! Read from the DDS-RPC specification and the RMWs' documented behaviour; Fast DDS
//! clients put the reply reader's GUID with an unknown sequence number into the request's
//! related sample identity, so only a related identity with a known sequence number is
//! taken over, otherwise the request's own identity.

use ros2_client::dds::rustdds::{
    no_key, rpc::SampleIdentity, SequenceNumber, Topic, TopicDescription, WriteOptionsBuilder, GUID,
};
use ros2_client::{Context, MessageInfo, Node, Publisher, WriteError};
use serde::{Deserialize, Serialize};

use super::cyclone_service::{split_request, with_request_id, RequestId};
use super::wire::{decode_body, WireBytes};
use super::RosError;
use crate::msgs::RosMessage;

/// Which request mapping a service speaks (see the module docs).
#[derive(clap::ValueEnum, Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ServiceMapping {
    /// `rmw_cyclonedds_cpp` clients: the request id as a payload prefix.
    #[default]
    Cyclone,
    /// `rmw_fastrtps_cpp` clients (and ros2-client's `ServiceMapping::Enhanced`): the
    /// request id in the samples' identities and inline QoS.
    Enhanced,
}

impl ServiceMapping {
    /// The name in settings and logs.
    pub fn name(self) -> &'static str {
        match self {
            ServiceMapping::Cyclone => "cyclone",
            ServiceMapping::Enhanced => "enhanced",
        }
    }
}

/// Whom a reply answers, in the request's mapping.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReplyTo {
    Cyclone(RequestId),
    Enhanced(SampleIdentity),
}

/// A request body read in `mapping`: the request, and the prefix it carried (Cyclone) —
/// the Enhanced id comes from the sample's info ([`reply_to`]).
pub fn decode_request<M: RosMessage>(
    mapping: ServiceMapping,
    body: &[u8],
) -> Result<(Option<RequestId>, M), String> {
    match mapping {
        ServiceMapping::Cyclone => split_request::<M>(body).map(|(id, m)| (Some(id), m)),
        ServiceMapping::Enhanced => decode_body::<M>(body)
            .map(|m| (None, m))
            .map_err(|e| e.to_string()),
    }
}

/// Whom to answer for a request decoded by [`decode_request`], with its sample's `info`.
pub fn reply_to(prefix: Option<RequestId>, info: &MessageInfo) -> ReplyTo {
    match prefix {
        Some(id) => ReplyTo::Cyclone(id),
        None => ReplyTo::Enhanced(request_identity(info)),
    }
}

/// The identity an Enhanced-mapping reply names: the request's related sample identity
/// when it names a real sample (a known sequence number), else the request's own.
pub fn request_identity(info: &MessageInfo) -> SampleIdentity {
    let own = SampleIdentity {
        writer_guid: GUID::from(info.publisher_gid()),
        sequence_number: SequenceNumber::from(info.sequence_number()),
    };
    match info.related_request_id() {
        Some(r) if r.sequence_number != i64::from(SequenceNumber::UNKNOWN) => {
            SampleIdentity::from(r)
        }
        _ => own,
    }
}

/// A writer of service replies in one mapping.
pub enum ReplyWriter {
    /// Through ros2-client (registered with the node), no inline QoS.
    Cyclone(Publisher<WireBytes>),
    /// A RustDDS writer of our own: ros2-client's `Publisher` cannot write inline QoS.
    Enhanced(no_key::DataWriterCdr<WireBytes>),
}

/// Why a reply was not written.
pub enum SendError {
    /// The reliable writer's window is full: try again later with this body.
    WouldBlock(WireBytes),
    Failed(String),
}

impl ReplyWriter {
    /// A writer of `mapping`'s replies on `topic` with a history of `depth` samples.
    pub fn new(
        ctx: &Context,
        node: &mut Node,
        topic: &Topic,
        depth: usize,
        mapping: ServiceMapping,
    ) -> Result<Self, RosError> {
        let qos = super::reliable_qos(depth);
        let err = |detail: String| RosError::Create {
            what: format!("service reply writer on {}", topic.name()),
            detail,
        };
        match mapping {
            ServiceMapping::Cyclone => node
                .create_publisher(topic, Some(qos))
                .map(ReplyWriter::Cyclone)
                .map_err(|e| err(format!("{e:?}"))),
            ServiceMapping::Enhanced => {
                let dds_qos: ros2_client::dds::rustdds::QosPolicies = (&qos).into();
                let publisher = ctx
                    .domain_participant()
                    .create_publisher(&dds_qos)
                    .map_err(|e| err(format!("{e:?}")))?;
                publisher
                    .create_datawriter_no_key_cdr::<WireBytes>(topic, Some(dds_qos))
                    .map(ReplyWriter::Enhanced)
                    .map_err(|e| err(format!("{e:?}")))
            }
        }
    }

    /// The body of a reply `msg` to `to` in this writer's mapping.
    pub fn body<M: RosMessage>(to: &ReplyTo, msg: &M) -> WireBytes {
        match to {
            ReplyTo::Cyclone(id) => with_request_id(id, msg),
            ReplyTo::Enhanced(_) => {
                let enc = msg.encode();
                WireBytes(
                    enc.get(super::wire::CDR_LE_HEADER.len()..)
                        .unwrap_or_default()
                        .to_vec(),
                )
            }
        }
    }

    /// Writes `body` as the reply to `to` once.
    pub fn try_send(&self, to: &ReplyTo, body: WireBytes) -> Result<(), SendError> {
        match (self, to) {
            (ReplyWriter::Cyclone(p), ReplyTo::Cyclone(_)) => match p.publish(body) {
                Ok(()) => Ok(()),
                Err(WriteError::WouldBlock { data }) => Err(SendError::WouldBlock(data)),
                Err(e) => Err(SendError::Failed(e.to_string())),
            },
            (ReplyWriter::Enhanced(w), ReplyTo::Enhanced(id)) => {
                let opts = WriteOptionsBuilder::new()
                    .source_timestamp(ros2_client::dds::rustdds::Timestamp::now())
                    .related_sample_identity(*id)
                    .build();
                match w.write_with_options(body, opts) {
                    Ok(_) => Ok(()),
                    Err(ros2_client::dds::rustdds::dds::WriteError::WouldBlock { data }) => {
                        Err(SendError::WouldBlock(data))
                    }
                    Err(e) => Err(SendError::Failed(format!("{:?}", e.forget_data()))),
                }
            }
            _ => Err(SendError::Failed(
                "a reply in one service mapping given to a writer of the other".into(),
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::stitch4d::{RenderRequest, RenderServiceRequest};
    use ros2_client::{Gid, RmwRequestId};

    fn info(seq: i64, related: Option<RmwRequestId>) -> MessageInfo {
        MessageInfo::new(None, None, seq, Gid::from([5; 16]), related)
    }

    /// An Enhanced request is the request's body alone; its reply names the request's
    /// own sample identity, or the related one a client gave with a real sequence number.
    #[test]
    fn enhanced_requests_are_named_by_their_sample_identity() {
        let req = RenderRequest {
            id: 4,
            width: 8,
            height: 4,
            ..Default::default()
        };
        let body = req.encode()[4..].to_vec();
        let (prefix, got) =
            decode_request::<RenderServiceRequest>(ServiceMapping::Enhanced, &body).unwrap();
        assert_eq!((prefix, got.request), (None, req.clone()));
        // in the Cyclone mapping the first 16 bytes are the prefix
        let mut prefixed = vec![6u8; 16];
        prefixed.extend_from_slice(&body);
        let (prefix, got) =
            decode_request::<RenderServiceRequest>(ServiceMapping::Cyclone, &prefixed).unwrap();
        assert_eq!((prefix, got.request), (Some([6u8; 16]), req));
        let own = request_identity(&info(7, None));
        assert_eq!(i64::from(own.sequence_number), 7);
        assert_eq!(Gid::from(own.writer_guid), Gid::from([5; 16]));
        // Fast DDS: related identity with an unknown sequence number → the request's own
        let fast = RmwRequestId {
            writer_gid: Gid::from([9; 16]),
            sequence_number: i64::from(SequenceNumber::UNKNOWN),
        };
        assert_eq!(request_identity(&info(7, Some(fast))), own);
        let named = RmwRequestId {
            writer_gid: Gid::from([9; 16]),
            sequence_number: 3,
        };
        assert_eq!(
            request_identity(&info(7, Some(named))),
            SampleIdentity::from(named)
        );
        assert_eq!(reply_to(None, &info(7, None)), ReplyTo::Enhanced(own));
        assert_eq!(
            reply_to(Some([1; 16]), &info(7, None)),
            ReplyTo::Cyclone([1; 16])
        );
    }

    /// The name logs give a mapping is its spelling in settings and on the command line.
    #[test]
    fn a_mapping_s_name_is_its_setting_s_spelling() {
        use clap::ValueEnum;
        for m in [ServiceMapping::Cyclone, ServiceMapping::Enhanced] {
            let yaml = serde_yaml::to_string(&m).unwrap();
            assert_eq!(yaml.trim(), m.name());
            let cli = m.to_possible_value().unwrap();
            assert_eq!(cli.get_name(), m.name());
        }
    }

    /// A reply body is the message's fields, behind the request id only in the Cyclone
    /// mapping.
    #[test]
    fn reply_bodies_per_mapping() {
        let res = crate::msgs::stitch4d::RenderResult {
            id: 3,
            message: "m".into(),
            ..Default::default()
        };
        let fields = res.encode()[4..].to_vec();
        let own = request_identity(&info(1, None));
        assert_eq!(ReplyWriter::body(&ReplyTo::Enhanced(own), &res).0, fields);
        let c = ReplyWriter::body(&ReplyTo::Cyclone([2; 16]), &res).0;
        assert_eq!((&c[..16], &c[16..]), (&[2u8; 16][..], &fields[..]));
    }
}
