//! Owns `bag info`: per-topic counts, types and time range of a bag, from the summary
//! section when present (no data read), otherwise by one streaming pass.

use super::mcap_io;
use super::{BagError, BagReader};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

/// One topic of a bag.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct TopicInfo {
    pub name: String,
    /// Schema name, e.g. `sensor_msgs/msg/Image`.
    #[serde(rename = "type")]
    pub type_name: String,
    pub count: u64,
    /// Message encoding (`cdr` for rosbag2).
    pub encoding: String,
}

/// Summary of a bag.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct BagInfo {
    pub path: String,
    /// Topics sorted by name.
    pub topics: Vec<TopicInfo>,
    /// First and last log time (ns); 0 for an empty bag.
    pub start_ns: u64,
    pub end_ns: u64,
    /// `end_ns − start_ns` in ns.
    pub duration_ns: u64,
    /// The same in seconds.
    pub duration: f64,
    pub message_count: u64,
    /// Whether the numbers came from the summary section (else from a full scan).
    pub from_summary: bool,
    /// Reader warnings of the scan (truncation and the like).
    pub warnings: Vec<String>,
}

impl BagInfo {
    /// A fixed-width table for terminals.
    pub fn to_table(&self) -> String {
        let mut s = format!(
            "path:      {}\nmessages:  {}\nstart:     {} s\nend:       {} s\nduration:  {:.3} s\nsource:    {}\n",
            self.path,
            self.message_count,
            secs(self.start_ns),
            secs(self.end_ns),
            self.duration,
            if self.from_summary {
                "summary section (chunks not read; `stitch4d bag check` verifies them)"
            } else {
                "full scan"
            }
        );
        let w = self
            .topics
            .iter()
            .map(|t| t.name.len())
            .max()
            .unwrap_or(5)
            .max(5);
        let tw = self
            .topics
            .iter()
            .map(|t| t.type_name.len())
            .max()
            .unwrap_or(4)
            .max(4);
        s.push_str(&format!(
            "\n{:<w$}  {:<tw$}  {:>8}  encoding\n",
            "topic", "type", "count"
        ));
        for t in &self.topics {
            s.push_str(&format!(
                "{:<w$}  {:<tw$}  {:>8}  {}\n",
                t.name, t.type_name, t.count, t.encoding
            ));
        }
        for warn in &self.warnings {
            s.push_str(&format!("warning: {warn}\n"));
        }
        s
    }
}

/// `sec.nanosec` exactly (an f64 of epoch nanoseconds would round).
fn secs(ns: u64) -> String {
    format!("{}.{:09}", ns / 1_000_000_000, ns % 1_000_000_000)
}

/// Reads the bag's topics, counts and time range.
pub fn info(path: impl AsRef<Path>) -> Result<BagInfo, BagError> {
    let path = path.as_ref();
    let shown = path.display().to_string();
    // Validate the magic first so garbage gets the same error as from the reader.
    drop(BagReader::open(path)?);
    // A rosbag2 directory of one file reads that file's summary; split bags are scanned.
    let files = super::rosbag2::storage_files(path)?;
    let summary = match files.as_slice() {
        [one] => mcap_io::read_summary(one),
        _ => None,
    };
    if let Some(sum) = summary {
        let schema: BTreeMap<u16, String> = sum
            .schemas
            .iter()
            .map(|(id, n, _)| (*id, n.clone()))
            .collect();
        let mut topics: Vec<TopicInfo> = sum
            .channels
            .iter()
            .map(|c| TopicInfo {
                name: c.topic.clone(),
                type_name: schema.get(&c.schema_id).cloned().unwrap_or_default(),
                count: sum
                    .stats
                    .channel_message_counts
                    .get(&c.id)
                    .copied()
                    .unwrap_or(0),
                encoding: c.message_encoding.clone(),
            })
            .collect();
        topics.sort_by(|a, b| a.name.cmp(&b.name));
        topics.dedup_by(|a, b| a.name == b.name && a.type_name == b.type_name);
        let s = &sum.stats;
        let (start, end) = if s.message_count == 0 {
            (0, 0)
        } else {
            (s.message_start_time, s.message_end_time)
        };
        return Ok(BagInfo {
            path: shown,
            topics,
            start_ns: start,
            end_ns: end,
            duration_ns: end.saturating_sub(start),
            duration: end.saturating_sub(start) as f64 * 1e-9,
            message_count: s.message_count,
            from_summary: true,
            warnings: Vec::new(),
        });
    }
    let mut reader = BagReader::open(path)?;
    let mut topics: BTreeMap<String, TopicInfo> = BTreeMap::new();
    let (mut start, mut end, mut n) = (u64::MAX, 0u64, 0u64);
    for m in reader.by_ref() {
        let m = m?;
        start = start.min(m.log_time);
        end = end.max(m.log_time);
        n += 1;
        topics
            .entry(m.topic.to_string())
            .or_insert_with(|| TopicInfo {
                name: m.topic.to_string(),
                type_name: m.type_name.to_string(),
                count: 0,
                encoding: "cdr".into(),
            })
            .count += 1;
    }
    if n == 0 {
        start = 0;
    }
    Ok(BagInfo {
        path: shown,
        topics: topics.into_values().collect(),
        start_ns: start,
        end_ns: end,
        duration_ns: end.saturating_sub(start),
        duration: end.saturating_sub(start) as f64 * 1e-9,
        message_count: n,
        from_summary: false,
        warnings: reader.warnings().to_vec(),
    })
}
