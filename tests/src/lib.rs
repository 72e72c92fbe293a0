//! Workspace-level tests live in `tests/tests/`; this library holds what they share.
//!
//! - `architecture.rs`: the dependency rules of `ARCHITECTURE.md`, checked with `cargo tree`.
//! - [`fuzzing`]: the bodies of the fuzz targets in `fuzz/`, which `fuzz_corpus.rs` also runs on
//!   every committed corpus and regression input;
//! - [`system`]: what the multi-process tests share (a node, the daemon's status, the configs
//!   of a real-time run, the Python check);
//! - [`demonstrating`]: the recorder and the simulator's demonstrations, for the live tests;
//! - [`binary`], [`Proc`], [`workspace_root`]: the workspace's binaries as supervised processes.
// Functions stay under 80 lines or say why (`#[allow(clippy::too_many_lines, reason = ...)]`);
// tests may read as one long scenario.
#![cfg_attr(not(test), warn(clippy::too_many_lines))]

pub mod demonstrating;
pub mod fuzzing;
pub mod system;

use std::path::PathBuf;
use std::process::Command;

use tactile_hil_sim::supervise::{ChildGuard, OnDrop};

/// The workspace root.
pub fn workspace_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("."))
}

/// The crates `package` depends on through normal (not dev or build) dependencies, directly and
/// transitively, as `cargo tree` resolves them for that package alone: one name per entry.
pub fn normal_dependencies(package: &str, depth: Option<u32>) -> Result<Vec<String>, String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.current_dir(workspace_root()).args([
        "tree",
        "--offline",
        "-p",
        package,
        "-e",
        "normal",
        "--prefix",
        "none",
        "--format",
        "{p}",
    ]);
    if let Some(d) = depth {
        cmd.args(["--depth", &d.to_string()]);
    }
    let out = cmd
        .output()
        .map_err(|e| format!("cannot run cargo tree: {e}"))?;
    if !out.status.success() {
        return Err(format!(
            "cargo tree failed: {}",
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    let mut names: Vec<String> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .skip(1) // the package itself
        .filter_map(|l| l.split_whitespace().next().map(str::to_owned))
        .collect();
    names.sort();
    names.dedup();
    Ok(names)
}

/// The packages of the workspace, by name (`cargo metadata --no-deps`).
pub fn workspace_members() -> Result<Vec<String>, String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .current_dir(workspace_root())
        .args([
            "metadata",
            "--no-deps",
            "--offline",
            "--format-version",
            "1",
        ])
        .output()
        .map_err(|e| format!("cannot run cargo metadata: {e}"))?;
    if !out.status.success() {
        return Err(format!(
            "cargo metadata failed: {}",
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    let v: serde_json::Value =
        serde_json::from_slice(&out.stdout).map_err(|e| format!("cargo metadata output: {e}"))?;
    Ok(v["packages"]
        .as_array()
        .map(|ps| {
            ps.iter()
                .filter_map(|p| p["name"].as_str().map(str::to_owned))
                .collect()
        })
        .unwrap_or_default())
}

/// The path of a workspace binary (`tactile-sim`, `tactile-bench`, `tactiled`, `tactilectl`,
/// `tactile-train`) in the profile the tests run in. `cargo test --workspace` (the README's test
/// command) builds every one of them before any test runs, in the test build's own feature
/// resolution: each binary's package has an integration test, which is what makes cargo build
/// it. No test builds anything itself (a second `cargo build` inside a test resolved features
/// differently and rebuilt half the dependency tree); a missing binary is an error saying what
/// to run.
pub fn binary(name: &str) -> Result<PathBuf, String> {
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace_root().join("target"));
    let profile = if cfg!(debug_assertions) {
        "debug"
    } else {
        "release"
    };
    let path = target.join(profile).join(name);
    if path.is_file() {
        Ok(path)
    } else {
        Err(format!(
            "{} is not built: run the tests with `cargo test --workspace`, which builds every \
             binary first (or `cargo build --bins{}` before a single test)",
            path.display(),
            if profile == "release" {
                " --release"
            } else {
                ""
            }
        ))
    }
}

/// A child process of a test: `tactile_hil_sim::supervise::ChildGuard` (the one process
/// supervision of the workspace) with its output piped, killed (SIGKILL) when dropped, so a
/// failing test leaves no daemon or simulator behind.
#[derive(Debug)]
pub struct Proc(pub ChildGuard);

impl Proc {
    /// Start the workspace binary `bin` with `args`, stdout and stderr piped.
    ///
    /// # Panics
    ///
    /// When the binary is not built or cannot be started (a test helper).
    #[allow(clippy::panic)]
    pub fn spawn(bin: &str, args: &[&str]) -> Self {
        let path = binary(bin).unwrap_or_else(|e| panic!("{e}"));
        let mut cmd = std::process::Command::new(path);
        cmd.args(args);
        Self(ChildGuard::start_piped(bin, cmd).unwrap_or_else(|e| panic!("{e:#}")))
    }

    /// Supervise a child the test started itself (killed when dropped).
    pub fn adopt(name: &str, child: std::process::Child) -> Self {
        Self(ChildGuard::adopt(name, child, OnDrop::Kill))
    }

    /// The child's process id (0 once it is gone).
    pub fn pid(&self) -> i32 {
        self.0.pid().map_or(0, |p| p as i32)
    }

    /// Send signal `sig` to the child.
    pub fn signal(&self, sig: i32) {
        self.0.signal(sig);
    }

    /// SIGKILL and reap.
    pub fn kill9(&mut self) {
        self.0.kill9();
    }

    /// SIGTERM and wait: (exit code, stderr).
    ///
    /// # Panics
    ///
    /// When the child was already stopped or cannot be waited for.
    #[allow(clippy::panic)]
    pub fn stop(&mut self) -> (Option<i32>, String) {
        self.0.stop().unwrap_or_else(|e| panic!("{e:#}"))
    }
}
