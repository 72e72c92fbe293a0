//! Shared-memory segments a process left half made when it was killed while creating them.
//!
//! iceoryx2 (0.10) makes a segment in three steps: `shm_open` it empty and write-only, size it,
//! initialise it and only then make it readable. A process killed between the first two steps
//! leaves an empty, write-only segment, and iceoryx2 waits for that segment to be sized with no
//! timeout (`iceoryx2-cal`, `dynamic_storage/posix_shared_memory.rs`: the `MappingSizeIsZero`
//! arm of `open_impl` retries forever). Every later node creation, which cleans up the dead
//! node and so opens its services, and every opener of that service, then hangs: a `tactiled`
//! killed at the wrong moment stopped every later process of the machine (CI did hang there).
//!
//! No crate or iceoryx2 setting helps (the wait ignores the builder's timeout), so this module
//! removes such segments before this project opens a node or a service: a segment of this user
//! under the iceoryx2 prefix, empty, readable by nobody and untouched for [`GRACE`] is one whose
//! creator died. A living creator sizes its segment microseconds after creating it; one found
//! younger than [`GRACE`] is waited for (at most [`GRACE`]) until it is sized or old enough.

use std::path::Path;
use std::time::{Duration, Instant, SystemTime};

/// How long an empty, write-only segment may stay untouched before it counts as abandoned.
pub const GRACE: Duration = Duration::from_secs(3);

/// Where Linux keeps POSIX shared memory.
const SHM_DIR: &str = "/dev/shm";

/// Remove the unfinished segments of dead creators ([module docs](self)); how many were
/// removed. Waits at most [`GRACE`], and only while a young unfinished segment exists.
pub fn remove_unfinished_segments() -> usize {
    let config = iceoryx2::config::Config::global_config();
    let prefix = config.global.prefix.to_string();
    remove_in(Path::new(SHM_DIR), &prefix, GRACE)
}

/// [`remove_unfinished_segments`] in `dir`, for names starting with `prefix`.
fn remove_in(dir: &Path, prefix: &str, grace: Duration) -> usize {
    let deadline = Instant::now() + grace;
    let mut removed = 0;
    loop {
        // A last look after the deadline: what was young at the start is old enough by then.
        let out_of_time = Instant::now() >= deadline;
        let mut young = false;
        let Ok(entries) = std::fs::read_dir(dir) else {
            return removed;
        };
        for entry in entries.flatten() {
            let name = entry.file_name();
            if !name.to_string_lossy().starts_with(prefix) {
                continue;
            }
            let Some(age) = age_if_unfinished(&entry.path()) else {
                continue;
            };
            if age < grace {
                young = true;
                continue;
            }
            // Checked again just before: a creator that sized it meanwhile keeps it.
            if age_if_unfinished(&entry.path()).is_some()
                && std::fs::remove_file(entry.path()).is_ok()
            {
                removed += 1;
                tracing::warn!(
                    segment = %name.to_string_lossy(),
                    "removed a shared-memory segment a killed process left unfinished"
                );
            }
        }
        if !young || out_of_time {
            return removed;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// How long ago the file at `path` was last changed, when it is an unfinished segment of this
/// user: a regular file, empty, with no read permission for anyone.
fn age_if_unfinished(path: &Path) -> Option<Duration> {
    use std::os::unix::fs::MetadataExt;
    let meta = std::fs::symlink_metadata(path).ok()?;
    // SAFETY: geteuid has no preconditions and cannot fail.
    let me = unsafe { libc::geteuid() };
    if !meta.is_file() || meta.len() != 0 || meta.uid() != me || meta.mode() & 0o444 != 0 {
        return None;
    }
    // The later of the content's and the inode's change (a chmod or truncate is a change).
    let changed = SystemTime::UNIX_EPOCH
        + Duration::new(
            u64::try_from(meta.ctime()).unwrap_or(0),
            u32::try_from(meta.ctime_nsec()).unwrap_or(0),
        );
    let touched = meta.modified().map_or(changed, |m| m.max(changed));
    Some(
        SystemTime::now()
            .duration_since(touched)
            .unwrap_or(Duration::ZERO),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    fn file(dir: &Path, name: &str, bytes: &[u8], mode: u32) {
        let p = dir.join(name);
        std::fs::write(&p, bytes).expect("write");
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode)).expect("chmod");
    }

    #[test]
    fn only_empty_write_only_segments_under_the_prefix_are_removed_once_old() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        file(d, "iox2_a.dynamic", b"", 0o200);
        file(d, "iox2_b.dynamic", b"x", 0o200);
        file(d, "iox2_c.dynamic", b"", 0o600);
        file(d, "other_d.dynamic", b"", 0o200);
        // Young: waited for, then removed once the grace is over.
        assert_eq!(remove_in(d, "iox2_", Duration::from_millis(1500)), 1);
        let left: std::collections::BTreeSet<String> = std::fs::read_dir(d)
            .expect("list")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .collect();
        let expected: std::collections::BTreeSet<String> =
            ["iox2_b.dynamic", "iox2_c.dynamic", "other_d.dynamic"]
                .map(String::from)
                .into();
        assert_eq!(left, expected);
        // Nothing unfinished: no wait, nothing removed.
        assert_eq!(remove_in(d, "iox2_", Duration::from_secs(3600)), 0);
    }
}
