//! The deployment files stay valid: the Kubernetes manifests against the
//! Kubernetes schemas (kubernetes-validate, offline, strict: unknown fields
//! are errors), the compose file against the Compose specification's schema
//! (check-jsonschema's vendored copy), each checker shown to refuse a broken
//! copy, and every flag the manifests pass to a binary one it accepts.

use std::path::{Path, PathBuf};
use std::process::Command;

use irl_tests::*;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

/// A console script of the test venv (scripts/setup.sh installs them).
fn venv_tool(name: &str) -> PathBuf {
    let python = std::env::var("IRL_TEST_PYTHON").map(PathBuf::from).unwrap_or_else(|_| repo().join(".venv-test/bin/python"));
    let tool = python.parent().unwrap().join(name);
    assert!(tool.exists(), "{} missing: run scripts/setup.sh", tool.display());
    tool
}

fn k8s_resources() -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(repo().join("deploy/k8s"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "yaml") && !p.ends_with("kustomization.yaml"))
        .collect();
    files.sort();
    files
}

fn validate_k8s(files: &[PathBuf]) -> (bool, String) {
    let out = Command::new(venv_tool("kubernetes-validate")).arg("--strict").arg("-k").arg("1.33.0").args(files).output().unwrap();
    (out.status.success(), format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr)))
}

#[test]
fn kubernetes_manifests_validate_and_a_broken_one_does_not() {
    let files = k8s_resources();
    let (ok, report) = validate_k8s(&files);
    eprintln!("{report}");
    assert!(ok, "{report}");
    for kind in [
        "namespace/irl",
        "secret/irl-tokens",
        "statefulset/irl-learner",
        "service/irl-learner",
        "deployment/irl-worker",
        "networkpolicy/irl-learner",
        "networkpolicy/irl-worker",
        "horizontalpodautoscaler/irl-worker",
    ] {
        assert!(report.contains(&format!("passed for resource {kind}")), "{kind} not validated:\n{report}");
    }
    // The checker has teeth: a misspelled field fails under --strict.
    let tmp = TempDir::new("k8s-broken");
    let learner = std::fs::read_to_string(repo().join("deploy/k8s/learner.yaml")).unwrap();
    let broken = write(tmp.path(), "learner.yaml", &learner.replace("containerPort: 50051", "containerPortt: 50051"));
    let (ok, report) = validate_k8s(&[broken]);
    assert!(!ok, "a misspelled field passed:\n{report}");

    // Every file kustomization.yaml lists exists.
    let kustomization = std::fs::read_to_string(repo().join("deploy/k8s/kustomization.yaml")).unwrap();
    for line in kustomization.lines().filter_map(|l| l.trim().strip_prefix("- ")).filter(|l| l.ends_with(".yaml")) {
        assert!(repo().join("deploy/k8s").join(line).exists(), "kustomization.yaml lists {line}, which does not exist");
    }
}

#[test]
fn the_compose_file_validates_and_a_broken_one_does_not() {
    let check = |path: &Path| {
        Command::new(venv_tool("check-jsonschema")).args(["--builtin-schema", "vendor.compose-spec"]).arg(path).output().unwrap()
    };
    let out = check(&repo().join("deploy/compose.yaml"));
    assert!(out.status.success(), "{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    let tmp = TempDir::new("compose-broken");
    let compose = std::fs::read_to_string(repo().join("deploy/compose.yaml")).unwrap();
    let broken = write(tmp.path(), "compose.yaml", &compose.replace("stop_grace_period:", "stop_grace_periods:"));
    assert!(!check(&broken).status.success(), "a misspelled service key passed");
}

#[test]
fn every_flag_the_deployment_passes_is_one_the_binary_takes() {
    let help = |bin_name: &str| {
        let out = Command::new(bin(bin_name)).arg("--help").output().unwrap();
        String::from_utf8(out.stdout).unwrap()
    };
    let (server_help, worker_help) = (help("irl-server"), help("irl-worker"));
    let flags = |text: &str, after: &str, until: &str| -> Vec<String> {
        let start = text.find(after).unwrap_or_else(|| panic!("'{after}' not found"));
        let section = &text[start..];
        let section = &section[..section.find(until).unwrap_or(section.len())];
        section
            .split(|c: char| c.is_whitespace() || c == '"' || c == '=' || c == ',' || c == '[' || c == ']')
            .filter(|w| w.starts_with("--"))
            .map(String::from)
            .collect()
    };
    let compose = std::fs::read_to_string(repo().join("deploy/compose.yaml")).unwrap();
    let learner = std::fs::read_to_string(repo().join("deploy/k8s/learner.yaml")).unwrap();
    let workers = std::fs::read_to_string(repo().join("deploy/k8s/workers.yaml")).unwrap();
    let mut checked = 0;
    for (flags, help, what) in [
        (flags(&compose, "- irl-server", "ports:"), &server_help, "compose server"),
        (flags(&compose, "- irl-worker", "secrets:"), &worker_help, "compose worker"),
        (flags(&learner, "args:", "ports:"), &server_help, "k8s learner"),
        (flags(&workers, "args:", "env:"), &worker_help, "k8s worker"),
    ] {
        assert!(flags.len() >= 3, "{what}: found only {flags:?}");
        for flag in flags {
            assert!(
                help.contains(&format!("{flag} ")) || help.contains(&format!("{flag}\n")),
                "{what} passes {flag}, which --help does not list"
            );
            checked += 1;
        }
    }
    eprintln!("{checked} flags checked");
}
