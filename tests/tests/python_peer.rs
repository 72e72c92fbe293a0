//! The Python peer `client/python/tactile_peer.py` (PyPI's iceoryx2 and `ctypes` declarations
//! of `ipc/README.md`, nothing else of the project) against the real `tactiled` and
//! `tactile-sim` as separate processes: it reads the status stream, captures a target and sets
//! a latent target through the control service, and this test checks in Rust that the daemon
//! did what Python printed. Skipped (with the reason printed) when python3 or its `iceoryx2`
//! module at the version the Rust side uses is missing, unless `TACTILE_REQUIRE_PYTHON=1` (as in
//! `.ci/run`), where that is a failure.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;
use tactile_ipc::{ServiceNames, ServoReason, ServoStateCode};
use tactile_tests::system::{node, status_sub, wait_status};
use tactile_tests::{Proc, binary, workspace_root};

/// `python3 client/python/tactile_peer.py --prefix P --timeout 10 ARGS`.
fn peer(prefix: &str, args: &[&str]) -> Output {
    Command::new("python3")
        .arg(workspace_root().join("client/python/tactile_peer.py"))
        .args(["--prefix", prefix, "--timeout", "10"])
        .args(args)
        .output()
        .expect("run python3 client/python/tactile_peer.py")
}

fn stdout(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The peer exited with 0, or the test fails with what it printed.
fn succeeded(out: &Output) {
    assert_eq!(out.status.code(), Some(0), "{}{}", stdout(out), stderr(out));
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Every stdout line of the peer as JSON; `Err` names the line that is not.
fn json_lines(out: &Output) -> Result<Vec<Value>, String> {
    stdout(out)
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).map_err(|e| format!("{e}: {l:?}")))
        .collect()
}

/// A JSON array of three numbers.
fn triple(v: &Value) -> Option<[f64; 3]> {
    let a = v.as_array()?;
    if a.len() != 3 {
        return None;
    }
    Some([a[0].as_f64()?, a[1].as_f64()?, a[2].as_f64()?])
}

/// Equal up to what a decimal round trip through JSON may change (nothing, or the last bit).
fn close(a: &[f64; 3], b: &[f64; 3]) -> bool {
    a.iter()
        .zip(b)
        .all(|(x, y)| (x - y).abs() <= 1e-12 * x.abs().max(1.0))
}

/// The `{code: "text", ...}` literal assigned to `name` in the peer's source.
fn python_dict(source: &str, name: &str) -> Vec<(u32, String)> {
    let start = source.find(&format!("\n{name} = {{"));
    assert!(start.is_some(), "{name} is not in tactile_peer.py");
    let start = start.unwrap_or_default();
    let body = &source[start..];
    let body = &body[body.find('{').unwrap_or(0) + 1..body.find('}').unwrap_or(0)];
    body.split(',')
        .filter(|e| !e.trim().is_empty())
        .map(|e| {
            let (k, v) = e.split_once(':').expect("code: \"name\"");
            let k = k.trim().parse().expect("a numeric code");
            (k, v.trim().trim_matches('"').to_owned())
        })
        .collect()
}

/// The peer's name tables are the wire enums' own names (`tactile_ipc`), value for value: a
/// value added to an enum must be added there too.
#[test]
fn the_python_peer_names_every_wire_value_as_ipc_does() {
    use tactile_ipc::{ControlKind, ControlStatus, DynamicsCode, MethodCode};
    let source = std::fs::read_to_string(workspace_root().join("client/python/tactile_peer.py"))
        .expect("tactile_peer.py");
    let ours = |pairs: Vec<(u32, &str)>| -> Vec<(u32, String)> {
        pairs.into_iter().map(|(k, v)| (k, v.to_owned())).collect()
    };
    let states = ours(
        ServoStateCode::all()
            .map(|v| (v as u32, v.name()))
            .collect(),
    );
    assert_eq!(python_dict(&source, "STATE_NAMES"), states);
    let kinds = ours(ControlKind::all().map(|v| (v as u32, v.name())).collect());
    assert_eq!(python_dict(&source, "KIND_NAMES"), kinds);
    let statuses = ours(ControlStatus::all().map(|v| (v as u32, v.name())).collect());
    assert_eq!(python_dict(&source, "STATUS_NAMES"), statuses);
    let dynamics = ours(DynamicsCode::all().map(|v| (v as u32, v.name())).collect());
    assert_eq!(python_dict(&source, "DYNAMICS_NAMES"), dynamics);
    let methods = ours(MethodCode::all().map(|v| (v as u32, v.name())).collect());
    assert_eq!(python_dict(&source, "METHOD_NAMES"), methods);
    let reasons: Vec<(u32, String)> = ServoReason::all()
        .map(|r| (r as u32, ServoReason::describe(r as u32).to_owned()))
        .collect();
    assert_eq!(python_dict(&source, "REASONS"), reasons);
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    let mut f = std::fs::File::create(&p).expect("create");
    f.write_all(text.as_bytes()).expect("write");
    p
}

#[test]
fn a_python_peer_reads_the_status_and_sets_targets() {
    if !tactile_tests::system::python_or_skip("the Python peer") {
        return;
    }
    let names = ServiceNames::unique("test-python/peer").expect("prefix");
    let prefix = names.prefix().to_owned();

    // Nothing runs under this prefix yet: the peer says so at once, without a traceback.
    let out = peer(&prefix, &["capture"]);
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("tactiled is not running") && !stderr(&out).contains("Traceback"),
        "{}",
        stderr(&out)
    );

    let model = workspace_root().join("models/default.safetensors");
    assert!(
        model.is_file(),
        "{} is missing: it ships with the repository (models/README.md)",
        model.display()
    );
    let dir = tempfile::tempdir().expect("tmp");
    let dcfg = write(
        dir.path(),
        "daemon.toml",
        &format!(
            "[ipc]\nprefix = \"{prefix}\"\n[model]\npath = \"{}\"\n[servo]\n\
             calibration_samples = 10\n[realtime]\nsched_fifo = false\nlock_memory = false\n",
            model.display()
        ),
    );
    let scfg = write(
        dir.path(),
        "sim.toml",
        &format!("[ipc]\nprefix = \"{prefix}\"\n[sim]\nmode = \"realtime\"\n"),
    );
    let scfg = scfg.to_str().expect("utf8");
    let node = node();
    let status = status_sub(&node, &names);
    let mut sim = Proc::spawn("tactile-sim", &["--config", scfg, "run"]);
    let mut daemon = Proc::spawn("tactiled", &["--config", dcfg.to_str().expect("utf8")]);

    // Offsets calibrated off contact, with the model loaded; then the finger on the handle.
    let calibrating = ServoReason::Calibrating as u32;
    let no_model = ServoReason::NoModel as u32;
    wait_status(&status, 30, "the daemon calibrated, off contact", |s| {
        s.state == ServoStateCode::NoContact as u32 && s.reason != calibrating
    });
    let placed = Command::new(binary("tactile-sim").expect("binary"))
        .args([
            "--config",
            scfg,
            "ctl",
            "place-contact",
            "--",
            "-0.006",
            "0.3",
            "2",
        ])
        .output()
        .expect("run tactile-sim ctl place-contact");
    assert!(
        placed.status.success(),
        "place-contact: {}{}",
        stdout(&placed),
        stderr(&placed)
    );
    // In contact, no target, disabled: idle.
    let touching = wait_status(&status, 30, "the daemon feeling the contact", |s| {
        s.state == ServoStateCode::Idle as u32 && s.reason != calibrating && s.reason != no_model
    });
    let hash = hex::encode(touching.model_hash);
    assert_ne!(hash, "0".repeat(64), "no model hash in the status");

    // watch: three statuses, as JSON, with the model hash Rust reads.
    let out = peer(&prefix, &["watch", "--count", "3"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let lines = json_lines(&out).unwrap_or_else(|e| panic!("watch printed a non-JSON line: {e}"));
    assert_eq!(lines.len(), 3, "{}", stdout(&out));
    let mut last_seq: Option<u64> = None;
    for l in &lines {
        assert_eq!(l["model_hash"].as_str(), Some(hash.as_str()), "{l}");
        assert_eq!(l["has_target"].as_u64(), Some(0), "{l}");
        assert!(triple(&l["latent"]).is_some(), "{l}");
        assert!(l["cycles"].as_u64().is_some_and(|c| c > 0), "{l}");
        let seq = l["seq"].as_u64().expect("seq");
        assert!(
            last_seq.is_none_or(|p| seq > p),
            "sequence not increasing: {l}"
        );
        last_seq = Some(seq);
    }

    // capture: ok in contact; the daemon's target is what Python printed.
    let out = peer(&prefix, &["capture"]);
    succeeded(&out);
    let resp = json_lines(&out).unwrap_or_else(|e| panic!("capture printed a non-JSON line: {e}"));
    assert_eq!(resp.len(), 1, "{}", stdout(&out));
    let resp = &resp[0];
    assert_eq!(resp["status"], "ok", "{resp}");
    assert_eq!(resp["kind"], "set_target_capture", "{resp}");
    assert_eq!(
        resp["model"]["hash"].as_str(),
        Some(hash.as_str()),
        "{resp}"
    );
    let captured = triple(&resp["target"]).unwrap_or_else(|| panic!("no target: {resp}"));
    let s = wait_status(&status, 10, "the captured target in the status", |s| {
        s.has_target == 1
    });
    assert!(
        close(&s.target, &captured),
        "status target {:?}, Python printed {captured:?}",
        s.target
    );
    // And Python's own view of the status agrees.
    let out = peer(&prefix, &["watch", "--count", "1"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let w = json_lines(&out).unwrap_or_else(|e| panic!("watch printed a non-JSON line: {e}"));
    assert_eq!(w[0]["has_target"].as_u64(), Some(1), "{}", w[0]);
    let seen = triple(&w[0]["target"]).unwrap_or_else(|| panic!("no target: {}", w[0]));
    assert!(close(&seen, &captured), "{seen:?} vs {captured:?}");

    // latent: the middle of the model's latent range (from the response), exactly.
    let min = triple(&resp["model"]["latent_min"]).unwrap_or_else(|| panic!("{resp}"));
    let max = triple(&resp["model"]["latent_max"]).unwrap_or_else(|| panic!("{resp}"));
    let mid = [0usize, 1, 2].map(|i| 0.5 * (min[i] + max[i]));
    // Rust prints the shortest decimal that parses back to the same f64; Python parses it
    // exactly, so the daemon's target has the very same bits.
    let args = mid.map(|v| v.to_string());
    let out = peer(
        &prefix,
        &[
            "latent",
            args[0].as_str(),
            args[1].as_str(),
            args[2].as_str(),
        ],
    );
    succeeded(&out);
    let bits = mid.map(f64::to_bits);
    wait_status(&status, 10, "the latent target in the status", |s| {
        s.has_target == 1 && s.target.map(f64::to_bits) == bits
    });

    // A target far outside the latent range: refused (exit 1), the daemon's message printed.
    let out = peer(&prefix, &["latent", "1e6", "-1e6", "1e6"]);
    assert_eq!(
        out.status.code(),
        Some(1),
        "{}{}",
        stdout(&out),
        stderr(&out)
    );
    let refused =
        json_lines(&out).unwrap_or_else(|e| panic!("latent printed a non-JSON line: {e}"));
    assert_eq!(refused[0]["status"], "refused", "{}", refused[0]);
    assert!(
        stderr(&out).contains("outside the model's latent range"),
        "{}",
        stderr(&out)
    );

    let (code, log) = daemon.stop();
    assert_eq!(code, Some(0), "{log}");
    let (code, log) = sim.stop();
    assert_eq!(code, Some(0), "{log}");
}
