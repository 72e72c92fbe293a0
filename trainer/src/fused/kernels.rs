//! The arithmetic of the fused step: a float type, and dense-layer kernels on feature-major
//! buffers (feature `f` of sample `j` at `f * n + j`, so every loop runs along the batch).
//!
//! Hand-written rather than a matrix crate's `gemm`: the layers are 3 to 30 wide, where a
//! general matrix multiply's packing and dispatch cost more than the products themselves (the
//! reason candle's step is slow, issue 18); along the batch (128 to 384 samples) the loops
//! below are plain `axpy`s and dot products that the compiler vectorises.

use std::ops::{Add, AddAssign, Div, Mul, MulAssign, Neg, Sub, SubAssign};

/// The training precision: `f32` or `f64`.
pub trait Real:
    Copy
    + Default
    + PartialOrd
    + Send
    + Sync
    + std::fmt::Debug
    + 'static
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
{
    /// 0.
    const ZERO: Self;
    /// 1.
    const ONE: Self;
    /// `v` rounded to this type.
    fn of(v: f64) -> Self;
    /// As `f64`.
    fn f64(self) -> f64;
    /// Square root.
    fn sqrt(self) -> Self;
    /// `tanh`, as the candle path computes it ([`crate::nets::FastTanh`]).
    fn tanh(self) -> Self;
}

impl Real for f32 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    #[inline]
    #[allow(
        clippy::cast_possible_truncation,
        reason = "f32 training rounds by design"
    )]
    fn of(v: f64) -> Self {
        v as f32
    }
    #[inline]
    fn f64(self) -> f64 {
        f64::from(self)
    }
    #[inline]
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
    #[inline]
    fn tanh(self) -> Self {
        crate::nets::fast_tanh_f32(self)
    }
}

impl Real for f64 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    #[inline]
    fn of(v: f64) -> Self {
        v
    }
    #[inline]
    fn f64(self) -> f64 {
        self
    }
    #[inline]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    #[inline]
    fn tanh(self) -> Self {
        crate::nets::fast_tanh_f64(self)
    }
}

/// Lanes of the vectorised reductions: eight partial sums, added in a fixed order, so the
/// result is the same on every machine and run.
const LANES: usize = 8;

/// `sum_j a[j] b[j]`.
#[inline]
pub fn dot<T: Real>(a: &[T], b: &[T]) -> T {
    let mut acc = [T::ZERO; LANES];
    let (ca, ra) = (a.chunks_exact(LANES), a.chunks_exact(LANES).remainder());
    let cb = b.chunks_exact(LANES);
    let rb = cb.remainder();
    for (x, y) in ca.zip(cb) {
        for l in 0..LANES {
            acc[l] += x[l] * y[l];
        }
    }
    let mut tail = T::ZERO;
    for (&x, &y) in ra.iter().zip(rb) {
        tail += x * y;
    }
    fold(acc) + tail
}

/// `sum_j a[j]`.
#[inline]
pub fn sum<T: Real>(a: &[T]) -> T {
    let mut acc = [T::ZERO; LANES];
    let c = a.chunks_exact(LANES);
    let r = c.remainder();
    for x in c {
        for l in 0..LANES {
            acc[l] += x[l];
        }
    }
    let mut tail = T::ZERO;
    for &x in r {
        tail += x;
    }
    fold(acc) + tail
}

#[inline]
fn fold<T: Real>(a: [T; LANES]) -> T {
    ((a[0] + a[4]) + (a[1] + a[5])) + ((a[2] + a[6]) + (a[3] + a[7]))
}

/// `y += k x`.
#[inline]
pub fn axpy<T: Real>(y: &mut [T], k: T, x: &[T]) {
    for (y, &x) in y.iter_mut().zip(x) {
        *y += k * x;
    }
}

/// `y = W x + b` for a layer of `i` inputs and `o` outputs: `w` `(o, i)` row-major, `x`
/// `(i, n)` and `y` `(o, n)` feature-major.
pub fn dense_forward<T: Real>(
    w: &[T],
    b: &[T],
    x: &[T],
    y: &mut [T],
    i: usize,
    o: usize,
    n: usize,
) {
    for r in 0..o {
        let yr = &mut y[r * n..(r + 1) * n];
        yr.fill(b[r]);
        let wr = &w[r * i..(r + 1) * i];
        for (k, &wk) in wr.iter().enumerate() {
            axpy(yr, wk, &x[k * n..(k + 1) * n]);
        }
    }
}

/// The backward pass of [`dense_forward`] for the upstream gradient `dy` `(o, n)`: adds
/// `dy x^T` to `dw` and the row sums of `dy` to `db`, and, if `dx` is given, writes
/// `W^T dy` `(i, n)` into it.
#[allow(
    clippy::too_many_arguments,
    reason = "one kernel: the layer's buffers and sizes"
)]
pub fn dense_backward<T: Real>(
    w: &[T],
    x: &[T],
    dy: &[T],
    dw: &mut [T],
    db: &mut [T],
    dx: Option<&mut [T]>,
    (i, o, n): (usize, usize, usize),
) {
    for r in 0..o {
        let dyr = &dy[r * n..(r + 1) * n];
        db[r] += sum(dyr);
        for k in 0..i {
            dw[r * i + k] += dot(dyr, &x[k * n..(k + 1) * n]);
        }
    }
    if let Some(dx) = dx {
        let dx = &mut dx[..i * n];
        dx.fill(T::ZERO);
        for r in 0..o {
            let dyr = &dy[r * n..(r + 1) * n];
            for k in 0..i {
                axpy(&mut dx[k * n..(k + 1) * n], w[r * i + k], dyr);
            }
        }
    }
}

/// Rows `rows` of a row-major `(_, f)` host batch, feature-major into `out` `(f, rows.len())`.
pub fn transpose_in<T: Real>(src: &[f64], f: usize, rows: std::ops::Range<usize>, out: &mut [T]) {
    let n = rows.len();
    for (j, row) in rows.enumerate() {
        for k in 0..f {
            out[k * n + j] = T::of(src[row * f + k]);
        }
    }
}
