//! The bounds a worker cannot break: a worker that never answers loses its
//! task at the task's deadline and gets no more work until it answers, and
//! its late answer is not counted; an answer that delivers less than the
//! task asked for is refused; a task that keeps failing fails its job
//! saying why; a job that stops takes its tasks back from the workers at
//! once; and a job's wall-time limit holds whatever its workers do.

use std::time::{Duration, Instant};

use irl_proto::v1 as pb;
use irl_proto::v1::worker_message::Msg;
use irl_tests::*;

/// TINY_JOB whose tasks may take `seconds` beyond what their clock needs.
fn job_with_task_timeout(seconds: f64) -> String {
    TINY_JOB.replace("envs_per_task = 2\n", &format!("envs_per_task = 2\ntask_timeout_seconds = {seconds}\n"))
}

fn submit(server: &Server, dir: &std::path::Path, name: &str, toml: &str) -> String {
    let job = write(dir, name, toml);
    ok(server.irl(&["submit", job.to_str().unwrap()]), "submit").trim().to_string()
}

#[test]
fn a_silent_worker_loses_its_task_at_the_deadline_and_a_good_worker_finishes_the_job() {
    let tmp = TempDir::new("silent-worker");
    let server = Server::start(&tmp.path().join("data"));
    let mut silent = FakeWorker::connect(&server, 1);
    // The server may hand the task out while `irl submit` is still exiting,
    // before this thread reads it: the deadline runs from some moment
    // between the submission and the task's arrival here.
    let submitted = Instant::now();
    let id = submit(&server, tmp.path(), "job.toml", &job_with_task_timeout(2.0));

    let task = silent.task(Duration::from_secs(30));
    let arrived = Instant::now();
    match silent.next(Duration::from_secs(10)) {
        Some(ToWorker::Cancel(cancelled)) => assert_eq!(cancelled, task.task_id),
        other => panic!("expected the task taken back, got {other:?}"),
    }
    let (at_least, at_most) = (submitted.elapsed().as_secs_f64(), arrived.elapsed().as_secs_f64());
    assert!(at_least >= 2.0 && at_most < 4.0, "taken back {at_most:.2}-{at_least:.2} s after it was given, its deadline was 2 s");

    let _good = server.worker(1);
    ok(server.irl(&["watch", &id, "--json"]), "watch: the job completes on the good worker");
    // The silent worker never answered, so its slot stayed taken: it got
    // no other task while the job ran.
    assert!(silent.next(Duration::from_millis(200)).is_none(), "a worker that never answered was given more work");
}

#[test]
fn a_hung_worker_s_late_answer_is_not_counted_and_the_job_succeeds() {
    let tmp = TempDir::new("late-answer");
    let (server_metrics, worker_metrics) = (format!("127.0.0.1:{}", free_port()), format!("127.0.0.1:{}", free_port()));
    let server = Server::start_with(&tmp.path().join("data"), &["--metrics-listen", &server_metrics]);
    let mut hung = FakeWorker::connect(&server, 1);
    let id = submit(&server, tmp.path(), "job.toml", &job_with_task_timeout(2.0));
    let task = hung.task(Duration::from_secs(30));
    match hung.next(Duration::from_secs(10)) {
        Some(ToWorker::Cancel(cancelled)) => assert_eq!(cancelled, task.task_id),
        other => panic!("expected the task taken back, got {other:?}"),
    }

    // The simulator comes back and answers in full, too late.
    for env in 0..task.num_envs {
        hung.send(Msg::Trajectory(one_step_episode_of(&task, env, env)));
    }
    hung.send(Msg::Done(pb::TaskDone { task_id: task.task_id, segments: task.num_envs, env_steps: task.num_envs as u64 }));
    std::thread::sleep(Duration::from_millis(300));
    let after_late = scrape(&server_metrics).expect("server metrics");
    assert_eq!(sample(&after_late, "irl_trajectories_total"), 0.0, "the late answer was counted:\n{after_late}");
    assert_eq!(sample(&after_late, "irl_tasks_done_total"), 0.0, "the late answer was counted:\n{after_late}");
    drop(hung);

    let good = server.worker_with(1, &["--metrics-listen", &worker_metrics]);
    let watched = ok(server.irl(&["watch", &id, "--json"]), "watch: the job completes on the good worker");
    assert!(watched.contains("succeeded"), "{watched}");
    // Accepted == what the good worker delivered: every task and step once.
    let (served, simulated) = (scrape(&server_metrics).unwrap(), scrape(&worker_metrics).unwrap());
    drop(good);
    for (server_name, worker_name) in
        [("irl_tasks_done_total", "irl_worker_tasks_total"), ("irl_env_steps_total", "irl_worker_env_steps_total")]
    {
        let (accepted, delivered) = (sample(&served, server_name), sample(&simulated, worker_name));
        assert!(accepted > 0.0 && accepted == delivered, "{server_name} {accepted}, the good worker's {worker_name} {delivered}");
    }
}

#[test]
fn a_done_that_delivers_nothing_is_refused_and_the_job_goes_on() {
    let tmp = TempDir::new("empty-done");
    let server = Server::start(&tmp.path().join("data"));
    let mut liar = FakeWorker::connect(&server, 1);
    let id = submit(&server, tmp.path(), "job.toml", TINY_JOB);

    let task = liar.task(Duration::from_secs(30));
    liar.send(Msg::Done(pb::TaskDone { task_id: task.task_id, segments: 0, env_steps: 0 }));
    match liar.next(Duration::from_secs(10)) {
        Some(ToWorker::Ended(Some(status))) => {
            assert_eq!(status.code(), tonic::Code::InvalidArgument);
            // The first task is the random policy's evaluation: 2 episodes.
            assert!(status.message().contains("done after 0 episodes; the task asked for 2"), "{}", status.message());
        }
        other => panic!("expected the session ended for the empty done, got {other:?}"),
    }
    let _good = server.worker(1);
    let watched = ok(server.irl(&["watch", &id, "--json"]), "watch");
    assert!(watched.contains("succeeded"), "{watched}");
}

/// One valid one-step CartPole episode of `task`, as segment `index`.
fn one_step_episode(task: &pb::RolloutTask, index: u32) -> Msg {
    Msg::Trajectory(one_step_episode_of(task, 0, index))
}

/// One valid one-step CartPole episode of `task` in env `env`, as segment `index`.
fn one_step_episode_of(task: &pb::RolloutTask, env: u32, index: u32) -> pb::Trajectory {
    pb::Trajectory {
        task_id: task.task_id,
        policy_version: task.policy_version,
        env_index: env,
        segment_index: index,
        length: 1,
        observations: vec![0.0; 4],
        discrete_actions: vec![0],
        log_probs: vec![-0.69],
        env_rewards: vec![1.0],
        final_observation: vec![0.0; 4],
        terminated: true,
        starts_episode: true,
        ..Default::default()
    }
}

/// The status a fake worker's session ended with.
fn ended_with(worker: &mut FakeWorker) -> tonic::Status {
    match worker.next(Duration::from_secs(10)) {
        Some(ToWorker::Ended(Some(status))) => status,
        other => panic!("expected the session ended, got {other:?}"),
    }
}

#[test]
fn a_done_that_miscounts_or_delivers_too_little_is_refused_naming_the_count_and_the_job_goes_on() {
    let tmp = TempDir::new("miscounted-done");
    let server = Server::start(&tmp.path().join("data"));
    let id = submit(&server, tmp.path(), "job.toml", TINY_JOB);

    // Done says 2 segments where 1 arrived (the old hub died on this).
    let mut miscounting = FakeWorker::connect(&server, 1);
    let task = miscounting.task(Duration::from_secs(30));
    miscounting.send(one_step_episode(&task, 0));
    miscounting.send(Msg::Done(pb::TaskDone { task_id: task.task_id, segments: 2, env_steps: 1 }));
    let status = ended_with(&mut miscounting);
    assert_eq!(status.code(), tonic::Code::InvalidArgument);
    assert!(status.message().contains("done says 2 segments, 1 arrived"), "{}", status.message());

    // One real episode of the two the task asked for.
    let mut short = FakeWorker::connect(&server, 1);
    let task = short.task(Duration::from_secs(30));
    short.send(one_step_episode(&task, 0));
    short.send(Msg::Done(pb::TaskDone { task_id: task.task_id, segments: 1, env_steps: 1 }));
    let status = ended_with(&mut short);
    assert_eq!(status.code(), tonic::Code::InvalidArgument);
    assert!(status.message().contains("done after 1 episodes; the task asked for 2"), "{}", status.message());

    let _good = server.worker(1);
    let watched = ok(server.irl(&["watch", &id, "--json"]), "watch");
    assert!(watched.contains("succeeded"), "{watched}");
}

#[test]
fn a_task_that_keeps_failing_fails_its_job_on_the_third_try_saying_why() {
    let tmp = TempDir::new("failing-worker");
    let server = Server::start(&tmp.path().join("data"));
    let mut failing = FakeWorker::connect(&server, 1);
    let id = submit(&server, tmp.path(), "job.toml", TINY_JOB);

    let mut ids = vec![];
    for _ in 0..3 {
        let task = failing.task(Duration::from_secs(30));
        ids.push(task.task_id);
        failing.send(Msg::Failed(pb::TaskFailed { task_id: task.task_id, reason: "simulator crashed".into(), ..Default::default() }));
    }
    // A task tried again is a new task id (late answers cannot mix in).
    assert!(ids.windows(2).all(|w| w[0] != w[1]), "{ids:?}");
    let failed = fails(server.irl(&["watch", &id, "--json"]), "watch of a job whose task failed 3 times");
    assert!(failed.contains("failed or timed out 3 times") && failed.contains("simulator crashed"), "{failed}");
}

#[test]
fn cancelling_a_job_takes_its_task_back_and_frees_the_slot() {
    let tmp = TempDir::new("cancel-frees");
    let server = Server::start(&tmp.path().join("data"));
    let mut worker = FakeWorker::connect(&server, 1);
    let first = submit(&server, tmp.path(), "first.toml", TINY_JOB);
    let task = worker.task(Duration::from_secs(30));

    ok(server.irl(&["cancel", &first]), "cancel");
    match worker.next(Duration::from_secs(5)) {
        Some(ToWorker::Cancel(cancelled)) => assert_eq!(cancelled, task.task_id),
        other => panic!("expected the cancelled job's task taken back, got {other:?}"),
    }
    // Until the worker answers, its slot stays taken; answered, the next
    // job's task comes to it.
    let second = submit(&server, tmp.path(), "second.toml", TINY_JOB);
    assert!(worker.next(Duration::from_millis(500)).is_none(), "a task was sent to a slot still busy");
    worker.send(Msg::Failed(pb::TaskFailed {
        task_id: task.task_id,
        reason: "stopped: the server took the task back".into(),
        kind: pb::FailureKind::Stopped.into(),
    }));
    let next = worker.task(Duration::from_secs(10));
    assert_eq!(next.job_id, second);
}

#[test]
fn a_job_whose_worker_never_answers_fails_at_its_wall_time_limit() {
    let tmp = TempDir::new("wall-time");
    let server = Server::start_with(&tmp.path().join("data"), &["--max-job-seconds", "3"]);
    let mut silent = FakeWorker::connect(&server, 1);
    let started = Instant::now();
    let id = submit(&server, tmp.path(), "job.toml", TINY_JOB);
    let task = silent.task(Duration::from_secs(30));
    let failed = fails(server.irl(&["watch", &id, "--json"]), "watch of a job past its wall time");
    let took = started.elapsed().as_secs_f64();
    assert!(failed.contains("wall"), "{failed}");
    assert!(took < 8.0, "the job ended {took:.1} s after submission, its limit was 3 s");
    match silent.next(Duration::from_secs(2)) {
        Some(ToWorker::Cancel(cancelled)) => assert_eq!(cancelled, task.task_id),
        other => panic!("expected the task taken back, got {other:?}"),
    }
}

#[test]
fn a_long_update_is_cancelled_within_seconds() {
    let tmp = TempDir::new("long-update");
    let server = Server::start(&tmp.path().join("data"));
    let _worker = server.worker(2);
    // 3000 epochs of 1-sample minibatches over 256 samples (768k gradient
    // steps, under the per-iteration bound): minutes of update.
    let long = TINY_JOB.replace("[eval]", "[ppo]\nepochs = 3000\nminibatch_size = 1\n[eval]");
    let id = submit(&server, tmp.path(), "job.toml", &long);
    // The first rollout takes well under a second; then the update runs.
    std::thread::sleep(Duration::from_secs(3));
    let cancelled_at = Instant::now();
    ok(server.irl(&["cancel", &id]), "cancel");
    loop {
        let jobs = ok(server.irl(&["jobs"]), "jobs");
        if jobs.lines().any(|l| l.starts_with(&id) && l.contains("cancelled")) {
            break;
        }
        assert!(cancelled_at.elapsed() < Duration::from_secs(5), "not cancelled 5 s after the cancel:\n{jobs}");
        std::thread::sleep(Duration::from_millis(100));
    }
}
