//! What operators and researchers look at while a job runs: the Prometheus
//! endpoints of the server and a worker (scraped twice mid-run: the counters
//! move), the job's TensorBoard event file (read back by TensorBoard's own
//! reader, every record's CRC checked), and JSON log lines with the job id
//! as a field.

use std::time::{Duration, Instant};

use irl_tests::*;

#[test]
fn metrics_move_during_a_run_and_tensorboard_reads_the_event_file() {
    let tmp = TempDir::new("observability");
    let log = tmp.path().join("server.log");
    let (server_metrics, worker_metrics) = (format!("127.0.0.1:{}", free_port()), format!("127.0.0.1:{}", free_port()));
    let server = Server::start_at(
        &tmp.path().join("data"),
        "127.0.0.1:0",
        &["--metrics-listen", &server_metrics, "--log-format", "json"],
        Some(&log),
    );
    let _worker = server.worker_with(2, &["--metrics-listen", &worker_metrics]);
    // An expert's return of 500 to normalize by: TensorBoard then has the
    // normalized return too (a job with no expert has none to show).
    let text = EXPERT_JOB.replace("stop_at_return = 500", "stop_at_return = 1000\nmax_env_steps = 40000") + "[eval]\nexpert_return = 500\n";
    let job = write(tmp.path(), "job.toml", &text);
    let id = ok(server.irl(&["submit", job.to_str().unwrap()]), "submit").trim().to_string();

    // Two scrapes a second apart while it trains.
    let started = Instant::now();
    let first = loop {
        if let Some(text) = scrape(&server_metrics).filter(|t| sample(t, "irl_env_steps_total") > 0.0) {
            break text;
        }
        assert!(started.elapsed() < Duration::from_secs(60), "no env steps counted");
        std::thread::sleep(Duration::from_millis(100));
    };
    std::thread::sleep(Duration::from_secs(1));
    let second = scrape(&server_metrics).unwrap();
    eprintln!("{second}");
    assert!(sample(&second, "irl_env_steps_total") > sample(&first, "irl_env_steps_total"));
    assert!(sample(&second, "irl_trajectories_total") > sample(&first, "irl_trajectories_total"));
    assert!(sample(&second, "irl_iterations_total") > sample(&first, "irl_iterations_total"));
    assert!(sample(&second, "irl_learner_update_seconds_count") > 0.0);
    assert!(sample(&second, "irl_policy_age_seconds_count") > 0.0);
    assert_eq!(sample(&second, "irl_workers_connected"), 1.0);
    assert_eq!(sample(&second, "irl_worker_slots"), 2.0);
    assert_eq!(sample(&second, r#"irl_jobs{state="running"}"#), 1.0);
    let worker = scrape(&worker_metrics).unwrap();
    assert!(sample(&worker, "irl_worker_env_steps_total") > 0.0 && sample(&worker, "irl_worker_tasks_total") > 0.0, "{worker}");
    assert_eq!(sample(&worker, "irl_worker_connected"), 1.0);

    ok(server.irl(&["watch", &id, "--json"]), "watch");
    let done = scrape(&server_metrics).unwrap();
    assert_eq!(sample(&done, r#"irl_jobs{state="succeeded"}"#), 1.0, "{done}");

    // The event file travels with the export; TensorBoard reads it.
    let out = tmp.path().join("out");
    ok(server.irl(&["export", &id, "--out", out.to_str().unwrap()]), "export");
    let events: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with("events.out.tfevents."))
        .collect();
    assert_eq!(events.len(), 1, "one event file in the export");
    let python = std::env::var("IRL_TEST_PYTHON").unwrap_or_else(|_| "python3".into());
    let check = std::process::Command::new(python).arg("-c").arg(READ_EVENTS).arg(&out).arg(events[0].path()).output().unwrap();
    let printed = String::from_utf8_lossy(&check.stdout);
    assert!(check.status.success(), "{printed}\n{}", String::from_utf8_lossy(&check.stderr));
    eprintln!("{printed}");
    let iterations = read_json(&out.join("summary.json"))["iterations"].as_u64().unwrap();
    assert!(printed.contains(&format!("eval/return_mean points {iterations}")), "{printed}");

    // JSON log lines, the job id a field of their own.
    let text = std::fs::read_to_string(&log).unwrap();
    let lines: Vec<serde_json::Value> =
        text.lines().map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}"))).collect();
    assert!(lines.iter().any(|l| l["message"] == "job submitted" && l["job_id"] == id.as_str()), "{text}");
    assert!(lines.iter().any(|l| l["message"] == "worker connected" && l["worker_id"].is_string()), "{text}");
}

/// Reads the event file's records by hand, checking both CRC-32Cs of every
/// one, then with TensorBoard's EventAccumulator; prints each scalar tag
/// with its number of points, and the last eval/return_mean.
const READ_EVENTS: &str = r#"
import struct, sys
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

def crc32c(data):
    crc = 0xFFFFFFFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ (0x82F63B78 if crc & 1 else 0)
    return crc ^ 0xFFFFFFFF

def masked(data):
    c = crc32c(data)
    return ((((c >> 15) | (c << 17)) & 0xFFFFFFFF) + 0xA282EAD8) & 0xFFFFFFFF

raw = open(sys.argv[2], "rb").read()
pos = records = 0
while pos < len(raw):
    header = raw[pos:pos + 8]
    (length,) = struct.unpack("<Q", header)
    (header_crc,) = struct.unpack("<I", raw[pos + 8:pos + 12])
    assert header_crc == masked(header), f"record {records}: length CRC"
    payload = raw[pos + 12:pos + 12 + length]
    (payload_crc,) = struct.unpack("<I", raw[pos + 12 + length:pos + 16 + length])
    assert payload_crc == masked(payload), f"record {records}: payload CRC"
    pos += 16 + length
    records += 1
print("records", records, "all CRCs good")

acc = EventAccumulator(sys.argv[1], size_guidance={"scalars": 0})
acc.Reload()
tags = acc.Tags()["scalars"]
for tag in ["eval/return_mean", "eval/normalized_return", "reward/loss", "reward/accuracy", "reward/learned_mean", "policy/loss", "policy/entropy", "policy/approx_kl", "throughput/env_steps_per_second"]:
    assert tag in tags, f"{tag} not in {tags}"
for tag in sorted(tags):
    print(tag, "points", len(acc.Scalars(tag)))
last = acc.Scalars("eval/return_mean")[-1]
print("last eval/return_mean", last.value, "at step", last.step)
"#;
