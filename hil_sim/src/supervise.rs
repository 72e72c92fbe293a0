//! Supervising the processes of a closed loop: the evaluation's simulator, daemon and client,
//! the benchmarks' daemon and echo, and every multi-process test start their children here, so
//! no error path leaves one running.

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};

/// How a [`ChildGuard`] stops its child when dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OnDrop {
    /// SIGTERM, then SIGKILL after [`ChildGuard::GRACE`]: the child finishes its files (the
    /// evaluation, the benchmarks).
    Terminate,
    /// SIGKILL at once (a failing test).
    Kill,
}

/// A child process stopped when dropped ([`OnDrop`]).
#[derive(Debug)]
pub struct ChildGuard {
    name: String,
    child: Option<Child>,
    on_drop: OnDrop,
}

impl ChildGuard {
    /// How long a terminated child has to exit before it is killed.
    pub const GRACE: Duration = Duration::from_secs(2);

    /// Start `cmd` as `name` (the name errors use): no stdin, stdout discarded, stderr
    /// inherited; terminated when dropped.
    pub fn start(name: &str, mut cmd: Command) -> anyhow::Result<Self> {
        let child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("starting {name}"))?;
        Ok(Self::adopt(name, child, OnDrop::Terminate))
    }

    /// Start `cmd` as `name` with stdout and stderr piped (read them with [`Self::stop`]); killed
    /// when dropped.
    pub fn start_piped(name: &str, mut cmd: Command) -> anyhow::Result<Self> {
        let child = cmd
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .with_context(|| format!("starting {name}"))?;
        Ok(Self::adopt(name, child, OnDrop::Kill))
    }

    /// Supervise a child started elsewhere.
    pub fn adopt(name: &str, child: Child, on_drop: OnDrop) -> Self {
        Self {
            name: name.to_owned(),
            child: Some(child),
            on_drop,
        }
    }

    /// The child's process id (none once it has exited and been reaped).
    pub fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(Child::id)
    }

    /// Fail if the child has exited.
    pub fn check(&mut self) -> anyhow::Result<()> {
        if let Some(c) = &mut self.child
            && let Some(status) = c.try_wait()?
        {
            self.child = None;
            bail!("{} exited ({status}); its messages are above", self.name);
        }
        Ok(())
    }

    /// Send signal `sig` to the child (nothing once it is gone).
    pub fn signal(&self, sig: i32) {
        if let Some(pid) = self.pid() {
            // SAFETY: signalling our own child, which has not been reaped.
            unsafe {
                libc::kill(pid as i32, sig);
            }
        }
    }

    /// SIGKILL and reap.
    pub fn kill9(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    /// SIGTERM and wait for the exit: its code and (when piped) its stderr.
    pub fn stop(&mut self) -> anyhow::Result<(Option<i32>, String)> {
        self.signal(libc::SIGTERM);
        let Some(child) = self.child.take() else {
            bail!("{} was already stopped", self.name);
        };
        let out = child
            .wait_with_output()
            .with_context(|| format!("waiting for {}", self.name))?;
        Ok((
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        ))
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if self.on_drop == OnDrop::Kill {
            self.kill9();
            return;
        }
        let Some(mut c) = self.child.take() else {
            return;
        };
        // SAFETY: signalling our own child, which has not been reaped.
        unsafe {
            libc::kill(c.id() as i32, libc::SIGTERM);
        }
        let deadline = Instant::now() + Self::GRACE;
        while Instant::now() < deadline {
            if let Ok(Some(_)) = c.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = c.kill();
        let _ = c.wait();
    }
}

/// A workspace binary next to the running one (`tactiled`, `tactilectl` beside `tactile-sim`).
pub fn sibling(name: &str) -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("locating this program")?;
    let p = exe.with_file_name(name);
    if !p.is_file() {
        bail!(
            "{name} is not next to {} ; build it: cargo build --release -p tactile-hil-sim \
             -p tactile-daemon -p tactile-client",
            exe.display()
        );
    }
    Ok(p)
}
