#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| granflow::fuzzing::checkpoint_resealed(data));
