//! Any bytes as a checkpoint: refused with an error or read, never a panic.
//! Most random files fail the CRC at once, so half the inputs are wrapped in
//! a valid header first, to reach the parser behind it.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    irl_server::fuzz::checkpoint(data);
    let mut wrapped = b"IRLCKPT1".to_vec();
    wrapped.extend_from_slice(&(data.len() as u32).to_le_bytes());
    wrapped.extend_from_slice(&crc32fast::hash(data).to_le_bytes());
    wrapped.extend_from_slice(data);
    irl_server::fuzz::checkpoint(&wrapped);
});
