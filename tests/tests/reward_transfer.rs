//! `algo = "rl"` with `[reward] from = "job-..."`: a fresh policy trained on
//! the reward another job learned, in a changed world (LunarLander with
//! wind), its summary naming the reward's source; and the submissions that
//! cannot be, refused naming `reward.from` and why.

use irl_tests::*;

/// PPO, briefly, on `env` with its true reward: the policy that records
/// the demos (their quality is not what this test is about).
fn ppo(env: &str, options: &str) -> String {
    format!(
        "algo = \"rl\"\nseed = 2\n[env]\nid = \"{env}\"\n{options}\n[rollout]\nnum_envs = 2\nsteps_per_env = 128\nenvs_per_task = 1\n[train]\nmax_iterations = 2\n[eval]\nepisodes = 1\nfinal_episodes = 2\nrandom_episodes = 1\n"
    )
}

fn finished(server: &Server, dir: &std::path::Path, name: &str, job: &str) -> (String, std::path::PathBuf) {
    server.run_job(dir, name, job, &[])
}

#[test]
fn an_rl_job_trains_on_an_airl_reward_in_a_windy_world_and_names_it() {
    let tmp = TempDir::new("reward-transfer");
    let server = Server::start(&tmp.path().join("data"));
    let _worker = server.worker(2);
    let (ppo_id, expert) = finished(&server, tmp.path(), "expert", &ppo("LunarLander-v3", ""));
    let demos = tmp.path().join("demos.safetensors");
    let policy = expert.join("policy.safetensors");
    let record = ["demos", "record", "--policy", policy.to_str().unwrap(), "--env", "LunarLander-v3", "--episodes", "3"];
    ok(irl(&[&record[..], &["--out", demos.to_str().unwrap()]].concat()), "record");
    let airl = format!(
        "algo = \"airl\"\nseed = 3\n[env]\nid = \"LunarLander-v3\"\n[demos]\npath = \"{}\"\n[rollout]\nnum_envs = 2\nsteps_per_env = 128\nenvs_per_task = 1\n[train]\nmax_iterations = 2\n[eval]\nepisodes = 1\nfinal_episodes = 2\nrandom_episodes = 1\n[airl]\nstate_only = true\n",
        demos.display()
    );
    let (airl_id, _) = finished(&server, tmp.path(), "airl", &airl);

    // The changed world: gymnasium's wind and turbulence.
    let windy = "enable_wind = true\nwind_power = 10.0\nturbulence_power = 1.0";
    let transfer = format!("{}[reward]\nfrom = \"{airl_id}\"\n", ppo("LunarLander-v3", windy));
    let (_, out) = finished(&server, tmp.path(), "transfer", &transfer);
    let summary = read_json(&out.join("summary.json"));
    assert_eq!(summary["algo"], "rl", "{summary}");
    assert_eq!(summary["reward_from"], airl_id.as_str(), "{summary}");
    // The reward it trained on is its own reward.safetensors, and is
    // compared with the windy world's true reward like a learned one.
    assert_eq!(
        std::fs::read(out.join("reward.safetensors")).unwrap(),
        std::fs::read(tmp.path().join("airl").join("reward.safetensors")).unwrap()
    );
    assert!(summary["learned_reward_correlation"].as_f64().is_some_and(|c| (-1.0..=1.0).contains(&c)), "{summary}");
    // Its policy updates saw AIRL's g, not the environment's reward.
    let metrics = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    let header: Vec<&str> = metrics.lines().next().unwrap().split(',').collect();
    let column = header.iter().position(|c| *c == "learned_reward_mean").expect("a learned_reward_mean column");
    let means: Vec<f64> = metrics.lines().skip(1).map(|l| l.split(',').nth(column).unwrap().parse().unwrap()).collect();
    assert!(means.iter().all(|m| *m != 0.0), "learned reward means {means:?}");

    // SAC takes it too, on each minibatch it draws from the replay.
    let sac = format!(
        "algo = \"rl\"\noptimizer = \"sac\"\nseed = 5\n[env]\nid = \"LunarLander-v3\"\n{windy}\n[rollout]\nnum_envs = 1\nenvs_per_task = 1\nsteps_per_env = 50\n[train]\nmax_iterations = 6\n[sac]\nlearning_starts = 100\nbatch_size = 32\n[eval]\nepisodes = 1\nfinal_episodes = 1\nrandom_episodes = 1\n[reward]\nfrom = \"{airl_id}\"\n"
    );
    let (_, sac_out) = finished(&server, tmp.path(), "transfer-sac", &sac);
    let sac_summary = read_json(&sac_out.join("summary.json"));
    assert_eq!(sac_summary["reward_from"], airl_id.as_str(), "{sac_summary}");
    assert!(sac_summary["env_steps"].as_u64().unwrap() >= 300, "{sac_summary}");

    // Refused at submit, naming reward.from (or the choice) and why.
    let refused = |from: &str, env: &str, field: &str, what: &str| {
        let job = write(tmp.path(), "refused.toml", &format!("{}[reward]\nfrom = \"{from}\n", ppo(env, "")));
        let stderr = fails(server.irl(&["submit", job.to_str().unwrap()]), "submit");
        assert!(stderr.contains(field) && stderr.contains(what), "{from} on {env}: {stderr}");
    };
    refused("job-000099\"", "LunarLander-v3", "reward.from", "no job job-000099 on this server");
    refused(&format!("{ppo_id}\""), "LunarLander-v3", "reward.from", "has no reward.safetensors");
    refused(&format!("{airl_id}\""), "CartPole-v1", "reward.from", "the reward takes 8-dim observations, this job's environment gives 4");
    let log_d = format!("{airl_id}\"\ngail_reward = \"log_d\"");
    refused(&log_d, "LunarLander-v3", "reward.gail_reward", &format!("a function of GAIL's D, and {airl_id}'s reward is AIRL's"));
}

#[test]
fn a_reward_file_exported_from_one_server_trains_a_job_on_another() {
    let tmp = TempDir::new("reward-path");
    let (first, second) = (Server::start(&tmp.path().join("first")), Server::start(&tmp.path().join("second")));
    let _workers = (first.worker(2), second.worker(2));
    let demos = make_demos_of(&first, tmp.path(), "CartPole-v1");
    let gail = format!(
        "algo = \"gail\"\nseed = 3\n[env]\nid = \"CartPole-v1\"\n[demos]\npath = \"{}\"\n[rollout]\nnum_envs = 2\nsteps_per_env = 64\nenvs_per_task = 1\n[train]\nmax_iterations = 1\n[eval]\nepisodes = 1\nfinal_episodes = 1\nrandom_episodes = 1\n",
        demos.display()
    );
    finished(&first, tmp.path(), "gail", &gail);

    // The exported file, by a path relative to the job file, on a server
    // that never saw the GAIL job; with another function of D.
    let job = format!("{}[reward]\npath = \"gail/reward.safetensors\"\ngail_reward = \"logit\"\n", ppo("CartPole-v1", ""));
    let (_, out) = finished(&second, tmp.path(), "from-file", &job);
    let summary = read_json(&out.join("summary.json"));
    assert_eq!(summary["reward_from"], "gail/reward.safetensors", "{summary}");
    assert_eq!(std::fs::read(out.join("reward.safetensors")).unwrap(), std::fs::read(tmp.path().join("gail/reward.safetensors")).unwrap());

    // Refused naming reward.path: no such file, not a reward, another env's.
    let refused = |path: &str, env: &str, what: &str| {
        let job = write(tmp.path(), "refused.toml", &format!("{}[reward]\npath = \"{path}\"\n", ppo(env, "")));
        let stderr = fails(second.irl(&["submit", job.to_str().unwrap()]), "submit");
        assert!(stderr.contains("reward.path") && stderr.contains(what), "{path} on {env}: {stderr}");
    };
    refused("none.safetensors", "CartPole-v1", "cannot read");
    refused(demos.to_str().unwrap(), "CartPole-v1", "is no reward.safetensors");
    refused("gail/reward.safetensors", "Pendulum-v1", "the reward takes 4-dim observations, this job's environment gives 3");
    // `irl check` says the same before anything is sent.
    let job = write(
        tmp.path(),
        "check.toml",
        &format!("{}[reward]\npath = \"gail/reward.safetensors\"\nairl_reward = \"f\"\n", ppo("CartPole-v1", "")),
    );
    let stderr = fails(irl(&["check", job.to_str().unwrap()]), "check");
    assert!(stderr.contains("reward.airl_reward: \"f\" is AIRL's shaped reward"), "{stderr}");
    let job = write(tmp.path(), "check.toml", &format!("{}[reward]\npath = \"gail/reward.safetensors\"\n", ppo("Pendulum-v1", "")));
    let stderr = fails(irl(&["check", job.to_str().unwrap()]), "check");
    assert!(stderr.contains("reward.path: the reward takes 4-dim observations"), "{stderr}");
}

/// Three demos of a briefly trained policy on `env`.
fn make_demos_of(server: &Server, dir: &std::path::Path, env: &str) -> std::path::PathBuf {
    let (_, expert) = finished(server, dir, &format!("{env}-expert"), &ppo(env, ""));
    let demos = dir.join(format!("{env}-demos.safetensors"));
    let policy = expert.join("policy.safetensors");
    let record = ["demos", "record", "--policy", policy.to_str().unwrap(), "--env", env, "--episodes", "3"];
    ok(irl(&[&record[..], &["--out", demos.to_str().unwrap()]].concat()), "record");
    demos
}

/// The learned-dynamics route: a reward learned on the old purifier trains
/// a policy in a model fitted on the new purifier's logs (another fan),
/// with `[reward] from`, scored on the new purifier itself. (Refused before
/// issue 28's fix: the submit check built the learned environment without
/// its model.) Small on purpose: the route, not the learning, is checked.
#[test]
fn a_reward_from_the_old_product_trains_in_a_model_of_the_new_products_logs() {
    let tmp = TempDir::new("reward-learned-env");
    let server = Server::start(&tmp.path().join("data"));
    let _worker = server.worker(2);
    let new_fan = ["--option", "fan_max_flow=800", "--option", "fan_max_watts=90"];
    let logs = tmp.path().join("new-fan-logs.parquet");
    let record = ["logs", "record", "--env", "air-purifier", "--episodes", "20", "--seed", "3", "--out", logs.to_str().unwrap()];
    ok(irl(&[&record[..], &new_fan[..]].concat()), "logs of the new fan");
    let dynamics = format!(
        "algo = \"dynamics\"\nseed = 1\n[logs]\npath = \"{}\"\nstates = [\"voc_ppb\", \"fan_speed\", \"minutes\"]\nactions = [\"fan_command\"]\ntimestamp = \"time_s\"\ndiscrete_actions = 5\n[dynamics]\nensemble = 2\nhidden = [16]\nepochs = 5\n",
        logs.display()
    );
    finished(&server, tmp.path(), "new-fan-model", &dynamics);

    // GAIL on the old purifier, briefly.
    let demos = make_demos_of(&server, tmp.path(), "air-purifier");
    let gail = format!(
        "algo = \"gail\"\nseed = 3\n[env]\nid = \"air-purifier\"\n[demos]\npath = \"{}\"\n[rollout]\nnum_envs = 2\nsteps_per_env = 80\nenvs_per_task = 1\n[train]\nmax_iterations = 2\n[eval]\nepisodes = 1\nfinal_episodes = 1\nrandom_episodes = 1\n",
        demos.display()
    );
    let (gail_id, _) = finished(&server, tmp.path(), "old-fan-gail", &gail);
    let rl = format!(
        "algo = \"rl\"\nseed = 4\n[env]\nid = \"learned:new-fan-model/dynamics.safetensors\"\n[eval.env]\nid = \"air-purifier\"\nfan_max_flow = 800.0\nfan_max_watts = 90.0\n[rollout]\nnum_envs = 2\nsteps_per_env = 80\nenvs_per_task = 1\n[train]\nmax_iterations = 2\n[eval]\nepisodes = 1\nfinal_episodes = 2\nrandom_episodes = 1\n[reward]\nfrom = \"{gail_id}\"\n"
    );
    let (_, out) = finished(&server, tmp.path(), "new-fan-rl", &rl);
    let summary = read_json(&out.join("summary.json"));
    assert_eq!(summary["reward_from"], gail_id.as_str(), "{summary}");
    assert!(summary["final_return_mean"].as_f64().is_some_and(f64::is_finite), "scored on the new purifier: {summary}");
}
