//! The CDR decoder of every known message type (`stitch4d::fuzz::cdr`).
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| stitch4d::fuzz::cdr(data));
