//! Owns [`BagWriter`]: typed topics over the `mcap` crate's writer, written atomically
//! (`FILE.tmp`, renamed on [`BagWriter::finish`]).

use super::{BagError, Qos};
use crate::msgs::RosMessage;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// Options of [`BagWriter::create_with`].
#[derive(Clone, Debug)]
pub struct WriterOptions {
    /// Target uncompressed chunk size in bytes (a chunk closes once it exceeds this, so a
    /// chunk holds at most this plus one message). Default 1 MiB, as rosbag2.
    pub chunk_size: u64,
    /// zstd-compress chunks (default true); false writes uncompressed chunks.
    pub compress: bool,
    /// Write the summary section (statistics, chunk indexes, repeated schemas/channels).
    /// Default true; false makes a bag readers must scan linearly (tests use it).
    pub summary: bool,
}

impl Default for WriterOptions {
    fn default() -> Self {
        Self {
            chunk_size: 1 << 20,
            compress: true,
            summary: true,
        }
    }
}

struct Topic {
    channel: u16,
    type_name: &'static str,
    count: u32,
    qos_yaml: String,
    /// Messages written (not wrapping, unlike the MCAP sequence).
    total: u64,
}

/// A rosbag2 MCAP writer with typed topics.
pub struct BagWriter {
    inner: Option<mcap::Writer<BufWriter<File>>>,
    path: PathBuf,
    tmp: PathBuf,
    schemas: HashMap<&'static str, u16>,
    topics: HashMap<String, Topic>,
    /// Set when writing a rosbag2 directory: `metadata.yaml` goes there on `finish`.
    rosbag2_dir: Option<PathBuf>,
    /// First and last log time written (ns).
    span: Option<(u64, u64)>,
}

fn tmp_path(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(".tmp");
    PathBuf::from(s)
}

impl BagWriter {
    /// Creates `path.tmp` with default options; the bag appears at `path` on `finish()`.
    pub fn create(path: impl AsRef<Path>) -> Result<Self, BagError> {
        Self::create_with(path, &WriterOptions::default())
    }

    pub fn create_with(path: impl AsRef<Path>, opts: &WriterOptions) -> Result<Self, BagError> {
        let path = path.as_ref().to_path_buf();
        let tmp = tmp_path(&path);
        let file = File::create(&tmp).map_err(|source| BagError::Io {
            path: tmp.display().to_string(),
            source,
        })?;
        let mut o = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("stitch4d ", env!("CARGO_PKG_VERSION")))
            .compression(opts.compress.then_some(mcap::Compression::Zstd))
            .chunk_size(Some(opts.chunk_size))
            .emit_message_indexes(true)
            // One thread: the machines are shared and chunks are small.
            .compression_threads(0);
        if !opts.summary {
            o = o.emit_summary_records(false).emit_summary_offsets(false);
        }
        let inner = o
            .create(BufWriter::new(file))
            .map_err(|source| BagError::Write {
                path: tmp.display().to_string(),
                source,
            })?;
        Ok(Self {
            inner: Some(inner),
            path,
            tmp,
            schemas: HashMap::new(),
            topics: HashMap::new(),
            rosbag2_dir: None,
            span: None,
        })
    }

    /// Creates a rosbag2 directory `dir` (it must not exist, or be empty) holding
    /// `DIR_NAME_0.mcap` and, on `finish()`, the `metadata.yaml` that `ros2 bag play`
    /// (Humble included) needs. `finish()` returns the directory.
    pub fn create_rosbag2_dir(
        dir: impl AsRef<Path>,
        opts: &WriterOptions,
    ) -> Result<Self, BagError> {
        let dir = dir.as_ref().to_path_buf();
        let io = |source| BagError::Io {
            path: dir.display().to_string(),
            source,
        };
        if dir.exists() {
            let mut entries = std::fs::read_dir(&dir).map_err(io)?;
            if entries.next().is_some() {
                return Err(BagError::Layout(format!(
                    "{} exists and is not empty: a rosbag2 directory is written into a new folder",
                    dir.display()
                )));
            }
        } else {
            std::fs::create_dir_all(&dir).map_err(io)?;
        }
        let mut w = Self::create_with(super::rosbag2::storage_path(&dir), opts)?;
        w.rosbag2_dir = Some(dir);
        Ok(w)
    }

    fn err(&self, source: mcap::McapError) -> BagError {
        BagError::Write {
            path: self.tmp.display().to_string(),
            source,
        }
    }

    fn writer(&mut self) -> Result<&mut mcap::Writer<BufWriter<File>>, BagError> {
        let path = self.tmp.display().to_string();
        self.inner.as_mut().ok_or(BagError::Io {
            path,
            source: std::io::Error::other("bag already finished"),
        })
    }

    /// Adds a topic of type `T`. Adding the same topic again with the same type is a no-op.
    pub fn add_topic<T: RosMessage>(&mut self, name: &str, qos: &Qos) -> Result<(), BagError> {
        self.add_topic_of(name, T::TYPE, qos)
    }

    /// Adds a topic of the type named `type_name` (one of `msgs::KNOWN_TYPES`, whose
    /// definition goes into the schema), for writers of raw CDR (`write_raw`).
    pub fn add_topic_of(&mut self, name: &str, type_name: &str, qos: &Qos) -> Result<(), BagError> {
        let Some(&ty) = crate::msgs::KNOWN_TYPES.iter().find(|t| **t == type_name) else {
            return Err(BagError::Layout(format!(
                "topic {name}: type {type_name} has no definition here (known: {})",
                crate::msgs::KNOWN_TYPES.join(", ")
            )));
        };
        if let Some(t) = self.topics.get(name) {
            if t.type_name == ty {
                return Ok(());
            }
            return Err(BagError::TypeMismatch {
                topic: name.into(),
                expected: t.type_name.into(),
                found: ty.into(),
            });
        }
        let schema = match self.schemas.get(ty) {
            Some(&id) => id,
            None => {
                let def = crate::msgs::msgdef::generate(ty)
                    .map_err(|e| BagError::Layout(format!("topic {name}: {e}")))?;
                let r = self.writer()?.add_schema(ty, "ros2msg", def.as_bytes());
                let id = r.map_err(|e| self.err(e))?;
                self.schemas.insert(ty, id);
                id
            }
        };
        let mut meta = BTreeMap::new();
        meta.insert("offered_qos_profiles".to_string(), qos.to_yaml());
        let r = self.writer()?.add_channel(schema, name, "cdr", &meta);
        let channel = r.map_err(|e| self.err(e))?;
        self.topics.insert(
            name.to_string(),
            Topic {
                channel,
                type_name: ty,
                count: 0,
                qos_yaml: qos.to_yaml(),
                total: 0,
            },
        );
        Ok(())
    }

    /// Writes one message; `log_time_ns` is used for both log and publish time.
    pub fn write<T: RosMessage>(
        &mut self,
        topic: &str,
        log_time_ns: u64,
        msg: &T,
    ) -> Result<(), BagError> {
        match self.topics.get(topic) {
            None => return Err(BagError::UnknownTopic(topic.into())),
            Some(t) if t.type_name != T::TYPE => {
                return Err(BagError::TypeMismatch {
                    topic: topic.into(),
                    expected: t.type_name.into(),
                    found: T::TYPE.into(),
                })
            }
            Some(_) => {}
        }
        self.write_raw(topic, log_time_ns, &msg.encode())
    }

    /// Writes an already serialised CDR payload (header included) to an added topic.
    pub fn write_raw(&mut self, topic: &str, log_time_ns: u64, cdr: &[u8]) -> Result<(), BagError> {
        let t = self
            .topics
            .get_mut(topic)
            .ok_or_else(|| BagError::UnknownTopic(topic.into()))?;
        let header = mcap::records::MessageHeader {
            channel_id: t.channel,
            sequence: t.count,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        t.count = t.count.wrapping_add(1);
        t.total += 1;
        self.span = Some(match self.span {
            None => (log_time_ns, log_time_ns),
            Some((a, b)) => (a.min(log_time_ns), b.max(log_time_ns)),
        });
        let r = self.writer()?.write_to_known_channel(&header, cdr);
        r.map_err(|e| self.err(e))
    }

    /// Writes the summary and footer, then renames `path.tmp` to `path`.
    pub fn finish(mut self) -> Result<PathBuf, BagError> {
        let mut w = self.inner.take().ok_or(BagError::Io {
            path: self.tmp.display().to_string(),
            source: std::io::Error::other("bag already finished"),
        })?;
        w.finish().map_err(|e| self.err(e))?;
        let buf = w.into_inner();
        let file = buf.into_inner().map_err(|e| BagError::Io {
            path: self.tmp.display().to_string(),
            source: e.into_error(),
        })?;
        file.sync_all().map_err(|source| BagError::Io {
            path: self.tmp.display().to_string(),
            source,
        })?;
        std::fs::rename(&self.tmp, &self.path).map_err(|source| BagError::Io {
            path: self.path.display().to_string(),
            source,
        })?;
        let Some(dir) = self.rosbag2_dir.clone() else {
            return Ok(self.path.clone());
        };
        let mut topics: Vec<super::rosbag2::TopicEntry> = self
            .topics
            .iter()
            .map(|(name, t)| super::rosbag2::TopicEntry {
                name: name.clone(),
                type_name: t.type_name.to_string(),
                qos_yaml: t.qos_yaml.clone(),
                count: t.total,
            })
            .collect();
        topics.sort_by(|a, b| a.name.cmp(&b.name));
        let (start_ns, end_ns) = self.span.unwrap_or((0, 0));
        let entry = super::rosbag2::FileEntry {
            name: self
                .path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            start_ns,
            end_ns,
            count: topics.iter().map(|t| t.count).sum(),
            topics,
        };
        super::rosbag2::write_metadata(&dir, &entry)?;
        Ok(dir)
    }
}

impl Drop for BagWriter {
    /// A writer dropped without `finish()` leaves no bag behind: the temporary is removed.
    fn drop(&mut self) {
        if let Some(w) = self.inner.take() {
            drop(w);
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}
