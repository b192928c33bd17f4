//! Every reader of bags over arbitrary bytes (`stitch4d::fuzz::mcap`).
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    // one scratch file per process (libFuzzer runs one input at a time)
    let scratch = std::env::temp_dir().join(format!("stitch4d-fuzz-{}.mcap", std::process::id()));
    stitch4d::fuzz::mcap(data, &scratch);
});
