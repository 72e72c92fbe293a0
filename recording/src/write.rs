//! Writing a recording: MCAP with every schema and channel up front, messages in zstd chunks,
//! and a summary (schemas, channels, statistics, chunk and metadata indexes) at the end.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

use crate::container::{MAGIC, MESSAGE_HEADER, Put, RECORD_PREFIX, op};
use crate::json::{self, Kind};
use crate::{FORMAT, Header, METADATA_NAME, RESERVED_KEYS, Record, RecordingError};

/// A chunk is closed once its uncompressed records reach this size, so a file cut short loses at
/// most this much of the messages (compressed, about 100 KiB).
pub(crate) const CHUNK_SIZE: usize = 256 * 1024;

/// zstd level 1: on full-precision sensor JSON it compresses as well as the default level 3
/// (about 2.4x: the digits past the first few are noise) in about half the time, and
/// compression is most of the writer's time.
const ZSTD_LEVEL: i32 = 1;

/// The MCAP header's `library` field.
const LIBRARY: &str = concat!("tactile-recording ", env!("CARGO_PKG_VERSION"));

const N_TOPICS: usize = Kind::ALL.len();

/// One chunk index record of the summary.
struct ChunkIndex {
    start_time: u64,
    end_time: u64,
    offset: u64,
    length: u64,
    message_index_offsets: Vec<(u16, u64)>,
    message_index_length: u64,
    compressed_size: u64,
    uncompressed_size: u64,
}

/// The output with its position and the CRC of everything written so far.
struct Sink<W> {
    out: W,
    pos: u64,
    crc: crc32fast::Hasher,
}

impl<W: Write> Sink<W> {
    fn put(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        self.out.write_all(bytes)?;
        self.crc.update(bytes);
        self.pos += bytes.len() as u64;
        Ok(())
    }
}

/// Writes a recording to `W` (a file, or a `Cursor<Vec<u8>>` in memory).
///
/// Messages are buffered in a chunk of about 256 KiB and written, zstd-compressed, when it is
/// full, on [`Writer::flush`] and on [`Writer::finish`]. `finish` writes the summary that
/// indexed readers (Foxglove, Python's seeking reader) need; a writer dropped without `finish`
/// finishes the file on a best-effort basis, ignoring errors. After an I/O error every further
/// call fails with [`RecordingError::Failed`]: the file stays readable up to its last complete
/// chunk.
///
/// The same header and writes give byte-identical output (for the same version of this crate
/// and of zstd). The recording starts at `W`'s current position.
pub struct Writer<W: Write + Seek> {
    sink: Option<Sink<W>>,
    file: String,
    failed: Option<String>,
    /// Uncompressed records of the open chunk.
    chunk: Vec<u8>,
    /// Earliest and latest log time in the open chunk.
    chunk_times: Option<(u64, u64)>,
    /// Message index entries (log time, offset in the chunk) of the open chunk, per topic.
    chunk_entries: [Vec<(u64, u64)>; N_TOPICS],
    compressor: zstd::bulk::Compressor<'static>,
    compressed: Vec<u8>,
    /// Records outside chunks are assembled here.
    scratch: Vec<u8>,
    chunk_indexes: Vec<ChunkIndex>,
    /// Attachment index records (bodies) for the summary.
    attachment_indexes: Vec<Vec<u8>>,
    /// Offset and length of the metadata record.
    metadata_index: (u64, u64),
    message_counts: [u64; N_TOPICS],
    times: Option<(u64, u64)>,
    counts: BTreeMap<&'static str, u64>,
}

impl Writer<BufWriter<File>> {
    /// Creates (or truncates) the file at `path` and writes the header.
    pub fn create(path: &Path, header: &Header) -> Result<Self, RecordingError> {
        let file = path.display().to_string();
        let out = File::create(path).map_err(|error| RecordingError::Io {
            file: file.clone(),
            action: "create the file",
            error,
            hint: "check that the directory exists and is writable",
        })?;
        Self::named(BufWriter::new(out), header, file)
    }
}

fn widen(t: Option<(u64, u64)>, time: u64) -> Option<(u64, u64)> {
    Some(match t {
        None => (time, time),
        Some((a, b)) => (a.min(time), b.max(time)),
    })
}

impl<W: Write + Seek> Writer<W> {
    /// Starts a recording on `w`: writes the MCAP header, the [`Header`] as metadata, and the
    /// schema and channel of every topic.
    pub fn new(w: W, header: &Header) -> Result<Self, RecordingError> {
        Self::named(w, header, "<output>".to_owned())
    }

    fn named(w: W, header: &Header, file: String) -> Result<Self, RecordingError> {
        if let Some(key) = header
            .extra
            .keys()
            .find(|k| RESERVED_KEYS.contains(&k.as_str()))
        {
            return Err(RecordingError::ReservedHeaderKey { key: key.clone() });
        }
        let compressor =
            zstd::bulk::Compressor::new(ZSTD_LEVEL).map_err(|error| RecordingError::Io {
                file: file.clone(),
                action: "set up zstd compression",
                error,
                hint: "the machine may be out of memory",
            })?;
        let mut writer = Self {
            sink: Some(Sink {
                out: w,
                pos: 0,
                crc: crc32fast::Hasher::new(),
            }),
            file,
            failed: None,
            chunk: Vec::new(),
            chunk_times: None,
            chunk_entries: Default::default(),
            compressor,
            compressed: Vec::new(),
            scratch: Vec::new(),
            chunk_indexes: Vec::new(),
            attachment_indexes: Vec::new(),
            metadata_index: (0, 0),
            message_counts: [0; N_TOPICS],
            times: None,
            counts: BTreeMap::new(),
        };
        writer.write_start(header)?;
        Ok(writer)
    }

    /// Magic, header record, metadata, schemas and channels.
    fn write_start(&mut self, header: &Header) -> Result<(), RecordingError> {
        let s = &mut self.scratch;
        s.clear();
        s.extend_from_slice(MAGIC);
        let at = s.begin(op::HEADER);
        s.string(""); // profile: none of the well-known ones
        s.string(LIBRARY);
        s.end(at);

        let metadata_start = s.len() as u64;
        let seed = header.seed.map(|v| v.to_string());
        let mut entries: BTreeMap<&str, &str> = header
            .extra
            .iter()
            .map(|(k, v)| (k.as_str(), v.as_str()))
            .collect();
        entries.insert("format", FORMAT);
        entries.insert("producer", &header.producer);
        entries.insert("config_toml", &header.config_toml);
        if let Some(seed) = &seed {
            entries.insert("seed", seed);
        }
        let at = s.begin(op::METADATA);
        s.string(METADATA_NAME);
        s.string_map(entries.iter().map(|(k, v)| (*k, *v)));
        s.end(at);
        self.metadata_index = (metadata_start, s.len() as u64 - metadata_start);

        for kind in Kind::ALL {
            put_schema(s, kind);
        }
        for kind in Kind::ALL {
            put_channel(s, kind);
        }
        self.put_scratch("write the header")
    }

    /// Appends one record to the recording.
    pub fn write(&mut self, record: &Record) -> Result<(), RecordingError> {
        self.check()?;
        let kind = record.kind();
        let time = record.log_time_ns();
        if self.chunk.capacity() == 0 {
            self.chunk.reserve(CHUNK_SIZE + 4096);
        }
        let offset = self.chunk.len();
        let at = self.chunk.begin(op::MESSAGE);
        self.chunk.u16(kind.channel_id());
        self.chunk.u32(record.sequence());
        self.chunk.u64(time); // log time
        self.chunk.u64(time); // publish time
        debug_assert_eq!(self.chunk.len() - offset, RECORD_PREFIX + MESSAGE_HEADER);
        if let Err(e) = json::encode(record, &mut self.chunk) {
            self.chunk.truncate(offset);
            return Err(RecordingError::Encode {
                topic: kind.topic(),
                reason: e.to_string(),
            });
        }
        self.chunk.end(at);
        self.chunk_entries[kind.index()].push((time, offset as u64));
        self.chunk_times = widen(self.chunk_times, time);
        self.times = widen(self.times, time);
        self.message_counts[kind.index()] += 1;
        *self.counts.entry(kind.topic()).or_insert(0) += 1;
        if self.chunk.len() >= CHUNK_SIZE {
            self.end_chunk()?;
        }
        Ok(())
    }

    /// Writes a file into the recording as an MCAP attachment (the flight recorder attaches the
    /// models it ran; Foxglove lists attachments, Python's `mcap` reads them with
    /// `iter_attachments`). It goes straight to the file, outside the open chunk: so it precedes
    /// in the file the messages written after it, and a file cut short keeps it.
    pub fn attach(
        &mut self,
        name: &str,
        media_type: &str,
        log_time: u64,
        data: &[u8],
    ) -> Result<(), RecordingError> {
        self.check()?;
        let Some(offset) = self.sink.as_ref().map(|s| s.pos) else {
            return Err(self.finished());
        };
        let s = &mut self.scratch;
        s.clear();
        let at = s.begin(op::ATTACHMENT);
        s.u64(log_time);
        s.u64(log_time); // create time
        s.string(name);
        s.string(media_type);
        s.u64(data.len() as u64);
        s.extend_from_slice(data);
        let crc = crc32fast::hash(&s[at + 8..]);
        s.u32(crc);
        s.end(at);
        let length = s.len() as u64;
        let mut index = Vec::new();
        let i = index.begin(op::ATTACHMENT_INDEX);
        index.u64(offset);
        index.u64(length);
        index.u64(log_time);
        index.u64(log_time);
        index.u64(data.len() as u64);
        index.string(name);
        index.string(media_type);
        index.end(i);
        self.put_scratch("write an attachment")?;
        self.attachment_indexes.push(index);
        Ok(())
    }

    /// Ends the current chunk and flushes the output, so that a reader of the file (or of what
    /// is left after a crash) gets every record written so far.
    pub fn flush(&mut self) -> Result<(), RecordingError> {
        self.check()?;
        self.end_chunk()?;
        let result = match self.sink.as_mut() {
            Some(sink) => sink.out.flush(),
            None => Ok(()),
        };
        result.map_err(|e| self.io_error("flush", e))
    }

    /// Messages written so far, per topic (topics without messages are absent).
    pub fn counts(&self) -> &BTreeMap<&'static str, u64> {
        &self.counts
    }

    /// Ends the last chunk, writes the summary and the footer, flushes, and returns the output.
    pub fn finish(mut self) -> Result<W, RecordingError> {
        self.finish_inner()
    }

    #[allow(
        clippy::too_many_lines,
        reason = "the MCAP summary's records in the order the format requires (data end, schemas, channels, statistics, indexes, offsets, footer)."
    )]
    fn finish_inner(&mut self) -> Result<W, RecordingError> {
        self.check()?;
        self.end_chunk()?;
        let Some(sink) = self.sink.as_mut() else {
            return Err(self.finished());
        };
        let s = &mut self.scratch;
        s.clear();
        let data_crc = sink.crc.clone().finalize();
        let at = s.begin(op::DATA_END);
        s.u32(data_crc);
        s.end(at);

        let summary_start = sink.pos + s.len() as u64;
        let summary_local = s.len();
        let mut groups: Vec<(u8, u64, u64)> = Vec::new();
        let mut group = |s: &mut Vec<u8>, opcode: u8, from: usize| {
            if s.len() > from {
                let start = summary_start + (from - summary_local) as u64;
                groups.push((opcode, start, (s.len() - from) as u64));
            }
        };

        let from = s.len();
        for kind in Kind::ALL {
            put_schema(s, kind);
        }
        group(s, op::SCHEMA, from);

        let from = s.len();
        for kind in Kind::ALL {
            put_channel(s, kind);
        }
        group(s, op::CHANNEL, from);

        let from = s.len();
        let at = s.begin(op::STATISTICS);
        s.u64(self.message_counts.iter().sum());
        s.u16(N_TOPICS as u16); // schemas
        s.u32(N_TOPICS as u32); // channels
        s.u32(self.attachment_indexes.len() as u32);
        s.u32(1); // metadata records
        s.u32(self.chunk_indexes.len() as u32);
        let (first, last) = self.times.unwrap_or((0, 0));
        s.u64(first);
        s.u64(last);
        let used: Vec<(u16, u64)> = Kind::ALL
            .into_iter()
            .map(|k| (k.channel_id(), self.message_counts[k.index()]))
            .filter(|&(_, n)| n > 0)
            .collect();
        s.u32((used.len() * 10) as u32);
        for (id, n) in used {
            s.u16(id);
            s.u64(n);
        }
        s.end(at);
        group(s, op::STATISTICS, from);

        let from = s.len();
        for c in &self.chunk_indexes {
            let at = s.begin(op::CHUNK_INDEX);
            s.u64(c.start_time);
            s.u64(c.end_time);
            s.u64(c.offset);
            s.u64(c.length);
            s.u32((c.message_index_offsets.len() * 10) as u32);
            for &(id, offset) in &c.message_index_offsets {
                s.u16(id);
                s.u64(offset);
            }
            s.u64(c.message_index_length);
            s.string("zstd");
            s.u64(c.compressed_size);
            s.u64(c.uncompressed_size);
            s.end(at);
        }
        group(s, op::CHUNK_INDEX, from);

        let from = s.len();
        for index in &self.attachment_indexes {
            s.extend_from_slice(index);
        }
        group(s, op::ATTACHMENT_INDEX, from);

        let from = s.len();
        let at = s.begin(op::METADATA_INDEX);
        s.u64(self.metadata_index.0);
        s.u64(self.metadata_index.1);
        s.string(METADATA_NAME);
        s.end(at);
        group(s, op::METADATA_INDEX, from);

        let summary_offset_start = summary_start + (s.len() - summary_local) as u64;
        for (opcode, start, length) in groups {
            let at = s.begin(op::SUMMARY_OFFSET);
            s.u8(opcode);
            s.u64(start);
            s.u64(length);
            s.end(at);
        }
        s.u8(op::FOOTER);
        s.u64(8 + 8 + 4);
        s.u64(summary_start);
        s.u64(summary_offset_start);
        // The summary CRC covers the summary up to and including the footer's
        // `summary_offset_start`.
        let summary_crc = crc32fast::hash(&s[summary_local..]);
        s.u32(summary_crc);
        s.extend_from_slice(MAGIC);

        self.put_scratch("write the summary")?;
        let Some(mut sink) = self.sink.take() else {
            return Err(self.finished());
        };
        match sink.out.flush() {
            Ok(()) => Ok(sink.out),
            Err(e) => Err(self.io_error("flush", e)),
        }
    }

    /// Compresses and writes the open chunk and its message indexes (nothing when it is empty).
    fn end_chunk(&mut self) -> Result<(), RecordingError> {
        if self.chunk.is_empty() {
            return Ok(());
        }
        let Some(sink) = self.sink.as_ref() else {
            return Err(self.finished());
        };
        let offset = sink.pos;
        let (start_time, end_time) = self.chunk_times.take().unwrap_or((0, 0));
        let uncompressed_crc = crc32fast::hash(&self.chunk);
        self.compressed.clear();
        self.compressed
            .reserve(zstd::zstd_safe::compress_bound(self.chunk.len()));
        if let Err(e) = self
            .compressor
            .compress_to_buffer(&self.chunk[..], &mut self.compressed)
        {
            return Err(self.io_error("compress a chunk", e));
        }

        let s = &mut self.scratch;
        s.clear();
        let body = 8 + 8 + 8 + 4 + (4 + 4) + 8 + self.compressed.len() as u64;
        s.u8(op::CHUNK);
        s.u64(body);
        s.u64(start_time);
        s.u64(end_time);
        s.u64(self.chunk.len() as u64);
        s.u32(uncompressed_crc);
        s.string("zstd");
        s.u64(self.compressed.len() as u64);
        let length = RECORD_PREFIX as u64 + body;

        // The message indexes follow the chunk.
        let index_start = s.len();
        let mut message_index_offsets = Vec::new();
        for kind in Kind::ALL {
            let entries = &mut self.chunk_entries[kind.index()];
            if entries.is_empty() {
                continue;
            }
            let at_file = offset + length + (s.len() - index_start) as u64;
            message_index_offsets.push((kind.channel_id(), at_file));
            let at = s.begin(op::MESSAGE_INDEX);
            s.u16(kind.channel_id());
            s.u32((entries.len() * 16) as u32);
            for &(time, at_chunk) in entries.iter() {
                s.u64(time);
                s.u64(at_chunk);
            }
            s.end(at);
            entries.clear();
        }
        let message_index_length = (s.len() - index_start) as u64;

        let result = match self.sink.as_mut() {
            Some(sink) => sink
                .put(&self.scratch[..index_start])
                .and_then(|()| sink.put(&self.compressed))
                .and_then(|()| sink.put(&self.scratch[index_start..])),
            None => Ok(()),
        };
        result.map_err(|e| self.io_error("write a chunk", e))?;
        self.chunk_indexes.push(ChunkIndex {
            start_time,
            end_time,
            offset,
            length,
            message_index_offsets,
            message_index_length,
            compressed_size: self.compressed.len() as u64,
            uncompressed_size: self.chunk.len() as u64,
        });
        self.chunk.clear();
        Ok(())
    }

    fn put_scratch(&mut self, action: &'static str) -> Result<(), RecordingError> {
        let result = match self.sink.as_mut() {
            Some(sink) => sink.put(&self.scratch),
            None => return Err(self.finished()),
        };
        result.map_err(|e| self.io_error(action, e))
    }

    fn check(&self) -> Result<(), RecordingError> {
        match &self.failed {
            Some(first) => Err(RecordingError::Failed {
                file: self.file.clone(),
                first: first.clone(),
            }),
            None if self.sink.is_none() => Err(self.finished()),
            None => Ok(()),
        }
    }

    fn finished(&self) -> RecordingError {
        RecordingError::Failed {
            file: self.file.clone(),
            first: "the recording was finished".to_owned(),
        }
    }

    fn io_error(&mut self, action: &'static str, error: std::io::Error) -> RecordingError {
        let err = RecordingError::Io {
            file: self.file.clone(),
            action,
            error,
            hint: "check free disk space and that the file is still writable",
        };
        self.failed = Some(err.to_string());
        err
    }
}

impl<W: Write + Seek> Drop for Writer<W> {
    fn drop(&mut self) {
        if self.sink.is_some() && self.failed.is_none() {
            let _ = self.finish_inner();
        }
    }
}

fn put_schema(s: &mut Vec<u8>, kind: Kind) {
    let at = s.begin(op::SCHEMA);
    s.u16(kind.channel_id());
    s.string(kind.schema_name());
    s.string("jsonschema");
    s.string(kind.schema());
    s.end(at);
}

fn put_channel(s: &mut Vec<u8>, kind: Kind) {
    let at = s.begin(op::CHANNEL);
    s.u16(kind.channel_id());
    s.u16(kind.channel_id()); // schema id
    s.string(kind.topic());
    s.string("json");
    s.string_map(std::iter::empty());
    s.end(at);
}
