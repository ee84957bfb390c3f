//! `cargo +nightly fuzz run params_yaml`: see docs/fuzzing.md.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    georef::fuzzing::params_yaml(data);
});
