//! Owns the rosbag2 *directory* layout: a folder holding `metadata.yaml`
//! (`rosbag2_bagfile_information`) and its storage files. Reading resolves a directory to
//! its MCAP files in recorded order ([`storage_files`]); writing produces the
//! `metadata.yaml` that `ros2 bag play` on Humble needs next to an MCAP file
//! ([`write_metadata`]).
//!
//! Written from the rosbag2 documentation and the `metadata.yaml` files rosbag2 writes. We
//! write metadata version 5 (Humble's): newer readers
//! accept older versions, Humble refuses newer ones. Version 5 has no `custom_data`,
//! `ros_distro` or `type_description_hash`; QoS profiles use the integer enums of
//! [`super::Qos::to_yaml`].

use super::BagError;
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// The metadata file of a rosbag2 directory.
pub const METADATA_FILE: &str = "metadata.yaml";

/// Largest `metadata.yaml` read (a recording of thousands of topics is far below this).
const MAX_METADATA_BYTES: u64 = 16 << 20;

#[derive(Deserialize)]
struct MetadataFile {
    rosbag2_bagfile_information: Metadata,
}

/// The fields of `metadata.yaml` a reader needs (the rest is ignored).
#[derive(Deserialize)]
struct Metadata {
    #[serde(default)]
    version: u32,
    #[serde(default)]
    storage_identifier: String,
    #[serde(default)]
    relative_file_paths: Vec<String>,
    #[serde(default)]
    compression_format: String,
    #[serde(default)]
    compression_mode: String,
}

fn layout(dir: &Path, detail: impl std::fmt::Display) -> BagError {
    BagError::Layout(format!("rosbag2 directory {}: {detail}", dir.display()))
}

/// The storage files of a bag path: a file is itself; a directory is a rosbag2 bag whose
/// `metadata.yaml` lists its MCAP files (read in that order). A directory without
/// `metadata.yaml` (as `ros2 bag record` leaves one that was killed) falls back to its
/// `*.mcap` files in name order, which is recording order for rosbag2's `NAME_0.mcap`,
/// `NAME_1.mcap`, … (numeric, so `_10` comes after `_9`).
pub fn storage_files(path: &Path) -> Result<Vec<PathBuf>, BagError> {
    if !path.is_dir() {
        return Ok(vec![path.to_path_buf()]);
    }
    let meta = path.join(METADATA_FILE);
    if !meta.exists() {
        let mut files = mcap_files_in(path)?;
        if files.is_empty() {
            return Err(layout(
                path,
                format!("no {METADATA_FILE} and no .mcap files (is this a bag directory?)"),
            ));
        }
        files.sort_by_key(|p| split_index(p));
        tracing::warn!(
            "{}: no {METADATA_FILE}; reading its {} .mcap file(s) in name order (`ros2 bag reindex` restores the metadata)",
            path.display(),
            files.len()
        );
        return Ok(files);
    }
    let io = |source| BagError::Io {
        path: meta.display().to_string(),
        source,
    };
    let len = std::fs::metadata(&meta).map_err(io)?.len();
    if len > MAX_METADATA_BYTES {
        return Err(layout(
            path,
            format!("{METADATA_FILE} is {len} bytes (limit {MAX_METADATA_BYTES})"),
        ));
    }
    let text = std::fs::read_to_string(&meta).map_err(io)?;
    let m = serde_yaml::from_str::<MetadataFile>(&text)
        .map_err(|e| layout(path, format!("{METADATA_FILE} does not parse: {e}")))?
        .rosbag2_bagfile_information;
    match m.storage_identifier.as_str() {
        "mcap" => {}
        "sqlite3" => {
            return Err(layout(
                path,
                "rosbag2 sqlite3 storage (.db3) is not supported; convert it to MCAP with \
                 `ros2 bag convert` (output storage_id: mcap) or the `rosbags-convert` tool",
            ))
        }
        other => {
            return Err(layout(
                path,
                format!("storage {other:?} is not supported (MCAP only)"),
            ))
        }
    }
    if !m.compression_format.is_empty() || !m.compression_mode.is_empty() {
        return Err(layout(
            path,
            format!(
                "file-level compression ({:?}, mode {:?}) is not supported; record with \
                 MCAP chunk compression instead (the default) or decompress the files",
                m.compression_format, m.compression_mode
            ),
        ));
    }
    if m.relative_file_paths.is_empty() {
        return Err(layout(
            path,
            format!("{METADATA_FILE} (version {}) lists no files", m.version),
        ));
    }
    let mut files = Vec::with_capacity(m.relative_file_paths.len());
    for rel in &m.relative_file_paths {
        let rel_path = Path::new(rel);
        // rosbag2 ≥ Foxy writes names relative to the directory; older ones may carry the
        // directory's own name in front. Anything escaping the directory is refused.
        if rel_path.is_absolute() || rel_path.components().any(|c| c.as_os_str() == "..") {
            return Err(layout(
                path,
                format!("file {rel:?} lies outside the bag directory"),
            ));
        }
        let direct = path.join(rel_path);
        let file = if direct.is_file() {
            direct
        } else {
            match rel_path.file_name().map(|n| path.join(n)) {
                Some(p) if p.is_file() => p,
                _ => {
                    return Err(layout(
                        path,
                        format!("{METADATA_FILE} lists {rel:?}, which does not exist"),
                    ))
                }
            }
        };
        files.push(file);
    }
    Ok(files)
}

fn mcap_files_in(dir: &Path) -> Result<Vec<PathBuf>, BagError> {
    let rd = std::fs::read_dir(dir).map_err(|source| BagError::Io {
        path: dir.display().to_string(),
        source,
    })?;
    let mut out = Vec::new();
    for e in rd.flatten() {
        let p = e.path();
        if p.is_file() && p.extension().is_some_and(|x| x == "mcap") {
            out.push(p);
        }
    }
    Ok(out)
}

/// Sort key of rosbag2's split files: (`NAME`, n) of `NAME_n.mcap`.
fn split_index(p: &Path) -> (String, u64) {
    let stem = p
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    match stem.rsplit_once('_') {
        Some((head, n)) if n.chars().all(|c| c.is_ascii_digit()) && !n.is_empty() => {
            (head.to_string(), n.parse().unwrap_or(u64::MAX))
        }
        _ => (stem, 0),
    }
}

/// One topic of `metadata.yaml`.
#[derive(Clone, Debug)]
pub struct TopicEntry {
    pub name: String,
    pub type_name: String,
    /// The `offered_qos_profiles` YAML of the topic ([`super::Qos::to_yaml`]).
    pub qos_yaml: String,
    pub count: u64,
}

/// What `metadata.yaml` records of one storage file.
#[derive(Clone, Debug)]
pub struct FileEntry {
    /// File name inside the directory.
    pub name: String,
    pub start_ns: u64,
    pub end_ns: u64,
    pub count: u64,
    pub topics: Vec<TopicEntry>,
}

/// A YAML double-quoted string (escapes `"` and `\`, newlines as `\n`).
fn quoted(s: &str) -> String {
    let mut o = String::with_capacity(s.len() + 2);
    o.push('"');
    for ch in s.chars() {
        match ch {
            '"' => o.push_str("\\\""),
            '\\' => o.push_str("\\\\"),
            '\n' => o.push_str("\\n"),
            c => o.push(c),
        }
    }
    o.push('"');
    o
}

/// The text of `metadata.yaml` (version 5) for one MCAP file.
pub fn metadata_yaml(file: &FileEntry) -> String {
    let dur = file.end_ns.saturating_sub(file.start_ns);
    let mut s = String::new();
    s.push_str("rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: mcap\n");
    s.push_str(&format!(
        "  duration:\n    nanoseconds: {dur}\n  starting_time:\n    nanoseconds_since_epoch: {}\n",
        file.start_ns
    ));
    s.push_str(&format!("  message_count: {}\n", file.count));
    if file.topics.is_empty() {
        s.push_str("  topics_with_message_count: []\n");
    } else {
        s.push_str("  topics_with_message_count:\n");
    }
    for t in &file.topics {
        s.push_str(&format!(
            "    - topic_metadata:\n        name: {}\n        type: {}\n        serialization_format: cdr\n        offered_qos_profiles: {}\n      message_count: {}\n",
            quoted(&t.name),
            quoted(&t.type_name),
            quoted(&t.qos_yaml),
            t.count
        ));
    }
    s.push_str("  compression_format: \"\"\n  compression_mode: \"\"\n");
    s.push_str(&format!(
        "  relative_file_paths:\n    - {}\n",
        quoted(&file.name)
    ));
    s.push_str(&format!(
        "  files:\n    - path: {}\n      starting_time:\n        nanoseconds_since_epoch: {}\n      duration:\n        nanoseconds: {dur}\n      message_count: {}\n",
        quoted(&file.name),
        file.start_ns,
        file.count
    ));
    s
}

/// Writes `dir/metadata.yaml` for `file` atomically (temporary file, then rename).
pub fn write_metadata(dir: &Path, file: &FileEntry) -> Result<PathBuf, BagError> {
    let path = dir.join(METADATA_FILE);
    let tmp = dir.join(format!("{METADATA_FILE}.tmp"));
    let io = |p: &Path| {
        let p = p.display().to_string();
        move |source| BagError::Io { path: p, source }
    };
    std::fs::write(&tmp, metadata_yaml(file)).map_err(io(&tmp))?;
    std::fs::rename(&tmp, &path).map_err(io(&path))?;
    Ok(path)
}

/// The storage file of a rosbag2 directory this project writes: `DIR/NAME_0.mcap` where
/// NAME is the directory's own name (as `ros2 bag record -o DIR` names it).
pub fn storage_path(dir: &Path) -> PathBuf {
    let name = dir
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "bag".into());
    dir.join(format!("{name}_0.mcap"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry() -> FileEntry {
        FileEntry {
            name: "rec_0.mcap".into(),
            start_ns: 1_000,
            end_ns: 5_000,
            count: 3,
            topics: vec![TopicEntry {
                name: "/cam0/image_raw".into(),
                type_name: "sensor_msgs/msg/Image".into(),
                qos_yaml: super::super::Qos::DEFAULT.to_yaml(),
                count: 3,
            }],
        }
    }

    #[test]
    fn metadata_round_trips_through_the_reader() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("rec_0.mcap"), b"x").unwrap();
        write_metadata(dir.path(), &entry()).unwrap();
        let files = storage_files(dir.path()).unwrap();
        assert_eq!(files, vec![dir.path().join("rec_0.mcap")]);
        // the YAML parses as YAML with the values written
        let v: serde_yaml::Value =
            serde_yaml::from_str(&std::fs::read_to_string(dir.path().join(METADATA_FILE)).unwrap())
                .unwrap();
        let info = &v["rosbag2_bagfile_information"];
        assert_eq!(info["version"].as_u64(), Some(5));
        assert_eq!(info["duration"]["nanoseconds"].as_u64(), Some(4_000));
        let t = &info["topics_with_message_count"][0];
        assert_eq!(t["message_count"].as_u64(), Some(3));
        assert_eq!(
            t["topic_metadata"]["type"].as_str(),
            Some("sensor_msgs/msg/Image")
        );
        // the QoS string survives quoting and parses as the list rosbag2 expects
        let qos: serde_yaml::Value = serde_yaml::from_str(
            t["topic_metadata"]["offered_qos_profiles"]
                .as_str()
                .unwrap(),
        )
        .unwrap();
        assert_eq!(qos[0]["reliability"].as_u64(), Some(1));
    }

    #[test]
    fn unsupported_storage_is_named() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join(METADATA_FILE),
            "rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: sqlite3\n  relative_file_paths: [a_0.db3]\n",
        )
        .unwrap();
        let e = storage_files(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("sqlite3") && e.contains("ros2 bag convert"),
            "{e}"
        );
        std::fs::write(
            dir.path().join(METADATA_FILE),
            "rosbag2_bagfile_information:\n  storage_identifier: mcap\n  relative_file_paths: [../x.mcap]\n",
        )
        .unwrap();
        let e = storage_files(dir.path()).unwrap_err().to_string();
        assert!(e.contains("outside"), "{e}");
        std::fs::write(dir.path().join(METADATA_FILE), "not: [yaml").unwrap();
        let e = storage_files(dir.path()).unwrap_err().to_string();
        assert!(e.contains("does not parse"), "{e}");
    }

    #[test]
    fn split_files_without_metadata_sort_numerically() {
        let dir = tempfile::tempdir().unwrap();
        for n in [10, 2, 0, 1] {
            std::fs::write(dir.path().join(format!("rec_{n}.mcap")), b"x").unwrap();
        }
        let names: Vec<String> = storage_files(dir.path())
            .unwrap()
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(
            names,
            ["rec_0.mcap", "rec_1.mcap", "rec_2.mcap", "rec_10.mcap"]
        );
        let empty = tempfile::tempdir().unwrap();
        assert!(storage_files(empty.path()).is_err());
    }
}
