//! The bodies of the fuzz targets (`fuzz/fuzz_targets/*.rs`, run with `cargo fuzz`): each takes
//! arbitrary bytes and must return without panicking, whatever they are. The same functions run
//! in CI on every committed corpus and regression input (`tests/tests/fuzz_corpus.rs`), so a crash
//! the fuzzer found stays fixed.

use std::sync::Arc;
use std::sync::atomic::AtomicU64;

use tactile_config::{ClientConfig, DaemonConfig, SimConfig, TrainerConfig};
use tactile_core::Reading;
use tactile_core::model::Model;
use tactile_daemon::control::{Control, ControlPorts, check_model};
use tactile_daemon::rt::RtRings;
use tactile_ipc::{ControlRequest, FixedText, N_ELECTRODES, PATH_CAPACITY, ServiceNames};

/// Parse `data` as each process's configuration.
pub fn config(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    let _ = tactile_config::parse::<DaemonConfig>(&text, "<fuzz>");
    let _ = tactile_config::parse::<SimConfig>(&text, "<fuzz>");
    let _ = tactile_config::parse::<TrainerConfig>(&text, "<fuzz>");
    let _ = tactile_config::parse::<ClientConfig>(&text, "<fuzz>");
}

/// Load `data` as a model file, as the daemon does (shape, finiteness, method), and use what
/// loads.
pub fn model(data: &[u8]) {
    if let Ok(m) = Model::from_safetensors(data) {
        let _ = m.validate();
        let z = m.encode(&Reading::from_element(-100.0));
        let _ = m.decode(&z);
    }
    let _ = check_model(data, None);
}

/// Read `data` as a recording, and every record that reads.
pub fn recording(data: &[u8]) {
    if let Ok(r) = tactile_recording::Recording::from_bytes(data) {
        let _ = r.counts();
    }
}

/// A daemon's control thread with real ports under a prefix of its own and the shipped model,
/// and the other ends of its rings, emptied after every request.
pub struct ControlHarness {
    control: Control,
    /// The loop's ends of the rings (no loop runs: commands are drained, nothing reported).
    rings: RtRings,
}

impl ControlHarness {
    /// With `model` (the bytes of a model file) loaded.
    pub fn new(model: &[u8]) -> Result<Self, String> {
        let names = ServiceNames::unique("fuzz/control").map_err(|e| e.to_string())?;
        let mut cfg = DaemonConfig::default();
        cfg.ipc.prefix = names.prefix().to_owned();
        let ports = ControlPorts::open(&names).map_err(|e| e.to_string())?;
        let (rt_rings, control_rings) = RtRings::new();
        let loaded = check_model(model, None).map_err(|e| e.to_string())?;
        let control = Control::new(
            cfg,
            None,
            ports,
            control_rings,
            Some(loaded),
            Arc::new(AtomicU64::new(0)),
        )
        .map_err(|e| e.to_string())?;
        Ok(Self {
            control,
            rings: rt_rings,
        })
    }
}

/// `data` as a control request: the kind from the first 4 bytes (mostly a valid one), then the
/// latent and the reading as raw `f64` bit patterns (NaN, infinities, anything), then the path.
pub fn request_from(data: &[u8]) -> ControlRequest {
    let mut words = data.chunks(8).map(|c| {
        let mut b = [0u8; 8];
        b[..c.len()].copy_from_slice(c);
        u64::from_le_bytes(b)
    });
    let first = words.next().unwrap_or(0);
    // Kinds 0..=15 half the time (all valid ones and some not), any u32 else.
    let kind = if first & 1 == 0 {
        ((first >> 1) % 16) as u32
    } else {
        (first >> 32) as u32
    };
    let mut req = ControlRequest::new(first >> 8, tactile_ipc::ControlKind::Stats);
    req.kind = kind;
    for v in req.latent.iter_mut() {
        *v = f64::from_bits(words.next().unwrap_or(0));
    }
    let mut reading = [0.0; N_ELECTRODES];
    for v in reading.iter_mut() {
        *v = f64::from_bits(words.next().unwrap_or(0));
    }
    req.reading = reading;
    let used = (8 * (1 + 3 + N_ELECTRODES)).min(data.len());
    let text = String::from_utf8_lossy(&data[used..]);
    req.path = FixedText::<PATH_CAPACITY>::truncated(&text);
    req
}

impl ControlHarness {
    /// Answer `req` as the control thread does; the loop's queue is emptied after it.
    pub fn handle(&mut self, req: &ControlRequest) -> tactile_ipc::ControlResponse {
        let r = self.control.handle(req);
        while self.rings.commands.pop().is_ok() {}
        r
    }
}

/// Answer `data` as a control request; the loop's queue is emptied after it.
pub fn control(h: &mut ControlHarness, data: &[u8]) {
    let req = request_from(data);
    let _ = h.control.handle(&req);
    while h.rings.commands.pop().is_ok() {}
}
