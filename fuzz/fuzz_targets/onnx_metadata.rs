//! libFuzzer target `onnx_metadata`: the body and what it checks are `integration_tests::fuzz::onnx_metadata`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| integration_tests::fuzz::onnx_metadata(data));
