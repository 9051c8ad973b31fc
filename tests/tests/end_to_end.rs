//! The service end to end over loopback: irl-server, two irl-worker
//! processes and the irl CLI learn CartPole-v1 by GAIL from 10 expert demos.

use irl_tests::*;

#[test]
fn gail_learns_cartpole_over_grpc_and_cancel_works() {
    let tmp = TempDir::new("e2e");
    let server = Server::start(&tmp.path().join("data"));
    let _w1 = server.worker(1);
    let _w2 = server.worker(1);

    let demos = make_demos(&server, tmp.path(), 10);
    let job = write(tmp.path(), "gail.toml", &GAIL_JOB.replace("DEMOS", demos.to_str().unwrap()));
    let id = ok(server.irl(&["submit", job.to_str().unwrap()]), "submit gail").trim().to_string();

    ok(server.irl(&["watch", &id, "--json"]), "watch gail");
    let out = tmp.path().join("gail-out");
    ok(server.irl(&["export", &id, "--out", out.to_str().unwrap()]), "export gail");
    let summary = read_json(&out.join("summary.json"));
    let expert = summary["expert_return"].as_f64().unwrap();
    let random = summary["random_return"].as_f64().unwrap();
    let final_mean = summary["final_return_mean"].as_f64().unwrap();
    let normalized = (final_mean - random) / (expert - random);
    eprintln!("GAIL: expert {expert}, random {random}, learned {final_mean} over 20 episodes -> normalized {normalized:.3}; {summary}");
    assert!(expert >= 475.0, "expert demos too weak: {expert}");
    assert!(normalized >= 0.95, "normalized return {normalized:.3} < 0.95 ({summary})");
    for file in ["policy.safetensors", "reward.safetensors", "value.safetensors", "spec.toml", "metrics.csv", "summary.json"] {
        assert!(out.join(file).exists(), "artifact {file} missing");
    }

    // Users read demos and weights from Python with numpy + safetensors alone.
    // scripts/setup.sh makes .venv-test; IRL_TEST_PYTHON overrides it.
    let venv = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv-test/bin/python");
    let python = std::env::var("IRL_TEST_PYTHON").unwrap_or_else(|_| venv.display().to_string());
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("python/read_artifacts.py");
    let output =
        std::process::Command::new(&python).arg(&script).arg(&demos).arg(out.join("policy.safetensors")).output().expect("run python");
    let read: serde_json::Value = serde_json::from_str(&ok(output, "python reads the artifacts")).unwrap();
    eprintln!("python read: {read}");
    assert_eq!(read["format"], "irl-demos/1");
    assert_eq!(read["env_id"], "CartPole-v1");
    assert_eq!(read["episodes"], 10);
    assert_eq!(read["obs_shape"][0], read["steps"]);
    assert_eq!(read["obs_shape"][1], 4);
    assert_eq!(read["actions_dtype"], "int64");
    assert!(read["min_return"].as_f64().unwrap() >= 475.0);
    assert!(read["policy_tensors"].as_array().unwrap().iter().any(|t| t == "net.out.weight"), "{read}");

    // A second job, long enough to still be running when it is cancelled.
    let long = GAIL_JOB
        .replace("DEMOS", demos.to_str().unwrap())
        .replace("stop_at_normalized_return = 0.99", "")
        .replace("max_iterations = 150", "max_iterations = 100000");
    let long_job = write(tmp.path(), "long.toml", &long);
    let long_id = ok(server.irl(&["submit", long_job.to_str().unwrap()]), "submit long job").trim().to_string();
    std::thread::sleep(std::time::Duration::from_secs(2));
    let cancelled = ok(server.irl(&["cancel", &long_id]), "cancel");
    assert!(cancelled.contains("cancelled"), "{cancelled}");
    let jobs = ok(server.irl(&["jobs"]), "jobs");
    let line = jobs.lines().find(|l| l.starts_with(&long_id)).unwrap_or_else(|| panic!("{long_id} not listed:\n{jobs}"));
    assert!(line.contains("cancelled"), "{line}");
    // The cancelled job exports the policy it had, and its curves.
    let cancelled_out = tmp.path().join("cancelled-out");
    ok(server.irl(&["export", &long_id, "--out", cancelled_out.to_str().unwrap()]), "export of the cancelled job");
    for file in ["policy.safetensors", "metrics.csv", "spec.toml"] {
        assert!(cancelled_out.join(file).exists(), "the cancelled job's export has no {file}");
    }
    // Exporting it over another job's export is refused: the two would mix.
    let mixed = fails(server.irl(&["export", &long_id, "--out", out.to_str().unwrap()]), "export over another job's");
    assert!(mixed.contains(&format!("holds the export of {id}")), "{mixed}");
    ok(server.irl(&["export", &id, "--out", out.to_str().unwrap()]), "exporting a job again into its own folder");
}
