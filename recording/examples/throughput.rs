//! How long writing and reading a simulator-sized recording takes, and how big it is.
//!
//! ```sh
//! cargo run --release -p tactile-recording --example throughput [-- PERIODS]
//! ```
//!
//! One period is 10 ms of the simulator: one tactile sample, three robot states, one twist
//! command and one ground truth; a demonstration segment ends every 1250 periods. The default,
//! 70,000 periods, is the simulator's demonstration set: 70,000 tactile samples, 210,000 robot
//! states, 70,000 twists and 70,000 ground truths. Values follow smooth trajectories with noise
//! in the last digits, as real full-precision floats do.

use std::error::Error;
use std::time::Instant;

use tactile_ipc::{GroundTruth, RobotState, TactileSample, TwistCommand};
use tactile_recording::{DemoSegment, Header, Motion, Record, Recording, Writer};

struct Noise(u64);

impl Noise {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    }
}

fn records(periods: u64) -> Vec<Record> {
    let mut n = Noise(0x2545_f491_4f6c_dd1d);
    let mut out = Vec::with_capacity(periods as usize * 6 + 64);
    let mut demo_start = 0;
    for i in 0..periods {
        let t = i * 10_000_000;
        for k in 0..3u64 {
            let tr = (t + k * 3_333_333) as f64 * 1e-9;
            let wave =
                |j: usize, n: &mut Noise| (tr * 0.7 + j as f64).sin() * 0.4 + n.next() * 1e-6;
            out.push(Record::Robot(RobotState {
                seq: i * 3 + k,
                timestamp_ns: t + k * 3_333_333,
                joint_positions: std::array::from_fn(|j| wave(j, &mut n)),
                ee_position: std::array::from_fn(|j| 0.5 + wave(j + 7, &mut n) * 0.1),
                ee_rotation: std::array::from_fn(|j| wave(j + 10, &mut n)),
                joint_velocities: std::array::from_fn(|j| wave(j + 19, &mut n) * 0.05),
                ee_twist: std::array::from_fn(|j| wave(j + 26, &mut n) * 0.01),
            }));
        }
        let ts = t as f64 * 1e-9;
        out.push(Record::Tactile(TactileSample {
            seq: i,
            timestamp_ns: t,
            counts: std::array::from_fn(|j| {
                (2000.0 + (ts + j as f64).sin() * 800.0 + n.next() * 20.0) as u16
            }),
            _reserved: 0,
        }));
        out.push(Record::Twist(TwistCommand {
            seq: i,
            timestamp_ns: t + 150_000,
            sample_seq: i,
            sample_timestamp_ns: t,
            twist: std::array::from_fn(|j| (ts * 1.3 + j as f64).cos() * 0.01 + n.next() * 1e-7),
            state: 1,
            _reserved: 0,
        }));
        out.push(Record::Truth(GroundTruth {
            seq: i,
            timestamp_ns: t,
            sample_seq: i,
            in_contact: u32::from(i % 1250 > 100),
            contact_regions: 1,
            contact_point: std::array::from_fn(|j| (ts + j as f64).sin() * 0.005 + n.next() * 1e-8),
            contact_normal: std::array::from_fn(|j| (ts * 0.5 + j as f64).cos() + n.next() * 1e-6),
            normal_force: 1.5 + ts.sin() + n.next() * 1e-3,
            penetration: 0.0005 + n.next() * 1e-5,
        }));
        if i % 1250 == 1249 {
            let demo = (i / 1250) as u32;
            out.push(Record::Segment(DemoSegment {
                demo,
                motion: if demo < 28 {
                    Motion::Rotation
                } else {
                    Motion::Translation
                },
                sub_part: demo % 7,
                repetition: demo % 4,
                start_ns: demo_start,
                end_ns: t,
                contact_samples: 1100,
            }));
            demo_start = t + 1;
        }
    }
    out
}

fn main() -> Result<(), Box<dyn Error>> {
    let periods: u64 = match std::env::args().nth(1) {
        Some(a) => a.parse()?,
        None => 70_000,
    };
    let records = records(periods);
    let dir = std::env::temp_dir().join(format!(
        "tactile-recording-throughput-{}",
        std::process::id()
    ));
    std::fs::create_dir_all(&dir)?;
    let path = dir.join("throughput.mcap");
    let header = Header {
        producer: "tactile-recording throughput example".into(),
        seed: Some(1),
        config_toml: String::new(),
        extra: Default::default(),
    };

    let t = Instant::now();
    let mut w = Writer::create(&path, &header)?;
    for r in &records {
        w.write(r)?;
    }
    let counts = w.counts().clone();
    w.finish()?;
    let write_s = t.elapsed().as_secs_f64();
    let size = std::fs::metadata(&path)?.len();

    let t = Instant::now();
    let rec = Recording::read(&path)?;
    let read_s = t.elapsed().as_secs_f64();
    std::fs::remove_dir_all(&dir)?;
    if rec.records.len() != records.len() || rec.damage.is_some() || rec.counts() != counts {
        return Err(format!(
            "read back {} of {} records",
            rec.records.len(),
            records.len()
        )
        .into());
    }

    let n = records.len() as f64;
    println!("records: {} {counts:?}", records.len());
    println!("write:   {write_s:.3} s ({:.0} records/s)", n / write_s);
    println!("read:    {read_s:.3} s ({:.0} records/s)", n / read_s);
    println!(
        "file:    {size} bytes ({:.1} MiB, {:.0} bytes/record)",
        size as f64 / (1024.0 * 1024.0),
        size as f64 / n
    );
    Ok(())
}
