//! What the CLI prints where nobody is at a terminal (a CI log, a pipe):
//! plain progress lines and a final line, pure JSON lines with `--json`
//! (each update once), `irl watch` of a finished job (its result on
//! stdout, the final evaluation labelled as final), `irl cancel` of one
//! that had ended (no error), the jobs table without a normalized return it
//! does not have and with the jobs that wait for workers (running, with a
//! note), `--json` listings, global server flags, help texts, Ctrl-C of a
//! watch, a cancelled job's summary, and names that cannot forge its rows.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;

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
    // After an iteration, where its time went.
    let timed = progress.iter().find(|l| l.contains("it 1/2") || l.contains("it 2/2"));
    assert!(timed.is_none_or(|l| l.contains("| s/it collect ") && l.contains(" policy ") && l.contains(" wait ")), "{stderr}");

    let json = irl(&["run", job.to_str().unwrap(), "--out", tmp.path().join("json").to_str().unwrap(), "--json"]);
    assert!(json.status.success(), "{}", String::from_utf8_lossy(&json.stderr));
    let stdout = String::from_utf8_lossy(&json.stdout);
    assert!(stdout.lines().count() >= 2, "{stdout}");
    for line in stdout.lines() {
        assert!(serde_json::from_str::<serde_json::Value>(line).is_ok_and(|v| v.is_object()), "not a JSON line: {line:?}");
    }
    assert_each_line_once(&stdout);
    // The last progress line (`irl run` ends with the summary's).
    let progress: Vec<serde_json::Value> =
        stdout.lines().map(|l| serde_json::from_str(l).unwrap()).filter(|v: &serde_json::Value| v.get("iteration").is_some()).collect();
    let last = progress.last().expect("progress lines");
    let seconds = &last["seconds"];
    for phase in ["collect", "reward_update", "policy_update", "evaluation", "checkpoint", "waiting_for_workers"] {
        assert!(seconds[phase].as_f64().is_some_and(|s| s >= 0.0), "{phase} missing from {last}");
    }
    assert!(seconds["policy_update"].as_f64().unwrap() > 0.0, "an iteration updates its policy: {last}");
}

/// No JSON line says again what the line before it said.
fn assert_each_line_once(stdout: &str) {
    let lines: Vec<&str> = stdout.lines().collect();
    for pair in lines.windows(2) {
        assert_ne!(pair[0], pair[1], "a line printed twice in:\n{stdout}");
    }
}

#[test]
fn watch_cancel_and_jobs_say_what_happened() {
    let tmp = TempDir::new("cli-service");
    let server = Server::start(&tmp.path().join("data"));
    let submit = |name: &str, toml: &str| ok(server.irl(&["submit", write(tmp.path(), name, toml).to_str().unwrap()]), "submit");

    // No worker yet: the job waits for one; it is running, and the table
    // says what it waits for.
    let id = submit("job.toml", TINY_JOB).trim().to_string();
    let line = server.jobs_line_saying(&id, "waiting for workers: none is connected", Duration::from_secs(20));
    assert_eq!(line.split_whitespace().nth(1), Some("running"), "one state everywhere: {line}");
    let listed: serde_json::Value = serde_json::from_str(&ok(server.irl(&["jobs", "--json"]), "jobs --json")).unwrap();
    assert_eq!(listed[0]["state"], "running", "{listed}");
    assert!(listed[0]["waiting_for"].as_str().is_some_and(|w| w.contains("waiting for workers")), "{listed}");
    let _worker = server.worker(1);
    ok(server.irl(&["watch", &id]), "watch to the end");

    // A finished job: watch prints how it ended on stdout (the final
    // evaluation, the env steps once); the table has no NORM for a job
    // without an expert; cancelling it says there was nothing to cancel.
    let watched = server.irl(&["watch", &id]);
    let stdout = ok(watched, "watch of a finished job");
    assert!(stdout.contains(&format!("{id} succeeded after 2 iterations")) && stdout.contains("| final return "), "{stdout}");
    assert_eq!(stdout.matches("steps").count(), 1, "{stdout}");
    let jobs = ok(server.irl(&["jobs"]), "jobs");
    let line = jobs.lines().find(|l| l.starts_with(&id)).unwrap();
    assert!(!line.contains("0.000"), "a NORM for a job with no expert: {line}");
    let nothing = ok(server.irl(&["cancel", &id]), "cancel of a finished job");
    assert!(nothing.contains(&format!("job {id} had already ended (succeeded); nothing to cancel")), "{nothing}");

    // Every view shows the final evaluation, summary.json's, as final.
    let out = tmp.path().join("export");
    ok(server.irl(&["export", &id, "--out", out.to_str().unwrap()]), "export");
    let summary = read_json(&out.join("summary.json"));
    let listed: serde_json::Value = serde_json::from_str(&ok(server.irl(&["jobs", "--json"]), "jobs --json")).unwrap();
    assert_eq!(listed[0]["eval_is_final"], true, "{listed}");
    assert_eq!(listed[0]["eval_return_mean"], summary["final_return_mean"], "{listed} against {summary}");
    let json = ok(server.irl(&["watch", &id, "--json"]), "watch --json");
    assert_each_line_once(&json);
    let last: serde_json::Value = serde_json::from_str(json.lines().last().unwrap()).unwrap();
    assert_eq!(last["eval_is_final"], true, "{json}");
    assert_eq!(last["eval_return_mean"], summary["final_return_mean"], "{json}");

    // The server flags are global: before the command too.
    let workers = ok(irl(&["--server", &server.url, "workers", "--json"]), "irl --server URL workers --json");
    let workers: serde_json::Value = serde_json::from_str(&workers).unwrap();
    assert_eq!(workers.as_array().map(Vec::len), Some(1), "{workers}");
    assert_eq!(workers[0]["slots"], 1, "{workers}");

    // A name that would forge rows in the table is refused, naming the field.
    let forged = TINY_JOB.replace("algo = \"rl\"", "name = \"a\\njob-999999 succeeded\"\nalgo = \"rl\"");
    let refused = fails(server.irl(&["submit", write(tmp.path(), "forged.toml", &forged).to_str().unwrap()]), "a name with a newline");
    assert!(refused.contains("name") && refused.contains("control character"), "{refused}");
}

#[test]
fn ctrl_c_stops_the_watch_not_the_job_and_a_cancelled_job_exports_a_summary() {
    let tmp = TempDir::new("cli-interrupt");
    let server = Server::start(&tmp.path().join("data"));
    let id = ok(server.irl(&["submit", write(tmp.path(), "job.toml", TINY_JOB).to_str().unwrap()]), "submit").trim().to_string();

    // No worker: the job runs on; the watch prints a line, then is interrupted.
    let mut watch = Command::new(bin("irl"))
        .args(["watch", &id, "--server", &server.url])
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stderr = BufReader::new(watch.stderr.take().unwrap());
    let mut first = String::new();
    stderr.read_line(&mut first).unwrap();
    assert!(first.contains(&id), "{first}");
    assert!(Command::new("kill").args(["-INT", &watch.id().to_string()]).status().unwrap().success());
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut stderr, &mut rest).unwrap();
    let status = watch.wait().unwrap();
    assert_eq!(status.code(), Some(130), "{rest}");
    assert!(rest.contains(&format!("stopped watching; job {id} goes on on the server")), "{rest}");
    let jobs = ok(server.irl(&["jobs"]), "jobs");
    assert!(jobs.lines().any(|l| l.starts_with(&id) && l.contains("running")), "{jobs}");

    // Cancelled: its export has a summary of what is known.
    ok(server.irl(&["cancel", &id]), "cancel");
    let out = tmp.path().join("export");
    ok(server.irl(&["export", &id, "--out", out.to_str().unwrap()]), "export of a cancelled job");
    let summary = read_json(&out.join("summary.json"));
    assert_eq!(summary["job_id"], id.as_str(), "{summary}");
    assert_eq!(summary["state"], "cancelled", "{summary}");
    assert!(summary["iterations"].is_u64() && summary.get("final_return_mean").is_none(), "{summary}");
}

#[test]
fn help_says_what_every_argument_is_and_hides_environment_values() {
    let help = ok(Command::new(bin("irl")).args(["jobs", "--help"]).env_remove("IRL_TLS_CA").output().unwrap(), "jobs --help");
    assert!(help.contains("[env: IRL_TLS_CA]") && !help.contains("IRL_TLS_CA="), "{help}");
    assert!(help.contains("--server <URL>") && help.contains("--json"), "{help}");
    // With IRL_SERVER set, a usage line does not make --server look required.
    let usage = Command::new(bin("irl")).args(["jobs", "--bogus"]).env("IRL_SERVER", "http://127.0.0.1:1").output().unwrap();
    let usage = String::from_utf8(usage.stderr).unwrap();
    assert!(usage.contains("Usage: irl jobs") && !usage.contains("--server"), "{usage}");
    let watch = ok(irl(&["watch", "--help"]), "watch --help");
    assert!(watch.contains("The job's id"), "{watch}");
}
