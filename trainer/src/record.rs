//! `tactile-train record`: the live streams of a driver (or `tactile-sim run`) into a recording.
//!
//! Subscribes to tactile samples, robot state, twist commands and (when a simulator offers it)
//! ground truth, and writes every message it receives, in arrival order, to an MCAP file of the
//! `recording` format. Nothing received is lost: the subscribers' buffers hold a second of
//! messages, the loop drains them every millisecond, the file is flushed (a chunk closed) every
//! second so a crash loses at most that second, and a signal or the duration ends the file
//! properly. Sequence gaps (messages the driver sent but this process never saw) are counted and
//! reported per stream.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use tactile_ipc::{GroundTruth, RobotState, ServiceNames, TactileSample, TwistCommand};
use tactile_recording::{Header, Record, Writer};

/// What a recording session received.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RecordReport {
    /// Messages written per topic.
    pub counts: BTreeMap<&'static str, u64>,
    /// Messages missing from each stream's sequence numbers.
    pub gaps: BTreeMap<&'static str, u64>,
}

struct Gap(Option<u64>, u64);

impl Gap {
    fn see(&mut self, seq: u64) {
        if let Some(last) = self.0
            && seq > last + 1
        {
            self.1 += seq - last - 1;
        }
        self.0 = Some(seq);
    }
}

/// Record under `names` into `out` until `stop` is set or `duration` has passed.
pub fn record(
    names: &ServiceNames,
    out: &Path,
    header: &Header,
    duration: Option<Duration>,
    stop: &AtomicBool,
) -> anyhow::Result<RecordReport> {
    let node = tactile_ipc::services::node()?;
    // The buffers are those of the services (opened with the project's settings); a second of
    // the fastest stream fits.
    use tactile_ipc::services::{self, Access::OpenOrCreate};
    let tactile = services::subscriber::<TactileSample>(&node, names, OpenOrCreate)?;
    let robot = services::subscriber::<RobotState>(&node, names, OpenOrCreate)?;
    let twist = services::subscriber::<TwistCommand>(&node, names, OpenOrCreate)?;
    let truth = services::subscriber::<GroundTruth>(&node, names, OpenOrCreate)?;
    let mut writer = Writer::create(out, header)?;
    // From here every message is kept: what a driver sent before is not (a subscriber gets no
    // history), so the demonstrations should start after this line.
    eprintln!(
        "tactile-train record: recording to {} (the streams of prefix {}); start the \
         demonstrations now",
        out.display(),
        names.prefix()
    );
    let start = Instant::now();
    let mut last_flush = Instant::now();
    let mut gaps = [Gap(None, 0), Gap(None, 0), Gap(None, 0), Gap(None, 0)];
    loop {
        let mut got = false;
        while let Some(s) = tactile.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
            gaps[0].see(s.seq);
            writer.write(&Record::Tactile(*s))?;
            got = true;
        }
        while let Some(s) = robot.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
            gaps[1].see(s.seq);
            writer.write(&Record::Robot(*s))?;
            got = true;
        }
        while let Some(s) = twist.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
            gaps[2].see(s.seq);
            writer.write(&Record::Twist(*s))?;
            got = true;
        }
        while let Some(s) = truth.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
            gaps[3].see(s.seq);
            writer.write(&Record::Truth(*s))?;
            got = true;
        }
        if last_flush.elapsed() >= Duration::from_secs(1) {
            writer.flush()?;
            last_flush = Instant::now();
        }
        let done = stop.load(Ordering::Relaxed) || duration.is_some_and(|d| start.elapsed() >= d);
        if done {
            break;
        }
        if !got {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    let counts = writer.counts().clone();
    writer.finish()?;
    let topics = [
        tactile_recording::topics::TACTILE_SAMPLE,
        tactile_recording::topics::ROBOT_STATE,
        tactile_recording::topics::ROBOT_TWIST,
        tactile_recording::topics::GROUND_TRUTH,
    ];
    let gaps = topics
        .iter()
        .zip(gaps.iter())
        .map(|(t, g)| (*t, g.1))
        .collect();
    Ok(RecordReport { counts, gaps })
}
