//! Errors as a person reads them (issue 17, item 6; issue 27): a status
//! code by the name the README uses, every cause said once, no `Some(..)`,
//! no ANSI escapes off a terminal, no backtrace for an ordinary start-up
//! error, a server address without a scheme accepted, the file or flag
//! named, the console's port told from the gRPC one, and a failed check
//! that prints only its error.

use std::process::Command;

use irl_tests::{Server, TempDir, bin, fails, irl, ok, write};

/// No cause repeated ("x: x"), no Debug forms, no escape sequences.
fn assert_reads_well(text: &str, what: &str) {
    assert!(!text.contains('\x1b'), "{what}: ANSI escapes in {text:?}");
    assert!(!text.contains("Some("), "{what}: {text:?}");
    assert!(!text.contains("backtrace"), "{what}: {text:?}");
    let parts: Vec<&str> = text.trim().split(": ").collect();
    for pair in parts.windows(2) {
        assert_ne!(pair[0], pair[1], "{what}: a cause said twice in {text:?}");
    }
    assert_eq!(text.trim().lines().count(), 1, "{what}: one line, got {text:?}");
}

#[test]
fn client_errors_name_the_code_and_say_each_cause_once() {
    let tmp = TempDir::new("errors-client");
    let server = Server::start_with(&tmp.path().join("data"), &[]);

    // A status by its name, as the README promises.
    let e = fails(server.irl(&["watch", "job-999999"]), "watch of no job");
    assert!(e.starts_with("error: NotFound: "), "{e}");
    assert_reads_well(&e, "watch of no job");
    let e = fails(server.irl(&["cancel", "job-999999"]), "cancel of no job");
    assert!(e.contains("NotFound: "), "{e}");

    // host:port means http://host:port.
    let bare = server.url.strip_prefix("http://").unwrap();
    ok(irl(&["jobs", "--server", bare]), "jobs with host:port");

    // Nobody there: one line, the innermost cause once.
    let port = irl_tests::free_port();
    for args in [vec!["jobs", "--server"], vec!["watch", "job-000001", "--server"], vec!["health", "--server"]] {
        let mut args = args.clone();
        let url = format!("127.0.0.1:{port}");
        args.push(&url);
        let e = fails(irl(&args), "nobody listening");
        assert!(
            e.contains(&format!("cannot reach irl-server at 127.0.0.1:{port}: Connection refused; is irl-server running there?")),
            "{e}"
        );
        assert!(!e.contains("transport error"), "{e}");
        assert_reads_well(&e, "nobody listening");
    }

    // A demo file that is not one: its error said once.
    let garbage = write(tmp.path(), "garbage.safetensors", "not a tensor file");
    let gail = irl_tests::TINY_JOB.replace("algo = \"rl\"", "algo = \"gail\"") + &format!("[demos]\npath = \"{}\"\n", garbage.display());
    let e = fails(server.irl(&["submit", write(tmp.path(), "gail.toml", &gail).to_str().unwrap()]), "garbage demos");
    assert!(e.contains("demos: not a safetensors file") && !e.contains("demos: demos:"), "{e}");

    // A check that fails prints the error alone, not the job before it.
    let missing = irl_tests::TINY_JOB.replace("algo = \"rl\"", "algo = \"gail\"") + "[demos]\npath = \"nothere.safetensors\"\n";
    let checked = irl(&["check", write(tmp.path(), "missing.toml", &missing).to_str().unwrap()]);
    assert!(checked.stdout.is_empty(), "printed before the error: {}", String::from_utf8_lossy(&checked.stdout));
    let e = fails(checked, "check with missing demos");
    assert!(e.contains("demos.path") && e.contains("does not exist"), "{e}");
    assert_reads_well(&e, "check with missing demos");

    // Files: named, the OS's cause once.
    let e = fails(irl(&["check", tmp.path().join("nothere.toml").to_str().unwrap()]), "check of a missing file");
    assert!(e.contains("nothere.toml: No such file or directory"), "{e}");
    assert_reads_well(&e, "check of a missing file");
    let e = fails(
        irl(&["logs", "record", "--env", "CartPole-v1", "--controller", "polcy.safetensors", "--episodes", "1", "--out", "l.parquet"]),
        "a mistyped controller",
    );
    assert!(e.contains("--controller: no such file: polcy.safetensors"), "{e}");
    let e = fails(irl(&["plot", "curves", "runs/nothere"]), "plot of a mistyped directory");
    assert!(e.contains("runs/nothere: no such directory"), "{e}");
    let file = write(tmp.path(), "a-file", "");
    let job = write(tmp.path(), "job.toml", irl_tests::TINY_JOB);
    let e = fails(irl(&["run", job.to_str().unwrap(), "--out", file.to_str().unwrap()]), "run --out FILE");
    assert!(e.contains("exists and is not a directory"), "{e}");
    assert_reads_well(&e, "run --out FILE");
}

#[test]
fn the_web_consoles_port_is_told_from_the_grpc_one() {
    let tmp = TempDir::new("errors-console-port");
    let console = format!("127.0.0.1:{}", irl_tests::free_port());
    let log = tmp.path().join("server.log");
    let server = Server::start_at(&tmp.path().join("data"), "127.0.0.1:0", &["--http-listen", &console], Some(&log));
    irl_tests::wait_listening(&console);
    for args in [vec!["jobs"], vec!["watch", "job-000001"], vec!["cancel", "job-000001"]] {
        let mut args = args.clone();
        let url = format!("http://{console}");
        args.extend(["--server", &url]);
        let e = fails(irl(&args), "the console's port");
        assert!(e.contains("this is the web console's port (HTTP, for a browser), not the gRPC one"), "{args:?}: {e}");
        assert!(!e.contains("TLS"), "{e}");
        assert_reads_well(&e, "the console's port");
    }
    ok(server.irl(&["jobs"]), "the gRPC port still serves");
    // The server's log gives the console's address as a URL.
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(text.contains(&format!("web console at http://{console}/")), "{text}");
}

#[test]
fn a_demo_recording_that_misses_its_minimum_says_the_number() {
    let tmp = TempDir::new("errors-demos");
    let job = write(tmp.path(), "job.toml", irl_tests::TINY_JOB);
    let trained = tmp.path().join("trained");
    ok(irl(&["run", job.to_str().unwrap(), "--out", trained.to_str().unwrap()]), "a tiny job");
    let policy = trained.join("policy.safetensors");
    let out = tmp.path().join("d.safetensors");
    let e = fails(
        irl(&[
            "demos",
            "record",
            "--policy",
            policy.to_str().unwrap(),
            "--env",
            "CartPole-v1",
            "--episodes",
            "2",
            "--min-return",
            "600",
            "--out",
            out.to_str().unwrap(),
        ]),
        "an unreachable minimum return",
    );
    assert!(e.contains("the minimum return 600 "), "{e}");
    assert_reads_well(&e, "an unreachable minimum return");
}

#[test]
fn start_up_errors_are_one_line_without_a_backtrace() {
    let tmp = TempDir::new("errors-startup");
    let run = |name: &str, args: &[&str]| {
        let out = Command::new(bin(name)).args(args).env("RUST_BACKTRACE", "1").output().unwrap();
        assert_eq!(out.status.code(), Some(1), "{name} {args:?}");
        String::from_utf8(out.stderr).unwrap()
    };
    let data = tmp.path().join("data");
    let data = data.to_str().unwrap();
    let e = run("irl-server", &["--data-dir", data, "--tls-cert", "/nonexistent.pem", "--tls-key", "/nonexistent.key"]);
    assert!(e.starts_with("error: --tls-cert: cannot read /nonexistent.pem"), "{e}");
    assert!(!e.contains("listening"), "the port was taken before the flags were checked: {e}");
    assert_reads_well(&e, "irl-server --tls-cert");

    // A token no client could send is refused at start, by both ends.
    let bad = write(tmp.path(), "bad-token", "clienttokenclienttoken\u{1}");
    let worker = write(tmp.path(), "worker-token", "workertokenworkertoken");
    let e = run(
        "irl-server",
        &["--data-dir", data, "--client-token-file", bad.to_str().unwrap(), "--worker-token-file", worker.to_str().unwrap()],
    );
    assert!(e.contains("client token: the token must be printable ASCII"), "{e}");
    let accented = write(tmp.path(), "accented-token", "wörkertokenworkertoken");
    let e = run("irl-worker", &["--server", "127.0.0.1:9", "--token-file", accented.to_str().unwrap()]);
    assert!(e.contains("--token-file") && e.contains("printable ASCII"), "{e}");
    assert_reads_well(&e, "irl-worker --token-file");

    // A data directory in use is found before the port is taken.
    let first = Server::start(&tmp.path().join("busy"));
    let busy = tmp.path().join("busy");
    let second = Command::new(bin("irl-server"))
        .args(["--listen", "127.0.0.1:0", "--print-address", "--data-dir", busy.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(second.status.code(), Some(1));
    assert!(second.stdout.is_empty(), "printed before failing: {}", String::from_utf8_lossy(&second.stdout));
    let e = String::from_utf8(second.stderr).unwrap();
    assert!(e.contains("--data-dir") && e.contains("in use by another process"), "{e}");
    assert!(!e.contains("listening"), "{e}");
    drop(first);

    // --listen takes a host name, and says what it wants when it gets none.
    let named = Server::start_at(&tmp.path().join("named"), "localhost:0", &[], None);
    ok(named.irl(&["jobs"]), "a server listening on localhost:0");
    let refused = Command::new(bin("irl-server")).args(["--data-dir", data, "--listen", "127.0.0.1"]).output().unwrap();
    assert!(!refused.status.success());
    let e = String::from_utf8(refused.stderr).unwrap();
    assert!(e.contains("'127.0.0.1' is not an address: give an IP address and port such as 127.0.0.1:50051"), "{e}");

    // The device: this machine's, printed; a GPU it lacks, refused before
    // the port is taken, saying why (the loader's words, or no driver).
    let cpu = Command::new(bin("irl-server")).args(["--print-device", "--device", "cpu"]).output().unwrap();
    assert_eq!((cpu.status.code(), String::from_utf8(cpu.stdout).unwrap().as_str()), (Some(0), "cpu\n"));
    let gpu = Command::new(bin("irl-server")).args(["--print-device", "--device", "cuda:63"]).output().unwrap();
    if !gpu.status.success() {
        let e = run("irl-server", &["--data-dir", data, "--device", "cuda:63", "--print-address"]);
        assert!(e.starts_with("error: --device cuda:63: "), "{e}");
        assert!(e.contains("CUDA is not available") || e.contains("CUDA device(s)"), "{e}");
        assert!(!e.contains("listening"), "{e}");
        assert_reads_well(&e, "irl-server --device");
    }
}
