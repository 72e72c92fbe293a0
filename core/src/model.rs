//! The model file: every network of a trained model and the metadata the servo needs, in one
//! safetensors file.
//!
//! # Layout
//!
//! Tensors (weights `out x in`, row-major, `F64`; `F32` is accepted on reading):
//!
//! | name | shape |
//! |---|---|
//! | `input_norm.mean`, `input_norm.scale` | `[19]` |
//! | `encoder.{0,1,2,3}.{weight,bias}` | 19-19-12-6-3 |
//! | `decoder.{0,1,2,3}.{weight,bias}` | 3-6-12-19-19 |
//! | `dynamics_nl.{hidden,out}.{weight,bias}` (NL models) | 9-15-3 |
//! | `dynamics_ll.{0,1,2,out}.{weight,bias}` (LL models) | 3-8-15-23-30 |
//!
//! Metadata (all strings): `format` = `tactile-servo-model`, `format_version` = `1`, `dynamics`
//! (`NL` or `LL`), `inverse_dynamics` (`NJ`, `NG` need NL; `LL` needs LL), `sample_rate_hz`,
//! `step_samples` (one model step, `dt = step_samples / sample_rate_hz`), `beta`, `ng_alpha`,
//! `contact_threshold` (pressure `p`, in counts), `latent_min` and `latent_max` (three numbers
//! each, comma-separated), `description`, optionally `servo.action_scale` (six comma-separated
//! numbers the trainer derived from the demonstrations, absent in older files) with
//! `servo.source` (how), optionally `validation.agreement` (the trainer's servo agreement on
//! held-out demonstrations, -1 to 1; absent in older files) with `validation.source`, optionally
//! the place map ([`crate::place`]: tensors `place.latent`,
//! `place.slope`, `place.pressure` `[nu, nv, 3]` and `place.supported` `[nu, nv]` (1 or 0),
//! metadata `place.sensor`, `place.u` and `place.v` (the first and last node, m and rad),
//! `place.pressure_ref` and `place.source`; absent in older files), and `content_hash`: the SHA-256 (hex) of
//! [`Model::content_hash`]'s canonical form of every tensor and every other metadata entry.
//!
//! Reading checks everything: a missing, unexpected, mis-shaped, mistyped or non-finite tensor,
//! missing or malformed metadata, and a hash that does not match are each an error naming the
//! tensor or key and what was expected. The crate does no I/O: read the file's bytes yourself.
//!
//! # Size
//!
//! Over 800 lines, as one idea: the file's writer and its reader are one contract, each tensor and
//! metadata key written and checked in the same file so the two cannot drift; a third of it is the
//! tests (every refusal named).

use std::collections::BTreeMap;
use std::fmt;

use nalgebra::SVector;
use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use sha2::{Digest, Sha256};
use thiserror::Error;

use crate::dynamics::{Dynamics, DynamicsKind, LocallyLinearDynamics, Method, NonLinearDynamics};
use crate::network::{Decoder, Dense, Encoder, InputNormalization};
use crate::place::PlaceMap;
use crate::{LATENT_DIM, Latent, Reading};

/// Value of the `format` metadata key.
pub const FORMAT: &str = "tactile-servo-model";
/// Value of the `format_version` metadata key this crate writes and reads.
pub const FORMAT_VERSION: u32 = 1;
/// Largest model step in samples the servo's history holds.
pub const MAX_STEP_SAMPLES: u32 = 63;

/// Everything about a model that is not a weight.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelMeta {
    /// Default inverse dynamics of this model.
    pub inverse_dynamics: Method,
    /// Tactile sampling rate the model was trained at (Hz).
    pub sample_rate_hz: f64,
    /// One model step in samples (the paper predicts at 100/31 Hz: 31).
    pub step_samples: u32,
    /// Action regulariser `beta` of the LL and NJ inverse dynamics.
    pub beta: f64,
    /// Gradient scale `alpha` of the NG inverse dynamics.
    pub ng_alpha: f64,
    /// Contact pressure `p` (counts) below which a reading is off contact.
    pub contact_threshold: f64,
    /// Per-axis minimum of the training data's latent states.
    pub latent_min: [f64; LATENT_DIM],
    /// Per-axis maximum of the training data's latent states.
    pub latent_max: [f64; LATENT_DIM],
    /// Free text: how the model was made (trainer version, data, seed).
    pub description: String,
    /// Servo settings the trainer derived from the demonstrations, which the daemon uses unless
    /// its configuration sets them; `None` in model files made before there were any.
    pub servo: Option<ServoFromData>,
    /// How good the trainer found the model on held-out demonstrations; `None` in model files
    /// made before it measured.
    pub validation: Option<Validation>,
}

/// Models whose [`Validation::agreement`] is below this reached under 90 % of their targets in
/// closed loop, in the models measured (README.md, "A model you can trust"): the trainer and
/// `tactilectl model info` warn.
pub const TRUSTED_AGREEMENT: f64 = 0.5;

/// The trainer's validation of a model (metadata `validation.agreement`, a number from -1 to 1,
/// and `validation.source`, free text).
#[derive(Debug, Clone, PartialEq)]
pub struct Validation {
    /// The servo agreement on held-out demonstrations (`tactile_trainer::validation`): how well
    /// the servo's action toward a demonstrated state agrees with the demonstrated motion, from
    /// -1 to 1.
    pub agreement: f64,
    /// What it was measured on, and the candidates it was chosen from.
    pub source: String,
}

impl Validation {
    /// Whether the agreement reaches [`TRUSTED_AGREEMENT`].
    pub fn trusted(&self) -> bool {
        self.agreement >= TRUSTED_AGREEMENT
    }
}

/// Servo settings derived from a model's demonstrations (metadata `servo.action_scale`, six
/// comma-separated numbers, and `servo.source`, free text).
#[derive(Debug, Clone, PartialEq)]
pub struct ServoFromData {
    /// `tactile_core::servo::ServoTuning::action_scale`.
    pub action_scale: [f64; 6],
    /// How they were derived (from how many tuples, the demonstrated spread).
    pub source: String,
}

impl ModelMeta {
    /// The model step `dt` in seconds.
    pub fn dt(&self) -> f64 {
        f64::from(self.step_samples) / self.sample_rate_hz
    }
}

/// A complete model: normalisation, auto-encoder and latent dynamics.
#[derive(Debug, Clone, PartialEq)]
pub struct Model {
    /// Metadata.
    pub meta: ModelMeta,
    /// Input normalisation before the encoder.
    pub input_norm: InputNormalization,
    /// `f_enc`.
    pub encoder: Encoder,
    /// `f_dec`.
    pub decoder: Decoder,
    /// `f_fd`.
    pub dynamics: Dynamics,
    /// Where on the skin each latent state is felt ([`crate::place`]), fitted by the trainer
    /// from the demonstrations; `None` in files made before, or of a sensor whose charts give
    /// no place to a contact point (a planar pad).
    pub places: Option<PlaceMap>,
}

/// Why a model file or model was refused.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ModelError {
    /// Not a safetensors file, or a damaged one.
    #[error(
        "not a readable safetensors model file ({0}); is the file complete and a model written by tactile-train?"
    )]
    Format(String),
    /// An expected tensor is absent.
    #[error("tensor `{name}` is missing; expected shape {expected:?}")]
    MissingTensor {
        /// Tensor name.
        name: String,
        /// Its expected shape.
        expected: Vec<usize>,
    },
    /// A tensor this format does not have.
    #[error(
        "unexpected tensor `{name}`; a {kind} model has none of that name (file from another format version?)"
    )]
    UnexpectedTensor {
        /// Tensor name.
        name: String,
        /// The model's dynamics variant.
        kind: DynamicsKind,
    },
    /// Wrong shape.
    #[error("tensor `{name}` has shape {found:?}; expected {expected:?}")]
    Shape {
        /// Tensor name.
        name: String,
        /// Expected shape.
        expected: Vec<usize>,
        /// Shape in the file.
        found: Vec<usize>,
    },
    /// Wrong element type.
    #[error("tensor `{name}` has dtype {found}; expected F64 (or F32)")]
    Dtype {
        /// Tensor name.
        name: String,
        /// Dtype in the file.
        found: String,
    },
    /// A NaN or infinity in a tensor.
    #[error(
        "tensor `{name}` holds a non-finite value ({value}) at flat index {index}; the model is corrupt or training diverged"
    )]
    NonFinite {
        /// Tensor name.
        name: String,
        /// Row-major index.
        index: usize,
        /// The value.
        value: f64,
    },
    /// A required metadata key is absent.
    #[error("metadata key `{key}` is missing; expected {expected}")]
    MissingMeta {
        /// Key.
        key: &'static str,
        /// What it should hold.
        expected: &'static str,
    },
    /// A metadata value that does not parse or is out of range.
    #[error("metadata `{key}` = {value:?} is invalid; expected {expected}")]
    BadMeta {
        /// Key.
        key: &'static str,
        /// Value found.
        value: String,
        /// What it should hold.
        expected: String,
    },
    /// The stored hash does not match the contents.
    #[error(
        "content hash mismatch: the file says {stored} but its contents hash to {computed}; the file was damaged or edited"
    )]
    HashMismatch {
        /// Hash in the file.
        stored: String,
        /// Hash of what was read.
        computed: String,
    },
}

fn bad(key: &'static str, value: impl fmt::Display, expected: impl Into<String>) -> ModelError {
    ModelError::BadMeta {
        key,
        value: value.to_string(),
        expected: expected.into(),
    }
}

/// One tensor in canonical form: name, shape, row-major values.
struct Tensor {
    name: String,
    shape: Vec<usize>,
    values: Vec<f64>,
}

fn push_dense<const I: usize, const O: usize>(
    out: &mut Vec<Tensor>,
    prefix: &str,
    d: &Dense<I, O>,
) {
    d.for_each_tensor(|suffix, shape, values| {
        out.push(Tensor {
            name: format!("{prefix}.{suffix}"),
            shape,
            values,
        })
    });
}

impl Model {
    /// The model step `dt` in seconds.
    pub fn dt(&self) -> f64 {
        self.meta.dt()
    }

    /// Latent state of a tared, filtered reading: `f_enc(normalise(s))`.
    #[inline]
    pub fn encode(&self, s: &Reading) -> Latent {
        self.encoder.forward(&self.input_norm.apply(s))
    }

    /// Reading reconstructed from a latent state: `denormalise(f_dec(z))`.
    pub fn decode(&self, z: &Latent) -> Reading {
        self.input_norm.invert(&self.decoder.forward(z))
    }

    /// Whether `z` lies in the training data's latent range widened by `margin` times its span
    /// on each side.
    pub fn latent_in_range(&self, z: &Latent, margin: f64) -> bool {
        (0..LATENT_DIM).all(|i| {
            let (lo, hi) = (self.meta.latent_min[i], self.meta.latent_max[i]);
            let w = (hi - lo) * margin;
            z[i].is_finite() && z[i] >= lo - w && z[i] <= hi + w
        })
    }

    fn tensors(&self) -> Vec<Tensor> {
        let mut t = Vec::new();
        for (name, v) in [
            ("input_norm.mean", &self.input_norm.mean),
            ("input_norm.scale", &self.input_norm.scale),
        ] {
            t.push(Tensor {
                name: name.to_owned(),
                shape: vec![v.len()],
                values: v.iter().copied().collect(),
            });
        }
        let e = &self.encoder;
        push_dense(&mut t, "encoder.0", &e.l0);
        push_dense(&mut t, "encoder.1", &e.l1);
        push_dense(&mut t, "encoder.2", &e.l2);
        push_dense(&mut t, "encoder.3", &e.l3);
        let d = &self.decoder;
        push_dense(&mut t, "decoder.0", &d.l0);
        push_dense(&mut t, "decoder.1", &d.l1);
        push_dense(&mut t, "decoder.2", &d.l2);
        push_dense(&mut t, "decoder.3", &d.l3);
        match &self.dynamics {
            Dynamics::NonLinear(nl) => {
                push_dense(&mut t, "dynamics_nl.hidden", &nl.hidden);
                push_dense(&mut t, "dynamics_nl.out", &nl.out);
            }
            Dynamics::LocallyLinear(ll) => {
                push_dense(&mut t, "dynamics_ll.0", &ll.l0);
                push_dense(&mut t, "dynamics_ll.1", &ll.l1);
                push_dense(&mut t, "dynamics_ll.2", &ll.l2);
                push_dense(&mut t, "dynamics_ll.out", &ll.out);
            }
        }
        if let Some(p) = &self.places {
            let shape = |k: usize| {
                if k == 0 {
                    vec![p.nu, p.nv]
                } else {
                    vec![p.nu, p.nv, k]
                }
            };
            let flat = |rows: &[[f64; 3]]| rows.iter().flatten().copied().collect::<Vec<_>>();
            for (name, shape, values) in [
                ("place.latent", shape(3), flat(&p.latent)),
                ("place.slope", shape(3), flat(&p.slope)),
                ("place.pressure", shape(3), flat(&p.pressure)),
                (
                    "place.supported",
                    shape(0),
                    p.supported
                        .iter()
                        .map(|s| f64::from(u8::from(*s)))
                        .collect(),
                ),
            ] {
                t.push(Tensor {
                    name: name.to_owned(),
                    shape,
                    values,
                });
            }
        }
        t.sort_by(|a, b| a.name.cmp(&b.name));
        t
    }

    fn metadata(&self) -> Vec<(&'static str, String)> {
        let m = &self.meta;
        let triple = |v: &[f64; 3]| format!("{},{},{}", v[0], v[1], v[2]);
        let mut out = vec![
            ("beta", m.beta.to_string()),
            ("contact_threshold", m.contact_threshold.to_string()),
            ("description", m.description.clone()),
            ("dynamics", self.dynamics.kind().as_str().to_owned()),
            ("format", FORMAT.to_owned()),
            ("format_version", FORMAT_VERSION.to_string()),
            ("inverse_dynamics", m.inverse_dynamics.as_str().to_owned()),
            ("latent_max", triple(&m.latent_max)),
            ("latent_min", triple(&m.latent_min)),
            ("ng_alpha", m.ng_alpha.to_string()),
            ("sample_rate_hz", m.sample_rate_hz.to_string()),
            ("step_samples", m.step_samples.to_string()),
        ];
        if let Some(servo) = &m.servo {
            let scale: Vec<String> = servo.action_scale.iter().map(f64::to_string).collect();
            out.push(("servo.action_scale", scale.join(",")));
            out.push(("servo.source", servo.source.clone()));
        }
        if let Some(v) = &m.validation {
            out.push(("validation.agreement", v.agreement.to_string()));
            out.push(("validation.source", v.source.clone()));
        }
        if let Some(p) = &self.places {
            out.push(("place.sensor", p.sensor.clone()));
            out.push(("place.u", format!("{},{}", p.u[0], p.u[1])));
            out.push(("place.v", format!("{},{}", p.v[0], p.v[1])));
            out.push(("place.pressure_ref", p.pressure_ref.to_string()));
            out.push(("place.source", p.source.clone()));
        }
        out.sort_by(|a, b| a.0.cmp(b.0));
        out
    }

    fn hash_of(tensors: &[Tensor], meta: &[(&'static str, String)]) -> [u8; 32] {
        let mut h = Sha256::new();
        for t in tensors {
            h.update(t.name.as_bytes());
            h.update([0u8]);
            h.update((t.shape.len() as u32).to_le_bytes());
            for d in &t.shape {
                h.update((*d as u64).to_le_bytes());
            }
            for v in &t.values {
                h.update(v.to_le_bytes());
            }
        }
        for (k, v) in meta {
            h.update(k.as_bytes());
            h.update([0u8]);
            h.update(v.as_bytes());
            h.update([0u8]);
        }
        h.finalize().into()
    }

    /// SHA-256 of the model's canonical form: every tensor (sorted by name: name, shape, `f64`
    /// little-endian values) and every metadata entry but the hash itself. Two models with equal
    /// hashes compute the same servo outputs.
    pub fn content_hash(&self) -> [u8; 32] {
        Self::hash_of(&self.tensors(), &self.metadata())
    }

    /// The content hash as lowercase hex.
    pub fn content_hash_hex(&self) -> String {
        hex::encode(self.content_hash())
    }

    /// Check the metadata and weights for what the servo relies on.
    pub fn validate(&self) -> Result<(), ModelError> {
        let m = &self.meta;
        let kind = self.dynamics.kind();
        if m.inverse_dynamics.dynamics() != kind {
            return Err(bad(
                "inverse_dynamics",
                m.inverse_dynamics,
                format!("a method for {kind} dynamics ({})", kind.method_names()),
            ));
        }
        if !(m.sample_rate_hz.is_finite() && m.sample_rate_hz > 0.0) {
            return Err(bad(
                "sample_rate_hz",
                m.sample_rate_hz,
                "a positive number of Hz",
            ));
        }
        if m.step_samples == 0 || m.step_samples > MAX_STEP_SAMPLES {
            return Err(bad(
                "step_samples",
                m.step_samples,
                format!("1..={MAX_STEP_SAMPLES}"),
            ));
        }
        if !(m.beta.is_finite() && m.beta >= 0.0) {
            return Err(bad("beta", m.beta, "a finite number >= 0"));
        }
        if !(m.ng_alpha.is_finite() && m.ng_alpha > 0.0) {
            return Err(bad("ng_alpha", m.ng_alpha, "a finite number > 0"));
        }
        if !m.contact_threshold.is_finite() {
            return Err(bad(
                "contact_threshold",
                m.contact_threshold,
                "a finite pressure in counts",
            ));
        }
        for i in 0..LATENT_DIM {
            let (lo, hi) = (m.latent_min[i], m.latent_max[i]);
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return Err(bad(
                    "latent_min",
                    format!("axis {i}: min {lo}, max {hi}"),
                    "finite bounds with min <= max on every axis",
                ));
            }
        }
        for t in self.tensors() {
            if let Some((index, value)) = t.values.iter().enumerate().find(|(_, v)| !v.is_finite())
            {
                return Err(ModelError::NonFinite {
                    name: t.name,
                    index,
                    value: *value,
                });
            }
        }
        if let Some((i, s)) = self
            .input_norm
            .scale
            .iter()
            .enumerate()
            .find(|(_, s)| **s <= 0.0)
        {
            return Err(ModelError::BadMeta {
                key: "input_norm.scale",
                value: format!("element {i} = {s}"),
                expected: "every element > 0".into(),
            });
        }
        if let Some(p) = &self.places {
            p.validate()
                .map_err(|e| bad("place", e, "a place map the trainer wrote"))?;
        }
        Ok(())
    }

    /// Serialise to safetensors bytes (validated first, hash included).
    pub fn to_safetensors(&self) -> Result<Vec<u8>, ModelError> {
        self.validate()?;
        let tensors = self.tensors();
        let meta = self.metadata();
        let hash = hex::encode(Self::hash_of(&tensors, &meta));
        // Collected into whichever map type this build of `safetensors` takes (it differs
        // between its `std` and `alloc` features).
        let info = meta
            .into_iter()
            .map(|(k, v)| (k.to_owned(), v))
            .chain([("content_hash".to_owned(), hash)])
            .collect();
        let bytes: Vec<Vec<u8>> = tensors
            .iter()
            .map(|t| t.values.iter().flat_map(|v| v.to_le_bytes()).collect())
            .collect();
        let views = tensors
            .iter()
            .zip(&bytes)
            .map(|(t, b)| {
                TensorView::new(Dtype::F64, t.shape.clone(), b)
                    .map(|v| (t.name.clone(), v))
                    .map_err(|e| ModelError::Format(e.to_string()))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let bytes = safetensors::serialize(views, Some(info))
            .map_err(|e| ModelError::Format(e.to_string()))?;
        canonical_header(bytes)
    }

    /// Parse and check a model from safetensors bytes.
    #[allow(
        clippy::too_many_lines,
        reason = "one block per metadata key and per network, in the order of the file format (model.rs's doc), each with its own error."
    )]
    pub fn from_safetensors(bytes: &[u8]) -> Result<Self, ModelError> {
        let st = SafeTensors::deserialize(bytes).map_err(|e| ModelError::Format(e.to_string()))?;
        let (_, header) =
            SafeTensors::read_metadata(bytes).map_err(|e| ModelError::Format(e.to_string()))?;
        let info: BTreeMap<&str, &str> = header
            .metadata()
            .iter()
            .flatten()
            .map(|(k, v)| (k.as_str(), v.as_str()))
            .collect();
        let get = |key: &'static str, expected: &'static str| {
            info.get(key)
                .copied()
                .ok_or(ModelError::MissingMeta { key, expected })
        };
        let format = get("format", FORMAT)?;
        if format != FORMAT {
            return Err(bad("format", format, FORMAT));
        }
        let version = get("format_version", "1")?;
        if version != FORMAT_VERSION.to_string() {
            return Err(bad(
                "format_version",
                version,
                format!("{FORMAT_VERSION} (this build reads only that)"),
            ));
        }
        let kind_s = get("dynamics", "NL or LL")?;
        let kind = kind_s
            .parse::<DynamicsKind>()
            .map_err(|_| bad("dynamics", kind_s, "NL or LL"))?;
        let num = |key: &'static str, expected: &'static str| -> Result<f64, ModelError> {
            let v = get(key, expected)?;
            v.trim().parse::<f64>().map_err(|_| bad(key, v, expected))
        };
        let triple = |key: &'static str| -> Result<[f64; 3], ModelError> {
            let expected = "three comma-separated numbers";
            let v = get(key, expected)?;
            let parts: Vec<&str> = v.split(',').collect();
            if parts.len() != 3 {
                return Err(bad(key, v, expected));
            }
            let mut out = [0.0; 3];
            for (o, p) in out.iter_mut().zip(parts) {
                *o = p.trim().parse().map_err(|_| bad(key, v, expected))?;
            }
            Ok(out)
        };
        let method_s = get("inverse_dynamics", "NJ, LL or NG")?;
        let inverse_dynamics = method_s
            .parse::<Method>()
            .map_err(|_| bad("inverse_dynamics", method_s, "NJ, LL or NG"))?;
        let step_s = get("step_samples", "a whole number of samples")?;
        let step_samples = step_s
            .trim()
            .parse::<u32>()
            .map_err(|_| bad("step_samples", step_s, "a whole number of samples"))?;
        let meta = ModelMeta {
            inverse_dynamics,
            sample_rate_hz: num("sample_rate_hz", "a number of Hz")?,
            step_samples,
            beta: num("beta", "a number >= 0")?,
            ng_alpha: num("ng_alpha", "a number > 0")?,
            contact_threshold: num("contact_threshold", "a pressure in counts")?,
            latent_min: triple("latent_min")?,
            latent_max: triple("latent_max")?,
            description: info
                .get("description")
                .map(|d| (*d).to_owned())
                .unwrap_or_default(),
            servo: match info.get("servo.action_scale") {
                None => None,
                Some(v) => {
                    let expected = "six comma-separated numbers, each > 0 and <= 1000";
                    let parts: Vec<f64> = v
                        .split(',')
                        .map(|p| p.trim().parse::<f64>())
                        .collect::<Result<_, _>>()
                        .map_err(|_| bad("servo.action_scale", v, expected))?;
                    let action_scale: [f64; 6] = parts
                        .try_into()
                        .map_err(|_| bad("servo.action_scale", v, expected))?;
                    if !action_scale
                        .iter()
                        .all(|x| x.is_finite() && *x > 0.0 && *x <= 1000.0)
                    {
                        return Err(bad("servo.action_scale", v, expected));
                    }
                    Some(ServoFromData {
                        action_scale,
                        source: info
                            .get("servo.source")
                            .map(|d| (*d).to_owned())
                            .unwrap_or_default(),
                    })
                }
            },
            validation: match info.get("validation.agreement") {
                None => None,
                Some(v) => {
                    let expected = "a number from -1 to 1";
                    let agreement: f64 = v
                        .trim()
                        .parse()
                        .map_err(|_| bad("validation.agreement", v, expected))?;
                    if !(-1.0..=1.0).contains(&agreement) {
                        return Err(bad("validation.agreement", v, expected));
                    }
                    Some(Validation {
                        agreement,
                        source: info
                            .get("validation.source")
                            .map(|d| (*d).to_owned())
                            .unwrap_or_default(),
                    })
                }
            },
        };

        let mut reader = TensorReader {
            st: &st,
            used: Vec::new(),
        };
        let input_norm = InputNormalization {
            mean: reader.vector("input_norm.mean")?,
            scale: reader.vector("input_norm.scale")?,
        };
        let encoder = Encoder {
            l0: reader.dense("encoder.0")?,
            l1: reader.dense("encoder.1")?,
            l2: reader.dense("encoder.2")?,
            l3: reader.dense("encoder.3")?,
        };
        let decoder = Decoder {
            l0: reader.dense("decoder.0")?,
            l1: reader.dense("decoder.1")?,
            l2: reader.dense("decoder.2")?,
            l3: reader.dense("decoder.3")?,
        };
        let dynamics = match kind {
            DynamicsKind::NonLinear => Dynamics::NonLinear(NonLinearDynamics {
                hidden: reader.dense("dynamics_nl.hidden")?,
                out: reader.dense("dynamics_nl.out")?,
            }),
            DynamicsKind::LocallyLinear => Dynamics::LocallyLinear(LocallyLinearDynamics {
                l0: reader.dense("dynamics_ll.0")?,
                l1: reader.dense("dynamics_ll.1")?,
                l2: reader.dense("dynamics_ll.2")?,
                out: reader.dense("dynamics_ll.out")?,
            }),
        };
        let places = read_places(&info, &mut reader)?;
        let mut names = st.names();
        names.sort();
        if let Some(extra) = names.iter().find(|n| !reader.used.iter().any(|u| u == *n)) {
            return Err(ModelError::UnexpectedTensor {
                name: (*extra).to_owned(),
                kind,
            });
        }
        let model = Model {
            meta,
            input_norm,
            encoder,
            decoder,
            dynamics,
            places,
        };
        model.validate()?;
        let stored = get("content_hash", "64 hex digits")?;
        let computed = model.content_hash_hex();
        if stored != computed {
            return Err(ModelError::HashMismatch {
                stored: stored.to_owned(),
                computed,
            });
        }
        Ok(model)
    }
}

/// The place map of a file whose metadata has `place.u` (tensors `place.*`), else `None`.
fn read_places(
    info: &BTreeMap<&str, &str>,
    reader: &mut TensorReader<'_, '_>,
) -> Result<Option<PlaceMap>, ModelError> {
    let Some(u) = info.get("place.u") else {
        return Ok(None);
    };
    let pair = |key: &'static str, v: &str| -> Result<[f64; 2], ModelError> {
        let expected = "two comma-separated numbers, lowest first";
        let parts: Vec<f64> = v
            .split(',')
            .map(|p| p.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| bad(key, v, expected))?;
        parts.try_into().map_err(|_| bad(key, v, expected))
    };
    let get = |key: &'static str, expected: &'static str| {
        info.get(key)
            .copied()
            .ok_or(ModelError::MissingMeta { key, expected })
    };
    let u = pair("place.u", u)?;
    let v = pair(
        "place.v",
        get("place.v", "two comma-separated numbers (rad)")?,
    )?;
    let p_ref = get("place.pressure_ref", "a pressure in counts")?;
    let pressure_ref = p_ref
        .trim()
        .parse::<f64>()
        .map_err(|_| bad("place.pressure_ref", p_ref, "a pressure in counts"))?;
    let [nu, nv] = grid_shape(reader)?;
    let mut rows = |name: &str| -> Result<Vec<[f64; 3]>, ModelError> {
        Ok(reader
            .values(name, &[nu, nv, 3])?
            .chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect())
    };
    let latent = rows("place.latent")?;
    let slope = rows("place.slope")?;
    let pressure = rows("place.pressure")?;
    let supported = reader
        .values("place.supported", &[nu, nv])?
        .iter()
        .map(|s| *s != 0.0)
        .collect();
    Ok(Some(PlaceMap {
        sensor: info
            .get("place.sensor")
            .map(|s| (*s).to_owned())
            .unwrap_or_default(),
        u,
        v,
        nu,
        nv,
        pressure_ref,
        latent,
        slope,
        pressure,
        supported,
        source: info
            .get("place.source")
            .map(|s| (*s).to_owned())
            .unwrap_or_default(),
    }))
}

/// The `[nu, nv]` of a file's place map, from `place.supported`'s shape.
fn grid_shape(reader: &TensorReader<'_, '_>) -> Result<[usize; 2], ModelError> {
    use crate::place::MAX_NODES;
    let wrong = |found: Vec<usize>| ModelError::Shape {
        name: "place.supported".into(),
        expected: vec![MAX_NODES, MAX_NODES],
        found,
    };
    let shape = reader
        .st
        .tensor("place.supported")
        .map(|t| t.shape().to_vec())
        .map_err(|_| ModelError::MissingTensor {
            name: "place.supported".into(),
            expected: vec![MAX_NODES, MAX_NODES],
        })?;
    match shape[..] {
        [nu, nv] if (2..=MAX_NODES).contains(&nu) && (2..=MAX_NODES).contains(&nv) => Ok([nu, nv]),
        _ => Err(wrong(shape)),
    }
}

struct TensorReader<'a, 'data> {
    st: &'a SafeTensors<'data>,
    used: Vec<String>,
}

impl TensorReader<'_, '_> {
    fn values(&mut self, name: &str, expected: &[usize]) -> Result<Vec<f64>, ModelError> {
        self.used.push(name.to_owned());
        let view = self
            .st
            .tensor(name)
            .map_err(|_| ModelError::MissingTensor {
                name: name.to_owned(),
                expected: expected.to_vec(),
            })?;
        if view.shape() != expected {
            return Err(ModelError::Shape {
                name: name.to_owned(),
                expected: expected.to_vec(),
                found: view.shape().to_vec(),
            });
        }
        let data = view.data();
        let values: Vec<f64> = match view.dtype() {
            Dtype::F64 => data
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
                .collect(),
            Dtype::F32 => data
                .chunks_exact(4)
                .map(|c| f64::from(f32::from_le_bytes([c[0], c[1], c[2], c[3]])))
                .collect(),
            other => {
                return Err(ModelError::Dtype {
                    name: name.to_owned(),
                    found: format!("{other:?}"),
                });
            }
        };
        if let Some((index, value)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(ModelError::NonFinite {
                name: name.to_owned(),
                index,
                value: *value,
            });
        }
        Ok(values)
    }

    fn vector<const N: usize>(&mut self, name: &str) -> Result<SVector<f64, N>, ModelError> {
        Ok(SVector::from_column_slice(&self.values(name, &[N])?))
    }

    fn dense<const I: usize, const O: usize>(
        &mut self,
        prefix: &str,
    ) -> Result<Dense<I, O>, ModelError> {
        let w = self.values(&format!("{prefix}.weight"), &[O, I])?;
        let b = self.values(&format!("{prefix}.bias"), &[O])?;
        Ok(Dense::from_row_major(&w, &b))
    }
}

/// Rewrite the JSON header of a safetensors file with its keys sorted.
///
/// `safetensors::serialize` takes the metadata as a hash map and writes it in the map's (random)
/// order, so two writes of one model would differ in bytes. A model file is committed and
/// compared by bytes, so the header is re-emitted through `serde_json`'s sorted map; the data
/// section, and so every offset in the header, is unchanged. The header stays padded with spaces
/// to a multiple of 8 bytes, as the format asks.
fn canonical_header(bytes: Vec<u8>) -> Result<Vec<u8>, ModelError> {
    let fail =
        |what: &str| ModelError::Format(format!("canonicalising the written header: {what}"));
    let n = bytes
        .get(..8)
        .and_then(|b| <[u8; 8]>::try_from(b).ok())
        .map(u64::from_le_bytes)
        .ok_or_else(|| fail("no length prefix"))? as usize;
    let header = bytes.get(8..8 + n).ok_or_else(|| fail("short header"))?;
    // Sorted maps at both levels, whatever features `serde_json` was built with.
    let mut top: BTreeMap<String, serde_json::Value> =
        serde_json::from_slice(header).map_err(|e| fail(&e.to_string()))?;
    let meta = match top.remove("__metadata__") {
        Some(m) => Some(
            serde_json::from_value::<BTreeMap<String, String>>(m)
                .map_err(|e| fail(&e.to_string()))?,
        ),
        None => None,
    };
    let mut json = b"{".to_vec();
    let mut first = true;
    let mut field = |json: &mut Vec<u8>, key: &str, value: Vec<u8>| -> Result<(), ModelError> {
        if !first {
            json.push(b',');
        }
        first = false;
        json.extend(serde_json::to_vec(key).map_err(|e| fail(&e.to_string()))?);
        json.push(b':');
        json.extend(value);
        Ok(())
    };
    if let Some(meta) = meta {
        let v = serde_json::to_vec(&meta).map_err(|e| fail(&e.to_string()))?;
        field(&mut json, "__metadata__", v)?;
    }
    for (k, v) in &top {
        let v = serde_json::to_vec(v).map_err(|e| fail(&e.to_string()))?;
        field(&mut json, k, v)?;
    }
    json.push(b'}');
    while !json.len().is_multiple_of(8) {
        json.push(b' ');
    }
    let mut out = Vec::with_capacity(8 + json.len() + bytes.len() - 8 - n);
    out.extend_from_slice(&(json.len() as u64).to_le_bytes());
    out.extend_from_slice(&json);
    out.extend_from_slice(&bytes[8 + n..]);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::random_model;

    fn both() -> [Model; 2] {
        [
            random_model(1, DynamicsKind::NonLinear),
            random_model(2, DynamicsKind::LocallyLinear),
        ]
    }

    #[test]
    fn a_model_written_and_read_back_is_identical() {
        for m in both() {
            let bytes = m.to_safetensors().expect("valid model");
            let back = Model::from_safetensors(&bytes).expect("reads back");
            assert_eq!(back, m);
            assert_eq!(back.content_hash(), m.content_hash());
            // And writing again gives the same bytes (the format is deterministic).
            assert!(
                back.to_safetensors().expect("valid") == bytes,
                "writing is not deterministic"
            );
        }
    }

    #[test]
    fn derived_servo_settings_round_trip_and_older_files_have_none() {
        let plain = random_model(3, DynamicsKind::NonLinear);
        assert_eq!(plain.meta.servo, None);
        let mut m = plain.clone();
        m.meta.servo = Some(ServoFromData {
            action_scale: [1.0, 0.1, 0.25, 1.0, 0.3, 0.125],
            source: "derived from 12 tuples".into(),
        });
        let bytes = m.to_safetensors().expect("valid model");
        let back = Model::from_safetensors(&bytes).expect("reads back");
        assert_eq!(back.meta.servo, m.meta.servo);
        // The settings are part of the content: another hash than the same weights without.
        assert_ne!(back.content_hash(), plain.content_hash());
        // Bad values are refused with the key.
        for bad in ["1,2,3", "1,2,3,4,5,nan", "1,2,3,4,5,0", "a,b,c,d,e,f"] {
            let edited = rewrite(&bytes, keep, |meta| {
                meta.insert("servo.action_scale".into(), bad.into());
            });
            let e = Model::from_safetensors(&edited).expect_err(bad);
            assert!(e.to_string().contains("servo.action_scale"), "{bad}: {e}");
        }
    }

    #[test]
    fn a_place_map_round_trips_and_bad_ones_are_refused() {
        let plain = random_model(4, DynamicsKind::NonLinear);
        let (nu, nv) = (3, 2);
        let mut m = plain.clone();
        m.places = Some(PlaceMap {
            sensor: "biotac".into(),
            u: [-0.017, 0.004],
            v: [-1.2, 1.2],
            nu,
            nv,
            pressure_ref: 120.0,
            latent: (0..nu * nv).map(|k| [k as f64, 0.5, -0.25]).collect(),
            slope: vec![[0.0, 0.0, 0.01]; nu * nv],
            pressure: vec![[40.0, 120.0, 260.0]; nu * nv],
            supported: vec![true, true, false, true, true, true],
            source: "fitted from 10 samples".into(),
        });
        let bytes = m.to_safetensors().expect("valid model");
        let back = Model::from_safetensors(&bytes).expect("reads back");
        assert_eq!(back.places, m.places);
        assert_ne!(back.content_hash(), plain.content_hash());
        // A missing table, a wrong shape, a bad range: errors naming them.
        let no_slope = rewrite(
            &bytes,
            |n, d, s, b| (n != "place.slope").then_some((d, s, b)),
            |_| {},
        );
        let e = Model::from_safetensors(&no_slope).expect_err("no slope");
        assert!(e.to_string().contains("place.slope"), "{e}");
        let edited = rewrite(&bytes, keep, |meta| {
            meta.insert("place.u".into(), "0.01,-0.01".into());
        });
        let e = Model::from_safetensors(&edited).expect_err("decreasing");
        assert!(e.to_string().contains("place"), "{e}");
    }

    #[test]
    fn truncated_files_are_errors_at_every_length() {
        let bytes = random_model(3, DynamicsKind::NonLinear)
            .to_safetensors()
            .expect("valid");
        for len in (0..bytes.len()).step_by(7).chain([bytes.len() - 1]) {
            let e = Model::from_safetensors(&bytes[..len]).expect_err("truncated");
            assert!(matches!(e, ModelError::Format(_)), "length {len}: {e}");
        }
    }

    /// Rewrite a file with one tensor replaced (or removed) and the metadata changed, keeping
    /// everything else as written.
    fn rewrite(
        bytes: &[u8],
        edit_tensor: impl Fn(&str, Dtype, Vec<usize>, Vec<u8>) -> Option<(Dtype, Vec<usize>, Vec<u8>)>,
        edit_meta: impl Fn(&mut BTreeMap<String, String>),
    ) -> Vec<u8> {
        let st = SafeTensors::deserialize(bytes).expect("valid input");
        let (_, header) = SafeTensors::read_metadata(bytes).expect("valid");
        let mut meta: BTreeMap<String, String> = header
            .metadata()
            .iter()
            .flatten()
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        edit_meta(&mut meta);
        let kept: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = st
            .tensors()
            .into_iter()
            .filter_map(|(name, v)| {
                edit_tensor(&name, v.dtype(), v.shape().to_vec(), v.data().to_vec())
                    .map(|(d, s, b)| (name, d, s, b))
            })
            .collect();
        let views: Vec<(String, TensorView<'_>)> = kept
            .iter()
            .map(|(n, d, s, b)| {
                (
                    n.clone(),
                    TensorView::new(*d, s.clone(), b).expect("consistent"),
                )
            })
            .collect();
        safetensors::serialize(views, Some(meta.into_iter().collect())).expect("serialises")
    }

    fn keep(_: &str, d: Dtype, s: Vec<usize>, b: Vec<u8>) -> Option<(Dtype, Vec<usize>, Vec<u8>)> {
        Some((d, s, b))
    }

    #[test]
    fn each_corruption_is_a_clear_error() {
        let good = random_model(4, DynamicsKind::NonLinear)
            .to_safetensors()
            .expect("valid");

        let missing = rewrite(
            &good,
            |n, d, s, b| (n != "encoder.2.weight").then_some((d, s, b)),
            |_| {},
        );
        let e = Model::from_safetensors(&missing).expect_err("missing");
        assert_eq!(
            e,
            ModelError::MissingTensor {
                name: "encoder.2.weight".into(),
                expected: vec![6, 12]
            }
        );
        assert!(e.to_string().contains("encoder.2.weight"));

        let shaped = rewrite(
            &good,
            |n, d, s, b| {
                if n == "decoder.1.weight" {
                    // same bytes, transposed shape
                    Some((d, vec![s[1], s[0]], b))
                } else {
                    Some((d, s, b))
                }
            },
            |_| {},
        );
        let e = Model::from_safetensors(&shaped).expect_err("shape");
        assert!(
            matches!(&e, ModelError::Shape { name, expected, found }
            if name == "decoder.1.weight" && expected == &vec![12, 6] && found == &vec![6, 12]),
            "{e}"
        );

        let nan = rewrite(
            &good,
            |n, d, s, mut b| {
                if n == "dynamics_nl.out.bias" {
                    b[8..16].copy_from_slice(&f64::NAN.to_le_bytes());
                }
                Some((d, s, b))
            },
            |_| {},
        );
        let e = Model::from_safetensors(&nan).expect_err("nan");
        assert!(
            matches!(&e, ModelError::NonFinite { name, index: 1, .. } if name == "dynamics_nl.out.bias"),
            "{e}"
        );

        let dtype = rewrite(
            &good,
            |n, d, s, b| {
                if n == "encoder.0.bias" {
                    Some((Dtype::I64, s, b))
                } else {
                    Some((d, s, b))
                }
            },
            |_| {},
        );
        assert!(matches!(
            Model::from_safetensors(&dtype),
            Err(ModelError::Dtype { .. })
        ));

        let extra = rewrite(&good, keep, |_| {});
        let extra = {
            // add a tensor the format does not have
            let st = SafeTensors::deserialize(&extra).expect("valid");
            let (_, h) = SafeTensors::read_metadata(&extra).expect("valid");
            let mut v: Vec<(String, TensorView<'_>)> = st.tensors();
            let one = 1.0f64.to_le_bytes();
            v.push((
                "dynamics_ll.0.weight".into(),
                TensorView::new(Dtype::F64, vec![1], &one).expect("ok"),
            ));
            safetensors::serialize(v, h.metadata().clone()).expect("ok")
        };
        assert!(matches!(
            Model::from_safetensors(&extra),
            Err(ModelError::UnexpectedTensor { .. })
        ));

        for (key, value) in [
            ("format", "something-else"),
            ("format_version", "2"),
            ("dynamics", "XL"),
            ("inverse_dynamics", "LL"), // LL method on an NL model
            ("step_samples", "0"),
            ("step_samples", "thirty-one"),
            ("beta", "-1"),
            ("beta", "NaN"),
            ("latent_min", "1,2"),
            ("latent_min", "5,5,5"), // above latent_max
            ("sample_rate_hz", "0"),
        ] {
            let f = rewrite(&good, keep, |m| {
                m.insert(key.into(), value.into());
            });
            let e = Model::from_safetensors(&f).expect_err(key);
            let text = e.to_string();
            assert!(
                text.contains(key) || matches!(e, ModelError::BadMeta { .. }),
                "{key}={value}: {text}"
            );
        }
        for key in ["dynamics", "beta", "content_hash", "latent_max"] {
            let f = rewrite(&good, keep, |m| {
                m.remove(key);
            });
            let e = Model::from_safetensors(&f).expect_err(key);
            assert!(
                matches!(e, ModelError::MissingMeta { key: k, .. } if k == key),
                "{key}: {e}"
            );
        }

        // An edited weight with the old hash is caught by the hash.
        let edited = rewrite(
            &good,
            |n, d, s, mut b| {
                if n == "encoder.1.bias" {
                    b[0] ^= 1;
                }
                Some((d, s, b))
            },
            |_| {},
        );
        assert!(matches!(
            Model::from_safetensors(&edited),
            Err(ModelError::HashMismatch { .. })
        ));

        // Not safetensors at all.
        assert!(matches!(
            Model::from_safetensors(b"hello world, not a model"),
            Err(ModelError::Format(_))
        ));
        assert!(matches!(
            Model::from_safetensors(&[0xff; 64]),
            Err(ModelError::Format(_))
        ));
    }

    #[test]
    fn f32_files_are_accepted() {
        let m = random_model(5, DynamicsKind::LocallyLinear);
        let good = m.to_safetensors().expect("valid");
        // Convert every tensor to F32, then fix the hash to the F32 values.
        let f32_file = rewrite(
            &good,
            |_, _, s, b| {
                let v: Vec<u8> = b
                    .chunks_exact(8)
                    .flat_map(|c| {
                        (f64::from_le_bytes(c.try_into().expect("8 bytes")) as f32).to_le_bytes()
                    })
                    .collect();
                Some((Dtype::F32, s, v))
            },
            |_| {},
        );
        let e = Model::from_safetensors(&f32_file).expect_err("hash is of f64 values");
        let ModelError::HashMismatch { computed, .. } = e else {
            panic!("expected a hash mismatch, got {e}")
        };
        let fixed = rewrite(&f32_file, keep, |meta| {
            meta.insert("content_hash".into(), computed.clone());
        });
        let back = Model::from_safetensors(&fixed).expect("f32 reads");
        assert!((back.encoder.l0.weight - m.encoder.l0.weight).amax() < 1e-6);
    }

    #[test]
    fn validation_refuses_bad_models() {
        let mut m = random_model(6, DynamicsKind::NonLinear);
        m.encoder.l2.bias[3] = f64::INFINITY;
        assert!(
            matches!(m.validate(), Err(ModelError::NonFinite { ref name, index: 3, .. }) if name == "encoder.2.bias")
        );
        assert!(m.to_safetensors().is_err());
        let mut m = random_model(6, DynamicsKind::NonLinear);
        m.input_norm.scale[0] = 0.0;
        assert!(m.validate().is_err());
    }
}
