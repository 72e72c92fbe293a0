//! Errors that say what went wrong, where (file, byte offset, topic, message, field) and what to
//! do about it.

/// Why a recording could not be written or read.
///
/// Damage from truncation or corruption is *not* an error: [`crate::Recording`] returns the
/// records before the damage and a [`crate::Damage`]. These errors are for files that cannot be
/// read as a tactile recording at all, or that disagree with this crate's schemas.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// The operating system refused a read, write or flush.
    #[error("{file}: cannot {action}: {error}; {hint}")]
    Io {
        /// The file (or `<output>` / `<bytes>` when there is no path).
        file: String,
        /// What was being done ("create the file", "write", ...).
        action: &'static str,
        /// The operating system's error.
        error: std::io::Error,
        /// What to check.
        hint: &'static str,
    },

    /// The file does not start with the MCAP magic bytes.
    #[error(
        "{file}: not an MCAP file (it starts with {found}, an MCAP file starts with \
         89 4d 43 41 50 30 0d 0a); pass a recording written by tactile-recording"
    )]
    NotMcap {
        /// The file.
        file: String,
        /// Its first bytes, in hex.
        found: String,
    },

    /// A complete MCAP file without the `tactile` metadata record.
    #[error(
        "{file}: an MCAP file, but not a tactile recording: it has no metadata record named \
         \"tactile\"; pass a recording written by tactile-recording"
    )]
    MissingHeader {
        /// The file.
        file: String,
    },

    /// The `tactile` metadata record lacks a key or has a value that does not parse.
    #[error(
        "{file}: metadata \"tactile\", key {key:?}: {reason}; the file was not written by tactile-recording, or was edited"
    )]
    InvalidHeader {
        /// The file.
        file: String,
        /// The metadata key.
        key: String,
        /// What is wrong with it.
        reason: String,
    },

    /// The recording was written in a format version this reader does not know.
    #[error(
        "{file}: recording format {found:?}, this reader reads {expected}; read it with the \
         version of tactile-recording that wrote it (metadata \"tactile\", key \"producer\")"
    )]
    UnsupportedFormat {
        /// The file.
        file: String,
        /// The format the file declares.
        found: String,
        /// The formats this crate reads.
        expected: String,
    },

    /// [`crate::Header::extra`] uses a key the header itself stores.
    #[error(
        "header extra key {key:?} is reserved (producer, seed, config_toml and format are \
         stored under their own names); rename the extra key"
    )]
    ReservedHeaderKey {
        /// The key.
        key: String,
    },

    /// A message refers to a channel that no channel record defined before it.
    #[error(
        "{file}: message {index} (at byte {offset}) refers to channel {channel_id}, which no \
         channel record defined before it; the file is malformed (not written by \
         tactile-recording)"
    )]
    UnknownChannel {
        /// The file.
        file: String,
        /// 0-based index of the message among all messages of the file.
        index: u64,
        /// Byte offset of the record that holds the message (its chunk, if chunked).
        offset: u64,
        /// The channel id.
        channel_id: u16,
    },

    /// A known topic whose messages are not JSON.
    #[error(
        "{file}: topic {topic} has message encoding {encoding:?} (schema {schema:?}), this \
         reader needs \"json\"; the file was not written by tactile-recording, or was \
         converted"
    )]
    Encoding {
        /// The file.
        file: String,
        /// The topic.
        topic: &'static str,
        /// The channel's message encoding.
        encoding: String,
        /// The channel's schema name (empty when none).
        schema: String,
    },

    /// A message on a known topic whose JSON does not match this crate's schema for the topic.
    #[error(
        "{file}: topic {topic}, message {index} of the file ({topic_index} on the topic, chunk \
         at byte {offset}), field `{field}`: {reason}; the file was written with a different \
         schema for {topic} (another version of tactile-recording?)"
    )]
    Message {
        /// The file.
        file: String,
        /// The topic.
        topic: &'static str,
        /// 0-based index of the message among all messages of the file.
        index: u64,
        /// 0-based index of the message among the messages on its topic.
        topic_index: u64,
        /// Byte offset of the record that holds the message (its chunk, if chunked).
        offset: u64,
        /// Path of the field in the JSON object (`counts[3]`, `.` for the object itself).
        field: String,
        /// What is wrong with it.
        reason: String,
    },

    /// A chunk compressed with something other than zstd (or nothing).
    #[error(
        "{file}: chunk at byte {offset} is compressed with {compression:?}, this reader \
         supports zstd and uncompressed chunks; recompress the file with `mcap compress \
         --compression zstd`"
    )]
    UnsupportedCompression {
        /// The file.
        file: String,
        /// Byte offset of the chunk record.
        offset: u64,
        /// The chunk's compression.
        compression: String,
    },

    /// A message could not be encoded as JSON (not expected to happen: every field has a JSON
    /// form).
    #[error("topic {topic}: cannot encode the message as JSON: {reason}")]
    Encode {
        /// The topic.
        topic: &'static str,
        /// serde_json's reason.
        reason: String,
    },

    /// The writer failed earlier (an I/O error); the file is incomplete and the writer refuses
    /// to go on, so that no file has a hole in the middle.
    #[error(
        "{file}: the recording writer failed earlier ({first}) and accepts no more writes; \
         what reached the file is readable up to the last complete chunk"
    )]
    Failed {
        /// The file.
        file: String,
        /// The first error.
        first: String,
    },
}
