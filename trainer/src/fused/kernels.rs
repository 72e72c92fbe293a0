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
    /// `tanh`: in `f64` as the candle path computes it ([`crate::nets::FastTanh`]); in `f32`
    /// [`tanh_f32`], which has no branch and no `exp`, so the loops that call it vectorise.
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
        tanh_f32(self)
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

/// `tanh` in `f32` as a rational function of `x` on `[-7.9, 7.9]` (`+-1` beyond, where `f32`'s
/// `tanh` is 1): the odd polynomial of degree 13 over the even one of degree 6 that Eigen uses
/// (its `generic_fast_tanh_float`), written without branches. Error at most 4e-7 (test
/// `tanh_f32_matches_std`).
#[inline]
pub fn tanh_f32(x: f32) -> f32 {
    const A: [f32; 7] = [
        4.893_524_6e-3,
        6.372_619_3e-4,
        1.485_722_4e-5,
        5.122_297e-8,
        -8.604_672e-11,
        2.000_188e-13,
        -2.760_768_5e-16,
    ];
    const B: [f32; 4] = [4.893_525e-3, 2.268_434_6e-3, 1.185_347_1e-4, 1.198_258_4e-6];
    let x = x.clamp(-7.905_311, 7.905_311);
    let x2 = x * x;
    let mut p = A[6];
    for &a in A[..6].iter().rev() {
        p = p * x2 + a;
    }
    let mut q = B[3];
    for &b in B[..3].iter().rev() {
        q = q * x2 + b;
    }
    x * p / q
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

/// The first [`LANES`] values of `s` (which has at least that many).
#[inline]
fn lanes<T: Real>(s: &[T]) -> [T; LANES] {
    std::array::from_fn(|l| s[l])
}

/// Output rows computed together by the blocked kernels (each input row loaded once for all).
const ROWS: usize = 4;

/// `y[r] = init[r] + sum_k m(r, k) x[k]` for `r < o`, `k < i`, `x` `(i, n)` and `y` `(o, n)`
/// feature-major: the forward pass (`m = W`, `init = b`) and the input gradient (`m = W^T`,
/// `init = 0`) of a dense layer. Blocks of [`ROWS`] outputs by [`LANES`] samples are held in
/// registers over the whole sum; each element is still `init + m_0 x_0 + m_1 x_1 + ...` in that
/// order, so the result does not depend on the blocking.
#[inline]
fn affine<T: Real>(
    m: impl Fn(usize, usize) -> T,
    init: impl Fn(usize) -> T,
    x: &[T],
    y: &mut [T],
    (i, o, n): (usize, usize, usize),
) {
    let full = n - n % LANES;
    let mut r = 0;
    while r + ROWS <= o {
        let mut j = 0;
        while j < full {
            let mut acc = [[T::ZERO; LANES]; ROWS];
            for (q, a) in acc.iter_mut().enumerate() {
                *a = [init(r + q); LANES];
            }
            for k in 0..i {
                let xv = lanes(&x[k * n + j..]);
                for (q, a) in acc.iter_mut().enumerate() {
                    let w = m(r + q, k);
                    for l in 0..LANES {
                        a[l] += w * xv[l];
                    }
                }
            }
            for (q, a) in acc.iter().enumerate() {
                y[(r + q) * n + j..(r + q) * n + j + LANES].copy_from_slice(a);
            }
            j += LANES;
        }
        for j in full..n {
            for q in 0..ROWS {
                let mut v = init(r + q);
                for k in 0..i {
                    v += m(r + q, k) * x[k * n + j];
                }
                y[(r + q) * n + j] = v;
            }
        }
        r += ROWS;
    }
    for r in r..o {
        let yr = &mut y[r * n..(r + 1) * n];
        yr.fill(init(r));
        for k in 0..i {
            axpy(yr, m(r, k), &x[k * n..(k + 1) * n]);
        }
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
    affine(|r, k| w[r * i + k], |r| b[r], x, y, (i, o, n));
}

/// `out[q][k] += sum_j a[q][j] b[k][j]` for the [`ROWS`] rows `a_rows` of `a` and every row `k`
/// of `b` (`(_, n)` each): the weight gradient `dy x^T`. Each sum is [`dot`]'s, lane by lane
/// and folded in the same order.
#[inline]
fn outer_dots<T: Real>(a: &[T], a_rows: usize, b: &[T], b_rows: usize, n: usize, out: &mut [T]) {
    let full = n - n % LANES;
    let mut r = 0;
    while r + ROWS <= a_rows {
        for k in 0..b_rows {
            let bk = &b[k * n..(k + 1) * n];
            let mut acc = [[T::ZERO; LANES]; ROWS];
            let mut j = 0;
            while j < full {
                let bv = lanes(&bk[j..]);
                for (q, acc) in acc.iter_mut().enumerate() {
                    let av = &a[(r + q) * n + j..(r + q) * n + j + LANES];
                    for l in 0..LANES {
                        acc[l] += av[l] * bv[l];
                    }
                }
                j += LANES;
            }
            for (q, acc) in acc.iter().enumerate() {
                let mut tail = T::ZERO;
                for jj in full..n {
                    tail += a[(r + q) * n + jj] * bk[jj];
                }
                out[(r + q) * b_rows + k] += fold(*acc) + tail;
            }
        }
        r += ROWS;
    }
    for r in r..a_rows {
        for k in 0..b_rows {
            out[r * b_rows + k] += dot(&a[r * n..(r + 1) * n], &b[k * n..(k + 1) * n]);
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
        db[r] += sum(&dy[r * n..(r + 1) * n]);
    }
    outer_dots(dy, o, x, i, n, dw);
    if let Some(dx) = dx {
        affine(|k, r| w[r * i + k], |_| T::ZERO, dy, dx, (o, i, n));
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tanh_f32_matches_std() {
        let mut worst = 0.0f64;
        for k in -200_000..=200_000 {
            let x = k as f32 * 1e-4;
            let e = (f64::from(tanh_f32(x)) - f64::from(x).tanh()).abs();
            worst = worst.max(e);
        }
        for x in [f32::MAX, 1e6, 20.0, 8.0] {
            assert_eq!(tanh_f32(x), 1.0);
            assert_eq!(tanh_f32(-x), -1.0);
        }
        assert!(worst <= 4e-7, "worst {worst:e}");
    }

    #[test]
    fn blocked_kernels_are_the_plain_sums() {
        // Sizes that leave remainders of rows and lanes.
        let (i, o, n) = (7, 6, 21);
        let val = |k: usize| ((k * 37 % 101) as f64 - 50.0) / 17.0;
        let w: Vec<f64> = (0..o * i).map(val).collect();
        let b: Vec<f64> = (0..o).map(|k| val(k + 5)).collect();
        let x: Vec<f64> = (0..i * n).map(|k| val(k + 11)).collect();
        let mut y = vec![0.0; o * n];
        dense_forward(&w, &b, &x, &mut y, i, o, n);
        for r in 0..o {
            for j in 0..n {
                let mut v = b[r];
                for k in 0..i {
                    v += w[r * i + k] * x[k * n + j];
                }
                assert_eq!(y[r * n + j], v);
            }
        }
        let dy: Vec<f64> = (0..o * n).map(|k| val(k + 3)).collect();
        let (mut dw, mut db, mut dx) = (vec![0.0; o * i], vec![0.0; o], vec![0.0; i * n]);
        dense_backward(&w, &x, &dy, &mut dw, &mut db, Some(&mut dx), (i, o, n));
        for r in 0..o {
            assert_eq!(db[r], sum(&dy[r * n..(r + 1) * n]));
            for k in 0..i {
                assert_eq!(
                    dw[r * i + k],
                    dot(&dy[r * n..(r + 1) * n], &x[k * n..(k + 1) * n])
                );
            }
        }
        for k in 0..i {
            for j in 0..n {
                let mut v = 0.0;
                for r in 0..o {
                    v += w[r * i + k] * dy[r * n + j];
                }
                assert_eq!(dx[k * n + j], v);
            }
        }
    }
}
