//! `tactile-bench`'s command line: it lists its benchmarks, and refuses what it does not know
//! with a usage error naming it. Being an integration test of this package, it also makes
//! `cargo test --workspace` build the `tactile-bench` binary in the test build's own feature
//! resolution, which `tests/tests/bench_short.rs` then runs (no build inside a test).

use std::process::Command;

fn bench() -> Command {
    Command::new(env!("CARGO_BIN_EXE_tactile-bench"))
}

#[test]
fn help_lists_every_benchmark() {
    let out = bench()
        .arg("--help")
        .output()
        .expect("tactile-bench --help");
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    for command in ["all", "step", "latency", "recorder", "soak"] {
        assert!(text.contains(command), "--help lacks {command}: {text}");
    }
}

#[test]
fn an_unknown_benchmark_is_a_usage_error_naming_it() {
    let out = bench().arg("warp-drive").output().expect("tactile-bench");
    assert_eq!(out.status.code(), Some(2), "clap's usage error");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("warp-drive"), "{err}");
}
