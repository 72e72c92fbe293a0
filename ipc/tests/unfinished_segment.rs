//! A process killed while iceoryx2 created one of its segments leaves it empty and write-only,
//! and iceoryx2 0.10 waits for such a segment forever (`tactile_ipc::unfinished`). This test
//! leaves exactly that behind a real killed process: the child (this binary run again) creates
//! a service under a prefix of its own and is SIGKILLed; its service's dynamic segment is then
//! put back into the state a kill between `shm_open` and `ftruncate` leaves. Creating a node
//! (which cleans up the dead child) and opening the child's service must then come back; before
//! the fix both hung (CI ran out of its 90 minutes there).

use std::collections::BTreeSet;
use std::io::{BufRead, BufReader};
use std::os::unix::fs::PermissionsExt;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::Duration;

use tactile_ipc::ServiceNames;
use tactile_ipc::services::{self, Access};

const CHILD: &str = "TACTILE_UNFINISHED_SEGMENT_CHILD";

/// The `.dynamic` segments of this user in /dev/shm.
fn dynamic_segments() -> BTreeSet<PathBuf> {
    std::fs::read_dir("/dev/shm")
        .expect("/dev/shm")
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "dynamic"))
        .collect()
}

/// The child: creates the status service under the prefix it is given, says so, and waits to
/// be killed. A plain run of this test (no prefix given) does nothing.
#[test]
fn child_creates_a_service_and_waits() {
    let Ok(prefix) = std::env::var(CHILD) else {
        return;
    };
    let names = ServiceNames::new(&prefix).expect("prefix");
    let node = services::node().expect("node");
    let _status =
        services::servo_status(&node, &names, Access::OpenOrCreate).expect("status service");
    println!("unfinished-segment-child-ready");
    std::thread::sleep(Duration::from_secs(120));
}

#[test]
fn a_segment_left_unfinished_by_a_killed_process_hangs_nothing() {
    if std::env::var(CHILD).is_ok() {
        return;
    }
    let names = ServiceNames::unique("test-unfinished").expect("prefix");
    // Other processes of the machine may create segments meanwhile: the child's is the one
    // that appeared while it started, and the run is repeated if more than one did.
    let segment = (0..5)
        .find_map(|_| {
            let before = dynamic_segments();
            let mut child = Command::new(std::env::current_exe().expect("this test"))
                .args([
                    "--exact",
                    "child_creates_a_service_and_waits",
                    "--nocapture",
                ])
                .env(CHILD, names.prefix())
                .stdout(Stdio::piped())
                .spawn()
                .expect("child");
            let stdout = child.stdout.take().expect("stdout");
            let ready = BufReader::new(stdout)
                .lines()
                .map_while(Result::ok)
                .any(|l| l.contains("unfinished-segment-child-ready"));
            let after = dynamic_segments();
            child.kill().expect("kill");
            child.wait().expect("reap");
            assert!(ready, "the child did not create its service");
            let new: Vec<_> = after.difference(&before).cloned().collect();
            (new.len() == 1).then(|| new[0].clone())
        })
        .expect("the child's segment among others five times over");
    // What a kill between shm_open and ftruncate leaves: empty and write-only.
    std::fs::OpenOptions::new()
        .write(true)
        .open(&segment)
        .and_then(|f| f.set_len(0))
        .expect("empty the segment");
    std::fs::set_permissions(&segment, std::fs::Permissions::from_mode(0o200)).expect("chmod");

    // In a thread, so a regression fails the test instead of hanging the suite.
    let (tx, rx) = std::sync::mpsc::channel();
    let opener = names.clone();
    std::thread::spawn(move || {
        let node = services::node().expect("node");
        let opened = services::servo_status(&node, &opener, Access::OpenOrCreate).is_ok();
        let _ = tx.send(opened);
    });
    let opened = rx
        .recv_timeout(Duration::from_secs(120))
        .expect("creating a node or opening the service hung on the unfinished segment");
    assert!(opened, "the service could not be opened again");
    assert!(!segment.exists(), "the unfinished segment is still there");
}
