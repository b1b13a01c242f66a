//! libFuzzer target `sitl_datagram`: the body and what it checks are `integration_tests::fuzz::sitl_datagram`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| integration_tests::fuzz::sitl_datagram(data));
