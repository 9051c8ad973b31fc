//! Off-policy jobs (`optimizer = "sac"`, `algo = "sqil"`, `"dac"`, `"iq_learn"`):
//! actor tasks on a real worker stream their environments' steps into the
//! learner, which trains SAC on the replay; SAC learns Pendulum from its
//! true reward and DAC imitates it from 10 of its episodes on gymnasium's
//! own Pendulum through the Python worker, SQIL and IQ-Learn imitate
//! CartPole from 10 demos, and a server killed mid-job (kill -9) keeps every transition it
//! had synced and finishes as well.

use std::time::{Duration, Instant};

use irl_tests::*;

/// SAC on Pendulum-v1's true reward: about 10-16k env steps and 15-30 s
/// here; stops at a 10-episode evaluation of -160.
const SAC_PENDULUM: &str = r#"
algo = "rl"
optimizer = "sac"
seed = 1
[env]
id = "Pendulum-v1"
[rollout]
num_envs = 1
envs_per_task = 1
steps_per_env = 50
[train]
max_iterations = 400
stop_at_return = -160
checkpoint_every = 10
[eval]
episodes = 10
every = 20
final_episodes = 20
[policy]
hidden = [64, 64]
activation = "relu"
[sac]
learning_starts = 1000
critic_hidden = [64, 64]
batch_size = 128
learning_rate = 0.001
[replay]
sync_seconds = 0.2
"#;

/// SQIL on CartPole-v1 from 10 demos: 5,000 env steps (about 30 s here);
/// the issue's goal is 0.95 normalized within 10,000.
const SQIL_CARTPOLE: &str = r#"
algo = "sqil"
seed = 1
[env]
id = "CartPole-v1"
[demos]
path = "DEMOS"
[rollout]
num_envs = 1
envs_per_task = 1
steps_per_env = 50
[train]
max_iterations = 100
[eval]
episodes = 20
every = 10
final_episodes = 20
[policy]
hidden = [64, 64]
activation = "relu"
[sac]
learning_starts = 500
critic_hidden = [64, 64]
batch_size = 128
learning_rate = 0.001
"#;

/// IQ-Learn on CartPole-v1 from the same 10 demos, online, SQIL's job but
/// for its learning rate and a fixed temperature: 1,100-1,200 env steps to
/// 0.95 normalized here (seeds 1-3); 5,000 steps, about 30 s, keeping the
/// best-evaluated policy. (The last policy after 3,000 steps failed some
/// unseen episodes in 2-3 runs of 7: the online learner's timing varies.)
fn iq_learn_cartpole() -> String {
    let job = SQIL_CARTPOLE
        .replace("algo = \"sqil\"", "algo = \"iq_learn\"")
        .replace("learning_rate = 0.001", "learning_rate = 0.0003")
        .replace("[train]\n", "[train]\nkeep_best = true\n");
    job + "tune_temperature = false\ninitial_temperature = 0.01\n[iq_learn]\nmode = \"online\"\n"
}

#[test]
fn sqil_and_iq_learn_imitate_cartpole_from_ten_demos_within_ten_thousand_env_steps() {
    let tmp = TempDir::new("sqil-cartpole");
    let server = Server::start(&tmp.path().join("data"));
    let _worker = server.worker(2);
    let demos = make_demos(&server, tmp.path(), 10);
    for (name, text) in [("SQIL", SQIL_CARTPOLE.to_string()), ("IQ-Learn", iq_learn_cartpole())] {
        let job = write(tmp.path(), "job.toml", &text.replace("DEMOS", demos.to_str().unwrap()));
        let id = ok(server.irl(&["submit", job.to_str().unwrap()]), "submit").trim().to_string();
        let out = tmp.path().join(name);
        let summary = finish(&server, &id, &out);
        eprintln!("{name} on CartPole-v1: {summary}");
        let normalized = summary["final_normalized_return"].as_f64().unwrap();
        assert!(normalized >= 0.95, "{name}: {normalized} normalized on 20 unseen seeds: {summary}");
        assert!(summary["env_steps"].as_u64().unwrap() <= 10_000, "{name}: {summary}");
    }
    // IQ-Learn's reward (its critics and policy) is exported and drawn
    // like the others'.
    let png = tmp.path().join("iq-reward.png");
    let dir = tmp.path().join("IQ-Learn");
    ok(server.irl(&["plot", "reward", dir.to_str().unwrap(), "--x", "s2", "--y", "s3", "--out", png.to_str().unwrap()]), "plot reward");
    assert!(std::fs::metadata(&png).unwrap().len() > 10_000);
}

fn submit(server: &Server, dir: &std::path::Path, job: &str) -> String {
    let job = write(dir, "sac.toml", job);
    ok(server.irl(&["submit", job.to_str().unwrap()]), "submit").trim().to_string()
}

fn finish(server: &Server, id: &str, out: &std::path::Path) -> serde_json::Value {
    ok(server.irl(&["watch", id, "--json"]), "watch");
    ok(server.irl(&["export", id, "--out", out.to_str().unwrap()]), "export");
    read_json(&out.join("summary.json"))
}

/// DAC on gymnasium's own Pendulum-v1 (through the Python worker) from 10
/// demos: about 7,000 env steps to 0.95 normalized (the issue's goal: 0.9
/// within 10,000; GAIL here: 61,440).
const DAC_PENDULUM: &str = r#"
algo = "dac"
seed = 1
[env]
id = "external:Pendulum-v1"
max_episode_steps = 200
observation_space = { type = "box", low = [-1, -1, -8], high = [1, 1, 8] }
action_space = { type = "box", low = [-2], high = [2] }
[demos]
path = "DEMOS"
[rollout]
num_envs = 1
envs_per_task = 1
steps_per_env = 50
[train]
max_iterations = 200
stop_at_normalized_return = 0.95
[eval]
episodes = 10
every = 20
final_episodes = 20
[policy]
hidden = [64, 64]
activation = "relu"
[sac]
learning_starts = 1000
critic_hidden = [64, 64]
batch_size = 128
learning_rate = 0.001
"#;

#[test]
fn sac_learns_pendulum_and_dac_imitates_ten_of_its_episodes_through_the_python_worker() {
    let tmp = TempDir::new("sac-dac-pendulum");
    let server = Server::start(&tmp.path().join("data"));
    // One slot for the actor, one for the evaluations.
    let rust_worker = server.worker(2);
    let id = submit(&server, tmp.path(), SAC_PENDULUM);
    let expert = tmp.path().join("expert");
    let summary = finish(&server, &id, &expert);
    eprintln!("SAC on Pendulum-v1: {summary}");
    let final_return = summary["final_return_mean"].as_f64().unwrap();
    assert!(final_return >= -200.0, "final return {final_return} on 20 unseen seeds: {summary}");
    assert_eq!(summary["replay_transitions"], summary["env_steps"], "{summary}");
    // The update-to-data ratio is honoured: the actors wait for the
    // learner, so every row's updates are updates_per_step (1) per env
    // step past learning_starts, give or take the actor's stretches (50
    // steps each) on their way: one, two at the most.
    let metrics = std::fs::read_to_string(expert.join("metrics.csv")).unwrap();
    let header: Vec<&str> = metrics.lines().next().unwrap().split(',').collect();
    let column = |name: &str| header.iter().position(|c| *c == name).unwrap();
    for row in metrics.lines().skip(1) {
        let cells: Vec<&str> = row.split(',').collect();
        let (steps, updates): (i64, i64) = (cells[column("env_steps")].parse().unwrap(), cells[column("updates")].parse().unwrap());
        let owed = (steps - 1000).max(0);
        assert!((updates - owed).abs() <= 100, "env steps {steps}, updates {updates}: {row}");
        assert!(!cells[column("updates_per_second")].is_empty(), "{row}");
    }
    // The policy lag is a TensorBoard scalar (tags are stored as text).
    let events = std::fs::read_dir(&expert).unwrap().flatten().find(|e| e.file_name().to_string_lossy().starts_with("events.out.tfevents"));
    let events = std::fs::read(events.expect("an event file among the artifacts").path()).unwrap();
    for tag in ["policy/lag_versions", "policy/lag_seconds"] {
        assert!(events.windows(tag.len()).any(|w| w == tag.as_bytes()), "no {tag} in the event file");
    }

    let demos = tmp.path().join("demos.safetensors");
    let policy = expert.join("policy.safetensors");
    let (policy, out) = (policy.to_str().unwrap(), demos.to_str().unwrap());
    let record = ["demos", "record", "--policy", policy, "--env", "Pendulum-v1", "--episodes", "10", "--min-return=-250"];
    ok(irl(&[&record[..], &["--seed", "100", "--deterministic", "--out", out]].concat()), "record demos");

    // gymnasium's Pendulum, stepped by the Python worker's actors alone.
    drop(rust_worker);
    let _python = server.python_worker(2, &["Pendulum-v1"]);
    let job = write(tmp.path(), "dac.toml", &DAC_PENDULUM.replace("DEMOS", out));
    let id = ok(server.irl(&["submit", job.to_str().unwrap()]), "submit").trim().to_string();
    let summary = finish(&server, &id, &tmp.path().join("dac"));
    eprintln!("DAC on gymnasium's Pendulum-v1 from 10 demos, through the Python worker: {summary}");
    let normalized = summary["final_normalized_return"].as_f64().unwrap();
    assert!(normalized >= 0.9, "{normalized} normalized on 20 unseen seeds: {summary}");
    assert!(summary["env_steps"].as_u64().unwrap() <= 10_000, "{summary}");
    // Its discriminator is exported as the learned reward, compared with
    // the rewards the worker reported on the final evaluation.
    assert!(tmp.path().join("dac").join("reward.safetensors").exists());
    let correlation = summary["learned_reward_correlation"].as_f64().expect("a correlation");
    eprintln!("DAC's reward against Pendulum's: correlation {correlation}");
    assert!(correlation > 0.5, "0.82 here: {summary}");
}

#[test]
fn a_server_killed_mid_job_keeps_every_synced_transition_and_finishes_as_well() {
    let tmp = TempDir::new("sac-kill9");
    let (data, log) = (tmp.path().join("data"), tmp.path().join("server.log"));
    let (addr, metrics) = (format!("127.0.0.1:{}", free_port()), format!("127.0.0.1:{}", free_port()));
    let mut server = Server::start_at(&data, &addr, &["--metrics-listen", &metrics], Some(&log));
    let _worker = server.worker(2);
    // Where the kill falls moves the run's course, so it does not stop at
    // the first evaluation over -160 (10 episodes; a lucky one has ended
    // it with a policy that failed some of the 20 unseen seeds): it runs
    // 8,000 env steps, against the 5,000-6,000 the uninterrupted job needs.
    let job = SAC_PENDULUM.replace("max_iterations = 400\nstop_at_return = -160", "max_iterations = 160");
    assert_ne!(job, SAC_PENDULUM);
    let id = submit(&server, tmp.path(), &job);

    let started = Instant::now();
    let synced = loop {
        let synced = scrape(&metrics).map_or(0.0, |t| sample(&t, "irl_replay_synced_transitions_total"));
        if synced >= 4000.0 {
            break synced as u64;
        }
        assert!(started.elapsed() < Duration::from_secs(300), "4000 transitions were not synced within 300 s");
        std::thread::sleep(Duration::from_millis(20));
    };
    let _ = server.proc.0.kill();
    let _ = server.proc.0.wait();

    let server = Server::start_at(&data, &addr, &[], Some(&log));
    let summary = finish(&server, &id, &tmp.path().join("out"));
    eprintln!("killed with {synced} transitions synced; after the restart: {summary}");
    let recovered = summary["replay_recovered_transitions"].as_u64().unwrap();
    assert!(recovered >= synced, "{recovered} transitions recovered of the {synced} synced before the kill");
    assert!(!summary["resumed_from_iterations"].as_array().unwrap().is_empty(), "{summary}");
    let final_return = summary["final_return_mean"].as_f64().unwrap();
    assert!(final_return >= -200.0, "final return {final_return} on 20 unseen seeds after the restart: {summary}");
}

#[test]
fn irl_run_refuses_an_off_policy_job_whose_actors_would_leave_no_slot_to_evaluate() {
    let tmp = TempDir::new("sac-slots");
    let job = write(tmp.path(), "sac.toml", SAC_PENDULUM);
    let out = tmp.path().join("out");
    let refused = fails(irl(&["run", job.to_str().unwrap(), "--workers", "1", "--out", out.to_str().unwrap()]), "irl run on one slot");
    assert!(refused.contains("1 actor task(s)") && refused.contains("at least 2 slots"), "{refused}");
}

#[test]
fn a_service_with_no_slot_left_for_the_evaluations_says_so_and_goes_on_once_one_connects() {
    let tmp = TempDir::new("sac-no-slot");
    let server = Server::start(&tmp.path().join("data"));
    let _actor_slot = server.worker(1);
    let id = submit(&server, tmp.path(), SAC_PENDULUM);
    // The random policy's evaluation comes first, then the actor starts and
    // the first evaluation (iteration 20) finds no slot.
    let started = Instant::now();
    loop {
        let jobs = ok(server.irl(&["jobs"]), "jobs");
        if jobs.lines().any(|l| l.starts_with(&id) && l.contains("waiting for a free slot") && l.contains("actor task")) {
            break;
        }
        assert!(started.elapsed() < Duration::from_secs(60), "no word of the missing slot within 60 s:\n{jobs}");
        std::thread::sleep(Duration::from_millis(200));
    }
    let _evaluation_slot = server.worker(1);
    let started = Instant::now();
    loop {
        let jobs = ok(server.irl(&["jobs"]), "jobs");
        if jobs.lines().any(|l| l.starts_with(&id) && !l.contains("waiting")) {
            break;
        }
        assert!(started.elapsed() < Duration::from_secs(60), "the job still waits with two slots:\n{jobs}");
        std::thread::sleep(Duration::from_millis(200));
    }
    ok(server.irl(&["cancel", &id]), "cancel");
}

/// DAC from uav-landing's 24x24 camera: the policy, the critics and the
/// discriminator read the frames through their encoders, DrQ shifts them in
/// every update, and the worker sends them packed.
const DAC_CAMERA: &str = r#"
algo = "dac"
seed = 1
[env]
id = "uav-landing"
camera = { width = 24, height = 24 }
[demos]
path = "DEMOS"
[rollout]
num_envs = 1
envs_per_task = 1
steps_per_env = 50
[train]
max_iterations = 12
[eval]
episodes = 2
every = 0
final_episodes = 2
random_episodes = 2
[policy]
hidden = [32]
activation = "relu"
[sac]
learning_starts = 300
critic_hidden = [32]
batch_size = 32
[replay]
capacity = 10000
"#;

#[test]
fn a_camera_jobs_replay_log_keeps_frames_a_byte_a_pixel() {
    let tmp = TempDir::new("dac-camera");
    let data = tmp.path().join("data");
    let server = Server::start(&data);
    let _worker = server.worker(2);
    let demos = tmp.path().join("demos.safetensors");
    let (demos, option) = (demos.to_str().unwrap(), r#"camera={"width":24,"height":24}"#);
    ok(irl(&["demos", "pilot", "--episodes", "2", "--option", option, "--out", demos]), "pilot demos");
    let id = submit(&server, tmp.path(), &DAC_CAMERA.replace("DEMOS", demos));
    let summary = finish(&server, &id, &tmp.path().join("out"));
    let steps = summary["env_steps"].as_u64().unwrap();
    assert_eq!(steps, 600, "{summary}");
    assert_eq!(summary["replay_transitions"], summary["env_steps"], "{summary}");
    // A transition's observation: 24 x 24 x 3 pixels and 10 floats, 1,768
    // bytes packed, 6,952 as floats; a record adds its segment's final
    // observation and fixed fields.
    let logs = std::fs::read_dir(data.join("jobs").join(&id).join("replay")).unwrap();
    let bytes: u64 = logs.map(|f| f.unwrap().metadata().unwrap().len()).sum();
    let per_step = bytes as f64 / steps as f64;
    eprintln!("replay log: {bytes} bytes for {steps} transitions, {per_step:.0} a step");
    assert!(per_step > 1_768.0 && per_step < 2.0 * 1_768.0, "{per_step} bytes a logged step");
}
