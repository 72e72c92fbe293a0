//! Allocations per cycle of the daemon's real-time loop (issue 7, item 4; the daemon's RSS and
//! CPU use come from the latency run, [`crate::latency`]).
//!
//! `tactiled`'s loop ([`tactile_daemon::rt::Rt`], the same code and settings) runs here on its own
//! thread, with the shipped model, a target and servoing enabled, fed by a driver thread over
//! real iceoryx2 services at 100 Hz with the simulator's readings; this binary's allocator
//! ([`crate::alloc`]) counts the loop thread's allocations over the measured turns. iceoryx2 0.10
//! allocates one 48-byte block per published message (`daemon/tests/no_alloc.rs` explains), so
//! the loop's own figure is the total less one per message (twist and status: two per cycle).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use anyhow::{Context, bail};
use serde::Serialize;
use tactile_core::model::Model;
use tactile_daemon::rt::{Rt, RtPorts, RtRings, RtSettings, Turn};
use tactile_daemon::shared::Cmd;
use tactile_ipc::ServiceNames;
use tactile_ipc::clock::{monotonic_ns, sleep_until_ns};

use crate::driver::Driver;
use crate::script::Script;

/// What the loop allocated.
#[derive(Debug, Clone, Serialize)]
pub struct FootprintResult {
    /// Turns counted (after calibration and settling).
    pub cycles: u64,
    /// Of those, turns that served a sample in the servoing or target-reached state.
    pub servoing_cycles: u64,
    /// Allocations on the loop thread over the counted turns.
    pub allocations: u64,
    /// Messages the loop published over them (twists and statuses).
    pub messages: u64,
    /// Allocations per cycle, all.
    pub allocations_per_cycle: f64,
    /// Allocations per cycle that are not iceoryx2's one per message.
    pub own_allocations_per_cycle: f64,
}

/// What the loop thread needs besides its services.
struct LoopSide {
    model: Model,
    settings: RtSettings,
    params: tactile_core::servo::ServoParams,
    target: tactile_core::Latent,
    /// Cycles served before counting (calibration and settling).
    warm: u64,
    /// Turns counted.
    cycles: u64,
}

impl LoopSide {
    /// The daemon's loop on this thread: set the target, enable, serve `warm` cycles, then
    /// count the allocations over `cycles` turns.
    fn run(
        self,
        names: &ServiceNames,
        stop: &AtomicBool,
        ready: &AtomicBool,
    ) -> anyhow::Result<FootprintResult> {
        let ports = RtPorts::open(names)?;
        let (rings, mut control) = RtRings::new();
        let hash = self.model.content_hash();
        let loaded = Some((Box::new(self.model), hash));
        let progress = Arc::new(AtomicU64::new(0));
        let mut rt = Rt::new(ports, self.settings, rings, progress, self.params, loaded);
        for c in [Cmd::SetTarget(self.target), Cmd::Enable(true)] {
            control
                .commands
                .push(c)
                .map_err(|_| anyhow::anyhow!("command ring full"))?;
        }
        ready.store(true, Ordering::Relaxed);
        let mut served = 0u64;
        while served < self.warm {
            if stop.load(Ordering::Relaxed) {
                bail!("the driver stopped before the loop settled");
            }
            if rt.turn()? == Turn::Cycle {
                served += 1;
            }
        }
        count(&mut rt, self.cycles, stop)
    }
}

/// The loop's allocations over `cycles` turns (or until `stop`).
fn count(rt: &mut Rt, cycles: u64, stop: &AtomicBool) -> anyhow::Result<FootprintResult> {
    let (mut turns, mut servoing) = (0u64, 0u64);
    let published = rt.published();
    crate::alloc::start_counting();
    while turns < cycles && !stop.load(Ordering::Relaxed) {
        match rt.turn() {
            Ok(Turn::Cycle) => {
                turns += 1;
                let s = rt.state();
                if s == tactile_ipc::ServoStateCode::Servoing as u32
                    || s == tactile_ipc::ServoStateCode::TargetReached as u32
                {
                    servoing += 1;
                }
            }
            Ok(Turn::Miss) => turns += 1,
            Ok(Turn::Waiting) => {}
            Err(e) => {
                crate::alloc::stop_counting();
                return Err(e.into());
            }
        }
    }
    let allocations = crate::alloc::stop_counting();
    let messages = rt.published() - published;
    let per = |n: u64| n as f64 / turns.max(1) as f64;
    Ok(FootprintResult {
        cycles: turns,
        servoing_cycles: servoing,
        allocations,
        messages,
        allocations_per_cycle: per(allocations),
        own_allocations_per_cycle: per(allocations.saturating_sub(messages)),
    })
}

/// Count the loop's allocations over `cycles` turns.
pub fn run(model_path: &std::path::Path, cycles: u64) -> anyhow::Result<FootprintResult> {
    let bytes =
        std::fs::read(model_path).with_context(|| format!("reading {}", model_path.display()))?;
    let model = Model::from_safetensors(&bytes)
        .with_context(|| format!("loading {}", model_path.display()))?;
    let script = Script::new(200, 400)?;
    let target = model.encode(&tactile_core::Reading::from_column_slice(
        &script.target_reading,
    ));
    let names = ServiceNames::unique("bench/footprint")?;
    let defaults = tactile_config::DaemonConfig::default();
    let settings = RtSettings::from_config(&defaults);
    let period = settings.period_ns;
    let calibration = u64::from(settings.calibration_samples);
    let side = LoopSide {
        model,
        params: defaults.servo.params(period as f64 * 1e-9, None),
        settings,
        target,
        warm: calibration + 200,
        cycles,
    };
    let total = side.warm + cycles + 50;
    let stop = Arc::new(AtomicBool::new(false));
    let ready = Arc::new(AtomicBool::new(false));
    let loop_thread = {
        let (names, stop, ready) = (names.clone(), Arc::clone(&stop), Arc::clone(&ready));
        std::thread::spawn(move || side.run(&names, &stop, &ready))
    };

    let mut driver = Driver::open(&names)?;
    let start = monotonic_ns();
    while !(ready.load(Ordering::Relaxed) && driver.peer_connected()) {
        if monotonic_ns() - start > 20_000_000_000 {
            stop.store(true, Ordering::Relaxed);
            bail!("the loop did not open its services within 20 s");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    driver.update_connections();
    let t0 = monotonic_ns() + period;
    let mut on = 0usize;
    for k in 0..total {
        if loop_thread.is_finished() {
            break;
        }
        let frame = if k < calibration + 20 {
            &script.off[k as usize % script.off.len()]
        } else {
            on = (on + 1) % script.on.len();
            &script.on[on]
        };
        sleep_until_ns(t0 + k * period);
        let seq = driver.publish(frame)?.seq;
        let _ = driver.answer(seq, t0 + k * period + period / 2, false)?;
        if k.is_multiple_of(128) {
            driver.update_connections();
        }
    }
    stop.store(true, Ordering::Relaxed);
    loop_thread
        .join()
        .map_err(|_| anyhow::anyhow!("the loop thread panicked"))?
}
