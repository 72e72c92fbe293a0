//! Requests of the control service: each validated here, what the loop must do queued as a
//! command.

use std::path::Path;

use hdrhistogram::Histogram;

use tactile_core::dynamics::Dynamics;
use tactile_core::dynamics::Method;

use tactile_core::place::PlaceMap;
use tactile_core::{Latent, Reading};
use tactile_ipc::{
    ControlKind, ControlRequest, ControlResponse, ControlStatus, DynamicsCode, FixedText,
    MethodCode,
};

use super::{Control, Refusal};
use crate::shared::{Cmd, Reason};

/// What a target was given as.
#[derive(Debug, Clone, Copy)]
pub(super) enum TargetSource {
    /// A reading (captured or sent): re-encoded by a new model.
    Reading(Reading),
    /// A place on the skin and a pressure (`u` m, `v` rad, counts or NaN): mapped again by a
    /// new model's place map.
    Place([f64; 3]),
    /// A latent point: meaningless under another encoder.
    Latent,
}

/// The latent state `map` gives place `[u, v, pressure]` (a NaN pressure: the typical one
/// there).
pub(super) fn resolve_place(
    map: &PlaceMap,
    [u, v, p]: [f64; 3],
) -> Result<tactile_core::place::Resolved, tactile_core::place::PlaceError> {
    map.latent_at(u, v, (!p.is_nan()).then_some(p))
}

/// A number for a message: plain with `decimals` when it is of a reasonable size, else in
/// scientific notation (`1e308`, not 309 digits), so refusals fit their field.
pub fn num(x: f64, decimals: usize) -> String {
    if x.is_finite() && (x == 0.0 || (1e-3..1e6).contains(&x.abs())) {
        format!("{x:.decimals$}")
    } else {
        format!("{x:.3e}")
    }
}

impl Control {
    /// Answer one request, as [`Control::run`] does for each it receives (public so that the
    /// fuzz target and tests can call it without a client).
    pub fn handle(&mut self, req: &ControlRequest) -> ControlResponse {
        // The statistics as the request found them; the model and target as it left them.
        let before = self.response(req.request_id, req.kind);
        let outcome = match ControlKind::from_repr(req.kind) {
            // Reserved means zero: a later version may give it a meaning, and a client that
            // sets it expects one this daemon does not know.
            _ if req._reserved != 0 => Err(Refusal::refused(format!(
                "the request's reserved field is {:#x}, not 0: a client of another version of \
                 the protocol? (ipc/README.md)",
                req._reserved
            ))),
            None => Err(Refusal::refused(format!(
                "unknown request kind {}; see ipc/README.md for ControlKind",
                req.kind
            ))),
            Some(kind) => self.serve(kind, req),
        };
        let (status, message) = match outcome {
            Ok(message) => (ControlStatus::Ok, message),
            Err(Refusal { status, message }) => (status, message),
        };
        ControlResponse {
            status: status as u32,
            message: FixedText::truncated(&message),
            cycles: before.cycles,
            deadline_misses: before.deadline_misses,
            rejected_samples: before.rejected_samples,
            compute_ns: before.compute_ns,
            latency_ns: before.latency_ns,
            ..self.response(req.request_id, req.kind)
        }
    }

    /// [`ControlKind::SetTargetPlace`]: the latent state the model's place map gives `place`
    /// (`u` m, `v` rad, pressure counts or NaN).
    pub(super) fn target_place(&mut self, place: [f64; 3]) -> Result<String, Refusal> {
        let Some(m) = &self.model else {
            return Err(Refusal::refused(
                "no model is loaded; load one first (tactilectl model load PATH)",
            ));
        };
        let Some(map) = &m.model.places else {
            return Err(Refusal::refused(
                "the model carries no place map (made before models had one, or of a sensor \
                 whose skin coordinates a contact point does not give, as a flat pad's yaw): \
                 retrain it with tactile-train, or touch the target and capture it",
            ));
        };
        let r = resolve_place(map, place).map_err(|e| Refusal::refused(e.to_string()))?;
        self.check_target(&r.latent)?;
        self.send(Cmd::SetTarget(r.latent))?;
        self.target = Some((r.latent, TargetSource::Place(place)));
        Ok(format!(
            "target at u {} mm, v {} degrees, pressure {} counts (demonstrated there: {} to {}): \
             latent [{:.3}, {:.3}, {:.3}]",
            num(place[0] * 1e3, 2),
            num(place[1].to_degrees(), 1),
            num(r.pressure, 1),
            num(r.range[0], 1),
            num(r.range[1], 1),
            r.latent.x,
            r.latent.y,
            r.latent.z
        ))
    }

    pub(super) fn check_target(&self, z: &Latent) -> Result<(), Refusal> {
        let Some(m) = &self.model else {
            return Err(Refusal::refused(
                "no model is loaded; load one first (tactilectl model load PATH)",
            ));
        };
        if !z.iter().all(|v| v.is_finite()) {
            return Err(Refusal::refused("the target is not finite"));
        }
        if !m
            .model
            .latent_in_range(z, self.cfg.servo.target_range_margin)
        {
            return Err(Refusal::refused({
                let (lo, hi) = (&m.model.meta.latent_min, &m.model.meta.latent_max);
                format!(
                    "target [{}, {}, {}] is outside the model's latent range [{}..{}, {}..{}, \
                         {}..{}] widened by {} of its span",
                    num(z.x, 3),
                    num(z.y, 3),
                    num(z.z, 3),
                    num(lo[0], 3),
                    num(hi[0], 3),
                    num(lo[1], 3),
                    num(hi[1], 3),
                    num(lo[2], 3),
                    num(hi[2], 3),
                    self.cfg.servo.target_range_margin
                )
            }));
        }
        Ok(())
    }

    #[allow(
        clippy::too_many_lines,
        reason = "one arm per control request kind, each with its own checks, in the order of ipc::ControlKind."
    )]
    pub(super) fn serve(
        &mut self,
        kind: ControlKind,
        req: &ControlRequest,
    ) -> Result<String, Refusal> {
        match kind {
            ControlKind::SetTargetCapture => {
                let Some(r) = self.last else {
                    return Err(Refusal::refused("no tactile sample has arrived yet"));
                };
                if r.reason == Reason::Calibrating as u32 {
                    return Err(Refusal::refused(
                        "offsets are still being calibrated; try again in a second",
                    ));
                }
                if self.model.is_none() {
                    return Err(Refusal::refused(
                        "no model is loaded; load one first (tactilectl model load PATH)",
                    ));
                }
                if !r.in_contact {
                    return Err(Refusal::refused(format!(
                        "not in contact (pressure {:.1} counts is below the model's threshold); touch the target first",
                        r.pressure
                    )));
                }
                let reading = Reading::from_column_slice(&r.filtered);
                let z = Latent::from(r.latent);
                self.check_target(&z)?;
                self.send(Cmd::SetTarget(z))?;
                self.target = Some((z, TargetSource::Reading(reading)));
                Ok(format!(
                    "target captured at latent [{:.3}, {:.3}, {:.3}]",
                    z.x, z.y, z.z
                ))
            }
            ControlKind::SetTargetReading => {
                let reading = Reading::from_column_slice(&req.reading);
                if !reading.iter().all(|v| v.is_finite()) {
                    return Err(Refusal::refused("the reading has non-finite values"));
                }
                let Some(m) = &self.model else {
                    return Err(Refusal::refused(
                        "no model is loaded; load one first (tactilectl model load PATH)",
                    ));
                };
                let z = m.model.encode(&reading);
                self.check_target(&z)?;
                self.send(Cmd::SetTarget(z))?;
                self.target = Some((z, TargetSource::Reading(reading)));
                Ok(format!(
                    "target set from the reading: latent [{:.3}, {:.3}, {:.3}]",
                    z.x, z.y, z.z
                ))
            }
            ControlKind::SetTargetLatent => {
                let z = Latent::from(req.latent);
                self.check_target(&z)?;
                self.send(Cmd::SetTarget(z))?;
                self.target = Some((z, TargetSource::Latent));
                Ok(format!(
                    "target set at latent [{:.3}, {:.3}, {:.3}]",
                    z.x, z.y, z.z
                ))
            }
            ControlKind::SetTargetPlace => self.target_place(req.place),
            ControlKind::ClearTarget => {
                self.send(Cmd::ClearTarget)?;
                self.target = None;
                Ok("target cleared".into())
            }
            ControlKind::Enable => {
                self.send(Cmd::Enable(true))?;
                Ok(if self.target.is_some() {
                    "enabled: servoing toward the target"
                } else {
                    "enabled; set a target to start servoing"
                }
                .into())
            }
            ControlKind::Disable => {
                self.send(Cmd::Enable(false))?;
                Ok("disabled: zero twist".into())
            }
            ControlKind::Calibrate => {
                match &self.last {
                    None => {
                        return Err(Refusal::refused("no tactile sample has arrived yet"));
                    }
                    Some(r) if r.in_contact => {
                        return Err(Refusal::refused(format!(
                            "in contact (pressure {:.1} counts): lift the finger off before calibrating",
                            r.pressure
                        )));
                    }
                    _ => {}
                }
                let n = self.cfg.servo.calibration_samples;
                self.send(Cmd::Calibrate(n))?;
                Ok(format!(
                    "calibrating offsets over the next {n} samples (zero twist meanwhile)"
                ))
            }
            ControlKind::LoadModel => {
                let path = req
                    .path
                    .as_str()
                    .map_err(|_| Refusal::refused("the path is not UTF-8"))?;
                if path.is_empty() {
                    return Err(Refusal::refused("no path given"));
                }
                let loaded = self.load_bounded(Path::new(path))?;
                let h = hex::encode(loaded.hash);
                self.swap(loaded)?;
                Ok(format!("model {h} loaded from {path}"))
            }
            ControlKind::ModelRollback => {
                let Some(previous) = self.previous.clone() else {
                    return Err(Refusal::refused(
                        "no model ran before the one in use since the daemon started",
                    ));
                };
                let current = self.model.as_ref().map(|m| hex::encode(m.hash));
                let h = hex::encode(previous.hash);
                self.swap(previous)?;
                Ok(format!(
                    "model {h} put back (it replaces {}; rollback again to undo)",
                    current.as_deref().unwrap_or("none")
                ))
            }
            ControlKind::ModelInfo => Ok(match &self.model {
                Some(m) => {
                    let (p, source) = Self::params_of(&self.cfg, Some(m));
                    let scale = p.tuning.action_scale.map(|v| format!("{v:.3}"));
                    // The hash is in `model_hash`; the message has room for the rest, the
                    // validation first (a warning must not be cut off).
                    let validation = match &m.model.meta.validation {
                        Some(v) if v.trusted() => format!("agreement {:.3}", v.agreement),
                        Some(v) => format!(
                            "WARNING agreement {:.3} < {}: expect under 90 % of targets; \
                             train again",
                            v.agreement,
                            tactile_core::model::TRUSTED_AGREEMENT
                        ),
                        None => "not validated (made before models were)".to_owned(),
                    };
                    format!(
                        "{validation}; action_scale [{}] from {}; {}",
                        scale.join(", "),
                        source.as_str(),
                        m.model.meta.description
                    )
                }
                None => "no model loaded".into(),
            }),
            ControlKind::Stats => Ok(format!(
                "{} cycles, {} deadline misses, {} samples refused, {} model updates refused, {} \
                 calibrations, {} automatic re-tares, {}",
                self.last.map_or(0, |r| r.cycles),
                self.last.map_or(0, |r| r.misses),
                self.last.map_or(0, |r| r.rejected),
                self.refused_updates,
                self.last.map_or(0, |r| r.calibrations),
                self.last.map_or(0, |r| r.retares),
                match &self.flight {
                    Some(f) => format!("{} flight records dropped", f.dropped()),
                    None => "flight recorder off".to_owned(),
                }
            )),
            ControlKind::RecordDump => match &self.flight {
                None => Err(Refusal::refused(
                    "the flight recorder is off; set [recorder] mode = \"ring\" or \"continuous\" \
                     in the daemon's configuration and restart it",
                )),
                Some(f) => f
                    .dump(&self.cfg.recorder.dir, &|| self.beat())
                    .map(|p| format!("flight recording written to {}", p.display()))
                    .map_err(|e| Refusal::error(e.to_string())),
            },
        }
    }

    pub(super) fn response(&self, request_id: u64, kind: u32) -> ControlResponse {
        let pct = |h: &Histogram<u64>| {
            if h.is_empty() {
                [0; 4]
            } else {
                [
                    h.value_at_quantile(0.5),
                    h.value_at_quantile(0.99),
                    h.value_at_quantile(0.999),
                    h.max(),
                ]
            }
        };
        let (hash, dynamics, method, step, beta, threshold, lo, hi) = match &self.model {
            Some(m) => {
                let meta = &m.model.meta;
                let method = self.method().unwrap_or(meta.inverse_dynamics);
                (
                    m.hash,
                    match m.model.dynamics {
                        Dynamics::NonLinear(_) => DynamicsCode::NonLinear,
                        Dynamics::LocallyLinear(_) => DynamicsCode::LocallyLinear,
                    } as u32,
                    match method {
                        Method::NeuralJacobian => MethodCode::NeuralJacobian,
                        Method::LocallyLinear => MethodCode::LocallyLinear,
                        Method::NegativeGradient => MethodCode::NegativeGradient,
                    } as u32,
                    meta.step_samples,
                    meta.beta,
                    meta.contact_threshold,
                    meta.latent_min,
                    meta.latent_max,
                )
            }
            None => ([0; 32], 0, 0, 0, 0.0, 0.0, [0.0; 3], [0.0; 3]),
        };
        let t = self.target.map_or([f64::NAN; 3], |(z, _)| [z.x, z.y, z.z]);
        ControlResponse {
            model_hash: hash,
            model_dynamics: dynamics,
            model_method: method,
            model_step_samples: step,
            model_beta: beta,
            model_contact_threshold: threshold,
            model_latent_min: lo,
            model_latent_max: hi,
            target: t,
            cycles: self.last.map_or(0, |r| r.cycles),
            deadline_misses: self.last.map_or(0, |r| r.misses),
            rejected_samples: self.last.map_or(0, |r| r.rejected),
            compute_ns: pct(&self.compute),
            latency_ns: pct(&self.latency),
            ..ControlResponse::to(request_id, kind, ControlStatus::Ok, "")
        }
    }
}
