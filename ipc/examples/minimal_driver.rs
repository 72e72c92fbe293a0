//! A minimal driver for `tactiled`, on this crate alone: what a driver for a real tactile sensor
//! and arm publishes and receives, and the rules it keeps itself (`ipc/README.md`, "What a
//! driver must keep"; `docs/HARDWARE.md`). Its "hardware" is a stand-in: a sensor whose 19
//! electrodes read a steady 3000 counts with a little noise (a finger off contact), and an arm
//! whose end effector integrates the velocity commands it accepts. Replace `Hardware` with the
//! real sensor and arm and the rest stays.
//!
//! Every 10 ms (`TACTILE_RATE_HZ`): measure, publish the robot state and then the tactile sample
//! (both stamped with `CLOCK_MONOTONIC` when measured, sequence numbers counting up by one),
//! notify the sample's event, and take the newest twist command. The arm moves only on a
//! command that is fresh (the watchdog: none for 2 periods stops it), finite, of no other
//! protocol version (`_reserved` 0) and within the arm's own speed limits; steps in velocity
//! are ramped, a stop never is.
//!
//! ```sh
//! cargo run -p tactile-ipc --example minimal_driver -- --prefix tactile --seconds 10
//! ```
//! It prints what it did when it ends (after `--seconds`, or on Ctrl-C / SIGTERM).

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use tactile_ipc::clock::{monotonic_ns, sleep_until_ns};
use tactile_ipc::services::{self, Access::OpenOrCreate};
use tactile_ipc::{
    N_ELECTRODES, N_JOINTS, RobotState, ServiceNames, TACTILE_RATE_HZ, TactileSample, TwistCommand,
};

/// The arm's own limits, whatever the daemon asks (the simulator's defaults).
const MAX_LINEAR_SPEED: f64 = 0.05;
const MAX_ANGULAR_SPEED: f64 = 1.0;
const MAX_LINEAR_ACCEL: f64 = 2.0;
const MAX_ANGULAR_ACCEL: f64 = 50.0;
/// Periods without a fresh command before the arm stops.
const WATCHDOG_PERIODS: u64 = 2;

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::Relaxed);
}

/// The stand-in for the real sensor and arm.
struct Hardware {
    noise: u64,
    position: [f64; 3],
    /// Row-major rotation of the end effector in the base frame.
    rotation: [f64; 9],
    /// The velocity the arm executes (base frame), after the limits.
    twist: [f64; 6],
}

impl Hardware {
    fn read_counts(&mut self) -> [u16; N_ELECTRODES] {
        std::array::from_fn(|_| {
            // A small LCG: ±2 counts of noise.
            self.noise = self.noise.wrapping_mul(6364136223846793005).wrapping_add(1);
            3000 + ((self.noise >> 33) % 5) as u16 - 2
        })
    }

    /// Move by the executed twist for `dt` seconds.
    fn step(&mut self, dt: f64) {
        for (p, v) in self.position.iter_mut().zip(&self.twist[..3]) {
            *p += v * dt;
        }
        // R <- exp([w dt]x) R, to first order, then re-orthonormalised (Gram-Schmidt on rows).
        let w = [self.twist[3] * dt, self.twist[4] * dt, self.twist[5] * dt];
        let r = self.rotation;
        let mut n = [0.0; 9];
        for col in 0..3 {
            let c = [r[col], r[3 + col], r[6 + col]];
            let d = [
                w[1] * c[2] - w[2] * c[1],
                w[2] * c[0] - w[0] * c[2],
                w[0] * c[1] - w[1] * c[0],
            ];
            for row in 0..3 {
                n[3 * row + col] = c[row] + d[row];
            }
        }
        self.rotation = orthonormal(n);
    }
}

fn orthonormal(m: [f64; 9]) -> [f64; 9] {
    let row = |i: usize| [m[3 * i], m[3 * i + 1], m[3 * i + 2]];
    let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let unit = |a: [f64; 3]| {
        let n = dot(a, a).sqrt();
        [a[0] / n, a[1] / n, a[2] / n]
    };
    let x = unit(row(0));
    let y0 = row(1);
    let k = dot(x, y0);
    let y = unit([y0[0] - k * x[0], y0[1] - k * x[1], y0[2] - k * x[2]]);
    let z = [
        x[1] * y[2] - x[2] * y[1],
        x[2] * y[0] - x[0] * y[2],
        x[0] * y[1] - x[1] * y[0],
    ];
    [x[0], x[1], x[2], y[0], y[1], y[2], z[0], z[1], z[2]]
}

fn norm3(v: &[f64]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// What the driver did, printed at the end.
#[derive(Debug, Default)]
struct Tally {
    samples: u64,
    commands: u64,
    refused: u64,
    watchdog_stops: u64,
}

/// Take `cmd` if the arm may execute it: finite, this protocol version, within the speed limits;
/// then ramp towards it within the acceleration limits (a stop at once).
fn accept(hw: &mut Hardware, cmd: &TwistCommand, dt: f64) -> bool {
    let t = &cmd.twist;
    if cmd._reserved != 0
        || !t.iter().all(|v| v.is_finite())
        || norm3(&t[..3]) > MAX_LINEAR_SPEED
        || norm3(&t[3..]) > MAX_ANGULAR_SPEED
    {
        return false;
    }
    if t.iter().all(|v| *v == 0.0) {
        hw.twist = [0.0; 6];
        return true;
    }
    for (range, max) in [
        (0..3, MAX_LINEAR_ACCEL * dt),
        (3..6, MAX_ANGULAR_ACCEL * dt),
    ] {
        let d: Vec<f64> = range.clone().map(|i| t[i] - hw.twist[i]).collect();
        let n = norm3(&d);
        let s = if n > max { max / n } else { 1.0 };
        for (i, di) in range.zip(d) {
            hw.twist[i] += di * s;
        }
    }
    true
}

fn args() -> Result<(String, Option<f64>), String> {
    let mut prefix = "tactile".to_owned();
    let mut seconds = None;
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        match a.as_str() {
            "--prefix" => prefix = it.next().ok_or("--prefix needs a value")?,
            "--seconds" => {
                let v = it.next().ok_or("--seconds needs a value")?;
                seconds = Some(v.parse().map_err(|e| format!("--seconds {v:?}: {e}"))?);
            }
            other => return Err(format!("unknown argument {other:?}; see the doc comment")),
        }
    }
    Ok((prefix, seconds))
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let (prefix, seconds) = args()?;
    // SAFETY: the handler only stores to an atomic.
    unsafe {
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
    }
    let names = ServiceNames::new(&prefix)?;
    let node = services::node()?;
    // The driver's ends: one publisher of samples and of states, the samples' notifier, and a
    // subscriber of the commands.
    let samples = services::publisher::<TactileSample>(&node, &names, OpenOrCreate)?;
    let wake = services::notifier(&node, &names, services::Event::TactileWake, OpenOrCreate)?;
    let states = services::publisher::<RobotState>(&node, &names, OpenOrCreate)?;
    let twists = services::subscriber::<TwistCommand>(&node, &names, OpenOrCreate)?;

    let mut hw = Hardware {
        noise: 1,
        position: [0.5, 0.0, 0.3],
        // The finger along the base x axis, pad down.
        rotation: [1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0],
        twist: [0.0; 6],
    };
    let period_ns = 1_000_000_000 / u64::from(TACTILE_RATE_HZ);
    let dt = period_ns as f64 * 1e-9;
    let start = monotonic_ns();
    let end = seconds.map(|s| start + (s * 1e9) as u64);
    let mut tally = Tally::default();
    let mut last_fresh = start;
    // The watchdog has stopped the arm and no acceptable command came since.
    let mut held = true;
    let mut slot = 0u64;
    let mut last_stamp: Option<u64> = None;
    for k in 0u64.. {
        if STOP.load(Ordering::Relaxed) || end.is_some_and(|e| monotonic_ns() >= e) {
            break;
        }
        sleep_until_ns(start + slot * period_ns);
        let late = monotonic_ns().saturating_sub(start + slot * period_ns);
        if late > period_ns / 2 {
            // Woken more than half a period late (a loaded machine): skip the slots missed, so
            // that two samples are never closer than half a period (the daemon refuses those).
            slot = (monotonic_ns() - start) / period_ns + 1;
            sleep_until_ns(start + slot * period_ns);
        }
        slot += 1;
        hw.step(dt);
        // Never two samples closer than half a period (the daemon refuses those as a burst):
        // a sample stamped late (the process preempted after waking) delays the next one.
        if let Some(last) = last_stamp {
            sleep_until_ns(last + period_ns / 2 + 1);
        }
        // Measure, then publish: the state first, then the sample, both stamped now.
        let now = monotonic_ns();
        states.send_copy(RobotState {
            seq: k,
            timestamp_ns: now,
            joint_positions: [0.0; N_JOINTS],
            ee_position: hw.position,
            ee_rotation: hw.rotation,
            joint_velocities: [0.0; N_JOINTS],
            ee_twist: hw.twist,
        })?;
        let stamp = monotonic_ns();
        last_stamp = Some(stamp);
        samples.send_copy(TactileSample {
            seq: k,
            timestamp_ns: stamp,
            counts: hw.read_counts(),
            _reserved: 0,
        })?;
        wake.notify()?;
        tally.samples += 1;
        // The newest command (older ones are history).
        let mut newest = None;
        while let Some(c) = twists.receive()? {
            newest = Some(*c);
        }
        if let Some(c) = newest {
            tally.commands += 1;
            if accept(&mut hw, &c, dt) {
                last_fresh = monotonic_ns();
                held = false;
            } else {
                tally.refused += 1;
            }
        }
        // The watchdog: no acceptable command for two periods stops the arm (before the first
        // command it is held still anyway).
        if !held && monotonic_ns().saturating_sub(last_fresh) > WATCHDOG_PERIODS * period_ns {
            hw.twist = [0.0; 6];
            held = true;
            tally.watchdog_stops += 1;
            eprintln!(
                "minimal_driver: no fresh command for {WATCHDOG_PERIODS} periods: arm stopped"
            );
        }
        if k % 128 == 0 {
            // New subscribers (a daemon that started after the driver) are connected here.
            use iceoryx2::port::update_connections::UpdateConnections;
            let _ = samples.update_connections();
            let _ = states.update_connections();
        }
    }
    std::thread::sleep(Duration::from_millis(1));
    println!(
        "minimal_driver: {} samples published, {} commands received, {} refused, {} watchdog stops",
        tally.samples, tally.commands, tally.refused, tally.watchdog_stops
    );
    Ok(())
}
