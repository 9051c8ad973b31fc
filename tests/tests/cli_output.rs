//! What the CLI prints where nobody is at a terminal (a CI log, a pipe):
//! plain progress lines and a final line, pure JSON lines with `--json`,
//! `irl watch` of a finished job, `irl cancel` of one that had ended, the
//! jobs table without a normalized return it does not have and with the
//! jobs that wait for workers, and names that cannot forge its rows.

use std::time::{Duration, Instant};

use irl_tests::*;

#[test]
fn irl_run_off_a_terminal_prints_progress_lines_and_how_it_ended_and_json_lines_are_pure() {
    let tmp = TempDir::new("cli-run");
    let job = write(tmp.path(), "job.toml", TINY_JOB);
    let run = irl(&["run", job.to_str().unwrap(), "--out", tmp.path().join("out").to_str().unwrap()]);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let stderr = String::from_utf8_lossy(&run.stderr);
    let progress: Vec<&str> = stderr.lines().filter(|l| l.starts_with('[') && l.contains(" it ")).collect();
    assert!(!progress.is_empty(), "no progress line off a terminal:\n{stderr}");
    assert!(progress.iter().all(|l| !l.contains("it 0/0")), "{stderr}");
    assert!(stderr.lines().any(|l| l.contains("succeeded after 2 iterations")), "no final line:\n{stderr}");

    let json = irl(&["run", job.to_str().unwrap(), "--out", tmp.path().join("json").to_str().unwrap(), "--json"]);
    assert!(json.status.success(), "{}", String::from_utf8_lossy(&json.stderr));
    let stdout = String::from_utf8_lossy(&json.stdout);
    assert!(stdout.lines().count() >= 2, "{stdout}");
    for line in stdout.lines() {
        assert!(serde_json::from_str::<serde_json::Value>(line).is_ok_and(|v| v.is_object()), "not a JSON line: {line:?}");
    }
}

#[test]
fn watch_cancel_and_jobs_say_what_happened() {
    let tmp = TempDir::new("cli-service");
    let server = Server::start(&tmp.path().join("data"));
    let submit = |name: &str, toml: &str| ok(server.irl(&["submit", write(tmp.path(), name, toml).to_str().unwrap()]), "submit");

    // No worker yet: the job waits for one, and the table says so.
    let id = submit("job.toml", TINY_JOB).trim().to_string();
    let started = Instant::now();
    loop {
        let jobs = ok(server.irl(&["jobs"]), "jobs");
        let line = jobs.lines().find(|l| l.starts_with(&id)).unwrap_or_default().to_string();
        if line.contains("waiting for workers: none is connected") {
            break;
        }
        assert!(started.elapsed() < Duration::from_secs(20), "never said it waits for workers: {line}");
        std::thread::sleep(Duration::from_millis(200));
    }
    let _worker = server.worker(1);
    ok(server.irl(&["watch", &id]), "watch to the end");

    // A finished job: watch prints how it ended; the table has no NORM for a
    // job without an expert; cancelling it says there was nothing to cancel.
    let watched = server.irl(&["watch", &id]);
    assert!(String::from_utf8_lossy(&watched.stderr).contains(&format!("{id} succeeded after 2 iterations")), "{watched:?}");
    let jobs = ok(server.irl(&["jobs"]), "jobs");
    let line = jobs.lines().find(|l| l.starts_with(&id)).unwrap();
    assert!(!line.contains("0.000"), "a NORM for a job with no expert: {line}");
    let nothing = fails(server.irl(&["cancel", &id]), "cancel of a finished job");
    assert!(nothing.contains("had already ended (succeeded): nothing to cancel"), "{nothing}");

    // A name that would forge rows in the table is refused, naming the field.
    let forged = TINY_JOB.replace("algo = \"rl\"", "name = \"a\\njob-999999 succeeded\"\nalgo = \"rl\"");
    let refused = fails(server.irl(&["submit", write(tmp.path(), "forged.toml", &forged).to_str().unwrap()]), "a name with a newline");
    assert!(refused.contains("name") && refused.contains("control character"), "{refused}");
}
