//! Writing and reading recordings: round trips, determinism, what the reference `mcap` crate
//! sees, truncation and damage, schema mismatches, unknown topics.

mod common;

use std::collections::BTreeMap;
use std::io::{Cursor, Seek, SeekFrom, Write};

use common::*;
use tactile_ipc::RobotState;
use tactile_recording::{Header, Record, Recording, RecordingError, Writer, topics};

fn read(bytes: &[u8]) -> Recording {
    Recording::from_bytes(bytes).expect("readable")
}

#[test]
fn every_kind_round_trips() {
    let records = stream(600);
    let counts: BTreeMap<&str, u64> = {
        let mut c = BTreeMap::new();
        for r in &records {
            *c.entry(r.topic()).or_insert(0) += 1;
        }
        c
    };
    assert_eq!(counts.len(), 6, "the stream has every topic");
    let mut w = Writer::new(Cursor::new(Vec::new()), &header()).unwrap();
    for r in &records {
        w.write(r).unwrap();
    }
    assert_eq!(w.counts(), &counts);
    let bytes = w.finish().unwrap().into_inner();

    let rec = read(&bytes);
    assert_eq!(rec.damage, None);
    assert_eq!(rec.header, header());
    assert_eq!(rec.counts(), counts);
    assert_same(&rec.records, &records);
}

#[test]
fn f64_round_trips_bit_for_bit() {
    let mut v = Values::new(99);
    let special = [
        0.1 + 0.2,
        1.0 / 3.0,
        -0.0,
        f64::MIN_POSITIVE,
        f64::MIN_POSITIVE / 3.0, // subnormal
        5e-324,
        f64::MAX,
        f64::MIN,
        f64::EPSILON,
        1e300 / 7.0,
        123_456_789.012_345_68,
        std::f64::consts::PI * 1e-7,
    ];
    let mut records = Vec::new();
    let mut expected: Vec<f64> = Vec::new();
    for i in 0..3000u64 {
        let mut values: Vec<f64> = (0..32)
            .map(|_| {
                // Arbitrary bit patterns over the whole exponent range, finite ones only.
                loop {
                    let x = f64::from_bits(v.next_u64());
                    if x.is_finite() {
                        break x;
                    }
                }
            })
            .collect();
        if (i as usize) < special.len() {
            values[0] = special[i as usize];
        }
        let mut it = values.iter().copied();
        let mut take = || it.next().unwrap();
        let r = RobotState {
            seq: i,
            timestamp_ns: i,
            joint_positions: std::array::from_fn(|_| take()),
            ee_position: std::array::from_fn(|_| take()),
            ee_rotation: std::array::from_fn(|_| take()),
            joint_velocities: std::array::from_fn(|_| take()),
            ee_twist: std::array::from_fn(|_| take()),
        };
        expected.extend(&values);
        records.push(Record::Robot(r));
    }
    let rec = read(&write(&records));
    let mut got = Vec::new();
    for r in &rec.records {
        let Record::Robot(r) = r else {
            panic!("not a robot state")
        };
        got.extend(r.joint_positions);
        got.extend(r.ee_position);
        got.extend(r.ee_rotation);
        got.extend(r.joint_velocities);
        got.extend(r.ee_twist);
    }
    assert_eq!(got.len(), expected.len());
    for (i, (a, b)) in expected.iter().zip(&got).enumerate() {
        assert_eq!(
            a.to_bits(),
            b.to_bits(),
            "value {i}: wrote {a:e}, read {b:e}"
        );
    }
}

#[test]
fn non_finite_numbers_come_back_as_nan() {
    let mut v = Values::new(3);
    let mut r = robot(&mut v, 1, 2);
    r.ee_position = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY];
    let rec = read(&write(&[Record::Robot(r)]));
    let Record::Robot(back) = &rec.records[0] else {
        panic!()
    };
    assert!(back.ee_position.iter().all(|x| x.is_nan()));
    assert_eq!(back.joint_positions, r.joint_positions);
}

#[test]
fn same_writes_give_identical_bytes() {
    let records = stream(300);
    let a = write(&records);
    let b = write(&records);
    assert_eq!(a, b, "two writers, same records");
    // And through a file.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("r.mcap");
    let mut w = Writer::create(&path, &header()).unwrap();
    for r in &records {
        w.write(r).unwrap();
    }
    w.finish().unwrap();
    assert_eq!(std::fs::read(&path).unwrap(), a, "file and memory");
    // A different header changes the bytes.
    let mut h = header();
    h.seed = Some(1);
    let mut w = Writer::new(Cursor::new(Vec::new()), &h).unwrap();
    for r in &records {
        w.write(r).unwrap();
    }
    assert_ne!(w.finish().unwrap().into_inner(), a);
}

#[test]
fn the_reference_mcap_reader_reads_it() {
    let records = stream(1200);
    let bytes = write(&records);

    // Messages, in order, with log time = publish time = the timestamp and the seq's low bits.
    let messages: Vec<mcap::Message> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(messages.len(), records.len());
    for (m, r) in messages.iter().zip(&records) {
        assert_eq!(m.channel.topic, r.topic());
        assert_eq!(m.channel.message_encoding, "json");
        let schema = m.channel.schema.as_ref().unwrap();
        assert_eq!(schema.encoding, "jsonschema");
        assert_eq!(m.log_time, r.log_time_ns());
        assert_eq!(m.publish_time, r.log_time_ns());
        let seq = match r {
            Record::Tactile(x) => x.seq,
            Record::Robot(x) => x.seq,
            Record::Twist(x) => x.seq,
            Record::Truth(x) => x.seq,
            Record::Status(x) => x.seq,
            Record::Segment(x) => u64::from(x.demo),
            Record::Cycle(x) => x.n,
            Record::Event(x) => x.n,
            Record::Keyframe(x) => x.n,
        };
        assert_eq!(m.sequence, seq as u32);
        let json: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        assert!(json.is_object());
    }

    // The summary: all schemas and channels, statistics, chunk and metadata indexes.
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let mut topics_in_summary: Vec<&str> = summary
        .channels
        .values()
        .map(|c| c.topic.as_str())
        .collect();
    topics_in_summary.sort_unstable();
    let mut all = topics::ALL.to_vec();
    all.sort_unstable();
    assert_eq!(topics_in_summary, all);
    assert_eq!(summary.schemas.len(), topics::ALL.len());
    let stats = summary.stats.as_ref().unwrap();
    assert_eq!(stats.message_count, records.len() as u64);
    assert_eq!(stats.chunk_count as usize, summary.chunk_indexes.len());
    assert_eq!(
        stats.message_start_time,
        records.iter().map(Record::log_time_ns).min().unwrap()
    );
    assert_eq!(
        stats.message_end_time,
        records.iter().map(Record::log_time_ns).max().unwrap()
    );
    assert!(
        summary.chunk_indexes.len() > 5,
        "{} chunks",
        summary.chunk_indexes.len()
    );

    // Chunks of about 256 KiB, each with message indexes that cover all its messages.
    let mut indexed = 0;
    for (i, c) in summary.chunk_indexes.iter().enumerate() {
        assert_eq!(c.compression, "zstd");
        if i + 1 < summary.chunk_indexes.len() {
            assert!(
                (256 * 1024..256 * 1024 + 4096).contains(&c.uncompressed_size),
                "chunk {i}: {} bytes",
                c.uncompressed_size
            );
        }
        let per_channel = summary.read_message_indexes(&bytes, c).unwrap();
        indexed += per_channel.values().map(Vec::len).sum::<usize>();
        let streamed = summary.stream_chunk(&bytes, c).unwrap().count();
        assert_eq!(streamed, per_channel.values().map(Vec::len).sum::<usize>());
    }
    assert_eq!(indexed, records.len());

    // The header as metadata.
    assert_eq!(summary.metadata_indexes.len(), 1);
    let meta = mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).unwrap();
    assert_eq!(meta.name, "tactile");
    let h = header();
    assert_eq!(meta.metadata["producer"], h.producer);
    assert_eq!(meta.metadata["seed"], h.seed.unwrap().to_string());
    assert_eq!(meta.metadata["config_toml"], h.config_toml);
    assert_eq!(meta.metadata["format"], tactile_recording::FORMAT);
    assert_eq!(meta.metadata["scenario"], h.extra["scenario"]);

    // Every CRC (chunks, data section, summary) checks out.
    let mut reader = mcap::sans_io::LinearReader::new_with_options(
        mcap::sans_io::LinearReaderOptions::default()
            .with_prevalidate_chunk_crcs(true)
            .with_validate_data_section_crc(true)
            .with_validate_summary_section_crc(true)
            .with_check_finishes_after_end_magic(true),
    );
    let mut rest = &bytes[..];
    let mut n = 0;
    while let Some(event) = reader.next_event() {
        match event.unwrap() {
            mcap::sans_io::LinearReadEvent::ReadRequest(need) => {
                let k = need.min(rest.len());
                reader.insert(k).copy_from_slice(&rest[..k]);
                reader.notify_read(k);
                rest = &rest[k..];
            }
            mcap::sans_io::LinearReadEvent::Record { .. } => n += 1,
        }
    }
    assert!(n > records.len());
}

/// Per chunk, from the summary: where its record starts, where it ends, where its message
/// indexes end, and the number of messages up to the end of this chunk.
fn chunks(bytes: &[u8]) -> Vec<(u64, u64, u64, usize)> {
    let summary = mcap::Summary::read(bytes)
        .expect("summary parses")
        .expect("summary present");
    let mut total = 0;
    summary
        .chunk_indexes
        .iter()
        .map(|c| {
            total += summary
                .read_message_indexes(bytes, c)
                .expect("message indexes")
                .values()
                .map(Vec::len)
                .sum::<usize>();
            let end = c.chunk_start_offset + c.chunk_length;
            (
                c.chunk_start_offset,
                end,
                end + c.message_index_length,
                total,
            )
        })
        .collect()
}

#[test]
fn a_truncated_file_keeps_every_complete_chunk() {
    let records = stream(1000);
    let bytes = write(&records);
    let chunks = chunks(&bytes);
    assert!(chunks.len() > 8, "{} chunks", chunks.len());
    let len = bytes.len() as u64;
    let data_end = chunks.last().unwrap().2;

    let mut cuts: Vec<u64> = vec![0, 1, 5, 7, 8, 9, 12, 30, 100, 500, 1000, 5000];
    for (i, &(start, end, indexes_end, _)) in chunks.iter().enumerate() {
        cuts.extend([start + 1, (start + end) / 2, end]);
        if i < 3 || i + 1 == chunks.len() {
            cuts.extend([start, start + 9, start + 40, end - 1, end + 5]);
            cuts.extend([indexes_end - 1, indexes_end]);
        }
    }
    cuts.extend([
        data_end + 1,
        data_end + 12,
        data_end + 13,
        len - 100,
        len - 9,
        len - 8,
        len - 1,
    ]);
    cuts.extend((0..len).step_by(199_999));
    cuts.sort_unstable();
    cuts.dedup();
    for cut in cuts {
        let part = &bytes[..cut as usize];
        let rec = Recording::from_bytes(part)
            .unwrap_or_else(|e| panic!("cut at {cut} of {len}: error {e}"));
        let damage = rec
            .damage
            .as_ref()
            .unwrap_or_else(|| panic!("cut at {cut}: no damage"));
        assert!(
            damage.offset <= cut,
            "cut at {cut}: damage at {}",
            damage.offset
        );
        assert!(!damage.reason.is_empty());
        // Exactly the messages of the chunks whose record is inside the cut.
        let complete = chunks
            .iter()
            .rev()
            .find(|&&(_, end, _, _)| end <= cut)
            .map_or(0, |&(_, _, _, n)| n);
        assert_eq!(rec.records.len(), complete, "cut at {cut}: {damage}");
        if let Some(last) = rec.records.last() {
            assert!(same(last, &records[complete - 1]), "cut at {cut}");
        }
        if cut >= chunks[0].0 {
            assert_eq!(rec.header, header(), "cut at {cut}: the header comes first");
        }
        if cut >= data_end + 13 {
            assert!(damage.reason.contains("summary"), "cut at {cut}: {damage}");
        }
    }
    // Uncut: everything, no damage.
    let rec = read(&bytes);
    assert_eq!(rec.damage, None);
    assert_eq!(rec.records.len(), records.len());
}

#[test]
fn a_damaged_chunk_stops_the_reading_there() {
    let records = stream(1500);
    let bytes = write(&records);
    let chunks = chunks(&bytes);
    let (start, end, indexes_end, _) = chunks[4];
    let before = chunks[3].3;

    // A byte in the middle of the compressed data; a byte of the stored CRC.
    for at in [(start + end) / 2, start + 9 + 24] {
        let mut bad = bytes.clone();
        bad[at as usize] ^= 0x5a;
        let rec = Recording::from_bytes(&bad).unwrap();
        let damage = rec.damage.expect("damage");
        assert_eq!(damage.offset, start, "flip at {at}: {damage}");
        assert_eq!(rec.records.len(), before, "flip at {at}: {damage}");
        assert_same(&rec.records, &records[..before]);
    }

    // A chunk length pointing past the end of the file.
    let mut bad = bytes.clone();
    bad[start as usize + 8] = 0x7f;
    let rec = Recording::from_bytes(&bad).unwrap();
    assert_eq!(rec.damage.unwrap().offset, start);
    assert_eq!(rec.records.len(), before);

    // A damaged message index: the messages are all there, the data-section CRC says so.
    let mut bad = bytes.clone();
    assert!(indexes_end > end);
    bad[indexes_end as usize - 3] ^= 0x01;
    let rec = Recording::from_bytes(&bad).unwrap();
    let damage = rec.damage.expect("data CRC");
    assert!(damage.reason.contains("CRC"), "{damage}");
    assert_eq!(rec.records.len(), records.len());

    // A damaged summary: the same.
    let mut bad = bytes.clone();
    let n = bad.len();
    bad[n - 60] ^= 0x01;
    let rec = Recording::from_bytes(&bad).unwrap();
    assert!(rec.damage.is_some());
    assert_eq!(rec.records.len(), records.len());
}

#[test]
fn a_file_that_is_not_mcap_is_an_error() {
    for bytes in [
        &b"[sim]\nmode = \"lockstep\"\n"[..],
        &b"\x89MCAP1\r\n and more"[..],
        &b"PK\x03\x04"[..],
    ] {
        let err = Recording::from_bytes(bytes).unwrap_err();
        assert!(matches!(err, RecordingError::NotMcap { .. }), "{err}");
        assert!(err.to_string().contains("not an MCAP file"), "{err}");
    }
    // A missing file names the path.
    let err = Recording::read(std::path::Path::new("/nonexistent/rec.mcap")).unwrap_err();
    assert!(err.to_string().contains("/nonexistent/rec.mcap"), "{err}");
    // An empty file is a recording that never got anything written.
    let rec = Recording::from_bytes(b"").unwrap();
    assert!(rec.records.is_empty());
    assert_eq!(rec.damage.unwrap().offset, 0);
}

/// An MCAP file written by the reference writer, with our header and JSON on `topic`.
fn foreign(channels: &[(&str, &str)], messages: &[(usize, Vec<u8>)], with_header: bool) -> Vec<u8> {
    let mut w = mcap::Writer::new(Cursor::new(Vec::new())).expect("writer");
    if with_header {
        let mut metadata = BTreeMap::new();
        metadata.insert("format".to_owned(), tactile_recording::FORMAT.to_owned());
        metadata.insert("producer".to_owned(), "test".to_owned());
        metadata.insert("config_toml".to_owned(), String::new());
        w.write_metadata(&mcap::records::Metadata {
            name: "tactile".to_owned(),
            metadata,
        })
        .expect("metadata");
    }
    let ids: Vec<u16> = channels
        .iter()
        .map(|(topic, encoding)| {
            let schema = w.add_schema("s", "jsonschema", b"{}").expect("schema");
            w.add_channel(schema, topic, encoding, &BTreeMap::new())
                .expect("channel")
        })
        .collect();
    for (i, (channel, data)) in messages.iter().enumerate() {
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: ids[*channel],
                sequence: i as u32,
                log_time: i as u64,
                publish_time: i as u64,
            },
            data,
        )
        .expect("message");
    }
    w.finish().expect("finish");
    w.into_inner().into_inner()
}

/// The JSON of the first message on `topic` in a recording of ours.
fn json_of(records: &[Record], topic: &str) -> serde_json::Value {
    let bytes = write(records);
    let m = mcap::MessageStream::new(&bytes)
        .expect("stream")
        .map(|m| m.expect("message"))
        .find(|m| m.channel.topic == topic)
        .expect("a message on the topic");
    serde_json::from_slice(&m.data).expect("JSON")
}

#[test]
fn a_message_that_does_not_match_its_schema_is_an_error_naming_it() {
    let records = stream(20);
    let good = json_of(&records, topics::ROBOT_STATE);
    let ok = serde_json::to_vec(&good).unwrap();
    let cases: Vec<(serde_json::Value, &str)> = vec![
        (
            {
                let mut j = good.clone();
                j["ee_position"] = serde_json::json!([1.5, 2.5]);
                j
            },
            "ee_position",
        ),
        (
            {
                let mut j = good.clone();
                j["joint_positions"][3] = serde_json::json!("x");
                j
            },
            "joint_positions[3]",
        ),
        (
            {
                let mut j = good.clone();
                // A number left out is NaN (not finite); a count left out is an error.
                j.as_object_mut().unwrap().remove("timestamp_ns");
                j
            },
            "timestamp_ns",
        ),
        (
            {
                let mut j = good.clone();
                j["wrench"] = serde_json::json!(1);
                j
            },
            "wrench",
        ),
        (
            {
                let mut j = good.clone();
                j["seq"] = serde_json::json!(-1);
                j
            },
            "seq",
        ),
    ];
    for (bad, field) in cases {
        let bytes = foreign(
            &[("/other", "json"), (topics::ROBOT_STATE, "json")],
            &[
                (1, ok.clone()),
                (0, b"{}".to_vec()),
                (1, ok.clone()),
                (1, serde_json::to_vec(&bad).unwrap()),
            ],
            true,
        );
        let err = Recording::from_bytes(&bytes).unwrap_err();
        match &err {
            RecordingError::Message {
                topic,
                index,
                topic_index,
                field: f,
                ..
            } => {
                assert_eq!(*topic, topics::ROBOT_STATE);
                assert_eq!((*index, *topic_index), (3, 2));
                assert_eq!(f, field, "{err}");
            }
            other => panic!("expected a message error, got {other}"),
        }
        let text = err.to_string();
        assert!(
            text.contains("/robot/state") && text.contains(field),
            "{text}"
        );
    }
    // The same file with the good message reads.
    let bytes = foreign(&[(topics::ROBOT_STATE, "json")], &[(0, ok.clone())], true);
    assert_eq!(read(&bytes).records.len(), 1);
    // A known topic in another encoding.
    let bytes = foreign(&[(topics::ROBOT_STATE, "cdr")], &[(0, ok)], true);
    let err = Recording::from_bytes(&bytes).unwrap_err();
    assert!(matches!(err, RecordingError::Encoding { .. }), "{err}");
}

#[test]
fn unknown_topics_are_skipped() {
    let records = stream(20);
    let tactile = serde_json::to_vec(&json_of(&records, topics::TACTILE_SAMPLE)).unwrap();
    let bytes = foreign(
        &[
            ("/future/topic", "json"),
            (topics::TACTILE_SAMPLE, "json"),
            ("/images", "cdr"),
        ],
        &[
            (0, b"{\"anything\": 1}".to_vec()),
            (1, tactile.clone()),
            (2, vec![0, 1, 2]),
            (1, tactile),
        ],
        true,
    );
    let rec = read(&bytes);
    assert_eq!(rec.damage, None);
    assert_eq!(rec.counts(), BTreeMap::from([(topics::TACTILE_SAMPLE, 2)]));
    assert_eq!(rec.header.producer, "test");
}

#[test]
fn an_mcap_file_without_our_header_is_an_error() {
    let bytes = foreign(&[("/x", "json")], &[(0, b"{}".to_vec())], false);
    let err = Recording::from_bytes(&bytes).unwrap_err();
    assert!(matches!(err, RecordingError::MissingHeader { .. }), "{err}");
}

#[test]
fn reserved_header_keys_are_refused() {
    let mut h = Header::default();
    h.extra.insert("seed".to_owned(), "1".to_owned());
    let err = Writer::new(Cursor::new(Vec::new()), &h).err().unwrap();
    assert!(
        matches!(err, RecordingError::ReservedHeaderKey { .. }),
        "{err}"
    );
}

#[test]
fn an_empty_header_and_no_records_round_trip() {
    let bytes = {
        let w = Writer::new(Cursor::new(Vec::new()), &Header::default()).unwrap();
        w.finish().unwrap().into_inner()
    };
    let rec = read(&bytes);
    assert_eq!(rec.header, Header::default());
    assert!(rec.records.is_empty());
    assert_eq!(rec.damage, None);
    assert!(mcap::Summary::read(&bytes).unwrap().is_some());
}

#[test]
fn flush_makes_everything_so_far_readable() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("live.mcap");
    let records = stream(100);
    let mut w = Writer::create(&path, &header()).unwrap();
    for r in &records[..250] {
        w.write(r).unwrap();
    }
    w.flush().unwrap();
    let live = Recording::read(&path).unwrap();
    assert_eq!(live.records.len(), 250);
    let damage = live.damage.unwrap();
    assert!(damage.reason.contains("did not finish"), "{damage}");
    for r in &records[250..] {
        w.write(r).unwrap();
    }
    drop(w); // finishes on drop
    let done = Recording::read(&path).unwrap();
    assert_eq!(done.damage, None);
    assert_same(&done.records, &records);
}

/// A writer that fails after `left` bytes.
struct Full {
    left: usize,
}

impl Write for Full {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if self.left == 0 {
            return Err(std::io::Error::other("no space left on device"));
        }
        let n = buf.len().min(self.left);
        self.left -= n;
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Seek for Full {
    fn seek(&mut self, _: SeekFrom) -> std::io::Result<u64> {
        Ok(0)
    }
}

#[test]
fn after_an_io_error_the_writer_refuses_more() {
    let records = stream(200);
    let mut w = Writer::new(Full { left: 100_000 }, &header()).unwrap();
    let err = records
        .iter()
        .find_map(|r| w.write(r).err())
        .expect("fills up");
    assert!(matches!(err, RecordingError::Io { .. }), "{err}");
    assert!(err.to_string().contains("no space left"), "{err}");
    let again = w.write(&records[0]).unwrap_err();
    assert!(matches!(again, RecordingError::Failed { .. }), "{again}");
    assert!(w.finish().is_err());
}

#[test]
fn attachments_are_read_back_and_by_the_reference_reader() {
    let mut w = Writer::new(std::io::Cursor::new(Vec::new()), &Header::default()).unwrap();
    let records = stream(300);
    for r in &records[..100] {
        w.write(r).unwrap();
    }
    let model: Vec<u8> = (0..5000u32).map(|i| (i * 7 % 251) as u8).collect();
    w.attach(
        "model-ab.safetensors",
        "application/octet-stream",
        42,
        &model,
    )
    .unwrap();
    for r in &records[100..] {
        w.write(r).unwrap();
    }
    let bytes = w.finish().unwrap().into_inner();

    let rec = Recording::from_bytes(&bytes).unwrap();
    assert!(rec.damage.is_none());
    assert_same(&rec.records, &records);
    let a = rec.attachment("model-ab.safetensors").unwrap();
    assert_eq!(
        (a.log_time, a.media_type.as_str()),
        (42, "application/octet-stream")
    );
    assert_eq!(a.data, model);

    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert_eq!(summary.attachment_indexes.len(), 1);
    let index = &summary.attachment_indexes[0];
    assert_eq!(index.name, "model-ab.safetensors");
    let read = mcap::read::attachment(&bytes, index).unwrap();
    assert_eq!(read.data.as_ref(), &model[..]);
    assert_eq!(summary.stats.as_ref().unwrap().attachment_count, 1);

    // A flipped byte inside the attachment is damage there, not a wrong model.
    let at = bytes
        .windows(model.len())
        .position(|w| w == &model[..])
        .unwrap();
    let mut bad = bytes.clone();
    bad[at + 10] ^= 1;
    let rec = Recording::from_bytes(&bad).unwrap();
    assert!(rec.attachments.is_empty());
    let damage = rec.damage.unwrap();
    assert!(damage.reason.contains("CRC"), "{damage}");
}
