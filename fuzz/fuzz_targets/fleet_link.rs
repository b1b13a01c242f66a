//! libFuzzer target `fleet_link`: the body and what it checks are `integration_tests::fuzz::fleet_link`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| integration_tests::fuzz::fleet_link(data));
