//! `tactile-bench peers`: the JAX peer computes our training step (the same losses and
//! gradients from the same parameters on the same batch, which the subcommand checks before it
//! times anything), and the report has both timings. Nothing here asserts a time. Needs a
//! `python3` that can import JAX (`pip install jax[cpu]==0.10.2`); without one the test says so
//! and passes, unless `TACTILE_REQUIRE_PYTHON=1` (as in `.ci/run`), where that is a failure.

use std::process::Command;

#[test]
fn the_jax_peer_computes_our_training_step() {
    let has_jax = Command::new("python3")
        .args(["-c", "import jax, numpy"])
        .status()
        .is_ok_and(|s| s.success());
    if !has_jax {
        assert!(
            std::env::var("TACTILE_REQUIRE_PYTHON").as_deref() != Ok("1"),
            "TACTILE_REQUIRE_PYTHON=1 but python3 cannot import jax (pip install jax[cpu]==0.10.2)"
        );
        eprintln!("skipped: python3 cannot import jax (pip install jax[cpu]==0.10.2)");
        return;
    }
    let out_dir = tempfile::tempdir().expect("tempdir");
    let out = Command::new(env!("CARGO_BIN_EXE_tactile-bench"))
        .args(["--short", "--runs", "1", "--out"])
        .arg(out_dir.path())
        .args(["peers", "--iterations", "64", "--python", "python3"])
        .env("RAYON_NUM_THREADS", "1")
        .output()
        .expect("tactile-bench peers");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("jax jit + lax.scan"), "{stdout}");
    let report: serde_json::Value = serde_json::from_slice(
        &std::fs::read(out_dir.path().join("peers.json")).expect("peers.json"),
    )
    .expect("JSON");
    let p = &report["peers"];
    let check = &p["check"];
    let tolerance = check["tolerance"].as_f64().expect("tolerance");
    for worst in ["worst_loss", "worst_gradient"] {
        let v = check[worst].as_f64().expect(worst);
        assert!((0.0..=tolerance).contains(&v), "{worst} {v}: {check}");
    }
    assert!(check["values"].as_u64().expect("values") > 1000, "{check}");
    let ours = p["ours_ms"][0].as_f64().expect("ours");
    let jax = p["peers"][0]["ms"][0].as_f64().expect("jax");
    assert!(ours > 0.0 && jax > 0.0, "{p}");
}
