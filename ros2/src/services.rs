//! The bridge's ROS 2 services and diagnostics, on a thread of their own beside the loop (a
//! request to the daemon takes milliseconds; the loop must not wait for one).
//!
//! - `<namespace>/enable` (`std_srvs/srv/SetBool`): `data` true enables servoing, false
//!   disables it;
//! - `<namespace>/calibrate` (`std_srvs/srv/Trigger`): the daemon re-estimates its offsets
//!   (off contact);
//! - `<namespace>/capture_target` (`std_srvs/srv/Trigger`): what the finger feels now becomes
//!   the target.
//!
//! Each is answered through the daemon's control service (`tactilectl`'s requests):
//! `success` is whether the daemon did it, `message` its answer, or why it could not be asked
//! (not running under `ipc.prefix`, no answer). The namespace is `services.namespace`, by
//! default `/<node.name>`.
//!
//! `diagnostics.topic` gets a `diagnostic_msgs/msg/DiagnosticArray` `diagnostics.rate_hz`
//! times a second: one status named `tactile_ros2: servo`, `hardware_id` the daemon's prefix,
//! level OK while the daemon serves, WARN on a failed electrode or while the bridge's watchdog
//! holds the arm (no command), ERROR when the daemon is in fault, STALE when it publishes no
//! status; its values are the daemon's state, reason, target, errors and misses and the
//! bridge's counts.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use ros2_client::service::Server;
use ros2_client::{Name, Node, Publisher, QosProfile, ServiceMapping, ServiceTypeName};
use tactile_client::{Client, StatusReader};
use tactile_config::{Ros2Config, ServiceMappingSetting};
use tactile_ipc::{ControlKind, ServiceNames, ServoReason, ServoStateCode, ServoStatus};

use crate::msgs::{
    DiagnosticArray, DiagnosticStatus, Header, KeyValue, ServiceResponse, SetBoolRequest,
    TriggerRequest,
};

/// What the loop counts, for the diagnostics.
#[derive(Debug, Default)]
pub struct Counters {
    /// Samples passed to the daemon.
    pub samples: AtomicU64,
    /// Messages refused.
    pub refused: AtomicU64,
    /// Watchdog trips.
    pub watchdog_trips: AtomicU64,
    /// 1 while the watchdog holds the arm (zero twist for want of a command).
    pub holding: AtomicU64,
}

/// The services and the diagnostics publisher.
pub struct Services {
    enable: Option<Server<SetBoolRequest, ServiceResponse>>,
    calibrate: Option<Server<TriggerRequest, ServiceResponse>>,
    capture: Option<Server<TriggerRequest, ServiceResponse>>,
    diagnostics: Option<Publisher<DiagnosticArray>>,
}

fn server<Q: ros2_client::Message + Clone + 'static>(
    node: &mut Node,
    mapping: ServiceMapping,
    namespace: &str,
    name: &str,
    srv: &str,
) -> anyhow::Result<Server<Q, ServiceResponse>> {
    let n = Name::new(namespace, name)
        .map_err(|e| anyhow::anyhow!("services.namespace {namespace:?}: {e:?}"))?;
    let qos =
        QosProfile::publisher_default().history(ros2_client::qos::History::KeepLast { depth: 10 });
    node.create_server(
        mapping,
        &n,
        &ServiceTypeName::new("std_srvs", srv),
        qos.clone(),
        qos,
    )
    .map_err(|e| anyhow::anyhow!("the service {namespace}/{name}: {e:?}"))
}

impl Services {
    /// The services and publisher `cfg` asks for, on `node`.
    ///
    /// # Errors
    ///
    /// DDS refusing one of them.
    pub fn open(node: &mut Node, cfg: &Ros2Config) -> anyhow::Result<Self> {
        let mut s = Self {
            enable: None,
            calibrate: None,
            capture: None,
            diagnostics: None,
        };
        if cfg.services.enabled {
            let ns = if cfg.services.namespace.is_empty() {
                format!("/{}", cfg.node.name)
            } else {
                cfg.services.namespace.clone()
            };
            let mapping = match cfg.services.mapping {
                ServiceMappingSetting::Enhanced => ServiceMapping::Enhanced,
                ServiceMappingSetting::Cyclone => ServiceMapping::Cyclone,
            };
            s.enable = Some(server(node, mapping, &ns, "enable", "SetBool")?);
            s.calibrate = Some(server(node, mapping, &ns, "calibrate", "Trigger")?);
            s.capture = Some(server(node, mapping, &ns, "capture_target", "Trigger")?);
        }
        if cfg.diagnostics.rate_hz > 0 {
            let topic = &cfg.diagnostics.topic;
            let t = crate::bridge::topic::<DiagnosticArray>(
                node,
                "diagnostics.topic",
                topic,
                &QosProfile::publisher_default(),
            )?;
            s.diagnostics = Some(
                node.create_publisher(&t, None)
                    .map_err(|e| anyhow::anyhow!("publishing on {topic}: {e:?}"))?,
            );
        }
        Ok(s)
    }

    /// Serve until `stop`.
    pub fn run(self, cfg: &Ros2Config, counters: &Counters, stop: &AtomicBool) {
        let Ok(names) = ServiceNames::new(&cfg.ipc.prefix) else {
            return; // checked by the loop, which has already said so
        };
        let mut daemon = Daemon {
            names,
            client: None,
            status: None,
            last: None,
        };
        let period = (cfg.diagnostics.rate_hz > 0)
            .then(|| Duration::from_secs_f64(1.0 / f64::from(cfg.diagnostics.rate_hz)));
        let mut next = Instant::now();
        while !stop.load(Ordering::Relaxed) {
            if let Some(s) = &self.enable
                && let Ok(Some((id, req))) = s.receive_request()
            {
                let kind = if req.data {
                    ControlKind::Enable
                } else {
                    ControlKind::Disable
                };
                let _ = s.send_response(id, daemon.ask(kind));
            }
            for (server, kind) in [
                (&self.calibrate, ControlKind::Calibrate),
                (&self.capture, ControlKind::SetTargetCapture),
            ] {
                if let Some(s) = server
                    && let Ok(Some((id, _))) = s.receive_request()
                {
                    let _ = s.send_response(id, daemon.ask(kind));
                }
            }
            if let (Some(p), Some(period)) = (&self.diagnostics, period)
                && Instant::now() >= next
            {
                next = Instant::now() + period;
                daemon.pump();
                let _ = p.publish(daemon.diagnostics(counters));
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

/// The daemon as the services see it: its control client and status, opened when first needed
/// and again after a failure.
struct Daemon {
    names: ServiceNames,
    client: Option<Client>,
    status: Option<StatusReader>,
    /// The newest status and when it came.
    last: Option<(ServoStatus, Instant)>,
}

impl Daemon {
    fn ask(&mut self, kind: ControlKind) -> ServiceResponse {
        if self.client.is_none() {
            match Client::connect(&self.names, Duration::from_secs(2)) {
                Ok(c) => self.client = Some(c),
                Err(e) => {
                    return ServiceResponse {
                        success: false,
                        message: format!("tactiled under {:?}: {e}", self.names.prefix()),
                    };
                }
            }
        }
        let Some(client) = &self.client else {
            return ServiceResponse::default();
        };
        match client.request(client.new_request(kind)) {
            Ok(r) => ServiceResponse {
                success: true,
                message: tactile_client::format::message(&r),
            },
            Err(e) => {
                // A refusal keeps the connection; anything else opens it again next time.
                if !matches!(e, tactile_client::ClientError::Refused { .. }) {
                    self.client = None;
                }
                ServiceResponse {
                    success: false,
                    message: e.to_string(),
                }
            }
        }
    }

    fn pump(&mut self) {
        if self.status.is_none() {
            self.status = StatusReader::connect(&self.names, false).ok();
        }
        if let Some(r) = &self.status {
            match r.latest() {
                Ok(Some(s)) => self.last = Some((s, Instant::now())),
                Ok(None) => {}
                Err(_) => self.status = None,
            }
        }
    }

    fn diagnostics(&self, counters: &Counters) -> DiagnosticArray {
        let kv = |key: &str, value: String| KeyValue {
            key: key.into(),
            value,
        };
        let mut values = vec![
            kv(
                "samples bridged",
                counters.samples.load(Ordering::Relaxed).to_string(),
            ),
            kv(
                "messages refused",
                counters.refused.load(Ordering::Relaxed).to_string(),
            ),
            kv(
                "watchdog trips",
                counters.watchdog_trips.load(Ordering::Relaxed).to_string(),
            ),
        ];
        let fresh = self
            .last
            .filter(|(_, at)| at.elapsed() < Duration::from_secs(1));
        let (level, message) = match fresh {
            None => (
                3,
                format!(
                    "tactiled publishes no status under {:?} (not running?)",
                    self.names.prefix()
                ),
            ),
            Some((s, _)) => {
                let state = ServoStateCode::name_of(s.state).into_owned();
                values.extend([
                    kv("state", state.clone()),
                    kv("reason", ServoReason::describe(s.reason).into()),
                    kv("enabled", (s.enabled != 0).to_string()),
                    kv("has target", (s.has_target != 0).to_string()),
                    kv("latent error", format!("{:.4}", s.latent_error)),
                    kv("pressure", format!("{:.1}", s.pressure)),
                    kv("deadline misses", s.deadline_misses.to_string()),
                    kv(
                        "failed electrodes",
                        tactile_ipc::failed_electrodes_text(s.failed_electrodes)
                            .unwrap_or_else(|| "none".into()),
                    ),
                ]);
                let message = format!("{state}: {}", ServoReason::describe(s.reason));
                if s.state == ServoStateCode::Fault as u32 {
                    (2, message)
                } else if s.failed_electrodes != 0 {
                    (1, format!("{message}; an electrode failed"))
                } else if counters.holding.load(Ordering::Relaxed) == 1 && s.enabled != 0 {
                    (
                        1,
                        format!("{message}; no command: the bridge holds the arm"),
                    )
                } else {
                    (0, message)
                }
            }
        };
        DiagnosticArray {
            header: Header {
                stamp: crate::convert::ros_now(),
                frame_id: String::new(),
            },
            status: vec![DiagnosticStatus {
                level,
                name: "tactile_ros2: servo".into(),
                message,
                hardware_id: self.names.prefix().into(),
                values,
            }],
        }
    }
}
