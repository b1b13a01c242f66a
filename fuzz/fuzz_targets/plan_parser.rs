//! libFuzzer target `plan_parser`: the body and what it checks are `integration_tests::fuzz::plan_parser`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| integration_tests::fuzz::plan_parser(data));
