//! Errors as a person reads them (issue 17, item 6): a status code by the
//! name the README uses, every cause said once, no `Some(..)`, no ANSI
//! escapes off a terminal, no backtrace for an ordinary start-up error, a
//! server address without a scheme accepted, and the file or flag named.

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
    for args in [vec!["jobs", "--server"], vec!["watch", "job-000001", "--server"]] {
        let mut args = args.clone();
        let url = format!("127.0.0.1:{port}");
        args.push(&url);
        let e = fails(irl(&args), "nobody listening");
        assert!(e.contains(&format!("cannot reach irl-server at 127.0.0.1:{port}: Connection refused")), "{e}");
        assert_reads_well(&e, "nobody listening");
    }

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
}
