//! What `load_model_file` refuses before reading: anything that is not a regular file (a
//! device like `/dev/zero` would be read forever), a file over `MAX_MODEL_BYTES`, a missing file;
//! and it loads the shipped model.

use tactile_daemon::control::{MAX_MODEL_BYTES, load_model_file};

#[test]
fn only_regular_files_of_a_models_size_are_read() {
    let dir = tempfile::tempdir().expect("tempdir");
    for (path, why) in [
        (std::path::PathBuf::from("/dev/zero"), "not a regular file"),
        (dir.path().to_path_buf(), "not a regular file"),
        (dir.path().join("missing.safetensors"), "cannot read"),
    ] {
        let err = load_model_file(&path, None)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(err.contains(why), "{}: {err}", path.display());
    }
    // Sparse: the size is checked before a byte is read.
    let big = dir.path().join("big.safetensors");
    std::fs::File::create(&big)
        .and_then(|f| f.set_len(MAX_MODEL_BYTES + 1))
        .expect("sparse file");
    let err = load_model_file(&big, None)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(err.contains("more than a model"), "{err}");

    let shipped =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/default.safetensors");
    assert!(load_model_file(&shipped, None).is_ok());
}

/// `ModelRollback` puts back the model that ran before (the hash the daemon reports), toggles on
/// a second rollback, is refused before any swap, and a target set by place keeps its place.
#[test]
fn a_rollback_puts_back_the_previous_model_and_the_target_keeps_its_place() {
    use std::sync::Arc;
    use std::sync::atomic::AtomicU64;
    use tactile_config::DaemonConfig;
    use tactile_daemon::control::{Control, ControlPorts};
    use tactile_daemon::rt::RtRings;
    use tactile_daemon::shared::Cmd;
    use tactile_ipc::{ControlKind, ControlRequest, ControlStatus, FixedText, ServiceNames};

    let models = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models");
    let first = load_model_file(&models.join("default.safetensors"), None).expect("default");
    let names = ServiceNames::unique("rollback").expect("names");
    let mut cfg = DaemonConfig::default();
    cfg.ipc.prefix = names.prefix().to_owned();
    let ports = ControlPorts::open(&names).expect("ports");
    let (mut rt_end, control_end) = RtRings::new();
    let progress = Arc::new(AtomicU64::new(0));
    let mut control =
        Control::new(cfg, None, ports, control_end, Some(first.clone()), progress).expect("ctl");
    // The latent targets the loop was last told, the loop's queue emptied.
    let mut last_target = || {
        let mut z = None;
        while let Ok(c) = rt_end.commands.pop() {
            match c {
                Cmd::SetTarget(t) => z = Some(t),
                Cmd::ClearTarget => z = None,
                _ => {}
            }
        }
        z
    };
    let mut ask = |kind, set: &dyn Fn(&mut ControlRequest)| {
        let mut req = ControlRequest::new(1, kind);
        set(&mut req);
        control.handle(&req)
    };

    let r = ask(ControlKind::ModelRollback, &|_| {});
    assert_eq!(
        r.status,
        ControlStatus::Refused as u32,
        "nothing ran before"
    );
    // Another model of the same sensor, and a place both models' demonstrations reach.
    let second = models.join("ll.safetensors");
    let other = load_model_file(&second, None).expect("ll");
    let (a, b) = (
        first.model.places.as_ref().expect("a place map"),
        other.model.places.as_ref().expect("a place map"),
    );
    let place = (1..20)
        .flat_map(|k| (1..20).map(move |l| (k, l)))
        .map(|(k, l)| {
            let f = |r: [f64; 2], i: i32| r[0] + (r[1] - r[0]) * f64::from(i) / 20.0;
            [f(a.u, k), f(a.v, l)]
        })
        .find(|p| a.latent_at(p[0], p[1], None).is_ok() && b.latent_at(p[0], p[1], None).is_ok())
        .expect("a place both models reach");
    let r = ask(ControlKind::SetTargetPlace, &|q| {
        q.place = [place[0], place[1], f64::NAN]
    });
    assert_eq!(
        r.status,
        ControlStatus::Ok as u32,
        "{}",
        r.message.as_str().unwrap_or("")
    );
    let target = last_target().expect("a target");

    let path = second.to_str().expect("utf-8").to_owned();
    let r = ask(ControlKind::LoadModel, &|q| {
        q.path = FixedText::truncated(&path)
    });
    assert_eq!(
        r.status,
        ControlStatus::Ok as u32,
        "{}",
        r.message.as_str().unwrap_or("")
    );
    let second_hash = r.model_hash;
    assert_ne!(second_hash, first.hash);
    let _ = last_target();

    let r = ask(ControlKind::ModelRollback, &|_| {});
    assert_eq!(
        r.status,
        ControlStatus::Ok as u32,
        "{}",
        r.message.as_str().unwrap_or("")
    );
    assert_eq!(r.model_hash, first.hash, "the first model is back");
    let back = last_target().expect("the target survives both swaps");
    assert!((back - target).norm() < 1e-12, "{back} vs {target}");

    let r = ask(ControlKind::ModelRollback, &|_| {});
    assert_eq!(
        r.model_hash, second_hash,
        "a second rollback undoes the first"
    );
}
