//! `cargo +nightly fuzz run align`: see docs/fuzzing.md.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    georef::fuzzing::align(data);
});
