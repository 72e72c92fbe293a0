//! `tactilectl record summary FILE`: what a flight recording of `tactiled` holds (duration,
//! cycles, states visited, misses, latency and compute percentiles, events, drops, models), from
//! the file alone.

use std::collections::BTreeMap;
use std::path::Path;

use serde_json::{Value, json};
use tactile_recording::{FlightEventKind, Record, Recording};

use crate::format::state_name;

/// The summary of one recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    /// The file.
    pub file: String,
    /// Who wrote it.
    pub producer: String,
    /// First to last cycle (s).
    pub duration_s: f64,
    /// Cycle records.
    pub cycles: u64,
    /// Cycles per state name.
    pub states: BTreeMap<String, u64>,
    /// Deadline misses, as the daemon counts them: cycles without a sample in time, and samples
    /// answered because their robot state was too old.
    pub misses: u64,
    /// Cycles the servo step ran in.
    pub stepped: u64,
    /// Latency percentiles (p50, p90, p99, max; µs) over the cycles that have one (none when
    /// the stamps are not on the daemon's clock, as in lockstep simulation).
    pub latency_us: Option<[f64; 4]>,
    /// Compute time percentiles of the servo step (p50, p90, p99, max; µs).
    pub compute_us: Option<[f64; 4]>,
    /// Keyframes.
    pub keyframes: u64,
    /// Events per kind.
    pub events: BTreeMap<String, u64>,
    /// Records the recorder dropped.
    pub dropped: u64,
    /// Models carried (attachment names).
    pub models: Vec<String>,
    /// Where the file is cut short or damaged.
    pub damage: Option<String>,
}

/// Nearest-rank percentiles p50, p90, p99 and the maximum of `v` (sorted here), in µs.
fn percentiles(mut v: Vec<u64>) -> Option<[f64; 4]> {
    if v.is_empty() {
        return None;
    }
    v.sort_unstable();
    let at = |p: f64| {
        let rank = ((p * v.len() as f64).ceil() as usize).clamp(1, v.len());
        v[rank - 1] as f64 / 1e3
    };
    Some([at(0.50), at(0.90), at(0.99), v[v.len() - 1] as f64 / 1e3])
}

/// Summarise the recording at `path`.
pub fn summarise(path: &Path) -> Result<Summary, String> {
    let rec = Recording::read(path).map_err(|e| e.to_string())?;
    let mut s = Summary {
        file: path.display().to_string(),
        producer: rec.header.producer.clone(),
        duration_s: 0.0,
        cycles: 0,
        states: BTreeMap::new(),
        misses: 0,
        stepped: 0,
        latency_us: None,
        compute_us: None,
        keyframes: 0,
        events: BTreeMap::new(),
        dropped: 0,
        models: rec.attachments.iter().map(|a| a.name.clone()).collect(),
        damage: rec.damage.as_ref().map(|d| d.to_string()),
    };
    let (mut first, mut last) = (None, 0u64);
    let (mut latency, mut compute) = (Vec::new(), Vec::new());
    for r in &rec.records {
        match r {
            Record::Cycle(c) => {
                s.cycles += 1;
                first.get_or_insert(c.time_ns);
                last = c.time_ns;
                *s.states.entry(state_name(c.state)).or_insert(0) += 1;
                if c.sample.is_none()
                    || c.reason == tactile_ipc::ServoReason::RobotStateStale as u32
                {
                    s.misses += 1;
                }
                if c.stepped {
                    s.stepped += 1;
                    compute.push(c.compute_ns);
                }
                if c.latency_ns > 0 {
                    latency.push(c.latency_ns);
                }
            }
            Record::Event(e) => {
                if e.event == FlightEventKind::Dropped {
                    s.dropped += e.count.unwrap_or(0);
                }
                let name = serde_json::to_value(e.event)
                    .ok()
                    .and_then(|v| v.as_str().map(str::to_owned))
                    .unwrap_or_default();
                *s.events.entry(name).or_insert(0) += 1;
            }
            Record::Keyframe(_) => s.keyframes += 1,
            _ => {}
        }
    }
    if s.cycles == 0 {
        return Err(format!(
            "{}: no /flight/cycle records: not a flight recording of tactiled (its producer: \"{}\")",
            s.file, s.producer
        ));
    }
    s.duration_s = last.saturating_sub(first.unwrap_or(last)) as f64 * 1e-9;
    s.latency_us = percentiles(latency);
    s.compute_us = percentiles(compute);
    Ok(s)
}

fn pct_json(p: Option<[f64; 4]>) -> Value {
    match p {
        Some([p50, p90, p99, max]) => json!({"p50": p50, "p90": p90, "p99": p99, "max": max}),
        None => Value::Null,
    }
}

/// The summary as JSON.
pub fn summary_json(s: &Summary) -> Value {
    json!({
        "file": s.file,
        "producer": s.producer,
        "duration_s": s.duration_s,
        "cycles": s.cycles,
        "states": s.states,
        "deadline_misses": s.misses,
        "stepped": s.stepped,
        "latency_us": pct_json(s.latency_us),
        "compute_us": pct_json(s.compute_us),
        "keyframes": s.keyframes,
        "events": s.events,
        "dropped_records": s.dropped,
        "models": s.models,
        "damage": s.damage,
    })
}

/// The summary as text.
pub fn summary_text(s: &Summary) -> String {
    let pct = |p: Option<[f64; 4]>| match p {
        Some([p50, p90, p99, max]) => {
            format!("p50 {p50:.1}  p90 {p90:.1}  p99 {p99:.1}  max {max:.1} µs")
        }
        None => "none (the sample stamps are not on the daemon's clock)".to_owned(),
    };
    let states: Vec<String> = s.states.iter().map(|(k, v)| format!("{k} {v}")).collect();
    let events: Vec<String> = s.events.iter().map(|(k, v)| format!("{k} {v}")).collect();
    let mut out = format!(
        "{}\n  producer   {}\n  duration   {:.2} s, {} cycles ({} stepped), {} keyframes\n  states     {}\n  misses     {}\n  latency    {}\n  compute    {}\n  events     {}\n  dropped    {} records\n  models     {}",
        s.file,
        s.producer,
        s.duration_s,
        s.cycles,
        s.stepped,
        s.keyframes,
        states.join(", "),
        s.misses,
        pct(s.latency_us),
        s.compute_us
            .map_or_else(|| "no steps".to_owned(), |p| pct(Some(p))),
        if events.is_empty() {
            "none".to_owned()
        } else {
            events.join(", ")
        },
        s.dropped,
        if s.models.is_empty() {
            "none".to_owned()
        } else {
            s.models.join(", ")
        },
    );
    if let Some(d) = &s.damage {
        out.push_str(&format!("\n  ends       {d}"));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_nearest_rank() {
        assert_eq!(percentiles(vec![]), None);
        let v: Vec<u64> = (1..=100).map(|i| i * 1000).collect();
        assert_eq!(percentiles(v), Some([50.0, 90.0, 99.0, 100.0]));
        assert_eq!(percentiles(vec![7000]), Some([7.0, 7.0, 7.0, 7.0]));
    }
}
