//! The live flow of a real robot, end to end on one machine (issue 17): `tactiled` running with
//! no model, the simulator in real time moving the arm through demonstrations (standing in for a
//! person who moves it by hand), `tactile-train record --sensor` recording them, a small
//! training of that recording, `tactile-train publish` to the running daemon, and the servo
//! converging on most of a few targets with the published model (`tactile-sim eval --attach`).
//! Real processes, real shared memory, a service prefix of its own.

use std::process::{Command, Output, Stdio};

use tactile_ipc::ServiceNames;
use tactile_tests::{Proc, binary, workspace_root};

/// One demonstration per sub-part and motion (rotation 0-20, translation 21-48), shortened.
const DEMOS: &str = "0,3,6,9,12,15,18,21,25,29,33,37,41,45";
const SCALE: &str = "0.2";
/// Iterations of the small training.
const ITERATIONS: &str = "20000";
const TRIALS: u32 = 6;

fn run(bin: &str, args: &[&str]) -> Output {
    let out = Command::new(binary(bin).expect("binary"))
        .args(args)
        .env_remove("TACTILE_TRAINER_CONFIG")
        .env_remove("TACTILE_SIM_CONFIG")
        .env_remove("TACTILE_CLIENT_CONFIG")
        .env("RAYON_NUM_THREADS", "1")
        .stdin(Stdio::null())
        .output()
        .expect("run");
    println!(
        "{bin} {}: {}\n  stdout: {}\n  stderr: {}",
        args.join(" "),
        out.status,
        String::from_utf8_lossy(&out.stdout).trim(),
        String::from_utf8_lossy(&out.stderr).trim()
    );
    out
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

#[test]
fn record_live_demonstrations_train_publish_and_servo() {
    let names = ServiceNames::unique("test-live-flow").expect("prefix");
    let prefix = names.prefix().to_owned();
    let dir = tempfile::tempdir().expect("tmp");
    let sensor = workspace_root().join("sensors/biotac.toml");
    let sensor = sensor.to_str().expect("utf8");
    let recording = dir.path().join("live.mcap");
    let model = dir.path().join("live.safetensors");

    // The daemon, with no model yet, as on a robot before its first training.
    let cfg = dir.path().join("daemon.toml");
    std::fs::write(
        &cfg,
        format!(
            "[ipc]\nprefix = \"{prefix}\"\n[realtime]\nsched_fifo = false\nlock_memory = false\n"
        ),
    )
    .expect("daemon config");
    let mut daemon = Proc::spawn("tactiled", &["--config", cfg.to_str().expect("utf8")]);

    // The recorder first, until it says it records (what the simulator sends before is not
    // kept), then the simulator demonstrating.
    let mut recorder = tactile_tests::demonstrating::start_recorder(
        &prefix,
        std::path::Path::new(sensor),
        &recording,
        &dir.path().join("record.log"),
    );
    let mut sim = Proc::spawn(
        "tactile-sim",
        &[
            "--prefix", &prefix, "run", "--mode", "realtime", "--demo", DEMOS, "--scale", SCALE,
        ],
    );
    tactile_tests::demonstrating::wait_demos_done(&prefix, 300);
    recorder.signal(libc::SIGINT);
    let (code, _) = recorder.stop();
    let log = std::fs::read_to_string(dir.path().join("record.log")).unwrap_or_default();
    assert_eq!(code, Some(0), "tactile-train record: {log}");
    println!("record: {log}");

    // A recording of another sensor than the one named is refused, with what to do.
    let other = workspace_root().join("sensors/dome.toml");
    let wrong = run(
        "tactile-train",
        &[
            "train",
            recording.to_str().expect("utf8"),
            "--sensor",
            other.to_str().expect("utf8"),
            "--out",
            model.to_str().expect("utf8"),
            "--iterations",
            "10",
        ],
    );
    assert!(!wrong.status.success());
    assert!(
        text(&wrong.stderr).contains("is a recording of the sensor `biotac`, not of `dome`"),
        "{}",
        text(&wrong.stderr)
    );
    assert!(!model.exists());

    let trained = run(
        "tactile-train",
        &[
            "train",
            recording.to_str().expect("utf8"),
            "--sensor",
            sensor,
            "--out",
            model.to_str().expect("utf8"),
            "--iterations",
            ITERATIONS,
            // One candidate: the flow is what this test checks (the trainer's tests check the
            // candidates), and CI's time is its cost.
            "--candidates",
            "1",
            "--extra-candidates",
            "0",
            "--no-progress",
        ],
    );
    assert!(trained.status.success(), "{}", text(&trained.stderr));

    let published = run(
        "tactile-train",
        &[
            "--prefix",
            &prefix,
            "publish",
            model.to_str().expect("utf8"),
            "--timeout",
            "20",
        ],
    );
    assert!(
        text(&published.stdout).starts_with("accepted"),
        "{}",
        text(&published.stderr)
    );

    let eval = run(
        "tactile-sim",
        &[
            "--prefix",
            &prefix,
            "eval",
            "--attach",
            "--trials",
            &TRIALS.to_string(),
            "--json",
        ],
    );
    assert!(eval.status.success(), "{}", text(&eval.stderr));
    let v: serde_json::Value = serde_json::from_slice(&eval.stdout).expect("eval JSON");
    let trials = v["trials"].as_array().expect("trials");
    assert_eq!(trials.len(), TRIALS as usize);
    // Reaching is what this flow has always been held to: a model from a fifth of the paper's
    // contact time and 20,000 iterations reaches most targets; whether it also holds them still
    // (the evaluation's success since issue 31) is the small-data models' question (issue 32:
    // offline, the same demonstrations give 94 % reached and 90 % success over 100 trials).
    let ok = trials.iter().filter(|t| t["reached"] == true).count();
    let still = trials.iter().filter(|t| t["success"] == true).count();
    eprintln!(
        "live model: {ok} of {} reached, {still} reached and held",
        trials.len()
    );
    assert!(
        2 * ok > trials.len(),
        "the servo with the published model reached {ok} of {} targets",
        trials.len()
    );

    // The trained model carries a place map (the recording carries the sensor's skin
    // coordinates): a target by place is taken, and one off the demonstrated places is refused
    // with their range.
    let at = run(
        "tactilectl",
        &["--prefix", &prefix, "target", "at", "-5", "10"],
    );
    assert!(at.status.success(), "{}", text(&at.stderr));
    assert!(
        text(&at.stdout).contains("target at u -5.00 mm"),
        "{}",
        text(&at.stdout)
    );
    let off = run(
        "tactilectl",
        &["--prefix", &prefix, "target", "at", "-40", "0"],
    );
    assert!(!off.status.success());
    assert!(
        text(&off.stderr).contains("outside the demonstrated places")
            && text(&off.stderr).contains("the model knows places with u"),
        "{}",
        text(&off.stderr)
    );
    let status = run("tactilectl", &["--prefix", &prefix, "status", "--json"]);
    let status: serde_json::Value = serde_json::from_slice(&status.stdout).expect("status JSON");
    assert!(status.get("place").is_some(), "{status}");

    for p in [&mut sim, &mut daemon] {
        p.signal(libc::SIGTERM);
        let (code, log) = p.stop();
        assert_eq!(code, Some(0), "{log}");
    }
}
