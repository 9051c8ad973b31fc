//! Any bytes as a rollout task (the first five bytes: its kind and sizes)
//! and a worker's trajectory for it (the rest, protobuf), through the hub's
//! validators (`decode_trajectory`, `check_done`, `check_complete`):
//! refused with a violation or accepted, never a panic; an accepted
//! segment holds the steps it says and belongs to one of the task's envs.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    irl_server::fuzz::hub_messages(data);
});
