//! What the benchmark's driver publishes: real simulated BioTac readings, first off contact (the
//! daemon calibrates its offsets on them), then in contact along a closed path around the target
//! contact, so the servo runs its whole step every cycle on readings that change.

use std::f64::consts::TAU;

use tactile_config::SimConfig;
use tactile_hil_sim::world::World;
use tactile_ipc::{N_ELECTRODES, RobotState};

/// One published reading with the arm state that goes with it.
#[derive(Debug, Clone, Copy)]
pub struct Frame {
    /// Raw electrode counts.
    pub counts: [u16; N_ELECTRODES],
    /// The arm state at that pose (`R_e` orthonormal, as the driver measures it).
    pub robot: RobotState,
}

/// The readings of a benchmark run.
#[derive(Debug, Clone)]
pub struct Script {
    /// Off contact, at the arm's initial pose.
    pub off: Vec<Frame>,
    /// In contact, around the target contact and back to where it started.
    pub on: Vec<Frame>,
    /// The noise-free tared reading of the target contact (for `SetTargetReading`).
    pub target_reading: [f64; N_ELECTRODES],
}

/// Skin location of the target contact (the same as the simulator's criterion bench).
const TARGET: (f64, f64) = (-0.006, 0.3);
/// Normal force of every contact (N).
const FORCE: f64 = 2.0;

impl Script {
    /// `off` readings off contact and `on` in contact, from the default simulated BioTac.
    pub fn new(off: usize, on: usize) -> anyhow::Result<Self> {
        let cfg = SimConfig::default();
        let mut w = World::new(&cfg)?;
        w.reset();
        let frame = |w: &mut World| Frame {
            counts: w.sample(0).0.counts,
            robot: w.peek_robot_state(0),
        };
        let off: Vec<Frame> = (0..off).map(|_| frame(&mut w)).collect();
        w.place_contact(TARGET.0, TARGET.1, FORCE)?;
        let target_reading = w.clean_tared();
        let mut frames = Vec::with_capacity(on);
        for k in 0..on {
            let a = TAU * k as f64 / on.max(1) as f64;
            w.place_contact(TARGET.0 + 0.002 * a.cos(), TARGET.1 + 0.15 * a.sin(), FORCE)?;
            frames.push(frame(&mut w));
        }
        Ok(Self {
            off,
            on: frames,
            target_reading,
        })
    }
}
