//! libFuzzer target `vehicle_frames`: the body and what it checks are `integration_tests::fuzz::vehicle_frames`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| integration_tests::fuzz::vehicle_frames(data));
