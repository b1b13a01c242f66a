//! libFuzzer target `world_file`: the body and what it checks are `integration_tests::fuzz::world_file`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| integration_tests::fuzz::world_file(data));
