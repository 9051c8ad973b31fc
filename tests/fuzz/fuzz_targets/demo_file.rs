//! Any bytes as a demo file (or a dynamics model): refused with an error or
//! read, never a panic; a file that reads writes back to one that reads the same.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(demos) = irl_core::demos::Demos::from_bytes(data) {
        let bytes = demos.to_bytes().expect("a read demo file writes");
        assert_eq!(irl_core::demos::Demos::from_bytes(&bytes).expect("and reads again"), demos);
    }
    if let Ok(model) = irl_core::dynamics::DynamicsModel::from_bytes(data) {
        let bytes = model.to_bytes().expect("a read model writes");
        assert_eq!(irl_core::dynamics::DynamicsModel::from_bytes(&bytes).expect("and reads again"), model);
    }
});
