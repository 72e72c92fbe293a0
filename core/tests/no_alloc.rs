//! The servo step allocates nothing after its first cycle: a counting global allocator watches
//! this thread while the step runs through every mode (no contact, idle, servoing, reached,
//! fault) with each inverse dynamics.

use nalgebra::{Matrix3, Rotation3};
use tactile_core::dynamics::DynamicsKind;
use tactile_core::dynamics::Method;
use tactile_core::servo::{CycleInput, ServoMode, ServoParams, ServoState, step};
use tactile_core::testing::{CountingAlloc, random_model};
use tactile_core::{Latent, Reading};

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

fn allocations() -> u64 {
    tactile_core::testing::allocations().0
}

#[test]
fn the_counter_sees_allocations() {
    let before = allocations();
    let v: Vec<u64> = std::hint::black_box(Vec::with_capacity(16));
    assert!(allocations() > before);
    drop(v);
}

#[test]
fn servo_step_allocates_nothing_after_the_first_cycle() {
    let cases = [
        (DynamicsKind::NonLinear, Method::NeuralJacobian),
        (DynamicsKind::NonLinear, Method::NegativeGradient),
        (DynamicsKind::LocallyLinear, Method::LocallyLinear),
    ];
    for (kind, method) in cases {
        let model = random_model(42, kind);
        let params = ServoParams {
            method: Some(method),
            ..ServoParams::default()
        };
        let mut state = ServoState::new(Reading::from_element(2000.0));
        let r_e = Rotation3::from_euler_angles(0.2, -0.1, 0.3).into_inner();
        let inputs: Vec<CycleInput> = (0..3000)
            .map(|k| {
                let depth = if (k / 400) % 3 == 2 { 0.0 } else { 150.0 };
                let centre = 9.0 + 5.0 * (k as f64 * 0.003).sin();
                let mut raw = Reading::from_fn(|i, _| {
                    2000.0 - depth * (-((i as f64 - centre) / 3.0).powi(2)).exp()
                });
                if k == 1500 {
                    raw[0] = f64::NAN;
                }
                CycleInput {
                    raw,
                    r_e: if k == 1700 {
                        Matrix3::from_element(f64::NAN)
                    } else {
                        r_e
                    },
                    target: if k % 1000 < 100 {
                        None
                    } else {
                        Some(Latent::new(0.5, -0.5, 0.3))
                    },
                    enabled: k % 1000 >= 50,
                }
            })
            .collect();
        let (mut servoed, mut off_contact) = (false, false);
        step(&model, &params, &mut state, &inputs[0]);
        let before = allocations();
        for input in &inputs[1..] {
            let out = step(&model, &params, &mut state, input);
            servoed |= out.mode == ServoMode::Servoing;
            off_contact |= out.mode == ServoMode::NoContact;
        }
        let after = allocations();
        assert_eq!(
            after - before,
            0,
            "{kind}/{method}: allocations in the loop"
        );
        assert!(
            servoed && off_contact,
            "{kind}/{method}: the run missed a mode"
        );
    }
}
