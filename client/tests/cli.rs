//! The real `tactilectl` binary against a fake daemon over real iceoryx2 shared memory. Each
//! test has its own service prefix; the fake serves on a thread of the test process, and its
//! service and ports exist before `tactilectl` starts.

use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::{Node, ipc};
use serde_json::Value;
use tactile_ipc::{
    ControlKind, ControlRequest, ControlResponse, ControlStatus, N_ELECTRODES, ServiceNames,
    ServoStateCode, ServoStatus,
};

fn prefix(test: &str) -> ServiceNames {
    ServiceNames::unique(&format!("test-client/{test}")).expect("prefix")
}

fn node() -> Node<ipc::Service> {
    tactile_ipc::services::node().expect("node")
}

/// What one run of `tactilectl` did.
struct Run {
    code: i32,
    stdout: String,
    stderr: String,
    elapsed: Duration,
}

fn tactilectl_in(names: &ServiceNames, args: &[&str], dir: Option<&std::path::Path>) -> Run {
    let started = Instant::now();
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_tactilectl"));
    cmd.arg("--prefix")
        .arg(names.prefix())
        .args(args)
        .env_remove("TACTILE_CLIENT_CONFIG")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    if let Some(d) = dir {
        cmd.current_dir(d);
    }
    let mut child = cmd.spawn().expect("spawn tactilectl");
    let deadline = started + Duration::from_secs(60);
    while child.try_wait().expect("wait").is_none() {
        let late = Instant::now() > deadline;
        if late {
            let _ = child.kill();
        }
        assert!(!late, "tactilectl {args:?} did not end within 60 s");
        std::thread::sleep(Duration::from_millis(5));
    }
    let out = child.wait_with_output().expect("output");
    Run {
        code: out.status.code().unwrap_or(-1),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
        elapsed: started.elapsed(),
    }
}

fn tactilectl(names: &ServiceNames, args: &[&str]) -> Run {
    tactilectl_in(names, args, None)
}

/// An answer of `status` to `req`, every other field as a daemon without a model would send.
fn answer(req: &ControlRequest, status: ControlStatus, message: &str) -> ControlResponse {
    ControlResponse::answer(req, status, message)
}

type Answer = Box<dyn Fn(&ControlRequest) -> Option<ControlResponse> + Send>;

/// A control server on a thread that records every request and answers it with `answer`
/// (`None`: no answer). Stops and drops its ports when dropped.
struct FakeDaemon {
    stop: Arc<AtomicBool>,
    requests: Arc<Mutex<Vec<ControlRequest>>>,
    thread: Option<JoinHandle<()>>,
}

impl FakeDaemon {
    fn serve(names: &ServiceNames, answer: Answer) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let requests = Arc::new(Mutex::new(Vec::new()));
        let (ready_tx, ready_rx) = mpsc::channel();
        let names = names.clone();
        let thread = {
            let stop = Arc::clone(&stop);
            let requests = Arc::clone(&requests);
            std::thread::spawn(move || {
                let node = node();
                let server = tactile_ipc::services::server::<tactile_ipc::services::Control>(
                    &node,
                    &names,
                    tactile_ipc::services::Access::OpenOrCreate,
                )
                .expect("server");
                ready_tx.send(()).expect("ready");
                // Requests left unanswered stay alive until the end, like a daemon that hangs.
                let mut unanswered = Vec::new();
                while !stop.load(Ordering::Relaxed) {
                    while let Some(active) = server.receive().expect("receive") {
                        let req = *active.payload();
                        requests.lock().expect("lock").push(req);
                        match answer(&req) {
                            Some(resp) => active.send_copy(resp).expect("answer"),
                            None => unanswered.push(active),
                        }
                    }
                    std::thread::sleep(Duration::from_millis(1));
                }
                drop(unanswered);
                drop(server);
                drop(node);
            })
        };
        ready_rx
            .recv_timeout(Duration::from_secs(20))
            .expect("fake daemon ready");
        Self {
            stop,
            requests,
            thread: Some(thread),
        }
    }

    fn requests(&self) -> Vec<ControlRequest> {
        self.requests.lock().expect("lock").clone()
    }
}

impl Drop for FakeDaemon {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn ok_daemon(names: &ServiceNames, message: &'static str) -> FakeDaemon {
    FakeDaemon::serve(
        names,
        Box::new(move |req| Some(answer(req, ControlStatus::Ok, message))),
    )
}

fn temp_dir(test: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("tactilectl-{test}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

#[test]
fn enable_sends_enable_and_exits_0() {
    let names = prefix("enable");
    let daemon = ok_daemon(&names, "servoing enabled");
    let run = tactilectl(&names, &["enable"]);
    assert_eq!(run.code, 0, "{}\n{}", run.stdout, run.stderr);
    assert!(run.stdout.contains("servoing enabled"), "{}", run.stdout);
    let reqs = daemon.requests();
    assert_eq!(reqs.len(), 1, "{reqs:?}");
    assert_eq!(reqs[0].kind, ControlKind::Enable as u32);

    // The other argument-less requests carry their kinds.
    for (args, kind) in [
        (&["disable"][..], ControlKind::Disable),
        (&["calibrate"], ControlKind::Calibrate),
        (&["target", "capture"], ControlKind::SetTargetCapture),
        (&["target", "clear"], ControlKind::ClearTarget),
    ] {
        let run = tactilectl(&names, args);
        assert_eq!(run.code, 0, "{args:?}: {}", run.stderr);
        let last = *daemon.requests().last().expect("request");
        assert_eq!(last.kind, kind as u32, "{args:?}");
    }
    assert_eq!(daemon.requests().len(), 5, "each request is sent once");
}

#[test]
fn a_refused_request_exits_2_and_prints_the_message() {
    let names = prefix("refused");
    let daemon = FakeDaemon::serve(
        &names,
        Box::new(|req| {
            Some(if req.kind == ControlKind::Enable as u32 {
                answer(
                    req,
                    ControlStatus::Refused,
                    "no target set; run `tactilectl target capture` first",
                )
            } else {
                answer(
                    req,
                    ControlStatus::Error,
                    "calibration failed: sensor silent",
                )
            })
        }),
    );
    let run = tactilectl(&names, &["enable"]);
    assert_eq!(run.code, 2, "{}\n{}", run.stdout, run.stderr);
    assert!(
        run.stderr.contains("refused") && run.stderr.contains("no target set"),
        "{}",
        run.stderr
    );
    // With --json the answer is still printed, as JSON, on stdout.
    let run = tactilectl(&names, &["--json", "enable"]);
    assert_eq!(run.code, 2);
    let v: Value = serde_json::from_str(run.stdout.trim()).expect("JSON");
    assert_eq!(v["status"], "refused");
    assert_eq!(v["kind"], "enable");
    // A failed request is exit code 2 too.
    let run = tactilectl(&names, &["calibrate"]);
    assert_eq!(run.code, 2, "{}", run.stderr);
    assert!(run.stderr.contains("sensor silent"), "{}", run.stderr);
    assert_eq!(daemon.requests().len(), 3);
}

#[test]
fn target_latent_carries_negative_numbers() {
    let names = prefix("latent");
    let daemon = FakeDaemon::serve(
        &names,
        Box::new(|req| {
            let mut resp = answer(req, ControlStatus::Ok, "target set");
            resp.target = req.latent;
            Some(resp)
        }),
    );
    let run = tactilectl(&names, &["target", "latent", "-0.1", "0.2", "0.3"]);
    assert_eq!(run.code, 0, "{}\n{}", run.stdout, run.stderr);
    assert!(
        run.stdout.contains("[-0.1000, 0.2000, 0.3000]"),
        "{}",
        run.stdout
    );
    let reqs = daemon.requests();
    assert_eq!(reqs.len(), 1);
    assert_eq!(reqs[0].kind, ControlKind::SetTargetLatent as u32);
    assert_eq!(reqs[0].latent, [-0.1, 0.2, 0.3]);
    // Not a number: refused before anything is sent.
    let run = tactilectl(&names, &["target", "latent", "NaN", "0", "0"]);
    assert_eq!(run.code, 1, "{}", run.stderr);
    assert_eq!(daemon.requests().len(), 1);
}

#[test]
fn target_set_file_carries_the_reading() {
    let names = prefix("reading");
    let daemon = ok_daemon(&names, "target set from reading");
    let dir = temp_dir("reading");
    let reading: Vec<f64> = (0..N_ELECTRODES).map(|i| i as f64 * 1.5 - 4.0).collect();
    let json = dir.join("target.json");
    std::fs::write(&json, serde_json::json!({ "reading": reading }).to_string()).expect("write");
    let run = tactilectl(
        &names,
        &["target", "set", "--file", json.to_str().expect("utf8")],
    );
    assert_eq!(run.code, 0, "{}\n{}", run.stdout, run.stderr);
    let reqs = daemon.requests();
    assert_eq!(reqs.len(), 1);
    assert_eq!(reqs[0].kind, ControlKind::SetTargetReading as u32);
    assert_eq!(reqs[0].reading.to_vec(), reading);

    // Plain text works too.
    let txt = dir.join("target.txt");
    let words: Vec<String> = reading.iter().map(|v| v.to_string()).collect();
    std::fs::write(&txt, words.join(", ")).expect("write");
    let run = tactilectl(
        &names,
        &["target", "set", "--file", txt.to_str().expect("utf8")],
    );
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert_eq!(daemon.requests()[1].reading.to_vec(), reading);

    // A short file is refused with its name, and nothing is sent.
    let short = dir.join("short.txt");
    std::fs::write(&short, "1 2 3").expect("write");
    let run = tactilectl(
        &names,
        &["target", "set", "--file", short.to_str().expect("utf8")],
    );
    assert_eq!(run.code, 1, "{}", run.stderr);
    assert!(
        run.stderr.contains("short.txt") && run.stderr.contains("3 numbers"),
        "{}",
        run.stderr
    );
    assert_eq!(daemon.requests().len(), 2);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn model_info_json_prints_parseable_json() {
    let names = prefix("model");
    let daemon = FakeDaemon::serve(
        &names,
        Box::new(|req| {
            let mut resp = answer(req, ControlStatus::Ok, "model in use");
            resp.model_hash = [0x5a; 32];
            resp.model_dynamics = 1;
            resp.model_method = 1;
            resp.model_step_samples = 4;
            resp.model_beta = 0.25;
            resp.model_contact_threshold = 35.0;
            resp.model_latent_min = [-1.0, -2.0, -3.0];
            resp.model_latent_max = [1.0, 2.0, 3.0];
            resp.cycles = 1234;
            resp.compute_ns = [10_000, 20_000, 30_000, 40_000];
            resp.latency_ns = [100_000, 200_000, 300_000, 400_000];
            Some(resp)
        }),
    );
    let run = tactilectl(&names, &["model", "info", "--json"]);
    assert_eq!(run.code, 0, "{}\n{}", run.stdout, run.stderr);
    let v: Value = serde_json::from_str(run.stdout.trim()).expect("JSON");
    assert_eq!(v["kind"], "model_info");
    assert_eq!(v["status"], "ok");
    assert_eq!(v["model"]["hash"], "5a".repeat(32));
    assert_eq!(v["model"]["dynamics"], "NL");
    assert_eq!(v["model"]["method"], "NJ");
    assert_eq!(v["model"]["step_samples"], 4);
    assert_eq!(v["model"]["latent_min"][2], -3.0);
    assert_eq!(v["stats"]["cycles"], 1234);

    // The text forms.
    let run = tactilectl(&names, &["model", "info"]);
    assert_eq!(run.code, 0);
    assert!(
        run.stdout.contains("dynamics          NL") && run.stdout.contains("5a5a"),
        "{}",
        run.stdout
    );
    let run = tactilectl(&names, &["stats"]);
    assert_eq!(run.code, 0);
    assert!(
        run.stdout.contains("p99.9") && run.stdout.contains("400.0"),
        "{}",
        run.stdout
    );
    let kinds: Vec<u32> = daemon.requests().iter().map(|r| r.kind).collect();
    assert_eq!(
        kinds,
        [
            ControlKind::ModelInfo as u32,
            ControlKind::ModelInfo as u32,
            ControlKind::Stats as u32
        ]
    );
}

#[test]
fn model_load_sends_the_absolute_path() {
    let names = prefix("load");
    let daemon = ok_daemon(&names, "model loaded");
    let dir = temp_dir("load");
    std::fs::write(dir.join("m.safetensors"), b"not really a model").expect("write");
    let run = tactilectl_in(&names, &["model", "load", "m.safetensors"], Some(&dir));
    assert_eq!(run.code, 0, "{}\n{}", run.stdout, run.stderr);
    let reqs = daemon.requests();
    assert_eq!(reqs.len(), 1);
    assert_eq!(reqs[0].kind, ControlKind::LoadModel as u32);
    let expected = std::fs::canonicalize(dir.join("m.safetensors")).expect("canonical");
    assert_eq!(
        reqs[0].path.as_str().expect("utf8"),
        expected.to_str().expect("utf8")
    );
    // A missing file is refused before anything is sent.
    let run = tactilectl_in(
        &names,
        &["model", "load", "missing.safetensors"],
        Some(&dir),
    );
    assert_eq!(run.code, 1, "{}", run.stderr);
    assert!(run.stderr.contains("missing.safetensors"), "{}", run.stderr);
    assert_eq!(daemon.requests().len(), 1);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn no_daemon_exits_3_and_says_it_is_not_running() {
    let names = prefix("none");
    for args in [&["enable"][..], &["status"], &["stats", "--json"]] {
        let run = tactilectl(&names, args);
        assert_eq!(run.code, 3, "{args:?}: {}\n{}", run.stdout, run.stderr);
        assert!(
            run.stderr.contains("not running") && run.stderr.contains(names.prefix()),
            "{}",
            run.stderr
        );
        // About a second is expected; the machine is shared and noisy.
        assert!(run.elapsed < Duration::from_secs(10), "{:?}", run.elapsed);
    }
}

#[test]
fn a_daemon_that_does_not_answer_is_exit_3_after_the_timeout() {
    let names = prefix("silent");
    let daemon = FakeDaemon::serve(&names, Box::new(|_| None));
    let run = tactilectl(&names, &["--timeout-ms", "300", "enable"]);
    assert_eq!(run.code, 3, "{}\n{}", run.stdout, run.stderr);
    assert!(
        run.stderr.contains("no answer") && run.stderr.contains("300 ms"),
        "{}",
        run.stderr
    );
    assert!(
        run.elapsed >= Duration::from_millis(300),
        "{:?}",
        run.elapsed
    );
    assert_eq!(daemon.requests().len(), 1, "sent exactly once");
}

/// A publisher of `status` every 5 ms on a thread; stops and drops its ports when dropped.
struct FakeStatus {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl FakeStatus {
    fn publish(names: &ServiceNames, status: ServoStatus) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = mpsc::channel();
        let names = names.clone();
        let thread = {
            let stop = Arc::clone(&stop);
            std::thread::spawn(move || {
                let node = node();
                let publisher = tactile_ipc::services::publisher::<tactile_ipc::ServoStatus>(
                    &node,
                    &names,
                    tactile_ipc::services::Access::OpenOrCreate,
                )
                .expect("publisher");
                ready_tx.send(()).expect("ready");
                let mut s = status;
                while !stop.load(Ordering::Relaxed) {
                    publisher.update_connections().expect("connections");
                    publisher.send_copy(s).expect("send");
                    s.seq += 1;
                    s.cycles += 1;
                    std::thread::sleep(Duration::from_millis(5));
                }
                drop(publisher);
                drop(node);
            })
        };
        ready_rx
            .recv_timeout(Duration::from_secs(20))
            .expect("fake status ready");
        Self {
            stop,
            thread: Some(thread),
        }
    }
}

impl Drop for FakeStatus {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn servoing() -> ServoStatus {
    ServoStatus {
        seq: 100,
        timestamp_ns: 5_000_000,
        sample_seq: 99,
        state: ServoStateCode::Servoing as u32,
        reason: 0,
        latent: [0.1, 0.2, -0.3],
        target: [0.0, 0.0, 0.0],
        latent_error: 0.374,
        pressure: 250.0,
        twist: [0.001, -0.002, 0.0, 0.0, 0.0, 0.01],
        has_target: 1,
        enabled: 1,
        electrode_fault: 0,
        _reserved: 0,
        failed_electrodes: 0,
        cycles: 5000,
        deadline_misses: 1,
        rejected_samples: 2,
        state_changes: 3,
        compute_ns: 15_000,
        latency_ns: 300_000,
        model_hash: [0x11; 32],
    }
}

#[test]
fn status_json_prints_the_published_state() {
    let names = prefix("status");
    let _publisher = FakeStatus::publish(&names, servoing());
    let run = tactilectl(&names, &["status", "--json"]);
    assert_eq!(run.code, 0, "{}\n{}", run.stdout, run.stderr);
    let v: Value = serde_json::from_str(run.stdout.trim()).expect("JSON");
    assert_eq!(v["state"], "servoing");
    assert_eq!(v["state_code"], 1);
    assert_eq!(v["enabled"], true);
    assert_eq!(v["target"][0], 0.0);
    assert_eq!(v["latent"][2], -0.3);
    assert_eq!(v["model_hash"], "11".repeat(32));

    let run = tactilectl(&names, &["status"]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert!(
        run.stdout.contains("servoing (reason 0: none)"),
        "{}",
        run.stdout
    );
}

#[test]
fn a_status_service_without_statuses_is_not_running() {
    let names = prefix("quiet");
    let node = node();
    let service = tactile_ipc::services::servo_status(
        &node,
        &names,
        tactile_ipc::services::Access::OpenOrCreate,
    )
    .expect("status service");
    let run = tactilectl(&names, &["--timeout-ms", "200", "status"]);
    assert_eq!(run.code, 3, "{}\n{}", run.stdout, run.stderr);
    assert!(
        run.stderr.contains("not running") && run.stderr.contains("no status"),
        "{}",
        run.stderr
    );
    drop(service);
    drop(node);
}

#[test]
fn bad_arguments_are_exit_1_and_help_is_exit_0() {
    let names = prefix("args");
    let run = tactilectl(&names, &["target", "latent", "1", "2"]);
    assert_eq!(run.code, 1, "{}", run.stderr);
    let run = tactilectl(&names, &["--help"]);
    assert_eq!(run.code, 0);
    assert!(run.stdout.contains("Exit codes"), "{}", run.stdout);
    let run = tactilectl(&names, &["completions", "bash"]);
    assert_eq!(run.code, 0);
    assert!(run.stdout.contains("tactilectl"), "{}", run.stdout);
    let run = tactilectl(&names, &["--timeout-ms", "0", "enable"]);
    assert_eq!(run.code, 1, "{}", run.stderr);
    assert!(run.stderr.contains("timeout_ms"), "{}", run.stderr);
}

#[test]
fn status_watch_prints_json_lines_until_ctrl_c() {
    use std::io::BufRead;
    let names = prefix("watch");
    let _publisher = FakeStatus::publish(&names, servoing());
    let mut child = Command::new(env!("CARGO_BIN_EXE_tactilectl"))
        .args(["--prefix", names.prefix(), "status", "--watch", "--json"])
        .env_remove("TACTILE_CLIENT_CONFIG")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn");
    let stdout = child.stdout.take().expect("stdout");
    let (tx, rx) = mpsc::channel();
    let reader = std::thread::spawn(move || {
        for line in std::io::BufReader::new(stdout).lines() {
            let Ok(line) = line else { break };
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let started = Instant::now();
    let mut lines = Vec::new();
    while lines.len() < 3 {
        match rx.recv_timeout(Duration::from_secs(20)) {
            Ok(l) => lines.push(l),
            Err(_) => {
                let _ = child.kill();
                panic!("only {} status lines: {lines:?}", lines.len());
            }
        }
    }
    let elapsed = started.elapsed();
    // Ctrl-C.
    let killed = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .expect("kill");
    assert!(killed.success());
    let deadline = Instant::now() + Duration::from_secs(10);
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("tactilectl status --watch did not stop on SIGINT");
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    assert_eq!(status.code(), Some(0), "{status:?}");
    let _ = reader.join();
    let mut seqs = Vec::new();
    for l in &lines {
        let v: Value = serde_json::from_str(l).expect("a JSON line");
        assert_eq!(v["state"], "servoing");
        seqs.push(v["seq"].as_u64().expect("seq"));
    }
    // At most one line per 100 ms: statuses come every 5 ms, so lines skip many.
    assert!(seqs.windows(2).all(|w| w[1] > w[0]), "{seqs:?}");
    assert!(
        elapsed >= Duration::from_millis(150),
        "3 lines in {elapsed:?}: not rate-limited"
    );
}
