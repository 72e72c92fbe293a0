//! Talking to `tactiled`: one control request and its answer ([`Client`]), and the status stream
//! ([`StatusReader`]).
//!
//! A request sent before the daemon's server port exists reaches nobody, and iceoryx2 still
//! reports the send as done. So the client opens the control service and never creates it: a
//! missing service means the daemon is not running, which is reported at once
//! ([`ClientError::NotRunning`]). When the service exists but no server received the request
//! (the daemon is starting, or died without cleaning up), the request is sent again until one
//! does or the timeout passes: a request nobody received cannot have been carried out, so
//! repeating it is safe. A request that did reach the server is sent exactly once.

use std::cell::Cell;
use std::time::{Duration, Instant};

use iceoryx2::node::NodeWaitFailure;
use iceoryx2::prelude::{Node, SignalHandlingMode, ipc};
use tactile_ipc::services::Access;
use tactile_ipc::{
    ControlKind, ControlRequest, ControlResponse, ControlStatus, ServiceNames, ServoStatus,
};

use crate::format::kind_name;

/// Exit code: the daemon refused or failed the request.
pub const EXIT_REFUSED: u8 = 2;
/// Exit code: the daemon is not running, or did not answer in time.
pub const EXIT_NOT_RUNNING: u8 = 3;
/// Exit code: anything else (bad arguments, unreadable files, configuration, iceoryx2).
pub const EXIT_OTHER: u8 = 1;

/// What can go wrong between `tactilectl` and `tactiled`.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The daemon's service does not exist (or, for the status, nothing was published).
    #[error(
        "tactiled is not running ({why}); start tactiled with the same [ipc] prefix, or check \
         --prefix (now \"{prefix}\")"
    )]
    NotRunning {
        /// The service prefix in use.
        prefix: String,
        /// What was missing, e.g. `no service tactile/servo/control`.
        why: String,
    },
    /// The service exists but no answer came in time.
    #[error("no answer from tactiled within {timeout_ms} ms on {service}{detail}")]
    NoAnswer {
        /// The control service's name.
        service: String,
        /// The timeout.
        timeout_ms: u64,
        /// More about why, starting with `; ` (or empty).
        detail: String,
    },
    /// The daemon refused the request and changed nothing; its message says why.
    #[error("tactiled refused {kind}: {message}")]
    Refused {
        /// The request kind's name.
        kind: String,
        /// The daemon's message.
        message: String,
    },
    /// The daemon failed while doing the request; its message says why.
    #[error("tactiled failed {kind}: {message}")]
    Failed {
        /// The request kind's name.
        kind: String,
        /// The daemon's message.
        message: String,
    },
    /// Bad input from the user (a file, a value); the message says which and what is wrong.
    #[error("{0}")]
    BadInput(String),
    /// iceoryx2 failed in a way that is neither "not running" nor "no answer".
    #[error("iceoryx2: {0}")]
    Ipc(String),
}

impl ClientError {
    /// The process exit code for this error: [`EXIT_NOT_RUNNING`] (3) when the daemon is not
    /// running or did not answer, [`EXIT_REFUSED`] (2) when it refused or failed the request,
    /// [`EXIT_OTHER`] (1) otherwise.
    pub fn exit_code(&self) -> u8 {
        match self {
            Self::NotRunning { .. } | Self::NoAnswer { .. } => EXIT_NOT_RUNNING,
            Self::Refused { .. } | Self::Failed { .. } => EXIT_REFUSED,
            Self::BadInput(_) | Self::Ipc(_) => EXIT_OTHER,
        }
    }
}

/// Map a response's status to `Ok` or [`ClientError::Refused`] / [`ClientError::Failed`] with
/// the daemon's message.
pub fn check_status(resp: &ControlResponse) -> Result<(), ClientError> {
    let kind = kind_name(resp.kind);
    let message = || {
        resp.message
            .as_str()
            .map(str::to_owned)
            .unwrap_or_else(|_| "<message is not UTF-8>".into())
    };
    match ControlStatus::from_repr(resp.status) {
        Some(ControlStatus::Ok) => Ok(()),
        Some(ControlStatus::Refused) => Err(ClientError::Refused {
            kind,
            message: message(),
        }),
        Some(ControlStatus::Error) => Err(ClientError::Failed {
            kind,
            message: message(),
        }),
        None => Err(ClientError::Failed {
            kind,
            message: format!("unknown response status {} ({})", resp.status, message()),
        }),
    }
}

/// A node of this process, with `mode` for its signals.
pub(crate) fn node(mode: SignalHandlingMode) -> Result<Node<ipc::Service>, ClientError> {
    tactile_ipc::services::node_with(mode).map_err(|e| ClientError::Ipc(e.to_string()))
}

/// A service that could not be opened: nobody serves it, or it is not this system's.
pub(crate) fn open_error(names: &ServiceNames, e: tactile_ipc::IpcError) -> ClientError {
    match e {
        tactile_ipc::IpcError::Missing { name } => ClientError::NotRunning {
            prefix: names.prefix().to_owned(),
            why: format!("no service {name}"),
        },
        tactile_ipc::IpcError::Name { name, reason } => ClientError::BadInput(format!(
            "service name {name:?} is invalid ({reason}); check --prefix"
        )),
        other => ClientError::Ipc(other.to_string()),
    }
}

type ControlPort =
    iceoryx2::port::client::Client<ipc::Service, ControlRequest, (), ControlResponse, ()>;

/// A connection to the daemon's control service.
#[derive(Debug)]
pub struct Client {
    // Ports before the node: fields drop in order.
    port: ControlPort,
    _node: Node<ipc::Service>,
    service: String,
    timeout: Duration,
    next_id: Cell<u64>,
}

impl Client {
    /// Open the control service under `names`; [`ClientError::NotRunning`] when it does not
    /// exist. `timeout` bounds each [`Client::exchange`].
    pub fn connect(names: &ServiceNames, timeout: Duration) -> Result<Self, ClientError> {
        let node = node(SignalHandlingMode::Disabled)?;
        let service = names.control();
        // Opened with its shape checked (`services::CONTROL`: one server), so an answer can
        // come only from the one server there is.
        let port = tactile_ipc::services::client::<tactile_ipc::services::Control>(
            &node,
            names,
            Access::Open,
        )
        .map_err(|e| open_error(names, e))?;
        // Distinct ids per process and request, so a daemon's log tells requests apart.
        let first = u64::from(std::process::id()) << 32;
        Ok(Self {
            port,
            _node: node,
            service,
            timeout,
            next_id: Cell::new(first + 1),
        })
    }

    /// A request of `kind` with a fresh id and every other field zero.
    pub fn new_request(&self, kind: ControlKind) -> ControlRequest {
        let id = self.next_id.get();
        self.next_id.set(id + 1);
        ControlRequest::new(id, kind)
    }

    /// Send `req` and wait for its answer, whatever its status; [`ClientError::NoAnswer`] when
    /// none comes within the timeout.
    pub fn exchange(&self, req: ControlRequest) -> Result<ControlResponse, ClientError> {
        let deadline = Instant::now() + self.timeout;
        let no_answer = |detail: &str| ClientError::NoAnswer {
            service: self.service.clone(),
            timeout_ms: self.timeout.as_millis() as u64,
            detail: detail.to_owned(),
        };
        let send = || {
            self.port
                .send_copy(req)
                .map_err(|e| ClientError::Ipc(format!("sending to {}: {e:?}", self.service)))
        };
        let mut pending = send()?;
        // Nobody received it: nothing was done, so sending again is safe.
        while pending.number_of_server_connections() == 0 {
            if Instant::now() >= deadline {
                return Err(no_answer(
                    "; the service exists but no server is attached (tactiled may be starting, \
                     or stopped without cleaning up)",
                ));
            }
            std::thread::sleep(Duration::from_millis(20));
            pending = send()?;
        }
        loop {
            if let Some(resp) = pending
                .receive()
                .map_err(|e| ClientError::Ipc(format!("receiving from {}: {e:?}", self.service)))?
            {
                return Ok(*resp);
            }
            if Instant::now() >= deadline {
                let detail = if pending.is_connected() {
                    ""
                } else {
                    "; tactiled dropped the request without answering"
                };
                return Err(no_answer(detail));
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// [`Client::exchange`], then [`check_status`]: a refused or failed request is an error
    /// carrying the daemon's message.
    pub fn request(&self, req: ControlRequest) -> Result<ControlResponse, ClientError> {
        let resp = self.exchange(req)?;
        check_status(&resp)?;
        Ok(resp)
    }
}

type StatusPort = iceoryx2::port::subscriber::Subscriber<ipc::Service, ServoStatus, ()>;

/// A subscription to the daemon's status stream.
#[derive(Debug)]
pub struct StatusReader {
    port: StatusPort,
    node: Node<ipc::Service>,
    service: String,
    prefix: String,
}

impl StatusReader {
    /// Open the status service under `names` (never create it): [`ClientError::NotRunning`]
    /// when it does not exist. With `handle_signals`, Ctrl-C and SIGTERM end
    /// [`StatusReader::wait`] instead of the process, so the ports are dropped cleanly.
    pub fn connect(names: &ServiceNames, handle_signals: bool) -> Result<Self, ClientError> {
        let node = node(if handle_signals {
            SignalHandlingMode::HandleTerminationRequests
        } else {
            SignalHandlingMode::Disabled
        })?;
        let service = names.servo_status();
        let port = tactile_ipc::services::subscriber_with_buffer(
            &node,
            names,
            Access::Open,
            tactile_ipc::services::STATUS_CLIENT_BUFFER,
        )
        .map_err(|e| open_error(names, e))?;
        Ok(Self {
            port,
            node,
            service,
            prefix: names.prefix().to_owned(),
        })
    }

    /// The newest status received since the last call (older ones are skipped), if any.
    pub fn latest(&self) -> Result<Option<ServoStatus>, ClientError> {
        let mut latest = None;
        self.drain(|s| latest = Some(*s))?;
        Ok(latest)
    }

    /// Every status received since the last call, oldest first, to `each` (the stream keeps the
    /// last 16); how many there were.
    pub fn drain(&self, mut each: impl FnMut(&ServoStatus)) -> Result<usize, ClientError> {
        let mut n = 0;
        while let Some(s) = self
            .port
            .receive()
            .map_err(|e| ClientError::Ipc(format!("receiving from {}: {e:?}", self.service)))?
        {
            each(&s);
            n += 1;
        }
        Ok(n)
    }

    /// Wait up to `timeout` for a status; [`ClientError::NotRunning`] when none comes.
    pub fn first(&self, timeout: Duration) -> Result<ServoStatus, ClientError> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(s) = self.latest()? {
                return Ok(s);
            }
            if Instant::now() >= deadline {
                return Err(ClientError::NotRunning {
                    prefix: self.prefix.clone(),
                    why: format!(
                        "no status on {} within {} ms",
                        self.service,
                        timeout.as_millis()
                    ),
                });
            }
            if !self.wait(Duration::from_millis(2)) {
                return Err(ClientError::BadInput("interrupted".into()));
            }
        }
    }

    /// Sleep for `period`; `false` when Ctrl-C or SIGTERM arrived (only with `handle_signals`).
    pub fn wait(&self, period: Duration) -> bool {
        !matches!(
            self.node.wait(period),
            Err(NodeWaitFailure::Interrupt | NodeWaitFailure::TerminationRequest)
        )
    }

    /// The status service's name.
    pub fn service(&self) -> &str {
        &self.service
    }
}
