#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| granflow::fuzzing::config_toml(data));
