//! Owns `stitch4d bag check`: one full pass over a bag (an `.mcap` file or a rosbag2
//! directory) that reads every chunk, checks its size and CRC, parses every record inside,
//! and decodes every message of a known type (CDR; images also to pixels, within the input
//! limits) — the damage `bag info` cannot see, since it reads only the summary section.
//! Damage does not stop the pass: every bad chunk or record is reported with its byte
//! offset, every undecodable message with topic and index.

use super::{BagError, BagReader};
use crate::msgs::convert::{compressed_to_rgb, image_to_f32};
use crate::msgs::sensor_msgs::{CompressedImage, Image};
use crate::msgs::RosMessage;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write;
use std::path::Path;

/// Undecodable messages named in the report; the rest are only counted.
const NAMED: usize = 20;

/// What a full pass found.
#[derive(Clone, Debug, Default, Serialize)]
pub struct CheckReport {
    pub path: String,
    pub chunks: u64,
    pub messages: u64,
    /// Messages per topic.
    pub topics: BTreeMap<String, u64>,
    /// Topics whose type stitch4d cannot decode (not checked beyond framing): topic → type.
    pub unchecked_topics: BTreeMap<String, String>,
    /// Damaged chunks and records, each with its file and byte offset.
    pub damage: Vec<String>,
    /// The file ends early (the warnings say where).
    pub truncated: bool,
    pub undecodable: u64,
    /// The first undecodable messages: topic, index, why.
    pub undecodable_examples: Vec<String>,
    /// Everything the reader warned about (truncation, profile).
    pub warnings: Vec<String>,
}

impl CheckReport {
    /// No damage, no truncation, every known message decodes.
    pub fn ok(&self) -> bool {
        self.damage.is_empty() && !self.truncated && self.undecodable == 0
    }

    pub fn to_table(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "bag:       {}", self.path);
        let _ = writeln!(s, "verdict:   {}", if self.ok() { "OK" } else { "DAMAGED" });
        let _ = writeln!(s, "chunks:    {}", self.chunks);
        let _ = writeln!(s, "messages:  {}", self.messages);
        let w = self
            .topics
            .keys()
            .map(String::len)
            .max()
            .unwrap_or(5)
            .max(5);
        let _ = writeln!(s, "{:<w$}  {:>9}  checked", "topic", "messages");
        for (t, n) in &self.topics {
            let checked = match self.unchecked_topics.get(t) {
                Some(ty) => format!("framing only (type {ty:?} unknown)"),
                None => "decoded".into(),
            };
            let _ = writeln!(s, "{t:<w$}  {n:>9}  {checked}");
        }
        for d in &self.damage {
            let _ = writeln!(s, "DAMAGE: {d}");
        }
        if self.undecodable > 0 {
            let _ = writeln!(s, "undecodable messages: {}", self.undecodable);
            for e in &self.undecodable_examples {
                let _ = writeln!(s, "  {e}");
            }
        }
        for wn in &self.warnings {
            let _ = writeln!(s, "warning: {wn}");
        }
        s
    }
}

/// Reads the whole bag; `Err` only when it cannot be opened at all.
pub fn check(path: &Path) -> Result<CheckReport, BagError> {
    let mut reader = BagReader::open(path)?.continue_past_damage();
    let mut rep = CheckReport {
        path: path.display().to_string(),
        ..Default::default()
    };
    let mut stopped = None;
    for m in reader.by_ref() {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                // damage the walk cannot step over (a record header that lies about its
                // length): everything after it is unreadable
                stopped = Some(e);
                break;
            }
        };
        rep.messages += 1;
        *rep.topics.entry(m.topic.to_string()).or_insert(0) += 1;
        let why = match &*m.type_name {
            Image::TYPE => Image::decode(&m.data)
                .map_err(|e| e.to_string())
                .and_then(|i| image_to_f32(&i).map(|_| ()).map_err(|e| e.to_string())),
            CompressedImage::TYPE => CompressedImage::decode(&m.data)
                .map_err(|e| e.to_string())
                .and_then(|i| compressed_to_rgb(&i).map(|_| ()).map_err(|e| e.to_string())),
            ty => match crate::msgs::decode_known(ty, &m.data) {
                Some(r) => r.map_err(|e| e.to_string()),
                None => {
                    rep.unchecked_topics
                        .entry(m.topic.to_string())
                        .or_insert_with(|| ty.to_string());
                    Ok(())
                }
            },
        };
        if let Err(why) = why {
            rep.undecodable += 1;
            if rep.undecodable_examples.len() < NAMED {
                rep.undecodable_examples
                    .push(format!("{} message {}: {why}", m.topic, m.index));
            }
        }
    }
    rep.chunks = reader.chunks();
    rep.damage = reader.damage().iter().map(ToString::to_string).collect();
    if let Some(e) = stopped {
        rep.damage.push(format!("{e} (reading stopped here)"));
    }
    rep.truncated = reader.truncated();
    rep.warnings = reader.warnings().to_vec();
    Ok(rep)
}
