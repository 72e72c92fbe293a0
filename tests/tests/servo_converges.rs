//! The closed loop: `tactile-sim run` in lockstep, `tactiled` with the shipped default model
//! (`models/default.safetensors`, trained by `tactile-train` on the simulator's demonstrations)
//! and `tactilectl`, all separate processes over real iceoryx2 services under this test's own
//! prefix. A target is captured at one contact location, the finger is put at another, servoing
//! is enabled, and the simulator's ground truth says whether the contact point on the skin came
//! closer to the target's.
//!
//! Lockstep makes the run a function of the commands only: the simulator advances one tactile
//! period when the daemon's command for the last sample arrives, so a loaded machine slows the
//! test down but does not change what it measures.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use tactile_ipc::*;
use tactile_tests::{Proc, binary, unique_prefix, workspace_root};

type TruthSub = iceoryx2::port::subscriber::Subscriber<ipc::Service, GroundTruth, ()>;

/// The shipped default model.
fn default_model() -> PathBuf {
    let p = workspace_root().join("models/default.safetensors");
    assert!(
        p.is_file(),
        "{} is missing: it ships with the repository (rebuild it as models/README.md says)",
        p.display()
    );
    p
}

struct Rig {
    names: ServiceNames,
    dir: tempfile::TempDir,
    sim_cfg: PathBuf,
    _sim: Proc,
    daemon: Proc,
    _node: Node<ipc::Service>,
    truth: TruthSub,
    last: Option<GroundTruth>,
}

impl Rig {
    fn start(test: &str) -> Self {
        let names = ServiceNames::new(&unique_prefix("test-servo", test)).expect("prefix");
        let dir = tempfile::tempdir().expect("tmp");
        let sim_cfg = write(
            dir.path(),
            "sim.toml",
            &format!(
                "[ipc]\nprefix = \"{}\"\n[sim]\nmode = \"lockstep\"\nlockstep_timeout_ms = 2000\n",
                names.prefix()
            ),
        );
        let daemon_cfg = write(
            dir.path(),
            "daemon.toml",
            &format!(
                "[ipc]\nprefix = \"{}\"\n[model]\npath = \"{}\"\n[servo]\ncalibration_samples = 20\n\
                 [realtime]\nsched_fifo = false\nlock_memory = false\n",
                names.prefix(),
                default_model().display()
            ),
        );
        let node = NodeBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .expect("node");
        let truth = pubsub::<GroundTruth>(&node, &names.ground_truth(), 64, 2)
            .expect("ground truth service")
            .subscriber_builder()
            .create()
            .expect("ground truth subscriber");
        let sim = Proc::spawn("tactile-sim", &["--config", path(&sim_cfg), "run"]);
        let daemon = Proc::spawn("tactiled", &["--config", path(&daemon_cfg)]);
        let mut rig = Self {
            names,
            dir,
            sim_cfg,
            _sim: sim,
            daemon,
            _node: node,
            truth,
            last: None,
        };
        // The daemon answers every sample (zero twist while idle), so lockstep time runs.
        rig.advance(50);
        rig
    }

    /// Let `samples` tactile periods of simulated time pass; the last ground truth.
    fn advance(&mut self, samples: u64) -> GroundTruth {
        let start = self.last.map_or(0, |t| t.sample_seq);
        let deadline = Instant::now() + Duration::from_secs(60 + samples / 20);
        loop {
            while let Some(t) = self.truth.receive().expect("receive ground truth") {
                self.last = Some(*t);
            }
            if let Some(t) = self.last
                && t.sample_seq >= start + samples
            {
                return t;
            }
            assert!(
                Instant::now() < deadline,
                "the simulator did not advance {samples} samples (at {:?})",
                self.last.map(|t| t.sample_seq)
            );
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// `tactilectl --prefix P ARGS`, which must succeed; its stdout.
    fn ctl(&self, args: &[&str]) -> String {
        let out = Command::new(binary("tactilectl").expect("tactilectl"))
            .args(["--prefix", self.names.prefix()])
            .args(args)
            .output()
            .expect("run tactilectl");
        let text = String::from_utf8_lossy(&out.stdout).into_owned();
        assert!(
            out.status.success(),
            "tactilectl {args:?}: {text}{}",
            String::from_utf8_lossy(&out.stderr)
        );
        text
    }

    /// `tactile-sim ctl ARGS` against this test's simulator, which must succeed.
    fn sim_ctl(&self, args: &[&str]) {
        let out = Command::new(binary("tactile-sim").expect("tactile-sim"))
            .args(["--config", path(&self.sim_cfg), "ctl"])
            .args(args)
            .output()
            .expect("run tactile-sim ctl");
        assert!(
            out.status.success(),
            "tactile-sim ctl {args:?}: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }

    /// Put skin location (u, v) on the handle at `force` N and let the 1 Hz filter settle.
    fn place(&mut self, u: f64, v: f64, force: f64) -> GroundTruth {
        let (u, v, f) = (u.to_string(), v.to_string(), force.to_string());
        self.sim_ctl(&["place-contact", "--", &u, &v, &f]);
        let t = self.advance(300);
        assert_eq!(
            t.in_contact, 1,
            "not in contact after placing at ({u}, {v})"
        );
        t
    }
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).expect("write");
    p
}

fn path(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

fn distance_mm(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
        * 1e3
}

/// Capture a target at `target`, start at `start` (skin coordinates `(u, v)`), servo for
/// `seconds`:
/// (start error, final error, smallest error) of the contact point on the skin, in mm.
fn servo_run(test: &str, target: (f64, f64), start: (f64, f64), seconds: u64) -> (f64, f64, f64) {
    let mut rig = Rig::start(test);
    rig.ctl(&["calibrate"]);
    rig.advance(100);

    let goal = rig.place(target.0, target.1, 2.0);
    rig.ctl(&["target", "capture"]);
    rig.advance(5);
    let from = rig.place(start.0, start.1, 2.0);
    let e0 = distance_mm(&from.contact_point, &goal.contact_point);

    rig.ctl(&["enable"]);
    let mut best = e0;
    let mut now = from;
    for _ in 0..seconds * 10 {
        now = rig.advance(10);
        assert_eq!(now.in_contact, 1, "contact lost while servoing");
        best = best.min(distance_mm(&now.contact_point, &goal.contact_point));
    }
    let e1 = distance_mm(&now.contact_point, &goal.contact_point);
    let status = rig.ctl(&["status"]);
    let stats = rig.ctl(&["stats"]);
    println!(
        "{test}: contact error {e0:.2} mm -> {e1:.2} mm (best {best:.2} mm) after {seconds} s\n\
         {status}{stats}"
    );
    rig.ctl(&["disable"]);
    let (code, log) = rig.daemon.stop();
    assert_eq!(code, Some(0), "{log}");
    drop(rig.dir);
    (e0, e1, best)
}

/// Start 8 mm from the target along the finger (same roll angle), servo 10 s of simulated
/// time: the contact error must at least halve.
fn slide(test: &str, target_u: f64, start_u: f64) {
    let (e0, e1, best) = servo_run(test, (target_u, 0.0), (start_u, 0.0), 10);
    assert!(e0 > 6.0, "the start is only {e0:.2} mm from the target");
    assert!(
        e1 < 0.5 * e0,
        "the contact error went from {e0:.2} mm to {e1:.2} mm (best {best:.2} mm)"
    );
}

#[test]
fn the_servo_slides_the_contact_toward_the_fingertip() {
    slide("to-tip", -0.004, -0.012);
}

#[test]
fn the_servo_slides_the_contact_toward_the_finger_base() {
    slide("to-base", -0.012, -0.004);
}

// Rolling to a target across the pad (the paper's rotational servo) is not tested here: with
// the shipped model the finger loses contact while rolling (ARCHITECTURE.md, "The servo in
// closed loop", has the measurements).
