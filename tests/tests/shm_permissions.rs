//! Shared memory is the service user's alone (issue 8, item 6): with `tactiled` running (every
//! service of the loop and the control service created), every iceoryx2 file this user owns in
//! `/dev/shm` and `/tmp/iceoryx2` is readable and writable by the owner only, and no directory
//! is writable by anyone else. The one exception is iceoryx2 0.10's global management segment
//! (`iox2_*.global_mgmt`, a node counter it opens for every user on purpose:
//! `GlobalManagementSegment::open_or_create` sets `enable_global_access`); docs/SECURITY.md says
//! what that allows.

use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::Path;
use std::time::{Duration, Instant};

use tactile_ipc::ServiceNames;
use tactile_tests::{Proc, workspace_root};

/// (path, mode, is a directory) of every `iox2*` entry owned by `uid` under `root`.
fn entries(root: &Path, uid: u32, out: &mut Vec<(String, u32, bool)>) {
    let Ok(rd) = std::fs::read_dir(root) else {
        return;
    };
    for e in rd.flatten() {
        let Ok(meta) = e.path().symlink_metadata() else {
            continue; // removed while we looked (another test's service going away)
        };
        let name = e.file_name().to_string_lossy().into_owned();
        if meta.uid() != uid {
            continue;
        }
        if meta.is_dir() {
            out.push((
                e.path().display().to_string(),
                meta.permissions().mode() & 0o777,
                true,
            ));
            entries(&e.path(), uid, out);
        } else if name.starts_with("iox2") {
            out.push((
                e.path().display().to_string(),
                meta.permissions().mode() & 0o777,
                false,
            ));
        }
    }
}

#[test]
fn shared_memory_is_the_service_users_alone() {
    let names = ServiceNames::unique("test-perm").expect("prefix");
    let dir = tempfile::tempdir().expect("tempdir");
    let cfg = dir.path().join("daemon.toml");
    let model = workspace_root().join("models/default.safetensors");
    std::fs::write(
        &cfg,
        format!(
            "[ipc]\nprefix = \"{}\"\n[model]\npath = \"{}\"\n[realtime]\nsched_fifo = false\nlock_memory = false\n",
            names.prefix(),
            model.display()
        ),
    )
    .expect("config");
    let _daemon = Proc::spawn("tactiled", &["--config", &cfg.display().to_string()]);
    // Wait until its control service exists (it creates the loop's services first).
    let deadline = Instant::now() + Duration::from_secs(30);
    while tactile_client::Client::connect(&names, Duration::from_millis(200)).is_err() {
        assert!(
            Instant::now() < deadline,
            "tactiled did not serve control within 30 s"
        );
        std::thread::sleep(Duration::from_millis(20));
    }

    // SAFETY: getuid has no preconditions.
    let uid = unsafe { libc::getuid() };
    let mut found = Vec::new();
    entries(Path::new("/dev/shm"), uid, &mut found);
    let mut tmp = Vec::new();
    entries(Path::new("/tmp/iceoryx2"), uid, &mut tmp);
    found.extend(tmp);
    let files = found.iter().filter(|(_, _, d)| !d).count();
    assert!(files >= 10, "only {files} iceoryx2 files found: {found:?}");
    let bad: Vec<_> = found
        .iter()
        .filter(|(path, mode, is_dir)| {
            if *is_dir {
                // Listing by the group is allowed; writing by anyone but the owner is not.
                mode & 0o022 != 0
            } else {
                mode & 0o077 != 0 && !path.ends_with(".global_mgmt")
            }
        })
        .collect();
    assert!(bad.is_empty(), "open to other users: {bad:?}");
}
