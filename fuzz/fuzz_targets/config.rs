//! Any text as a config file: it parses or fails naming a key; it never panics.
#![no_main]

use libfuzzer_sys::fuzz_target;
use terraspec_core::config::Config;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        if let Err(e) = Config::parse(text, None) {
            assert!(!e.key.is_empty());
        }
    }
});
