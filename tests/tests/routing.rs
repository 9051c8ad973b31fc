//! Env-aware scheduling: tasks go only to workers that serve their
//! environment; a job nobody serves waits saying so; a worker that cannot
//! run an environment, or fails every task, hands its tasks on.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use irl_proto::v1 as pb;
use irl_proto::v1::worker_message::Msg;
use irl_tests::*;

fn submit(server: &Server, dir: &std::path::Path, toml: &str) -> String {
    let job = write(dir, "job.toml", toml);
    ok(server.irl(&["submit", job.to_str().unwrap()]), "submit").trim().to_string()
}

/// TINY_JOB in LunarLander.
fn lunar_job() -> String {
    TINY_JOB.replace("CartPole-v1", "LunarLander-v3").replace("steps_per_env = 64", "steps_per_env = 32")
}

/// `irl watch` of `id` in the background: its exit says the job ended.
fn watch_in_background(server: &Server, id: &str) -> std::process::Child {
    Command::new(bin("irl"))
        .args(["watch", id, "--json", "--server", &server.url])
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Answers every task the fake worker gets with `answer` until the watch
/// ends; returns the tasks it got and the watch's output.
fn answer_until_done(fake: &mut FakeWorker, watch: std::process::Child, answer: impl Fn(u64) -> Msg) -> (u32, std::process::Output) {
    let mut watch = watch;
    let mut got = 0;
    let started = Instant::now();
    while watch.try_wait().unwrap().is_none() {
        assert!(started.elapsed() < Duration::from_secs(120), "the job did not end");
        if let Some(ToWorker::Task(task)) = fake.next(Duration::from_millis(100)) {
            got += 1;
            fake.send(answer(task.task_id));
        }
    }
    (got, watch.wait_with_output().unwrap())
}

#[test]
fn a_job_waits_for_a_worker_that_serves_its_env_and_never_reaches_another() {
    let tmp = TempDir::new("routing");
    let server = Server::start(&tmp.path().join("data"));
    let mut cartpole_only = FakeWorker::serving(&server, 4, &["CartPole-v1"]);
    let id = submit(&server, tmp.path(), &lunar_job());

    assert!(cartpole_only.next(Duration::from_secs(2)).is_none(), "a LunarLander task reached a CartPole-only worker");
    let listed = ok(server.irl(&["jobs"]), "jobs");
    assert!(listed.contains("waiting for a worker that serves LunarLander-v3"), "{listed}");
    assert!(listed.contains("it serves CartPole-v1"), "{listed}");

    let _lander = server.worker(1);
    let (got, watched) = answer_until_done(&mut cartpole_only, watch_in_background(&server, &id), |_| unreachable!());
    assert!(watched.status.success(), "{}", String::from_utf8_lossy(&watched.stderr));
    assert!(String::from_utf8_lossy(&watched.stdout).contains("succeeded"));
    assert_eq!(got, 0, "the CartPole-only worker got LunarLander tasks");
}

#[test]
fn a_worker_that_fails_every_task_has_them_retried_elsewhere_and_the_job_succeeds() {
    let tmp = TempDir::new("failing-everything");
    let metrics = format!("127.0.0.1:{}", free_port());
    let server = Server::start_with(&tmp.path().join("data"), &["--metrics-listen", &metrics]);
    let mut crashing = FakeWorker::connect(&server, 2);
    let _good = server.worker(1);
    // Until the good worker is there, the crashing one is the only one
    // that can retry a task: it would fail it three times at once.
    wait_for_workers(&metrics, 2);
    let id = submit(&server, tmp.path(), TINY_JOB);
    let crash = |task_id| Msg::Failed(pb::TaskFailed { task_id, reason: "simulator crashed".into(), ..Default::default() });
    let (got, watched) = answer_until_done(&mut crashing, watch_in_background(&server, &id), crash);
    assert!(watched.status.success(), "{}", String::from_utf8_lossy(&watched.stderr));
    assert!(got >= 1, "the crashing worker got no task: the test proves nothing");
    eprintln!("the crashing worker failed {got} tasks; the job succeeded");
}

#[test]
fn a_worker_that_cannot_run_an_env_gets_no_more_of_it_and_no_try_is_counted() {
    let tmp = TempDir::new("unsupported");
    let server = Server::start(&tmp.path().join("data"));
    let mut unable = FakeWorker::connect(&server, 1);
    let id = submit(&server, tmp.path(), TINY_JOB);

    let first = unable.task(Duration::from_secs(30));
    let cannot = pb::TaskFailed {
        task_id: first.task_id,
        reason: "gymnasium.error.NameNotFound: CartPole-v1".into(),
        kind: pb::FailureKind::Unsupported.into(),
    };
    unable.send(Msg::Failed(cannot));
    assert!(unable.next(Duration::from_secs(1)).is_none(), "a worker that cannot run CartPole-v1 was given it again");
    let listed = ok(server.irl(&["jobs"]), "jobs");
    assert!(listed.contains("waiting for a worker that can run CartPole-v1"), "{listed}");
    assert!(listed.contains("NameNotFound"), "{listed}");

    let _able = server.worker(1);
    let (got, watched) = answer_until_done(&mut unable, watch_in_background(&server, &id), |_| unreachable!());
    assert!(watched.status.success(), "{}", String::from_utf8_lossy(&watched.stderr));
    assert_eq!(got, 0);
}

#[test]
fn an_external_env_never_runs_on_the_built_in_environment_of_its_name() {
    let tmp = TempDir::new("external");
    let server = Server::start(&tmp.path().join("data"));
    // The Rust worker's CartPole-v1 has these very spaces, but the job names
    // a simulator of its own (a Python worker's gymnasium CartPole-v1):
    // only a worker that serves external:CartPole-v1 may run it.
    let declared = "id = \"external:CartPole-v1\"\nmax_episode_steps = 500\n\
        observation_space = { type = \"box\", low = [-4.8, -inf, -0.42, -inf], high = [4.8, inf, 0.42, inf] }\n\
        action_space = { type = \"discrete\", n = 2 }\n";
    let job = TINY_JOB.replace("id = \"CartPole-v1\"\n", declared);
    let id = submit(&server, tmp.path(), &job);
    let _worker = server.worker(2);
    let line = server.jobs_line_saying(&id, "waiting for a worker that serves external:CartPole-v1", Duration::from_secs(20));
    assert!(line.contains("running"), "{line}");
    let workers: serde_json::Value = serde_json::from_str(&ok(server.irl(&["workers", "--json"]), "workers --json")).unwrap();
    assert_eq!(workers[0]["tasks_done"], 0, "the built-in CartPole ran the external job's tasks: {workers}");
    assert!(workers[0]["busy_slots"] == 0, "{workers}");
}

/// CartPole in stretches of 5 steps: no episode of it is that short, so a
/// task that resets its environments never sees one end.
fn short_stretch_job(continue_episodes: bool) -> String {
    TINY_JOB
        .replace("steps_per_env = 64", &format!("steps_per_env = 5\ncontinue_episodes = {continue_episodes}"))
        .replace("max_iterations = 2", "max_iterations = 12")
}

/// Episodes that ended in the job's training rollouts (metrics.csv's
/// `episodes` column, summed).
fn episodes_ended(server: &Server, dir: &std::path::Path, toml: &str) -> u64 {
    let id = submit(server, dir, toml);
    ok(server.irl(&["watch", &id, "--json"]), "watch");
    let out = dir.join(&id);
    ok(server.irl(&["export", &id, "--out", out.to_str().unwrap()]), "export");
    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    let mut lines = csv.lines();
    let column = lines.next().unwrap().split(',').position(|c| c == "episodes").expect("an episodes column");
    lines.map(|l| l.split(',').nth(column).unwrap().parse::<u64>().unwrap()).sum()
}

#[test]
fn with_continue_episodes_each_task_goes_back_to_its_worker_and_its_episodes_go_on() {
    let tmp = TempDir::new("affinity");
    let server = Server::start(&tmp.path().join("data"));
    // Two workers of one slot, two tasks an iteration (the hub's unit test
    // checks that each goes back to its worker).
    let _workers = [server.worker(1), server.worker(1)];
    assert_eq!(episodes_ended(&server, tmp.path(), &short_stretch_job(false)), 0, "resetting tasks end no 5-step episode");
    let ended = episodes_ended(&server, tmp.path(), &short_stretch_job(true));
    // 12 iterations x 4 envs x 5 steps = 240 steps: CartPole's first
    // episodes last about 10-40 steps.
    assert!(ended >= 4, "continued episodes ended {ended} times");
}
