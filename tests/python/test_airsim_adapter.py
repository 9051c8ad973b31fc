"""Tests irl.envs.airsim.AirSimLanding against the stand-in AirSim server
(tests/python/airsim_standin.py). A plain script: exit code 0 on success.

    .venv-test/bin/python tests/python/test_airsim_adapter.py

Needs numpy, gymnasium and msgpack; irl need not be installed (python/ of
this repository is put first on sys.path if `import irl.envs.airsim`
fails, also when an installed irl lacks it).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
try:
    import irl.envs.airsim  # noqa: F401
except ImportError:
    # Not installed, or an installed irl without it: this checkout's, then.
    sys.path.insert(0, str(HERE.parents[1] / "python"))
    for name in [m for m in sys.modules if m == "irl" or m.startswith("irl.")]:
        del sys.modules[name]
from irl.envs.airsim import ACTION_SECONDS, AirSimLanding  # noqa: E402
from irl.envs.airsim_rpc import RpcClient, RpcError  # noqa: E402

CLOCK_SPEED = 10.0
EPISODES = 3


def start_standin(clock_speed: float):
    """The stand-in on a free port: (process, port)."""
    proc = subprocess.Popen(
        [sys.executable, str(HERE / "airsim_standin.py"), "0", "--clock-speed", str(clock_speed)],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    watchdog = threading.Timer(15.0, proc.kill)  # a stand-in that never says where it listens
    watchdog.start()
    line = proc.stdout.readline()
    watchdog.cancel()
    assert line.startswith("listening on "), f"the stand-in said {line!r} (exit code {proc.poll()})"
    return proc, int(line.split()[-1])


def steer(obs: np.ndarray) -> np.ndarray:
    """A PD controller towards the pad: tilt towards it, damped by the
    velocity, then rate commands that close the tilt error. Pitching nose
    down (+) drifts to +x; rolling right side down (+) drifts to -y."""
    pad_dx, pad_dy, vx, vy, roll, pitch = obs[12], obs[13], obs[3], obs[4], obs[6], obs[7]
    pitch_goal = np.clip(0.15 * pad_dx - 0.25 * vx, -0.3, 0.3)
    roll_goal = -np.clip(0.15 * pad_dy - 0.25 * vy, -0.3, 0.3)
    return np.clip(2.0 * np.array([roll_goal - roll, pitch_goal - pitch]), -1.0, 1.0).astype(np.float32)


def sim_time(env: AirSimLanding) -> float:
    return env.rpc.call("standinSimTime")


def check_obs(env: AirSimLanding, obs: np.ndarray) -> None:
    assert obs.shape == (15,) and obs.dtype == np.float32, f"observation {obs.shape} {obs.dtype}"
    assert np.all(np.isfinite(obs)), f"observation not finite: {obs}"
    assert env.observation_space.contains(obs), f"observation outside its space: {obs}"


def run_episode(env: AirSimLanding, seed: int):
    """Steps one episode with `steer`: (steps, sim seconds, last obs, info, terminated, truncated)."""
    obs, _ = env.reset(seed=seed)
    check_obs(env, obs)
    t0, steps = sim_time(env), 0
    while True:
        obs, reward, terminated, truncated, info = env.step(steer(obs))
        check_obs(env, obs)
        assert math.isfinite(reward), f"reward {reward}"
        steps += 1
        if terminated or truncated:
            return steps, sim_time(env) - t0, obs, info, terminated, truncated
        assert "episode_metrics" not in info, f"metrics before the end, step {steps}: {info}"


def test_lockstep(port: int) -> str:
    env = AirSimLanding(port=port, lockstep=True, clock_speed=CLOCK_SPEED)
    lines, total_steps, total_sim = [], 0, 0.0
    try:
        for episode in range(EPISODES):
            steps, sim_seconds, obs, info, terminated, truncated = run_episode(env, seed=100 + episode)
            metrics = info.get("episode_metrics")
            assert terminated and not truncated, f"episode {episode} ended terminated={terminated} truncated={truncated}: {info}"
            assert info["outcome"] == "landed", f"episode {episode}: {info} at {obs}"
            assert metrics is not None and set(metrics) == {"success", "touchdown_error"}, f"metrics {metrics}"
            assert metrics["success"] == 1.0 and 0.0 <= metrics["touchdown_error"] <= env.pad_radius, f"metrics {metrics}"
            assert obs[2] <= env.touchdown_height, f"touchdown at height {obs[2]}"
            # Exactly one control period of sim time per step at clock speed 10
            # (the stand-in times simContinueForTime as AirSim does).
            assert abs(sim_seconds - steps * ACTION_SECONDS) < 1e-9, f"{steps} steps took {sim_seconds!r} s of sim time"
            total_steps, total_sim = total_steps + steps, total_sim + sim_seconds
            lines.append(f"  episode {episode}: {steps} steps, {sim_seconds:.3f} s sim, touchdown {metrics['touchdown_error']:.3f} m from the pad")
        first, _ = env.reset(seed=7)
        again, _ = env.reset(seed=7)
        other, _ = env.reset(seed=8)
        assert np.array_equal(first, again), f"same seed, different first observations:\n{first}\n{again}"
        assert not np.array_equal(first, other), "seeds 7 and 8 gave the same first observation"
        # The sim stays paused between steps in lockstep.
        t = sim_time(env)
        time.sleep(0.05)
        assert sim_time(env) == t, "the sim clock moved while paused"
    finally:
        env.close()
    lines.insert(0, f"lockstep: {EPISODES} episodes landed, {total_steps} steps = {total_sim:.3f} s sim (steps x {ACTION_SECONDS} exactly)")
    return "\n".join(lines)


def test_truncation(port: int) -> str:
    env = AirSimLanding(port=port, lockstep=True, clock_speed=CLOCK_SPEED, max_episode_steps=5)
    try:
        steps, _, _, info, terminated, truncated = run_episode(env, seed=1)
    finally:
        env.close()
    assert steps == 5 and truncated and not terminated, f"steps {steps} terminated {terminated} truncated {truncated}"
    assert set(info.get("episode_metrics", {})) == {"success", "touchdown_error"}, f"info {info}"
    assert info["episode_metrics"]["success"] == 0.0, f"info {info}"
    return "truncation: max_episode_steps=5 truncates at step 5 with metrics"


def test_off_pad(port: int) -> str:
    """Zero commands land straight down: beside the pad that is a crash."""
    env = AirSimLanding(port=port, lockstep=True, clock_speed=CLOCK_SPEED, start_region=3.0)
    try:
        obs, _ = env.reset(seed=11)
        start_distance, total = float(np.hypot(obs[0], obs[1])), 0.0
        assert start_distance > 1.0, f"seed 11 starts {start_distance} m from the pad"
        for _ in range(env.max_episode_steps):
            obs, reward, terminated, truncated, info = env.step(np.zeros(2, dtype=np.float32))
            total += reward
            if terminated or truncated:
                break
    finally:
        env.close()
    metrics = info.get("episode_metrics", {})
    assert terminated and info["outcome"] == "crashed" and metrics.get("success") == 0.0, f"{info}"
    assert abs(metrics["touchdown_error"] - start_distance) < 0.01, f"{metrics} from {start_distance} m"
    assert total < -10.0, f"return {total}"
    return f"off the pad: zero commands from {start_distance:.2f} m crash there, return {total:.1f}"


def test_steering(port: int) -> str:
    """uav_landing.rs's signs, through AirSim's NED/FRD: pitch + drifts to
    +x, roll + (right side down) drifts to -y."""
    env = AirSimLanding(port=port, lockstep=True, clock_speed=CLOCK_SPEED)
    try:
        drift = {}
        for name, action in (("pitch", [0.0, 0.5]), ("roll", [0.5, 0.0])):
            obs, _ = env.reset(seed=2)
            start = obs.copy()
            for a in [action] * 3 + [[0.0, 0.0]] * 10:
                obs, *_ = env.step(np.array(a, dtype=np.float32))
            drift[name] = obs[:2] - start[:2]
            assert obs[2] < start[2] - 0.5, f"{name}: no descent, height {start[2]} -> {obs[2]}"
    finally:
        env.close()
    assert drift["pitch"][0] > 0.05 and abs(drift["pitch"][1]) < 0.01, f"pitch + drifted by {drift['pitch']}"
    assert drift["roll"][1] < -0.05 and abs(drift["roll"][0]) < 0.01, f"roll + drifted by {drift['roll']}"
    return f"steering: pitch + drifts (x, y) {np.round(drift['pitch'], 3)}, roll + {np.round(drift['roll'], 3)}"


def test_rpc_errors(port: int) -> str:
    """Errors name the method; a move before enableApiControl fails as in AirSim."""
    with RpcClient("127.0.0.1", port, timeout=5.0) as rpc:
        assert rpc.call("ping") is True
        for method, params in (("noSuchCall", ()), ("simPause", ())):
            try:
                rpc.call(method, *params)
            except RpcError as e:
                assert e.method == method and method in str(e), f"{e!r}"
            else:
                raise AssertionError(f"{method}{params} did not fail")
        rpc.call("reset")
        rpc.call_async("moveByAngleRatesZ", 0.0, 0.0, 0.0, -1.0, 0.1, "")
        try:
            rpc.call("ping")  # the move's error comes back with the next call
        except RpcError as e:
            assert e.method == "moveByAngleRatesZ", f"{e!r}"
        else:
            raise AssertionError("a move without API control did not fail")
        assert rpc.call("ping") is True
    return "rpc: errors name their method, an async call's error surfaces on the next call"


def test_clock_speed_mismatch(port: int) -> str:
    env = AirSimLanding(port=port, lockstep=True, clock_speed=1.0)
    try:
        env.reset(seed=0)
    except ValueError as e:
        assert "ClockSpeed 10" in str(e), f"{e}"
    else:
        raise AssertionError("clock_speed 1 against a simulator at ClockSpeed 10 was accepted")
    finally:
        env.close()
    return "clock speed: clock_speed 1 against ClockSpeed 10 is refused"


def run_delay_seconds(pids) -> float:
    """Seconds the threads of these processes have waited, runnable, for a
    CPU (Linux's /proc/PID/task/TID/schedstat, second field); 0 where the
    kernel does not say."""
    total = 0
    for pid in pids:
        for stat in Path(f"/proc/{pid}/task").glob("*/schedstat"):
            try:
                total += int(stat.read_text().split()[1])
            except (OSError, IndexError, ValueError):
                pass  # a thread that ended meanwhile
    return total / 1e9


def test_free_running() -> str:
    """Without lockstep, steps are paced by the wall clock at the sim's
    speed. On a busy machine a step wakes late by however long this process
    (or the stand-in answering it) waited for a CPU: that wait, measured
    from the kernel's own count, is allowed on top of the pacing's margin,
    so the bound holds at any load and still fails a pacing that sleeps
    too long (or too little) by itself."""
    # A stand-in of its own at clock speed 1: at 10 its physics (3 ms steps
    # in Python, caught up on each call) needs more CPU than a loaded
    # machine gives it, and falls ever further behind.
    clock_speed, steps = 1.0, 20
    proc, port = start_standin(clock_speed)
    pids = (os.getpid(), proc.pid)
    # Zero commands (a steering loop whose steps the machine stretches can
    # tip the craft over) from 50-60 m, descending at most 1 m/s: no episode
    # ends within the steps even when they take several times as long.
    env = AirSimLanding(port=port, lockstep=False, clock_speed=clock_speed, min_start_height=50.0, max_start_height=60.0)
    try:
        obs, _ = env.reset(seed=3)
        sim0, wall0, delay0 = sim_time(env), time.monotonic(), run_delay_seconds(pids)
        for _ in range(steps):
            obs, _, terminated, truncated, info = env.step(np.zeros(2, dtype=np.float32))
            check_obs(env, obs)
            assert not (terminated or truncated), f"a free-running episode ended within {steps} steps: {info} at {obs}"
        wall, sim_seconds = time.monotonic() - wall0, sim_time(env) - sim0
        delayed = run_delay_seconds(pids) - delay0
    finally:
        env.close()
        stop_standin(proc)
    expected = steps * ACTION_SECONDS / clock_speed
    said = f"{steps} steps took {wall:.3f} s wall and {sim_seconds:.3f} s sim, expected about {expected:.3f} s wall; waits for a CPU {delayed:.3f} s"
    assert 0.9 * expected <= wall <= 1.2 * expected + 0.05 + delayed, said
    sim_expected = steps * ACTION_SECONDS
    assert 0.8 * sim_expected <= sim_seconds <= 1.2 * sim_expected + clock_speed * (0.05 + delayed), said
    return f"free-running at clock speed {clock_speed:g}: {said}"


def stop_standin(proc) -> None:
    proc.terminate()
    proc.wait(timeout=10)
    proc.stdout.close()


def main() -> None:
    proc, port = start_standin(CLOCK_SPEED)
    try:
        # One stand-in, a client per test, one after another.
        tests = (test_lockstep, test_truncation, test_off_pad, test_steering, test_rpc_errors,
                 test_clock_speed_mismatch)  # fmt: skip
        summary = [test(port) for test in tests]
    finally:
        stop_standin(proc)
    summary.append(test_free_running())
    print("\n".join(summary))
    print("ok")


if __name__ == "__main__":
    main()
