//! The dependency rules of ARCHITECTURE.md, checked on the real dependency graph.

use tactile_tests::normal_dependencies;

/// Crates that do I/O, threads or IPC, and must never reach the pure core.
const NOT_IN_CORE: &[&str] = &[
    "iceoryx2",
    "candle-core",
    "candle-nn",
    "tempfile",
    "tokio",
    "mio",
    "rustix",
    "libc",
    "memmap2",
    "mcap",
    "tracing",
];

const OURS: &[&str] = &[
    "tactile-core",
    "tactile-ipc",
    "tactile-config",
    "tactile-recording",
    "tactile-hil-sim",
    "tactile-trainer",
    "tactile-daemon",
    "tactile-client",
    "tactile-bench",
    "tactile-tests",
];

#[test]
fn core_depends_on_no_io_crate() {
    let deps = normal_dependencies("tactile-core", None).expect("cargo tree");
    assert!(
        deps.iter().any(|d| d == "nalgebra"),
        "the graph looks wrong: {deps:?}"
    );
    for bad in NOT_IN_CORE {
        assert!(
            !deps.iter().any(|d| d == bad),
            "tactile-core depends on {bad}: {deps:?}"
        );
    }
}

#[test]
fn leaf_crates_depend_on_none_of_ours() {
    for leaf in ["tactile-core", "tactile-ipc"] {
        let deps = normal_dependencies(leaf, None).expect("cargo tree");
        for ours in OURS {
            assert!(!deps.iter().any(|d| d == ours), "{leaf} depends on {ours}");
        }
    }
}

#[test]
fn config_depends_on_core_only_among_ours() {
    let deps = normal_dependencies("tactile-config", None).expect("cargo tree");
    for ours in OURS.iter().filter(|o| **o != "tactile-core") {
        assert!(
            !deps.iter().any(|d| d == ours),
            "tactile-config depends on {ours}"
        );
    }
    assert!(
        !deps.iter().any(|d| d == "iceoryx2"),
        "tactile-config pulls in iceoryx2"
    );
}

#[test]
fn recording_depends_on_ipc_only_among_ours() {
    let deps = normal_dependencies("tactile-recording", None).expect("cargo tree");
    assert!(deps.iter().any(|d| d == "tactile-ipc"), "{deps:?}");
    for ours in OURS.iter().filter(|o| **o != "tactile-ipc") {
        assert!(
            !deps.iter().any(|d| d == ours),
            "tactile-recording depends on {ours}"
        );
    }
}

#[test]
fn process_crates_never_depend_on_each_other() {
    const PROCESSES: &[&str] = &[
        "tactile-hil-sim",
        "tactile-trainer",
        "tactile-daemon",
        "tactile-client",
    ];
    let members = tactile_tests::workspace_members().expect("cargo metadata");
    for p in PROCESSES.iter().filter(|p| members.iter().any(|m| m == *p)) {
        let deps = normal_dependencies(p, None).expect("cargo tree");
        for other in PROCESSES.iter().filter(|o| *o != p) {
            assert!(!deps.iter().any(|d| d == other), "{p} depends on {other}");
        }
    }
}

#[test]
fn the_daemon_does_not_link_candle() {
    let deps = normal_dependencies("tactile-daemon", None).expect("cargo tree");
    assert!(deps.iter().any(|d| d == "tactile-core"), "{deps:?}");
    for bad in ["candle-core", "candle-nn"] {
        assert!(!deps.iter().any(|d| d == bad), "tactile-daemon links {bad}");
    }
}

#[test]
fn nothing_depends_on_the_benchmark_harness() {
    // tactile-bench, like tests/, may use every crate; no crate of ours may use it.
    let members = tactile_tests::workspace_members().expect("cargo metadata");
    for p in OURS
        .iter()
        .filter(|p| **p != "tactile-bench" && **p != "tactile-tests")
        .filter(|p| members.iter().any(|m| m == *p))
    {
        let deps = normal_dependencies(p, None).expect("cargo tree");
        assert!(
            !deps.iter().any(|d| d == "tactile-bench"),
            "{p} depends on tactile-bench"
        );
    }
}
