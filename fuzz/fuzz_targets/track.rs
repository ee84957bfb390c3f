//! `cargo +nightly fuzz run track`: see docs/fuzzing.md.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    georef::fuzzing::track(data);
});
