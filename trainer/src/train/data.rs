//! The data one training run draws from: the dataset, its splits, geodesic bins and tuples,
//! and the input normalisation.

use anyhow::bail;
use tactile_config::TrainingSection;
use tactile_core::network::InputNormalization;
use tactile_core::{N_ELECTRODES, Reading};

use crate::geodesic::Bin;
use crate::preprocess::{Dataset, Split, Tuple};

/// Smallest per-electrode scale of the input normalisation (counts): an electrode that never
/// moves is not blown up.
pub(super) const MIN_SCALE: f64 = 1.0;

/// What training reads, gathered once from a dataset and its geodesic bins.
#[derive(Debug, Clone)]
pub struct TrainingData {
    /// Input normalisation (mean and standard deviation of the training split's contact
    /// readings).
    pub norm: InputNormalization,
    /// Normalised readings of every sample of the dataset (same indices).
    pub x: Vec<[f64; N_ELECTRODES]>,
    /// `L_CDP`'s target for every sample.
    pub pressure_target: Vec<f64>,
    /// Training-split contact samples.
    pub train_samples: Vec<usize>,
    /// Training-split tuples.
    pub train_tuples: Vec<Tuple>,
    /// Geodesic bins; their `indices` are sample indices.
    pub bins: Vec<Bin>,
    /// For each bin, the positions (within the bin) of its training-split samples.
    pub bin_train: Vec<Vec<u32>>,
    /// Cumulative number of training pairs of the bins (to draw a bin by its share).
    pub(super) bin_cumulative: Vec<f64>,
    /// Sampling rate (Hz), for `dt`.
    pub sample_rate_hz: f64,
    /// Latent x-y units per metre of geodesic.
    pub latent_per_metre: f64,
}

impl TrainingData {
    /// Gather what training needs. `bins` must index `data.samples` (map the geodesic bins'
    /// point indices to sample indices first).
    pub fn new(
        data: &Dataset,
        bins: Vec<Bin>,
        cfg: &TrainingSection,
        sample_rate_hz: f64,
    ) -> anyhow::Result<Self> {
        let train_samples = data.contact_samples(Split::Train);
        if train_samples.len() < 2 {
            bail!(
                "the training split has {} contact samples; at least 2 are needed",
                train_samples.len()
            );
        }
        let train_tuples: Vec<Tuple> = data.tuples_of(Split::Train).into_iter().copied().collect();
        if train_tuples.len() < 2 {
            bail!(
                "the training split has {} tuples; at least 2 are needed (longer contact \
                 segments, or shorter data.step_samples)",
                train_tuples.len()
            );
        }
        let norm = normalization(data, &train_samples);
        let x = normalized(data, &norm);
        let pressure_target = data
            .samples
            .iter()
            .map(|s| s.pressure * cfg.latent_pressure_scale)
            .collect();
        let is_train: Vec<bool> = {
            let mut v = vec![false; data.samples.len()];
            for &i in &train_samples {
                v[i] = true;
            }
            v
        };
        let mut bin_train = Vec::with_capacity(bins.len());
        let mut bin_cumulative = Vec::with_capacity(bins.len());
        let mut total = 0.0;
        for (b, bin) in bins.iter().enumerate() {
            if let Some(&bad) = bin.indices.iter().find(|&&i| i >= data.samples.len()) {
                bail!(
                    "geodesic bin {b} names sample {bad}, past the {} samples",
                    data.samples.len()
                );
            }
            let members: Vec<u32> = bin
                .indices
                .iter()
                .enumerate()
                .filter(|&(_, &i)| is_train[i])
                .map(|(k, _)| k as u32)
                .collect();
            let n = members.len() as f64;
            total += n * (n - 1.0).max(0.0);
            bin_cumulative.push(total);
            bin_train.push(members);
        }
        if cfg.lat_struct && total <= 0.0 {
            bail!(
                "no geodesic bin holds two training samples, so L_MDS has no pairs: use a larger \
                 recording, a larger geodesic.bin_size, or --no-lat-struct"
            );
        }
        Ok(Self {
            norm,
            x,
            pressure_target,
            train_samples,
            train_tuples,
            bins,
            bin_train,
            bin_cumulative,
            sample_rate_hz,
            latent_per_metre: cfg.latent_per_metre,
        })
    }
}

/// Mean and standard deviation per electrode of the given samples' readings.
/// Every sample's reading of `data` under `norm`.
fn normalized(data: &Dataset, norm: &InputNormalization) -> Vec<[f64; N_ELECTRODES]> {
    data.samples
        .iter()
        .map(|s| {
            let r = norm.apply(&Reading::from_column_slice(&s.reading));
            let mut out = [0.0; N_ELECTRODES];
            out.copy_from_slice(r.as_slice());
            out
        })
        .collect()
}

pub(super) fn normalization(data: &Dataset, samples: &[usize]) -> InputNormalization {
    let n = samples.len().max(1) as f64;
    let mut mean = Reading::zeros();
    for &i in samples {
        mean += Reading::from_column_slice(&data.samples[i].reading);
    }
    mean /= n;
    let mut var = Reading::zeros();
    for &i in samples {
        let d = Reading::from_column_slice(&data.samples[i].reading) - mean;
        var += d.component_mul(&d);
    }
    var /= n;
    InputNormalization {
        mean,
        scale: var.map(|v| v.sqrt().max(MIN_SCALE)),
    }
}

impl TrainingData {
    /// Normalise `data` (the dataset this was gathered from) with `norm` instead of its own: a
    /// fine-tune keeps its model's normalisation, so that the networks it starts from see their
    /// inputs as in their training, and the model it writes keeps it too.
    pub fn renormalize(&mut self, data: &Dataset, norm: InputNormalization) {
        self.x = normalized(data, &norm);
        self.norm = norm;
    }

    pub(super) fn samples_reading(&self, i: usize) -> [f64; N_ELECTRODES] {
        let r = self.norm.invert(&Reading::from_column_slice(&self.x[i]));
        let mut out = [0.0; N_ELECTRODES];
        out.copy_from_slice(r.as_slice());
        out
    }
}
