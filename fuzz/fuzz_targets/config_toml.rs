#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| granflow::app::fuzzing::config_toml(data));
