//! RMSProp on the host (not in candle): plain `f64` state, never part of a graph.

use candle_core::backprop::GradStore;
use candle_core::{DType, Tensor, Var};

use crate::fused::RMSPROP_EPS;

/// One RMSProp optimizer over a set of variables.
#[derive(Debug, Clone)]
pub(super) struct RmsProp {
    pub(super) vars: Vec<(String, Var)>,
    pub(super) square_avg: Vec<Vec<f64>>,
}

impl RmsProp {
    pub(super) fn new(vars: Vec<(String, Var)>) -> Self {
        let square_avg = vars
            .iter()
            .map(|(_, v)| vec![0.0; v.elem_count()])
            .collect();
        Self { vars, square_avg }
    }

    pub(super) fn step(
        &mut self,
        grads: &GradStore,
        lr: f64,
        decay: f64,
    ) -> candle_core::Result<()> {
        for ((_, var), avg) in self.vars.iter().zip(&mut self.square_avg) {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            let g = g.flatten_all()?.to_dtype(DType::F64)?.to_vec1::<f64>()?;
            let mut w = var
                .as_tensor()
                .flatten_all()?
                .to_dtype(DType::F64)?
                .to_vec1::<f64>()?;
            for ((w, g), v) in w.iter_mut().zip(&g).zip(avg.iter_mut()) {
                *v = decay * *v + (1.0 - decay) * g * g;
                *w -= lr * g / (v.sqrt() + RMSPROP_EPS);
            }
            var.set(&Tensor::from_vec(w, var.shape(), var.device())?.to_dtype(var.dtype())?)?;
        }
        Ok(())
    }
}
