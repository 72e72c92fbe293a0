//! `tactile-bench --short all` completes on this machine and every figure it reports is a finite
//! number: the benchmark harness itself is tested, not the speed of the machine (no test asserts
//! a time; the figures are in docs/BENCHMARKS.md, from full runs).
//!
//! It runs the real thing in short: `tactiled` and the bare echo as processes over real iceoryx2
//! services (prefixes of their own), the simulator's clock, the loop's allocations,
//! `tactile-train` and `tactile-sim demos` as processes.

use std::io::Read;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use tactile_tests::{binary, workspace_root};

/// Every number in `v`, with its path; a `null` (serde_json's NaN or infinity) is an error.
fn numbers(
    v: &serde_json::Value,
    path: &str,
    out: &mut Vec<(String, f64)>,
    nulls: &mut Vec<String>,
) {
    match v {
        serde_json::Value::Null => nulls.push(path.to_owned()),
        serde_json::Value::Number(n) => out.push((path.to_owned(), n.as_f64().unwrap_or(f64::NAN))),
        serde_json::Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                numbers(x, &format!("{path}[{i}]"), out, nulls);
            }
        }
        serde_json::Value::Object(o) => {
            for (k, x) in o {
                numbers(x, &format!("{path}.{k}"), out, nulls);
            }
        }
        _ => {}
    }
}

#[test]
fn the_short_benchmark_completes_with_finite_figures() {
    let bench = binary("tactile-bench").expect("tactile-bench");
    // The binaries it starts, in the same profile, beside it.
    for b in ["tactiled", "tactile-sim", "tactile-train"] {
        binary(b).expect(b);
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let mut child = Command::new(&bench)
        .current_dir(workspace_root())
        .args(["--short", "--out"])
        .arg(dir.path())
        .arg("all")
        .env("TACTILE_LOG", "error")
        .env("RUST_LOG", "error")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start tactile-bench");
    // Read both pipes on threads so a full pipe never blocks it; a watchdog bounds the run (it
    // takes about a minute; a hang must fail the test with its log, not stall CI).
    let pipe = |r: Option<Box<dyn Read + Send>>| {
        std::thread::spawn(move || {
            let mut s = String::new();
            if let Some(mut r) = r {
                let _ = r.read_to_string(&mut s);
            }
            s
        })
    };
    let out_t = pipe(
        child
            .stdout
            .take()
            .map(|p| Box::new(p) as Box<dyn Read + Send>),
    );
    let err_t = pipe(
        child
            .stderr
            .take()
            .map(|p| Box::new(p) as Box<dyn Read + Send>),
    );
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break Some(s);
        }
        if start.elapsed() > Duration::from_secs(900) {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let stdout = out_t.join().unwrap_or_default();
    let stderr = err_t.join().unwrap_or_default();
    eprintln!("{stderr}\n{stdout}");
    let status = status.unwrap_or_else(|| panic!("tactile-bench --short all ran over 15 minutes"));
    assert!(status.success(), "tactile-bench failed ({status})");

    let report: serde_json::Value = serde_json::from_slice(
        &std::fs::read(dir.path().join("all.json")).expect("all.json written"),
    )
    .expect("all.json is JSON");
    for section in [
        "machine",
        "step",
        "latency",
        "recorder",
        "jitter",
        "footprint",
        "offline",
    ] {
        assert!(!report[section].is_null(), "no {section} in the report");
    }
    let (mut nums, mut nulls) = (Vec::new(), Vec::new());
    numbers(&report, "", &mut nums, &mut nulls);
    assert!(
        nulls.is_empty(),
        "figures that are not finite numbers: {nulls:?}"
    );
    assert!(
        nums.len() > 100,
        "only {} numbers in the report",
        nums.len()
    );

    // The figures the issue names are there, per rate, with their floor.
    let latency = report["latency"].as_array().expect("latency runs");
    let rates: Vec<u64> = latency
        .iter()
        .filter_map(|l| l["rate_hz"].as_u64())
        .collect();
    assert_eq!(rates, [100, 1000]);
    for l in latency {
        for side in [
            "servo_median",
            "floor_median",
            "event_floor_median",
            "busy_floor_median",
            "best_floor_median",
        ] {
            for p in ["p50_us", "p99_us", "p999_us", "max_us"] {
                assert!(
                    l[side][p].as_f64().is_some_and(|v| v > 0.0),
                    "{side}.{p}: {l}"
                );
            }
        }
        assert_eq!(
            l["runs"].as_array().map(Vec::len),
            Some(2),
            "two runs in short mode"
        );
        // Every slow answer of every side has its cause, from the causes there are.
        for run in l["runs"].as_array().into_iter().flatten() {
            for side in ["servo", "floor", "event_floor", "busy_floor"] {
                for slow in run[side]["slow"].as_array().expect("slow answers") {
                    let cause = slow["cause"].as_str().unwrap_or("");
                    assert!(
                        ["driver", "machine", "wake"].contains(&cause),
                        "{side}: {slow}"
                    );
                }
            }
        }
        // Every measured answer of tactiled came while it was servoing (the full step ran).
        for run in l["runs"].as_array().into_iter().flatten() {
            let states = run["servo_states"].as_object().expect("states");
            assert!(
                states.contains_key("servoing"),
                "tactiled never servoed: {run}"
            );
        }
    }
    // The recorder's cost: both sides measured, and every recording complete and replayable.
    for side in ["off", "on"] {
        let l = &report["recorder"][side];
        assert!(
            l["servo_median"]["p50_us"]
                .as_f64()
                .is_some_and(|v| v > 0.0),
            "recorder {side}: {l}"
        );
        assert_eq!(l["recorder"].as_bool(), Some(side == "on"), "{l}");
    }
    for run in report["recorder"]["on"]["runs"]
        .as_array()
        .into_iter()
        .flatten()
    {
        let c = &run["recording"];
        assert_eq!(c["files"].as_u64(), Some(1), "{c}");
        assert_eq!(c["damaged"].as_u64(), Some(0), "{c}");
        assert_eq!(c["replay_identical"].as_bool(), Some(true), "{c}");
        assert!(
            c["cycles"].as_u64() >= c["daemon_cycles_seen"].as_u64(),
            "cycles missing from the recording: {c}"
        );
    }
    assert_eq!(
        report["footprint"]["own_allocations_per_cycle"].as_f64(),
        Some(0.0),
        "the real-time loop allocated beside iceoryx2's one block per message"
    );
    // One HDR interval log per rate, with both sides of every run.
    for rate in rates {
        let log =
            std::fs::read(dir.path().join(format!("latency-{rate}hz.hlog"))).expect("HDR log");
        let tags: Vec<String> =
            hdrhistogram::serialization::interval_log::IntervalLogIterator::new(&log)
                .filter_map(|e| match e {
                    Ok(hdrhistogram::serialization::interval_log::LogEntry::Interval(i)) => {
                        i.tag().map(|t| t.as_str().to_owned())
                    }
                    _ => None,
                })
                .collect();
        let run = ["tactiled", "floor", "event-floor", "busy-floor"];
        assert_eq!(tags, [run, run].concat(), "{rate} Hz log");
    }
}
