//! The server's disk fills up: the job that was writing fails naming the
//! full disk, a submission is refused as a resource the server ran out of
//! (not as the client's mistake), no half-written temporary file is left
//! to keep the disk full, nor a job directory of the refused submission,
//! and a job is shown failed only once the store holds that, so that it
//! stays failed across a restart.
//!
//! The disk is a small tmpfs, which needs root (mount): where the test
//! cannot mount one it says so and checks nothing.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use irl_tests::*;

/// A tmpfs of `size` mounted at `path`, unmounted on drop.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(path: &Path, size: &str) -> Option<Self> {
        std::fs::create_dir_all(path).unwrap();
        let mounted =
            Command::new("mount").args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"]).arg(path).output().ok()?.status.success();
        mounted.then(|| Self(path.to_path_buf()))
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

/// Writes `path` until the disk is full (down to single bytes).
fn fill(path: &Path) {
    let mut file = std::fs::File::create(path).unwrap();
    for chunk in [1 << 20, 4096, 1] {
        let bytes = vec![0xAAu8; chunk];
        while file.write_all(&bytes).and_then(|()| file.sync_data()).is_ok() {}
    }
}

fn temporaries(dir: &Path) -> Vec<PathBuf> {
    let mut found = Vec::new();
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let path = entry.path();
        if path.is_dir() {
            found.extend(temporaries(&path));
        } else if entry.file_name().to_string_lossy().contains(".tmp.") {
            found.push(path);
        }
    }
    found
}

fn state_line(server: &Server, id: &str) -> String {
    let jobs = ok(server.irl(&["jobs"]), "jobs");
    jobs.lines().find(|l| l.starts_with(id)).unwrap_or_default().to_string()
}

#[test]
fn a_full_disk_fails_the_writing_job_refuses_submissions_and_leaves_no_temporary_files() {
    let tmp = TempDir::new("disk-full");
    let Some(disk) = Tmpfs::mount(&tmp.path().join("disk"), "16m") else {
        eprintln!("cannot mount a tmpfs here (not root?): the disk-full test checks nothing");
        return;
    };
    let data = disk.0.join("data");
    let console = format!("127.0.0.1:{}", free_port());
    let mut server = Server::start_with(&data, &["--http-listen", console.as_str()]);
    wait_listening(&console);
    let _worker = server.worker(2);
    // A job that writes every iteration (metrics, a checkpoint).
    let long = TINY_JOB.replace("max_iterations = 2", "max_iterations = 100000\ncheckpoint_every = 1");
    let id = ok(server.irl(&["submit", write(tmp.path(), "long.toml", &long).to_str().unwrap()]), "submit").trim().to_string();
    let started = Instant::now();
    while !std::fs::read_to_string(data.join("jobs").join(&id).join("metrics.csv")).is_ok_and(|m| m.lines().count() > 3) {
        assert!(started.elapsed() < Duration::from_secs(60), "the job did not get going");
        std::thread::sleep(Duration::from_millis(100));
    }

    fill(&disk.0.join("filler"));
    // The job fails writing. It is shown failed only once the store holds
    // that (the store may have room for it in its log, or may not): until
    // then it runs, its error saying why its end waits.
    let started = Instant::now();
    let seen = loop {
        let (state, error) = job_of(&console, &id);
        if state == "failed" || error.contains("the store cannot record that yet") {
            break (state, error);
        }
        assert!(started.elapsed() < Duration::from_secs(60), "the job did not fail on the full disk: {state} {error}");
        std::thread::sleep(Duration::from_millis(200));
    };
    let refused = fails(server.irl(&["submit", write(tmp.path(), "tiny.toml", TINY_JOB).to_str().unwrap()]), "submit on a full disk");
    assert!(refused.contains("ResourceExhausted") && refused.contains("No space left"), "{refused}");
    assert_eq!(temporaries(&data), Vec::<PathBuf>::new(), "temporary files left on the full disk");
    let dirs: Vec<_> = std::fs::read_dir(data.join("jobs")).unwrap().flatten().map(|e| e.file_name()).collect();
    assert_eq!(dirs, [std::ffi::OsString::from(&id)], "the refused submission left a job directory");
    assert_eq!(ok(server.irl(&["health"]), "health on a full disk").trim(), "SERVING");

    if seen.0 == "failed" {
        // Shown failed: recorded so. A server killed now, on the full disk,
        // lists it failed when it comes back.
        let failed = fails(server.irl(&["watch", &id]), "watch of the failed job");
        assert!(failed.contains("No space left"), "{failed}");
        let _ = server.proc.0.kill();
        let _ = server.proc.0.wait();
        std::fs::remove_file(disk.0.join("filler")).unwrap();
    } else {
        assert_eq!(seen.0, "running", "{seen:?}");
        // Space comes back: the end reaches the store, and only then is
        // the job shown failed.
        std::fs::remove_file(disk.0.join("filler")).unwrap();
        let started = Instant::now();
        while job_of(&console, &id).0 != "failed" {
            assert!(started.elapsed() < Duration::from_secs(60), "the job's end was not recorded once space was back");
            std::thread::sleep(Duration::from_millis(200));
        }
        let failed = fails(server.irl(&["watch", &id]), "watch of the failed job");
        assert!(failed.contains("No space left"), "{failed}");
        let _ = server.proc.0.kill();
        let _ = server.proc.0.wait();
    }
    let restarted = Server::start(&data);
    let line = state_line(&restarted, &id);
    assert!(line.contains("failed"), "after a restart: {line}");
}

/// (state, error) of a job, from the console's JSON.
fn job_of(console: &str, id: &str) -> (String, String) {
    use std::io::Read;
    let Ok(mut stream) = std::net::TcpStream::connect(console) else { return Default::default() };
    let _ = write!(stream, "GET /api/jobs/{id} HTTP/1.1\r\nHost: {console}\r\nConnection: close\r\n\r\n");
    let mut text = String::new();
    let _ = stream.read_to_string(&mut text);
    let body = text.split_once("\r\n\r\n").map(|(_, b)| b).unwrap_or_default();
    let job: serde_json::Value = serde_json::from_str(body).unwrap_or_default();
    (job["state"].as_str().unwrap_or_default().to_string(), job["error"].as_str().unwrap_or_default().to_string())
}
