//! One wire codec: the project's CDR codec ([`crate::msgs::cdr`]) behind ros2-client's
//! serde interface, so a message on DDS has exactly the bytes it has in a bag.
//!
//! ros2-client serialises publications with cdr-encoding through `serde::Serialize` and
//! deserialises subscriptions through a `DeserializeSeed`. [`Wire`] hands cdr-encoding
//! the body our codec wrote as a tuple of `u8` (cdr-encoding writes tuples without a
//! length prefix and bytes without alignment, so the body passes through unchanged; RustDDS
//! adds the `00 01 00 00` encapsulation header itself). [`RawBody`] reads a sample's body
//! back byte by byte the same way, and [`decode_body`] decodes it with our codec, so a
//! malformed sample yields a [`DecodeError`] naming the field and offset, like a bad bag
//! record does.

use std::fmt;
use std::marker::PhantomData;

use serde::de::{DeserializeSeed, SeqAccess, Visitor};
use serde::ser::{Serialize, SerializeTuple, Serializer};

use crate::msgs::{DecodeError, RosMessage};

/// The XCDR1 little-endian encapsulation header RustDDS writes before a body.
pub const CDR_LE_HEADER: [u8; 4] = [0, 1, 0, 0];

/// A message published through ros2-client with the project's codec.
pub struct Wire<M>(pub M);

impl<M: RosMessage> Serialize for Wire<M> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let bytes = self.0.encode();
        let body = bytes.get(CDR_LE_HEADER.len()..).unwrap_or_default();
        serialize_body(body, s)
    }
}

/// Pre-encoded body bytes (after the 4-byte header), published as they are (e.g. a
/// Cyclone-mapping service reply: request id prefix + our encoded response).
pub struct WireBytes(pub Vec<u8>);

impl Serialize for WireBytes {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        serialize_body(&self.0, s)
    }
}

fn serialize_body<S: Serializer>(body: &[u8], s: S) -> Result<S::Ok, S::Error> {
    let mut t = s.serialize_tuple(body.len())?;
    for b in body {
        t.serialize_element(b)?;
    }
    t.end()
}

/// A received sample's body bytes (after the encapsulation header), undecoded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawBody(pub Vec<u8>);

/// The `DeserializeSeed` that reads a [`RawBody`]: every byte cdr-encoding has left.
#[derive(Clone, Copy, Default)]
pub struct RawSeed;

impl<'de> DeserializeSeed<'de> for RawSeed {
    type Value = RawBody;

    fn deserialize<D: serde::Deserializer<'de>>(self, d: D) -> Result<RawBody, D::Error> {
        d.deserialize_tuple(usize::MAX, BodyVisitor(PhantomData))
    }
}

struct BodyVisitor(PhantomData<()>);

impl<'de> Visitor<'de> for BodyVisitor {
    type Value = RawBody;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a CDR body")
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<RawBody, A::Error> {
        let mut out = Vec::with_capacity(seq.size_hint().unwrap_or(0).min(1 << 20));
        // cdr-encoding's sequence of unknown length ends with an end-of-input error:
        // that is the end of the body, not a failure.
        while let Ok(Some(b)) = seq.next_element::<u8>() {
            out.push(b);
        }
        Ok(RawBody(out))
    }
}

/// Decodes a received body with the project's codec.
pub fn decode_body<M: RosMessage>(body: &[u8]) -> Result<M, DecodeError> {
    let mut payload = Vec::with_capacity(body.len() + 4);
    payload.extend_from_slice(&CDR_LE_HEADER);
    payload.extend_from_slice(body);
    M::decode(&payload)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::builtin_interfaces::Time;
    use crate::msgs::stitch4d::{RenderRequest, RenderResult};
    use ros2_client::dds::rustdds::serialization::{
        deserialize_from_cdr_with_decoder_and_rep_id, to_writer_with_rep_id,
    };
    use ros2_client::dds::rustdds::RepresentationIdentifier;

    /// ros2-client's own serialiser (cdr-encoding) applied to `Wire` gives our codec's
    /// body; its deserialiser with `RawSeed` gives it back, and our decoder the message.
    #[test]
    fn wire_bytes_are_the_codecs_bytes_both_ways() {
        let req = RenderRequest {
            id: 0x0102_0304_0506_0708,
            scene_time: Time {
                sec: 12,
                nanosec: 34,
            },
            projection: RenderRequest::PROJECTION_PINHOLE,
            width: 640,
            height: 480,
            fx: 500.0,
            fy: 500.5,
            cx: 319.5,
            cy: 239.5,
            want_depth: true,
            deadline_ms: 250,
            ..Default::default()
        };
        let ours = req.encode();
        let mut theirs = Vec::new();
        to_writer_with_rep_id(
            &mut theirs,
            &Wire(req.clone()),
            RepresentationIdentifier::CDR_LE,
        )
        .unwrap();
        assert_eq!(
            theirs,
            ours[4..],
            "cdr-encoding must pass our body through unchanged"
        );
        let (raw, _) = deserialize_from_cdr_with_decoder_and_rep_id(
            &theirs,
            RepresentationIdentifier::CDR_LE,
            RawSeed,
        )
        .unwrap();
        assert_eq!(raw.0, ours[4..]);
        assert_eq!(decode_body::<RenderRequest>(&raw.0).unwrap(), req);
    }

    #[test]
    fn a_truncated_sample_is_a_decode_error_naming_the_field() {
        let res = RenderResult {
            id: 9,
            message: "x".into(),
            ..Default::default()
        };
        let body = &res.encode()[4..];
        let err = decode_body::<RenderResult>(&body[..10]).unwrap_err();
        assert!(err.to_string().contains("RenderResult"), "{err}");
    }
}
