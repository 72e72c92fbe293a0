//! Text and JSON views of the daemon's messages. Pure functions: no I/O.
//!
//! JSON conventions (the same for every command, see `client/README.md`): enumerations appear as
//! a lower-case name (`"servoing"`) beside their wire code (`"state_code": 1`); a value the
//! daemon marks as absent (a NaN target, a zero model hash) is `null`; durations are integer
//! nanoseconds, as on the wire.

use serde_json::{Value, json};
use tactile_ipc::{
    ControlKind, ControlResponse, ControlStatus, DynamicsCode, MESSAGE_CAPACITY, MethodCode,
    ServoStateCode, ServoStatus,
};

/// The name of a [`ControlKind`] wire value (`"enable"`, `"set_target_latent"`, ...), or
/// `unknown_<n>`.
pub fn kind_name(kind: u32) -> String {
    ControlKind::name_of(kind).into_owned()
}

/// The name of a [`ServoStateCode`] wire value (`"idle"`, `"servoing"`, `"no_contact"`,
/// `"target_reached"`, `"fault"`), or `unknown_<n>`.
pub fn state_name(state: u32) -> String {
    ServoStateCode::name_of(state).into_owned()
}

/// The name of a [`ControlStatus`] wire value (`"ok"`, `"refused"`, `"error"`), or
/// `unknown_<n>`.
pub fn status_name(status: u32) -> String {
    ControlStatus::name_of(status).into_owned()
}

/// Model dynamics code: `"NL"`, `"LL"`, `None` for 0 (no model), `unknown_<n>` otherwise.
pub fn dynamics_name(code: u32) -> Option<String> {
    (code != 0).then(|| DynamicsCode::name_of(code).into_owned())
}

/// Model inverse-dynamics code: `"NJ"`, `"LL"`, `"NG"`, `None` for 0 (no model).
pub fn method_name(code: u32) -> Option<String> {
    (code != 0).then(|| MethodCode::name_of(code).into_owned())
}

/// A content hash in lower-case hex, or `None` when it is all zero (no model).
pub fn hash_hex(hash: &[u8; 32]) -> Option<String> {
    if hash.iter().all(|b| *b == 0) {
        return None;
    }
    Some(hex::encode(hash))
}

/// The daemon's message text (or a note when it is not UTF-8).
pub fn message(resp: &ControlResponse) -> String {
    match resp.message.as_str() {
        Ok(s) => s.to_owned(),
        Err(_) => format!("<message is not UTF-8 ({MESSAGE_CAPACITY} bytes)>"),
    }
}

fn vec_text(v: &[f64], decimals: usize) -> String {
    let parts: Vec<String> = v.iter().map(|x| format!("{x:.decimals$}")).collect();
    format!("[{}]", parts.join(", "))
}

fn us(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1000.0)
}

fn target_of(resp: &ControlResponse) -> Option<[f64; 3]> {
    resp.target
        .iter()
        .all(|x| x.is_finite())
        .then_some(resp.target)
}

fn has_model(resp: &ControlResponse) -> bool {
    resp.model_dynamics != 0 || resp.model_method != 0 || hash_hex(&resp.model_hash).is_some()
}

fn percentiles_json(p: &[u64; 4]) -> Value {
    json!({ "p50": p[0], "p99": p[1], "p99_9": p[2], "max": p[3] })
}

/// A [`ServoStatus`] as a JSON object: `seq`, `timestamp_ns`, `sample_seq`, `state` (name),
/// `state_code`, `reason`, `enabled`, `has_target` (booleans), `latent`, `target` (`null`
/// without a target), `latent_error` (`null` when not finite), `pressure`, `twist`, `cycles`,
/// `deadline_misses`, `rejected_samples`, `state_changes`, `compute_ns`, `latency_ns`,
/// `model_hash` (hex, `null` without a model), `failed_electrodes` (their numbers, from 1) and
/// `electrode_fault` (how the lowest-numbered one failed, `null` when none did).
pub fn status_json(s: &ServoStatus) -> Value {
    json!({
        "seq": s.seq,
        "timestamp_ns": s.timestamp_ns,
        "sample_seq": s.sample_seq,
        "state": state_name(s.state),
        "state_code": s.state,
        "reason": s.reason,
        "reason_text": tactile_ipc::ServoReason::describe(s.reason),
        "enabled": s.enabled != 0,
        "has_target": s.has_target != 0,
        "latent": s.latent,
        "target": (s.has_target != 0).then_some(s.target),
        "latent_error": s.latent_error.is_finite().then_some(s.latent_error),
        "pressure": s.pressure,
        "twist": s.twist,
        "cycles": s.cycles,
        "deadline_misses": s.deadline_misses,
        "rejected_samples": s.rejected_samples,
        "state_changes": s.state_changes,
        "compute_ns": s.compute_ns,
        "latency_ns": s.latency_ns,
        "model_hash": hash_hex(&s.model_hash),
        "failed_electrodes": (0..tactile_ipc::N_ELECTRODES)
            .filter(|i| s.failed_electrodes & (1 << i) != 0)
            .map(|i| i + 1)
            .collect::<Vec<_>>(),
        "electrode_fault": (s.failed_electrodes != 0)
            .then(|| tactile_ipc::electrode_fault_text(s.electrode_fault)),
    })
}

/// The failed electrodes of a status, one line's worth.
fn electrodes_text(s: &ServoStatus) -> String {
    match tactile_ipc::failed_electrodes_text(s.failed_electrodes) {
        None => "all working".into(),
        Some(list) => format!(
            "{list} FAILED: {}; servoing without {}",
            tactile_ipc::electrode_fault_text(s.electrode_fault),
            if s.failed_electrodes.count_ones() == 1 {
                "it"
            } else {
                "them"
            }
        ),
    }
}

/// The contact's estimated place (`ServoReadings::place`, m and rad) as a status line: `-` off
/// contact or without the model's place map, `unknown` when no readings came.
pub fn place_text(place: Option<[f64; 2]>) -> String {
    let what = match place {
        None => "unknown (no readings from the daemon)".to_owned(),
        Some([u, v]) if u.is_finite() && v.is_finite() => format!(
            "u {:.2} mm, v {:.1} degrees (estimated; tactilectl target at U V)",
            u * 1e3,
            v.to_degrees()
        ),
        Some(_) => "- (not in contact, or the model carries no place map)".to_owned(),
    };
    format!("place             {what}")
}

/// The contact's estimated place as JSON: `{"u_mm": .., "v_deg": ..}`, or `null`.
pub fn place_json(place: Option<[f64; 2]>) -> Value {
    match place {
        Some([u, v]) if u.is_finite() && v.is_finite() => {
            json!({ "u_mm": u * 1e3, "v_deg": v.to_degrees() })
        }
        _ => Value::Null,
    }
}

fn yes_no(v: u8) -> &'static str {
    if v != 0 { "yes" } else { "no" }
}

/// A [`ServoStatus`] as a block of labelled lines (for `tactilectl status`).
pub fn status_text(s: &ServoStatus) -> String {
    let target = if s.has_target != 0 {
        vec_text(&s.target, 4)
    } else {
        "none".into()
    };
    let error = if s.latent_error.is_finite() {
        format!("{:.4}", s.latent_error)
    } else {
        "-".into()
    };
    let model = hash_hex(&s.model_hash).unwrap_or_else(|| "none loaded".into());
    [
        format!(
            "state             {} (reason {}: {})",
            state_name(s.state),
            s.reason,
            tactile_ipc::ServoReason::describe(s.reason)
        ),
        format!(
            "enabled           {}    has target {}",
            yes_no(s.enabled),
            yes_no(s.has_target)
        ),
        format!("latent            {}", vec_text(&s.latent, 4)),
        format!("target            {target}"),
        format!("latent error      {error}"),
        format!("pressure          {:.1} counts", s.pressure),
        format!("electrodes        {}", electrodes_text(s)),
        format!(
            "twist             v {} m/s, w {} rad/s",
            vec_text(&s.twist[..3], 5),
            vec_text(&s.twist[3..], 5)
        ),
        format!("cycles            {}", s.cycles),
        format!("deadline misses   {}", s.deadline_misses),
        format!("rejected samples  {}", s.rejected_samples),
        format!("state changes     {}", s.state_changes),
        format!("compute           {} us", us(s.compute_ns)),
        format!("latency           {} us", us(s.latency_ns)),
        format!("model hash        {model}"),
        format!("status seq        {} (sample {})", s.seq, s.sample_seq),
    ]
    .join("\n")
}

/// A [`ServoStatus`] on one line (for `tactilectl status --watch`).
pub fn status_line(s: &ServoStatus) -> String {
    let error = if s.latent_error.is_finite() {
        format!("{:.4}", s.latent_error)
    } else {
        "-".into()
    };
    format!(
        "#{} {} (reason {}: {}) enabled={} target={} latent={} err={error} p={:.1} v={} w={} \
         cycles={} misses={} rejected={} compute={}us latency={}us{}",
        s.seq,
        state_name(s.state),
        s.reason,
        tactile_ipc::ServoReason::describe(s.reason),
        yes_no(s.enabled),
        yes_no(s.has_target),
        vec_text(&s.latent, 4),
        s.pressure,
        vec_text(&s.twist[..3], 5),
        vec_text(&s.twist[3..], 5),
        s.cycles,
        s.deadline_misses,
        s.rejected_samples,
        us(s.compute_ns),
        us(s.latency_ns),
        tactile_ipc::failed_electrodes_text(s.failed_electrodes)
            .map_or_else(String::new, |l| format!(" failed={l}")),
    )
}

/// A [`ControlResponse`] as a JSON object: `request_id`, `kind` (name), `kind_code`, `status`
/// (`"ok"`, `"refused"`, `"error"`), `status_code`, `message`, `target` (`null` when none),
/// `model` (`null` when none is loaded; else `hash`, `dynamics`, `method`, `step_samples`,
/// `beta`, `contact_threshold`, `latent_min`, `latent_max`), `stats` (`cycles`,
/// `deadline_misses`, `rejected_samples`, `compute_ns` and `latency_ns` as
/// `{p50, p99, p99_9, max}`).
pub fn response_json(r: &ControlResponse) -> Value {
    let model = has_model(r).then(|| {
        json!({
            "hash": hash_hex(&r.model_hash),
            "dynamics": dynamics_name(r.model_dynamics),
            "method": method_name(r.model_method),
            "step_samples": r.model_step_samples,
            "beta": r.model_beta,
            "contact_threshold": r.model_contact_threshold,
            "latent_min": r.model_latent_min,
            "latent_max": r.model_latent_max,
        })
    });
    json!({
        "request_id": r.request_id,
        "kind": kind_name(r.kind),
        "kind_code": r.kind,
        "status": status_name(r.status),
        "status_code": r.status,
        "message": message(r),
        "target": target_of(r),
        "model": model,
        "stats": {
            "cycles": r.cycles,
            "deadline_misses": r.deadline_misses,
            "rejected_samples": r.rejected_samples,
            "compute_ns": percentiles_json(&r.compute_ns),
            "latency_ns": percentiles_json(&r.latency_ns),
        },
    })
}

/// The model fields of a response as labelled lines.
pub fn model_text(r: &ControlResponse) -> String {
    if !has_model(r) {
        return "model             none loaded".into();
    }
    let name = |n: Option<String>| n.unwrap_or_else(|| "-".into());
    let mut lines = vec![
        format!(
            "model hash        {}",
            hash_hex(&r.model_hash).unwrap_or_else(|| "-".into())
        ),
        format!(
            "dynamics          {}",
            name(dynamics_name(r.model_dynamics))
        ),
        format!("method            {}", name(method_name(r.model_method))),
        format!("step              {} samples", r.model_step_samples),
        format!("beta              {}", r.model_beta),
        format!("contact threshold {} counts", r.model_contact_threshold),
    ];
    for (axis, (lo, hi)) in ["x", "y", "z"]
        .iter()
        .zip(r.model_latent_min.iter().zip(&r.model_latent_max))
    {
        lines.push(format!("latent {axis} range    [{lo:.4}, {hi:.4}]"));
    }
    lines.join("\n")
}

/// The statistics of a response as labelled lines (times in microseconds).
pub fn stats_text(r: &ControlResponse) -> String {
    let row = |label: &str, p: &[u64; 4]| {
        format!(
            "{label:<18}{:>10}{:>10}{:>10}{:>10}",
            us(p[0]),
            us(p[1]),
            us(p[2]),
            us(p[3])
        )
    };
    [
        format!("cycles            {}", r.cycles),
        format!("deadline misses   {}", r.deadline_misses),
        format!("rejected samples  {}", r.rejected_samples),
        format!(
            "{:<18}{:>10}{:>10}{:>10}{:>10}",
            "(us)", "p50", "p99", "p99.9", "max"
        ),
        row("compute", &r.compute_ns),
        row("latency", &r.latency_ns),
    ]
    .join("\n")
}

/// The target of a response as one labelled line.
pub fn target_text(r: &ControlResponse) -> String {
    match target_of(r) {
        Some(t) => format!("target            {}", vec_text(&t, 4)),
        None => "target            none".into(),
    }
}

/// A response as text: the daemon's message (or `ok`), then the fields that matter for its
/// kind (the target after target and enable/disable requests, the model after model requests,
/// the statistics after `stats`, everything for an unknown kind).
pub fn response_text(r: &ControlResponse) -> String {
    let msg = message(r);
    let head = if msg.is_empty() {
        status_name(r.status)
    } else {
        msg
    };
    let body = match ControlKind::from_repr(r.kind) {
        Some(
            ControlKind::SetTargetCapture
            | ControlKind::SetTargetReading
            | ControlKind::SetTargetLatent
            | ControlKind::SetTargetPlace
            | ControlKind::ClearTarget
            | ControlKind::Enable
            | ControlKind::Disable,
        ) => Some(target_text(r)),
        Some(ControlKind::Calibrate | ControlKind::RecordDump) => None,
        Some(ControlKind::LoadModel | ControlKind::ModelInfo | ControlKind::ModelRollback) => {
            Some(model_text(r))
        }
        Some(ControlKind::Stats) => Some(stats_text(r)),
        None => Some(format!(
            "{}\n{}\n{}",
            target_text(r),
            model_text(r),
            stats_text(r)
        )),
    };
    match body {
        Some(b) => format!("{head}\n{b}"),
        None => head,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tactile_ipc::FixedText;

    fn status() -> ServoStatus {
        ServoStatus {
            seq: 7,
            timestamp_ns: 1_000,
            sample_seq: 6,
            state: ServoStateCode::Fault as u32,
            reason: 42,
            latent: [0.1, -0.2, 0.3],
            target: [f64::NAN; 3],
            latent_error: f64::NAN,
            pressure: 123.25,
            twist: [0.001, 0.0, -0.002, 0.0, 0.05, 0.0],
            has_target: 0,
            enabled: 1,
            electrode_fault: 0,
            _reserved: 0,
            failed_electrodes: 0,
            cycles: 1000,
            deadline_misses: 2,
            rejected_samples: 3,
            state_changes: 4,
            compute_ns: 12_345,
            latency_ns: 456_789,
            model_hash: [0xab; 32],
        }
    }

    fn response(kind: ControlKind, status: ControlStatus) -> ControlResponse {
        ControlResponse {
            model_hash: [1; 32],
            model_dynamics: 1,
            model_method: 3,
            model_step_samples: 5,
            model_beta: 0.5,
            model_contact_threshold: 40.0,
            model_latent_min: [-1.0, -2.0, -3.0],
            model_latent_max: [1.0, 2.0, 3.0],
            cycles: 10,
            deadline_misses: 1,
            compute_ns: [1_000, 2_000, 3_000, 4_000],
            latency_ns: [10_000, 20_000, 30_000, 40_000],
            ..ControlResponse::to(9, kind as u32, status, "model loaded")
        }
    }

    #[test]
    fn status_json_has_every_field_and_nulls_for_absent_values() {
        let v = status_json(&status());
        for key in [
            "seq",
            "timestamp_ns",
            "sample_seq",
            "state",
            "state_code",
            "reason",
            "reason_text",
            "enabled",
            "has_target",
            "latent",
            "target",
            "latent_error",
            "pressure",
            "twist",
            "cycles",
            "deadline_misses",
            "rejected_samples",
            "state_changes",
            "compute_ns",
            "latency_ns",
            "model_hash",
            "failed_electrodes",
            "electrode_fault",
        ] {
            assert!(v.get(key).is_some(), "missing {key}: {v}");
        }
        assert_eq!(v["state"], "fault");
        assert_eq!(v["state_code"], 4);
        assert_eq!(v["reason"], 42);
        assert_eq!(v["enabled"], true);
        assert_eq!(v["has_target"], false);
        assert!(v["target"].is_null());
        assert!(v["latent_error"].is_null());
        assert_eq!(v["latent"][1], -0.2);
        assert_eq!(v["twist"].as_array().map(Vec::len), Some(6));
        assert_eq!(v["model_hash"], "ab".repeat(32));
        // It prints as one valid line of JSON.
        let line = v.to_string();
        assert!(!line.contains('\n'));
        let back: Value = serde_json::from_str(&line).expect("valid JSON");
        assert_eq!(back, v);
    }

    #[test]
    fn status_text_prints_the_state_and_reason_code() {
        let s = status();
        let text = status_text(&s);
        assert!(text.contains("fault (reason 42: unknown)"), "{text}");
        assert!(text.contains("target            none"), "{text}");
        assert!(text.contains("12.3 us"), "{text}");
        let line = status_line(&s);
        assert!(line.contains("fault (reason 42: unknown)"), "{line}");
        assert!(!line.contains('\n'));
        let mut t = s;
        t.has_target = 1;
        t.target = [1.0, 2.0, 3.0];
        t.latent_error = 0.5;
        t.model_hash = [0; 32];
        t.state = 99;
        let text = status_text(&t);
        assert!(text.contains("[1.0000, 2.0000, 3.0000]"), "{text}");
        assert!(text.contains("unknown_99 (reason 42: unknown)"), "{text}");
        assert!(text.contains("none loaded"), "{text}");
        assert_eq!(status_json(&t)["latent_error"], 0.5);
    }

    #[test]
    fn response_json_names_kind_status_model_and_stats() {
        let v = response_json(&response(ControlKind::ModelInfo, ControlStatus::Ok));
        assert_eq!(v["kind"], "model_info");
        assert_eq!(v["status"], "ok");
        assert_eq!(v["message"], "model loaded");
        assert!(v["target"].is_null());
        assert_eq!(v["model"]["dynamics"], "NL");
        assert_eq!(v["model"]["method"], "NG");
        assert_eq!(v["model"]["hash"], "01".repeat(32));
        assert_eq!(v["model"]["latent_max"][2], 3.0);
        assert_eq!(v["stats"]["compute_ns"]["p99_9"], 3_000);
        assert_eq!(v["stats"]["latency_ns"]["max"], 40_000);

        let mut none = response(ControlKind::Enable, ControlStatus::Refused);
        none.model_hash = [0; 32];
        none.model_dynamics = 0;
        none.model_method = 0;
        none.target = [0.1, 0.2, 0.3];
        let v = response_json(&none);
        assert_eq!(v["status"], "refused");
        assert!(v["model"].is_null());
        assert_eq!(v["target"][0], 0.1);
    }

    #[test]
    fn response_text_shows_the_fields_of_its_kind() {
        let info = response_text(&response(ControlKind::ModelInfo, ControlStatus::Ok));
        assert!(info.starts_with("model loaded\n"), "{info}");
        assert!(info.contains("dynamics          NL"), "{info}");
        assert!(info.contains("method            NG"), "{info}");
        assert!(
            info.contains("latent z range    [-3.0000, 3.0000]"),
            "{info}"
        );
        let stats = response_text(&response(ControlKind::Stats, ControlStatus::Ok));
        assert!(stats.contains("p99.9"), "{stats}");
        assert!(stats.contains("compute"), "{stats}");
        assert!(stats.contains("3.0"), "{stats}");
        let mut en = response(ControlKind::Enable, ControlStatus::Ok);
        en.message = FixedText::empty();
        let text = response_text(&en);
        assert_eq!(text, "ok\ntarget            none");
        let cal = response_text(&response(ControlKind::Calibrate, ControlStatus::Ok));
        assert_eq!(cal, "model loaded");
    }

    #[test]
    fn names_cover_every_code() {
        assert_eq!(kind_name(3), "set_target_latent");
        assert_eq!(kind_name(77), "unknown_77");
        assert_eq!(state_name(2), "no_contact");
        assert_eq!(status_name(2), "error");
        assert_eq!(dynamics_name(0), None);
        assert_eq!(method_name(2).as_deref(), Some("LL"));
        assert_eq!(hash_hex(&[0; 32]), None);
    }
}
