//! Mixed-initiative training through JobService.Pilot, with the scripted
//! pilot as the person (`irl pilot --scripted`): it watches a GAIL job's
//! policy fly uav-landing live, takes the controls off the pad track and
//! gives them back on it; what it flew is stored with the job, joins the
//! expert data of the next iterations, and survives a server restart.

use std::time::{Duration, Instant};

use irl_tests::*;

const JOB: &str = r#"
name = "mixed-initiative"
algo = "gail"
seed = 1

[env]
id = "uav-landing"
clock_speed = 0.0

[demos]
path = "pilot.safetensors"

[rollout]
num_envs = 4
steps_per_env = 128
envs_per_task = 4

[train]
max_iterations = 100000
checkpoint_every = 5

[eval]
episodes = 4
every = 10
final_episodes = 4
"#;

/// Waits until `irl watch --json`'s first line (the job now) reports `steps` intervention steps joined.
fn wait_for_joined(server: &Server, id: &str, steps: u64) {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let mut watch = std::process::Command::new(bin("irl"))
            .args(["watch", id, "--json", "--server", &server.url])
            .stdout(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let mut line = String::new();
        std::io::BufRead::read_line(&mut std::io::BufReader::new(watch.stdout.take().unwrap()), &mut line).unwrap();
        let _ = watch.kill();
        let _ = watch.wait();
        let joined = serde_json::from_str::<serde_json::Value>(&line).ok().and_then(|v| v["intervention_steps"].as_u64()).unwrap_or(0);
        if joined == steps {
            return;
        }
        assert!(Instant::now() < deadline, "the job joined {joined} intervention steps, not {steps}, within 60 s");
        std::thread::sleep(Duration::from_millis(300));
    }
}

#[test]
fn the_scripted_pilot_intervenes_and_its_stretches_join_the_expert_data_across_a_restart() {
    let tmp = TempDir::new("mixed");
    let data = tmp.path().join("data");
    let addr = format!("127.0.0.1:{}", free_port());
    let mut server = Server::start_at(&data, &addr, &[], None);
    let _worker = server.worker(3);
    let pilot = tmp.path().join("pilot.safetensors");
    ok(irl(&["demos", "pilot", "--episodes", "10", "--out", pilot.to_str().unwrap()]), "pilot demos");
    let job = write(tmp.path(), "job.toml", JOB);
    let id = ok(server.irl(&["submit", job.to_str().unwrap()]), "submit").trim().to_string();

    // Three live episodes at ten times real time, the pilot watching.
    let flown = ok(server.irl(&["pilot", &id, "--scripted", "--episodes", "3", "--clock-speed", "10", "--json"]), "irl pilot");
    let lines: Vec<serde_json::Value> = flown.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 4, "{flown}");
    let human: u64 = lines[..3].iter().map(|l| l["human_steps"].as_u64().unwrap()).sum();
    assert!(human > 0, "the pilot never took the controls: {flown}");
    assert_eq!(lines[3]["human_steps"].as_u64(), Some(human));
    assert!((lines[3]["human_seconds"].as_f64().unwrap() - human as f64 * 0.1 / 10.0).abs() < 1e-9);
    for l in &lines[..3] {
        assert!(l["human_steps"].as_u64().unwrap() < l["steps"].as_u64().unwrap(), "the policy flew part of every episode: {l}");
    }
    assert_eq!(lines[2]["intervention_steps"].as_u64(), Some(human));

    // Stored with the job: who flew each stretch, from which step; it took
    // over after the start and gave the controls back before the end.
    let records = read_json(&data.join("jobs").join(&id).join("interventions.json"));
    let records = records.as_array().unwrap();
    assert!(!records.is_empty());
    assert_eq!(records.iter().map(|r| r["steps"].as_u64().unwrap()).sum::<u64>(), human);
    assert!(records.iter().all(|r| r["who"] == "scripted pilot" && r["first_step"].as_u64().unwrap() > 0), "{records:?}");
    let info = ok(irl(&["demos", "info", data.join("jobs").join(&id).join("interventions.safetensors").to_str().unwrap()]), "demos info");
    assert!(info.contains(&format!("episodes: {}, steps: {human}", records.len())), "{info}");

    // They join the expert data at the next iteration, and again after a restart.
    wait_for_joined(&server, &id, human);
    terminate("irl-server", &mut server.proc.0);
    let log = tmp.path().join("restarted.log");
    let server = Server::start_at(&data, &addr, &[], Some(&log));
    let _worker = server.worker(3);
    // The resumed job reads them back from its directory and joins them
    // again (its log says so: the progress it reports could be the stored one).
    let deadline = Instant::now() + Duration::from_secs(60);
    let joined = format!("steps={human}");
    while !std::fs::read_to_string(&log).unwrap_or_default().lines().any(|l| l.contains("interventions joined") && l.contains(&joined)) {
        assert!(Instant::now() < deadline, "the resumed job did not join its {human} intervention steps within 60 s");
        std::thread::sleep(Duration::from_millis(200));
    }
    wait_for_joined(&server, &id, human);
    let records_after = read_json(&data.join("jobs").join(&id).join("interventions.json"));
    assert_eq!(records_after.as_array().unwrap().len(), records.len());
    ok(server.irl(&["cancel", &id]), "cancel");
}
