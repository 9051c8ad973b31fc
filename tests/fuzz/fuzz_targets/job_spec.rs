//! Any text as a job file: parsed and validated, an error or a spec, never
//! a panic; a spec that parses prints back to TOML that parses to itself.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Ok(spec) = irl_jobfile::JobSpec::parse(text) {
        let again = irl_jobfile::JobSpec::parse(&spec.to_toml()).expect("a parsed spec prints to a valid file");
        assert_eq!(again.to_toml(), spec.to_toml());
    }
});
