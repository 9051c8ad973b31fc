//! A job's tensors live on its device (`[learner] device`, docs/ARCHITECTURE.md
//! "The learner's device"). Nothing here has a GPU to train on, so the
//! training code is read instead: outside tests, `Device::Cpu` appears only
//! where moving to the CPU is the point (`to_device(Device::Cpu)`: weights
//! for workers and files, numbers read back), or in the places listed below,
//! each with its reason. A new `Tensor::zeros(.., Device::Cpu)` in an
//! algorithm would train a GPU job half on the CPU; this test names it.

use std::path::{Path, PathBuf};

/// Files that may name the CPU otherwise, how often, and why.
const ALLOWED: &[(&str, usize, &str)] = &[
    ("server/src/algo/batch.rs", 2, "batches are filled on the CPU, then moved to the job's device whole"),
    ("server/src/algo/dynamics.rs", 1, "dynamics fits run on the CPU (no [learner] table)"),
    ("core/src/device.rs", 3, "the device choice itself"),
    ("server/src/main.rs", 1, "the start-up log says why `auto` fell back to the CPU"),
];

/// The sources to read: the server's, and core's networks and devices.
fn sources(root: &Path) -> Vec<PathBuf> {
    let mut files = Vec::new();
    let mut dirs = vec![root.join("server/src"), root.join("core/src/nets")];
    files.extend([root.join("core/src/nets.rs"), root.join("core/src/device.rs")]);
    while let Some(dir) = dirs.pop() {
        for entry in std::fs::read_dir(&dir).expect("the sources are readable").flatten() {
            let path = entry.path();
            if path.is_dir() {
                dirs.push(path);
            } else if path.extension().is_some_and(|e| e == "rs") {
                files.push(path);
            }
        }
    }
    files.retain(|f| {
        let name = f.file_name().and_then(|n| n.to_str()).unwrap_or_default();
        name != "tests.rs" && !name.ends_with("_tests.rs") && !f.components().any(|c| c.as_os_str() == "tests")
    });
    files.sort();
    files
}

/// The file's code before its test module (`#[cfg(test)]` at the start
/// of a line, then `mod` or `pub(crate) mod`).
fn code(path: &Path) -> String {
    let text = std::fs::read_to_string(path).expect("a source file is readable");
    let test_module = text.match_indices("\n#[cfg(test)]\n").find(|(at, marker)| {
        let rest = &text[at + marker.len()..];
        rest.starts_with("mod ") || rest.starts_with("pub(crate) mod ")
    });
    match test_module {
        Some((at, _)) => text[..at].to_string(),
        None => text,
    }
}

/// How often `code` names the CPU other than to move a tensor there.
fn cpu_uses(code: &str) -> usize {
    code.match_indices("Device::Cpu")
        .filter(|(at, _)| {
            let before = code[..*at].trim_end_matches("tch::");
            !before.ends_with("to_device(")
        })
        .count()
}

#[test]
fn training_code_names_the_cpu_only_to_move_tensors_there() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let mut wrong = Vec::new();
    let files = sources(root);
    assert!(files.len() > 50, "read {} files: is the tree where this test thinks?", files.len());
    for file in files {
        let relative = file.strip_prefix(root).unwrap().to_str().unwrap().to_string();
        let uses = cpu_uses(&code(&file));
        let allowed = ALLOWED.iter().find(|(f, ..)| *f == relative).map_or(0, |(_, n, _)| *n);
        if uses != allowed {
            wrong.push(format!("{relative}: Device::Cpu {uses} times, {allowed} allowed"));
        }
    }
    assert!(
        wrong.is_empty(),
        "make tensors on the job's device (a batch's `obs.device()`, `Replay::device`, `JobContext::device`), or list the file in ALLOWED with why:\n{}",
        wrong.join("\n")
    );
}

#[test]
fn the_scan_sees_what_it_should() {
    assert_eq!(cpu_uses("let t = x.to_device(Device::Cpu); let u = y.to_device(tch::Device::Cpu);"), 0);
    assert_eq!(cpu_uses("Tensor::zeros([2], (Kind::Float, Device::Cpu))"), 1);
    assert_eq!(cpu_uses("nn::VarStore::new(tch::Device::Cpu)"), 1);
}
