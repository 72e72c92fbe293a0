//! The live views of the running system (issue 21), with `tactile-sim` (real time), `tactiled`
//! and `tactilectl` as processes over real iceoryx2 services, each test under its own prefix:
//!
//! - `tactilectl serve-foxglove`: a WebSocket client speaking the Foxglove protocol
//!   (`foxglove.sdk.v1`, written here from the protocol, not the SDK) sees every topic advertised
//!   with the flight recorder's schema, subscribes, and decodes messages whose fields are those
//!   of their schemas; a second viewer that subscribes and then stops reading changes neither
//!   the daemon's cycles (one per sample) nor its misses, and the first viewer keeps receiving;
//! - `docs/foxglove-layout.json` names only topics the bridge serves and fields their schemas
//!   have, so the layout cannot drift from the messages;
//! - `tactilectl top`, in a real pseudo-terminal under tmux: the screen shows the daemon's state,
//!   the keys capture a target, enable and disable (seen in the daemon's status), `q` quits.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::net::TcpStream;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;
use tactile_ipc::{ServiceNames, ServoStateCode};
use tactile_tests::system::{node, start_sim_and_daemon, status_sub, wait_calibrated, wait_status};
use tactile_tests::{Proc, binary};
use tungstenite::stream::MaybeTlsStream;
use tungstenite::{Message, WebSocket};

type Ws = WebSocket<MaybeTlsStream<TcpStream>>;

/// The two tests that run a simulator and a daemon in real time take turns: on two cores, two
/// such systems at once (four real-time processes and their viewers) would make deadline misses
/// of their own, which the bridge test must not see.
static ONE_SYSTEM_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_system_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    ONE_SYSTEM_AT_A_TIME
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// The JSON topics the bridge serves.
const JSON_TOPICS: [&str; 6] = [
    "/tactile/sample",
    "/robot/state",
    "/robot/twist",
    "/servo/status",
    "/servo/readings",
    "/sim/ground_truth",
];

/// `tactilectl serve-foxglove` on a free port; the bridge and its address.
fn start_bridge(names: &ServiceNames) -> (Proc, String) {
    let mut child = Command::new(binary("tactilectl").expect("tactilectl"))
        .args([
            "--prefix",
            names.prefix(),
            "serve-foxglove",
            "--listen",
            "127.0.0.1:0",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("start the bridge");
    let stdout = child.stdout.take().expect("stdout");
    let bridge = Proc::adopt("tactilectl serve-foxglove", child);
    let mut line = String::new();
    BufReader::new(stdout)
        .read_line(&mut line)
        .expect("the bridge's address");
    let addr = line.trim().to_owned();
    assert!(addr.starts_with("ws://127.0.0.1:"), "address {addr:?}");
    (bridge, addr)
}

fn connect(addr: &str) -> Ws {
    use tungstenite::client::IntoClientRequest;
    let mut req = addr.into_client_request().expect("request");
    req.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        "foxglove.sdk.v1".parse().expect("header"),
    );
    let (ws, resp) = tungstenite::connect(req).expect("connect to the bridge");
    assert_eq!(
        resp.headers()
            .get("Sec-WebSocket-Protocol")
            .and_then(|v| v.to_str().ok()),
        Some("foxglove.sdk.v1"),
        "the subprotocol the bridge chose"
    );
    if let MaybeTlsStream::Plain(s) = ws.get_ref() {
        s.set_read_timeout(Some(Duration::from_millis(500)))
            .expect("timeout");
    }
    ws
}

/// The next message, or none within the read timeout.
#[allow(clippy::panic)] // a test helper
fn next(ws: &mut Ws) -> Option<Message> {
    match ws.read() {
        Ok(m) => Some(m),
        Err(tungstenite::Error::Io(e))
            if matches!(
                e.kind(),
                std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
            ) =>
        {
            None
        }
        Err(e) => panic!("reading from the bridge: {e}"),
    }
}

/// A channel as advertised.
#[derive(Debug, Clone)]
struct Channel {
    id: u64,
    topic: String,
    encoding: String,
    schema_name: String,
    schema: String,
}

/// Read until every topic in `want` is advertised.
fn advertised(ws: &mut Ws, want: &[&str]) -> BTreeMap<String, Channel> {
    let mut channels = BTreeMap::new();
    let deadline = Instant::now() + Duration::from_secs(30);
    while want.iter().any(|t| !channels.contains_key(*t)) {
        assert!(
            Instant::now() < deadline,
            "not advertised within 30 s: {:?} (have {:?})",
            want,
            channels.keys().collect::<Vec<_>>()
        );
        let Some(Message::Text(text)) = next(ws) else {
            continue;
        };
        let v: Value = serde_json::from_str(&text).expect("JSON control message");
        if v["op"] != "advertise" {
            continue;
        }
        for c in v["channels"].as_array().expect("channels") {
            let ch = Channel {
                id: c["id"].as_u64().expect("id"),
                topic: c["topic"].as_str().expect("topic").to_owned(),
                encoding: c["encoding"].as_str().expect("encoding").to_owned(),
                schema_name: c["schemaName"].as_str().unwrap_or_default().to_owned(),
                schema: c["schema"].as_str().unwrap_or_default().to_owned(),
            };
            channels.insert(ch.topic.clone(), ch);
        }
    }
    channels
}

fn subscribe(ws: &mut Ws, channels: &BTreeMap<String, Channel>) -> BTreeMap<u32, String> {
    let subs: Vec<Value> = channels
        .values()
        .enumerate()
        .map(|(i, c)| serde_json::json!({"id": i + 1, "channelId": c.id}))
        .collect();
    ws.send(Message::Text(
        serde_json::json!({"op": "subscribe", "subscriptions": subs})
            .to_string()
            .into(),
    ))
    .expect("subscribe");
    channels
        .values()
        .enumerate()
        .map(|(i, c)| (i as u32 + 1, c.topic.clone()))
        .collect()
}

/// A message's payload by topic, from a binary message-data frame (opcode 1, u32 subscription
/// id, u64 log time, payload; all little-endian).
fn message_data(bytes: &[u8], subs: &BTreeMap<u32, String>) -> Option<(String, Vec<u8>)> {
    if bytes.first() != Some(&1) || bytes.len() < 13 {
        return None;
    }
    let id = u32::from_le_bytes(bytes[1..5].try_into().ok()?);
    Some((subs.get(&id)?.clone(), bytes[13..].to_vec()))
}

/// `value` is valid under `schema` (a JSON Schema validator: every field declared, of its type
/// and length, every required one there; a number that is not finite is left out, never null).
#[allow(clippy::panic)] // a test helper
fn fits(topic: &str, value: &Value, schema: &Value) {
    let validator = jsonschema::validator_for(schema)
        .unwrap_or_else(|e| panic!("{topic}: the schema does not compile: {e}"));
    let errors: Vec<String> = validator
        .iter_errors(value)
        .map(|e| format!("{} at {}", e, e.instance_path()))
        .collect();
    assert!(
        errors.is_empty(),
        "{topic}: {value}\nfails its schema: {errors:?}"
    );
}

/// Reads messages until every topic of `want` has had `n` of them, each checked: a
/// FrameTransform on `/tf`, else valid under its channel's schema. `check` sees each JSON one
/// and says whether it counts.
fn read_valid(
    ws: &mut Ws,
    subs: &BTreeMap<u32, String>,
    channels: &BTreeMap<String, Channel>,
    want: &[&str],
    n: usize,
    mut check: impl FnMut(&str, &Value) -> bool,
) -> BTreeMap<String, usize> {
    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    let deadline = Instant::now() + Duration::from_secs(30);
    while want.iter().any(|t| seen.get(*t).copied().unwrap_or(0) < n) {
        assert!(Instant::now() < deadline, "messages seen: {seen:?}");
        let Some(Message::Binary(bytes)) = next(ws) else {
            continue;
        };
        let Some((topic, payload)) = message_data(&bytes, subs) else {
            continue;
        };
        if topic == "/tf" {
            use foxglove::Decode;
            let tf = foxglove::schemas::FrameTransform::decode(payload.as_slice())
                .expect("a FrameTransform");
            assert_eq!(
                (tf.parent_frame_id.as_str(), tf.child_frame_id.as_str()),
                ("base", "finger")
            );
            let q = tf.rotation.expect("rotation");
            let norm = (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w).sqrt();
            assert!((norm - 1.0).abs() < 1e-6, "quaternion norm {norm}");
        } else {
            let value: Value = serde_json::from_slice(&payload).expect("JSON message");
            let schema: Value = serde_json::from_str(&channels[&topic].schema).expect("schema");
            fits(&topic, &value, &schema);
            if !check(&topic, &value) {
                continue;
            }
        }
        *seen.entry(topic).or_default() += 1;
    }
    seen
}

/// A simulator and a daemon in real time under a prefix of their own, calibrated, this test's
/// turn held. (Fields drop in order: the processes first, the turn last.)
struct System {
    _sim: Proc,
    daemon: Proc,
    status: tactile_tests::system::StatusSub,
    _node: iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>,
    dir: tempfile::TempDir,
    names: ServiceNames,
    _turn: std::sync::MutexGuard<'static, ()>,
}

impl System {
    fn start(prefix: &str) -> Self {
        let turn = one_system_at_a_time();
        let names = ServiceNames::unique(prefix).expect("prefix");
        let dir = tempfile::tempdir().expect("tmp");
        let node = node();
        let status = status_sub(&node, &names);
        let (sim, daemon) = start_sim_and_daemon(dir.path(), &names);
        wait_calibrated(&status);
        Self {
            _turn: turn,
            names,
            dir,
            _node: node,
            status,
            _sim: sim,
            daemon,
        }
    }
}

/// The simulator's contact placed under the finger (`tactile-sim ctl place-contact`), and the
/// daemon idle in contact.
fn place_contact(dir: &std::path::Path, status: &tactile_tests::system::StatusSub) {
    let placed = Command::new(binary("tactile-sim").expect("tactile-sim"))
        .arg("--config")
        .arg(dir.join("sim.toml"))
        .args(["ctl", "place-contact", "--", "-0.006", "0.3", "2"])
        .output()
        .expect("tactile-sim ctl");
    assert!(placed.status.success(), "place-contact: {placed:?}");
    wait_status(status, 30, "in contact", |s| {
        s.state == ServoStateCode::Idle as u32
    });
}

#[test]
fn the_foxglove_bridge_serves_every_topic_with_its_schema_and_a_stalled_viewer_costs_nothing() {
    let mut sys = System::start("test-live/foxglove");
    let (mut bridge, addr) = start_bridge(&sys.names);

    let mut ws = connect(&addr);
    let mut want: Vec<&str> = JSON_TOPICS.to_vec();
    want.push("/tf");
    let channels = advertised(&mut ws, &want);
    for topic in JSON_TOPICS {
        let c = &channels[topic];
        let (name, schema) = tactile_recording::topic_schema(topic).expect("known topic");
        assert_eq!(c.encoding, "json", "{topic}");
        assert_eq!(c.schema_name, name, "{topic}");
        let (a, b): (Value, Value) = (
            serde_json::from_str(&c.schema).expect("advertised schema"),
            serde_json::from_str(schema).expect("recording schema"),
        );
        assert_eq!(a, b, "{topic}: the live schema is the recording's");
    }
    assert_eq!(channels["/tf"].schema_name, "foxglove.FrameTransform");
    let subs = subscribe(&mut ws, &channels);

    // At least five valid messages on every channel, the daemon idle off contact: no target
    // (target and latent_error left out), no place.
    let mut idle_status = 0;
    let seen = read_valid(&mut ws, &subs, &channels, &want, 5, |topic, v| {
        if topic == "/servo/status" && v["has_target"] == 0 {
            assert!(
                v.get("latent_error").is_none() && v.get("target").is_none(),
                "{v}"
            );
            // What the bridge served before: null for NaN, which the schema refuses.
            let mut old = v.clone();
            old["latent_error"] = Value::Null;
            let schema: Value = serde_json::from_str(&channels[topic].schema).expect("schema");
            assert!(!jsonschema::is_valid(&schema, &old), "null fits {schema}");
            idle_status += 1;
        }
        true
    });
    assert!(idle_status > 0, "no status without a target");
    println!("messages seen per topic: {seen:?}");

    // A second viewer subscribes to everything and stops reading for 4 s.
    let mut stalled = connect(&addr);
    let stalled_channels = advertised(&mut stalled, &want);
    let _ = subscribe(&mut stalled, &stalled_channels);
    let before = wait_status(&sys.status, 10, "a status", |_| true);
    let t0 = Instant::now();
    let mut received = 0usize;
    while t0.elapsed() < Duration::from_secs(4) {
        if let Some(Message::Binary(_)) = next(&mut ws) {
            received += 1;
        }
        while sys.status.receive().expect("receive").is_some() {}
    }
    let after = wait_status(&sys.status, 10, "a status", |_| true);
    let samples = after.sample_seq - before.sample_seq;
    let cycles = after.cycles - before.cycles;
    println!(
        "with a stalled viewer for 4 s: {samples} samples, {cycles} cycles, misses {} -> {}, \
         {received} messages to the reading viewer",
        before.deadline_misses, after.deadline_misses
    );
    // A cycle is a sample served or a miss; a miss is the driver's lateness (no sample within
    // 1.5 periods), which a viewer of the daemon's topics cannot cause, so a loaded machine may
    // make one or two: every sample must still be served once, and the loop keep its rate.
    let misses = after.deadline_misses - before.deadline_misses;
    assert_eq!(cycles - misses, samples, "a sample went unserved");
    assert!(samples >= 300, "the loop slowed: {samples} samples in 4 s");
    assert!(misses <= 2, "{misses} misses in 4 s");
    assert!(received > 1000, "the reading viewer starved: {received}");
    drop(stalled);

    // Servoing: in contact, a target captured, enabled; every message still fits its schema,
    // and the status carries the target and its distance.
    place_contact(sys.dir.path(), &sys.status);
    let ctl = |args: &[&str]| {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            let out = Command::new(binary("tactilectl").expect("tactilectl"))
                .args(["--prefix", sys.names.prefix()])
                .args(args)
                .output()
                .expect("tactilectl");
            if out.status.success() {
                break;
            }
            assert!(Instant::now() < deadline, "tactilectl {args:?}: {out:?}");
            std::thread::sleep(Duration::from_millis(200));
        }
    };
    ctl(&["target", "capture"]);
    ctl(&["enable"]);
    wait_status(&sys.status, 10, "enabled with a target", |s| {
        s.enabled == 1 && s.has_target == 1
    });
    // Messages from before (still queued for this viewer) are checked, not counted.
    let enabled_at = tactile_ipc::clock::monotonic_ns();
    let seen = read_valid(&mut ws, &subs, &channels, &want, 5, |topic, v| {
        if v["timestamp_ns"].as_u64().is_none_or(|t| t < enabled_at) {
            return false;
        }
        match topic {
            "/servo/status" => {
                assert_eq!(v["has_target"], 1, "{v}");
                assert!(
                    v["latent_error"].is_number() && v["target"].is_array(),
                    "{v}"
                );
            }
            "/servo/readings" => assert_eq!(v["in_contact"], 1, "{v}"),
            _ => {}
        }
        true
    });
    println!("messages seen per topic while servoing: {seen:?}");
    drop(ws);

    let (code, log) = bridge.stop();
    assert_eq!(code, Some(0), "the bridge on SIGTERM: {log}");
    let (code, log) = sys.daemon.stop();
    assert_eq!(code, Some(0), "{log}");
}

/// tmux on a private socket (its own server, gone with the test).
struct Tmux {
    socket: String,
}

impl Tmux {
    fn run(&self, args: &[&str]) -> std::process::Output {
        Command::new("tmux")
            .args(["-L", &self.socket])
            .args(args)
            .output()
            .expect("tmux (the CI installs it)")
    }

    fn screen(&self) -> String {
        String::from_utf8_lossy(&self.run(&["capture-pane", "-p", "-t", "top"]).stdout).into_owned()
    }

    fn keys(&self, keys: &str) {
        let out = self.run(&["send-keys", "-t", "top", keys]);
        assert!(out.status.success(), "send-keys {keys}");
    }

    fn wait_screen(&self, secs: u64, what: &str, pred: impl Fn(&str) -> bool) -> String {
        let deadline = Instant::now() + Duration::from_secs(secs);
        loop {
            let s = self.screen();
            if pred(&s) {
                return s;
            }
            assert!(
                Instant::now() < deadline,
                "screen never showed {what}:\n{s}"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = self.run(&["kill-server"]);
    }
}

#[test]
fn tactilectl_top_in_a_real_terminal_shows_the_loop_and_its_keys_drive_the_daemon() {
    let mut sys = System::start("test-live/top");
    let tmux = Tmux {
        socket: format!("tactile-test-{}", std::process::id()),
    };
    let ctl = binary("tactilectl").expect("tactilectl");
    let cmd = format!(
        "{} --prefix {} top; echo top-exited-$?; sleep 30",
        ctl.display(),
        sys.names.prefix()
    );
    let out = tmux.run(&[
        "new-session",
        "-d",
        "-s",
        "top",
        "-x",
        "120",
        "-y",
        "40",
        &cmd,
    ]);
    assert!(out.status.success(), "tmux new-session: {out:?}");
    tmux.wait_screen(20, "the dashboard with the daemon's readings", |s| {
        s.contains("tactilectl top")
            && s.contains("no_contact")
            && s.contains("electrodes")
            && !s.contains("no readings from tactiled yet")
    });

    // In contact (the simulator's control), then the keys.
    place_contact(sys.dir.path(), &sys.status);
    tmux.wait_screen(20, "idle on screen", |s| s.contains(" idle "));
    tmux.keys("t");
    wait_status(&sys.status, 10, "a target captured by `t`", |s| {
        s.has_target == 1
    });
    tmux.keys("e");
    wait_status(&sys.status, 10, "enabled by `e`", |s| s.enabled == 1);
    let screen = tmux.wait_screen(10, "enabled on screen", |s| s.contains("enabled"));
    println!("{screen}");
    tmux.keys("d");
    wait_status(&sys.status, 10, "disabled by `d`", |s| s.enabled == 0);
    tmux.keys("q");
    let screen = tmux.wait_screen(10, "top exiting with 0", |s| s.contains("top-exited-0"));
    // The alternate screen is gone: the shell's line is on the normal screen.
    assert!(
        !screen.contains("electrodes"),
        "the terminal was not restored:\n{screen}"
    );
    let (code, log) = sys.daemon.stop();
    assert_eq!(code, Some(0), "{log}");
}

/// The JSON Schema of `field` (`counts[3]`, `latent_error`) inside `schema`, if it has it.
fn field_schema<'a>(schema: &'a Value, field: &str) -> Option<&'a Value> {
    let mut at = schema;
    for part in field.split('.') {
        let (name, index) = match part.split_once('[') {
            Some((n, rest)) => (n, Some(rest.trim_end_matches(']'))),
            None => (part, None),
        };
        at = at["properties"].get(name)?;
        if let Some(i) = index {
            let i: u64 = i.parse().ok()?;
            let len = at["maxItems"]
                .as_u64()
                .or_else(|| at["minItems"].as_u64())?;
            if i >= len {
                return None;
            }
            at = &at["items"];
        }
    }
    Some(at)
}

#[test]
fn the_foxglove_layout_names_only_topics_served_and_fields_they_have() {
    let path = tactile_tests::workspace_root().join("docs/foxglove-layout.json");
    let layout: Value =
        serde_json::from_str(&std::fs::read_to_string(&path).expect("the layout")).expect("JSON");
    let mut paths = Vec::new();
    for panel in layout["configById"].as_object().expect("panels").values() {
        if let Some(p) = panel["topicPath"].as_str() {
            paths.push(p.to_owned());
        }
        for p in panel["paths"].as_array().into_iter().flatten() {
            paths.push(p["value"].as_str().expect("a path").to_owned());
        }
    }
    assert!(paths.len() > 30, "{paths:?}");
    for p in &paths {
        let topic = JSON_TOPICS
            .iter()
            .find(|t| p == *t || p.starts_with(&format!("{t}.")))
            .unwrap_or_else(|| panic!("{p}: not a topic the bridge serves"));
        let (_, schema) = tactile_recording::topic_schema(topic).expect("schema");
        let schema: Value = serde_json::from_str(schema).expect("schema JSON");
        if let Some(field) = p.strip_prefix(&format!("{topic}.")) {
            let f = field_schema(&schema, field);
            assert!(f.is_some(), "{p}: {topic} has no field {field}");
        }
    }
}
