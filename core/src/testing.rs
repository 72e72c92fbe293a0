//! Seeded random weights and models, for tests and benchmarks of this and downstream crates
//! (daemon tests need a model before one is trained). One generator, SplitMix64, kept here so a
//! seed means the same weights whatever RNG crate versions are.

use nalgebra::{SMatrix, SVector};

use crate::Reading;
use crate::dynamics::{Dynamics, DynamicsKind, LocallyLinearDynamics, Method, NonLinearDynamics};
use crate::model::{Model, ModelMeta};
use crate::network::{Decoder, Dense, Encoder, InputNormalization};

/// SplitMix64 (Steele, Lea and Flood 2014): a seeded generator of uniform numbers.
#[derive(Debug, Clone)]
pub struct TestRng(pub u64);

impl TestRng {
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[-1, 1)`.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }

    /// A layer with weights uniform in `[-scale, scale)` and biases in half that.
    pub fn dense<const I: usize, const O: usize>(&mut self, scale: f64) -> Dense<I, O> {
        Dense {
            weight: SMatrix::from_fn(|_, _| self.next_f64() * scale),
            bias: SVector::from_fn(|_, _| self.next_f64() * scale * 0.5),
        }
    }

    /// A layer with Glorot-uniform weights (which keep tanh layers out of saturation) and
    /// biases in `[-0.1, 0.1)`.
    pub fn glorot<const I: usize, const O: usize>(&mut self) -> Dense<I, O> {
        let bound = (6.0 / (I + O) as f64).sqrt();
        Dense {
            weight: SMatrix::from_fn(|_, _| self.next_f64() * bound),
            bias: SVector::from_fn(|_, _| self.next_f64() * 0.1),
        }
    }

    /// Random non-linear dynamics.
    pub fn nl(&mut self) -> NonLinearDynamics {
        NonLinearDynamics {
            hidden: self.dense(0.8),
            out: self.dense(0.8),
        }
    }

    /// Random locally linear dynamics.
    pub fn ll(&mut self) -> LocallyLinearDynamics {
        LocallyLinearDynamics {
            l0: self.dense(0.8),
            l1: self.dense(0.8),
            l2: self.dense(0.8),
            out: self.dense(0.5),
        }
    }

    /// A vector uniform in `[-scale, scale)`.
    pub fn vec<const N: usize>(&mut self, scale: f64) -> SVector<f64, N> {
        SVector::from_fn(|_, _| self.next_f64() * scale)
    }
}

/// A random model of the given dynamics variant, with its natural inverse dynamics (NJ for
/// NL, LL for LL), normalisation for readings of a few hundred counts, the paper's step and
/// `beta`. Deterministic for a seed; the model passes [`Model::validate`].
pub fn random_model(seed: u64, kind: DynamicsKind) -> Model {
    let mut r = TestRng(seed);
    let dynamics = match kind {
        DynamicsKind::NonLinear => Dynamics::NonLinear(NonLinearDynamics {
            hidden: r.glorot(),
            out: r.glorot(),
        }),
        DynamicsKind::LocallyLinear => Dynamics::LocallyLinear(LocallyLinearDynamics {
            l0: r.glorot(),
            l1: r.glorot(),
            l2: r.glorot(),
            out: r.glorot(),
        }),
    };
    Model {
        meta: ModelMeta {
            inverse_dynamics: match kind {
                DynamicsKind::NonLinear => Method::NeuralJacobian,
                DynamicsKind::LocallyLinear => Method::LocallyLinear,
            },
            sample_rate_hz: 100.0,
            step_samples: 31,
            beta: 0.1,
            ng_alpha: 1.0,
            contact_threshold: 10.0,
            latent_min: [-1.0, -1.0, 0.0],
            latent_max: [1.0, 1.0, 1.0],
            description: format!("random weights, seed {seed}"),
            servo: None,
            validation: None,
        },
        input_norm: InputNormalization {
            mean: Reading::from_element(-50.0),
            scale: Reading::from_element(100.0),
        },
        encoder: Encoder {
            l0: r.glorot(),
            l1: r.glorot(),
            l2: r.glorot(),
            l3: r.glorot(),
        },
        decoder: Decoder {
            l0: r.glorot(),
            l1: r.glorot(),
            l2: r.glorot(),
            l3: r.glorot(),
        },
        dynamics,
        places: None,
    }
}

/// A global allocator that counts, per thread, the allocations and frees the system allocator
/// makes: the proof that a loop allocates nothing (`core`'s and the daemon's `no_alloc` tests,
/// `tactile-bench footprint`). Install it with `#[global_allocator] static A: CountingAlloc =
/// CountingAlloc;` in a test or benchmark binary; nothing in this crate installs it.
///
/// Written here rather than taken from a crate: the counting-allocator crates count every thread
/// (`stats_alloc`, `dhat` as a profiler), and the loop under measurement shares its process with
/// driver threads whose allocations must not count.
pub struct CountingAlloc;

thread_local! {
    // Const-initialised `Copy` cells: reaching them never allocates.
    static ALLOCS: std::cell::Cell<u64> = const { std::cell::Cell::new(0) };
    static FREES: std::cell::Cell<u64> = const { std::cell::Cell::new(0) };
}

fn bump(c: &'static std::thread::LocalKey<std::cell::Cell<u64>>) {
    // `try_with`: a thread being torn down has no locals left; its allocations go uncounted.
    let _ = c.try_with(|v| v.set(v.get() + 1));
}

// SAFETY: forwards every call to the system allocator with the same arguments; the counting
// touches only const-initialised thread locals of `Copy` types, which never allocate.
unsafe impl std::alloc::GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: std::alloc::Layout) -> *mut u8 {
        bump(&ALLOCS);
        // SAFETY: the caller's contract is the system allocator's.
        unsafe { std::alloc::System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: std::alloc::Layout) -> *mut u8 {
        bump(&ALLOCS);
        // SAFETY: as above.
        unsafe { std::alloc::System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: std::alloc::Layout) {
        bump(&FREES);
        // SAFETY: as above.
        unsafe { std::alloc::System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: std::alloc::Layout, new: usize) -> *mut u8 {
        bump(&ALLOCS);
        // SAFETY: as above.
        unsafe { std::alloc::System.realloc(ptr, layout, new) }
    }
}

/// This thread's allocations (and reallocations) and frees so far, as [`CountingAlloc`] counts
/// them; `(0, 0)` when it is not the global allocator.
pub fn allocations() -> (u64, u64) {
    (
        ALLOCS.try_with(std::cell::Cell::get).unwrap_or(0),
        FREES.try_with(std::cell::Cell::get).unwrap_or(0),
    )
}
