//! Every committed fuzz input runs through its target's body (`tactile_tests::fuzzing`) without a
//! panic: the seed corpus (`fuzz/corpus/<target>/`) and every crash the fuzzer found, kept as a
//! regression input (`fuzz/regressions/<target>/`). The fuzzing itself is `cargo +nightly fuzz
//! run <target>` (docs/RELIABILITY.md); this test makes what it found stay fixed in CI.

use std::path::Path;

use tactile_tests::fuzzing::{self, ControlHarness};
use tactile_tests::workspace_root;

fn inputs(target: &str) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    for dir in ["fuzz/corpus", "fuzz/regressions"] {
        let d = workspace_root().join(dir).join(target);
        let Ok(rd) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in rd.flatten() {
            let p = e.path();
            if p.is_file() {
                out.push((
                    p.display().to_string(),
                    std::fs::read(&p).expect("read input"),
                ));
            }
        }
    }
    out.sort();
    out
}

fn each(target: &str, min: usize, mut f: impl FnMut(&[u8])) {
    let all = inputs(target);
    assert!(
        all.len() >= min,
        "{target}: only {} committed inputs",
        all.len()
    );
    for (name, bytes) in &all {
        // A panic names the input that caused it.
        eprintln!("{target}: {name}");
        f(bytes);
        // And every prefix of the small ones (truncation is the commonest damage).
        if bytes.len() <= 4096 {
            for n in (0..bytes.len()).step_by(7) {
                f(&bytes[..n]);
            }
        }
    }
}

#[test]
fn config_inputs() {
    each("config", 4, fuzzing::config);
}

#[test]
fn model_inputs() {
    each("model", 2, fuzzing::model);
}

#[test]
fn recording_inputs() {
    each("recording", 1, fuzzing::recording);
}

#[test]
fn a_control_request_with_its_reserved_field_set_is_refused() {
    let model = std::fs::read(Path::new(&workspace_root()).join("models/default.safetensors"))
        .expect("the shipped model");
    let mut h = ControlHarness::new(&model).expect("harness");
    let mut req = tactile_ipc::ControlRequest::new(1, tactile_ipc::ControlKind::Stats);
    assert_eq!(h.handle(&req).status, tactile_ipc::ControlStatus::Ok as u32);
    req._reserved = 0x100;
    let r = h.handle(&req);
    assert_eq!(r.status, tactile_ipc::ControlStatus::Refused as u32);
    let msg = r.message.as_str().unwrap_or_default().to_owned();
    assert!(msg.contains("reserved"), "{msg}");
}

#[test]
fn control_inputs() {
    let model = std::fs::read(Path::new(&workspace_root()).join("models/default.safetensors"))
        .expect("the shipped model");
    let mut h = ControlHarness::new(&model).expect("harness");
    each("control", 10, |d| fuzzing::control(&mut h, d));
}
