//! Bad input is refused before training starts, with the offending field
//! named, and the server keeps serving; a worker that breaks the protocol is
//! disconnected and the job goes on with the others.

use std::time::Duration;

use irl_core::demos::Demos;
use irl_core::{Segment, Space};
use irl_proto::v1 as pb;
use irl_tests::*;

const PPO_JOB: &str = r#"
algo = "rl"
seed = 1
[env]
id = "CartPole-v1"
[train]
max_iterations = 3
[eval]
episodes = 4
final_episodes = 4
random_episodes = 4
[ppo]
learning_rate = 0.001
"#;

#[test]
fn bad_job_files_are_refused_with_the_field_named() {
    let tmp = TempDir::new("bad-input");
    let server = Server::start(&tmp.path().join("data"));
    let _worker = server.worker(1);

    let cases: [(&str, String, &[&str]); 9] = [
        ("NaN learning rate", PPO_JOB.replace("learning_rate = 0.001", "learning_rate = nan"), &["ppo.learning_rate", "NaN"]),
        (
            "infinite target",
            PPO_JOB.replace("max_iterations = 3", "max_iterations = 3\nstop_at_return = inf"),
            &["train.stop_at_return", "finite"],
        ),
        ("absurd layer", PPO_JOB.replace("[ppo]", "[policy]\nhidden = [100000000]\n[ppo]"), &["policy.hidden", "4096"]),
        ("absurd evaluation", PPO_JOB.replace("episodes = 4\n", "episodes = 4000000000\n"), &["eval.episodes", "100000"]),
        ("unknown env", PPO_JOB.replace("CartPole-v1", "CartPole-v9"), &["env.id", "CartPole-v9", "available"]),
        ("mistyped field", PPO_JOB.replace("learning_rate = 0.001", "learnig_rate = 0.001"), &["ppo", "learnig_rate"]),
        ("missing field", PPO_JOB.replace("algo = \"rl\"", ""), &["algo"]),
        ("negative learning rate", PPO_JOB.replace("learning_rate = 0.001", "learning_rate = -0.001"), &["ppo.learning_rate", "positive"]),
        ("unknown env option", PPO_JOB.replace("id = \"CartPole-v1\"", "id = \"CartPole-v1\"\ngravity = 3.0"), &["env.gravity"]),
    ];
    for (what, text, needles) in cases {
        let job = write(tmp.path(), "job.toml", &text);
        let stderr = fails(server.irl(&["submit", job.to_str().unwrap()]), what);
        for needle in needles {
            assert!(stderr.contains(needle), "{what}: '{needle}' not in: {stderr}");
        }
    }

    // Demos whose observations do not fit the environment.
    let demos = Demos {
        env_id: "CartPole-v1".into(),
        observation_space: Space::uniform_box(3, -1.0, 1.0),
        action_space: Space::Discrete { n: 2 },
        episodes: vec![Segment {
            observations: vec![0.0; 6],
            actions: vec![0.0, 1.0],
            log_probs: vec![0.0; 2],
            env_rewards: vec![1.0; 2],
            final_observation: vec![0.0; 3],
            terminated: true,
            starts_episode: true,
            ..Default::default()
        }],
    };
    let demo_path = tmp.path().join("bad-demos.safetensors");
    demos.save(&demo_path).unwrap();
    let gail = PPO_JOB.replace("algo = \"rl\"", "algo = \"gail\"") + &format!("[demos]\npath = \"{}\"\n", demo_path.display());
    let job = write(tmp.path(), "gail.toml", &gail);
    let stderr = fails(server.irl(&["submit", job.to_str().unwrap()]), "mismatched demos");
    assert!(stderr.contains("demos") && stderr.contains("observation size 3") && stderr.contains("4"), "{stderr}");

    // Demos with a NaN, and with zero episodes.
    let mut nan_demos = demos.clone();
    nan_demos.observation_space = Space::uniform_box(4, -1.0, 1.0);
    nan_demos.episodes[0].observations = vec![0.0, f32::NAN, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    nan_demos.episodes[0].final_observation = vec![0.0; 4];
    let mut empty_demos = nan_demos.clone();
    empty_demos.episodes.clear();
    for (what, bad, needle) in [("NaN demos", nan_demos, "finite"), ("zero-episode demos", empty_demos, "zero episodes")] {
        let path = tmp.path().join("bad.safetensors");
        std::fs::write(&path, bad.to_bytes().unwrap()).unwrap();
        let job = write(
            tmp.path(),
            "gail.toml",
            &(PPO_JOB.replace("algo = \"rl\"", "algo = \"gail\"") + &format!("[demos]\npath = \"{}\"\n", path.display())),
        );
        let stderr = fails(server.irl(&["submit", job.to_str().unwrap()]), what);
        assert!(stderr.contains("demos") && stderr.contains(needle), "{what}: {stderr}");
    }

    // The server answers InvalidArgument on the wire, with the same message.
    let rt = tokio::runtime::Runtime::new().unwrap();
    let status = rt.block_on(async {
        let mut client = pb::job_service_client::JobServiceClient::connect(server.url.clone()).await.unwrap();
        let spec_toml = PPO_JOB.replace("learning_rate = 0.001", "learning_rate = -0.001");
        client.submit_job(pb::SubmitJobRequest { spec_toml, demos: vec![], env_model: vec![], reward: vec![] }).await.unwrap_err()
    });
    assert_eq!(status.code(), tonic::Code::InvalidArgument);
    assert!(status.message().contains("ppo.learning_rate"), "{}", status.message());

    // A GPU job on a server without one is refused naming the field (where
    // this machine has a GPU, the case is moot); a bad device string is a
    // job-file error like any other.
    let gpu = PPO_JOB.to_string() + "[learner]\ndevice = \"cuda:0\"\n";
    if !std::process::Command::new(bin("irl-server")).args(["--print-device", "--device", "cuda:0"]).output().unwrap().status.success() {
        let stderr = fails(server.irl(&["submit", write(tmp.path(), "gpu.toml", &gpu).to_str().unwrap()]), "a GPU job");
        assert!(stderr.contains("learner.device") && stderr.contains("CUDA is not available"), "{stderr}");
    }
    let typo = PPO_JOB.to_string() + "[learner]\ndevice = \"gpu\"\n";
    let stderr = fails(server.irl(&["submit", write(tmp.path(), "typo.toml", &typo).to_str().unwrap()]), "device gpu");
    assert!(stderr.contains("learner.device") && stderr.contains("auto, cpu, cuda or cuda:N"), "{stderr}");

    // ... and still serves: a good job runs to the end, on the device it
    // asked for.
    let good = PPO_JOB.to_string() + "[learner]\ndevice = \"cpu\"\n";
    let (_, out) = server.run_job(tmp.path(), "good", &good, &[]);
    assert_eq!(read_json(&out.join("summary.json"))["device"], "cpu");
    assert!(std::fs::read_to_string(out.join("spec.toml")).unwrap().contains("[learner]\ndevice = \"cpu\""));
}

#[test]
fn a_worker_sending_wrong_shapes_is_disconnected_and_the_job_goes_on() {
    let tmp = TempDir::new("bad-worker");
    let server = Server::start(&tmp.path().join("data"));
    let rt = tokio::runtime::Runtime::new().unwrap();

    // The bad worker connects first, so it is handed the first task.
    let (tx, rx) = tokio::sync::mpsc::channel::<pb::WorkerMessage>(16);
    let url = server.url.clone();
    let mut inbound = rt.block_on(async move {
        let mut client = pb::rollout_service_client::RolloutServiceClient::connect(url).await.unwrap();
        let hello = pb::WorkerHello {
            name: "liar".into(),
            slots: 1,
            env_ids: vec!["CartPole-v1".into()],
            version: "test".into(),
            envs: vec![],
            compressions: vec![],
        };
        tx.send(pb::WorkerMessage { msg: Some(pb::worker_message::Msg::Hello(hello)) }).await.unwrap();
        let inbound = client.session(tokio_stream::wrappers::ReceiverStream::new(rx)).await.unwrap().into_inner();
        (inbound, tx)
    });

    let job = write(tmp.path(), "job.toml", PPO_JOB);
    let id = ok(server.irl(&["submit", job.to_str().unwrap()]), "submit").trim().to_string();

    let status = rt.block_on(async {
        let (stream, tx) = &mut inbound;
        loop {
            let msg = tokio::time::timeout(Duration::from_secs(30), stream.message()).await.expect("a task within 30 s");
            match msg {
                Ok(Some(pb::ServerMessage { msg: Some(pb::server_message::Msg::Task(task)) })) => {
                    // Three observation numbers for CartPole's four.
                    let bad = pb::Trajectory {
                        task_id: task.task_id,
                        policy_version: task.policy_version,
                        length: 1,
                        observations: vec![0.0; 3],
                        discrete_actions: vec![0],
                        log_probs: vec![-0.7],
                        env_rewards: vec![1.0],
                        final_observation: vec![0.0; 4],
                        starts_episode: true,
                        ..Default::default()
                    };
                    tx.send(pb::WorkerMessage { msg: Some(pb::worker_message::Msg::Trajectory(bad)) }).await.unwrap();
                }
                Ok(Some(_)) => {}
                Ok(None) => panic!("stream closed without a status"),
                Err(status) => return status,
            }
        }
    });
    assert_eq!(status.code(), tonic::Code::InvalidArgument);
    assert!(status.message().contains("observations"), "{}", status.message());

    // A well-behaved worker joins; the job completes.
    let _worker = server.worker(1);
    ok(server.irl(&["watch", &id, "--json"]), "watch");
    let jobs = ok(server.irl(&["jobs"]), "jobs");
    assert!(jobs.lines().any(|l| l.starts_with(&id) && l.contains("succeeded")), "{jobs}");
}

#[test]
fn every_example_job_file_is_valid() {
    let examples = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples");
    let mut checked = 0;
    for entry in std::fs::read_dir(&examples).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            ok(irl(&["check", path.to_str().unwrap()]), &path.display().to_string());
            checked += 1;
        }
    }
    assert!(checked >= 6, "only {checked} example job files");
    let tmp = TempDir::new("check");
    let bad = write(tmp.path(), "bad.toml", "algo = \"gcl\"\n[env]\nid = \"CartPole-v1\"\n[gcl]\nimportance = \"sometimes\"\n");
    let stderr = fails(irl(&["check", bad.to_str().unwrap()]), "bad gcl.importance");
    assert!(stderr.contains("gcl.importance"), "{stderr}");
}

#[test]
fn a_server_that_cannot_write_says_internal_naming_the_file() {
    let tmp = TempDir::new("disk-fault");
    let data = tmp.path().join("data");
    let server = Server::start(&data);
    ok(server.irl(&["health"]), "health: the server has opened its data directory");
    // The fault: where job directories are made, a file (root is not held
    // back by permissions, so a read-only directory would not do).
    std::fs::remove_dir_all(data.join("jobs")).unwrap();
    std::fs::write(data.join("jobs"), b"not a directory").unwrap();
    let rt = tokio::runtime::Runtime::new().unwrap();
    let status = rt.block_on(async {
        let mut client = pb::job_service_client::JobServiceClient::connect(server.url.clone()).await.unwrap();
        client
            .submit_job(pb::SubmitJobRequest { spec_toml: PPO_JOB.to_string(), demos: vec![], env_model: vec![], reward: vec![] })
            .await
            .unwrap_err()
    });
    assert_eq!(status.code(), tonic::Code::Internal, "{}", status.message());
    let dir = data.join("jobs").join("job-000001");
    assert!(status.message().contains(&dir.display().to_string()), "names the file: {}", status.message());
    // The client's own mistakes are still InvalidArgument.
    let status = rt.block_on(async {
        let mut client = pb::job_service_client::JobServiceClient::connect(server.url.clone()).await.unwrap();
        let spec_toml = PPO_JOB.replace("CartPole-v1", "CartPole-v9");
        client.submit_job(pb::SubmitJobRequest { spec_toml, demos: vec![], env_model: vec![], reward: vec![] }).await.unwrap_err()
    });
    assert_eq!(status.code(), tonic::Code::InvalidArgument);
}

#[test]
fn check_refuses_what_submit_would_refuse_about_the_demos() {
    let tmp = TempDir::new("check-demos");
    let gail = |demos: &str, extra: &str| {
        format!("algo = \"gail\"\n[env]\nid = \"uav-landing\"\n[demos]\npath = \"{demos}\"\n{extra}[train]\nmax_iterations = 2\n")
    };
    // A demo file that is not there, and no [pilot] or [expert] to make it.
    let missing = write(tmp.path(), "missing.toml", &gail("nothere.safetensors", ""));
    let refused = fails(irl(&["check", missing.to_str().unwrap()]), "check with a missing demo file");
    assert!(refused.contains("demos.path") && refused.contains("nothere.safetensors"), "{refused}");
    // The same with a [pilot] table: irl run and irl submit make the file.
    let makes = write(tmp.path(), "makes.toml", &gail("made.safetensors", "[pilot]\nepisodes = 20\n"));
    ok(irl(&["check", makes.to_str().unwrap()]), "check of a job that makes its demos");
    // More episodes asked for than the file holds.
    ok(irl(&["demos", "pilot", "--episodes", "5", "--out", tmp.path().join("five.safetensors").to_str().unwrap()]), "pilot");
    let beyond = write(tmp.path(), "beyond.toml", &gail("five.safetensors", "").replace("[demos]\n", "[demos]\nepisodes = 50\n"));
    let refused = fails(irl(&["check", beyond.to_str().unwrap()]), "check of demos.episodes beyond the file");
    assert!(refused.contains("demos.episodes") && refused.contains('5'), "{refused}");
}
