//! Streams for the tests: every topic, values that are not round numbers.

#![allow(dead_code)]

use std::collections::BTreeMap;

use tactile_ipc::{GroundTruth, RobotState, ServoStatus, TactileSample, TwistCommand};
use tactile_recording::{DemoSegment, Header, Motion, Record};

/// A small deterministic generator of awkward f64 values.
pub struct Values(u64);

impl Values {
    pub fn new(seed: u64) -> Self {
        Self(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1)
    }

    pub fn next_u64(&mut self) -> u64 {
        // xorshift64*
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }

    /// A value in about ±1 with all 52 mantissa bits in use.
    pub fn f(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }

    pub fn arr<const N: usize>(&mut self) -> [f64; N] {
        std::array::from_fn(|_| self.f())
    }
}

pub fn header() -> Header {
    let mut extra = BTreeMap::new();
    extra.insert(
        "scenario".to_owned(),
        "drawer handle, \"quoted\" ünïcode".to_owned(),
    );
    extra.insert("demos".to_owned(), "56".to_owned());
    Header {
        producer: "tactile-recording tests 0.1.0".to_owned(),
        seed: Some(u64::MAX - 12),
        config_toml: "[sim]\nmode = \"lockstep\"\nrate = 1e3\n".to_owned(),
        extra,
    }
}

pub fn tactile(v: &mut Values, seq: u64, t: u64) -> TactileSample {
    TactileSample {
        seq,
        timestamp_ns: t,
        counts: std::array::from_fn(|_| (v.next_u64() % 4096) as u16),
        _reserved: 0,
    }
}

pub fn robot(v: &mut Values, seq: u64, t: u64) -> RobotState {
    RobotState {
        seq,
        timestamp_ns: t,
        joint_positions: v.arr(),
        ee_position: v.arr(),
        ee_rotation: v.arr(),
        joint_velocities: v.arr(),
        ee_twist: v.arr(),
    }
}

pub fn twist(v: &mut Values, seq: u64, t: u64) -> TwistCommand {
    TwistCommand {
        seq,
        timestamp_ns: t + 1_234,
        sample_seq: seq,
        sample_timestamp_ns: t,
        twist: v.arr(),
        state: (seq % 5) as u32,
        _reserved: 0,
    }
}

pub fn truth(v: &mut Values, seq: u64, t: u64) -> GroundTruth {
    GroundTruth {
        seq,
        timestamp_ns: t,
        sample_seq: seq,
        in_contact: u32::from(!seq.is_multiple_of(3)),
        contact_regions: (seq % 3) as u32,
        contact_point: v.arr(),
        contact_normal: v.arr(),
        normal_force: v.f().abs() * 3.0,
        penetration: v.f().abs() * 1e-3,
    }
}

pub fn status(v: &mut Values, seq: u64, t: u64) -> ServoStatus {
    ServoStatus {
        seq,
        timestamp_ns: t + 5_000,
        sample_seq: seq,
        state: (seq % 5) as u32,
        reason: (seq % 2) as u32,
        latent: v.arr(),
        target: v.arr(),
        latent_error: if seq.is_multiple_of(2) {
            f64::NAN
        } else {
            v.f().abs()
        },
        pressure: v.f().abs() * 500.0,
        twist: v.arr(),
        has_target: (seq % 2) as u8,
        enabled: 1,
        electrode_fault: 0,
        _reserved: 0,
        failed_electrodes: 0,
        cycles: seq * 3,
        deadline_misses: seq / 100,
        rejected_samples: seq / 1000,
        state_changes: seq / 10,
        compute_ns: 40_000 + seq % 977,
        latency_ns: 90_000 + seq % 1013,
        model_hash: std::array::from_fn(|i| (i as u8).wrapping_mul(37).wrapping_add(seq as u8)),
    }
}

pub fn segment(demo: u32, start_ns: u64, end_ns: u64) -> DemoSegment {
    DemoSegment {
        demo,
        motion: if demo.is_multiple_of(2) {
            Motion::Rotation
        } else {
            Motion::Translation
        },
        sub_part: demo % 8,
        repetition: demo % 4,
        start_ns,
        end_ns,
        contact_samples: 400 + u64::from(demo),
    }
}

/// A simulator-like stream of `samples` tactile periods (10 ms each): per period one tactile
/// sample, three robot states, one twist, one ground truth, a status every tenth period and a
/// segment every 250th. Status records carry NaN `latent_error` on even seqs.
pub fn stream(samples: u64) -> Vec<Record> {
    let mut v = Values::new(7);
    let mut out = Vec::new();
    let t0 = 1_700_000_000_123_456_789u64;
    let mut robot_seq = 1000;
    let mut demo_start = t0;
    for i in 0..samples {
        let t = t0 + i * 10_000_000;
        for k in 0..3 {
            out.push(Record::Robot(robot(&mut v, robot_seq, t + k * 3_333_333)));
            robot_seq += 1;
        }
        out.push(Record::Tactile(tactile(&mut v, i, t)));
        out.push(Record::Twist(twist(&mut v, i, t)));
        out.push(Record::Truth(truth(&mut v, i, t)));
        if i % 10 == 9 {
            out.push(Record::Status(status(&mut v, i / 10, t)));
        }
        if i % 250 == 249 {
            out.push(Record::Segment(segment((i / 250) as u32, demo_start, t)));
            demo_start = t + 1;
        }
    }
    out
}

/// Records equal, with NaN equal to NaN (`PartialEq` on f64 says otherwise).
pub fn same(a: &Record, b: &Record) -> bool {
    format!("{a:?}") == format!("{b:?}")
}

pub fn assert_same(a: &[Record], b: &[Record]) {
    assert_eq!(a.len(), b.len(), "record counts differ");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(same(x, y), "record {i} differs:\n{x:?}\n{y:?}");
    }
}

/// Writes `records` to memory.
pub fn write(records: &[Record]) -> Vec<u8> {
    let mut w = tactile_recording::Writer::new(std::io::Cursor::new(Vec::new()), &header())
        .expect("writer");
    for r in records {
        w.write(r).expect("write");
    }
    w.finish().expect("finish").into_inner()
}
