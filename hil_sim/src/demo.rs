//! The demonstrator: the paper's "human moving the arm in gravity compensation", scripted.
//!
//! The set follows the paper's protocol: rotation about the finger's x axis in 7 sub-parts of 3
//! demonstrations each, then translation (swiping along x) in 7 sub-parts of 4, making and breaking
//! contact between demonstrations. A rotation sub-part holds one station along the finger and
//! rolls across the pad; a translation sub-part holds one roll angle and swipes along the finger;
//! the 7 stations (and 7 roll angles) spread the demonstrations over the whole pad.
//!
//! Each demonstration: move through free space to above its first contact location, approach,
//! sweep back and forth between two ends while pressing, release, lift. What a human varies, the
//! script varies too, drawn from a seeded generator per demonstration (so demonstration `i` is the
//! same whether it runs in a set or alone): the pressing force (1 to 3 N mean, with a slow +-20 %
//! swell), the speed of each sweep (+-40 %), the ends of each sweep (+-10 % of the range), a slow
//! wobble across the sweep direction, where along the handle the finger presses, and the length of
//! each phase. Sweeps follow minimum-jerk profiles, as human reaching does.
//!
//! The script gives a desired finger pose over time; the arm tracks it through the same
//! damped-least-squares controller as a commanded twist (feed-forward of the pose's rate plus a
//! pose-error feedback), so what is recorded is what the arm really did.

use nalgebra::Isometry3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tactile_config::SkinGeometry;

use crate::arm::{Twist, pose_error};
use crate::world::{SimError, World};

/// Sub-parts per motion type.
pub const SUB_PARTS: u32 = 7;
/// Demonstrations per rotation sub-part.
pub const ROTATION_REPETITIONS: u32 = 3;
/// Demonstrations per translation sub-part.
pub const TRANSLATION_REPETITIONS: u32 = 4;
/// Demonstrations in the set.
pub const N_DEMOS: u32 = SUB_PARTS * (ROTATION_REPETITIONS + TRANSLATION_REPETITIONS);
/// Mean sweeping time per demonstration at scale 1 (s); with the contact during approach and
/// release, 49 of them give about the paper's 55,000 in-contact samples at 100 Hz.
pub const CONTACT_SECONDS: f64 = 9.4;
/// Height above the handle where approaches start and releases end (m).
pub const HOVER: f64 = 0.012;
/// Pose-error feedback gain of the tracking (1/s).
pub const TRACKING_GAIN: f64 = 20.0;

/// The paper's two motion types.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Motion {
    /// Rolling about the finger's x axis.
    Rotation,
    /// Swiping along the finger's x axis.
    Translation,
}

impl Motion {
    /// Lower-case name.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Rotation => "rotation",
            Self::Translation => "translation",
        }
    }
}

/// Which demonstration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DemoId {
    /// Index over the whole set, 0-based.
    pub index: u32,
    /// Motion type.
    pub motion: Motion,
    /// Sub-part, 0..7.
    pub sub_part: u32,
    /// Repetition within the sub-part.
    pub repetition: u32,
}

impl DemoId {
    /// Demonstration `index` of the set (rotation sub-parts first), or `None` past the end.
    pub fn nth(index: u32) -> Option<Self> {
        let rot = SUB_PARTS * ROTATION_REPETITIONS;
        if index < rot {
            Some(Self {
                index,
                motion: Motion::Rotation,
                sub_part: index / ROTATION_REPETITIONS,
                repetition: index % ROTATION_REPETITIONS,
            })
        } else if index < N_DEMOS {
            let k = index - rot;
            Some(Self {
                index,
                motion: Motion::Translation,
                sub_part: k / TRANSLATION_REPETITIONS,
                repetition: k % TRANSLATION_REPETITIONS,
            })
        } else {
            None
        }
    }
}

/// The ranges a demonstration set covers on a skin, in skin coordinates `(u, v)`: a sensor
/// file's `[demonstrations]` ([`tactile_sensor::Demonstrations`], one definition for files and
/// the built-in skins).
pub type Ranges = tactile_sensor::Demonstrations;

/// The ranges the demonstration set covers on skin `g`.
pub fn ranges(g: SkinGeometry) -> Ranges {
    match g {
        SkinGeometry::Biotac => Ranges {
            rotation_u: [-0.016, 0.006],
            rotation_v: [-1.2, 1.2],
            translation_v: [-1.0, 1.0],
            translation_u: [-0.017, 0.004],
            rotation_speed: 0.9,
            translation_speed: 0.006,
        },
        SkinGeometry::Dome => Ranges {
            rotation_u: [-0.008, 0.008],
            rotation_v: [-0.9, 0.9],
            translation_v: [-0.8, 0.8],
            translation_u: [-0.009, 0.009],
            rotation_speed: 0.7,
            translation_speed: 0.007,
        },
        SkinGeometry::Pad => Ranges {
            rotation_u: [-0.008, 0.008],
            rotation_v: [-0.6, 0.6],
            translation_v: [-0.5, 0.5],
            translation_u: [-0.009, 0.009],
            rotation_speed: 0.45,
            translation_speed: 0.007,
        },
    }
}

/// Minimum-jerk time scaling on `[0, 1]`.
fn min_jerk(t: f64) -> f64 {
    let t = t.clamp(0.0, 1.0);
    t * t * t * (10.0 - 15.0 * t + 6.0 * t * t)
}

fn interpolate(a: &Isometry3<f64>, b: &Isometry3<f64>, s: f64) -> Isometry3<f64> {
    a.lerp_slerp(b, s)
}

/// A slow sinusoid with random amplitude fraction, frequency and phase.
#[derive(Debug, Clone, Copy)]
struct Wobble {
    amplitude: f64,
    freq_hz: f64,
    phase: f64,
}

impl Wobble {
    fn draw(rng: &mut ChaCha8Rng, amplitude: f64, freq: [f64; 2]) -> Self {
        Self {
            amplitude: amplitude * rng.random::<f64>(),
            freq_hz: freq[0] + (freq[1] - freq[0]) * rng.random::<f64>(),
            phase: std::f64::consts::TAU * rng.random::<f64>(),
        }
    }

    fn at(&self, t: f64) -> f64 {
        self.amplitude * (std::f64::consts::TAU * self.freq_hz * t + self.phase).sin()
    }
}

fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

/// One sweep: from `from` to `to` along the sweep coordinate over `[t0, t1]` (contact time).
#[derive(Debug, Clone, Copy)]
struct Sweep {
    t0: f64,
    t1: f64,
    from: f64,
    to: f64,
}

/// A scripted demonstration.
#[derive(Debug, Clone)]
pub struct Script {
    id: DemoId,
    start: Isometry3<f64>,
    hover_in: Isometry3<f64>,
    /// Phase boundaries (s from the script's start): transit end, approach end, contact end,
    /// release end.
    t: [f64; 4],
    sweeps: Vec<Sweep>,
    /// The fixed coordinate (the station) and its wobble.
    station: f64,
    cross: Wobble,
    depth: f64,
    swell: [Wobble; 2],
    along: f64,
    along_wobble: Wobble,
}

/// Sweeps along `range` back and forth at about `speed` until `total` seconds of contact are
/// used; the sweeps and the time they take (the last one runs to its end).
fn draw_sweeps(rng: &mut ChaCha8Rng, range: [f64; 2], speed: f64, total: f64) -> (Vec<Sweep>, f64) {
    let sweep_range = range;
    let sweep_span = sweep_range[1] - sweep_range[0];
    let mut sweeps = Vec::new();
    let mut at_high = rng.random::<bool>();
    let mut pos = if at_high {
        sweep_range[1]
    } else {
        sweep_range[0]
    };
    let mut t = 0.0;
    while t < total {
        let end = if at_high {
            sweep_range[0]
        } else {
            sweep_range[1]
        };
        let to = end + uniform(rng, -0.1, 0.1) * sweep_span * 0.5;
        let to = to.clamp(
            sweep_range[0] - 0.05 * sweep_span,
            sweep_range[1] + 0.05 * sweep_span,
        );
        // The last sweep runs to its end: a demonstration never speeds up to finish on time.
        let duration = ((to - pos).abs() / (speed * uniform(rng, 0.6, 1.4))).max(0.4);
        sweeps.push(Sweep {
            t0: t,
            t1: t + duration,
            from: pos,
            to,
        });
        pos = to;
        t += duration;
        at_high = !at_high;
    }
    (sweeps, t)
}

impl Script {
    /// The script of demonstration `id` at `scale` (contact time multiplied by it), starting from
    /// the arm's current pose, with variation drawn from `seed`.
    pub fn new(world: &mut World, id: DemoId, scale: f64, seed: u64) -> Result<Self, SimError> {
        let mut rng = ChaCha8Rng::seed_from_u64(
            seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ u64::from(id.index),
        );
        let r = world.skin().ranges();
        let frac = (f64::from(id.sub_part) + 0.5) / f64::from(SUB_PARTS);
        let (station_range, sweep_range, speed) = match id.motion {
            Motion::Rotation => (r.rotation_u, r.rotation_v, r.rotation_speed),
            Motion::Translation => (r.translation_v, r.translation_u, r.translation_speed),
        };
        let span = station_range[1] - station_range[0];
        let station = station_range[0] + span * frac + uniform(&mut rng, -0.08, 0.08) * span / 7.0;
        let cross_amp = match id.motion {
            Motion::Rotation => 0.0006,
            Motion::Translation => 0.08,
        };
        let cross = Wobble::draw(&mut rng, cross_amp, [0.1, 0.3]);
        // Sweeps back and forth until the contact time is used.
        let total = (CONTACT_SECONDS * scale * uniform(&mut rng, 0.9, 1.1)).max(0.5);
        let (sweeps, t) = draw_sweeps(&mut rng, sweep_range, speed, total);
        let force = uniform(&mut rng, 1.0, 3.0);
        let swell = [
            Wobble::draw(&mut rng, 0.12, [0.1, 0.4]),
            Wobble::draw(&mut rng, 0.08, [0.2, 0.6]),
        ];
        let along = uniform(&mut rng, -0.004, 0.004);
        let along_wobble = Wobble::draw(&mut rng, 0.001, [0.05, 0.2]);
        let transit = uniform(&mut rng, 1.2, 1.8);
        let approach = uniform(&mut rng, 0.6, 0.9);
        let release = uniform(&mut rng, 0.5, 0.7);
        let mut script = Self {
            id,
            start: world.pose(),
            hover_in: Isometry3::identity(),
            t: [transit, transit + approach, transit + approach + t, 0.0],
            sweeps,
            station,
            cross,
            depth: 0.0,
            swell,
            along,
            along_wobble,
        };
        let (u0, v0) = script.location(0.0);
        script.depth = world.depth_for_force(u0, v0, force, along)?;
        script.hover_in = world.pose_for(u0, v0, -HOVER, along)?;
        // A human takes longer for a longer move: keep the transit's peak speed (1.875 x mean for
        // minimum jerk) under 1 rad/s and 0.15 m/s, well inside the arm's joint speed limit.
        let e = pose_error(&script.hover_in, &script.start);
        let angle = e.fixed_rows::<3>(3).norm();
        let dist = e.fixed_rows::<3>(0).norm();
        let transit = transit.max(1.875 * angle / 1.0).max(1.875 * dist / 0.15);
        script.t = [
            transit,
            transit + approach,
            transit + approach + t,
            transit + approach + t + release,
        ];
        Ok(script)
    }

    /// Which demonstration.
    pub fn id(&self) -> DemoId {
        self.id
    }

    /// Length of the script (s).
    pub fn duration(&self) -> f64 {
        self.t[3]
    }

    /// Skin coordinates at contact time `tc`.
    fn location(&self, tc: f64) -> (f64, f64) {
        let sweep = self
            .sweeps
            .iter()
            .find(|s| tc < s.t1)
            .or(self.sweeps.last());
        let along_sweep = match sweep {
            Some(s) => {
                let k = min_jerk((tc - s.t0) / (s.t1 - s.t0).max(1e-9));
                s.from + (s.to - s.from) * k
            }
            None => 0.0,
        };
        let across = self.station + self.cross.at(tc);
        match self.id.motion {
            Motion::Rotation => (across, along_sweep),
            Motion::Translation => (along_sweep, across),
        }
    }

    fn contact_pose(&self, world: &World, tc: f64) -> Result<Isometry3<f64>, SimError> {
        let (u, v) = self.location(tc);
        let depth = self.depth * (1.0 + self.swell[0].at(tc) + self.swell[1].at(tc));
        world.pose_for(u, v, depth, self.along + self.along_wobble.at(tc))
    }

    /// The desired finger pose at script time `t`; `None` after the end.
    pub fn desired(&self, world: &World, t: f64) -> Result<Option<Isometry3<f64>>, SimError> {
        let [t1, t2, t3, t4] = self.t;
        Ok(Some(if t < t1 {
            interpolate(&self.start, &self.hover_in, min_jerk(t / t1))
        } else if t < t2 {
            let first = self.contact_pose(world, 0.0)?;
            interpolate(&self.hover_in, &first, min_jerk((t - t1) / (t2 - t1)))
        } else if t < t3 {
            self.contact_pose(world, t - t2)?
        } else if t <= t4 {
            let last = self.contact_pose(world, t3 - t2)?;
            let (u, v) = self.location(t3 - t2);
            let out = world.pose_for(u, v, -HOVER, self.along + self.along_wobble.at(t3 - t2))?;
            interpolate(&last, &out, min_jerk((t - t3) / (t4 - t3)))
        } else {
            return Ok(None);
        }))
    }

    /// The base-frame twist that moves the arm along the script from time `t` to `t + dt`:
    /// the desired pose's rate plus feedback on the pose error. `None` after the end.
    pub fn twist(&self, world: &World, t: f64, dt: f64) -> Result<Option<Twist>, SimError> {
        let (Some(now), Some(next)) = (
            self.desired(world, t)?,
            self.desired(world, (t + dt).min(self.t[3]))?,
        ) else {
            return Ok(None);
        };
        let ff = pose_error(&next, &now) / dt;
        let fb = pose_error(&now, &world.pose()) * TRACKING_GAIN;
        Ok(Some(ff + fb))
    }
}

/// What the demonstrator produces, in time order.
#[derive(Debug, Clone, Copy)]
pub enum Event {
    /// A tactile sample and its ground truth.
    Sample(tactile_ipc::TactileSample, tactile_ipc::GroundTruth),
    /// A robot state.
    Robot(tactile_ipc::RobotState),
    /// A demonstration ended.
    Segment(Segment),
}

/// One finished demonstration.
#[derive(Debug, Clone, Copy)]
pub struct Segment {
    /// Which.
    pub id: DemoId,
    /// Start and end (simulated ns).
    pub start_ns: u64,
    /// End (simulated ns).
    pub end_ns: u64,
    /// Tactile samples in contact during it.
    pub contact_samples: u64,
}

/// Totals of a demonstration run.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DemoStats {
    /// Demonstrations run.
    pub demos: u32,
    /// Tactile samples.
    pub tactile_samples: u64,
    /// Of them, in contact.
    pub contact_samples: u64,
    /// Robot states.
    pub robot_states: u64,
    /// Simulated time (s).
    pub sim_seconds: f64,
    /// Largest pose-tracking error of the arm against the script: position (m).
    pub max_position_error: f64,
    /// Largest pose-tracking error: rotation (rad).
    pub max_rotation_error: f64,
}

/// Run demonstrations `demos` (indices) of the set at `scale`, from where the world is, handing
/// every event to `sink` in time order. Time stamps are simulated time.
///
/// Tick for tick what `tactile-sim run --demo` does live (`serve`): each tick reads the sensor
/// when it is a sample tick (once), then takes the demonstrator's twist, starting the next
/// demonstration on the tick after the last one ended (that tick still moves, with zero twist).
/// So a live recording of the same demonstrations holds the same samples, sequence number for
/// sequence number (tests/tests/live_equals_offline.rs).
pub fn run<E>(
    world: &mut World,
    demos: impl IntoIterator<Item = u32>,
    scale: f64,
    seed: u64,
    mut sink: impl FnMut(Event) -> Result<(), E>,
) -> Result<DemoStats, DemoError<E>> {
    let mut stats = DemoStats::default();
    let dt = world.robot_dt();
    let mut queue = demos.into_iter();
    // The demonstration running: its script, time into it, start, contact samples so far.
    let mut current: Option<(Script, f64, DemoId, u64, u64)> = None;
    loop {
        if world.is_sample_tick() {
            let now = world.time_ns();
            let (s, truth) = world.sample(now);
            stats.tactile_samples += 1;
            if let Some(c) = &mut current
                && truth.in_contact == 1
            {
                c.4 += 1;
            }
            sink(Event::Sample(s, truth)).map_err(DemoError::Sink)?;
        }
        if current.is_none() {
            let Some(index) = queue.next() else {
                break;
            };
            let id = DemoId::nth(index).ok_or(DemoError::NoSuchDemo(index))?;
            let script = Script::new(world, id, scale, seed).map_err(DemoError::Sim)?;
            current = Some((script, 0.0, id, world.time_ns(), 0));
        }
        let Some((script, t, id, start_ns, contact_samples)) = &mut current else {
            break;
        };
        let xi = match script.twist(world, *t, dt).map_err(DemoError::Sim)? {
            Some(xi) => {
                if let Some(want) = script.desired(world, *t).map_err(DemoError::Sim)? {
                    let e = pose_error(&want, &world.pose());
                    stats.max_position_error =
                        stats.max_position_error.max(e.fixed_rows::<3>(0).norm());
                    stats.max_rotation_error =
                        stats.max_rotation_error.max(e.fixed_rows::<3>(3).norm());
                }
                *t += dt;
                xi
            }
            None => {
                let seg = Segment {
                    id: *id,
                    start_ns: *start_ns,
                    end_ns: world.time_ns(),
                    contact_samples: *contact_samples,
                };
                stats.contact_samples += *contact_samples;
                stats.demos += 1;
                sink(Event::Segment(seg)).map_err(DemoError::Sink)?;
                current = None;
                Twist::zeros()
            }
        };
        world.step(&xi);
        let state = world.robot_state(world.time_ns());
        stats.robot_states += 1;
        sink(Event::Robot(state)).map_err(DemoError::Sink)?;
    }
    stats.sim_seconds = world.time_ns() as f64 * 1e-9;
    Ok(stats)
}

/// Why a demonstration run stopped.
#[derive(Debug, thiserror::Error)]
pub enum DemoError<E> {
    /// No demonstration of that index.
    #[error("there is no demonstration {0}; the set has {N_DEMOS}, numbered from 0")]
    NoSuchDemo(u32),
    /// The world refused a pose of the script.
    #[error("demonstration script: {0}")]
    Sim(SimError),
    /// The sink failed (for example the recording could not be written).
    #[error("writing the demonstrations: {0}")]
    Sink(E),
}

#[cfg(test)]
mod tests {
    use super::*;
    use tactile_config::SimConfig;

    #[test]
    fn the_set_follows_the_paper() {
        let ids: Vec<_> = (0..N_DEMOS).filter_map(DemoId::nth).collect();
        assert_eq!(ids.len(), 49);
        assert_eq!(
            ids.iter().filter(|d| d.motion == Motion::Rotation).count(),
            21
        );
        assert_eq!(
            ids.iter()
                .filter(|d| d.motion == Motion::Translation)
                .count(),
            28
        );
        assert!(DemoId::nth(49).is_none());
        assert_eq!(
            DemoId::nth(48).map(|d| (d.sub_part, d.repetition)),
            Some((6, 3))
        );
    }

    #[test]
    fn a_small_set_tracks_makes_and_breaks_contact_and_repeats() {
        let cfg = SimConfig::default();
        let go = || {
            let mut world = World::new(&cfg).expect("world");
            let mut events = Vec::new();
            let stats = run(&mut world, [0, 10, 25, 48], 0.08, 3, |e| {
                events.push(e);
                Ok::<(), ()>(())
            })
            .expect("demos");
            (stats, events)
        };
        let (stats, events) = go();
        assert_eq!(stats.demos, 4);
        assert!(stats.contact_samples > 0 && stats.contact_samples < stats.tactile_samples);
        assert!(
            stats.robot_states.abs_diff(stats.tactile_samples * 3) <= 3 * 4,
            "{stats:?}"
        );
        assert!(stats.max_position_error < 0.002, "{stats:?}");
        assert!(stats.max_rotation_error < 0.02, "{stats:?}");
        // Every demonstration starts and ends out of contact.
        let mut in_contact = false;
        let mut makes = 0;
        for e in &events {
            match e {
                Event::Sample(_, t) => {
                    if t.in_contact == 1 && !in_contact {
                        makes += 1;
                    }
                    in_contact = t.in_contact == 1;
                    assert!(t.normal_force < 8.0, "force {}", t.normal_force);
                }
                Event::Segment(_) => assert!(!in_contact, "segment ended in contact"),
                Event::Robot(_) => {}
            }
        }
        assert_eq!(makes, 4);
        // Same seed, same events.
        let (stats2, events2) = go();
        assert_eq!(stats, stats2);
        assert_eq!(format!("{events:?}"), format!("{events2:?}"));
    }
}
