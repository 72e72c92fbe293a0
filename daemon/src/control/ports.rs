//! The control thread's ports: the control service's server, the model updates' subscriber
//! and the readings' publisher.

use iceoryx2::prelude::*;

use tactile_core::Latent;
use tactile_core::place::PlaceMap;
pub(super) use tactile_ipc::services::Subscriber as Sub;
use tactile_ipc::{ControlRequest, ControlResponse, ModelUpdate, ServiceNames};

use crate::shared::CycleReport;

pub(super) type Server = tactile_ipc::services::Server<ControlRequest, ControlResponse>;

/// The control thread's ports.
pub struct ControlPorts {
    pub(super) server: Server,
    pub(super) updates: Sub<ModelUpdate>,
    pub(super) readings:
        iceoryx2::port::publisher::Publisher<ipc::Service, tactile_ipc::ServoReadings, ()>,
    pub(super) readings_seq: u64,
    // The node after its ports: fields drop in order.
    pub(super) _node: Node<ipc::Service>,
}

impl ControlPorts {
    /// The tared, filtered readings of one served cycle, for viewers (a full or absent
    /// subscriber is not this thread's problem), with the contact's place on the skin when the
    /// model carries a place map.
    pub(super) fn publish_readings(&mut self, r: &CycleReport, places: Option<&PlaceMap>) {
        let place = places
            .filter(|_| r.in_contact)
            .and_then(|m| m.place_of(&Latent::from(r.latent), r.pressure))
            .map_or([f64::NAN; 2], |(uv, _)| uv);
        let msg = tactile_ipc::ServoReadings {
            seq: self.readings_seq,
            timestamp_ns: tactile_ipc::clock::monotonic_ns(),
            sample_seq: r.sample_seq,
            cycles: r.cycles,
            pressure: r.pressure,
            filtered: r.filtered,
            in_contact: u32::from(r.in_contact),
            _reserved: 0,
            place,
        };
        self.readings_seq += 1;
        let _ = self.readings.send_copy(msg);
        if self.readings_seq.is_multiple_of(128) {
            use iceoryx2::port::update_connections::UpdateConnections;
            let _ = self.readings.update_connections();
        }
    }

    /// Open the control, model-update and readings services under `names`.
    pub fn open(names: &ServiceNames) -> anyhow::Result<Self> {
        use tactile_ipc::services::{self, Access::OpenOrCreate};
        let node = services::node()?;
        // One server on the control service (`services::CONTROL`): a second daemon, or any
        // other process, cannot answer the clients.
        let server = services::server::<services::Control>(&node, names, OpenOrCreate)?;
        let updates = services::subscriber(&node, names, OpenOrCreate)?;
        // One publisher of the readings (`services::SERVO_READINGS`): this thread.
        let readings = services::publisher(&node, names, OpenOrCreate)?;
        Ok(Self {
            server,
            updates,
            readings,
            readings_seq: 0,
            _node: node,
        })
    }
}
