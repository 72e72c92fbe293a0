//! The benchmark's control thread: requests to the daemon and its status, beside the driver.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use hdrhistogram::Histogram;
use tactile_client::{Client, StatusReader};
use tactile_ipc::{ControlKind, ServiceNames, ServoStateCode};

use crate::stats;

/// What the control thread reports.
pub(crate) enum Control {
    /// Target set and servoing enabled.
    Enabled,
    /// The daemon's status at the end: deadline misses, and the step's compute times (ns) of
    /// every status while servoing.
    Final(u64, u64, Box<Histogram<u64>>),
}

pub(crate) fn control_thread(
    names: ServiceNames,
    target: [f64; tactile_ipc::N_ELECTRODES],
    done: Arc<AtomicBool>,
    tx: mpsc::Sender<anyhow::Result<Control>>,
) {
    let result = (|| -> anyhow::Result<()> {
        let start = Instant::now();
        let status = loop {
            match StatusReader::connect(&names, false) {
                Ok(s) => break s,
                Err(_) if start.elapsed() < Duration::from_secs(20) => {
                    std::thread::sleep(Duration::from_millis(20))
                }
                Err(e) => return Err(e).context("tactiled's status"),
            }
        };
        // Calibrated: the daemon leaves Idle/Calibrating once its offsets are estimated.
        let calibrating = tactile_ipc::ServoReason::Calibrating as u32;
        loop {
            if let Some(s) = status.latest()?
                && s.reason != calibrating
            {
                break;
            }
            if start.elapsed() > Duration::from_secs(30) {
                bail!("tactiled did not finish calibrating within 30 s");
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let client =
            Client::connect(&names, Duration::from_secs(5)).context("tactiled's control")?;
        let mut req = client.new_request(ControlKind::SetTargetReading);
        req.reading = target;
        client.request(req).context("setting the target")?;
        client
            .request(client.new_request(ControlKind::Enable))
            .context("enabling")?;
        let _ = tx.send(Ok(Control::Enabled));
        let mut compute = Box::new(stats::histogram());
        let mut misses = 0;
        let mut cycles = 0;
        let servoing = ServoStateCode::Servoing as u32;
        while !done.load(Ordering::Relaxed) {
            status.drain(|s| {
                misses = s.deadline_misses;
                cycles = s.cycles;
                if s.state == servoing && s.compute_ns > 0 {
                    stats::record(&mut compute, s.compute_ns);
                }
            })?;
            std::thread::sleep(Duration::from_millis(2));
        }
        status.drain(|s| {
            misses = s.deadline_misses;
            cycles = s.cycles;
        })?;
        let _ = tx.send(Ok(Control::Final(misses, cycles, compute)));
        Ok(())
    })();
    if let Err(e) = result {
        let _ = tx.send(Err(e));
    }
}
