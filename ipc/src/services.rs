//! Each service's shape, defined once, and a typed opener per service.
//!
//! Every process of the system, every benchmark and every test opens its services through these
//! functions, so the capacities agree by construction rather than by convention. The shapes are
//! also what makes the control plane safe against a second process of the same user (a stray
//! test program, a rogue): each command stream takes **one** publisher and each control service
//! **one** server, so once `tactiled` runs nothing else can command the arm or answer its clients;
//! iceoryx2 refuses the second one.
//!
//! iceoryx2 checks an existing service only for *at least* the capacities asked for, so a
//! process that created a service first with more publishers or servers would pass that check.
//! The openers therefore compare the service's static configuration with the shape exactly and
//! refuse a mismatch ([`IpcError::Shape`]), naming what differs: a service that was created with
//! other settings is never used.
//!
//! Ports are opened here too, one call each ([`publisher`], [`subscriber`], [`notifier`],
//! [`listener`], [`server`], [`client`]), with errors that name the service and the port; the
//! factories (`tactile_sample`, ...) stay public for what needs the service itself (a test of
//! the shapes, a process that is not part of the system).
//!
//! `ipc/README.md` ("Services") gives the same table for peers in other languages.

use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe, request_response};

use crate::{
    ControlRequest, ControlResponse, GroundTruth, IpcError, ModelUpdate, RobotState, ServiceNames,
    ServoReadings, ServoStatus, SimControlRequest, SimControlResponse, TactileSample, TwistCommand,
};

/// A publish-subscribe service's factory for payload `T`.
pub type Topic<T> = publish_subscribe::PortFactory<ipc::Service, T, ()>;
/// An event service's factory.
pub type Wake = event::PortFactory<ipc::Service>;
/// A request-response service's factory.
pub type Rpc<Q, R> = request_response::PortFactory<ipc::Service, Q, (), R, ()>;
/// A publisher of `T`.
pub type Publisher<T> = iceoryx2::port::publisher::Publisher<ipc::Service, T, ()>;
/// A subscriber of `T`.
pub type Subscriber<T> = iceoryx2::port::subscriber::Subscriber<ipc::Service, T, ()>;
/// A notifier of an event service.
pub type Notifier = iceoryx2::port::notifier::Notifier<ipc::Service>;
/// A listener of an event service.
pub type Listener = iceoryx2::port::listener::Listener<ipc::Service>;
/// A server of requests `Q`, responses `R`.
pub type Server<Q, R> = iceoryx2::port::server::Server<ipc::Service, Q, (), R, ()>;
/// A client sending requests `Q`, receiving responses `R`.
pub type Client<Q, R> = iceoryx2::port::client::Client<ipc::Service, Q, (), R, ()>;

/// The shape of a publish-subscribe service: no history, safe overflow (a slow subscriber loses
/// its oldest samples; a publisher never blocks), and these capacities.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TopicShape {
    /// Largest buffer a subscriber may ask for (samples); a subscriber gets this by default.
    pub buffer: usize,
    /// Publishers allowed at once.
    pub publishers: usize,
    /// Subscribers allowed at once.
    pub subscribers: usize,
}

/// The shape of an event service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WakeShape {
    /// Notifiers allowed at once.
    pub notifiers: usize,
    /// Listeners allowed at once.
    pub listeners: usize,
}

/// The shape of a request-response service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RpcShape {
    /// Servers allowed at once.
    pub servers: usize,
    /// Clients allowed at once.
    pub clients: usize,
}

/// `tactile/sample`: the driver's tactile stream. One publisher, the driver.
pub const TACTILE_SAMPLE: TopicShape = TopicShape {
    buffer: 64,
    publishers: 1,
    subscribers: 16,
};
/// The event of `tactile/sample`: two notifiers, the driver and `tactiled`'s loop, which keeps a
/// notification pending on its own listener while it polls so that the driver's notify costs no
/// system call (`tactile_daemon::rt::StreamWake`); once both run nothing else can wake the loop.
pub const TACTILE_WAKE: WakeShape = WakeShape {
    notifiers: 2,
    listeners: 16,
};
/// `robot/state`: the driver's arm state. One publisher, the driver.
pub const ROBOT_STATE: TopicShape = TopicShape {
    buffer: 64,
    publishers: 1,
    subscribers: 16,
};
/// `robot/twist`: the arm's commands. One publisher: `tactiled` (or the evaluation's
/// geometry-aware servo standing in for it), so nothing else can command the arm.
pub const TWIST_COMMAND: TopicShape = TopicShape {
    buffer: 16,
    publishers: 1,
    subscribers: 16,
};
/// The event of `robot/twist`: one notifier, the publisher of the commands.
pub const TWIST_WAKE: WakeShape = WakeShape {
    notifiers: 1,
    listeners: 16,
};
/// `servo/status`: the daemon's status, one publisher. The buffer is the largest a subscriber
/// may take (the evaluation reads 2.5 s of statuses at once); a client asks for less.
pub const SERVO_STATUS: TopicShape = TopicShape {
    buffer: 256,
    publishers: 1,
    subscribers: 16,
};
/// The status buffer a client such as `tactilectl` keeps (of [`SERVO_STATUS`]'s 256): its
/// subscriber's `buffer_size`.
pub const STATUS_CLIENT_BUFFER: usize = 16;
/// The readings buffer a viewer such as `tactilectl top` keeps (of [`SERVO_READINGS`]'s 16): it
/// shows only the newest.
pub const READINGS_VIEWER_BUFFER: usize = 4;
/// `servo/readings`: the daemon's tared, filtered readings, one publisher (its control thread).
pub const SERVO_READINGS: TopicShape = TopicShape {
    buffer: 16,
    publishers: 1,
    subscribers: 16,
};
/// `model/update`: models from `tactile-train publish`. Several publishers, since each publish
/// is a short-lived process of its own and a killed one's slot is freed only at the next start;
/// the daemon checks each update (length, SHA-256, reserved fields, sequence, the model itself).
pub const MODEL_UPDATE: TopicShape = TopicShape {
    buffer: 2,
    publishers: 4,
    subscribers: 16,
};
/// `sim/ground_truth`: what only the simulator knows. One publisher, the simulator.
pub const GROUND_TRUTH: TopicShape = TopicShape {
    buffer: 64,
    publishers: 1,
    subscribers: 16,
};
/// `servo/control`: one server, `tactiled`, so only the daemon answers its clients.
pub const CONTROL: RpcShape = RpcShape {
    servers: 1,
    clients: 16,
};
/// `sim/control`: one server, the simulator.
pub const SIM_CONTROL: RpcShape = RpcShape {
    servers: 1,
    clients: 16,
};

/// Whether an opener may create the service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// Open it, creating it when it does not exist (the processes that serve or stream).
    OpenOrCreate,
    /// Open it only if it exists ([`IpcError::Missing`] otherwise): a client finds out that
    /// nobody serves it.
    Open,
}

fn service_name(name: &str) -> Result<ServiceName, IpcError> {
    ServiceName::new(name).map_err(|e| IpcError::Name {
        name: name.to_owned(),
        reason: format!("{e:?}"),
    })
}

fn service_error(name: &str, e: impl std::fmt::Debug) -> IpcError {
    let reason = format!("{e:?}");
    if reason == "DoesNotExist" {
        IpcError::Missing {
            name: name.to_owned(),
        }
    } else {
        IpcError::Service {
            name: name.to_owned(),
            reason,
        }
    }
}

/// Refuse a service whose setting `what` is `found` instead of `expected`.
fn exact(name: &str, what: &'static str, found: usize, expected: usize) -> Result<(), IpcError> {
    if found == expected {
        Ok(())
    } else {
        Err(IpcError::Shape {
            name: name.to_owned(),
            what,
            found,
            expected,
        })
    }
}

fn topic<T: ZeroCopySend + std::fmt::Debug + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
    shape: TopicShape,
    access: Access,
) -> Result<Topic<T>, IpcError> {
    crate::unfinished::remove_unfinished_segments();
    let builder = node
        .service_builder(&service_name(name)?)
        .publish_subscribe::<T>()
        .history_size(0)
        .subscriber_max_buffer_size(shape.buffer)
        .enable_safe_overflow(true)
        .max_publishers(shape.publishers)
        .max_subscribers(shape.subscribers);
    let factory = match access {
        Access::OpenOrCreate => builder.open_or_create().map_err(|e| service_error(name, e)),
        Access::Open => builder.open().map_err(|e| service_error(name, e)),
    }?;
    let c = factory.static_config();
    exact(name, "history size", c.history_size(), 0)?;
    exact(
        name,
        "subscriber buffer",
        c.subscriber_max_buffer_size(),
        shape.buffer,
    )?;
    exact(name, "publishers", c.max_publishers(), shape.publishers)?;
    exact(name, "subscribers", c.max_subscribers(), shape.subscribers)?;
    Ok(factory)
}

fn wake(
    node: &Node<ipc::Service>,
    name: &str,
    shape: WakeShape,
    access: Access,
) -> Result<Wake, IpcError> {
    crate::unfinished::remove_unfinished_segments();
    let builder = node
        .service_builder(&service_name(name)?)
        .event()
        .max_notifiers(shape.notifiers)
        .max_listeners(shape.listeners);
    let factory = match access {
        Access::OpenOrCreate => builder.open_or_create().map_err(|e| service_error(name, e)),
        Access::Open => builder.open().map_err(|e| service_error(name, e)),
    }?;
    let c = factory.static_config();
    exact(name, "notifiers", c.max_notifiers(), shape.notifiers)?;
    exact(name, "listeners", c.max_listeners(), shape.listeners)?;
    Ok(factory)
}

fn rpc<Q, R>(
    node: &Node<ipc::Service>,
    name: &str,
    shape: RpcShape,
    access: Access,
) -> Result<Rpc<Q, R>, IpcError>
where
    Q: ZeroCopySend + std::fmt::Debug + 'static,
    R: ZeroCopySend + std::fmt::Debug + 'static,
{
    crate::unfinished::remove_unfinished_segments();
    let builder = node
        .service_builder(&service_name(name)?)
        .request_response::<Q, R>()
        .max_servers(shape.servers)
        .max_clients(shape.clients);
    let factory = match access {
        Access::OpenOrCreate => builder.open_or_create().map_err(|e| service_error(name, e)),
        Access::Open => builder.open().map_err(|e| service_error(name, e)),
    }?;
    let c = factory.static_config();
    exact(name, "servers", c.max_servers(), shape.servers)?;
    exact(name, "clients", c.max_clients(), shape.clients)?;
    Ok(factory)
}

/// `tactile/sample` ([`TACTILE_SAMPLE`]).
pub fn tactile_sample(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
    access: Access,
) -> Result<Topic<TactileSample>, IpcError> {
    topic(node, &names.tactile_sample(), TACTILE_SAMPLE, access)
}

/// The event that goes with `tactile/sample` ([`TACTILE_WAKE`]).
pub fn tactile_wake(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
    access: Access,
) -> Result<Wake, IpcError> {
    wake(node, &names.tactile_sample(), TACTILE_WAKE, access)
}

/// `robot/state` ([`ROBOT_STATE`]).
pub fn robot_state(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
    access: Access,
) -> Result<Topic<RobotState>, IpcError> {
    topic(node, &names.robot_state(), ROBOT_STATE, access)
}

/// `robot/twist` ([`TWIST_COMMAND`]).
pub fn twist_command(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
    access: Access,
) -> Result<Topic<TwistCommand>, IpcError> {
    topic(node, &names.twist_command(), TWIST_COMMAND, access)
}

/// The event that goes with `robot/twist` ([`TWIST_WAKE`]).
pub fn twist_wake(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
    access: Access,
) -> Result<Wake, IpcError> {
    wake(node, &names.twist_command(), TWIST_WAKE, access)
}

/// `servo/status` ([`SERVO_STATUS`]).
pub fn servo_status(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
    access: Access,
) -> Result<Topic<ServoStatus>, IpcError> {
    topic(node, &names.servo_status(), SERVO_STATUS, access)
}

/// `servo/readings` ([`SERVO_READINGS`]).
pub fn servo_readings(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
    access: Access,
) -> Result<Topic<ServoReadings>, IpcError> {
    topic(node, &names.servo_readings(), SERVO_READINGS, access)
}

/// `model/update` ([`MODEL_UPDATE`]).
pub fn model_update(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
    access: Access,
) -> Result<Topic<ModelUpdate>, IpcError> {
    topic(node, &names.model_update(), MODEL_UPDATE, access)
}

/// `sim/ground_truth` ([`GROUND_TRUTH`]).
pub fn ground_truth(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
    access: Access,
) -> Result<Topic<GroundTruth>, IpcError> {
    topic(node, &names.ground_truth(), GROUND_TRUTH, access)
}

/// `servo/control` ([`CONTROL`]).
pub fn control(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
    access: Access,
) -> Result<Rpc<ControlRequest, ControlResponse>, IpcError> {
    rpc(node, &names.control(), CONTROL, access)
}

/// `sim/control` ([`SIM_CONTROL`]).
pub fn sim_control(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
    access: Access,
) -> Result<Rpc<SimControlRequest, SimControlResponse>, IpcError> {
    rpc(node, &names.sim_control(), SIM_CONTROL, access)
}

/// An iceoryx2 node for this project's processes: iceoryx2's own signal handling off (each
/// process installs its own, `signal-hook`).
pub fn node() -> Result<Node<ipc::Service>, IpcError> {
    node_with(SignalHandlingMode::Disabled)
}

/// An iceoryx2 node with iceoryx2's signal handling `mode`. Every node of this project is made
/// here: the segments a killed process left unfinished are removed first
/// ([`crate::unfinished`]), since iceoryx2's clean-up of dead nodes on creation would wait for
/// them forever.
pub fn node_with(mode: SignalHandlingMode) -> Result<Node<ipc::Service>, IpcError> {
    crate::unfinished::remove_unfinished_segments();
    NodeBuilder::new()
        .signal_handling_mode(mode)
        .create::<ipc::Service>()
        .map_err(|e| IpcError::Node {
            reason: format!("{e:?}"),
        })
}

/// A message with a publish-subscribe service of its own: its shape and its name under a
/// prefix. Each payload type travels on exactly one service.
pub trait Stream: ZeroCopySend + std::fmt::Debug + Sized + 'static {
    /// The service's shape.
    const SHAPE: TopicShape;
    /// The service's name under `names`.
    fn service_name(names: &ServiceNames) -> String;
    /// The service's factory.
    fn topic(
        node: &Node<ipc::Service>,
        names: &ServiceNames,
        access: Access,
    ) -> Result<Topic<Self>, IpcError> {
        topic(node, &Self::service_name(names), Self::SHAPE, access)
    }
}

macro_rules! stream {
    ($t:ty, $shape:expr, $name:ident) => {
        impl Stream for $t {
            const SHAPE: TopicShape = $shape;
            fn service_name(names: &ServiceNames) -> String {
                names.$name()
            }
        }
    };
}
stream!(TactileSample, TACTILE_SAMPLE, tactile_sample);
stream!(RobotState, ROBOT_STATE, robot_state);
stream!(TwistCommand, TWIST_COMMAND, twist_command);
stream!(ServoStatus, SERVO_STATUS, servo_status);
stream!(ServoReadings, SERVO_READINGS, servo_readings);
stream!(ModelUpdate, MODEL_UPDATE, model_update);
stream!(GroundTruth, GROUND_TRUTH, ground_truth);

/// The events that go with the periodic streams.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Event {
    /// A tactile sample was published ([`TACTILE_WAKE`]).
    TactileWake,
    /// A twist command was published ([`TWIST_WAKE`]).
    TwistWake,
}

impl Event {
    /// The event service's factory.
    pub fn service(
        self,
        node: &Node<ipc::Service>,
        names: &ServiceNames,
        access: Access,
    ) -> Result<Wake, IpcError> {
        match self {
            Event::TactileWake => tactile_wake(node, names, access),
            Event::TwistWake => twist_wake(node, names, access),
        }
    }
}

/// A request-response service of this system.
pub trait Service: 'static {
    /// The request.
    type Request: ZeroCopySend + std::fmt::Debug + 'static;
    /// The response.
    type Response: ZeroCopySend + std::fmt::Debug + 'static;
    /// The service's factory.
    fn rpc(
        node: &Node<ipc::Service>,
        names: &ServiceNames,
        access: Access,
    ) -> Result<Rpc<Self::Request, Self::Response>, IpcError>;
}

/// `servo/control` ([`CONTROL`]).
#[derive(Debug, Clone, Copy)]
pub struct Control;

impl Service for Control {
    type Request = ControlRequest;
    type Response = ControlResponse;
    fn rpc(
        node: &Node<ipc::Service>,
        names: &ServiceNames,
        access: Access,
    ) -> Result<Rpc<ControlRequest, ControlResponse>, IpcError> {
        control(node, names, access)
    }
}

/// `sim/control` ([`SIM_CONTROL`]).
#[derive(Debug, Clone, Copy)]
pub struct SimControl;

impl Service for SimControl {
    type Request = SimControlRequest;
    type Response = SimControlResponse;
    fn rpc(
        node: &Node<ipc::Service>,
        names: &ServiceNames,
        access: Access,
    ) -> Result<Rpc<SimControlRequest, SimControlResponse>, IpcError> {
        sim_control(node, names, access)
    }
}

/// The error of creating `port` on service `name`.
fn port_error(name: &str, port: &'static str, e: impl std::fmt::Debug) -> IpcError {
    let reason = format!("{e:?}");
    let hint = if reason.starts_with("ExceedsMaxSupported") {
        ": the service allows no more of them (ipc/README.md, \"Services\") and other processes \
         hold them: is another tactiled, or another process of the system, running with this \
         prefix?"
    } else {
        ""
    };
    IpcError::Port {
        name: name.to_owned(),
        port,
        reason,
        hint,
    }
}

/// The publisher of `T`'s service (one per service for the command streams: a second is
/// refused).
pub fn publisher<T: Stream>(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
    access: Access,
) -> Result<Publisher<T>, IpcError> {
    T::topic(node, names, access)?
        .publisher_builder()
        .create()
        .map_err(|e| port_error(&T::service_name(names), "publisher", e))
}

/// A subscriber of `T`'s service with the service's whole buffer.
pub fn subscriber<T: Stream>(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
    access: Access,
) -> Result<Subscriber<T>, IpcError> {
    subscriber_with_buffer(node, names, access, T::SHAPE.buffer)
}

/// A subscriber of `T`'s service that keeps the newest `buffer` samples (at most the
/// service's buffer).
pub fn subscriber_with_buffer<T: Stream>(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
    access: Access,
    buffer: usize,
) -> Result<Subscriber<T>, IpcError> {
    T::topic(node, names, access)?
        .subscriber_builder()
        .buffer_size(buffer)
        .create()
        .map_err(|e| port_error(&T::service_name(names), "subscriber", e))
}

/// A notifier of `event`.
pub fn notifier(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
    event: Event,
    access: Access,
) -> Result<Notifier, IpcError> {
    notifier_of(&event.service(node, names, access)?)
}

/// A listener of `event`.
pub fn listener(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
    event: Event,
    access: Access,
) -> Result<Listener, IpcError> {
    listener_of(&event.service(node, names, access)?)
}

/// A notifier on an event service already open (a waiter's own, beside its listener).
pub fn notifier_of(service: &Wake) -> Result<Notifier, IpcError> {
    service
        .notifier_builder()
        .create()
        .map_err(|e| port_error(&service.name().to_string(), "notifier", e))
}

/// A listener on an event service already open.
pub fn listener_of(service: &Wake) -> Result<Listener, IpcError> {
    service
        .listener_builder()
        .create()
        .map_err(|e| port_error(&service.name().to_string(), "listener", e))
}

/// The server of `S` (one per service: a second is refused).
pub fn server<S: Service>(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
    access: Access,
) -> Result<Server<S::Request, S::Response>, IpcError> {
    let rpc = S::rpc(node, names, access)?;
    rpc.server_builder()
        .create()
        .map_err(|e| port_error(&rpc.name().to_string(), "server", e))
}

/// A client of `S`.
pub fn client<S: Service>(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
    access: Access,
) -> Result<Client<S::Request, S::Response>, IpcError> {
    let rpc = S::rpc(node, names, access)?;
    rpc.client_builder()
        .create()
        .map_err(|e| port_error(&rpc.name().to_string(), "client", e))
}
