//! The paper's networks as flat parameter vectors, with a forward pass that records what its
//! backward pass needs (a [`Tape`]) and that backward pass written out by hand: hidden layers
//! `tanh(BN(W x + b))`, a linear output, the batch normalisation in training mode (batch mean
//! and biased variance, gradients through both) or eval mode (running statistics), exactly as
//! [`crate::nets`] defines them for candle.

use super::kernels::{Real, dense_backward, dense_forward, dot, sum};

/// One layer's place in its network's vectors.
#[derive(Debug, Clone)]
pub struct Layer {
    /// Its name as in the model file (`encoder.0`).
    pub name: String,
    /// Inputs.
    pub input: usize,
    /// Outputs.
    pub output: usize,
    /// A hidden layer (batch normalisation and `tanh`); otherwise the linear output.
    pub hidden: bool,
    /// Offsets of `weight` `(output, input)`, `bias`, and (hidden) `bn.gamma`, `bn.beta` in
    /// the parameters.
    pub w: usize,
    /// See `w`.
    pub b: usize,
    /// See `w`.
    pub gamma: usize,
    /// See `w`.
    pub beta: usize,
    /// Offset of the running mean (then the running variance) in the statistics.
    pub stats: usize,
}

/// A network: its layers, parameters, their gradients and the running statistics.
#[derive(Debug, Clone)]
pub struct Net<T> {
    /// Layers in order.
    pub layers: Vec<Layer>,
    /// Every trainable value.
    pub params: Vec<T>,
    /// The gradient of the step's loss with respect to each of `params`.
    pub grads: Vec<T>,
    /// Running means and variances of the hidden layers.
    pub stats: Vec<T>,
    eps: T,
    momentum: T,
}

/// A tensor of a network, for copying to and from candle's variables.
#[derive(Debug, Clone)]
pub struct Segment {
    /// Its name (`encoder.0.weight`, `encoder.0.bn.running_mean`).
    pub name: String,
    /// Where it starts.
    pub offset: usize,
    /// Its shape.
    pub shape: Vec<usize>,
}

impl Segment {
    /// Its number of values.
    pub fn size(&self) -> usize {
        self.shape.iter().product()
    }
}

/// Whether a forward pass normalises with the batch's statistics (and updates the running
/// ones) or with the running statistics.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Batch statistics; the running ones are updated.
    Train,
    /// Running statistics.
    Eval,
}

impl<T: Real> Net<T> {
    /// A network of `dims.len() - 1` layers named `names`, all hidden but the last; parameters
    /// zero (copy them in with [`Self::params`]), running means 0 and variances 1.
    pub fn new(prefix: &str, names: &[&str], dims: &[usize], eps: f64, momentum: f64) -> Self {
        let mut layers = Vec::with_capacity(names.len());
        let (mut p, mut s) = (0, 0);
        for (l, name) in names.iter().enumerate() {
            let (input, output) = (dims[l], dims[l + 1]);
            let hidden = l + 1 < names.len();
            let w = p;
            let b = w + input * output;
            let gamma = b + output;
            let beta = gamma + output;
            p = if hidden { beta + output } else { gamma };
            layers.push(Layer {
                name: format!("{prefix}.{name}"),
                input,
                output,
                hidden,
                w,
                b,
                gamma,
                beta,
                stats: s,
            });
            if hidden {
                s += 2 * output;
            }
        }
        let mut stats = vec![T::ZERO; s];
        for layer in layers.iter().filter(|l| l.hidden) {
            stats[layer.stats + layer.output..layer.stats + 2 * layer.output].fill(T::ONE);
        }
        Self {
            layers,
            params: vec![T::ZERO; p],
            grads: vec![T::ZERO; p],
            stats,
            eps: T::of(eps),
            momentum: T::of(momentum),
        }
    }

    /// The trainable tensors, named as in candle's `VarMap`.
    pub fn param_segments(&self) -> Vec<Segment> {
        let mut out = Vec::new();
        for l in &self.layers {
            let seg = |suffix: &str, offset: usize, shape: Vec<usize>| Segment {
                name: format!("{}.{suffix}", l.name),
                offset,
                shape,
            };
            out.push(seg("weight", l.w, vec![l.output, l.input]));
            out.push(seg("bias", l.b, vec![l.output]));
            if l.hidden {
                out.push(seg("bn.gamma", l.gamma, vec![l.output]));
                out.push(seg("bn.beta", l.beta, vec![l.output]));
            }
        }
        out
    }

    /// The running statistics, named as the networks' `buffers()`.
    pub fn stat_segments(&self) -> Vec<Segment> {
        let mut out = Vec::new();
        for l in self.layers.iter().filter(|l| l.hidden) {
            for (k, what) in ["running_mean", "running_var"].into_iter().enumerate() {
                out.push(Segment {
                    name: format!("{}.bn.{what}", l.name),
                    offset: l.stats + k * l.output,
                    shape: vec![l.output],
                });
            }
        }
        out
    }

    /// Inputs of the first layer.
    pub fn input(&self) -> usize {
        self.layers[0].input
    }

    /// Outputs of the last layer.
    pub fn output(&self) -> usize {
        self.layers[self.layers.len() - 1].output
    }

    /// The forward pass of `x` `(input, n)` (feature-major), recorded in `tape`; the output is
    /// [`Tape::output`]. In [`Mode::Train`] `n` must be at least 2.
    pub fn forward(&mut self, x: &[T], n: usize, tape: &mut Tape<T>, mode: Mode) {
        tape.n = n;
        let nf = T::of(n as f64);
        let unbiased = T::of(n as f64 / (n as f64 - 1.0).max(1.0));
        for (l, layer) in self.layers.iter().enumerate() {
            let (before, rest) = tape.out.split_at_mut(l);
            let input: &[T] = if l == 0 { x } else { &before[l - 1] };
            let out = &mut rest[0];
            let p = &self.params;
            let (i, o) = (layer.input, layer.output);
            dense_forward(
                &p[layer.w..layer.w + i * o],
                &p[layer.b..layer.b + o],
                input,
                out,
                i,
                o,
                n,
            );
            if !layer.hidden {
                continue;
            }
            let centred = &mut tape.centred[l];
            for f in 0..o {
                let u = &mut out[f * n..(f + 1) * n];
                let c = &mut centred[f * n..(f + 1) * n];
                let gamma = p[layer.gamma + f];
                let beta = p[layer.beta + f];
                let var = match mode {
                    Mode::Train => {
                        let mean = sum(u) / nf;
                        for (c, &u) in c.iter_mut().zip(u.iter()) {
                            *c = u - mean;
                        }
                        let var = dot(c, c) / nf;
                        let m = self.momentum;
                        let rm = &mut self.stats[layer.stats + f];
                        *rm = *rm * (T::ONE - m) + mean * m;
                        let rv = &mut self.stats[layer.stats + o + f];
                        *rv = *rv * (T::ONE - m) + var * (m * unbiased);
                        var
                    }
                    Mode::Eval => {
                        let mean = self.stats[layer.stats + f];
                        for (c, &u) in c.iter_mut().zip(u.iter()) {
                            *c = u - mean;
                        }
                        self.stats[layer.stats + o + f]
                    }
                };
                let inv = T::ONE / (var + self.eps).sqrt();
                let s = inv * gamma;
                tape.inv[l][f] = inv;
                tape.scale[l][f] = s;
                for (u, &c) in u.iter_mut().zip(c.iter()) {
                    *u = (c * s + beta).tanh();
                }
            }
        }
    }

    /// The backward pass of the last [`Self::forward`] recorded in `tape` (on input `x`), from
    /// the gradient of the loss with respect to the output, `d_out` `(output, n)` (overwritten).
    /// Adds the parameters' gradients to [`Self::grads`]; writes the input's gradient into
    /// `d_input` if given. `extra` adds gradients that reach the first layer other than
    /// through its output (the Jacobian of `L_ID`).
    pub fn backward(
        &mut self,
        x: &[T],
        tape: &mut Tape<T>,
        d_out: &[T],
        d_input: Option<&mut [T]>,
        extra: Option<FirstLayerExtra<'_, T>>,
    ) {
        let n = tape.n;
        let nf = T::of(n as f64);
        let last = self.layers.len() - 1;
        tape.grad[last][..self.output() * n].copy_from_slice(&d_out[..self.output() * n]);
        let mut d_input = d_input;
        for l in (0..=last).rev() {
            let layer = &self.layers[l];
            let (i, o) = (layer.input, layer.output);
            let (gbefore, grest) = tape.grad.split_at_mut(l);
            let dy = &mut grest[0];
            if layer.hidden {
                let t = &tape.out[l];
                let c = &tape.centred[l];
                for f in 0..o {
                    let dyf = &mut dy[f * n..(f + 1) * n];
                    let tf = &t[f * n..(f + 1) * n];
                    let cf = &c[f * n..(f + 1) * n];
                    if l == 0
                        && let Some(e) = &extra
                    {
                        for (d, &x) in dyf.iter_mut().zip(&e.d_out[f * n..(f + 1) * n]) {
                            *d += x;
                        }
                    }
                    // Through tanh: d(BN output).
                    for (d, &t) in dyf.iter_mut().zip(tf) {
                        *d *= T::ONE - t * t;
                    }
                    let inv = tape.inv[l][f];
                    let s = tape.scale[l][f];
                    let mut ds = dot(dyf, cf);
                    if l == 0
                        && let Some(e) = &extra
                    {
                        ds += e.d_scale[f];
                    }
                    self.grads[layer.beta + f] += sum(dyf);
                    self.grads[layer.gamma + f] += ds * inv;
                    // s = gamma (var + eps)^(-1/2): d var = -ds gamma inv^3 / 2 = -ds s inv^2 / 2.
                    let dvar = -(ds * s * inv * inv) / T::of(2.0);
                    let k = dvar * T::of(2.0) / nf;
                    for (d, &c) in dyf.iter_mut().zip(cf) {
                        *d = *d * s + k * c;
                    }
                    let mean = sum(dyf) / nf;
                    for d in dyf.iter_mut() {
                        *d -= mean;
                    }
                }
            }
            let input: &[T] = if l == 0 { x } else { &tape.out[l - 1] };
            let dx: Option<&mut [T]> = if l > 0 {
                Some(&mut gbefore[l - 1][..])
            } else {
                d_input.take()
            };
            let (p, g) = (&self.params, &mut self.grads);
            let (dw, db) = g.split_at_mut(layer.b);
            dense_backward(
                &p[layer.w..layer.w + i * o],
                input,
                dy,
                &mut dw[layer.w..layer.w + i * o],
                &mut db[..o],
                dx,
                (i, o, n),
            );
        }
    }
}

/// Gradients reaching a network's first (hidden) layer other than through its output value:
/// through its `tanh` output (`d_out` `(output, n)`, added to the upstream gradient) and its
/// batch-normalisation factor `gamma / sqrt(var + eps)` (`d_scale`, one per output).
#[derive(Debug, Clone, Copy)]
pub struct FirstLayerExtra<'a, T> {
    /// See the type.
    pub d_out: &'a [T],
    /// See the type.
    pub d_scale: &'a [T],
}

/// What a forward pass keeps for its backward pass, sized for batches up to `capacity`.
#[derive(Debug, Clone)]
pub struct Tape<T> {
    n: usize,
    /// Each layer's output (after `tanh` for hidden layers), `(output, n)`.
    out: Vec<Vec<T>>,
    /// Each hidden layer's affine output minus its mean.
    centred: Vec<Vec<T>>,
    /// Each hidden layer's `1 / sqrt(var + eps)`.
    inv: Vec<Vec<T>>,
    /// Each hidden layer's `gamma / sqrt(var + eps)`.
    scale: Vec<Vec<T>>,
    /// The backward pass's gradient with respect to each layer's output.
    grad: Vec<Vec<T>>,
}

impl<T: Real> Tape<T> {
    /// Buffers for `net` and batches up to `capacity`.
    pub fn new(net: &Net<T>, capacity: usize) -> Self {
        let per = |f: &dyn Fn(&Layer) -> usize| -> Vec<Vec<T>> {
            net.layers.iter().map(|l| vec![T::ZERO; f(l)]).collect()
        };
        Self {
            n: 0,
            out: per(&|l| l.output * capacity),
            centred: per(&|l| if l.hidden { l.output * capacity } else { 0 }),
            inv: per(&|l| l.output),
            scale: per(&|l| l.output),
            grad: per(&|l| l.output * capacity),
        }
    }

    /// The network's output of the last forward pass, `(output, n)`.
    pub fn output(&self) -> &[T] {
        self.layer_output(self.out.len() - 1)
    }

    /// Layer `l`'s output, `(output, n)`.
    pub fn layer_output(&self, l: usize) -> &[T] {
        &self.out[l][..self.n * self.width(l)]
    }

    /// Layer `l`'s batch-normalisation factor.
    pub fn layer_scale(&self, l: usize) -> &[T] {
        &self.scale[l]
    }

    fn width(&self, l: usize) -> usize {
        self.inv[l].len()
    }
}
