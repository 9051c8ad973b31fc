//! The Python package's documentation runs as written: the examples of its
//! docstrings (`pydoc irl.*`, by doctest) and the Python snippets of the
//! docs (tests/python/doc_examples.py), against a server and a Rust worker
//! of this test's own; and the distribution installed is the one the docs
//! name, at the server's release.

use std::path::Path;
use std::process::{Command, Stdio};

use irl_tests::*;

/// Where AirSim listens, which irl.envs.airsim's docstring example uses.
const AIRSIM_PORT: u16 = 41451;

/// docs/DEMOS.md reads `cartpole-expert-10.safetensors`: ten episodes of a
/// (briefly) trained CartPole policy, recorded by `irl demos record`;
/// docs/ONNX.md runs that policy's `tiny-export/policy.onnx`.
fn record_the_demos_docs_read(server: &Server, work: &Path) {
    let job = write(work, "tiny.toml", TINY_JOB);
    let id = ok(server.irl(&["submit", job.to_str().unwrap()]), "submit").trim().to_string();
    ok(server.irl(&["watch", &id, "--json"]), "watch");
    let out = work.join("tiny-export");
    ok(server.irl(&["export", &id, "--out", out.to_str().unwrap(), "--onnx"]), "export");
    let policy = out.join("policy.safetensors");
    let demos = work.join("cartpole-expert-10.safetensors");
    let args = ["demos", "record", "--policy", policy.to_str().unwrap(), "--env", "CartPole-v1", "--episodes", "10"];
    ok(irl(&[&args[..], &["--seed", "1", "--out", demos.to_str().unwrap()]].concat()), "record");
}

/// The stand-in AirSim on AirSim's own port (the example names it).
fn airsim_standin_on_its_port() -> Proc {
    use std::io::BufRead;
    let script = python_script("airsim_standin.py");
    let mut standin =
        Proc(Command::new(python()).args([script.to_str().unwrap(), &AIRSIM_PORT.to_string()]).stdout(Stdio::piped()).spawn().unwrap());
    let mut first = String::new();
    std::io::BufReader::new(standin.0.stdout.as_mut().unwrap()).read_line(&mut first).unwrap();
    assert_eq!(first.trim(), format!("listening on {AIRSIM_PORT}"), "the AirSim stand-in could not take port {AIRSIM_PORT}");
    standin
}

#[test]
fn the_python_docstring_and_docs_examples_run_as_written() {
    let tmp = TempDir::new("py-docs");
    let server = Server::start(&tmp.path().join("data"));
    let _worker = server.worker(2);
    let work = tmp.path().join("work");
    std::fs::create_dir_all(&work).unwrap();
    record_the_demos_docs_read(&server, &work);
    let _standin = airsim_standin_on_its_port();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let output = Command::new(python())
        .args([python_script("doc_examples.py").to_str().unwrap(), root.to_str().unwrap()])
        .current_dir(&work)
        .env("IRL_SERVER", &server.url)
        .output()
        .expect("run python");
    let out = ok(output, "the docstring and docs examples");
    eprintln!("{out}");
    // Each module that shows code ran its examples.
    for module in
        ["irl.client", "irl.worker", "irl.demos", "irl.datasets", "irl.spaces", "irl.declare", "irl.envs.airsim", "irl.envs.airsim_rpc"]
    {
        let line = out.lines().find(|l| l.starts_with(&format!("doctest {module}:"))).unwrap_or_else(|| panic!("{module} not run:\n{out}"));
        assert!(!line.contains(": 0 examples") && line.contains(" examples, 0 failed"), "{line}");
    }
    assert!(out.contains("ran docs/DEMOS.md python block 1"), "{out}");
    assert!(out.contains("ran docs/ONNX.md python block 1"), "{out}");
}

#[test]
fn the_python_distribution_is_irl_service_at_the_servers_release() {
    let output = Command::new(python()).args(["-m", "pip", "show", "irl-service"]).output().expect("run pip");
    let shown = ok(output, "pip show irl-service");
    let version = shown.lines().find_map(|l| l.strip_prefix("Version: ")).unwrap_or_else(|| panic!("{shown}"));
    assert_eq!(version.trim(), env!("CARGO_PKG_VERSION"), "{shown}");
    let imported = Command::new(python())
        .args(["-c", "import irl, importlib.metadata as m; print(irl.__version__, m.version('irl-service'), irl.Client.__module__)"])
        .output()
        .expect("run python");
    let said = ok(imported, "import irl");
    assert_eq!(said.trim(), format!("{v} {v} irl.client", v = env!("CARGO_PKG_VERSION")));
}
