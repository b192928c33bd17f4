//! Raw and compressed image conversion (`stitch4d::fuzz::image`).
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| stitch4d::fuzz::image(data));
