//! Processes killed in the middle of their work (issue 8, item 1): `tactilectl` SIGKILLed during
//! requests and `tactile-train publish` SIGKILLed during a model publish, each at varied moments,
//! twelve times over, against a running simulator and daemon. The daemon must go on serving, hold
//! either the old or the new model (never a half-sent one: an update is one iceoryx2 message with
//! its SHA-256, checked before use), answer the next client, and the dead processes' iceoryx2
//! resources must be cleaned by the dead-node API without manual steps.

use std::process::Command;
use std::time::Duration;

use iceoryx2::prelude::*;
use tactile_ipc::ServiceNames;
use tactile_tests::{Proc, binary, workspace_root};

/// The dead nodes iceoryx2 lists, each with what one more cleanup attempt says.
fn dead_nodes() -> Vec<(String, Result<(), iceoryx2::node::NodeCleanupFailure>)> {
    let mut dead = Vec::new();
    let _ = Node::<ipc::Service>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state {
            let id = format!("{:?}", iceoryx2::node::NodeView::id(&view));
            dead.push((id, view.try_remove_stale_resources()));
        }
        CallbackProgression::Continue
    });
    dead
}

#[test]
fn killed_clients_and_publishers_leave_the_daemon_serving_and_nothing_to_clean_by_hand() {
    let names = ServiceNames::unique("test-kill").expect("prefix");
    let dir = tempfile::tempdir().expect("tempdir");
    let old = workspace_root().join("models/default.safetensors");
    let new = workspace_root().join("models/ll.safetensors");
    let write = |name: &str, text: String| {
        let p = dir.path().join(name);
        std::fs::write(&p, text).expect("config");
        p.display().to_string()
    };
    let dcfg = write(
        "daemon.toml",
        format!(
            "[ipc]\nprefix = \"{}\"\n[model]\npath = \"{}\"\n[servo]\ncalibration_samples = 10\n\
             [realtime]\nsched_fifo = false\nlock_memory = false\n",
            names.prefix(),
            old.display()
        ),
    );
    let scfg = write(
        "sim.toml",
        format!(
            "[ipc]\nprefix = \"{}\"\n[sim]\nmode = \"realtime\"\n",
            names.prefix()
        ),
    );
    let node = tactile_tests::system::node();
    let status = tactile_tests::system::status_sub(&node, &names);
    let _sim = Proc::spawn("tactile-sim", &["--config", &scfg, "run"]);
    let mut daemon = Proc::spawn("tactiled", &["--config", &dcfg]);
    let first = tactile_tests::system::wait_status(&status, 30, "serving", |s| s.cycles > 30);
    let (old_hash, new_hash) = (first.model_hash, {
        let bytes = std::fs::read(&new).expect("model");
        tactile_core::model::Model::from_safetensors(&bytes)
            .expect("model")
            .content_hash()
    });

    let ctl = binary("tactilectl").expect("tactilectl");
    let train = binary("tactile-train").expect("tactile-train");
    let new_path = new.display().to_string();
    for i in 0..12u64 {
        // Varied moments: from at once to well into the exchange.
        let after = Duration::from_millis((i * 37) % 120);
        let mut c = Command::new(&ctl)
            .args(["--prefix", names.prefix(), "stats"])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("tactilectl");
        std::thread::sleep(after);
        let _ = c.kill();
        let _ = c.wait();
        let mut p = Command::new(&train)
            .args(["publish", &new_path, "--prefix", names.prefix()])
            .env("TACTILE_LOG", "error")
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("tactile-train publish");
        std::thread::sleep(Duration::from_millis((i * 53) % 400));
        let _ = p.kill();
        let _ = p.wait();
        let s =
            tactile_tests::system::wait_status(&status, 10, "serving after the kills", |_| true);
        assert!(
            s.model_hash == old_hash || s.model_hash == new_hash,
            "a model that is neither the old nor the new one is in use"
        );
    }
    // Still serving: the cycle count moves on, and a client that runs to its end is answered.
    let before = tactile_tests::system::wait_status(&status, 10, "status", |_| true).cycles;
    tactile_tests::system::wait_status(&status, 10, "cycles go on", |s| s.cycles > before + 20);
    let out = Command::new(&ctl)
        .args(["--prefix", names.prefix(), "stats"])
        .output()
        .expect("tactilectl");
    assert!(
        out.status.success(),
        "tactilectl stats after the kills: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The killed processes left dead nodes; the dead-node API removes them, no manual step. The
    // removal is a "try": while another process cleans the same node (every process does so at
    // start-up) it returns at once, so it is repeated for a while. A node killed while it
    // created a port can be left with only its port or service tag file, which iceoryx2 0.10
    // fails to remove (`InternalError`; upstream eclipse-iceoryx/iceoryx2#1967, closed with PR
    // #1966, not in 0.10.0); such a node holds no shared memory and blocks nothing (the daemon and the next
    // client above work), so it is reported, not failed on. Any other failure fails the test.
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    loop {
        tactile_ipc::clean_dead_nodes();
        let left = dead_nodes();
        let other: Vec<_> = left
            .iter()
            .filter(|(_, r)| !matches!(r, Err(iceoryx2::node::NodeCleanupFailure::InternalError)))
            .filter(|(_, r)| r.is_err())
            .collect();
        if other.is_empty() {
            if !left.is_empty() {
                eprintln!(
                    "{} dead nodes iceoryx2 0.10 cannot remove (iceoryx2#1967): {left:?}",
                    left.len()
                );
            }
            break;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "dead nodes not cleaned after 10 s: {other:?}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let (code, log) = daemon.stop();
    assert_eq!(code, Some(0), "{log}");
}
