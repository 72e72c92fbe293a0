//! Workspace-level tests live in `tests/tests/`; this library holds what they share.
//!
//! - `architecture.rs`: the dependency rules of `ARCHITECTURE.md`, checked with `cargo tree`.
//! - [`fuzzing`]: the bodies of the fuzz targets in `fuzz/`, which `fuzz_corpus.rs` also runs on
//!   every committed corpus and regression input.

pub mod fuzzing;

use std::path::PathBuf;
use std::process::Command;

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

/// A child process of a test, killed (SIGKILL) when dropped, so a failing test leaves no
/// daemon or simulator behind.
#[derive(Debug)]
pub struct Proc(pub Option<std::process::Child>);

impl Proc {
    /// Start the workspace binary `bin` with `args`, stdout and stderr piped.
    ///
    /// # Panics
    ///
    /// When the binary cannot be built or started (a test helper).
    #[allow(clippy::panic)]
    pub fn spawn(bin: &str, args: &[&str]) -> Self {
        let path = binary(bin).unwrap_or_else(|e| panic!("{e}"));
        let child = std::process::Command::new(path)
            .args(args)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("starting {bin}: {e}"));
        Self(Some(child))
    }

    /// The child's process id (0 once it is gone).
    pub fn pid(&self) -> i32 {
        self.0.as_ref().map_or(0, |c| c.id() as i32)
    }

    /// Send signal `sig` to the child.
    pub fn signal(&self, sig: i32) {
        let pid = self.pid();
        if pid > 0 {
            // SAFETY: sending a signal to our own child.
            unsafe {
                libc::kill(pid, sig);
            }
        }
    }

    /// SIGKILL and reap.
    pub fn kill9(&mut self) {
        if let Some(c) = &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
        self.0 = None;
    }

    /// SIGTERM and wait: (exit code, stderr).
    ///
    /// # Panics
    ///
    /// When the child was already stopped or cannot be waited for.
    #[allow(clippy::panic)]
    pub fn stop(&mut self) -> (Option<i32>, String) {
        self.signal(libc::SIGTERM);
        let Some(child) = self.0.take() else {
            panic!("stop: the process was already stopped");
        };
        let out = child
            .wait_with_output()
            .unwrap_or_else(|e| panic!("waiting for the child: {e}"));
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill9();
    }
}
