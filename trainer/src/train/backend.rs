//! The backend switch: the fused step (ours, the default) or candle's autodiff (the
//! reference), and moving parameters between them.

use anyhow::{Context, bail};
use candle_core::{DType, Tensor, Var};
use tactile_config::TrainingSection;

use super::Trainer;
use crate::fused::kernels::Real;
use crate::fused::{BatchView, Fused};

/// The fused step ([`crate::fused`]) in the training precision.
#[derive(Debug)]
pub(super) enum FusedStep {
    F32(Box<Fused<f32>>),
    F64(Box<Fused<f64>>),
}

/// Values of a fused step's tensors by name: parameters, running statistics, RMSProp state.
#[derive(Debug, Default)]
pub(super) struct FusedValues {
    pub(super) params: Vec<(String, Vec<f64>)>,
    pub(super) stats: Vec<(String, Vec<f64>)>,
    pub(super) square_avg: Vec<(String, Vec<f64>)>,
}

pub(super) fn fused_values<T: Real>(f: &Fused<T>) -> FusedValues {
    let nets = f.nets();
    let take = |segs: Vec<(usize, crate::fused::mlp::Segment)>, of: &dyn Fn(usize) -> Vec<f64>| {
        segs.into_iter()
            .map(|(k, s)| {
                let all = of(k);
                (s.name.clone(), all[s.offset..s.offset + s.size()].to_vec())
            })
            .collect()
    };
    FusedValues {
        params: take(f.param_segments(), &|k| {
            nets[k].params.iter().map(|v| v.f64()).collect()
        }),
        stats: take(f.stat_segments(), &|k| {
            nets[k].stats.iter().map(|v| v.f64()).collect()
        }),
        square_avg: take(f.param_segments(), &|k| f.square_avg[k].clone()),
    }
}

/// Set a fused step's tensors from `get` (by name); a name it does not know is an error.
pub(super) fn set_fused<T: Real>(
    f: &mut Fused<T>,
    get: &dyn Fn(&str, Which) -> anyhow::Result<Vec<f64>>,
) -> anyhow::Result<()> {
    for (k, seg) in f.param_segments() {
        let v = get(&seg.name, Which::Param)?;
        let a = get(&seg.name, Which::SquareAvg)?;
        if v.len() != seg.size() || a.len() != seg.size() {
            bail!("{}: {} values, expected {}", seg.name, v.len(), seg.size());
        }
        let r = seg.offset..seg.offset + seg.size();
        for (d, s) in f.nets_mut()[k].params[r.clone()].iter_mut().zip(&v) {
            *d = T::of(*s);
        }
        f.square_avg[k][r].copy_from_slice(&a);
    }
    for (k, seg) in f.stat_segments() {
        let v = get(&seg.name, Which::Stat)?;
        if v.len() != seg.size() {
            bail!("{}: {} values, expected {}", seg.name, v.len(), seg.size());
        }
        for (d, s) in f.nets_mut()[k].stats[seg.offset..seg.offset + seg.size()]
            .iter_mut()
            .zip(&v)
        {
            *d = T::of(*s);
        }
    }
    Ok(())
}

/// Which of a tensor's values [`set_fused`] asks for.
#[derive(Debug, Clone, Copy)]
pub(super) enum Which {
    Param,
    Stat,
    SquareAvg,
}

impl FusedStep {
    pub(super) fn compute(
        &mut self,
        cfg: &TrainingSection,
        b: &BatchView<'_>,
    ) -> crate::fused::StepLosses {
        match self {
            Self::F32(f) => f.compute(cfg, b),
            Self::F64(f) => f.compute(cfg, b),
        }
    }

    pub(super) fn rmsprop(&mut self, lr: f64, decay: f64) {
        match self {
            Self::F32(f) => f.rmsprop(lr, decay),
            Self::F64(f) => f.rmsprop(lr, decay),
        }
    }

    pub(super) fn values(&self) -> FusedValues {
        match self {
            Self::F32(f) => fused_values(f),
            Self::F64(f) => fused_values(f),
        }
    }

    pub(super) fn set(
        &mut self,
        get: &dyn Fn(&str, Which) -> anyhow::Result<Vec<f64>>,
    ) -> anyhow::Result<()> {
        match self {
            Self::F32(f) => set_fused(f, get),
            Self::F64(f) => set_fused(f, get),
        }
    }

    /// The gradients of the last step, by parameter name.
    pub(super) fn gradients(&self) -> Vec<(String, Vec<f64>)> {
        fn of<T: Real>(f: &Fused<T>) -> Vec<(String, Vec<f64>)> {
            let nets = f.nets();
            f.param_segments()
                .into_iter()
                .map(|(k, s)| {
                    let g = &nets[k].grads[s.offset..s.offset + s.size()];
                    (s.name.clone(), g.iter().map(|v| v.f64()).collect())
                })
                .collect()
        }
        match self {
            Self::F32(f) => of(f),
            Self::F64(f) => of(f),
        }
    }
}

impl Trainer {
    /// candle's variable of the trainable parameter `name`.
    pub(super) fn param_var(&self, name: &str) -> anyhow::Result<&Var> {
        self.ae
            .vars
            .iter()
            .chain(&self.dynamics.vars)
            .find(|(n, _)| n == name)
            .map(|(_, v)| v)
            .with_context(|| format!("no parameter {name}"))
    }

    /// A tensor's value in candle's variables (or the candle optimizers' state), by name.
    pub(super) fn candle_value(&self, name: &str, which: Which) -> anyhow::Result<Vec<f64>> {
        let flat = |t: &Tensor| -> anyhow::Result<Vec<f64>> {
            Ok(t.flatten_all()?.to_dtype(DType::F64)?.to_vec1::<f64>()?)
        };
        match which {
            Which::Param => flat(self.param_var(name)?.as_tensor()),
            Which::SquareAvg => {
                for opt in [&self.ae, &self.dynamics] {
                    if let Some(k) = opt.vars.iter().position(|(n, _)| n == name) {
                        return Ok(opt.square_avg[k].clone());
                    }
                }
                bail!("no optimizer state for {name}")
            }
            Which::Stat => {
                let (_, v) = self
                    .nets
                    .buffer_vars()
                    .into_iter()
                    .find(|(n, _)| n == name)
                    .with_context(|| format!("no running statistic {name}"))?;
                flat(v.as_tensor())
            }
        }
    }

    /// Bring candle's variables up to date with the fused step's parameters and running
    /// statistics (nothing to do with the candle backend).
    pub(super) fn sync_candle(&self) -> anyhow::Result<()> {
        let Some(f) = &self.fused else {
            return Ok(());
        };
        let values = f.values();
        let set = |var: &Var, v: &[f64]| -> anyhow::Result<()> {
            let t = Tensor::from_slice(v, var.shape(), &self.device)?.to_dtype(self.dtype)?;
            var.set(&t)?;
            Ok(())
        };
        for (name, v) in &values.params {
            set(self.param_var(name)?, v)?;
        }
        let buffers = self.nets.buffer_vars();
        for (name, v) in &values.stats {
            let (_, var) = buffers
                .iter()
                .find(|(n, _)| n == name)
                .with_context(|| format!("no running statistic {name}"))?;
            set(var, v)?;
        }
        Ok(())
    }
}
