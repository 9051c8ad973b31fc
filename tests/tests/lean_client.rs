//! The client without libtorch: `irl` built with `--no-default-features`
//! (scripts/test.sh builds it as target/<profile>/irl-lean) links no
//! libtorch and, with none on the library path, checks, submits, lists,
//! watches and exports jobs of a real server; what needs networks, it
//! refuses saying why.

use std::process::{Command, Output};

use irl_tests::*;

/// Runs the lean client with no LD_LIBRARY_PATH at all.
fn lean(args: &[&str]) -> Output {
    Command::new(bin("irl-lean")).args(args).env_remove("LD_LIBRARY_PATH").env("RUST_LOG", "warn").output().expect("run irl-lean")
}

#[test]
fn the_lean_client_runs_the_service_commands_without_libtorch() {
    let ldd = String::from_utf8(Command::new("ldd").arg(bin("irl-lean")).output().expect("ldd").stdout).unwrap();
    assert!(!ldd.contains("torch") && !ldd.contains("libc10"), "irl-lean links libtorch:\n{ldd}");

    let tmp = TempDir::new("lean");
    let server = Server::start(&tmp.path().join("data"));
    let _worker = server.worker(1);
    let job = write(tmp.path(), "job.toml", TINY_JOB);
    let checked = ok(lean(&["check", job.to_str().unwrap()]), "check");
    assert!(checked.contains("algo = \"rl\"") && checked.contains("[ppo]"), "{checked}");
    let id = ok(lean(&["submit", job.to_str().unwrap(), "--server", &server.url]), "submit").trim().to_string();
    let watched = ok(lean(&["watch", &id, "--json", "--server", &server.url]), "watch");
    assert!(watched.lines().last().is_some_and(|l| l.contains("\"succeeded\"")), "{watched}");
    let jobs = ok(lean(&["jobs", "--server", &server.url]), "jobs");
    assert!(jobs.lines().any(|l| l.starts_with(&id) && l.contains("succeeded")), "{jobs}");
    let out = tmp.path().join("export");
    ok(lean(&["export", &id, "--out", out.to_str().unwrap(), "--server", &server.url]), "export");
    assert!(out.join("policy.safetensors").is_file() && out.join("summary.json").is_file());

    let stderr = fails(lean(&["run", job.to_str().unwrap(), "--out", tmp.path().join("run").to_str().unwrap()]), "run");
    assert!(stderr.contains("without libtorch") && stderr.contains("embedded"), "{stderr}");
}
