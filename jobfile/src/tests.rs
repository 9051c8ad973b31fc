use super::*;

const GOOD: &str = r#"
algo = "gail"
seed = 3
[env]
id = "CartPole-v1"
[ppo]
learning_rate = 0.001
[demos]
path = "demos.safetensors"
"#;

fn err(text: &str) -> SpecError {
    JobSpec::parse(text).unwrap_err()
}

fn online(spec: &JobSpec) -> &Online {
    spec.policy().and_then(PolicySpec::online).expect("an online policy job")
}

#[test]
fn parses_a_good_file_with_defaults() {
    let spec = JobSpec::parse(GOOD).unwrap();
    assert_eq!(spec.name, "gail-CartPole-v1");
    assert_eq!(spec.algo(), AlgoKind::Gail);
    let Optimizer::Ppo(ppo) = &online(&spec).optimizer else { panic!("ppo is the default optimizer") };
    assert_eq!(ppo.learning_rate, 0.001);
    assert_eq!(ppo.epochs, PpoConfig::default().epochs);
    assert_eq!(JobSpec::parse(&spec.to_toml()).unwrap(), spec);
}

#[test]
fn a_gail_job_holds_gail_and_its_optimizer_and_nothing_else() {
    let toml = JobSpec::parse(GOOD).unwrap().to_toml();
    for table in ["[gail]", "[ppo]", "[env]", "[rollout]", "[train]", "[eval]", "[policy]", "[demos]"] {
        assert!(toml.contains(table), "{table} missing from\n{toml}");
    }
    for table in ["[trpo]", "[a2c]", "[reinforce]", "[airl]", "[gcl]", "[maxent]", "[dynamics]", "[bc]", "[logs]"] {
        assert!(!toml.contains(table), "{table} in\n{toml}");
    }
    assert!(toml.starts_with("algo = \"gail\"\nname = \"gail-CartPole-v1\"\nseed = 3\noptimizer = \"ppo\"\n"), "{toml}");
}

#[test]
fn errors_name_the_field() {
    assert_eq!(err(&GOOD.replace("CartPole-v1", "CartPole-v7")).field, "env.id");
    assert_eq!(err(&GOOD.replace("learning_rate = 0.001", "learning_rate = -0.001")).field, "ppo.learning_rate");
    assert_eq!(err(&GOOD.replace("seed = 3", "seed = 3\noptimizer = \"sgd\"")).field, "optimizer");
    let trpo = GOOD.replace("seed = 3", "seed = 3\noptimizer = \"trpo\"").replace("[ppo]\nlearning_rate = 0.001\n", "");
    assert_eq!(err(&format!("{trpo}[trpo]\nmax_kl = -0.01\n")).field, "trpo.max_kl");
    let airl = GOOD.replace("\"gail\"", "\"airl\"");
    assert_eq!(err(&format!("{airl}[airl]\nlearning_rate = 0\n")).field, "airl.learning_rate");
    let rl = GOOD
        .replace("\"gail\"", "\"rl\"")
        .replace("seed = 3", "seed = 3\noptimizer = \"reinforce\"")
        .replace("[ppo]\nlearning_rate = 0.001\n", "");
    assert_eq!(err(&format!("{rl}[reinforce]\nvalue_minibatch_size = 0\n")).field, "reinforce.value_minibatch_size");
    let no_demos = GOOD.replace("\"gail\"", "\"rl\"").replace("[demos]\npath = \"demos.safetensors\"", "[bc]\nwarm_start = true");
    assert_eq!(err(&no_demos).field, "bc.warm_start");
    assert_eq!(err(&GOOD.replace("\"gail\"", "\"airl\"").replace("[demos]\npath = \"demos.safetensors\"", "")).field, "demos");
    let e = err(&GOOD.replace("learning_rate = 0.001", "learnin_rate = 0.001"));
    assert_eq!(e.field, "ppo.learnin_rate");
    assert!(e.message.contains("learnin_rate"), "{e}");
    assert!(err(&GOOD.replace("algo = \"gail\"", "")).message.contains("algo"));
    assert_eq!(err(&GOOD.replace("seed = 3", "seed = \"x\"")).field, "seed");
    assert_eq!(err(&GOOD.replace("[demos]\npath = \"demos.safetensors\"", "")).field, "demos");
    assert_eq!(err(&GOOD.replace("id = \"CartPole-v1\"", "id = \"CartPole-v1\"\ngravity = 1.0")).field, "env.gravity");
    assert_eq!(err(&format!("{GOOD}[rollout]\nnum_envs = 9\n")).field, "rollout.envs_per_task");
    assert_eq!(err(&format!("{GOOD}[policy]\nhidden = [64, 100000000]\n")).field, "policy.hidden");
    assert_eq!(err(&format!("{GOOD}[eval]\nepisodes = 4000000000\n")).field, "eval.episodes");
    assert_eq!(err(&format!("{GOOD}[gail]\nbatch_size = 100000000\n")).field, "gail.batch_size");
    assert_eq!(err(&format!("{GOOD}[train]\nstop_at_return = inf\n")).field, "train.stop_at_return");
    assert_eq!(err("algo = \"gail\"\n[env\n").field, "(file)");
    // Bounds on what the fields imply together (jobfile/src/work.rs).
    assert_eq!(err(&format!("{GOOD}[policy]\nhidden = [4096, 4096, 4096, 4096, 4096, 4096]\n")).field, "policy.hidden");
    assert_eq!(err(&format!("{GOOD}[gail]\nhidden = [4096, 4096, 4096]\n")).field, "gail.hidden");
    let long = GOOD.replace("id = \"CartPole-v1\"", "id = \"CartPole-v1\"\nmax_episode_steps = 12000000");
    assert_eq!(err(&long).field, "env.max_episode_steps");
    let episodes = format!("{GOOD}[rollout]\nnum_envs = 4096\nenvs_per_task = 4\nepisodes_per_env = 10000\n");
    assert_eq!(err(&episodes).field, "rollout.episodes_per_env");
    let uav = GOOD.replace("id = \"CartPole-v1\"", "id = \"uav-landing\"\nclock_speed = 1e-300");
    assert_eq!(err(&uav).field, "env.clock_speed");
    let forged = err(&GOOD.replace("seed = 3", "seed = 3\nname = \"x\\njob-000009  succeeded\\u001b[31m\""));
    assert_eq!(forged.field, "name", "{forged}");
}

#[test]
fn tables_of_other_algorithms_are_refused_saying_whose_they_are() {
    let e = err(&format!("{GOOD}[gcl]\nlearning_rate = 0.01\n"));
    assert_eq!(e.field, "gcl");
    assert!(e.message.contains("algo = \"gcl\""), "{e}");
    let e = err(&format!("{GOOD}[trpo]\nmax_kl = 0.02\n"));
    assert_eq!(e.field, "trpo");
    assert!(e.message.contains("optimizer = \"trpo\""), "{e}");
    let bc = GOOD.replace("\"gail\"", "\"bc\"");
    assert_eq!(err(&bc).field, "ppo", "a bc job takes no optimizer table");
    assert_eq!(err(&format!("{}[train]\nmax_iterations = 3\n", bc.replace("[ppo]\nlearning_rate = 0.001\n", ""))).field, "train");
    assert_eq!(err(&format!("{GOOD}[bc]\ngradient_steps = 10\n")).field, "bc", "a warm start says warm_start = true");
    assert_eq!(err(&format!("{GOOD}[maxent]\niterations = 3\n")).field, "maxent");
    assert!(err(&format!("{GOOD}[colour]\nred = 1\n")).message.contains("unknown field"));
}

#[test]
fn a_mistyped_top_level_key_names_every_key_the_job_reads_and_the_nearest() {
    let every = "algo, name, seed, optimizer, env, rollout, train, eval, policy, learner, demos, bc, ppo, trpo, a2c, reinforce, gail";
    for (text, typo, meant) in [
        (format!("{GOOD}[trian]\nmax_iterations = 3\n"), "trian", "train"),
        (format!("sed = 1\n{GOOD}"), "sed", "seed"),
        (format!("{GOOD}[gial]\nlearning_rate = 0.001\n"), "gial", "gail"),
    ] {
        let e = err(&text);
        assert_eq!(e.field, typo);
        assert!(e.message.contains(&format!("did you mean \"{meant}\"?")), "{e}");
        assert!(e.message.contains(&format!("a gail job reads {every}")), "{e}");
    }
    // Nothing near: no guess, the list all the same.
    let e = err(&format!("{GOOD}[colour]\nred = 1\n"));
    assert!(!e.message.contains("did you mean") && e.message.contains(every), "{e}");
    // Another kind of job reads other keys.
    let e = err("algo = \"maxent\"\nsede = 1\n[env]\nid = \"GridWorld-v0\"\n");
    assert!(e.message.contains("(did you mean \"seed\"?); a maxent job reads algo, name, seed, env, maxent"), "{e}");
    // A typo of a table this kind of job does not read is still guessed.
    let rl = "algo = \"rl\"\n[env]\nid = \"CartPole-v1\"\n[gial]\nx = 1\n";
    assert!(err(rl).message.contains("did you mean \"gail\"?"), "{}", err(rl));
}

#[test]
fn a_bad_value_names_its_field_once() {
    let e = err(&format!("{GOOD}[train]\nmax_iterations = \"x\"\n"));
    assert_eq!(e.field, "train.max_iterations");
    assert!(!e.message.contains("in `") && !e.message.contains('\n'), "{e:?}");
}

#[test]
fn old_style_files_are_told_what_to_change() {
    let e = err(&GOOD.replace("\"gail\"", "\"ppo\""));
    assert_eq!(e.field, "algo");
    assert!(e.message.contains("\"rl\""), "{e}");
}

#[test]
fn airl_shapes_with_the_optimizers_discount() {
    let airl = GOOD.replace("\"gail\"", "\"airl\"").replace("learning_rate = 0.001", "gamma = 0.9");
    let spec = JobSpec::parse(&airl).unwrap();
    let Reward::Airl(config) = &online(&spec).reward else { panic!("an AIRL job") };
    assert_eq!(config.gamma, Some(0.9), "resolved to ppo.gamma");
    assert!(spec.to_toml().contains("[airl]"));
    assert_eq!(JobSpec::parse(&spec.to_toml()).unwrap(), spec);
    let e = err(&format!("{airl}[airl]\ngamma = 0.99\n"));
    assert_eq!(e.field, "airl.gamma");
    assert!(e.message.contains("ppo.gamma = 0.9"), "{e}");
    JobSpec::parse(&format!("{airl}[airl]\ngamma = 0.9\n")).unwrap();
}

#[test]
fn airls_absorbing_state_is_off_by_default_and_its_gamma_below_one() {
    let airl = GOOD.replace("\"gail\"", "\"airl\"");
    let plain = JobSpec::parse(&airl).unwrap();
    let Reward::Airl(config) = &online(&plain).reward else { panic!("an AIRL job") };
    assert!(!config.absorbing);
    let spec = JobSpec::parse(&format!("{airl}[airl]\nabsorbing = true\nabsorbing_gamma = 0.95\n")).unwrap();
    let Reward::Airl(config) = &online(&spec).reward else { panic!("an AIRL job") };
    assert!(config.absorbing && config.absorbing_gamma == 0.95);
    assert_eq!(JobSpec::parse(&spec.to_toml()).unwrap(), spec, "written back as read");
    let e = err(&format!("{airl}[airl]\nabsorbing = true\nabsorbing_gamma = 1.0\n"));
    assert_eq!(e.field, "airl.absorbing_gamma");
    assert!(e.message.contains("must be in [0, 1), got 1"), "{e}");
}

#[test]
fn every_kind_round_trips_through_its_resolved_file() {
    let files = [
        GOOD.to_string(),
        format!("{GOOD}[bc]\nwarm_start = true\ngradient_steps = 50\n"),
        GOOD.replace("\"gail\"", "\"bc\"").replace("[ppo]\nlearning_rate = 0.001\n", "[bc]\ngradient_steps = 7\n"),
        GOOD.replace("\"gail\"", "\"gcl\"").replace("seed = 3", "seed = 3\noptimizer = \"a2c\"").replace("[ppo]", "[a2c]"),
        "algo = \"rl\"\n[env]\nid = \"Pendulum-v1\"\n[train]\nstop_at_return = -200\n".to_string(),
        "algo = \"maxent\"\nseed = 2\n[env]\nid = \"GridWorld-v0\"\nsize = 5\n".to_string(),
        DYNAMICS.to_string(),
    ];
    for file in files {
        let spec = JobSpec::parse(&file).unwrap_or_else(|e| panic!("{e}\n{file}"));
        let again = JobSpec::parse(&spec.to_toml()).unwrap_or_else(|e| panic!("{e}\n{}", spec.to_toml()));
        assert_eq!(again, spec, "{}", spec.to_toml());
    }
}

#[test]
fn switching_algorithms_keeps_the_shared_tables() {
    let spec = JobSpec::parse(&format!("{GOOD}[train]\nmax_iterations = 7\n")).unwrap();
    let p = spec.policy().unwrap();
    let bc = p.with_algo(AlgoKind::Bc).unwrap();
    assert_eq!((bc.algo(), &bc.env, &bc.demos), (AlgoKind::Bc, &p.env, &p.demos));
    let airl = bc.with_algo(AlgoKind::Airl).unwrap();
    assert!(matches!(&airl.online().unwrap().reward, Reward::Airl(a) if a.gamma == Some(0.99)), "the optimizer's γ");
    let gcl = p.with_algo(AlgoKind::Gcl).unwrap();
    assert_eq!(gcl.online().unwrap().train.max_iterations, 7);
    assert!(p.with_algo(AlgoKind::Maxent).is_err());
}

const DYNAMICS: &str = r#"
algo = "dynamics"
[logs]
path = "logs.parquet"
states = ["voc", "fan"]
actions = ["cmd"]
discrete_actions = 5
"#;

#[test]
fn dynamics_jobs_fit_logs_and_learned_envs_evaluate_on_real_ones() {
    let spec = JobSpec::parse(DYNAMICS).unwrap();
    assert_eq!(spec.name, "dynamics-logs");
    assert!(spec.env().is_none());
    assert_eq!(JobSpec::parse(&spec.to_toml()).unwrap(), spec);
    assert_eq!(err(&DYNAMICS.replace("discrete_actions = 5", "discrete_actions = 1")).field, "logs.discrete_actions");
    assert_eq!(err(&DYNAMICS.replace("logs.parquet", "logs.xlsx")).field, "logs.path");
    assert_eq!(err(&format!("{DYNAMICS}[dynamics]\nensemble = 0\n")).field, "dynamics.ensemble");
    assert_eq!(err(&format!("{DYNAMICS}[env]\nid = \"CartPole-v1\"\n")).field, "env");
    assert_eq!(err(&DYNAMICS.replace("[logs]", "[logz]")).field, "logz");
    assert_eq!(err(&format!("{GOOD}[logs]\npath = \"a.csv\"\nstates = [\"s\"]\nactions = [\"a\"]\n")).field, "logs");

    // A learned environment parses without its model; building it needs one.
    let learned = GOOD.replace("id = \"CartPole-v1\"", "id = \"learned:runs/d/dynamics.safetensors\"");
    let spec = JobSpec::parse(&learned).unwrap();
    assert_eq!(spec.name, "gail-dynamics");
    let policy = spec.policy().unwrap();
    assert_eq!(policy.env.model_path(), Some("runs/d/dynamics.safetensors"));
    assert_eq!(policy.check_model(None).err().map(|e| e.field).as_deref(), Some("env.id"));
    // The evaluation environment must be real and fit the training one.
    assert_eq!(err(&format!("{GOOD}[eval.env]\nid = \"learned:x\"\n")).field, "eval.env.id");
    assert_eq!(err(&format!("{GOOD}[eval.env]\nid = \"Pendulum-v1\"\n")).field, "eval.env");
    assert_eq!(err(&format!("{GOOD}[eval.env]\nid = \"CartPole-v1\"\nwind = 1\n")).field, "eval.env.wind");
    JobSpec::parse(&format!("{GOOD}[eval.env]\nid = \"CartPole-v1\"\nmax_episode_steps = 100\n")).unwrap();
}

#[test]
fn maxent_needs_the_gridworld() {
    assert_eq!(err("algo = \"maxent\"\n[env]\nid = \"CartPole-v1\"\n").field, "env.id");
    assert_eq!(err("algo = \"maxent\"\n[env]\nid = \"GridWorld-v0\"\n[rollout]\nnum_envs = 2\n").field, "rollout");
}

const EXTERNAL: &str = r#"
algo = "gail"
[env]
id = "external:AirSim-Quad-v0"
max_episode_steps = 300
step_seconds = 0.1
observation_space = { type = "box", low = [-inf, -inf, 0], high = [inf, inf, 1] }
action_space = { type = "box", low = [-1, -1], high = [1, 1] }
episode_metrics = ["success", "touchdown_error"]
clock_speed = 1.0
[demos]
path = "demos.safetensors"
"#;

#[test]
fn an_external_env_is_declared_in_the_job_and_round_trips() {
    let spec = JobSpec::parse(EXTERNAL).unwrap();
    let policy = spec.policy().unwrap();
    assert_eq!(policy.env.served_id(), "external:AirSim-Quad-v0", "the namespace goes on the wire");
    assert_eq!(policy.env.external_name(), Some("AirSim-Quad-v0"));
    let env = policy.check_model(None).unwrap();
    assert_eq!((env.observation_space().flat_dim(), env.action_space().describe()), (3, "Box(2)".to_string()));
    assert_eq!(env.max_episode_steps(), Some(300));
    assert_eq!(policy.env.metric_names(env.as_ref()), ["success", "touchdown_error"]);
    // The options its workers make it with: the time limit and the rest,
    // not the declaration.
    let keys: Vec<&String> = policy.env.options.keys().collect();
    assert_eq!(keys, ["clock_speed", "max_episode_steps"]);
    let toml = spec.to_toml();
    assert!(toml.contains("-inf"), "{toml}");
    assert_eq!(JobSpec::parse(&toml).unwrap(), spec);
}

#[test]
fn an_external_env_needs_its_declaration_and_only_it_has_one() {
    let without = |key: &str| {
        let kept: Vec<&str> = EXTERNAL.lines().filter(|l| !l.starts_with(key)).collect();
        err(&kept.join("\n")).field
    };
    assert_eq!(without("observation_space"), "env.observation_space");
    assert_eq!(without("action_space"), "env.action_space");
    assert_eq!(without("max_episode_steps"), "env.max_episode_steps");
    assert_eq!(err(&EXTERNAL.replace("low = [-1, -1]", "low = [-1]")).field, "env.action_space");
    assert_eq!(err(&EXTERNAL.replace("step_seconds = 0.1", "step_seconds = -1")).field, "env.step_seconds");
    assert_eq!(err(&EXTERNAL.replace("\"success\"", "\"not ok\"")).field, "env.episode_metrics");
    assert_eq!(err(&EXTERNAL.replace("external:AirSim-Quad-v0", "external:")).field, "env.id");
    let declared_builtin = GOOD.replace("id = \"CartPole-v1\"", "id = \"CartPole-v1\"\naction_space = { type = \"discrete\", n = 2 }");
    assert_eq!(err(&declared_builtin).field, "env.action_space");
    assert!(err(&GOOD.replace("CartPole-v1", "AirSim-Quad-v0")).message.contains("external:NAME"));
}

#[test]
fn an_external_env_may_observe_a_camera_frame_beside_a_vector() {
    let camera = r#"observation_space = { type = "dict", spaces = { camera = { type = "box", low = 0, high = 255, shape = [64, 64, 3], dtype = "uint8" }, state = { type = "box", low = [-1, -1], high = [1, 1] } } }"#;
    let spec =
        JobSpec::parse(&EXTERNAL.replace("observation_space = { type = \"box\", low = [-inf, -inf, 0], high = [inf, inf, 1] }", camera))
            .unwrap();
    let env = spec.policy().unwrap().check_model(None).unwrap();
    assert_eq!(env.observation_space().describe(), "Dict(camera: Box(64x64x3, uint8), state: Box(2))");
    assert_eq!(env.observation_space().flat_dim(), 64 * 64 * 3 + 2);
    let toml = spec.to_toml();
    assert!(toml.contains("shape = [64, 64, 3]") && toml.contains("dtype = \"uint8\""), "{toml}");
    assert_eq!(JobSpec::parse(&toml).unwrap(), spec);

    let refused = |declaration: &str| {
        err(&EXTERNAL.replace("observation_space = { type = \"box\", low = [-inf, -inf, 0], high = [inf, inf, 1] }", declaration))
    };
    let huge = refused(r#"observation_space = { type = "box", low = 0, high = 255, shape = [1024, 1024, 3], dtype = "uint8" }"#);
    assert_eq!(
        (huge.field.as_str(), huge.message.as_str()),
        ("env.observation_space", "shape [1024, 1024, 3] holds more than 1048576 numbers")
    );
    let wide = refused(r#"observation_space = { type = "box", low = 0, high = 255, shape = [256, 256, 3], dtype = "uint8" }"#);
    assert_eq!(wide.field, "env.observation_space");
    assert!(wide.message.contains("1..=65536 numbers, got 196608"), "{wide:?}");
    let pixel_actions = EXTERNAL.replace(
        "action_space = { type = \"box\", low = [-1, -1], high = [1, 1] }",
        r#"action_space = { type = "box", low = 0, high = 255, shape = [2, 2], dtype = "uint8" }"#,
    );
    let actions = err(&pixel_actions);
    assert_eq!(actions.field, "env.action_space");
    assert!(actions.message.contains("Discrete or a flat float32 Box, got Box(2x2, uint8)"), "{actions:?}");
}

const SAC_JOB: &str = r#"
algo = "rl"
optimizer = "sac"
[env]
id = "Pendulum-v1"
[sac]
batch_size = 128
[replay]
capacity = 50000
"#;

#[test]
fn an_off_policy_job_holds_sac_and_its_replay_and_round_trips() {
    let spec = JobSpec::parse(SAC_JOB).unwrap();
    assert_eq!(spec.algo(), AlgoKind::Rl);
    let off = spec.policy().and_then(PolicySpec::off_policy).expect("an off-policy job");
    assert_eq!((off.sac.batch_size, off.replay.capacity, off.reward.clone()), (128, 50_000, OffPolicyReward::Env));
    let toml = spec.to_toml();
    assert!(toml.contains("optimizer = \"sac\"") && toml.contains("[sac]") && toml.contains("[replay]"), "{toml}");
    assert!(!toml.contains("[ppo]"), "{toml}");
    assert_eq!(JobSpec::parse(&toml).unwrap(), spec);
}

#[test]
fn off_policy_tables_go_with_optimizer_sac_only() {
    let e = err(&SAC_JOB.replace("optimizer = \"sac\"\n", ""));
    assert_eq!(e.field, "sac", "{e}");
    assert!(e.message.contains("optimizer = \"sac\""), "{e}");
    assert_eq!(err(&format!("{SAC_JOB}[ppo]\nepochs = 2\n")).field, "ppo");
    let gail = "algo = \"gail\"\noptimizer = \"sac\"\n[env]\nid = \"Pendulum-v1\"\n[demos]\npath = \"d.safetensors\"\n";
    assert_eq!(err(gail).field, "optimizer");
    assert_eq!(err(&SAC_JOB.replace("algo = \"rl\"", "algo = \"gail\"")).field, "sac", "a gail job has no [sac]");
    assert_eq!(err(&SAC_JOB.replace("[sac]", "[rollout]\nepisodes_per_env = 1\n[sac]")).field, "rollout.episodes_per_env");
    // SAC squashes into the bounds: an unbounded action space cannot be.
    let unbounded = SAC_JOB.replace(
        "id = \"Pendulum-v1\"",
        "id = \"external:Thing\"\nmax_episode_steps = 10\nobservation_space = { type = \"box\", low = [-1], high = [1] }\naction_space = { type = \"box\", low = [-inf], high = [inf] }",
    );
    let e = err(&unbounded);
    assert!(e.field == "optimizer" && e.message.contains("infinite"), "{e}");
}

#[test]
fn a_sqil_job_is_off_policy_needs_demos_and_round_trips() {
    let text = "algo = \"sqil\"\n[env]\nid = \"CartPole-v1\"\n[demos]\npath = \"d.safetensors\"\n[sqil]\ndemo_fraction = 0.25\n";
    let spec = JobSpec::parse(text).unwrap();
    assert_eq!(spec.algo(), AlgoKind::Sqil);
    let off = spec.policy().and_then(PolicySpec::off_policy).expect("an off-policy job");
    // CartPole ends only on failure: the terminal cut, written into the job.
    assert_eq!(off.reward, OffPolicyReward::Sqil(SqilConfig { demo_fraction: 0.25, absorbing: Some(false) }));
    assert_eq!(JobSpec::parse(&spec.to_toml()).unwrap(), spec);
    assert_eq!(err("algo = \"sqil\"\n[env]\nid = \"CartPole-v1\"\n").field, "demos");
    assert_eq!(err(&text.replace("[sqil]", "[ppo]\nepochs = 2\n[sqil]")).field, "ppo");
    assert_eq!(err(&text.replace("algo = \"sqil\"", "algo = \"sqil\"\noptimizer = \"ppo\"")).field, "optimizer");
    assert_eq!(err(&text.replace("algo = \"sqil\"", "algo = \"gail\"")).field, "sqil");
}

#[test]
fn an_iq_learn_job_is_off_policy_online_or_offline_and_round_trips() {
    let text = "algo = \"iq_learn\"\n[env]\nid = \"CartPole-v1\"\n[demos]\npath = \"d.safetensors\"\n[iq_learn]\nmode = \"offline\"\n";
    let spec = JobSpec::parse(text).unwrap();
    assert_eq!(spec.algo(), AlgoKind::IqLearn);
    let off = spec.policy().and_then(PolicySpec::off_policy).expect("an off-policy job");
    assert_eq!(off.reward, OffPolicyReward::IqLearn(IqLearnConfig { mode: IqMode::Offline, ..Default::default() }));
    assert!(!off.runs_actors(), "offline: the demonstrations alone");
    assert!(spec.policy().unwrap().learns_reward());
    assert_eq!(JobSpec::parse(&spec.to_toml()).unwrap(), spec);
    let online = JobSpec::parse(&text.replace("offline", "online")).unwrap();
    assert!(online.policy().and_then(PolicySpec::off_policy).unwrap().runs_actors());
    assert_eq!(err("algo = \"iq_learn\"\n[env]\nid = \"CartPole-v1\"\n").field, "demos");
    assert_eq!(err(&text.replace("offline", "sideways")).field, "iq_learn.mode");
    assert_eq!(err(&text.replace("algo = \"iq_learn\"", "algo = \"dac\"")).field, "iq_learn");
}

#[test]
fn an_update_of_too_many_gradient_steps_is_refused_naming_its_fields() {
    // 10000 epochs of 1-step minibatches over 2,048 steps: 20M steps.
    let ppo = GOOD.replace("[ppo]\n", "[ppo]\nepochs = 10000\nminibatch_size = 1\n");
    let e = err(&ppo);
    assert_eq!(e.field, "ppo.epochs");
    assert!(e.to_string().contains("ppo.minibatch_size = 1") && e.to_string().contains("20480000 gradient steps"), "{e}");
    assert!(e.to_string().contains(&crate::work::MAX_SGD_STEPS_PER_ITERATION.to_string()), "{e}");
    // The same epochs on larger minibatches are a long update, not an absurd one.
    assert!(JobSpec::parse(&GOOD.replace("[ppo]\n", "[ppo]\nepochs = 100\nminibatch_size = 64\n")).is_ok());
    // TRPO's value fit counts too.
    let trpo = GOOD.replace("[ppo]\nlearning_rate = 0.001\n", "[trpo]\nvalue_epochs = 10000\nvalue_minibatch_size = 1\n");
    assert_eq!(err(&trpo.replace("seed = 3", "seed = 3\noptimizer = \"trpo\"")).field, "trpo.value_epochs");
}

/// GAIL's reward in a job of `env` (TOML lines of `[env]`) with `gail`
/// (lines of `[gail]`), and the job's warnings.
fn sqil_absorbing_of(env: &str, sqil: &str) -> (bool, Vec<String>) {
    let text = format!("algo = \"sqil\"\n[env]\n{env}\n[sqil]\n{sqil}\n[demos]\npath = \"demos.safetensors\"\n");
    let spec = JobSpec::parse(&text).unwrap();
    let Some(OffPolicyReward::Sqil(sqil)) = spec.policy().and_then(PolicySpec::off_policy).map(|o| &o.reward) else { panic!("a sqil job") };
    assert!(sqil.absorbing.is_some(), "the choice is made at parse");
    assert_eq!(JobSpec::parse(&spec.to_toml()).unwrap(), spec, "the choice is in spec.toml");
    (sqil.absorbing(), spec.warnings())
}

#[test]
fn sqils_absorbing_state_follows_how_the_episodes_end_and_a_cut_at_the_goal_is_warned_of() {
    let acrobot = "id = \"external:Acrobot-v1\"\nmax_episode_steps = 500\n\
        observation_space = { type = \"box\", low = [-1, -1, -1, -1, -13, -29], high = [1, 1, 1, 1, 13, 29] }\n\
        action_space = { type = \"discrete\", n = 3 }";
    let success = format!("{acrobot}\ntermination = \"success\"");
    assert_eq!(sqil_absorbing_of(&success, ""), (true, vec![]));
    let (absorbing, warnings) = sqil_absorbing_of(&success, "absorbing = false");
    assert!(!absorbing, "the file's choice stands");
    assert!(warnings.len() == 1 && warnings[0].starts_with("sqil.absorbing:") && warnings[0].contains("only on success"), "{warnings:?}");
    // Unsaid, an end may be the goal: absorbing.
    assert_eq!(sqil_absorbing_of(acrobot, ""), (true, vec![]));
    assert_eq!(sqil_absorbing_of("id = \"LunarLander-v3\"", ""), (true, vec![]));
    // Only failure, or no end at all: the terminal cut (CartPole's measured runs).
    assert_eq!(sqil_absorbing_of("id = \"CartPole-v1\"", ""), (false, vec![]));
    assert_eq!(sqil_absorbing_of("id = \"Pendulum-v1\"", ""), (false, vec![]));
    assert_eq!(sqil_absorbing_of("id = \"CartPole-v1\"", "absorbing = true"), (true, vec![]));
}

fn gail_reward_of(env: &str, gail: &str) -> (GailReward, Vec<String>) {
    let text = format!("algo = \"gail\"\n[env]\n{env}\n[gail]\n{gail}\n[demos]\npath = \"demos.safetensors\"\n");
    let spec = JobSpec::parse(&text).unwrap();
    let Some(Method::Online(Online { reward: Reward::Gail(gail), .. })) = spec.policy().map(|p| &p.method) else { panic!("a gail job") };
    let again = JobSpec::parse(&spec.to_toml()).unwrap();
    assert_eq!(again, spec, "the choice is in spec.toml");
    (gail.reward(), spec.warnings())
}

#[test]
fn gails_default_reward_follows_how_the_episodes_end_and_a_wrong_sign_is_warned_of() {
    let acrobot = "id = \"external:Acrobot-v1\"\nmax_episode_steps = 500\n\
        observation_space = { type = \"box\", low = [-1, -1, -1, -1, -13, -29], high = [1, 1, 1, 1, 13, 29] }\n\
        action_space = { type = \"discrete\", n = 3 }";
    // Acrobot ends only on success: -log(1-D) would pay it to keep away.
    let success = format!("{acrobot}\ntermination = \"success\"");
    assert_eq!(gail_reward_of(&success, ""), (GailReward::LogD, vec![]));
    let (reward, warnings) = gail_reward_of(&success, "reward = \"neg_log_one_minus_d\"");
    assert_eq!(reward, GailReward::NegLogOneMinusD, "the file's choice stands");
    assert_eq!(warnings.len(), 1, "{warnings:?}");
    assert!(warnings[0].starts_with("gail.reward:") && warnings[0].contains("end only on success"), "{warnings:?}");
    // Unsaid, nothing is known: the survival bonus, and no warning.
    assert_eq!(gail_reward_of(acrobot, ""), (GailReward::NegLogOneMinusD, vec![]));
    // CartPole ends only on failure: log D would teach it to fall.
    assert_eq!(gail_reward_of("id = \"CartPole-v1\"", ""), (GailReward::NegLogOneMinusD, vec![]));
    let (_, warnings) = gail_reward_of("id = \"CartPole-v1\"", "reward = \"log_d\"");
    assert!(warnings.len() == 1 && warnings[0].contains("CartPole-v1's episodes end only on failure"), "{warnings:?}");
    assert_eq!(gail_reward_of("id = \"LunarLander-v3\"", "reward = \"log_d\""), (GailReward::LogD, vec![]));
    // A built-in environment's terminations are its own.
    let e = JobSpec::parse("algo = \"gail\"\n[env]\nid = \"CartPole-v1\"\ntermination = \"success\"\n[demos]\npath = \"d.safetensors\"\n")
        .unwrap_err();
    assert_eq!(e.field, "env.termination", "{e}");
}

#[test]
fn an_rl_job_trains_on_another_jobs_reward_on_policy_or_with_sac() {
    let on = JobSpec::parse("algo = \"rl\"\n[env]\nid = \"Pendulum-v1\"\n[reward]\nfrom = \"job-000003\"\n").unwrap();
    assert_eq!(on.algo(), AlgoKind::Rl);
    assert_eq!(online(&on).reward, Reward::Transferred(reward_from("job-000003")));
    assert!(!on.policy().unwrap().learns_reward(), "it trains on a reward, it learns none");
    assert_eq!(JobSpec::parse(&on.to_toml()).unwrap(), on);
    let sac = JobSpec::parse("algo = \"rl\"\noptimizer = \"sac\"\n[env]\nid = \"Pendulum-v1\"\n[reward]\nfrom = \"job-000004\"\n").unwrap();
    let off = sac.policy().and_then(PolicySpec::off_policy).expect("an off-policy job");
    assert_eq!(off.reward, OffPolicyReward::Transferred(reward_from("job-000004")));
    assert_eq!(JobSpec::parse(&sac.to_toml()).unwrap(), sac);
    // Refused, naming the field.
    let gail = err("algo = \"gail\"\n[env]\nid = \"CartPole-v1\"\n[demos]\npath = \"d\"\n[reward]\nfrom = \"job-000003\"\n");
    assert_eq!(gail.field, "reward");
    assert!(gail.message.contains("belongs to algo = \"rl\""), "{gail}");
    let bad = err("algo = \"rl\"\n[env]\nid = \"CartPole-v1\"\n[reward]\nfrom = \"3\"\n");
    assert_eq!(bad.field, "reward.from");
    let unknown = err("algo = \"rl\"\n[env]\nid = \"CartPole-v1\"\n[reward]\nfrom = \"job-000003\"\nweight = 2.0\n");
    assert!(unknown.field.starts_with("reward"), "{unknown}");
    // AIRL's shaped f, another function of GAIL's D: parsed and written back.
    let chosen =
        "algo = \"rl\"\n[env]\nid = \"Pendulum-v1\"\n[reward]\nfrom = \"job-000003\"\nairl_reward = \"f\"\ngail_reward = \"log_d\"\n";
    let chosen = JobSpec::parse(chosen).unwrap();
    let want = RewardFrom { airl_reward: AirlReward::F, gail_reward: Some(GailReward::LogD), ..reward_from("job-000003") };
    assert_eq!(online(&chosen).reward, Reward::Transferred(want));
    assert_eq!(JobSpec::parse(&chosen.to_toml()).unwrap(), chosen);
    let bad = err("algo = \"rl\"\n[env]\nid = \"CartPole-v1\"\n[reward]\nfrom = \"job-000003\"\nairl_reward = \"h\"\n");
    assert_eq!(bad.field, "reward.airl_reward", "{bad}");
    // A reward file instead of a job: one or the other.
    let file = JobSpec::parse("algo = \"rl\"\n[env]\nid = \"Pendulum-v1\"\n[reward]\npath = \"airl/reward.safetensors\"\n").unwrap();
    let want = RewardFrom { path: Some("airl/reward.safetensors".into()), ..Default::default() };
    assert_eq!(online(&file).reward, Reward::Transferred(want));
    assert_eq!(JobSpec::parse(&file.to_toml()).unwrap(), file);
    let both = err("algo = \"rl\"\n[env]\nid = \"CartPole-v1\"\n[reward]\nfrom = \"job-000003\"\npath = \"r.safetensors\"\n");
    assert!(both.field == "reward" && both.message.contains("not both"), "{both}");
    let neither = err("algo = \"rl\"\n[env]\nid = \"CartPole-v1\"\n[reward]\nairl_reward = \"f\"\n");
    assert!(neither.field == "reward" && neither.message.contains("or path"), "{neither}");
    // GAIL's D as log D on CartPole: warned of, as [gail] reward is.
    let log_d =
        JobSpec::parse("algo = \"rl\"\n[env]\nid = \"CartPole-v1\"\n[reward]\nfrom = \"job-000003\"\ngail_reward = \"log_d\"\n").unwrap();
    let warnings = log_d.warnings();
    assert!(warnings.len() == 1 && warnings[0].starts_with("reward.gail_reward: \"log_d\""), "{warnings:?}");
    // The entropy bonus: on-policy only, and not negative.
    let bonus =
        JobSpec::parse("algo = \"rl\"\n[env]\nid = \"CartPole-v1\"\n[reward]\nfrom = \"job-000003\"\nentropy_bonus = 1.0\n").unwrap();
    assert_eq!(JobSpec::parse(&bonus.to_toml()).unwrap(), bonus);
    let negative = err("algo = \"rl\"\n[env]\nid = \"CartPole-v1\"\n[reward]\nfrom = \"job-000003\"\nentropy_bonus = -1.0\n");
    assert_eq!(negative.field, "reward.entropy_bonus", "{negative}");
    let sac =
        err("algo = \"rl\"\noptimizer = \"sac\"\n[env]\nid = \"Pendulum-v1\"\n[reward]\nfrom = \"job-000003\"\nentropy_bonus = 1.0\n");
    assert!(sac.field == "reward.entropy_bonus" && sac.message.contains("sac.alpha"), "{sac}");
}

fn reward_from(job: &str) -> RewardFrom {
    RewardFrom { from: Some(job.into()), ..Default::default() }
}

/// DAC on uav-landing's camera (64x64x3 frames beside 10 numbers).
const CAMERA_DAC: &str = r#"
name = "dac-camera"
algo = "dac"

[env]
id = "uav-landing"
camera = true

[demos]
path = "demos.safetensors"
"#;

#[test]
fn a_replay_of_frames_is_bounded_in_bytes_when_the_job_is_submitted() {
    // A transition: two 12,288-byte frames and 10-number states, a 2-number
    // action, reward, terminal flag and policy version.
    let per_transition = 2 * (64 * 64 * 3 + 4 * 10) + 4 * 2 + 4 + 4 + 8;
    let refused = err(CAMERA_DAC);
    assert_eq!(refused.field, "replay.capacity");
    let fits = (4096u64 << 20) / per_transition;
    assert!(refused.message.contains(&format!("1000000 transitions of {per_transition} bytes")), "{}", refused.message);
    assert!(refused.message.contains(&format!("a capacity of at most {fits} fits")), "{}", refused.message);
    JobSpec::parse(&format!("{CAMERA_DAC}\n[replay]\ncapacity = {fits}\n")).unwrap();
    let raised = format!("{CAMERA_DAC}\n[replay]\nmemory_mb = 16384\n");
    assert_eq!(err(&raised).field, "replay.capacity", "a million pairs of frames need 23.5 GB");
    assert_eq!(err(&format!("{CAMERA_DAC}\n[replay]\nmemory_mb = 100000\n")).field, "replay.memory_mb");
}

#[test]
fn an_encoder_that_cannot_read_the_frames_is_refused_by_name() {
    let job = |policy: &str| format!("{CAMERA_DAC}\n[replay]\ncapacity = 10000\n\n[policy]\n{policy}\n");
    JobSpec::parse(&job("encoder = \"nature\"")).unwrap();
    let small = err(&job("encoder = \"nature\"").replace("camera = true", "camera = { width = 16, height = 16 }"));
    assert_eq!(small.field, "policy.encoder");
    assert!(small.message.contains("16x16") && small.message.contains("kernel"), "{}", small.message);
    let custom = |layers: &str| job(&format!("encoder = {{ layers = [{layers}], features = 64 }}"));
    JobSpec::parse(&custom("{ channels = 8, kernel = 5, stride = 3 }")).unwrap();
    assert_eq!(
        err(&custom("{ channels = 8, kernel = 5, stride = 3 }, { channels = 8, kernel = 40, stride = 1 }")).field,
        "policy.encoder.layers[1].kernel"
    );
    assert_eq!(err(&custom("{ channels = 0, kernel = 5, stride = 3 }")).field, "policy.encoder.layers[0].channels");
    assert_eq!(err(&custom("")).field, "policy.encoder.layers");
    assert_eq!(err(&job("encoder = \"huge\"")).field, "policy.encoder");
}

#[test]
fn a_job_names_its_learner_device_and_only_policy_jobs_may() {
    use irl_core::device::DeviceChoice;
    let unsaid = JobSpec::parse(GOOD).unwrap();
    assert_eq!(unsaid.policy().unwrap().learner.device, None, "unsaid: the server's --device");
    assert!(!unsaid.to_toml().contains("[learner]"), "an unsaid device is not written as one");
    for (text, device) in
        [("auto", DeviceChoice::Auto), ("cpu", DeviceChoice::Cpu), ("cuda", DeviceChoice::Cuda(0)), ("cuda:3", DeviceChoice::Cuda(3))]
    {
        let spec = JobSpec::parse(&format!("{GOOD}[learner]\ndevice = \"{text}\"\n")).unwrap();
        assert_eq!(spec.policy().unwrap().learner.device, Some(device));
        assert_eq!(JobSpec::parse(&spec.to_toml()).unwrap(), spec, "spec.toml reads back");
    }
    let bad = err(&format!("{GOOD}[learner]\ndevice = \"gpu\"\n"));
    assert_eq!(bad.field, "learner.device");
    assert!(bad.message.contains("auto, cpu, cuda or cuda:N"), "{}", bad.message);
    assert_eq!(err(&format!("{GOOD}[learner]\ndevise = \"cpu\"\n")).field, "learner.devise");
    let maxent = err("algo = \"maxent\"\n[env]\nid = \"GridWorld-v0\"\n[learner]\ndevice = \"cpu\"\n");
    assert_eq!(maxent.field, "learner");
    assert!(maxent.message.contains("CPU"), "{}", maxent.message);
}

#[test]
fn the_actors_encoder_is_the_critics_unless_the_job_says_own() {
    let dac = format!("{CAMERA_DAC}\n[replay]\ncapacity = 10000\n");
    let spec = JobSpec::parse(&dac).unwrap();
    let sac = |spec: &JobSpec| spec.policy().and_then(PolicySpec::off_policy).unwrap().sac.actor_encoder;
    assert_eq!(sac(&spec), crate::ActorEncoder::Critic);
    assert!(!spec.to_toml().contains("actor_encoder"), "the default is not written");
    let own = JobSpec::parse(&format!("{dac}\n[sac]\nactor_encoder = \"own\"\n")).unwrap();
    assert_eq!(sac(&own), crate::ActorEncoder::Own);
    assert_eq!(JobSpec::parse(&own.to_toml()).unwrap(), own);
    assert_eq!(err(&format!("{dac}\n[sac]\nactor_encoder = \"shared\"\n")).field, "sac.actor_encoder");
}
