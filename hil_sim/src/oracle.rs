//! `tactile-sim oracle`: the geometry-aware servo, the upper bound the learned servo is measured
//! against (`tactile-sim eval --controller geometry`).
//!
//! It stands where `tactiled` stands, on the same services (twist commands answering each tactile
//! sample, status, the control request-response), so `tactilectl` and the evaluation drive it
//! unchanged. Instead of a learned model of how the readings change it reads the simulator's
//! ground truth: the true contact point and outward skin normal on the finger and the true
//! normal force. No robot has that; it is what a servo with perfect contact perception and the
//! right geometry does under the daemon's own speed and acceleration limits
//! ([`tactile_core::servo::limit`] with the default [`ServoParams`]).
//!
//! The law, in the finger (end-effector) frame, with `c`, `n`, `F` the contact point, skin normal
//! and force now and `c*`, `n*`, `F*` the target's:
//!
//! - **roll**: `ω = k_r (n* × n)` turns the finger until the target's skin normal faces where the
//!   contact's faces now; about the contact point (`v = c × ω`), so the finger rolls on the
//!   handle instead of pushing into it or leaving it;
//! - **slide**: moving the finger by `d` along the skin moves the contact on the skin by about
//!   `-d`, so `v += k_t e` with `e` the tangential part of `c - c*` that the roll does not serve
//!   (its component along the roll axis; all of it when the normals agree);
//! - **press**: `v -= k_f (F - F*) n`.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::Context;
use iceoryx2::port::update_connections::UpdateConnections;
use nalgebra::{Matrix3, Vector3};
use tactile_config::SimConfig;
use tactile_core::Action;
use tactile_core::frames::ee_to_base;
use tactile_core::servo::{ServoParams, limit};
use tactile_ipc::clock::monotonic_ns;
use tactile_ipc::{
    ControlKind, ControlRequest, ControlResponse, ControlStatus, GroundTruth, RobotState,
    ServiceNames, ServoReason, ServoStateCode, ServoStatus, TwistCommand,
};

/// Roll gain `k_r` (rad/s per rad of normal mismatch).
const ROLL_GAIN: f64 = 2.0;
/// Slide gain `k_t` (m/s per m of contact error).
const SLIDE_GAIN: f64 = 2.0;
/// Press gain `k_f` (m/s per N of force error): the skin stiffens from ~2 N/mm at 1 N to
/// ~6 N/mm at 3 N, so the force settles in a few tenths of a second.
const PRESS_GAIN: f64 = 1e-3;
/// Normal mismatch (rad) above which the slide serves only the roll axis.
const ROLL_BLEND_RAD: f64 = 0.05;

/// What the finger should feel: the ground truth captured as the target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    /// Contact point, finger frame (m).
    pub point: Vector3<f64>,
    /// Outward skin normal there, finger frame.
    pub normal: Vector3<f64>,
    /// Normal force (N).
    pub force: f64,
}

impl Target {
    /// The target of a ground truth in contact.
    pub fn of(t: &GroundTruth) -> Option<Self> {
        (t.in_contact == 1).then(|| Self {
            point: Vector3::from(t.contact_point),
            normal: Vector3::from(t.contact_normal),
            force: t.normal_force,
        })
    }
}

/// The geometry-aware law (module documentation): the end-effector twist `[v, ω]` (finger
/// frame) before limits, from the contact now to `target`.
pub fn desired_twist(now: &Target, target: &Target) -> Action {
    let (c, n) = (now.point, now.normal);
    let axis = target.normal.cross(&n);
    let sin = axis.norm();
    let angle = sin.atan2(target.normal.dot(&n));
    let omega = if sin > 1e-12 {
        axis * (ROLL_GAIN * angle / sin)
    } else {
        Vector3::zeros()
    };
    let e = c - target.point;
    let e_t = e - n * e.dot(&n);
    let slide = if sin > 1e-12 {
        let r = axis / sin;
        let w = (angle / ROLL_BLEND_RAD).min(1.0);
        e_t * (1.0 - w) + r * (w * e_t.dot(&r))
    } else {
        e_t
    };
    let v = c.cross(&omega) + slide * SLIDE_GAIN - n * (PRESS_GAIN * (now.force - target.force));
    Action::new(v.x, v.y, v.z, omega.x, omega.y, omega.z)
}

/// The servo's state between cycles.
#[derive(Debug, Clone)]
struct Oracle {
    params: ServoParams,
    target: Option<Target>,
    enabled: bool,
    last_truth: Option<GroundTruth>,
    r_e: Option<Matrix3<f64>>,
    last_command: Action,
    cycles: u64,
    state_changes: u64,
    state: ServoStateCode,
}

impl Oracle {
    /// Idle, disabled, without a target, under `params`' limits.
    fn new(params: ServoParams) -> Self {
        Self {
            params,
            target: None,
            enabled: false,
            last_truth: None,
            r_e: None,
            last_command: Action::zeros(),
            cycles: 0,
            state_changes: 0,
            state: ServoStateCode::Idle,
        }
    }

    /// The target's contact point as on the wire (NaN without one).
    fn target_point(&self) -> [f64; 3] {
        self.target.map_or([f64::NAN; 3], |t| t.point.into())
    }

    /// One cycle for the ground truth of a sample: the end-effector twist (base frame) and the
    /// state.
    fn cycle(&mut self, truth: &GroundTruth) -> (Action, ServoStateCode, ServoReason) {
        self.cycles += 1;
        self.last_truth = Some(*truth);
        let (state, reason, desired) = match (self.target, Target::of(truth), self.r_e) {
            (None, _, _) => (ServoStateCode::Idle, ServoReason::NoTarget, None),
            (Some(_), _, _) if !self.enabled => (ServoStateCode::Idle, ServoReason::Disabled, None),
            (Some(_), None, _) => (ServoStateCode::NoContact, ServoReason::None, None),
            (Some(_), Some(_), None) => (ServoStateCode::Fault, ServoReason::RobotStateStale, None),
            (Some(target), Some(now), Some(_)) => (
                ServoStateCode::Servoing,
                ServoReason::None,
                Some(desired_twist(&now, &target)),
            ),
        };
        let twist_ee = match desired {
            Some(d) => limit(d, &self.last_command, &self.params).0,
            None => Action::zeros(),
        };
        self.last_command = twist_ee;
        if state != self.state {
            self.state_changes += 1;
            self.state = state;
        }
        let twist_base = match self.r_e {
            Some(r) => ee_to_base(&r, &twist_ee),
            None => Action::zeros(),
        };
        (twist_base, state, reason)
    }

    /// Answer a control request: status and message.
    fn serve(&mut self, req: &ControlRequest) -> (ControlStatus, String) {
        let refuse = |m: &str| (ControlStatus::Refused, m.to_owned());
        match ControlKind::from_repr(req.kind) {
            Some(ControlKind::SetTargetCapture) => match self.last_truth.as_ref() {
                None => refuse("no tactile sample has arrived yet"),
                Some(t) => match Target::of(t) {
                    None => refuse("not in contact; touch the target first"),
                    Some(target) => {
                        self.target = Some(target);
                        (
                            ControlStatus::Ok,
                            format!(
                                "target captured at the true contact point [{:.2}, {:.2}, {:.2}] \
                                 mm, {:.2} N",
                                target.point.x * 1e3,
                                target.point.y * 1e3,
                                target.point.z * 1e3,
                                target.force
                            ),
                        )
                    }
                },
            },
            Some(ControlKind::ClearTarget) => {
                self.target = None;
                (ControlStatus::Ok, "target cleared".into())
            }
            Some(ControlKind::Enable) => {
                self.enabled = true;
                (ControlStatus::Ok, "servo enabled".into())
            }
            Some(ControlKind::Disable) => {
                self.enabled = false;
                (ControlStatus::Ok, "servo disabled".into())
            }
            Some(ControlKind::Calibrate) => (
                ControlStatus::Ok,
                "nothing to calibrate: the geometry-aware servo reads ground truth".into(),
            ),
            Some(k) => refuse(&format!(
                "{k:?} is not served by the geometry-aware servo (tactile-sim oracle), which takes \
                 targets by capture only and runs no model"
            )),
            None => refuse(&format!(
                "unknown request kind {}; see ipc/README.md for ControlKind",
                req.kind
            )),
        }
    }

    fn status(&self, seq: u64, sample_seq: u64, reason: ServoReason, twist: Action) -> ServoStatus {
        let now = self.last_truth.as_ref().and_then(Target::of);
        let (latent, force) = now.map_or(([f64::NAN; 3], 0.0), |t| (t.point.into(), t.force));
        let error = match (self.target, now) {
            (Some(t), Some(n)) => (t.point - n.point).norm(),
            _ => f64::NAN,
        };
        ServoStatus {
            seq,
            timestamp_ns: monotonic_ns(),
            sample_seq,
            state: self.state as u32,
            reason: reason as u32,
            // The "latent" of this servo is the true contact point (m) and its "pressure" the
            // true force (N): what it servoes on.
            latent,
            target: self.target_point(),
            latent_error: error,
            pressure: force,
            twist: twist.into(),
            has_target: u8::from(self.target.is_some()),
            enabled: u8::from(self.enabled),
            electrode_fault: 0,
            _reserved: 0,
            failed_electrodes: 0,
            cycles: self.cycles,
            deadline_misses: 0,
            rejected_samples: 0,
            state_changes: self.state_changes,
            compute_ns: 0,
            latency_ns: 0,
            model_hash: [0; 32],
        }
    }
}

fn response(
    req: &ControlRequest,
    status: ControlStatus,
    message: &str,
    o: &Oracle,
) -> ControlResponse {
    ControlResponse {
        target: o.target_point(),
        cycles: o.cycles,
        ..ControlResponse::answer(req, status, message)
    }
}

/// Serve the geometry-aware servo under `cfg`'s prefix until `stop` is set.
pub fn run(cfg: &SimConfig, stop: &AtomicBool) -> anyhow::Result<()> {
    tactile_ipc::clean_dead_nodes();
    let names = ServiceNames::new(&cfg.ipc.prefix)?;
    use tactile_ipc::services::{self, Access::OpenOrCreate};
    let node = services::node()?;
    // The services' shapes are `tactile_ipc::services`', as for tactiled and the evaluation.
    let truth = services::subscriber::<GroundTruth>(&node, &names, OpenOrCreate)?;
    let robot = services::subscriber::<RobotState>(&node, &names, OpenOrCreate)?;
    let twist = services::publisher::<TwistCommand>(&node, &names, OpenOrCreate)?;
    let twist_wake = services::notifier(&node, &names, services::Event::TwistWake, OpenOrCreate)?;
    let status = services::publisher::<ServoStatus>(&node, &names, OpenOrCreate)?;
    let control = services::server::<services::Control>(&node, &names, OpenOrCreate)?;

    let mut o = Oracle::new(ServoParams {
        period_s: 1.0 / f64::from(cfg.sim.tactile_rate_hz),
        ..ServoParams::default()
    });
    let (mut twist_seq, mut status_seq, mut idle_polls) = (0u64, 0u64, 0u64);
    while !stop.load(Ordering::Relaxed) {
        let mut busy = false;
        while let Some(active) = control
            .receive()
            .map_err(|e| transport("control receive", &e))?
        {
            let (st, msg) = o.serve(&active);
            // A client that left before its answer is not our failure.
            let _ = active.send_copy(response(&active, st, &msg, &o));
            busy = true;
        }
        while let Some(s) = robot
            .receive()
            .map_err(|e| transport("robot receive", &e))?
        {
            o.r_e = Some(Matrix3::from_row_slice(&s.ee_rotation));
        }
        while let Some(t) = truth
            .receive()
            .map_err(|e| transport("truth receive", &e))?
        {
            let (twist_base, state, reason) = o.cycle(&t);
            twist_seq += 1;
            twist
                .send_copy(TwistCommand {
                    seq: twist_seq,
                    timestamp_ns: monotonic_ns(),
                    sample_seq: t.sample_seq,
                    sample_timestamp_ns: t.timestamp_ns,
                    twist: twist_base.into(),
                    state: state as u32,
                    _reserved: 0,
                })
                .map_err(|e| transport("send twist", &e))?;
            let _ = twist_wake.notify();
            status_seq += 1;
            status
                .send_copy(o.status(status_seq, t.sample_seq, reason, twist_base))
                .map_err(|e| transport("send status", &e))?;
            busy = true;
        }
        if busy {
            idle_polls = 0;
        } else {
            idle_polls += 1;
            if idle_polls.is_multiple_of(2000) {
                // Subscribers that came later (the evaluation, tactilectl), off the busy path.
                let _ = twist.update_connections();
                let _ = status.update_connections();
            }
            std::thread::sleep(Duration::from_micros(100));
        }
    }
    Ok(())
}

/// `tactile-sim oracle` with signal handling: until SIGINT or SIGTERM.
pub fn serve(cfg: &SimConfig) -> anyhow::Result<()> {
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, std::sync::Arc::clone(&stop))
            .context("installing signal handlers")?;
    }
    run(cfg, &stop)
}

/// iceoryx2 failing to send or receive `what`.
fn transport(what: &str, e: &dyn std::fmt::Debug) -> anyhow::Error {
    anyhow::anyhow!("iceoryx2: {what}: {e:?}")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(point: [f64; 3], normal: [f64; 3], force: f64) -> Target {
        Target {
            point: Vector3::from(point),
            normal: Vector3::from(normal).normalize(),
            force,
        }
    }

    #[test]
    fn on_target_it_stands_still() {
        let t = at([0.01, 0.0, -0.007], [0.0, 0.0, -1.0], 2.0);
        assert_eq!(desired_twist(&t, &t), Action::zeros());
    }

    #[test]
    fn a_target_along_the_finger_is_reached_by_sliding_the_other_way() {
        // Same normal: no roll; the contact is 3 mm behind the target along x, so the finger
        // moves toward -x and the contact on the skin toward +x.
        let now = at([0.007, 0.0, -0.007], [0.0, 0.0, -1.0], 2.0);
        let target = at([0.010, 0.0, -0.007], [0.0, 0.0, -1.0], 2.0);
        let a = desired_twist(&now, &target);
        assert!(a[0] < 0.0 && a[1].abs() < 1e-15 && a[2].abs() < 1e-15);
        assert!(a.fixed_rows::<3>(3).norm() < 1e-15);
    }

    #[test]
    fn a_target_around_the_finger_is_reached_by_rolling_about_the_contact() {
        // The target's normal is turned about +x from the contact's: roll about x.
        let th: f64 = 0.3;
        let now = at([0.01, 0.0, -0.007], [0.0, 0.0, -1.0], 2.0);
        let target = at(
            [0.01, 0.007 * th.sin(), -0.007 * th.cos()],
            [0.0, th.sin(), -th.cos()],
            2.0,
        );
        let a = desired_twist(&now, &target);
        let w = a.fixed_rows::<3>(3);
        assert!(w.y.abs() < 1e-12 && w.z.abs() < 1e-12 && w.x.abs() > 0.1);
        // Rotating R n* toward n: d/dt (n*) = ω × n* points at n.
        let dn = Vector3::new(w.x, w.y, w.z).cross(&target.normal);
        assert!(dn.dot(&(now.normal - target.normal)) > 0.0);
        // The contact point itself does not move: v = c × ω (plus the slide, which is along x
        // only and zero here).
        let v = Vector3::new(a[0], a[1], a[2]);
        let expect = now.point.cross(&Vector3::new(w.x, w.y, w.z));
        assert!((v - expect).norm() < 1e-12, "{v:?} vs {expect:?}");
    }

    #[test]
    fn too_much_force_backs_off_along_the_normal() {
        let now = at([0.01, 0.0, -0.007], [0.0, 0.0, -1.0], 3.0);
        let target = at([0.01, 0.0, -0.007], [0.0, 0.0, -1.0], 2.0);
        let a = desired_twist(&now, &target);
        // The outward normal is -z: backing off is +z.
        assert!(a[2] > 0.0);
    }

    /// The law on the simulated world itself (no processes): from a contact rolled far to the
    /// side back to one under the pad.
    #[test]
    fn rolling_back_from_the_side_keeps_contact_and_reaches_the_target() {
        let cfg = SimConfig::default();
        let mut w = crate::world::World::new(&cfg).expect("world");
        let mut o = Oracle::new(ServoParams::default());
        o.enabled = true;
        w.place_contact(-0.0055, -0.0125, 2.17)
            .expect("target placement");
        let (_, goal) = w.sample(0);
        o.target = Target::of(&goal);
        assert!(o.target.is_some());
        w.place_contact(-0.0055, 0.678, 2.17)
            .expect("start placement");
        let mut xi = Action::zeros();
        let mut trace = Vec::new();
        for _ in 0..3000 {
            if w.is_sample_tick() {
                let (_, truth) = w.sample(w.time_ns());
                let r = w.peek_robot_state(0).ee_rotation;
                o.r_e = Some(Matrix3::from_row_slice(&r));
                xi = o.cycle(&truth).0;
                trace.push((truth.normal_force, truth.contact_point, o.last_command));
            }
            w.step(&xi);
        }
        let t = o.target.expect("target");
        let (force, point, _) = trace[trace.len() - 1];
        let lost = trace.iter().position(|(f, _, _)| *f == 0.0);
        assert!(
            lost.is_none(),
            "contact lost at sample {lost:?}: {:?}",
            &trace[..lost.unwrap_or(0).min(trace.len()).min(40)]
        );
        let e = (Vector3::from(point) - t.point).norm();
        assert!(e < 0.5e-3, "{e} m from the target, force {force}");
    }

    #[test]
    fn cycles_follow_target_enable_and_contact() {
        let mut o = Oracle::new(ServoParams::default());
        o.r_e = Some(Matrix3::identity());
        let mut truth = GroundTruth {
            seq: 1,
            timestamp_ns: 0,
            sample_seq: 1,
            in_contact: 1,
            contact_regions: 1,
            contact_point: [0.01, 0.0, -0.007],
            contact_normal: [0.0, 0.0, -1.0],
            normal_force: 2.0,
            penetration: 1e-3,
        };
        assert_eq!(o.cycle(&truth).1, ServoStateCode::Idle);
        let req = ControlRequest::new(1, ControlKind::SetTargetCapture);
        assert_eq!(o.serve(&req).0, ControlStatus::Ok);
        assert_eq!(o.cycle(&truth).1, ServoStateCode::Idle);
        assert_eq!(
            o.serve(&ControlRequest::new(2, ControlKind::Enable)).0,
            ControlStatus::Ok
        );
        truth.contact_point[0] = 0.007;
        let (twist, state, _) = o.cycle(&truth);
        assert_eq!(state, ServoStateCode::Servoing);
        assert!(twist[0] < 0.0);
        truth.in_contact = 0;
        assert_eq!(o.cycle(&truth).1, ServoStateCode::NoContact);
        assert_eq!(
            o.serve(&ControlRequest::new(3, ControlKind::LoadModel)).0,
            ControlStatus::Refused
        );
    }
}
