//! Every message crosses real iceoryx2 shared memory intact, under a prefix of this test's own,
//! and the services are gone once their last port is dropped.

use std::fmt::Debug;
use std::time::{Duration, Instant};

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use tactile_ipc::services::{self, Access::OpenOrCreate};
use tactile_ipc::*;

fn unique_prefix(test: &str) -> ServiceNames {
    ServiceNames::unique(&format!("test-ipc/{test}")).expect("valid prefix")
}

fn node() -> Node<ipc::Service> {
    tactile_ipc::services::node().expect("node")
}

fn round_trip<T: ZeroCopySend + Copy + Debug + PartialEq + 'static>(
    service: Result<services::Topic<T>, IpcError>,
    msg: T,
) {
    let service = service.expect("service");
    let name = service.name().to_string();
    let subscriber = service.subscriber_builder().create().expect("subscriber");
    let publisher = service.publisher_builder().create().expect("publisher");
    publisher.update_connections().expect("connections");
    publisher.send_copy(msg).expect("send");
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        if let Some(sample) = subscriber.receive().expect("receive") {
            assert_eq!(*sample, msg, "{name}");
            return;
        }
        assert!(Instant::now() < deadline, "{name}: nothing received");
        std::thread::sleep(Duration::from_millis(1));
    }
}

fn exists(name: &str, pattern: MessagingPattern) -> bool {
    ipc::Service::does_exist(
        &ServiceName::new(name).expect("name"),
        Config::global_config(),
        pattern,
    )
    .expect("query")
}

#[test]
fn every_message_round_trips_and_services_are_removed_after_use() {
    let names = unique_prefix("round-trip");
    {
        let node = node();
        let mut counts = [0u16; N_ELECTRODES];
        for (i, c) in counts.iter_mut().enumerate() {
            *c = 2000 + i as u16 * 77;
        }
        round_trip(
            services::tactile_sample(&node, &names, OpenOrCreate),
            TactileSample {
                seq: 7,
                timestamp_ns: 123_456_789,
                counts,
                _reserved: 0,
            },
        );
        round_trip(
            services::robot_state(&node, &names, OpenOrCreate),
            RobotState {
                seq: 1,
                timestamp_ns: 2,
                joint_positions: [0.1, -0.2, 0.3, 1.4, -0.5, 0.6, -0.7],
                ee_position: [0.5, -0.25, 0.125],
                ee_rotation: [1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0],
                joint_velocities: [0.01, 0.02, -0.03, 0.04, 0.0, 0.0, 0.5],
                ee_twist: [0.001, 0.0, -0.002, 0.1, 0.0, 0.0],
            },
        );
        round_trip(
            services::twist_command(&node, &names, OpenOrCreate),
            TwistCommand {
                seq: 3,
                timestamp_ns: 4,
                sample_seq: 7,
                sample_timestamp_ns: 123_456_789,
                twist: [0.01, -0.02, 0.0, 0.1, 0.0, -0.3],
                state: ServoStateCode::Servoing as u32,
                _reserved: 0,
            },
        );
        let truth = GroundTruth {
            seq: 9,
            timestamp_ns: 10,
            sample_seq: 7,
            in_contact: 1,
            contact_regions: 1,
            contact_point: [0.001, -0.004, -0.006],
            contact_normal: [0.0, -0.6, -0.8],
            normal_force: 1.5,
            penetration: 0.0008,
        };
        round_trip(services::ground_truth(&node, &names, OpenOrCreate), truth);

        let mut update = ModelUpdate {
            seq: 1,
            timestamp_ns: 5,
            len: 3,
            _reserved: 0,
            sha256: [0xab; 32],
            bytes: [0; MODEL_CAPACITY],
        };
        update.bytes[..3].copy_from_slice(b"abc");
        update.bytes[MODEL_CAPACITY - 1] = 0x5a;
        round_trip(services::model_update(&node, &names, OpenOrCreate), update);

        // Request-response for the control service.
        let control = services::control(&node, &names, OpenOrCreate).expect("control service");
        let server = control.server_builder().create().expect("server");
        let client = control.client_builder().create().expect("client");
        let mut request = ControlRequest::new(42, ControlKind::LoadModel);
        request.path = FixedText::new("/tmp/model.safetensors").expect("fits");
        let pending = client.send_copy(request).expect("request");
        let deadline = Instant::now() + Duration::from_secs(5);
        let active = loop {
            if let Some(active) = server.receive().expect("receive") {
                break active;
            }
            assert!(Instant::now() < deadline, "no request arrived");
            std::thread::sleep(Duration::from_millis(1));
        };
        assert_eq!(*active, request);
        assert_eq!(active.path.as_str(), Ok("/tmp/model.safetensors"));
        let response = ControlResponse {
            target: [0.25, -0.5, 1.0],
            cycles: 1,
            compute_ns: [1, 2, 3, 4],
            latency_ns: [5, 6, 7, 8],
            ..ControlResponse::to(
                42,
                ControlKind::LoadModel as u32,
                ControlStatus::Refused,
                "file not found: /tmp/model.safetensors",
            )
        };
        active.send_copy(response).expect("respond");
        let got = loop {
            if let Some(r) = pending.receive().expect("receive") {
                break *r;
            }
            assert!(Instant::now() < deadline, "no response arrived");
            std::thread::sleep(Duration::from_millis(1));
        };
        assert_eq!(got, response);

        // The control service is alive while its ports are; the sample service's ports were
        // dropped at the end of its round trip, and the service with them.
        assert!(exists(&names.control(), MessagingPattern::RequestResponse));
        assert!(!exists(
            &names.tactile_sample(),
            MessagingPattern::PublishSubscribe
        ));
    }
    // Everything dropped: no service of this prefix is left behind.
    for name in names.all() {
        for pattern in [
            MessagingPattern::PublishSubscribe,
            MessagingPattern::RequestResponse,
        ] {
            assert!(!exists(&name, pattern), "{name} ({pattern:?}) left behind");
        }
    }
}

#[test]
fn the_event_service_wakes_a_listener() {
    let names = unique_prefix("event");
    let node = node();
    let service = services::tactile_wake(&node, &names, OpenOrCreate).expect("event service");
    let listener = service.listener_builder().create().expect("listener");
    let notifier = service.notifier_builder().create().expect("notifier");
    notifier.notify().expect("notify");
    let woken = listener
        .timed_wait(|_| {}, Duration::from_secs(5))
        .expect("wait");
    assert!(woken > 0, "listener not woken");
}

#[test]
fn a_different_payload_type_on_the_same_name_is_refused() {
    let names = unique_prefix("mismatch");
    let node = node();
    let _samples = services::tactile_sample(&node, &names, OpenOrCreate).expect("first");
    // Another payload type under the same name (a peer of another version).
    let err = node
        .service_builder(&ServiceName::new(&names.tactile_sample()).expect("name"))
        .publish_subscribe::<RobotState>()
        .open_or_create()
        .expect_err("type mismatch");
    let err = format!("{err:?}");
    assert!(err.contains("Incompatible"), "{err}");
}

#[test]
fn a_second_publisher_on_the_driver_streams_is_refused() {
    let names = unique_prefix("second-publisher");
    let (driver_node, other_node) = (node(), node());
    let service = services::tactile_sample(&driver_node, &names, OpenOrCreate).expect("driver's");
    let _driver = service.publisher_builder().create().expect("the driver");
    // Another participant (a second node, as another process would be) opens the service and
    // cannot publish into it.
    let other = services::tactile_sample(&other_node, &names, OpenOrCreate).expect("opening");
    assert!(
        other.publisher_builder().create().is_err(),
        "second sample publisher"
    );
    let _subscriber = other.subscriber_builder().create().expect("subscribing is");
    let service = services::robot_state(&driver_node, &names, OpenOrCreate).expect("driver's");
    let _driver = service.publisher_builder().create().expect("the driver");
    let other = services::robot_state(&other_node, &names, OpenOrCreate).expect("opening");
    assert!(
        other.publisher_builder().create().is_err(),
        "second state publisher"
    );
}

#[test]
fn a_service_created_with_another_shape_is_refused() {
    let names = unique_prefix("shape");
    let node = node();
    // Created first, as a rogue or an old version would, with room for two publishers.
    let _rogue = node
        .service_builder(&ServiceName::new(&names.twist_command()).expect("name"))
        .publish_subscribe::<TwistCommand>()
        .history_size(0)
        .subscriber_max_buffer_size(services::TWIST_COMMAND.buffer)
        .enable_safe_overflow(true)
        .max_publishers(2)
        .max_subscribers(services::TWIST_COMMAND.subscribers)
        .create()
        .expect("rogue service");
    let err = services::twist_command(&node, &names, OpenOrCreate).expect_err("other shape");
    assert!(
        matches!(
            err,
            IpcError::Shape {
                what: "publishers",
                found: 2,
                expected: 1,
                ..
            }
        ),
        "{err}"
    );
    let _rogue = node
        .service_builder(&ServiceName::new(&names.control()).expect("name"))
        .request_response::<ControlRequest, ControlResponse>()
        .max_servers(2)
        .max_clients(services::CONTROL.clients)
        .create()
        .expect("rogue control service");
    let err = services::control(&node, &names, services::Access::Open).expect_err("other shape");
    assert!(
        matches!(
            err,
            IpcError::Shape {
                what: "servers",
                ..
            }
        ),
        "{err}"
    );
    // A client opening what nobody serves is told so.
    let err = services::sim_control(&node, &names, services::Access::Open).expect_err("missing");
    assert!(matches!(err, IpcError::Missing { .. }), "{err}");
}
