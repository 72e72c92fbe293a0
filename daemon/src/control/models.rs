//! Models in force: swaps (a file or a published update), the bounded read, the servo
//! parameters a model brings, reloading the configuration.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use sha2::{Digest, Sha256};
use tactile_config::DaemonConfig;

use tactile_ipc::{MODEL_CAPACITY, ModelUpdate};

use super::requests::resolve_place;
use super::{
    Control, Loaded, MODEL_READ_TIMEOUT, Refusal, TargetSource, check_model, load_model_file,
};
use crate::shared::Cmd;

impl Control {
    pub(super) fn send(&mut self, cmd: Cmd) -> Result<(), Refusal> {
        self.rings.commands.push(cmd).map_err(|_| {
            Refusal::error(
                "the servo loop is not taking commands (its queue is full); is it running?",
            )
        })
    }

    /// The servo parameters of configuration `cfg` with `model`'s derived settings where the
    /// configuration does not set them, and where `action_scale` comes from.
    pub(super) fn params_of(
        cfg: &DaemonConfig,
        model: Option<&Loaded>,
    ) -> (
        tactile_core::servo::ServoParams,
        tactile_config::SettingSource,
    ) {
        cfg.servo.params_for(
            1.0 / f64::from(cfg.realtime.rate_hz),
            cfg.model.inverse_dynamics,
            model.and_then(|l| l.model.meta.servo.as_ref()),
        )
    }

    pub(super) fn swap(&mut self, loaded: Loaded) -> Result<(), Refusal> {
        // The recorder gets the model before the loop is told to run it (a recording names the
        // model by its hash and carries it).
        if let Some(f) = &self.flight {
            f.model(loaded.hash, &loaded.model);
        }
        self.send(Cmd::SwapModel(Box::new(loaded.model.clone()), loaded.hash))?;
        // The new model's derived servo settings (or the defaults again, for a model without
        // any) from its first cycle on, unless the configuration sets them.
        let (old, _) = Self::params_of(&self.cfg, self.model.as_ref());
        let (new, source) = Self::params_of(&self.cfg, Some(&loaded));
        if new != old {
            self.send(Cmd::Params(new))?;
            tracing::info!(
                action_scale = ?new.tuning.action_scale,
                from = source.as_str(),
                "servo settings of the new model"
            );
        }
        // A target given as a reading or a place keeps its meaning under a new encoder (a
        // place through the new model's place map, if it has one and reaches the place); a
        // latent point does not and is cleared.
        let keep = match self.target.take() {
            Some((_, TargetSource::Reading(reading))) => {
                let z = loaded.model.encode(&reading);
                self.send(Cmd::SetTarget(z))?;
                Some((z, TargetSource::Reading(reading)))
            }
            Some((_, TargetSource::Place(place))) => {
                let resolved = match &loaded.model.places {
                    Some(m) => resolve_place(m, place).map_err(|e| e.to_string()),
                    None => Err("the new model carries no place map".to_owned()),
                };
                match resolved {
                    Ok(r) => {
                        self.send(Cmd::SetTarget(r.latent))?;
                        Some((r.latent, TargetSource::Place(place)))
                    }
                    Err(why) => {
                        tracing::warn!(%why, "the target place is not the new model's: target cleared");
                        self.send(Cmd::ClearTarget)?;
                        None
                    }
                }
            }
            Some((_, TargetSource::Latent)) => {
                self.send(Cmd::ClearTarget)?;
                None
            }
            None => None,
        };
        self.target = keep;
        tracing::info!(hash = %hex::encode(loaded.hash), "model swapped in");
        self.previous = self.model.replace(loaded);
        Ok(())
    }

    /// Check a model update from `publisher`; `Ok` with the model, or why it is refused.
    pub(super) fn check_update(
        &self,
        u: &ModelUpdate,
        publisher: iceoryx2::identifiers::UniquePublisherId,
    ) -> Result<Loaded, Refusal> {
        if u._reserved != 0 {
            return Err(Refusal::refused(format!(
                "reserved field is {:#x}, not 0: a publisher of another version of the protocol?",
                u._reserved
            )));
        }
        // Sequence numbers increase by one per update of one publisher (each `tactile-train
        // publish` is a publisher of its own, starting anywhere): a repeat or an older one is
        // a replay, refused.
        if let Some((last_publisher, last_seq)) = self.last_update
            && last_publisher == publisher
            && u.seq <= last_seq
        {
            return Err(Refusal::refused(format!(
                "sequence {} is not after this publisher's last update, {last_seq}: a repeat or \
                 a replay",
                u.seq
            )));
        }
        let len = u.len as usize;
        if len == 0 || len > MODEL_CAPACITY {
            return Err(Refusal::refused(format!(
                "length {len} outside 1..={MODEL_CAPACITY}"
            )));
        }
        if u.bytes[len..].iter().any(|b| *b != 0) {
            return Err(Refusal::refused(format!(
                "bytes after the model's {len} are not zero (ipc/README.md: the rest zero)"
            )));
        }
        let bytes = &u.bytes[..len];
        let digest: [u8; 32] = Sha256::digest(bytes).into();
        if digest != u.sha256 {
            return Err(Refusal::refused(
                "SHA-256 of the bytes does not match: a damaged or half-written update",
            ));
        }
        check_model(bytes, self.method()).map_err(|e| Refusal::refused(e.to_string()))
    }

    pub(super) fn apply_update(
        &mut self,
        u: &ModelUpdate,
        publisher: iceoryx2::identifiers::UniquePublisherId,
    ) {
        let outcome = self.check_update(u, publisher);
        // The newest sequence number of the publisher heard last, applied or refused.
        let newer = match self.last_update {
            Some((p, s)) if p == publisher => u.seq > s,
            _ => true,
        };
        if newer {
            self.last_update = Some((publisher, u.seq));
        }
        match outcome {
            Ok(loaded) => {
                if let Err(Refusal { message, .. }) = self.swap(loaded) {
                    tracing::error!(why = %message, "model update not applied");
                }
            }
            Err(Refusal { message: why, .. }) => {
                self.refused_updates += 1;
                // At most one line a second: a flood of bad updates from another process must
                // not flood the log (nor block this thread on a full log pipe).
                let now = Instant::now();
                if self
                    .update_log
                    .is_none_or(|t| now.duration_since(t) >= Duration::from_secs(1))
                {
                    self.update_log = Some(now);
                    tracing::error!(
                        seq = u.seq,
                        %why,
                        refused_so_far = self.refused_updates,
                        "model update refused; the old model keeps running"
                    );
                }
            }
        }
    }

    /// [`load_model_file`] on a thread of its own, waited for at most [`MODEL_READ_TIMEOUT`]
    /// while this thread keeps its heartbeat: a file on a hung file system cannot stop the
    /// control thread. While such a read hangs, further loads are refused.
    pub(super) fn load_bounded(&mut self, path: &Path) -> Result<Loaded, Refusal> {
        use std::sync::mpsc::RecvTimeoutError;
        if self.loading.load(Ordering::Acquire) {
            return Err(Refusal::refused(
                "an earlier model file read has not finished (a hung file system?); try again \
                 later or restart tactiled",
            ));
        }
        let (tx, rx) = std::sync::mpsc::channel();
        let (p, method, loading) = (path.to_owned(), self.method(), Arc::clone(&self.loading));
        self.loading.store(true, Ordering::Release);
        let spawned = std::thread::Builder::new()
            .name("tactiled-load".into())
            .spawn(move || {
                let result = load_model_file(&p, method);
                loading.store(false, Ordering::Release);
                let _ = tx.send(result);
            });
        if let Err(e) = spawned {
            self.loading.store(false, Ordering::Release);
            return Err(Refusal::error(format!(
                "cannot start reading the model file: {e}"
            )));
        }
        let give_up = Instant::now() + MODEL_READ_TIMEOUT;
        loop {
            match rx.recv_timeout(Duration::from_millis(10)) {
                Ok(result) => return result.map_err(|e| Refusal::refused(e.to_string())),
                Err(RecvTimeoutError::Disconnected) => {
                    return Err(Refusal::error(
                        "the model file reader stopped without an answer",
                    ));
                }
                Err(RecvTimeoutError::Timeout) => {
                    self.beat();
                    if Instant::now() >= give_up {
                        return Err(Refusal::refused(format!(
                            "model file {} could not be read within {} ms (a hung file \
                             system?); nothing changed",
                            path.display(),
                            MODEL_READ_TIMEOUT.as_millis()
                        )));
                    }
                }
            }
        }
    }

    pub(super) fn reload(&mut self) {
        let Some(path) = self.config_path.clone() else {
            tracing::info!("SIGHUP: no configuration file in use; nothing to reload");
            return;
        };
        match tactile_config::load::<DaemonConfig>(&path) {
            Err(e) => tracing::error!("SIGHUP: configuration refused, keeping the old one: {e}"),
            Ok(new) => {
                if new.ipc != self.cfg.ipc
                    || new.realtime != self.cfg.realtime
                    || new.status != self.cfg.status
                {
                    tracing::warn!(
                        "SIGHUP: [ipc], [realtime] and [status] change only at a restart; applying [servo] and [model]"
                    );
                }
                let params = Self::params_of(&new, self.model.as_ref()).0;
                if self.send(Cmd::Params(params)).is_ok() {
                    tracing::info!(path = %path.display(), "SIGHUP: configuration reloaded");
                }
                self.cfg = new;
            }
        }
    }
}
