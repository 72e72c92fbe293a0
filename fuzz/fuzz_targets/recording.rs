//! Fuzz target: see `tactile_tests::fuzzing::recording`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| tactile_tests::fuzzing::recording(data));
