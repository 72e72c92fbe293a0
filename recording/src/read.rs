//! Reading a recording: a linear pass over the data section, one chunk at a time, each chunk
//! checked against its CRC before any of its records is used.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use crate::container::op;
use crate::container::{Cursor, MAGIC, RECORD_PREFIX, record_at};
use crate::json::{self, Kind};
use crate::{FORMATS_READ, Header, METADATA_NAME, RESERVED_KEYS, Record, RecordingError};

/// A chunk claiming more than this uncompressed is taken as a damaged header (this crate writes
/// 256 KiB chunks; other writers use a few MiB).
const MAX_CHUNK: u64 = 1 << 30;

/// Everything readable in a recording file.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    /// The `tactile` metadata (default when the file is damaged before it).
    pub header: Header,
    /// Every record on a known topic, in file order (which is write order).
    pub records: Vec<Record>,
    /// The attachments, in file order (intact ones only: each is checked against its CRC).
    pub attachments: Vec<Attachment>,
    /// Where and why the file stops being readable; `None` for a complete, intact file.
    pub damage: Option<Damage>,
}

/// A file attached to a recording ([`crate::Writer::attach`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Attachment {
    /// Its name (the flight recorder's models: [`crate::model_attachment_name`]).
    pub name: String,
    /// Its media type.
    pub media_type: String,
    /// Its log time (ns).
    pub log_time: u64,
    /// Its bytes.
    pub data: Vec<u8>,
}

impl Recording {
    /// The attachment named `name`, if the file has one.
    pub fn attachment(&self, name: &str) -> Option<&Attachment> {
        self.attachments.iter().find(|a| a.name == name)
    }
}

/// Where a truncated or corrupt file stops being readable. The records of
/// [`Recording::records`] are the complete ones before this point; a damaged chunk is dropped
/// whole.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Damage {
    /// Byte offset of the first record that could not be read (or of the end of the file).
    pub offset: u64,
    /// What is wrong there.
    pub reason: String,
}

impl std::fmt::Display for Damage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "damaged from byte {}: {}", self.offset, self.reason)
    }
}

impl Recording {
    /// Reads the recording at `path` (see [`Recording::from_bytes`]). The file is read into
    /// memory whole (the simulator's demonstration set is about 85 MiB).
    pub fn read(path: &Path) -> Result<Recording, RecordingError> {
        let file = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|error| RecordingError::Io {
            file: file.clone(),
            action: "read the file",
            error,
            hint: "check the path and the file's permissions",
        })?;
        Parser::new(file)?.parse(&bytes)
    }

    /// Reads a recording held in memory.
    ///
    /// Truncation and damaged chunks are not errors (see [`Recording::damage`]); a file that is
    /// not MCAP, is not a tactile recording, or has a message that does not match its topic's
    /// schema is.
    pub fn from_bytes(bytes: &[u8]) -> Result<Recording, RecordingError> {
        Parser::new("<bytes>".to_owned())?.parse(bytes)
    }

    /// Records per topic (topics without records are absent).
    pub fn counts(&self) -> BTreeMap<&'static str, u64> {
        let mut counts = BTreeMap::new();
        for r in &self.records {
            *counts.entry(r.topic()).or_insert(0) += 1;
        }
        counts
    }
}

/// Why reading stopped early.
enum Stop {
    /// The bytes are damaged or cut short here: keep what came before.
    Damage(String),
    /// The file is readable but not what this crate can read.
    Error(RecordingError),
}

impl From<RecordingError> for Stop {
    fn from(e: RecordingError) -> Self {
        Stop::Error(e)
    }
}

fn damaged(reason: impl Into<String>) -> Stop {
    Stop::Damage(reason.into())
}

struct Channel {
    kind: Option<Kind>,
    encoding: String,
    schema_id: u16,
}

struct Parser {
    file: String,
    header: Option<Header>,
    records: Vec<Record>,
    attachments: Vec<Attachment>,
    schemas: HashMap<u16, String>,
    channels: HashMap<u16, Channel>,
    /// Messages seen so far, on any topic.
    messages: u64,
    /// Messages seen so far per known topic.
    topic_messages: [u64; Kind::ALL.len()],
    decompressor: zstd::bulk::Decompressor<'static>,
    chunk_buf: Vec<u8>,
}

impl Parser {
    fn new(file: String) -> Result<Self, RecordingError> {
        let decompressor = zstd::bulk::Decompressor::new().map_err(|error| RecordingError::Io {
            file: file.clone(),
            action: "set up zstd decompression",
            error,
            hint: "the machine may be out of memory",
        })?;
        Ok(Self {
            file,
            header: None,
            records: Vec::new(),
            attachments: Vec::new(),
            schemas: HashMap::new(),
            channels: HashMap::new(),
            messages: 0,
            topic_messages: [0; Kind::ALL.len()],
            decompressor,
            chunk_buf: Vec::new(),
        })
    }

    fn parse(mut self, bytes: &[u8]) -> Result<Recording, RecordingError> {
        let damage = match self.walk(bytes) {
            Ok(()) => None,
            Err((offset, Stop::Damage(reason))) => Some(Damage {
                offset: offset as u64,
                reason,
            }),
            Err((_, Stop::Error(e))) => return Err(e),
        };
        let header = match self.header {
            Some(h) => h,
            None if damage.is_some() => Header::default(),
            None => return Err(RecordingError::MissingHeader { file: self.file }),
        };
        Ok(Recording {
            header,
            records: self.records,
            attachments: self.attachments,
            damage,
        })
    }

    /// Reads the data section; on damage, returns where it starts.
    fn walk(&mut self, bytes: &[u8]) -> Result<(), (usize, Stop)> {
        if bytes.len() < MAGIC.len() {
            if MAGIC.starts_with(bytes) {
                return Err((
                    bytes.len(),
                    damaged(format!(
                        "the file ends after {} bytes, inside the 8-byte MCAP magic: nothing \
                         was recorded",
                        bytes.len()
                    )),
                ));
            }
            return Err((0, Stop::Error(self.not_mcap(bytes))));
        }
        if bytes[..MAGIC.len()] != MAGIC[..] {
            return Err((0, Stop::Error(self.not_mcap(bytes))));
        }
        let mut pos = MAGIC.len();
        loop {
            if pos == bytes.len() {
                return Err((
                    pos,
                    damaged(
                        "the file ends here, without a data-end record: the writer did not \
                         finish (it may still be running, or was killed); the records before \
                         its last complete chunk were read",
                    ),
                ));
            }
            let rec = record_at(bytes, pos)
                .map_err(|e| (pos, damaged(format!("the file is cut short: {e}"))))?;
            let at = pos as u64;
            let step = match rec.opcode {
                op::METADATA => self.metadata(rec.body),
                op::SCHEMA => self.schema(rec.body),
                op::CHANNEL => self.channel(rec.body),
                op::MESSAGE => self.message(rec.body, at),
                op::CHUNK => self.chunk(rec.body, at),
                op::ATTACHMENT => self.attachment(rec.body),
                op::DATA_END => {
                    let end = pos + RECORD_PREFIX + rec.body.len();
                    return self.data_end(bytes, pos, rec.body).and_then(|()| {
                        check_summary(bytes, end).map_err(|reason| (end, damaged(reason)))
                    });
                }
                // The header, message indexes, attachments and anything newer: not needed.
                _ => Ok(()),
            };
            step.map_err(|stop| (pos, stop))?;
            pos += RECORD_PREFIX + rec.body.len();
        }
    }

    fn not_mcap(&self, bytes: &[u8]) -> RecordingError {
        let found = bytes
            .iter()
            .take(8)
            .map(|b| format!("{b:02x}"))
            .collect::<Vec<_>>()
            .join(" ");
        RecordingError::NotMcap {
            file: self.file.clone(),
            found,
        }
    }

    fn attachment(&mut self, body: &[u8]) -> Result<(), Stop> {
        let mut c = Cursor::new(body);
        let parsed = (|| -> Result<Attachment, &'static str> {
            let log_time = c.u64()?;
            let _create_time = c.u64()?;
            let name = c.string()?.to_owned();
            let media_type = c.string()?.to_owned();
            let len = c.u64()?;
            let data = c.bytes(usize::try_from(len).map_err(|_| "an attachment is too long")?)?;
            let crc = c.u32()?;
            let covered = &body[..body.len() - 4];
            if crc != 0 && crc != crc32fast::hash(covered) {
                return Err("an attachment's CRC does not match its bytes");
            }
            Ok(Attachment {
                name,
                media_type,
                log_time,
                data: data.to_vec(),
            })
        })();
        match parsed {
            Ok(a) => {
                self.attachments.push(a);
                Ok(())
            }
            Err(why) => Err(damaged(format!("attachment record: {why}"))),
        }
    }

    fn metadata(&mut self, body: &[u8]) -> Result<(), Stop> {
        let mut c = Cursor::new(body);
        let parsed = c.string().and_then(|name| Ok((name, c.string_map()?)));
        let (name, entries) =
            parsed.map_err(|e| damaged(format!("a metadata record does not parse: {e}")))?;
        if name != METADATA_NAME || self.header.is_some() {
            return Ok(());
        }
        let get = |key: &str| entries.iter().find(|(k, _)| *k == key).map(|(_, v)| *v);
        let invalid = |key: &str, reason: &str| RecordingError::InvalidHeader {
            file: self.file.clone(),
            key: key.to_owned(),
            reason: reason.to_owned(),
        };
        let format = get("format").ok_or_else(|| invalid("format", "missing"))?;
        if !FORMATS_READ.contains(&format) {
            return Err(Stop::Error(RecordingError::UnsupportedFormat {
                file: self.file.clone(),
                found: format.to_owned(),
                expected: FORMATS_READ.join(", "),
            }));
        }
        let producer = get("producer").ok_or_else(|| invalid("producer", "missing"))?;
        let config_toml = get("config_toml").ok_or_else(|| invalid("config_toml", "missing"))?;
        let seed = match get("seed") {
            None => None,
            Some(text) => Some(text.parse::<u64>().map_err(|_| {
                invalid(
                    "seed",
                    &format!("{text:?} is not an unsigned 64-bit integer in decimal"),
                )
            })?),
        };
        let extra = entries
            .iter()
            .filter(|(k, _)| !RESERVED_KEYS.contains(k))
            .map(|(k, v)| ((*k).to_owned(), (*v).to_owned()))
            .collect();
        self.header = Some(Header {
            producer: producer.to_owned(),
            seed,
            config_toml: config_toml.to_owned(),
            extra,
        });
        Ok(())
    }

    fn schema(&mut self, body: &[u8]) -> Result<(), Stop> {
        let mut c = Cursor::new(body);
        let parsed = (|| {
            let id = c.u16()?;
            let name = c.string()?;
            let _encoding = c.string()?;
            let _data = c.prefixed()?;
            Ok::<_, &str>((id, name))
        })();
        let (id, name) =
            parsed.map_err(|e| damaged(format!("a schema record does not parse: {e}")))?;
        self.schemas.insert(id, name.to_owned());
        Ok(())
    }

    fn channel(&mut self, body: &[u8]) -> Result<(), Stop> {
        let mut c = Cursor::new(body);
        let parsed = (|| {
            let id = c.u16()?;
            let schema_id = c.u16()?;
            let topic = c.string()?;
            let encoding = c.string()?;
            let _metadata = c.string_map()?;
            Ok::<_, &str>((id, schema_id, topic, encoding))
        })();
        let (id, schema_id, topic, encoding) =
            parsed.map_err(|e| damaged(format!("a channel record does not parse: {e}")))?;
        self.channels.insert(
            id,
            Channel {
                kind: Kind::from_topic(topic),
                encoding: encoding.to_owned(),
                schema_id,
            },
        );
        Ok(())
    }

    /// One message; `at` is the offset of the record that holds it (its chunk, if chunked).
    fn message(&mut self, body: &[u8], at: u64) -> Result<(), Stop> {
        let index = self.messages;
        self.messages += 1;
        let mut c = Cursor::new(body);
        let channel_id = c
            .u16()
            .and_then(|id| c.bytes(4 + 8 + 8).map(|_| id))
            .map_err(|e| damaged(format!("a message record does not parse: {e}")))?;
        let data = c.rest();
        let Some(channel) = self.channels.get(&channel_id) else {
            return Err(Stop::Error(RecordingError::UnknownChannel {
                file: self.file.clone(),
                index,
                offset: at,
                channel_id,
            }));
        };
        // Topics this version does not know are skipped.
        let Some(kind) = channel.kind else {
            return Ok(());
        };
        if channel.encoding != "json" {
            return Err(Stop::Error(RecordingError::Encoding {
                file: self.file.clone(),
                topic: kind.topic(),
                encoding: channel.encoding.clone(),
                schema: self
                    .schemas
                    .get(&channel.schema_id)
                    .cloned()
                    .unwrap_or_default(),
            }));
        }
        let topic_index = self.topic_messages[kind.index()];
        self.topic_messages[kind.index()] += 1;
        match json::decode(kind, data) {
            Ok(record) => {
                self.records.push(record);
                Ok(())
            }
            Err(e) => Err(Stop::Error(RecordingError::Message {
                file: self.file.clone(),
                topic: kind.topic(),
                index,
                topic_index,
                offset: at,
                field: e.field,
                reason: e.reason,
            })),
        }
    }

    /// One chunk, all or nothing: on damage the chunk's records are dropped.
    fn chunk(&mut self, body: &[u8], at: u64) -> Result<(), Stop> {
        let records = self.records.len();
        let messages = self.messages;
        let topic_messages = self.topic_messages;
        let mut buf = std::mem::take(&mut self.chunk_buf);
        let result = self.chunk_records(body, at, &mut buf);
        self.chunk_buf = buf;
        if result.is_err() {
            self.records.truncate(records);
            self.messages = messages;
            self.topic_messages = topic_messages;
        }
        result
    }

    fn chunk_records(&mut self, body: &[u8], at: u64, buf: &mut Vec<u8>) -> Result<(), Stop> {
        let mut c = Cursor::new(body);
        let parsed = (|| {
            let _start_time = c.u64()?;
            let _end_time = c.u64()?;
            let uncompressed_size = c.u64()?;
            let crc = c.u32()?;
            let compression = c.string()?;
            let compressed_size = c.u64()?;
            let size = usize::try_from(compressed_size).map_err(|_| "chunk is too large")?;
            let data = c.bytes(size)?;
            Ok::<_, &str>((uncompressed_size, crc, compression, data))
        })();
        let (uncompressed_size, crc, compression, data) =
            parsed.map_err(|e| damaged(format!("the chunk's header does not parse: {e}")))?;
        let records: &[u8] = match compression {
            "" => data,
            "zstd" => {
                if uncompressed_size > MAX_CHUNK {
                    return Err(damaged(format!(
                        "the chunk's header claims {uncompressed_size} bytes uncompressed, more \
                         than any writer makes: the header is damaged"
                    )));
                }
                buf.clear();
                // `uncompressed_size <= MAX_CHUNK` fits a usize.
                buf.reserve_exact(uncompressed_size as usize);
                self.decompressor
                    .decompress_to_buffer(data, buf)
                    .map_err(|e| {
                        damaged(format!("the chunk's zstd data does not decompress: {e}"))
                    })?;
                buf
            }
            other => {
                return Err(Stop::Error(RecordingError::UnsupportedCompression {
                    file: self.file.clone(),
                    offset: at,
                    compression: other.to_owned(),
                }));
            }
        };
        if records.len() as u64 != uncompressed_size {
            return Err(damaged(format!(
                "the chunk holds {} bytes of records, its header says {uncompressed_size}",
                records.len()
            )));
        }
        if crc != 0 {
            let computed = crc32fast::hash(records);
            if computed != crc {
                return Err(damaged(format!(
                    "the chunk's CRC does not match (stored {crc:08x}, computed \
                     {computed:08x}): its bytes are damaged"
                )));
            }
        }
        let mut pos = 0;
        while pos < records.len() {
            let rec = record_at(records, pos).map_err(|e| {
                damaged(format!("record at byte {pos} of the chunk's contents: {e}"))
            })?;
            match rec.opcode {
                op::SCHEMA => self.schema(rec.body)?,
                op::CHANNEL => self.channel(rec.body)?,
                op::MESSAGE => self.message(rec.body, at)?,
                _ => {}
            }
            pos += RECORD_PREFIX + rec.body.len();
        }
        Ok(())
    }

    /// The data-end record at `pos`: checks the data section's CRC.
    fn data_end(&self, bytes: &[u8], pos: usize, body: &[u8]) -> Result<(), (usize, Stop)> {
        let crc = Cursor::new(body).u32().map_err(|e| {
            (
                pos,
                damaged(format!("the data-end record does not parse: {e}")),
            )
        })?;
        if crc != 0 {
            let computed = crc32fast::hash(&bytes[..pos]);
            if computed != crc {
                return Err((
                    pos,
                    damaged(format!(
                        "the data section's CRC does not match (stored {crc:08x}, computed \
                         {computed:08x}): a byte outside the messages (an index, the header) is \
                         damaged; every chunk passed its own CRC, so all records were read"
                    )),
                ));
            }
        }
        Ok(())
    }
}

/// Checks that the summary, footer and end magic follow the data section (which ends at
/// `end`), and the summary's CRC; returns the reason when not.
fn check_summary(bytes: &[u8], end: usize) -> Result<(), String> {
    const FOOTER_RECORD: usize = RECORD_PREFIX + 8 + 8 + 4;
    let cut = "every record was read, but the summary after them is missing or cut short, and \
               indexed readers (Foxglove, Python's mcap) need it; `mcap recover` rewrites the \
               file with one";
    let Some(footer_at) = bytes.len().checked_sub(FOOTER_RECORD + MAGIC.len()) else {
        return Err(cut.to_owned());
    };
    if footer_at < end || !bytes.ends_with(MAGIC) {
        return Err(cut.to_owned());
    }
    let footer = record_at(bytes, footer_at).map_err(|_| cut.to_owned())?;
    if footer.opcode != op::FOOTER || footer.body.len() != 20 {
        return Err(cut.to_owned());
    }
    let mut c = Cursor::new(footer.body);
    let (summary_start, crc) = match (c.u64(), c.u64(), c.u32()) {
        (Ok(start), Ok(_), Ok(crc)) => (start, crc),
        _ => return Err(cut.to_owned()),
    };
    if summary_start == 0 || crc == 0 {
        return Ok(());
    }
    let covered = usize::try_from(summary_start)
        .ok()
        .filter(|&s| s >= end && s <= footer_at)
        .map(|s| &bytes[s..footer_at + FOOTER_RECORD - 4]);
    match covered {
        Some(covered) if crc32fast::hash(covered) == crc => Ok(()),
        _ => Err(
            "every record was read, but the summary after them is damaged (its CRC does \
                  not match); `mcap recover` rewrites the file with a fresh one"
                .to_owned(),
        ),
    }
}
