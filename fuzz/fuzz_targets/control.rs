//! Fuzz target: see `tactile_tests::fuzzing::control` (one daemon control thread with real
//! iceoryx2 ports and the shipped model, kept across inputs).
#![no_main]

use std::cell::RefCell;

use libfuzzer_sys::fuzz_target;
use tactile_tests::fuzzing::{ControlHarness, control};

static MODEL: &[u8] = include_bytes!("../../models/default.safetensors");

thread_local! {
    static HARNESS: RefCell<Option<ControlHarness>> = const { RefCell::new(None) };
}

fuzz_target!(|data: &[u8]| {
    HARNESS.with(|h| {
        let mut h = h.borrow_mut();
        let h = h.get_or_insert_with(|| ControlHarness::new(MODEL).expect("the control harness"));
        control(h, data);
    })
});
