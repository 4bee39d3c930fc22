//! Any bytes offered as a recording: messages up to the damage and the
//! place named, never a panic, an abort or an allocation the bytes cannot
//! back. Starting from the MCAP magic half the time keeps the fuzzer past
//! the first check.
#![no_main]

use isfm_recording::{read_messages, MAGIC};

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = read_messages(data);
    let mut started = MAGIC.to_vec();
    started.extend_from_slice(data);
    let _ = read_messages(&started);
});
