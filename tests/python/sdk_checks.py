"""Checks of the irl Python package that need a running server or a job's
artifacts; run by tests/tests/python_sdk.rs, which prepares both:

    python sdk_checks.py client SERVER_URL WORKDIR
    python sdk_checks.py policy POLICY.safetensors DEMOS.safetensors
    python sdk_checks.py reward REWARD.safetensors SCORES.csv DEMOS.safetensors SCORE.json

Each prints what it measured and exits non-zero on a failed check.
"""

import csv
import json
import os
import sys
import tomllib
from pathlib import Path

import grpc
import numpy as np

import irl
from irl.client import Client, IrlError, state_name
from irl.demos import Episode, read, write
from irl.policy import LearnedReward, Policy
from irl.spaces import Space

# tests/src/lib.rs's TINY_JOB, passed by the Rust side: a 2-iteration RL job.
TINY = os.environ["IRL_TINY_JOB"]


def check_client(server: str, workdir: str) -> None:
    work = Path(workdir)
    with Client(server) as client:
        # A bad job file: the error names the field, as the CLI's does.
        try:
            client.submit(TINY.replace("num_envs = 4", "num_envs = 0"))
            raise AssertionError("a job with num_envs = 0 was accepted")
        except IrlError as e:
            assert e.field == "rollout.num_envs", (e.field, e.message)
            print("bad job refused:", e.message)
        try:
            client.submit(TINY + "[expert]\nepisodes = 10\n")
            raise AssertionError("a job with an [expert] table was sent")
        except IrlError as e:
            assert e.field == "expert" and "irl run" in e.message, e.message
        # A dict, a string and a file are the same job.
        as_dict = tomllib.loads(TINY)
        (work / "tiny.toml").write_text(TINY)
        ids = [client.submit(as_dict), client.submit(TINY), client.submit(work / "tiny.toml")]
        states = []
        for job_id in ids:
            events = list(client.watch(job_id))
            states.append(state_name(events[-1].state))
            assert events[-1].progress.iteration == 2, events[-1]
        assert states == ["succeeded"] * 3, states
        listed = [j.job_id for j in client.list()]
        assert all(i in listed for i in ids), (ids, listed)
        files = sorted(p.name for p in client.export(ids[0], work / "export"))
        assert "policy.safetensors" in files and "summary.json" in files, files
        check_export_folders(client, server, ids, work)
        # Cancelling an ended job is no error: it says the job's final state.
        after = client.cancel(ids[0])
        assert state_name(after.state) == "succeeded" and state_name(client.get(ids[0]).state) == "succeeded", after
        policy = Policy.load(work / "export" / "policy.safetensors")
        assert policy.obs_dim == 4 and policy.action_space.n == 2
        # What the web console shows comes through these too.
        workers = client.workers()
        env_id = tomllib.loads(TINY)["env"]["id"]  # CartPole-v1, or external:CartPole-v1 for the Python worker's
        assert workers and workers[0].slots >= 1 and env_id in workers[0].env_ids, workers
        rows = client.metrics(ids[0])
        assert rows.from_start and rows.csv.startswith("iteration,") and rows.csv.count("\n") == 3, rows.csv
        assert client.metrics(ids[0], rows.next_offset).csv == ""
        png = client.plot(ids[0], "curves")
        assert png[:8] == b"\x89PNG\r\n\x1a\n", png[:8]
        try:
            client.get("job-999999")
            raise AssertionError("an unknown job was found")
        except IrlError as e:
            assert e.code.name == "NOT_FOUND", e
        print(f"client: 3 jobs submitted as dict, text and file, watched to {states[0]}, exported {len(files)} files; irl {irl.__version__}")
        check_demo_upload(client, work)


def check_export_folders(client: Client, server: str, ids, work: Path) -> None:
    """As `irl export --out`: a folder takes one job's export; another
    job's, or other files, are refused before anything is written."""
    folder = work / "export"
    before = sorted(p.name for p in folder.iterdir())
    assert (folder / ".irl-job").read_text() == f"{ids[0]} from {server}\n", (folder / ".irl-job").read_text()
    try:
        client.export(ids[1], folder)
        raise AssertionError("another job's export went into the folder of the first")
    except IrlError as e:
        assert e.field == "out" and f"holds the export of {ids[0]} from {server}" in e.message, e.message
    assert sorted(p.name for p in folder.iterdir()) == before, "the refused export changed the folder"
    client.export(ids[0], folder)  # the same job again: its files are replaced
    other = work / "other-files"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    try:
        client.export(ids[0], other)
        raise AssertionError("an export went into a folder of other files")
    except IrlError as e:
        assert "holds other files" in e.message, e.message
    # A folder exported before the mark: its summary.json names the job.
    (folder / ".irl-job").unlink()
    try:
        client.export(ids[1], folder)
        raise AssertionError("another job's export went into an unmarked export folder")
    except IrlError as e:
        assert f"holds the export of {ids[0]};" in e.message, e.message
    client.export(ids[0], folder)
    print(f"export: {ids[1]} refused in the folder of {ids[0]}, and in a folder of other files")


def check_demo_upload(client: Client, work: Path) -> None:
    """Demos recorded in gymnasium, written with irl.demos (infinite bounds
    in the metadata), uploaded as bytes with a [demos] table that has no path."""
    import gymnasium

    env = gymnasium.make("CartPole-v1")
    rng = np.random.default_rng(0)
    episodes = []
    for k in range(3):
        obs, _ = env.reset(seed=k)
        rows, actions, rewards = [], [], []
        done = terminated = False
        while not done:
            action = int(rng.integers(2))
            rows.append(obs)
            actions.append(action)
            obs, reward, terminated, truncated, _ = env.step(action)
            rewards.append(reward)
            done = terminated or truncated
        episodes.append(Episode(np.array(rows), np.array(actions), np.array(rewards), obs, bool(terminated)))
    unbounded = Space.box([-np.inf] * 4, [np.inf] * 4)
    write(work / "random.safetensors", episodes, "CartPole-v1", unbounded, Space.discrete(2))
    back = read(work / "random.safetensors")
    assert back.observation_space == unbounded and len(back.episodes) == 3, back.observation_space
    assert np.allclose(back.episodes[1].observations, episodes[1].observations)
    gail = TINY.replace('"rl"', '"gail"') + "[demos]\nepisodes = 2\n"
    job_id = client.submit(gail, demos=(work / "random.safetensors").read_bytes())
    final = client.wait(job_id)
    assert state_name(final.state) == "succeeded", final
    print(f"demos: 3 gymnasium episodes written with infinite bounds, uploaded as bytes without a path: GAIL job {state_name(final.state)}")
    check_reward_upload(client, work, job_id)


def check_reward_upload(client: Client, work: Path, gail_id: str) -> None:
    """An rl job's `[reward] path`, read relative to the job file and
    uploaded with it, like `[demos] path`; a missing one names the field."""
    client.export(gail_id, work / "gail-export")
    (work / "on-gail.toml").write_text(TINY + '[reward]\npath = "gail-export/reward.safetensors"\n')
    job_id = client.submit(work / "on-gail.toml")
    assert state_name(client.wait(job_id).state) == "succeeded"
    client.export(job_id, work / "on-gail")
    summary = json.loads((work / "on-gail" / "summary.json").read_text())
    assert summary["reward_from"] == "gail-export/reward.safetensors", summary
    (work / "no-reward.toml").write_text(TINY + '[reward]\npath = "none.safetensors"\n')
    try:
        client.submit(work / "no-reward.toml")
        raise AssertionError("a job whose reward file does not exist was sent")
    except IrlError as e:
        assert e.field == "reward.path", (e.field, e.message)
    print(f"reward: {gail_id}'s exported reward.safetensors uploaded by [reward] path; rl job trained on it")


def check_policy(policy_path: str, demos_path: str) -> None:
    """log pi(a|s) of the demos' actions, computed here, against the log-probs
    the Rust policy recorded when it sampled them."""
    policy = Policy.load(policy_path)
    demos = read(demos_path)
    obs = np.concatenate([e.observations for e in demos.episodes])
    actions = np.concatenate([e.actions for e in demos.episodes])
    recorded = np.concatenate([e.log_probs for e in demos.episodes])
    ours = policy.log_prob(obs, actions)
    worst = float(np.max(np.abs(ours - recorded)))
    normalizer = policy.encoder.normalizer if policy.encoder is not None else policy.normalizer
    norm = "normalized" if normalizer is not None else "raw"
    squashed = ", squashed by tanh" if policy.squash is not None else ""
    encoded = f", {len(policy.encoder.frames)} frame(s) through a CNN" if policy.encoder is not None else ""
    print(
        f"policy {policy.action_space.describe()}{squashed}, {norm} observations{encoded}: {len(ours)} steps, "
        f"max |log-prob difference| {worst:.2e}"
    )
    assert worst < 1e-5, worst


def check_reward(reward_path: str, scores_csv: str, demos_path: str, score_json: str) -> None:
    """The learned reward computed here against `irl demos score`'s, and
    its transitions' (a terminal step's absorbing value included) against
    `irl reward score`'s report (its JSON): the absorbing value, and the
    Pearson correlation with the recorded rewards."""
    reward = LearnedReward.load(reward_path)
    demos = read(demos_path)
    obs = np.concatenate([e.observations for e in demos.episodes])
    actions = np.concatenate([e.actions for e in demos.episodes])
    with open(scores_csv) as f:
        theirs = np.array([float(row["learned_reward"]) for row in csv.DictReader(f)])
    ours = reward(obs, actions)
    # Relative beyond 1: the Rust side computes in f32, and IQ-Learn's soft
    # Q values run to tens.
    worst = float(np.max(np.abs(ours - theirs) / np.maximum(1.0, np.abs(theirs))))
    print(f"reward {reward.kind}: {len(ours)} steps, max |difference| {worst:.2e} (relative beyond 1), mean {ours.mean():.4f}")
    assert len(ours) == len(theirs) and worst < 1e-5, worst
    score = json.loads(score_json)
    theirs_value, ours_value = score.get("absorbing_value"), reward.absorbing_value()
    print(f"reward {reward.kind}: absorbing value {ours_value:.6f}, irl reward score's {theirs_value}")
    if theirs_value is None:
        assert ours_value == 0.0, ours_value
    else:
        assert abs(ours_value - theirs_value) <= 1e-5 * max(1.0, abs(theirs_value)), (ours_value, theirs_value)
    if score["pearson"] is not None:
        check_transition_correlation(reward, demos, score["pearson"])
    if reward.kind == "iq_learn":
        check_iq_learn_transitions(reward, demos)


def check_transition_correlation(reward: LearnedReward, demos, pearson: float) -> None:
    """`reward.transition` on the demos' steps (done on the last step of a
    terminated episode) correlates with their recorded rewards as `irl
    reward score` found."""
    obs, actions, next_obs, dones, recorded = [], [], [], [], []
    for e in demos.episodes:
        obs.append(e.observations)
        actions.append(e.actions)
        next_obs.append(np.concatenate([e.observations[1:], np.asarray(e.final_observation).reshape(1, -1)]))
        ended = np.zeros(len(e.observations))
        ended[-1] = 1.0 if e.terminated else 0.0
        dones.append(ended)
        recorded.append(e.rewards)
    values = reward.transition(np.concatenate(obs), np.concatenate(actions), np.concatenate(next_obs), np.concatenate(dones))
    ours = float(np.corrcoef(values, np.concatenate(recorded))[0, 1])
    print(f"reward {reward.kind}: transitions' Pearson {ours:.6f}, irl reward score's {pearson:.6f}")
    assert abs(ours - pearson) < 1e-4, (ours, pearson)


def check_iq_learn_transitions(reward: LearnedReward, demos) -> None:
    """r(s, a, s') = min Q(s, a) - gamma (1 - done) V(s'): the lone (s, a)
    reward is the transition to s itself, and a terminal step's is min Q."""
    first = demos.episodes[0]
    obs, actions = first.observations, first.actions
    next_obs = np.concatenate([obs[1:], first.final_observation[None, :]])
    same = reward.transition(obs, actions, obs, np.zeros(len(obs)))
    assert np.allclose(same, reward(obs, actions)), "transition to s itself differs from the (s, a) reward"
    ended = reward.transition(obs, actions, next_obs, np.ones(len(obs)))
    q = reward.iq._min_q(np.asarray(obs, np.float64))[np.arange(len(obs)), np.asarray(actions, np.int64)]
    assert np.allclose(ended, q), "a terminal transition's reward is not min Q(s, a)"
    print(f"iq_learn transitions: {len(obs)} steps, mean r(s, a, s') {reward.transition(obs, actions, next_obs, np.zeros(len(obs))).mean():.4f}")


def check_secure(server: str, tls_ca: str, client_token: str, worker_token: str) -> None:
    """Against a server with tokens and TLS: the client token and the CA
    run a job; no token, or the worker's, is refused saying why."""
    refusals = [(None, grpc.StatusCode.UNAUTHENTICATED, "missing token"), (worker_token, grpc.StatusCode.PERMISSION_DENIED, "worker token")]
    for token, code, expected in refusals:
        with Client(server, token=token, tls_ca=tls_ca) as client:
            try:
                client.list()
                raise AssertionError(f"listing with token {token!r} was allowed")
            except IrlError as e:
                assert e.code == code and expected in e.message, e.message
                print(f"token {token!r} refused:", e.message)
    with Client(server, token=client_token, tls_ca=tls_ca) as client:
        job_id = client.submit(TINY)
        last = client.wait(job_id)
        assert state_name(last.state) == "succeeded", last
        print(f"{job_id} {state_name(last.state)} over TLS with the client token")


def check_clipping() -> None:
    """The Python worker steps a Box environment with the action clipped to
    its bounds and sends the policy's action, unclipped (as the Rust worker:
    its environments clip, its trajectories carry what the policy drew)."""
    import threading

    import gymnasium

    from irl.v1 import irl_pb2 as pb
    from irl.worker import _Rollout

    class RecordingEnv:
        """Thrust in [0, 0.8], a tilt in [-1, 1], a third dimension unbounded above."""

        observation_space = gymnasium.spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)
        action_space = gymnasium.spaces.Box(np.array([0.0, -1.0, 0.0], np.float32), np.array([0.8, 1.0, np.inf], np.float32))

        def __init__(self):
            self.received = []

        def reset(self, seed=None):
            return np.zeros(2, np.float32), {}

        def step(self, action):
            self.received.append(np.array(action, copy=True))
            return np.zeros(2, np.float32), 0.0, False, False, {}

    drawn = np.array([[1.5, -3.0, 7.0], [-0.2, 0.5, -1.0], [0.4, 2.0, 1e6]], np.float32)
    draws = iter(drawn)

    def act(obs):
        return next(draws)[None, :], np.zeros(1, np.float32)

    env, sent = RecordingEnv(), []
    task = pb.RolloutTask(task_id=1, job_id="job", env_id="Recording", seed=0, num_envs=1, steps_per_env=3)
    obs_space, act_space = Space.from_gymnasium(env.observation_space), Space.from_gymnasium(env.action_space)
    rollout = _Rollout(task, [env], None, obs_space, act_space, sent.append, threading.Event())
    rollout.begin()
    rollout.run(act, 3, by_steps=True)
    expected = np.array([[0.8, -1.0, 7.0], [0.0, 0.5, 0.0], [0.4, 1.0, 1e6]], np.float32)
    assert np.array_equal(np.array(env.received), expected), f"the environment got {env.received}"
    recorded = np.array([a for t in sent for a in t.continuous_actions], np.float32).reshape(-1, 3)
    assert np.array_equal(recorded, drawn), f"the trajectory carries {recorded}, the policy drew {drawn}"
    print(f"clipping: {len(env.received)} steps stepped within the bounds, sent unclipped")


def watch_lines(server: str, job_id: str) -> None:
    """Prints each update watch() yields, one line each (read by the Rust side)."""
    from google.protobuf import text_format

    for info in Client(server).watch(job_id, reconnect_seconds=120):
        print(text_format.MessageToString(info, as_one_line=True), flush=True)


if __name__ == "__main__":
    command, args = sys.argv[1], sys.argv[2:]
    checks = {"client": check_client, "policy": check_policy, "reward": check_reward, "secure": check_secure}
    checks.update({"clipping": check_clipping, "watch": watch_lines})
    checks[command](*args)
