//! The loop's decisions, without its ports or its clock: what a sample, a deadline miss or a
//! command does to the servo's state and what twist answers it. The real-time loop ([`crate::rt`])
//! runs one [`Machine`] over iceoryx2; the replay ([`crate::replay`]) runs another over a flight
//! recording. Being the same code is what makes a replay bit-identical (nothing here reads the
//! clock except to time the servo step, which is reported and never decides anything).
//!
//! The rules (docs/RELIABILITY.md, docs/DEVIATIONS.md):
//!
//! - **Samples refused.** A count above 4095, a reserved field not zero, or a sequence number
//!   not above the last one
//!   (repeat, reordering; except right after a deadline miss, when a restarted driver may count
//!   anew), is refused and counted and answered with zero twist. Gaps in the sequence are counted
//!   and the sample is used. A sample stamped less than half a period after the last one served (a
//!   burst faster than the configured rate) is answered with the last command, not stepped, and
//!   counted as refused.
//! - **Calibration** averages the first samples (and those after `Calibrate`), zero twist
//!   meanwhile.
//! - **Robot state** missing or older than the deadline relative to the sample: a miss, zero
//!   twist, fault / robot state stale. `R_e` not finite or not a rotation: zero twist, fault / bad
//!   rotation.
//! - Every zero twist sent without a step tells the servo so: the next step's acceleration limit
//!   starts from rest.

use nalgebra::Matrix3;
use tactile_core::dynamics::NjPrepared;
use tactile_core::model::Model;
use tactile_core::servo::{
    self, CycleInput, Fault, OffsetEstimator, ServoMode, ServoParams, ServoSnapshot, ServoState,
};
use tactile_core::watch::SensorWatch;
use tactile_core::{Latent, Reading};
use tactile_ipc::clock::monotonic_ns;
use tactile_ipc::{N_ELECTRODES, RobotState, ServoStateCode, TactileSample};

use crate::shared::{Cmd, CycleReport, Reason};

/// Largest valid electrode count (12-bit converter).
pub const MAX_COUNT: u16 = 4095;

/// The timing and checks a [`Machine`] decides with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rules {
    /// Tactile period (ns).
    pub period_ns: u64,
    /// A robot state older than this relative to the sample is stale (ns).
    pub deadline_ns: u64,
    /// Largest accepted `R_e` error.
    pub max_rotation_error: f64,
    /// Off-contact samples averaged by each automatic re-tare; 0: none
    /// (`servo.auto_tare`).
    pub auto_tare_samples: u32,
    /// Watch for failed electrodes and servo without them (`servo.electrode_watch`).
    pub electrode_watch: bool,
}

/// How a sample or a miss was answered.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Answer {
    /// The twist commanded (base frame).
    pub twist: [f64; 6],
    /// Time the servo step took (ns); 0 when there was no step.
    pub compute_ns: u64,
    /// Latent distance to the target, when a step ran with one.
    pub latent_error: Option<f64>,
    /// Whether the servo step ran.
    pub stepped: bool,
}

impl Answer {
    fn zero() -> Self {
        Self {
            twist: [0.0; 6],
            compute_ns: 0,
            latent_error: None,
            stepped: false,
        }
    }
}

/// Everything a [`Machine`] carries from one cycle to the next except its model: what a flight
/// recorder's keyframe holds, so that a replay can start at any keyframe.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MachineSnapshot {
    /// The servo step's state.
    pub servo: ServoSnapshot,
    /// The servo parameters.
    pub params: ServoParams,
    /// Content hash of the model in use; all zero: none.
    pub model_hash: [u8; 32],
    /// Whether a model is in use.
    pub has_model: bool,
    /// The target.
    pub target: Option<[f64; 3]>,
    /// Servoing enabled.
    pub enabled: bool,
    /// A calibration under way: the estimator's sum and count, and the samples still to take.
    pub calibration: Option<([f64; N_ELECTRODES], u32, u32)>,
    /// The last sample's sequence number.
    pub last_seq: Option<u64>,
    /// The last served sample's time stamp.
    pub last_sample_ts: u64,
    /// The last twist commanded.
    pub last_twist: [f64; 6],
    /// The report (counters, state, latent state) after the last cycle.
    pub report: CycleReport,
    /// The sensor watch: failed electrodes, the re-tare under way.
    pub watch: SensorWatch,
}

/// The loop's decisions (module doc).
pub struct Machine {
    rules: Rules,
    model: Option<Box<Model>>,
    model_hash: [u8; 32],
    params: ServoParams,
    servo: ServoState,
    /// The last step's input (for the loop's cache warming).
    last_input: Option<CycleInput>,
    /// NJ's part of the next step, computed while the loop waits ([`Machine::warm`]); dropped
    /// when the model changes (it was computed with the old one's network).
    prepared: Option<NjPrepared>,
    target: Option<Latent>,
    enabled: bool,
    calibration: Option<(OffsetEstimator, u32)>,
    last_seq: Option<u64>,
    last_sample_ts: u64,
    report: CycleReport,
    /// The last twist commanded (what a burst's extra samples are answered with).
    last_twist: [f64; 6],
    /// Failed electrodes and the automatic re-tare ([`tactile_core::watch`]).
    watch: SensorWatch,
}

impl Machine {
    /// A machine that starts with a calibration over `calibration_samples` samples.
    pub fn new(
        rules: Rules,
        params: ServoParams,
        model: Option<(Box<Model>, [u8; 32])>,
        calibration_samples: u32,
    ) -> Self {
        let (model, model_hash) = match model {
            Some((m, h)) => (Some(m), h),
            None => (None, [0; 32]),
        };
        Self {
            rules,
            model,
            model_hash,
            params,
            servo: ServoState::new(Reading::zeros()),
            last_input: None,
            prepared: None,
            target: None,
            enabled: false,
            calibration: Some((OffsetEstimator::default(), calibration_samples)),
            last_seq: None,
            last_sample_ts: 0,
            report: CycleReport {
                state: ServoStateCode::Idle as u32,
                reason: Reason::Calibrating as u32,
                ..CycleReport::default()
            },
            last_twist: [0.0; 6],
            watch: SensorWatch::default(),
        }
    }

    /// The machine a [`Machine::snapshot`] was taken of, running `model` (whose hash the snapshot
    /// names). `None` when the snapshot's servo state is damaged.
    pub fn restore(rules: Rules, s: &MachineSnapshot, model: Option<Box<Model>>) -> Option<Self> {
        let servo = ServoState::from_snapshot(&s.servo)?;
        Some(Self {
            rules,
            model,
            model_hash: s.model_hash,
            params: s.params,
            servo,
            last_input: None,
            prepared: None,
            target: s.target.map(Latent::from),
            enabled: s.enabled,
            calibration: s
                .calibration
                .map(|(sum, count, left)| (OffsetEstimator::from_parts(sum, count), left)),
            last_seq: s.last_seq,
            last_sample_ts: s.last_sample_ts,
            report: s.report,
            last_twist: s.last_twist,
            watch: s.watch,
        })
    }

    /// Everything but the model (see [`MachineSnapshot`]). Fixed size, no allocation.
    pub fn snapshot(&self) -> MachineSnapshot {
        MachineSnapshot {
            servo: self.servo.snapshot(),
            params: self.params,
            model_hash: self.model_hash,
            has_model: self.model.is_some(),
            target: self.target.map(Into::into),
            enabled: self.enabled,
            calibration: self
                .calibration
                .map(|(est, left)| (est.sum(), est.count(), left)),
            last_seq: self.last_seq,
            last_sample_ts: self.last_sample_ts,
            last_twist: self.last_twist,
            report: self.report,
            watch: self.watch,
        }
    }

    /// The report after the last cycle (counters, state, latent state).
    pub fn report(&self) -> &CycleReport {
        &self.report
    }

    /// The report, for the loop to fill in what only it knows (latency, dropped reports).
    pub fn report_mut(&mut self) -> &mut CycleReport {
        &mut self.report
    }

    /// The state of the last cycle ([`ServoStateCode`] as on the wire).
    pub fn state(&self) -> u32 {
        self.report.state
    }

    /// The target.
    pub fn target(&self) -> Option<Latent> {
        self.target
    }

    /// Whether servoing is enabled.
    pub fn enabled(&self) -> bool {
        self.enabled
    }

    /// Content hash of the model in use (all zero: none).
    pub fn model_hash(&self) -> [u8; 32] {
        self.model_hash
    }

    /// The last sample's sequence number (0 before any).
    pub fn last_seq(&self) -> u64 {
        self.last_seq.unwrap_or(0)
    }

    /// The last served sample's time stamp (0 before any).
    pub fn last_sample_ts(&self) -> u64 {
        self.last_sample_ts
    }

    /// Apply a command; a replaced model is returned (the loop hands it back to be freed
    /// elsewhere).
    pub fn apply(&mut self, cmd: Cmd) -> Option<Box<Model>> {
        match cmd {
            Cmd::SetTarget(z) => self.target = Some(z),
            Cmd::ClearTarget => self.target = None,
            Cmd::Enable(on) => self.enabled = on,
            Cmd::Calibrate(n) => {
                self.calibration = Some((OffsetEstimator::default(), n.max(1)));
                self.watch.reset_tare();
            }
            Cmd::SwapModel(m, hash) => {
                self.model_hash = hash;
                // Old latent states mean nothing to a new encoder.
                self.servo.reset_history();
                self.prepared = None;
                self.report.swaps += 1;
                return self.model.replace(m);
            }
            Cmd::Params(p) => self.params = p,
        }
        None
    }

    /// While the loop waits for a sample: compute what the next step can know before its sample
    /// ([`servo::prepare`]: NJ's linearisation and the factor of its system, more than half of
    /// its step), which the next [`Machine::cycle`] uses when it still fits, then re-run the last
    /// step with it on `scratch` (cache warming: the code and data the next step will run). The
    /// servo's outputs are the same to the bit with or without it (a replay, which never waits,
    /// computes it in the step).
    pub fn warm(&mut self, scratch: &mut ServoState) {
        if let (Some(m), Some(input)) = (self.model.as_deref(), &self.last_input) {
            self.prepared = servo::prepare(m, &self.params, &self.servo);
            scratch.clone_from(&self.servo);
            std::hint::black_box(servo::step_prepared(
                m,
                &self.params,
                scratch,
                input,
                self.prepared.as_ref(),
            ));
        }
    }

    fn set_state(&mut self, state: ServoStateCode, reason: Reason) {
        let (s, r) = (state as u32, reason as u32);
        if (s, r) != (self.report.state, self.report.reason) {
            self.report.state = s;
            self.report.reason = r;
            self.report.state_changes += 1;
        }
    }

    fn finish(&mut self, sample_seq: u64, answer: Answer) -> Answer {
        self.last_twist = answer.twist;
        let r = &mut self.report;
        r.cycles += 1;
        r.sample_seq = sample_seq;
        r.compute_ns = answer.compute_ns;
        r.latency_ns = 0;
        r.enabled = self.enabled;
        r.has_target = self.target.is_some();
        answer
    }

    /// No sample within the deadline: zero twist, fault / sample deadline, a miss counted.
    pub fn miss(&mut self) -> Answer {
        self.report.misses += 1;
        self.set_state(ServoStateCode::Fault, Reason::SampleDeadline);
        self.servo.reset_history();
        let seq = self.last_seq();
        self.finish(seq, Answer::zero())
    }

    /// Serve one sample with `robot`, the newest robot state at its arrival.
    #[allow(
        clippy::too_many_lines,
        reason = "the loop's decisions in the order it takes them (refusals, calibration, robot-state checks, the step), which is the behaviour and reads best as one sequence."
    )]
    pub fn cycle(&mut self, sample: &TactileSample, robot: Option<&RobotState>) -> Answer {
        // After the input was lost, a driver that restarted counts from anywhere: take its
        // sequence as new.
        if self.report.reason == Reason::SampleDeadline as u32 {
            self.last_seq = None;
        }
        let fresh = self.last_seq.is_none_or(|last| sample.seq > last);
        // Reserved means zero: a driver that sets it speaks another version of the protocol.
        let in_range = sample.counts.iter().all(|c| *c <= MAX_COUNT) && sample._reserved == 0;
        if !fresh || !in_range {
            self.report.rejected += 1;
            return self.answer_zero(sample, ServoStateCode::Fault, Reason::RejectedSample);
        }
        if let Some(last) = self.last_seq
            && sample.seq > last + 1
        {
            self.report.gaps += sample.seq - last - 1;
        }
        // A burst: stamped less than half a period after the last sample served (the driver
        // publishes faster than `realtime.rate_hz`). Not a new cycle, whose filter and limits
        // assume one period: answered with the last command (already within the limits),
        // counted as refused. A stamp that goes back is a driver's clock restarting: served.
        let early = self.last_seq.is_some()
            && sample.timestamp_ns >= self.last_sample_ts
            && sample.timestamp_ns < self.last_sample_ts + self.rules.period_ns / 2;
        self.last_seq = Some(sample.seq);
        if early {
            self.report.rejected += 1;
            let twist = self.last_twist;
            return self.finish(
                sample.seq,
                Answer {
                    twist,
                    ..Answer::zero()
                },
            );
        }
        self.last_sample_ts = sample.timestamp_ns;
        let mut raw = Reading::from_fn(|i, _| f64::from(sample.counts[i]));
        if self.rules.electrode_watch {
            self.watch.observe(&sample.counts);
            self.report.failed_electrodes = self.watch.failed_mask();
            self.report.electrode_fault = self.watch.first_failure().map_or(0, |(_, f)| f as u8);
        }

        // Calibration: average off-contact readings, zero twist meanwhile.
        if let Some((est, left)) = &mut self.calibration {
            est.push(&raw);
            *left = left.saturating_sub(1);
            if *left == 0 {
                if let Some(off) = est.offsets() {
                    self.servo.set_offsets(off);
                    self.report.calibrations += 1;
                }
                self.calibration = None;
            }
            return self.answer_zero(sample, ServoStateCode::Idle, Reason::Calibrating);
        }

        // The robot state: present, fresh relative to the sample, R_e a rotation.
        let Some(robot) = robot.filter(|r| {
            sample.timestamp_ns.saturating_sub(r.timestamp_ns) <= self.rules.deadline_ns
        }) else {
            self.report.misses += 1;
            self.servo.reset_history();
            return self.answer_zero(sample, ServoStateCode::Fault, Reason::RobotStateStale);
        };
        let r_e = Matrix3::from_row_slice(&robot.ee_rotation);
        // Not finite, or not a rotation (NaN compares false: checked first, explicitly).
        if !r_e.iter().all(|v| v.is_finite())
            || tactile_core::frames::rotation_error(&r_e) > self.rules.max_rotation_error
        {
            return self.answer_zero(sample, ServoStateCode::Fault, Reason::BadRotation);
        }
        let Some(model) = self.model.as_deref() else {
            return self.answer_zero(sample, ServoStateCode::Idle, Reason::NoModel);
        };
        // Failed electrodes: read what the auto-encoder makes of the others (its
        // reconstruction of the last latent state, so the filter and the encoder see a
        // consistent reading that converges over a few cycles), tared as the rest.
        let failed = self.report.failed_electrodes;
        if failed != 0 {
            let guess = model.decode(&Latent::from(self.report.latent));
            for i in (0..N_ELECTRODES).filter(|i| failed & (1 << i) != 0) {
                raw[i] = self.servo.offsets()[i] + guess[i];
            }
        }
        let mut retared = false;
        if self.rules.auto_tare_samples > 0
            && let Some(off) = self.watch.tare_step(
                &raw,
                self.servo.offsets(),
                model.meta.contact_threshold,
                self.rules.auto_tare_samples,
                self.enabled,
            )
        {
            self.servo.set_offsets(off);
            self.report.retares += 1;
            retared = true;
        }

        let input = CycleInput {
            raw,
            r_e,
            target: self.target,
            enabled: self.enabled,
        };
        let t0 = monotonic_ns();
        let prepared = self.prepared.take();
        let out = servo::step_prepared(
            model,
            &self.params,
            &mut self.servo,
            &input,
            prepared.as_ref(),
        );
        let compute_ns = monotonic_ns().saturating_sub(t0);
        self.last_input = Some(input);
        let (state, reason) = match out.mode {
            ServoMode::Idle => (
                ServoStateCode::Idle,
                if !self.enabled {
                    Reason::Disabled
                } else if self.target.is_none() {
                    Reason::NoTarget
                } else {
                    Reason::None
                },
            ),
            ServoMode::NoContact => (ServoStateCode::NoContact, Reason::None),
            ServoMode::Servoing => (ServoStateCode::Servoing, Reason::None),
            ServoMode::TargetReached => (ServoStateCode::TargetReached, Reason::None),
            ServoMode::Fault(Fault::NonFiniteInput) => {
                (ServoStateCode::Fault, Reason::NonFiniteInput)
            }
            ServoMode::Fault(Fault::NoSolution) => (ServoStateCode::Fault, Reason::NoSolution),
            ServoMode::Fault(Fault::MethodMismatch) => {
                (ServoStateCode::Fault, Reason::MethodMismatch)
            }
        };
        let in_contact = out.pressure >= model.meta.contact_threshold;
        // Nothing else to say: a failed electrode, or a re-tare this cycle, says it.
        let reason = match reason {
            Reason::None if failed != 0 => Reason::ElectrodeFailed,
            Reason::None if retared => Reason::OffsetsRetared,
            r => r,
        };
        self.set_state(state, reason);
        let mut twist = [0.0; 6];
        twist.copy_from_slice(out.twist_base.as_slice());
        self.report.latent = [out.latent.x, out.latent.y, out.latent.z];
        self.report.pressure = out.pressure;
        self.report.in_contact = in_contact;
        let mut filtered = [0.0; N_ELECTRODES];
        filtered.copy_from_slice(self.servo.filtered().as_slice());
        self.report.filtered = filtered;
        self.finish(
            sample.seq,
            Answer {
                twist,
                compute_ns,
                latent_error: out.latent_error,
                stepped: true,
            },
        )
    }

    /// Answer `sample` with zero twist without a servo step (calibrating, no model, a refused
    /// input), in `state` for `reason`. The servo is told that zero was commanded, so the next
    /// step's acceleration limit starts from rest and resuming ramps up within the limits.
    fn answer_zero(
        &mut self,
        sample: &TactileSample,
        state: ServoStateCode,
        reason: Reason,
    ) -> Answer {
        self.set_state(state, reason);
        self.servo.note_zero_command();
        self.finish(sample.seq, Answer::zero())
    }
}
