//! The trained networks to `core`'s model file (batch normalisation folded into the layers).

use super::{Trainer, TrainingData};
use anyhow::Context;
use tactile_core::model::{Model, ModelMeta};
use tactile_core::{LATENT_DIM, Reading};

/// `ng_alpha` such that the median NG action on the training tuples (target the encoded next
/// state) is as long as the median demonstrated action. 1 when it cannot be measured (LL
/// models, or no gradient).
pub(super) fn ng_alpha(model: &Model, data: &TrainingData, dt: f64) -> f64 {
    use tactile_core::dynamics::Dynamics as CoreDynamics;
    use tactile_core::dynamics::{Query, negative_gradient};
    let CoreDynamics::NonLinear(nl) = &model.dynamics else {
        return 1.0;
    };
    let mut ratios = Vec::new();
    for t in data.train_tuples.iter().step_by(7).take(4000) {
        let enc = |i: usize| model.encode(&Reading::from_column_slice(&data.samples_reading(i)));
        let q = Query {
            z_target: enc(t.index[2]),
            z_t: enc(t.index[1]),
            z_prev: enc(t.index[0]),
            a_prev: tactile_core::Action::from_column_slice(&t.a_prev),
            dt,
            beta: model.meta.beta,
            alpha: 1.0,
            weights: tactile_core::Latent::repeat(1.0),
            action_scale: tactile_core::Action::repeat(1.0),
        };
        let demo = t.a_t.iter().map(|v| v * v).sum::<f64>().sqrt();
        if let Some(a) = negative_gradient(nl, &q) {
            let len = a.norm();
            if len > 1e-12 && demo > 0.0 {
                ratios.push(demo / len);
            }
        }
    }
    if ratios.is_empty() {
        return 1.0;
    }
    ratios.sort_by(f64::total_cmp);
    ratios[ratios.len() / 2]
}

impl Trainer {
    /// `core`'s model: networks with batch normalisation folded in, `meta` as given but for the
    /// latent range (measured on `data`'s training samples) and `ng_alpha` (scaled so that NG
    /// actions are as long as the demonstrated ones on the training tuples).
    pub fn export(&self, data: &TrainingData, mut meta: ModelMeta) -> anyhow::Result<Model> {
        self.sync_candle()?;
        let mut model = self.nets.export(meta.clone(), data.norm.clone())?;
        let mut lo = [f64::INFINITY; LATENT_DIM];
        let mut hi = [f64::NEG_INFINITY; LATENT_DIM];
        for &i in &data.train_samples {
            let z = model.encode(&Reading::from_column_slice(&data.samples_reading(i)));
            for k in 0..LATENT_DIM {
                lo[k] = lo[k].min(z[k]);
                hi[k] = hi[k].max(z[k]);
            }
        }
        meta.latent_min = lo;
        meta.latent_max = hi;
        meta.ng_alpha = ng_alpha(&model, data, meta.dt());
        model.meta = meta;
        model
            .validate()
            .context("the trained model does not validate")?;
        Ok(model)
    }
}
