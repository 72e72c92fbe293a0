//! A lockstep evaluation is a function of its seed and model, whatever else the machine does
//! (issue 19): the same short `tactile-sim eval` run quiet and beside CPU hogs on every core
//! gives byte-identical JSON. Before, the daemon's sample deadline and the simulator's wait for
//! each answer were counted on the wall clock, so a loaded machine made the daemon miss
//! deadlines (zero twist, a ramp from rest) and changed the run.

use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use tactile_tests::{binary, workspace_root};

fn eval() -> Vec<u8> {
    let model = workspace_root().join("models/default.safetensors");
    let out = Command::new(binary("tactile-sim").expect("tactile-sim"))
        .args(["eval", "--trials", "6", "--seed", "11", "--json", "--model"])
        .arg(&model)
        .env("TACTILE_LOG", "warn")
        .output()
        .expect("run tactile-sim eval");
    assert!(
        out.status.success(),
        "tactile-sim eval failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out.stdout
}

#[test]
fn a_lockstep_evaluation_gives_the_same_json_beside_cpu_hogs() {
    let quiet = eval();
    let report: serde_json::Value = serde_json::from_slice(&quiet).expect("JSON");
    assert_eq!(
        report["trials"].as_array().map(Vec::len),
        Some(6),
        "{report}"
    );

    // Two spinning threads per core, at the same priority as everything else.
    let stop = Arc::new(AtomicBool::new(false));
    let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
    let hogs: Vec<_> = (0..2 * cores)
        .map(|_| {
            let stop = Arc::clone(&stop);
            std::thread::spawn(move || {
                let mut x = 0u64;
                while !stop.load(Ordering::Relaxed) {
                    x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
                }
            })
        })
        .collect();
    let loaded = eval();
    stop.store(true, Ordering::Relaxed);
    for h in hogs {
        h.join().expect("hog");
    }
    if quiet != loaded {
        panic!(
            "the evaluation changed under load:\nquiet:  {}\nloaded: {}",
            String::from_utf8_lossy(&quiet),
            String::from_utf8_lossy(&loaded)
        );
    }
}
