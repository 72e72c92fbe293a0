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
    "tactile-plot",
    "tactile-sensor",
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
fn recording_depends_on_ipc_and_core_only_among_ours() {
    // The wire messages it mirrors (ipc) and the servo's types it records as they are (core).
    let deps = normal_dependencies("tactile-recording", None).expect("cargo tree");
    assert!(deps.iter().any(|d| d == "tactile-ipc"), "{deps:?}");
    for ours in OURS
        .iter()
        .filter(|o| **o != "tactile-ipc" && **o != "tactile-core")
    {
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
fn the_daemon_links_no_plotting_crate() {
    // The replay figure is drawn by `tactile-train plot-replay`; the daemon writes the CSV.
    let deps = normal_dependencies("tactile-daemon", None).expect("cargo tree");
    assert!(deps.iter().any(|d| d == "tactile-core"), "{deps:?}");
    for bad in [
        "tactile-plot",
        "tactile-sensor",
        "plotters",
        "plotters-bitmap",
        "ab_glyph",
        "png",
        "image",
    ] {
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

/// The iceoryx2 builder calls that set a service's or a port's capacities.
const CAPACITY_CALLS: &[&str] = &[
    ".max_publishers(",
    ".max_subscribers(",
    ".subscriber_max_buffer_size(",
    ".history_size(",
    ".max_servers(",
    ".max_clients(",
    ".max_notifiers(",
    ".max_listeners(",
    ".buffer_size(",
];

/// Files that build services by hand on purpose: they play a rogue process (or another
/// version) to show that every process refuses what they make.
const ROGUES: &[&str] = &["tests/tests/hardening.rs", "tests/tests/architecture.rs"];

fn rust_files(dir: &std::path::Path, out: &mut Vec<std::path::PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        let name = e.file_name();
        if p.is_dir() && name != "target" && name != ".git" {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// ARCHITECTURE.md rule 6: only `ipc` names service capacities (`ipc::services`), so the
/// processes agree on each service's shape by construction. (Issue 20 asks for this test.)
#[test]
fn only_ipc_names_service_capacities() {
    let root = tactile_tests::workspace_root();
    let mut files = Vec::new();
    rust_files(&root, &mut files);
    assert!(files.len() > 50, "the walk found {} files", files.len());
    let mut found = Vec::new();
    for f in &files {
        let rel = f
            .strip_prefix(&root)
            .unwrap_or(f)
            .to_string_lossy()
            .replace('\\', "/");
        if rel.starts_with("ipc/") || ROGUES.contains(&rel.as_str()) {
            continue;
        }
        let text = std::fs::read_to_string(f).unwrap_or_default();
        for (i, line) in text.lines().enumerate() {
            // A capacity from `services` (a client's status buffer) is ipc's value.
            if CAPACITY_CALLS.iter().any(|c| line.contains(c)) && !line.contains("services::") {
                found.push(format!("{rel}:{}: {}", i + 1, line.trim()));
            }
        }
    }
    assert!(
        found.is_empty(),
        "service capacities outside ipc (use tactile_ipc::services):\n{}",
        found.join("\n")
    );
}
