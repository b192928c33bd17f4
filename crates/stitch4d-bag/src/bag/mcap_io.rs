//! Owns the low-level MCAP walk used by the reader: top-level records read one at a time
//! from a `BufReader<File>` (never the whole file), chunk decompression with CRC check, the
//! records inside a chunk, recovery of the complete records of a truncated chunk, and the
//! summary section (via the footer) for `bag info`.
//!
//! Written against the MCAP specification (mcap.dev/spec): magic `89 4D 43 41 50 30 0D 0A`,
//! records `opcode u8 | length u64 LE | body`. Record bodies are parsed with
//! `mcap::parse_record`; the walk itself is ours so every length is checked against the
//! bytes that really exist before anything is allocated, and errors carry file offsets.

use super::BagError;
use mcap::records::{op, Record};
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::Path;

pub(crate) const MAGIC: &[u8] = mcap::MAGIC;

/// One step of the top-level walk.
pub(crate) enum Step {
    /// A complete record; its body is in [`RecordStream::body`].
    Record { opcode: u8, offset: u64 },
    /// The footer and closing magic were read: a complete file.
    End,
    /// A record the reader does not use (index, statistics, attachment, metadata, unknown
    /// opcode): seeked over, never read into memory.
    Skipped,
    /// The file ends early: inside the record at `offset` (or exactly at a record boundary
    /// with no footer when `opcode` is None).
    Truncated {
        offset: u64,
        opcode: Option<u8>,
        declared: u64,
    },
}

pub(crate) struct RecordStream {
    file: BufReader<File>,
    path: String,
    pos: u64,
    len: u64,
    body: Vec<u8>,
}

impl RecordStream {
    pub(crate) fn open(path: &Path) -> Result<Self, BagError> {
        let p = path.display().to_string();
        let io = |source| BagError::Io {
            path: p.clone(),
            source,
        };
        let f = File::open(path).map_err(io)?;
        let len = f.metadata().map_err(io)?.len();
        let mut file = BufReader::with_capacity(1 << 16, f);
        let mut magic = [0u8; 8];
        if len < 8 {
            return Err(BagError::NotMcap {
                path: p,
                reason: format!("only {len} bytes"),
            });
        }
        file.read_exact(&mut magic).map_err(io)?;
        if magic != MAGIC {
            return Err(BagError::NotMcap {
                path: p,
                reason: format!("starts with {:02x?}, not the MCAP magic", magic),
            });
        }
        Ok(Self {
            file,
            path: p,
            pos: 8,
            len,
            body: Vec::new(),
        })
    }

    pub(crate) fn path(&self) -> &str {
        &self.path
    }

    pub(crate) fn file_len(&self) -> u64 {
        self.len
    }

    /// The body of the record last returned.
    pub(crate) fn body(&self) -> &[u8] {
        &self.body
    }

    /// Bytes the stream holds (its record buffer's capacity).
    pub(crate) fn buffered(&self) -> usize {
        self.body.capacity()
    }

    fn io(&self, source: std::io::Error) -> BagError {
        BagError::Io {
            path: self.path.clone(),
            source,
        }
    }

    /// Reads the next top-level record.
    pub(crate) fn next(&mut self) -> Result<Step, BagError> {
        let left = self.len - self.pos;
        if left < 9 {
            return Ok(Step::Truncated {
                offset: self.pos,
                opcode: None,
                declared: 0,
            });
        }
        let mut head = [0u8; 9];
        self.file.read_exact(&mut head).map_err(|e| self.io(e))?;
        let opcode = head[0];
        let declared = u64::from_le_bytes([
            head[1], head[2], head[3], head[4], head[5], head[6], head[7], head[8],
        ]);
        let offset = self.pos;
        if declared > left - 9 {
            return Ok(Step::Truncated {
                offset,
                opcode: Some(opcode),
                declared,
            });
        }
        if !matches!(
            opcode,
            op::CHUNK | op::HEADER | op::SCHEMA | op::CHANNEL | op::MESSAGE | op::FOOTER
        ) {
            self.file
                .seek_relative(declared as i64)
                .map_err(|e| self.io(e))?;
            self.pos += 9 + declared;
            return Ok(Step::Skipped);
        }
        let max = crate::limits::get().max_record_bytes;
        if declared > max {
            return Err(BagError::Corrupt {
                path: self.path.clone(),
                offset,
                reason: format!(
                    "record (opcode {opcode:#04x}) declares {declared} bytes, over the limit of \
                     {max} ({})",
                    crate::limits::RAISE_HINT
                ),
            });
        }
        let n = declared as usize;
        self.body.clear();
        self.body.resize(n, 0);
        let mut body = std::mem::take(&mut self.body);
        let r = self.file.read_exact(&mut body);
        self.body = body;
        r.map_err(|e| self.io(e))?;
        self.pos += 9 + declared;
        if opcode == op::FOOTER {
            let mut magic = [0u8; 8];
            if self.len - self.pos < 8 {
                return Ok(Step::Truncated {
                    offset: self.pos,
                    opcode: None,
                    declared: 0,
                });
            }
            self.file.read_exact(&mut magic).map_err(|e| self.io(e))?;
            if magic != MAGIC {
                return Err(BagError::Corrupt {
                    path: self.path.clone(),
                    offset: self.pos,
                    reason: "no MCAP magic after the footer".into(),
                });
            }
            return Ok(Step::End);
        }
        Ok(Step::Record { opcode, offset })
    }

    /// Reads what is left of the file from `offset + 9` (the body of a truncated record).
    pub(crate) fn read_partial(&mut self, offset: u64) -> Result<Vec<u8>, BagError> {
        let start = offset + 9;
        let mut out = Vec::new();
        if start < self.len {
            self.file
                .seek(SeekFrom::Start(start))
                .map_err(|e| self.io(e))?;
            (&mut self.file)
                .take(self.len - start)
                .read_to_end(&mut out)
                .map_err(|e| self.io(e))?;
        }
        Ok(out)
    }
}

/// A chunk's header fields, parsed by hand so a truncated chunk can still be opened.
pub(crate) struct ChunkHead {
    pub uncompressed_size: u64,
    pub uncompressed_crc: u32,
    pub compression: String,
    pub compressed_size: u64,
    /// Offset of the compressed records within the chunk body.
    pub data_start: usize,
}

pub(crate) fn parse_chunk_head(body: &[u8]) -> Option<ChunkHead> {
    let u64_at = |i: usize| -> Option<u64> {
        Some(u64::from_le_bytes(body.get(i..i + 8)?.try_into().ok()?))
    };
    let uncompressed_size = u64_at(16)?;
    let uncompressed_crc = u32::from_le_bytes(body.get(24..28)?.try_into().ok()?);
    let clen = u32::from_le_bytes(body.get(28..32)?.try_into().ok()?) as usize;
    let compression = std::str::from_utf8(body.get(32..32usize.checked_add(clen)?)?)
        .ok()?
        .to_string();
    let compressed_size = u64_at(32 + clen)?;
    Some(ChunkHead {
        uncompressed_size,
        uncompressed_crc,
        compression,
        compressed_size,
        data_start: 40 + clen,
    })
}

/// Decompresses chunk records. Reads at most `limit` bytes of output, so a corrupt size
/// field cannot make it allocate more than the data really expands to. With `partial`
/// set, a decoding error ends the output instead of failing (truncated chunks).
pub(crate) fn decompress(
    compression: &str,
    data: &[u8],
    limit: u64,
    partial: bool,
) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    let r = match compression {
        "" => {
            let n = (data.len() as u64).min(limit) as usize;
            out.extend_from_slice(&data[..n]);
            Ok(0)
        }
        "zstd" => {
            zstd::stream::read::Decoder::new(data).and_then(|d| d.take(limit).read_to_end(&mut out))
        }
        "lz4" => lz4::Decoder::new(data).and_then(|d| d.take(limit).read_to_end(&mut out)),
        other => return Err(format!("unsupported chunk compression {other:?}")),
    };
    match r {
        Ok(_) => Ok(out),
        Err(_) if partial => Ok(out),
        Err(e) => Err(format!("{compression} decompression failed: {e}")),
    }
}

/// Opens a complete chunk: decompress, check size and CRC. Errors are reasons for
/// [`BagError::Corrupt`].
pub(crate) fn open_chunk(body: &[u8], file_len: u64) -> Result<Vec<u8>, String> {
    let head = parse_chunk_head(body).ok_or("chunk header does not parse")?;
    // the declared size is checked before anything is inflated (decompression bombs)
    crate::limits::get().check_chunk(head.uncompressed_size, file_len)?;
    let end = (head.data_start as u64)
        .checked_add(head.compressed_size)
        .filter(|&e| e <= body.len() as u64)
        .ok_or_else(|| {
            format!(
                "chunk says {} compressed bytes, record has {}",
                head.compressed_size,
                body.len().saturating_sub(head.data_start)
            )
        })?;
    let data = &body[head.data_start..end as usize];
    let out = decompress(&head.compression, data, head.uncompressed_size, false)?;
    if out.len() as u64 != head.uncompressed_size {
        return Err(format!(
            "chunk decompressed to {} bytes, header says {}",
            out.len(),
            head.uncompressed_size
        ));
    }
    if head.uncompressed_crc != 0 {
        let crc = crc32fast::hash(&out);
        if crc != head.uncompressed_crc {
            return Err(format!(
                "chunk CRC mismatch (stored {:08x}, computed {crc:08x})",
                head.uncompressed_crc
            ));
        }
    }
    Ok(out)
}

/// Opens a truncated chunk: decompresses what is there, no size or CRC check (a chunk
/// whose declared size is over the limits yields nothing).
pub(crate) fn open_partial_chunk(body: &[u8], file_len: u64) -> Vec<u8> {
    let Some(head) = parse_chunk_head(body) else {
        return Vec::new();
    };
    if crate::limits::get()
        .check_chunk(head.uncompressed_size, file_len)
        .is_err()
    {
        return Vec::new();
    }
    let data = body.get(head.data_start..).unwrap_or_default();
    let data = &data[..data.len().min(head.compressed_size as usize)];
    decompress(&head.compression, data, head.uncompressed_size, true).unwrap_or_default()
}

/// Records a chunk may hold (MCAP specification: schemas, channels, messages).
pub(crate) const CHUNK_RECORDS: &[u8] = &[op::SCHEMA, op::CHANNEL, op::MESSAGE];
/// Records of the summary section the reader uses.
pub(crate) const SUMMARY_RECORDS: &[u8] = &[op::SCHEMA, op::CHANNEL, op::STATISTICS];

/// Walks the records inside decompressed chunk data (or a summary section), handing `f`
/// those whose opcode is in `parse`; the others are stepped over unparsed. Only parsing
/// what is needed is also a defence: `mcap::parse_record` 0.26 panics on a short
/// attachment body (found by fuzzing: an attachment record inside a chunk), so no
/// opcode outside `parse` ever reaches it. Returns `Err((offset, reason))` at the first
/// record that does not fit or parse; with `partial`, an incomplete last record just ends
/// the walk.
pub(crate) fn walk_records<'a>(
    data: &'a [u8],
    partial: bool,
    parse: &[u8],
    mut f: impl FnMut(Record<'a>) -> Result<(), String>,
) -> Result<(), (usize, String)> {
    let mut pos = 0usize;
    while pos < data.len() {
        if data.len() - pos < 9 {
            if partial {
                return Ok(());
            }
            return Err((pos, "record header cut off at chunk end".into()));
        }
        let opcode = data[pos];
        let mut lb = [0u8; 8];
        lb.copy_from_slice(&data[pos + 1..pos + 9]);
        let len = u64::from_le_bytes(lb);
        if len > (data.len() - pos - 9) as u64 {
            if partial {
                return Ok(());
            }
            return Err((pos, format!("record of {len} bytes overruns the chunk")));
        }
        let body = &data[pos + 9..pos + 9 + len as usize];
        if parse.contains(&opcode) {
            let rec = mcap::parse_record(opcode, body).map_err(|e| (pos, e.to_string()))?;
            f(rec).map_err(|e| (pos, e))?;
        }
        pos += 9 + len as usize;
    }
    Ok(())
}

/// What the summary section says, when the file has one with statistics.
pub(crate) struct SummaryData {
    pub schemas: Vec<(u16, String, String)>,
    pub channels: Vec<mcap::records::Channel>,
    pub stats: mcap::records::Statistics,
}

/// Reads the summary section through the footer; `None` if absent, incomplete or has no
/// statistics (callers then scan the data section).
pub(crate) fn read_summary(path: &Path) -> Option<SummaryData> {
    let mut f = File::open(path).ok()?;
    let len = f.metadata().ok()?.len();
    // footer record: opcode 1 + length 8 + body 20, then magic 8.
    let footer_at = len.checked_sub(8 + 29)?;
    f.seek(SeekFrom::Start(footer_at)).ok()?;
    let mut tail = [0u8; 37];
    f.read_exact(&mut tail).ok()?;
    if tail[0] != op::FOOTER || &tail[29..] != MAGIC {
        return None;
    }
    let summary_start = u64::from_le_bytes(tail[9..17].try_into().ok()?);
    if summary_start == 0 || summary_start >= footer_at {
        return None;
    }
    let size = footer_at - summary_start;
    // The summary holds schemas, channels and indexes; refuse absurd sizes.
    if size > 256 << 20 {
        return None;
    }
    f.seek(SeekFrom::Start(summary_start)).ok()?;
    let mut buf = vec![0u8; size as usize];
    f.read_exact(&mut buf).ok()?;
    let mut out = SummaryData {
        schemas: Vec::new(),
        channels: Vec::new(),
        stats: mcap::records::Statistics::default(),
    };
    let mut have_stats = false;
    walk_records(&buf, false, SUMMARY_RECORDS, |r| {
        match r {
            Record::Schema { header, .. } => {
                out.schemas.push((header.id, header.name, header.encoding))
            }
            Record::Channel(c) => out.channels.push(c),
            Record::Statistics(s) => {
                out.stats = s;
                have_stats = true;
            }
            _ => {}
        }
        Ok(())
    })
    .ok()?;
    have_stats.then_some(out)
}
