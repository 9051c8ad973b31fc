//! The Python package (python/, installed into the test venv by
//! scripts/setup.sh) against the real server: its worker stepping
//! gymnasium's own environments, a fleet of both workers (each running the
//! jobs of its own namespace), its client (with tokens and
//! TLS too), and its numpy
//! policy and reward runtime against the Rust side's numbers.

use std::path::Path;
use std::process::Command;

use irl_tests::*;

fn run_python(args: &[&str], what: &str) -> String {
    run_python_on(args, what, TINY_JOB)
}

/// `run_python` whose tiny job (sdk_checks.py's TINY) is `tiny`: the
/// external CartPole where only the Python worker serves it.
fn run_python_on(args: &[&str], what: &str, tiny: &str) -> String {
    let output = Command::new(python()).args(args).env("IRL_TINY_JOB", tiny).output().expect("run python");
    let out = ok(output, what);
    eprintln!("{out}");
    out
}

/// A Python worker serving `env` (ID=module:Class) from tests/python/.
fn worker_of_tests_envs(server: &Server, env: &str) -> Proc {
    Proc(
        Command::new(python())
            .args(["-m", "irl.worker", "--server", &server.url, "--env", env, "--log-level", "error"])
            .env("PYTHONPATH", python_script(""))
            .spawn()
            .unwrap(),
    )
}

fn submit(server: &Server, dir: &Path, name: &str, toml: &str) -> String {
    let job = write(dir, name, toml);
    ok(server.irl(&["submit", job.to_str().unwrap()]), "submit").trim().to_string()
}

/// The summary.json of `toml`'s job, run to its end.
fn finished_summary(server: &Server, dir: &Path, toml: &str) -> serde_json::Value {
    let id = submit(server, dir, "job.toml", toml);
    let out = dir.join("out");
    export(server, &id, &out);
    read_json(&out.join("summary.json"))
}

fn export(server: &Server, id: &str, out: &Path) {
    ok(server.irl(&["watch", id, "--json"]), "watch");
    ok(server.irl(&["export", id, "--out", out.to_str().unwrap()]), "export");
}

const GYMNASIUM_CARTPOLE: &str = "id = \"external:CartPole-v1\"\nmax_episode_steps = 500\n\
    observation_space = { type = \"box\", low = [-4.8, -inf, -0.42, -inf], high = [4.8, inf, 0.42, inf] }\n\
    action_space = { type = \"discrete\", n = 2 }\n";

#[test]
fn gail_learns_gymnasium_cartpole_served_only_by_the_python_worker() {
    let tmp = TempDir::new("py-gail");
    let server = Server::start(&tmp.path().join("data"));
    let demos = {
        let _rust = server.worker(2);
        make_demos(&server, tmp.path(), 10)
    };
    let _python = server.python_worker(2, &["CartPole-v1"]);
    let job = GAIL_JOB.replace("DEMOS", demos.to_str().unwrap()).replace("id = \"CartPole-v1\"\n", GYMNASIUM_CARTPOLE);
    let id = submit(&server, tmp.path(), "gail.toml", &job);
    let out = tmp.path().join("out");
    export(&server, &id, &out);
    let summary = read_json(&out.join("summary.json"));
    let normalized = summary["final_normalized_return"].as_f64().unwrap();
    eprintln!(
        "GAIL on gymnasium CartPole-v1 via the Python worker: final {:.1} ({normalized:.3} normalized) on unseen seeds, {} env steps, {:.1} s",
        summary["final_return_mean"],
        summary["env_steps"],
        summary["wall_seconds"].as_f64().unwrap()
    );
    assert!(normalized >= 0.95, "{summary}");
    assert!(summary["epic_not_measured"].as_str().unwrap().contains("external"), "{summary}");
}

#[test]
fn a_rust_and_a_python_worker_each_run_the_jobs_of_their_own_namespace() {
    let tmp = TempDir::new("py-mixed");
    let log = tmp.path().join("server.log");
    let server = Server::start_at(&tmp.path().join("data"), "127.0.0.1:0", &[], Some(&log));
    // The Python worker serves gymnasium's CartPole-v1 as
    // external:CartPole-v1: a job of the built-in CartPole-v1 waits for a
    // Rust worker rather than run on it.
    let python = server.python_worker(1, &["CartPole-v1"]);
    let job = TINY_JOB.replace("max_iterations = 2", "max_iterations = 6").replace("envs_per_task = 2", "envs_per_task = 1");
    let builtin = submit(&server, tmp.path(), "job.toml", &job);
    server.jobs_line_saying(&builtin, "waiting for a worker that serves CartPole-v1", std::time::Duration::from_secs(30));
    // A Rust worker comes: each job runs on the fleet that serves its name.
    let rust = server.worker(1);
    let external = submit(&server, tmp.path(), "external.toml", &job.replace("id = \"CartPole-v1\"\n", GYMNASIUM_CARTPOLE));
    for id in [&builtin, &external] {
        let watched = ok(server.irl(&["watch", id, "--json"]), "watch");
        assert!(watched.contains("succeeded"), "{watched}");
    }
    for mut worker in [rust, python] {
        let pid = worker.0.id().to_string();
        Command::new("kill").args(["-TERM", &pid]).status().unwrap();
        let _ = worker.0.wait();
    }
    std::thread::sleep(std::time::Duration::from_millis(300));
    let text = std::fs::read_to_string(&log).unwrap();
    let done: Vec<u64> = text
        .lines()
        .filter(|l| l.contains("worker disconnected"))
        .filter_map(|l| l.split("tasks_done=").nth(1)?.split_whitespace().next()?.parse().ok())
        .collect();
    eprintln!("tasks done by the Rust and the Python worker: {done:?}");
    assert_eq!(done.len(), 2, "{text}");
    assert!(done.iter().all(|n| *n > 0), "a worker of the fleet did no task: {done:?}");
}

#[test]
fn the_python_client_submits_watches_exports_and_names_bad_fields() {
    let tmp = TempDir::new("py-client");
    let server = Server::start(&tmp.path().join("data"));
    let _worker = server.worker(2);
    run_python(&[python_script("sdk_checks.py").to_str().unwrap(), "client", &server.url, tmp.path().to_str().unwrap()], "client checks");
}

#[test]
fn the_python_client_and_worker_use_tokens_and_mutual_tls() {
    let tmp = TempDir::new("py-secure");
    let pki = make_pki(tmp.path());
    let (client_token, worker_token) = ("client-token-0123456789abcdef", "worker-token-0123456789abcdef");
    let client_file = write(tmp.path(), "client.token", client_token);
    let worker_file = write(tmp.path(), "worker.token", worker_token);
    let p = |path: &Path| path.to_str().unwrap().to_string();
    let server = Server::start_with(
        &tmp.path().join("data"),
        &[
            "--client-token-file",
            &p(&client_file),
            "--worker-token-file",
            &p(&worker_file),
            "--tls-cert",
            &p(&pki.server_cert),
            "--tls-key",
            &p(&pki.server_key),
            "--tls-client-ca",
            &p(&pki.ca),
        ],
    );
    let url = server.url.replace("http://", "https://");

    // The worker with the client's token is refused for good: it exits.
    let wrong = Command::new(python())
        .args(["-m", "irl.worker", "--server", &url, "--env", "CartPole-v1", "--token-file", &p(&client_file)])
        .args(["--tls-ca", &p(&pki.ca), "--tls-cert", &p(&pki.worker_cert), "--tls-key", &p(&pki.worker_key)])
        .output()
        .expect("run the Python worker");
    let stderr = String::from_utf8_lossy(&wrong.stderr);
    assert!(!wrong.status.success() && stderr.contains("client token"), "{stderr}");

    let tls = ["--tls-ca", &p(&pki.ca), "--tls-cert", &p(&pki.worker_cert), "--tls-key", &p(&pki.worker_key)];
    let _worker = Proc(
        Command::new(python())
            .args(["-m", "irl.worker", "--server", &url, "--env", "CartPole-v1", "--slots", "2", "--log-level", "warning"])
            .args(["--token-file", &p(&worker_file)])
            .args(tls)
            .spawn()
            .expect("start the Python worker"),
    );
    let script = python_script("sdk_checks.py");
    // Only the Python worker runs here: the job names its CartPole.
    let tiny = TINY_JOB.replace("id = \"CartPole-v1\"\n", GYMNASIUM_CARTPOLE);
    run_python_on(
        &[script.to_str().unwrap(), "secure", &url, &p(&pki.ca), client_token, worker_token],
        "the client over TLS with tokens",
        &tiny,
    );
}

/// A tiny job's policy, exported.
fn trained_policy(server: &Server, dir: &Path, env: &str, normalize: bool) -> std::path::PathBuf {
    let job = TINY_JOB.replace("CartPole-v1", env) + &format!("[policy]\nnormalize_observations = {normalize}\n");
    let name = format!("{env}-{normalize}");
    let id = submit(server, dir, &format!("{name}.toml"), &job);
    let out = dir.join(&name);
    export(server, &id, &out);
    out.join("policy.safetensors")
}

/// A short off-policy job: one actor of 50-step stretches (a slot for it
/// and one for the evaluations), 1,500 env steps, small networks.
fn off_policy_job(algo: &str, env: &str, top: &str, tables: &str) -> String {
    format!(
        "algo = \"{algo}\"\n{top}seed = 1\n[env]\nid = \"{env}\"\n[rollout]\nnum_envs = 1\nenvs_per_task = 1\nsteps_per_env = 50\n\
         [train]\nmax_iterations = 30\n[eval]\nepisodes = 2\nfinal_episodes = 2\nrandom_episodes = 2\n[policy]\nhidden = [16]\n\
         [sac]\nlearning_starts = 500\ncritic_hidden = [16]\nbatch_size = 32\n{tables}"
    )
}

fn record(policy: &Path, env: &str, out: &Path) {
    let (policy, out) = (policy.to_str().unwrap(), out.to_str().unwrap());
    ok(irl(&["demos", "record", "--policy", policy, "--env", env, "--episodes", "3", "--seed", "4", "--out", out]), "record");
}

#[test]
fn the_numpy_runtime_computes_the_rust_policies_log_probs_and_learned_rewards() {
    let tmp = TempDir::new("py-parity");
    let server = Server::start(&tmp.path().join("data"));
    let _worker = server.worker(2);
    let checks = python_script("sdk_checks.py");
    let checks = checks.to_str().unwrap();
    for (env, normalize) in [("CartPole-v1", false), ("CartPole-v1", true), ("Pendulum-v1", false), ("Pendulum-v1", true)] {
        let policy = trained_policy(&server, tmp.path(), env, normalize);
        let demos = tmp.path().join(format!("{env}-{normalize}.safetensors"));
        record(&policy, env, &demos);
        run_python(&[checks, "policy", policy.to_str().unwrap(), demos.to_str().unwrap()], "policy parity");
    }
    // A SAC policy: a Gaussian squashed into Pendulum's bounds by tanh.
    let sac = submit(&server, tmp.path(), "sac.toml", &off_policy_job("rl", "Pendulum-v1", "optimizer = \"sac\"\n", ""));
    let out = tmp.path().join("sac");
    export(&server, &sac, &out);
    let demos = tmp.path().join("sac-demos.safetensors");
    record(&out.join("policy.safetensors"), "Pendulum-v1", &demos);
    run_python(&[checks, "policy", out.join("policy.safetensors").to_str().unwrap(), demos.to_str().unwrap()], "squashed policy parity");

    // A policy that reads uav-landing's camera through its convolutional
    // encoder, with the state's running statistics.
    let camera = "[env]\nid = \"uav-landing\"\ncamera = { width = 24, height = 24 }\n";
    let job = TINY_JOB.replace("[env]\nid = \"CartPole-v1\"\n", camera) + "[policy]\nnormalize_observations = true\n";
    let id = submit(&server, tmp.path(), "camera.toml", &job);
    let out = tmp.path().join("camera");
    export(&server, &id, &out);
    let (policy, demos) = (out.join("policy.safetensors"), tmp.path().join("camera-demos.safetensors"));
    let (policy, demos) = (policy.to_str().unwrap(), demos.to_str().unwrap());
    let option = r#"camera={"width":24,"height":24}"#;
    let recorded = ["demos", "record", "--policy", policy, "--env", "uav-landing", "--option", option, "--episodes", "2", "--out", demos];
    ok(irl(&recorded), "record from the camera");
    run_python(&[checks, "policy", policy, demos], "camera policy parity");

    // Learned rewards of each kind, on demos of a CartPole policy.
    let demos = tmp.path().join("CartPole-v1-true.safetensors");
    let demos_table = format!("[demos]\npath = \"{}\"\n", demos.display());
    let dac = off_policy_job("dac", "CartPole-v1", "", &demos_table);
    // IQ-Learn's reward is its critics and policy (reward.safetensors as the server writes it).
    let iq_learn = off_policy_job("iq_learn", "CartPole-v1", "", &format!("{demos_table}[iq_learn]\nmode = \"online\"\n"));
    let kinds = [
        ("gail", ""),
        ("airl", ""),
        ("airl", "[airl]\nstate_only = true\n"),
        ("airl", "[airl]\nabsorbing = true\n"),
        ("gcl", ""),
        ("dac", ""),
        ("iq_learn", ""),
    ];
    for (algo, extra) in kinds {
        let job = match algo {
            "dac" => dac.clone(),
            "iq_learn" => iq_learn.clone(),
            _ => TINY_JOB.replace("\"rl\"", &format!("\"{algo}\"")) + &format!("[demos]\npath = \"{}\"\n{extra}", demos.display()),
        };
        let name = format!("{algo}-{}", extra.len());
        let id = submit(&server, tmp.path(), &format!("{name}.toml"), &job);
        let out = tmp.path().join(&name);
        export(&server, &id, &out);
        let (reward, scores) = (out.join("reward.safetensors"), out.join("scores.csv"));
        ok(
            irl(&["demos", "score", demos.to_str().unwrap(), "--reward", reward.to_str().unwrap(), "--out", scores.to_str().unwrap()]),
            "score",
        );
        let score = ok(irl(&["reward", "score", reward.to_str().unwrap(), "--demos", demos.to_str().unwrap()]), "reward score");
        let args = [checks, "reward", reward.to_str().unwrap(), scores.to_str().unwrap(), demos.to_str().unwrap(), score.as_str()];
        run_python(&args, "reward parity");
    }
    // A reader that stops early (`irl demos score ... | head`) is no error.
    let reward = tmp.path().join("gail-0").join("reward.safetensors");
    let mut score = Command::new(bin("irl"))
        .args(["demos", "score", demos.to_str().unwrap(), "--reward", reward.to_str().unwrap()])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(score.stdout.take());
    let output = score.wait_with_output().unwrap();
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
}

#[test]
fn a_job_flies_the_airsim_adapter_against_the_msgpack_rpc_stand_in() {
    use std::io::BufRead;
    let tmp = TempDir::new("py-airsim");
    // The stand-in's clock runs 100 times faster than the wall, and the
    // adapter steps it in lock-step: a step is 0.99 ms of wall time.
    let mut standin = Proc(
        Command::new(python())
            .args([python_script("airsim_standin.py").to_str().unwrap(), "0", "--clock-speed", "100"])
            .stdout(std::process::Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let mut first = String::new();
    std::io::BufReader::new(standin.0.stdout.as_mut().unwrap()).read_line(&mut first).unwrap();
    let port: u16 =
        first.trim().strip_prefix("listening on ").and_then(|p| p.parse().ok()).unwrap_or_else(|| panic!("stand-in said {first:?}"));

    let server = Server::start(&tmp.path().join("data"));
    // The worker fixes its simulator's port, as one worker per simulator does.
    let port_option = format!("port={port}");
    let _worker = server.python_worker_with(1, &["AirSim-Landing-v0=irl.envs.airsim:AirSimLanding"], &["--option", &port_option]);
    let inf15 = ["inf"; 15].join(", ");
    let job = format!(
        "algo = \"rl\"\nseed = 1\n[env]\nid = \"external:AirSim-Landing-v0\"\nmax_episode_steps = 300\nstep_seconds = 0.00099\n\
         observation_space = {{ type = \"box\", low = [{}], high = [{inf15}] }}\n\
         action_space = {{ type = \"box\", low = [-1, -1], high = [1, 1] }}\n\
         episode_metrics = [\"success\", \"touchdown_error\"]\nlockstep = true\nclock_speed = 100.0\n\
         [rollout]\nnum_envs = 1\nsteps_per_env = 64\nenvs_per_task = 1\n[train]\nmax_iterations = 2\n\
         [eval]\nepisodes = 2\nfinal_episodes = 2\nrandom_episodes = 2\n",
        ["-inf"; 15].join(", ")
    );
    let id = submit(&server, tmp.path(), "airsim.toml", &job);
    let out = tmp.path().join("out");
    export(&server, &id, &out);
    let summary = read_json(&out.join("summary.json"));
    eprintln!("AirSim adapter job: {summary}");
    let metrics = &summary["final_episode_metrics"];
    assert!(metrics["success"].is_number() && metrics["touchdown_error"].is_number(), "{summary}");
    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    assert!(csv.lines().next().unwrap().contains("eval_success"), "{csv}");
}

#[test]
fn the_airsim_adapter_keeps_the_simulators_clock() {
    run_python(&[python_script("test_airsim_adapter.py").to_str().unwrap()], "the AirSim adapter's checks");
}

#[test]
fn the_protocol_page_examples_parse_and_its_job_table_checks() {
    let doc = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/PROTOCOL.md");
    run_python(&[python_script("protocol_examples.py").to_str().unwrap(), doc.to_str().unwrap()], "PROTOCOL.md's examples");
    let text = std::fs::read_to_string(&doc).unwrap();
    let table = text.split("```toml\n").nth(1).and_then(|rest| rest.split("```").next()).expect("a TOML example");
    let tmp = TempDir::new("protocol-toml");
    let job = write(tmp.path(), "job.toml", &format!("algo = \"rl\"\n{table}"));
    ok(irl(&["check", job.to_str().unwrap()]), "irl check of PROTOCOL.md's [env] example");
    // The camera example, in place of that table's observation space.
    let camera = text.split("```toml\n").nth(2).and_then(|rest| rest.split("```").next()).expect("the dict example");
    let declared = table.lines().map(|l| if l.starts_with("observation_space") { camera.trim() } else { l }).collect::<Vec<_>>().join("\n");
    let job = write(tmp.path(), "camera.toml", &format!("algo = \"rl\"\n{declared}\n"));
    let checked = ok(irl(&["check", job.to_str().unwrap()]), "irl check of PROTOCOL.md's camera example");
    assert!(checked.contains("[env.observation_space.spaces.camera]") && checked.contains("shape = [64, 64, 3]"), "{checked}");
}

#[test]
fn a_simulator_that_gives_a_nan_reward_fails_its_task_and_the_python_worker_stays() {
    let failed = a_bad_simulators_job_fails("CartPole-v1=odd_envs:NanReward", GYMNASIUM_CARTPOLE, "");
    assert!(failed.contains("gave a reward of nan") && failed.contains("3 times"), "{failed}");
}

/// How a tiny job in `declared` fails on a Python worker serving the
/// misbehaving `env` of tests/python/, checking the worker stays up.
fn a_bad_simulators_job_fails(env: &str, declared: &str, tables: &str) -> String {
    let tmp = TempDir::new("py-bad-sim");
    let server = Server::start(&tmp.path().join("data"));
    let mut worker = worker_of_tests_envs(&server, env);
    let id = submit(&server, tmp.path(), "job.toml", &(TINY_JOB.replace("id = \"CartPole-v1\"\n", declared) + tables));
    let failed = fails(server.irl(&["watch", &id, "--json"]), &format!("watch of a job on {env}"));
    assert!(worker.0.try_wait().unwrap().is_none(), "the worker exited over one bad task");
    failed
}

#[test]
fn a_jobs_time_limit_holds_past_gymnasiums_registered_one() {
    let tmp = TempDir::new("py-time-limit");
    let server = Server::start(&tmp.path().join("data"));
    let _worker = server.python_worker(1, &["Pendulum-v1"]);
    // gymnasium registers Pendulum-v1 with 200 steps; the job asks for 300.
    let declared = "id = \"external:Pendulum-v1\"\nmax_episode_steps = 300\n\
        observation_space = { type = \"box\", low = [-1, -1, -8], high = [1, 1, 8] }\n\
        action_space = { type = \"box\", low = [-2], high = [2] }\n";
    let job = TINY_JOB
        .replace("id = \"CartPole-v1\"\n", declared)
        .replace("steps_per_env = 64", "episodes_per_env = 1")
        .replace("max_iterations = 2", "max_iterations = 1");
    let summary = finished_summary(&server, tmp.path(), &job);
    assert_eq!(summary["env_steps"], 4 * 300, "{summary}");
}

#[test]
fn the_python_worker_clips_box_actions_to_the_bounds_and_sends_them_unclipped() {
    run_python(&[python_script("sdk_checks.py").to_str().unwrap(), "clipping"], "the worker's action clipping");
}

#[test]
fn the_python_worker_exits_naming_an_env_it_cannot_make() {
    let tmp = TempDir::new("py-bad-env");
    let server = Server::start(&tmp.path().join("data"));
    // A typo of a gymnasium id, and a module that is not there.
    for (env, says) in [("CartPol-v1", "did you mean CartPole-v1?"), ("Mine-v0=no_such_module:make", "No module named 'no_such_module'")] {
        let mut worker = Command::new(python())
            .args(["-m", "irl.worker", "--server", &server.url, "--env", env])
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("start the Python worker");
        // Before, it connected and served nothing: it must end by itself.
        let deadline = std::time::Instant::now() + WAIT;
        while worker.try_wait().unwrap().is_none() {
            if std::time::Instant::now() > deadline {
                let _ = worker.kill();
                panic!("the worker given --env {env} is still running after {WAIT:?}");
            }
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
        let output = worker.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr);
        eprintln!("--env {env}: {stderr}");
        assert!(!output.status.success() && stderr.contains(&format!("--env {env}")) && stderr.contains(says), "{stderr}");
    }
    let workers = ok(server.irl(&["workers"]), "workers");
    assert!(!workers.contains("CartPol"), "{workers}");
}

#[test]
fn the_python_watch_yields_each_update_once_across_a_server_restart() {
    use std::io::BufRead;
    let tmp = TempDir::new("py-watch");
    let (data, addr) = (tmp.path().join("data"), format!("127.0.0.1:{}", free_port()));
    let mut server = Server::start_at(&data, &addr, &[], None);
    // No worker: the job waits, unchanged, while the server restarts.
    let id = submit(&server, tmp.path(), "job.toml", TINY_JOB);
    let mut watch = Proc(
        Command::new(python())
            .args([python_script("sdk_checks.py").to_str().unwrap(), "watch", &server.url, &id])
            .env("IRL_TINY_JOB", TINY_JOB)
            .stdout(std::process::Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let mut lines = std::io::BufReader::new(watch.0.stdout.take().unwrap()).lines();
    let first = lines.next().expect("a first update").unwrap();
    terminate("irl-server", &mut server.proc.0);
    let server = Server::start_at(&data, &addr, &[], None);
    // Give the watch time to reconnect to the job as it was, then let it run.
    std::thread::sleep(std::time::Duration::from_secs(3));
    let _worker = server.worker(2);
    let mut updates = vec![first];
    updates.extend(lines.map(Result::unwrap));
    assert!(watch.0.wait().unwrap().success(), "the watch failed");
    eprintln!("{} updates:\n{}", updates.len(), updates.join("\n"));
    assert!(updates.last().unwrap().contains("JOB_STATE_SUCCEEDED"), "{updates:?}");
    let repeated = updates.windows(2).filter(|w| w[0] == w[1]).count();
    assert_eq!(repeated, 0, "watch() yielded an update twice in a row:\n{}", updates.join("\n"));
}

const PIXEL_SIDE: &str = "id = \"external:PixelSide-v0\"\nmax_episode_steps = 16\n\
    observation_space = { type = \"dict\", spaces = { camera = { type = \"box\", low = 0, high = 255, shape = [4, 4, 1], dtype = \"uint8\" }, state = { type = \"box\", low = [-1, -1], high = [1, 1] } } }\n\
    action_space = { type = \"discrete\", n = 2 }\n";

/// The 4x4 frame is too small for the default encoder ("small" needs 24
/// pixels): one 2x2 convolution of 8 channels.
const FOUR_PIXEL_ENCODER: &str = "\n[policy]\nencoder = { layers = [{ channels = 8, kernel = 2, stride = 1 }], features = 16 }\n";

#[test]
fn a_policy_learns_from_a_camera_frame_in_a_dict_served_by_the_python_worker() {
    let tmp = TempDir::new("py-pixels");
    let server = Server::start(&tmp.path().join("data"));
    let _worker = worker_of_tests_envs(&server, "PixelSide-v0=camera_envs:PixelSide");
    // Only the frame says which action pays: 16 a episode if it is read
    // (flattened in key order: camera before state), 8 by chance.
    let job = TINY_JOB
        .replace("id = \"CartPole-v1\"\n", PIXEL_SIDE)
        .replace("max_iterations = 2", "max_iterations = 12")
        .replace("final_episodes = 2", "final_episodes = 20")
        + FOUR_PIXEL_ENCODER;
    let summary = finished_summary(&server, tmp.path(), &job);
    let final_return = summary["final_return_mean"].as_f64().unwrap_or_else(|| panic!("{summary}"));
    eprintln!("pixels: final return {final_return} after {} env steps", summary["env_steps"]);
    assert!(final_return >= 14.0, "return {final_return} of 16 from the pixels: {summary}");
}

#[test]
fn an_observation_missing_a_key_of_its_dict_fails_the_task_naming_it_and_the_worker_stays() {
    let failed = a_bad_simulators_job_fails("PixelSide-v0=camera_envs:PixelSideWithoutCamera", PIXEL_SIDE, FOUR_PIXEL_ENCODER);
    assert!(failed.contains("the observation has no 'camera'"), "{failed}");
}

#[test]
fn camera_demo_files_cross_between_rust_and_python_pixel_for_pixel() {
    let tmp = TempDir::new("py-camera-demos");
    let flown = tmp.path().join("flown.safetensors");
    let camera = r#"camera={"width":16,"height":12}"#;
    ok(irl(&["demos", "pilot", "--episodes", "2", "--option", camera, "--out", flown.to_str().unwrap()]), "camera demos");
    // Python reads irl's file and writes its own copy; irl reads that back.
    let again = tmp.path().join("again.safetensors");
    let script = "import sys, numpy as np\nfrom irl import demos\nd = demos.read(sys.argv[1])\n\
        demos.write(sys.argv[2], d.episodes, d.env_id, d.observation_space, d.action_space)\n\
        obs = np.concatenate([e.observations for e in d.episodes]).astype(np.float64)\n\
        print(d.observation_space.describe(), obs.shape, int(obs[:, :576].sum()), f'{obs[:, 576:].sum():.3f}')";
    let said = run_python(&["-c", script, flown.to_str().unwrap(), again.to_str().unwrap()], "irl.demos on camera demos");
    let (rust, python) = (irl_core::demos::Demos::load(&flown).unwrap(), irl_core::demos::Demos::load(&again).unwrap());
    assert_eq!(rust, python, "the copy Python wrote");
    let steps: Vec<&[f32]> = rust.episodes.iter().flat_map(|e| e.observations.chunks(586)).collect();
    let pixels: f64 = steps.iter().map(|row| row[..576].iter().map(|p| *p as f64).sum::<f64>()).sum();
    let state: f64 = steps.iter().map(|row| row[576..].iter().map(|x| *x as f64).sum::<f64>()).sum();
    let expected = format!("Dict(camera: Box(12x16x3, uint8), state: Box(10)) ({}, 586) {} {:.3}", steps.len(), pixels as i64, state);
    assert_eq!(said.trim(), expected, "what Python read");
}

#[test]
fn irl_declare_writes_tables_that_irl_check_takes_and_whose_spaces_the_python_worker_serves() {
    let tmp = TempDir::new("declare");
    let declare = |args: &[&str]| Command::new(python()).args([&["-m", "irl.declare"], args].concat()).output().expect("run python");
    let cartpole = ok(declare(&["CartPole-v1"]), "declare CartPole-v1");
    assert!(cartpole.contains("id = \"external:CartPole-v1\"\nmax_episode_steps = 500\n"), "{cartpole}");
    assert!(cartpole.contains("action_space = { type = \"discrete\", n = 2 }"), "{cartpole}");
    let pendulum = ok(declare(&["Pendulum-v1", "--option", "max_episode_steps=100"]), "declare Pendulum-v1");
    assert!(pendulum.contains("max_episode_steps = 100\nobservation_space = { type = \"box\", low = [-1, -1, -8]"), "{pendulum}");
    for (name, declared) in [("cartpole", &cartpole), ("pendulum", &pendulum)] {
        let job = write(tmp.path(), &format!("{name}.toml"), &format!("name = \"{name}\"\nalgo = \"rl\"\n{declared}"));
        ok(irl(&["check", job.to_str().unwrap()]), &format!("irl check of the declared {name}"));
    }
    let unknown = fails(declare(&["CartPol-v1"]), "declare CartPol-v1");
    assert!(
        unknown.contains("python -m irl.declare: CartPol-v1: gymnasium has no environment CartPol-v1 (did you mean CartPole-v1?)"),
        "{unknown}"
    );

    // The declared bounds are the very numbers the worker describes: the
    // server routes it the job's tasks (a mismatch would be refused).
    let server = Server::start(&tmp.path().join("data"));
    let _worker = server.python_worker(1, &["CartPole-v1"]);
    let job = format!(
        "name = \"declared\"\nalgo = \"rl\"\nseed = 1\n[train]\nmax_iterations = 2\n[rollout]\nnum_envs = 2\nenvs_per_task = 1\nsteps_per_env = 64\n\
         [eval]\nepisodes = 2\nfinal_episodes = 2\nrandom_episodes = 2\n{cartpole}"
    );
    let summary = finished_summary(&server, tmp.path(), &job);
    assert!(summary["env_steps"].as_u64().unwrap() >= 2 * 2 * 64, "{summary}");
}
