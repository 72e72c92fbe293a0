//! The MCAP container, byte by byte (<https://mcap.dev/spec>): opcodes, little-endian encoding
//! helpers for the writer and a bounds-checked cursor for the reader.
//!
//! Why not the `mcap` crate's writer and reader? Its writer emits the summary's schema and
//! channel records in `HashMap` order, so two runs of the same writes give different bytes; and
//! its readers check a chunk's CRC only after they have handed out the chunk's records. The
//! container is small enough to write directly, and the `mcap` crate stays as the reference
//! reader in this crate's tests.

/// Every MCAP file starts and ends with these 8 bytes.
pub(crate) const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// Record opcodes (the spec's names).
pub(crate) mod op {
    pub const HEADER: u8 = 0x01;
    pub const FOOTER: u8 = 0x02;
    pub const SCHEMA: u8 = 0x03;
    pub const CHANNEL: u8 = 0x04;
    pub const MESSAGE: u8 = 0x05;
    pub const CHUNK: u8 = 0x06;
    pub const MESSAGE_INDEX: u8 = 0x07;
    pub const CHUNK_INDEX: u8 = 0x08;
    pub const ATTACHMENT: u8 = 0x09;
    pub const ATTACHMENT_INDEX: u8 = 0x0A;
    pub const STATISTICS: u8 = 0x0B;
    pub const METADATA: u8 = 0x0C;
    pub const METADATA_INDEX: u8 = 0x0D;
    pub const SUMMARY_OFFSET: u8 = 0x0E;
    pub const DATA_END: u8 = 0x0F;
}

/// The spec's name of a record type.
pub(crate) fn op_name(opcode: u8) -> &'static str {
    match opcode {
        op::HEADER => "header",
        op::FOOTER => "footer",
        op::SCHEMA => "schema",
        op::CHANNEL => "channel",
        op::MESSAGE => "message",
        op::CHUNK => "chunk",
        op::MESSAGE_INDEX => "message index",
        op::CHUNK_INDEX => "chunk index",
        op::ATTACHMENT => "attachment",
        op::ATTACHMENT_INDEX => "attachment index",
        op::STATISTICS => "statistics",
        op::METADATA => "metadata",
        op::METADATA_INDEX => "metadata index",
        op::SUMMARY_OFFSET => "summary offset",
        op::DATA_END => "data end",
        _ => "unknown",
    }
}

/// Opcode (1 byte) and length (8 bytes) in front of every record.
pub(crate) const RECORD_PREFIX: usize = 9;

/// Fixed part of a message record's body: channel id, sequence, log time, publish time.
pub(crate) const MESSAGE_HEADER: usize = 2 + 4 + 8 + 8;

/// Little-endian appends to a byte buffer.
pub(crate) trait Put {
    fn u8(&mut self, v: u8);
    fn u16(&mut self, v: u16);
    fn u32(&mut self, v: u32);
    fn u64(&mut self, v: u64);
    /// A `uint32` length-prefixed UTF-8 string.
    fn string(&mut self, s: &str);
    /// A `uint32` byte-length-prefixed map of strings (keys in the map's order).
    fn string_map<'a>(&mut self, entries: impl Iterator<Item = (&'a str, &'a str)> + Clone);
    /// The opcode and a placeholder length; returns where the length goes for [`Put::end`].
    fn begin(&mut self, opcode: u8) -> usize;
    /// Patches the length of the record begun at `at`.
    fn end(&mut self, at: usize);
}

impl Put for Vec<u8> {
    fn u8(&mut self, v: u8) {
        self.push(v);
    }
    fn u16(&mut self, v: u16) {
        self.extend_from_slice(&v.to_le_bytes());
    }
    fn u32(&mut self, v: u32) {
        self.extend_from_slice(&v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.extend_from_slice(&v.to_le_bytes());
    }
    fn string(&mut self, s: &str) {
        self.u32(len32(s.len()));
        self.extend_from_slice(s.as_bytes());
    }
    fn string_map<'a>(&mut self, entries: impl Iterator<Item = (&'a str, &'a str)> + Clone) {
        let bytes: usize = entries.clone().map(|(k, v)| 8 + k.len() + v.len()).sum();
        self.u32(len32(bytes));
        for (k, v) in entries {
            self.string(k);
            self.string(v);
        }
    }
    fn begin(&mut self, opcode: u8) -> usize {
        self.push(opcode);
        let at = self.len();
        self.u64(0);
        at
    }
    fn end(&mut self, at: usize) {
        let len = (self.len() - at - 8) as u64;
        self[at..at + 8].copy_from_slice(&len.to_le_bytes());
    }
}

/// A length as the `uint32` MCAP stores; longer strings than 4 GiB cannot occur here (the
/// writer's strings are topic names, schemas and the header), so saturate rather than fail.
pub(crate) fn len32(n: usize) -> u32 {
    u32::try_from(n).unwrap_or(u32::MAX)
}

/// A bounds-checked little-endian reader over one record's body. Every method fails with a short
/// reason instead of panicking, whatever the bytes.
pub(crate) struct Cursor<'a> {
    buf: &'a [u8],
    pos: usize,
}

/// Why a record's body does not parse.
pub(crate) type Short = &'static str;

impl<'a> Cursor<'a> {
    pub(crate) fn new(buf: &'a [u8]) -> Self {
        Self { buf, pos: 0 }
    }

    pub(crate) fn bytes(&mut self, n: usize) -> Result<&'a [u8], Short> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.buf.len())
            .ok_or("a field runs past the end of its record")?;
        let b = &self.buf[self.pos..end];
        self.pos = end;
        Ok(b)
    }

    fn array<const N: usize>(&mut self) -> Result<[u8; N], Short> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.bytes(N)?);
        Ok(a)
    }

    pub(crate) fn u16(&mut self) -> Result<u16, Short> {
        self.array().map(u16::from_le_bytes)
    }

    pub(crate) fn u32(&mut self) -> Result<u32, Short> {
        self.array().map(u32::from_le_bytes)
    }

    pub(crate) fn u64(&mut self) -> Result<u64, Short> {
        self.array().map(u64::from_le_bytes)
    }

    /// A `uint32` length-prefixed string.
    pub(crate) fn string(&mut self) -> Result<&'a str, Short> {
        let n = self.u32()? as usize;
        std::str::from_utf8(self.bytes(n)?).map_err(|_| "a string is not UTF-8")
    }

    /// A `uint32` length-prefixed byte array.
    pub(crate) fn prefixed(&mut self) -> Result<&'a [u8], Short> {
        let n = self.u32()? as usize;
        self.bytes(n)
    }

    /// A `uint32` byte-length-prefixed map of strings.
    pub(crate) fn string_map(&mut self) -> Result<Vec<(&'a str, &'a str)>, Short> {
        let mut inner = Cursor::new(self.prefixed()?);
        let mut entries = Vec::new();
        while inner.pos < inner.buf.len() {
            let k = inner.string()?;
            let v = inner.string()?;
            if entries.iter().any(|(seen, _)| *seen == k) {
                return Err("a map has the same key twice");
            }
            entries.push((k, v));
        }
        Ok(entries)
    }

    /// Everything not read yet.
    pub(crate) fn rest(&mut self) -> &'a [u8] {
        let r = &self.buf[self.pos.min(self.buf.len())..];
        self.pos = self.buf.len();
        r
    }
}

/// One record found in a byte range: its opcode and body.
pub(crate) struct RawRecord<'a> {
    pub opcode: u8,
    pub body: &'a [u8],
}

/// The record starting at `offset` in `buf`, or why there is none (the buffer ends inside it).
pub(crate) fn record_at(buf: &[u8], offset: usize) -> Result<RawRecord<'_>, String> {
    let left = buf.len().saturating_sub(offset);
    if left < RECORD_PREFIX {
        return Err(format!(
            "the data ends {left} bytes into a record's 9-byte opcode and length"
        ));
    }
    let opcode = buf[offset];
    let mut len_bytes = [0u8; 8];
    len_bytes.copy_from_slice(&buf[offset + 1..offset + RECORD_PREFIX]);
    let len = u64::from_le_bytes(len_bytes);
    let available = (left - RECORD_PREFIX) as u64;
    if len > available {
        return Err(format!(
            "a {} record (opcode {opcode:#04x}) claims {len} bytes but only {available} follow",
            op_name(opcode)
        ));
    }
    let start = offset + RECORD_PREFIX;
    // `len <= available`, which is a usize.
    let end = start + len as usize;
    Ok(RawRecord {
        opcode,
        body: &buf[start..end],
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cursor_never_reads_past_the_end() {
        let mut c = Cursor::new(&[1, 0, 0]);
        assert_eq!(c.u16(), Ok(1));
        assert!(c.u16().is_err());
        let mut c = Cursor::new(&[0xff, 0xff, 0xff, 0xff, 1]);
        assert!(c.string().is_err());
        let mut c = Cursor::new(&[]);
        assert!(c.u64().is_err());
        assert!(c.string_map().is_err());
    }

    #[test]
    fn record_at_refuses_lengths_past_the_end() {
        let mut buf = vec![op::DATA_END];
        buf.extend_from_slice(&u64::MAX.to_le_bytes());
        assert!(record_at(&buf, 0).is_err());
        assert!(record_at(&buf, 3).is_err());
        assert!(record_at(&buf, 100).is_err());
        let mut ok = Vec::new();
        let at = ok.begin(op::DATA_END);
        ok.u32(7);
        ok.end(at);
        let r = record_at(&ok, 0).unwrap();
        assert_eq!((r.opcode, r.body), (op::DATA_END, &[7u8, 0, 0, 0][..]));
    }
}
