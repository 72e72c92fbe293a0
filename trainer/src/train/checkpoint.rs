//! Checkpoints that resume bit for bit: parameters, optimiser state, iteration, and the
//! identity of the configuration and recording they belong to.

use std::collections::HashMap;
use std::path::Path;

use anyhow::{Context, bail};
use candle_core::{DType, Tensor, Var};

use super::Trainer;
use tactile_config::TrainingSection;

/// What must match for a checkpoint to resume: the training settings but for the run length,
/// and the data.
pub(super) fn checkpoint_identity(cfg: &TrainingSection, fingerprint: &str) -> String {
    let mut c = cfg.clone();
    c.iterations = 0;
    c.checkpoint_every = 0;
    // Either backend resumes either's checkpoint: the state is the same (a resumed run is bit
    // for bit the uninterrupted one only with the same backend).
    c.backend = tactile_config::Backend::default();
    format!(
        "data {fingerprint}\n{}",
        toml::to_string(&c).unwrap_or_default()
    )
}

impl Trainer {
    /// Save everything needed to resume to `path` (written to a temporary file beside it and
    /// renamed, so `path` is never half written). `fingerprint` identifies the training data.
    pub fn save_checkpoint(&self, path: &Path, fingerprint: &str) -> anyhow::Result<()> {
        self.sync_candle()?;
        let fused_avg = self.fused.as_ref().map(|f| f.values().square_avg);
        let mut map: HashMap<String, Tensor> = HashMap::new();
        for (name, var) in self.ae.vars.iter().chain(&self.dynamics.vars) {
            map.insert(format!("param.{name}"), var.as_detached_tensor());
        }
        for (name, var) in self.nets.buffer_vars() {
            map.insert(format!("buffer.{name}"), var.as_detached_tensor());
        }
        for opt in [&self.ae, &self.dynamics] {
            for ((name, var), avg) in opt.vars.iter().zip(&opt.square_avg) {
                // The fused step keeps its own optimizer state.
                let avg = match &fused_avg {
                    Some(f) => f
                        .iter()
                        .find(|(n, _)| n == name)
                        .map(|(_, v)| v.clone())
                        .with_context(|| format!("no optimizer state for {name}"))?,
                    None => avg.clone(),
                };
                map.insert(
                    format!("rmsprop.{name}"),
                    Tensor::from_vec(avg, var.shape(), &self.device)?,
                );
            }
        }
        map.insert(
            "state.iteration".into(),
            Tensor::from_vec(vec![self.iteration as f64], 1, &self.device)?,
        );
        let ident = checkpoint_identity(&self.cfg, fingerprint);
        let bytes = ident.into_bytes();
        let len = bytes.len();
        map.insert(
            "state.identity".into(),
            Tensor::from_vec(bytes, len, &self.device)?,
        );
        let tmp = crate::files::temporary_beside(path)
            .with_context(|| format!("writing the checkpoint {}", path.display()))?;
        candle_core::safetensors::save(&map, tmp.path())
            .with_context(|| format!("writing the checkpoint {}", tmp.path().display()))?;
        crate::files::persist(tmp, path)
            .with_context(|| format!("writing the checkpoint {}", path.display()))
    }

    /// Restore a checkpoint written by [`Self::save_checkpoint`] with the same training
    /// settings (but for `iterations` and `checkpoint_every`) and data `fingerprint`.
    pub fn load_checkpoint(&mut self, path: &Path, fingerprint: &str) -> anyhow::Result<()> {
        let map = read(path, &self.device)?;
        let ident = tensor(&map, path, "state.identity")?.to_vec1::<u8>()?;
        let want = checkpoint_identity(&self.cfg, fingerprint);
        if ident != want.as_bytes() {
            bail!(
                "checkpoint {} was made with other training settings or another recording; \
                 resume with the same ones, or delete it to start afresh\n  checkpoint: {}\n  \
                 now:        {}",
                path.display(),
                String::from_utf8_lossy(&ident).replace('\n', " "),
                want.replace('\n', " ")
            );
        }
        self.set_weights(&map, path)?;
        for opt in [&mut self.ae, &mut self.dynamics] {
            for ((name, _), avg) in opt.vars.iter().zip(opt.square_avg.iter_mut()) {
                let t = tensor(&map, path, &format!("rmsprop.{name}"))?;
                let v = t.flatten_all()?.to_dtype(DType::F64)?.to_vec1::<f64>()?;
                if v.len() != avg.len() {
                    bail!(
                        "checkpoint {}: rmsprop.{name} has {} values, expected {}",
                        path.display(),
                        v.len(),
                        avg.len()
                    );
                }
                *avg = v;
            }
        }
        let it = tensor(&map, path, "state.iteration")?.to_vec1::<f64>()?;
        self.iteration = it.first().copied().unwrap_or(0.0) as u64;
        self.sync_fused(path)
    }

    /// Start from the networks of a checkpoint (its parameters and batch-normalisation
    /// statistics) whatever data and settings it was trained with, with this trainer's
    /// optimiser state and iteration (fresh): a fine-tune of a trained model on other data. The
    /// networks must have the same shapes (the same dynamics variant).
    pub fn warm_start(&mut self, path: &Path) -> anyhow::Result<()> {
        let map = read(path, &self.device)?;
        self.set_weights(&map, path)?;
        self.sync_fused(path)
    }

    /// Every parameter and buffer from `map` (read from `path`, for the errors).
    fn set_weights(&self, map: &HashMap<String, Tensor>, path: &Path) -> anyhow::Result<()> {
        let set = |name: String, var: &Var| -> anyhow::Result<()> {
            let t = tensor(map, path, &name)?;
            if t.shape() != var.shape() {
                bail!(
                    "checkpoint {}: {name} has shape {:?}, expected {:?}",
                    path.display(),
                    t.dims(),
                    var.dims()
                );
            }
            var.set(&t.to_dtype(var.dtype())?)?;
            Ok(())
        };
        for (name, var) in self.ae.vars.iter().chain(&self.dynamics.vars) {
            set(format!("param.{name}"), var)?;
        }
        for (name, var) in self.nets.buffer_vars() {
            set(format!("buffer.{name}"), &var)?;
        }
        Ok(())
    }

    /// The fused step's copy of the state, from candle's.
    fn sync_fused(&mut self, path: &Path) -> anyhow::Result<()> {
        if let Some(mut f) = self.fused.take() {
            let set = f.set(&|name, which| self.candle_value(name, which));
            self.fused = Some(f);
            set.with_context(|| format!("checkpoint {}", path.display()))?;
        }
        Ok(())
    }
}

/// The tensors of the checkpoint at `path`, on `device`.
fn read(path: &Path, device: &candle_core::Device) -> anyhow::Result<HashMap<String, Tensor>> {
    candle_core::safetensors::load(path, device).with_context(|| {
        format!(
            "reading the checkpoint {} (delete it to start afresh)",
            path.display()
        )
    })
}

/// Tensor `name` of the checkpoint `map` read from `path`.
fn tensor<'a>(
    map: &'a HashMap<String, Tensor>,
    path: &Path,
    name: &str,
) -> anyhow::Result<&'a Tensor> {
    map.get(name).with_context(|| {
        format!(
            "checkpoint {}: no tensor {name}; it is not a checkpoint of this trainer",
            path.display()
        )
    })
}
