//! Owns [`BagReader`]: a streaming iterator over the messages of a rosbag2 MCAP file, and
//! [`RawMessage`] with typed decoding.
//!
//! Streaming: the reader walks top-level records in file order; each chunk is read,
//! decompressed and CRC-checked alone, and its messages (those passing the topic filter)
//! are queued as views into the shared decompressed chunk (no per-message copy). Memory is
//! one chunk, compressed + decompressed, whatever the bag's length;
//! [`BagReader::buffered_high_water`] reports the peak.
//! Messages come in file order, which is time order for bags written in time order (ours
//! are; rosbag2 writes in receive order).
//!
//! Damage: a file cut short yields every complete message before the cut (including the
//! complete messages of a cut chunk, decompressed as far as the bytes go), then stops
//! with a warning (`tracing::warn` and [`BagReader::warnings`]). A chunk with a bad CRC or
//! undecodable compression is an error naming its byte offset. A bag without a summary
//! section reads the same way. Raw iteration never needs schemas; decoding a message whose
//! schema is unknown is an error naming topic and message index.

use super::mcap_io::{self, RecordStream, Step};
use super::BagError;
use crate::msgs::{RosMessage, KNOWN_TYPES};
use mcap::records::{op, Record};
use std::collections::{HashMap, VecDeque};
use std::path::Path;
use std::sync::Arc;

/// One message as stored: CDR payload plus where it came from.
#[derive(Clone, Debug)]
pub struct RawMessage {
    pub topic: Arc<str>,
    /// Schema name (`sensor_msgs/msg/Image`), empty when the channel has no schema.
    pub type_name: Arc<str>,
    /// Schema encoding (`ros2msg`), empty when the channel has no schema.
    pub schema_encoding: Arc<str>,
    /// The channel's `offered_qos_profiles` metadata (rosbag2's YAML), empty when absent.
    pub offered_qos: Arc<str>,
    /// Log (receive) time in ns.
    pub log_time: u64,
    pub publish_time: u64,
    /// The MCAP sequence number the writer stored.
    pub sequence: u32,
    /// 0-based index of this message within its topic, in file order (what errors name).
    pub index: u64,
    /// CDR payload including the encapsulation header (a view into the shared chunk).
    pub data: Payload,
}

/// A message payload: a range of the decompressed chunk it came from, shared by all
/// messages of that chunk, so reading copies no message bytes. Holding a payload keeps
/// its chunk alive; `to_vec()` it to keep the bytes alone.
#[derive(Clone)]
pub struct Payload {
    buf: Arc<Vec<u8>>,
    start: usize,
    end: usize,
}

impl Payload {
    fn within(buf: &Arc<Vec<u8>>, part: &[u8]) -> Option<Self> {
        // Address arithmetic only (no unsafe): is `part` a sub-slice of `buf`?
        let base = buf.as_ptr() as usize;
        let start = (part.as_ptr() as usize).checked_sub(base)?;
        let end = start.checked_add(part.len())?;
        (end <= buf.len()).then(|| Self {
            buf: buf.clone(),
            start,
            end,
        })
    }
}

impl From<Vec<u8>> for Payload {
    fn from(v: Vec<u8>) -> Self {
        let end = v.len();
        Self {
            buf: Arc::new(v),
            start: 0,
            end,
        }
    }
}

impl std::ops::Deref for Payload {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        &self.buf[self.start..self.end]
    }
}

impl AsRef<[u8]> for Payload {
    fn as_ref(&self) -> &[u8] {
        self
    }
}

impl std::fmt::Debug for Payload {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Payload({} bytes)", self.len())
    }
}

impl PartialEq for Payload {
    fn eq(&self, other: &Self) -> bool {
        **self == **other
    }
}

impl RawMessage {
    /// Decodes as `T`, checking the stored type first.
    pub fn decode<T: RosMessage>(&self) -> Result<T, BagError> {
        if &*self.type_name != T::TYPE {
            if !KNOWN_TYPES.contains(&&*self.type_name) || &*self.schema_encoding != "ros2msg" {
                return Err(BagError::UnknownSchema {
                    topic: self.topic.to_string(),
                    index: self.index,
                    schema: self.type_name.to_string(),
                    encoding: self.schema_encoding.to_string(),
                });
            }
            return Err(BagError::TypeMismatch {
                topic: format!("{} message {}", self.topic, self.index),
                expected: T::TYPE.into(),
                found: self.type_name.to_string(),
            });
        }
        T::decode(&self.data).map_err(|source| BagError::Decode {
            topic: self.topic.to_string(),
            index: self.index,
            source,
        })
    }
}

struct ChannelInfo {
    topic: Arc<str>,
    type_name: Arc<str>,
    schema_encoding: Arc<str>,
    offered_qos: Arc<str>,
    wanted: bool,
}

type Filter = Box<dyn Fn(&str) -> bool + Send>;

/// Streaming reader over one bag: an MCAP file, or the MCAP files of a rosbag2 directory
/// one after the other (`super::rosbag2::storage_files`).
pub struct BagReader {
    stream: RecordStream,
    /// Storage files still to read (split bags), in order.
    rest: VecDeque<std::path::PathBuf>,
    /// Messages per topic so far, over all files (what `RawMessage::index` counts).
    topic_counts: HashMap<Arc<str>, u64>,
    schemas: HashMap<u16, (Arc<str>, Arc<str>)>,
    channels: HashMap<u16, ChannelInfo>,
    queue: VecDeque<RawMessage>,
    filter: Option<Filter>,
    warnings: Vec<String>,
    done: bool,
    high_water: usize,
    profile: Option<String>,
    /// Go on after a damaged chunk or record (`bag check`), collecting the errors.
    tolerant: bool,
    damage: Vec<BagError>,
    truncated: bool,
    chunks: u64,
}

impl BagReader {
    /// Opens a bag (an MCAP file or a rosbag2 directory) reading every topic.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, BagError> {
        let mut rest: VecDeque<_> = super::rosbag2::storage_files(path.as_ref())?.into();
        let first = rest.pop_front().ok_or_else(|| {
            BagError::Layout(format!("{}: no storage files", path.as_ref().display()))
        })?;
        Ok(Self {
            stream: RecordStream::open(&first)?,
            rest,
            topic_counts: HashMap::new(),
            schemas: HashMap::new(),
            channels: HashMap::new(),
            queue: VecDeque::new(),
            filter: None,
            warnings: Vec::new(),
            done: false,
            high_water: 0,
            profile: None,
            tolerant: false,
            damage: Vec::new(),
            truncated: false,
            chunks: 0,
        })
    }

    /// Makes a damaged chunk or record (bad CRC, bad compression, a record that does not
    /// parse) not end the iteration: it is kept in [`damage`](Self::damage) and reading
    /// goes on with the next record. For `bag check`; training and evaluation stop.
    pub fn continue_past_damage(mut self) -> Self {
        self.tolerant = true;
        self
    }

    /// Damage passed over by a [`continue_past_damage`](Self::continue_past_damage) reader.
    pub fn damage(&self) -> &[BagError] {
        &self.damage
    }

    /// Whether a storage file ended early (the warnings say where).
    pub fn truncated(&self) -> bool {
        self.truncated
    }

    /// Chunks read so far (complete or recovered from a cut).
    pub fn chunks(&self) -> u64 {
        self.chunks
    }

    /// An error, or with `continue_past_damage` a note of it.
    fn damaged(&mut self, e: BagError) -> Result<(), BagError> {
        if self.tolerant {
            self.damage.push(e);
            Ok(())
        } else {
            Err(e)
        }
    }

    /// Opens a bag yielding only topics for which `keep(topic)` is true; other messages are
    /// dropped while their chunk is parsed, never queued.
    pub fn open_filtered(
        path: impl AsRef<Path>,
        keep: impl Fn(&str) -> bool + Send + 'static,
    ) -> Result<Self, BagError> {
        let mut r = Self::open(path)?;
        r.filter = Some(Box::new(keep));
        Ok(r)
    }

    /// Streams the messages of one topic decoded as `T`, with their log times.
    pub fn read_topic<T: RosMessage>(
        path: impl AsRef<Path>,
        topic: &str,
    ) -> Result<impl Iterator<Item = Result<(u64, T), BagError>>, BagError> {
        let want = topic.to_string();
        let r = Self::open_filtered(path, move |t| t == want)?;
        Ok(r.map(|m| m.and_then(|m| Ok((m.log_time, m.decode::<T>()?)))))
    }

    /// Warnings so far (truncation, missing footer, unexpected profile).
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    /// Peak bytes held: record buffer (compressed chunk) + decompressed chunk (+ payloads of
    /// unchunked messages).
    pub fn buffered_high_water(&self) -> usize {
        self.high_water
    }

    /// The header's profile (`ros2` for rosbag2), once the header was read.
    pub fn profile(&self) -> Option<&str> {
        self.profile.as_deref()
    }

    fn warn(&mut self, msg: String) {
        tracing::warn!("{}: {msg}", self.stream.path());
        self.warnings.push(msg);
    }

    fn corrupt(&self, offset: u64, reason: String) -> BagError {
        BagError::Corrupt {
            path: self.stream.path().to_string(),
            offset,
            reason,
        }
    }

    /// Handles one parsed record (top level, or inside the chunk `chunk`).
    fn on_record(&mut self, rec: Record<'_>, chunk: Option<&Arc<Vec<u8>>>) -> Result<(), String> {
        match rec {
            Record::Header(h) => {
                if h.profile != "ros2" {
                    let w = format!("MCAP profile is {:?}, not \"ros2\"", h.profile);
                    self.warn(w);
                }
                self.profile = Some(h.profile);
            }
            Record::Schema { header, .. } => {
                self.schemas
                    .insert(header.id, (header.name.into(), header.encoding.into()));
            }
            Record::Channel(c) => {
                if self.channels.contains_key(&c.id) {
                    return Ok(());
                }
                let (type_name, enc) = match self.schemas.get(&c.schema_id) {
                    Some((n, e)) => (n.clone(), e.clone()),
                    None if c.schema_id == 0 => (Arc::from(""), Arc::from("")),
                    None => {
                        return Err(format!(
                            "channel {} uses undefined schema {}",
                            c.topic, c.schema_id
                        ))
                    }
                };
                let wanted = self.filter.as_ref().is_none_or(|f| f(&c.topic));
                self.channels.insert(
                    c.id,
                    ChannelInfo {
                        topic: c.topic.into(),
                        type_name,
                        schema_encoding: enc,
                        offered_qos: c
                            .metadata
                            .get("offered_qos_profiles")
                            .map_or_else(|| Arc::from(""), |q| Arc::from(q.as_str())),
                        wanted,
                    },
                );
            }
            Record::Message { header, data } => {
                let ch = self
                    .channels
                    .get(&header.channel_id)
                    .ok_or_else(|| format!("message on undefined channel {}", header.channel_id))?;
                let count = self.topic_counts.entry(ch.topic.clone()).or_insert(0);
                let index = *count;
                *count += 1;
                if ch.wanted {
                    self.queue.push_back(RawMessage {
                        topic: ch.topic.clone(),
                        type_name: ch.type_name.clone(),
                        schema_encoding: ch.schema_encoding.clone(),
                        offered_qos: ch.offered_qos.clone(),
                        log_time: header.log_time,
                        publish_time: header.publish_time,
                        sequence: header.sequence,
                        index,
                        data: match &data {
                            std::borrow::Cow::Borrowed(b) => chunk
                                .and_then(|c| Payload::within(c, b))
                                .unwrap_or_else(|| Payload::from(b.to_vec())),
                            std::borrow::Cow::Owned(v) => Payload::from(v.clone()),
                        },
                    });
                }
            }
            _ => {}
        }
        Ok(())
    }

    /// Records the bytes held now: the record buffer, `chunk` (the decompressed chunk the
    /// queued payloads share) and any queued payload not inside it.
    fn note_memory(&mut self, chunk: Option<&Arc<Vec<u8>>>) {
        let own: usize = self
            .queue
            .iter()
            .filter(|m| chunk.is_none_or(|c| !Arc::ptr_eq(c, &m.data.buf)))
            .map(|m| m.data.len())
            .sum();
        let b = self.stream.buffered() + chunk.map_or(0, |c| c.len()) + own;
        self.high_water = self.high_water.max(b);
    }

    fn on_chunk(&mut self, offset: u64, records: Vec<u8>, partial: bool) -> Result<(), BagError> {
        let records = Arc::new(records);
        let r = mcap_io::walk_records(&records, partial, mcap_io::CHUNK_RECORDS, |rec| {
            self.on_record(rec, Some(&records))
        });
        self.note_memory(Some(&records));
        r.map_err(|(at, reason)| {
            self.corrupt(offset, format!("inside chunk, record at +{at}: {reason}"))
        })
    }

    /// Reads records until at least one message is queued or the file ends.
    fn fill(&mut self) -> Result<(), BagError> {
        while self.queue.is_empty() && !self.done {
            match self.stream.next()? {
                Step::End => self.next_file()?,
                Step::Skipped => {}
                Step::Truncated {
                    offset,
                    opcode,
                    declared,
                } => {
                    let len = self.stream.file_len();
                    self.truncated = true;
                    match opcode {
                        None if offset == len => {
                            self.warn(format!("bag ends at byte {len} without footer (truncated or still being recorded)"));
                        }
                        Some(op::CHUNK) => {
                            self.chunks += 1;
                            let body = self.stream.read_partial(offset)?;
                            let records = mcap_io::open_partial_chunk(&body, len);
                            let before = self.queue.len();
                            // A cut chunk is not an error: keep its complete records.
                            let _ = self.on_chunk(offset, records, true);
                            let got = self.queue.len() - before;
                            self.warn(format!(
                                "bag truncated at byte {len} inside the chunk at byte {offset} \
                                 ({declared} bytes declared); recovered {got} complete message(s) \
                                 of that chunk, the rest is lost"
                            ));
                        }
                        None => {
                            self.warn(format!(
                                "bag truncated at byte {len}: the record header or closing magic \
                                 at byte {offset} is cut off"
                            ));
                        }
                        Some(code) => {
                            self.warn(format!(
                                "bag truncated at byte {len} inside a record at byte {offset} \
                                 (opcode {code:#04x}, {declared} bytes declared)"
                            ));
                        }
                    }
                    // a damaged file of a split bag: the next one is still read
                    self.next_file()?;
                }
                Step::Record { opcode, offset } => match opcode {
                    op::CHUNK => {
                        self.chunks += 1;
                        let opened =
                            mcap_io::open_chunk(self.stream.body(), self.stream.file_len())
                                .map_err(|r| self.corrupt(offset, r))
                                .and_then(|records| self.on_chunk(offset, records, false));
                        if let Err(e) = opened {
                            self.damaged(e)?;
                        }
                    }
                    op::HEADER | op::SCHEMA | op::CHANNEL | op::MESSAGE => {
                        // Small records (or one message of an unchunked bag): copy out of
                        // the stream's buffer so the handler can borrow the reader.
                        let body = self.stream.body().to_vec();
                        let handled = match mcap::parse_record(opcode, &body) {
                            Ok(rec) => self.on_record(rec, None),
                            Err(e) => Err(e.to_string()),
                        };
                        if let Err(r) = handled {
                            let e = self.corrupt(offset, r);
                            self.damaged(e)?;
                        }
                        self.note_memory(None);
                    }
                    // Indexes, statistics, attachments, metadata, unknown opcodes: skipped.
                    _ => {}
                },
            }
        }
        Ok(())
    }
}

impl BagReader {
    /// Moves on to the next storage file of a split bag, or marks the bag done. Channel
    /// and schema ids are per file; per-topic message indexes go on counting.
    fn next_file(&mut self) -> Result<(), BagError> {
        match self.rest.pop_front() {
            Some(p) => {
                self.stream = RecordStream::open(&p)?;
                self.schemas.clear();
                self.channels.clear();
            }
            None => self.done = true,
        }
        Ok(())
    }
}

impl Iterator for BagReader {
    type Item = Result<RawMessage, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        if let Err(e) = self.fill() {
            self.done = true;
            self.queue.clear();
            return Some(Err(e));
        }
        self.queue.pop_front().map(Ok)
    }
}
