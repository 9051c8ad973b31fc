"""AirSimLanding: irl's uav-landing task (core/src/envs/uav_landing.rs)
flown in AirSim, as a gymnasium environment.

    >>> from irl.envs.airsim import AirSimLanding
    >>> env = AirSimLanding(port=41451, lockstep=True)  # AirSim's own port
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape
    (15,)
    >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    >>> env.close()

It talks to AirSim's multirotor API (SimMode "Multirotor", SimpleFlight)
through irl.envs.airsim_rpc, a msgpack-RPC client that needs only
`msgpack` (the `airsim` package does not install as it is on Python 3.11).

Frames. AirSim reports positions and velocities in its NED world frame
(x north = forward at the start, y east = right, z down) and body rates in
the FRD body frame. The task's frame is uav_landing.rs's: x forward, y left,
z up, body FLU, positions relative to the pad, so y and z (and the pitch
and yaw angles and rates) change sign and z is the height above the pad.
The pad's centre is `pad_ned` in AirSim's NED frame: by default AirSim's
origin, where the vehicle starts, on the ground.

Observation (15), as uav_landing.rs's OBSERVATION_NAMES: x, y, z, vx, vy,
vz, roll, pitch, yaw, roll_rate, pitch_rate, yaw_rate, pad_dx, pad_dy,
pad_radius. Actions (2, in [-1, 1]): roll- and pitch-rate goals times
MAX_RATE (2.5 rad/s), narrowed near SimpleFlight's tilt limit (pi/5.5) and
with yaw held at 0, as uav_landing.rs's controller does (here once per step,
on the last reading, since AirSim's rate mode has no tilt limit).

Vertical control: uav_landing.rs flies the height itself (a PI loop on
vertical speed towards a descent goal of 0.3 m/s per metre of height, kept
in [0.3, 1] m/s), so the agent only steers. AirSim takes no vertical-speed
goal with rate commands: of its two rate calls, moveByAngleRatesThrottle
would need the hover throttle of the vehicle and a climb loop run here at
10 Hz, while moveByAngleRatesZ lets SimpleFlight's own z loop (position P
0.25 times its 6 m/s velocity limit, then its velocity PI) run at the
physics rate. This adapter sends moveByAngleRatesZ with a z goal just below
the craft: the descent goal divided by 1.5 m/s per metre, so SimpleFlight
descends at uav_landing.rs's descent speed. Each command lasts two control
periods so that SimpleFlight's 60 ms API timeout (which switches it to
position hold) never fires between steps; the next command replaces it.

Episodes start at rest at a random point above the start region (x, y in
+-start_region of the pad, height in [min_start_height, max_start_height],
drawn from `self.np_random` in that order), level, facing yaw 0: AirSim's
`reset`, then `simSetVehiclePose`. (uav_landing.rs also draws a small
starting velocity; simSetVehiclePose sets no velocity.) An episode is
terminated on
- touchdown: the height reaches `touchdown_height`, or AirSim says Landed
  after it has flown, or a collision with a floor (normal pointing up). It
  is a success if it is inside the pad radius, slower than
  max_touchdown_speed and tilted less than max_touchdown_tilt (the larger
  of the readings before and after touchdown: readings are 99 ms apart);
- a crash: any other collision, or a tilt beyond CRASH_TILT (1 rad);
- leaving uav_landing.rs's box (start region + 5 m around the pad, up to
  max_start_height + 5 m).
Truncation follows gymnasium's TimeLimit: the step that makes
`max_episode_steps` steps is truncated (possibly terminated too).
max_episode_steps=None applies no limit here (wrap it in
gymnasium.wrappers.TimeLimit, or let irl.worker apply the job's; the step
such an outside limit truncates carries no episode_metrics). The step
that ends an episode has info["episode_metrics"] = {"success": 0.0 or 1.0,
"touchdown_error": horizontal metres from the pad centre}, as uav_landing.rs
reports them; info["outcome"] is "flying", "landed", "crashed" or
"out_of_bounds".

Reward: uav_landing.rs's shaping: minus the horizontal distance to the pad
times the step's length in seconds (here sampled once per step, at its
end, where uav_landing.rs sums every 3 ms physics step), +10 on a
successful touchdown, -10 on a crash or leaving the box.

Clock. AirSim's ClockSpeed (settings.json) sets how many simulated seconds
pass per wall second; `clock_speed` must be the same (at connecting, the
adapter checks it against getSettingsString where AirSim has that call).
Without lockstep the simulator runs freely; each step sends the command and
sleeps until control_period / clock_speed wall seconds after the previous
step's wake-up (so RPC time is absorbed). With lockstep=True the simulator
is paused at reset and each step sends the command, calls
simContinueForTime and polls simIsPaused until AirSim has paused itself
again, so the simulator is frozen while the agent thinks. AirSim's
multirotor mode times simContinueForTime's argument on the wall clock (its
physics thread's executor; ClockSpeed shortens that thread's loop period),
so the adapter asks for control_period / clock_speed: each action lasts
control_period simulated seconds, to within a physics step (3 ms) as AirSim
schedules it, at any ClockSpeed the machine keeps up with. (Recent AirSim
answers simContinueForTime only when it has paused again; the poll covers
releases that answer at once.)

AirSim calls made: on connecting ping, getServerVersion,
getMinRequiredClientVersion, getSettingsString; at reset simPause
(lockstep), reset, enableApiControl, armDisarm, simSetVehiclePose,
getMultirotorState, moveByAngleRatesZ, simGetCollisionInfo; each step
moveByAngleRatesZ, simContinueForTime and simIsPaused (lockstep),
getMultirotorState, simGetCollisionInfo; at close simPause(False)
(lockstep).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from typing import Any, Dict, Optional, Sequence, Tuple

import gymnasium
import numpy as np
from gymnasium import spaces

from .airsim_rpc import RpcClient, RpcError

OBSERVATION_NAMES = (
    "x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw",
    "roll_rate", "pitch_rate", "yaw_rate", "pad_dx", "pad_dy", "pad_radius",
)  # fmt: skip
ACTION_NAMES = ("roll_rate_command", "pitch_rate_command")
# uav_landing.rs: 33 physics steps of 3 ms per action, 300 actions.
ACTION_SECONDS = 0.099
MAX_EPISODE_STEPS = 300
# SimpleFlight's rate limit, tilt limit and angle P gain (uav_landing.rs's ControllerParams).
MAX_RATE = 2.5
MAX_TILT = math.pi / 5.5
ANGLE_P = 2.5
DESCENT_RATE_PER_METRE, MIN_DESCENT_SPEED, MAX_DESCENT_SPEED = 0.3, 0.3, 1.0
# SimpleFlight's z loop: vertical speed goal per metre of z error (position
# P 0.25, output in [-1, 1], times the 6 m/s velocity limit).
Z_SPEED_PER_METRE = 0.25 * 6.0
SUCCESS_BONUS = CRASH_PENALTY = 10.0
BOUNDS_MARGIN = 5.0
CRASH_TILT = 1.0
# A collision whose normal has at least this upward component is a floor.
FLOOR_NORMAL = 0.7
# AirSim's LandedState.
LANDED = 0
COMMAND_PERIODS = 2.0
# The client version AirSim's Python client reports.
CLIENT_VERSION = 1

# NED <-> (x forward, y left, z up), and FRD <-> FLU: y and z change sign.
_FLIP = np.array([1.0, -1.0, -1.0])


@dataclass
class _Craft:
    """One reading of the vehicle in the task's frame, relative to the pad."""

    position: np.ndarray
    velocity: np.ndarray
    euler: np.ndarray  # roll, pitch, yaw
    rates: np.ndarray  # body roll, pitch, yaw rates
    tilt: float
    landed: bool

    @property
    def pad_distance(self) -> float:
        return float(math.hypot(self.position[0], self.position[1]))

    @property
    def speed(self) -> float:
        return float(np.linalg.norm(self.velocity))


class AirSimLanding(gymnasium.Env):
    """Land an AirSim multirotor on a pad (see the module docstring)."""

    metadata = {"render_modes": []}

    def __init__(
        self,
        address: str = "127.0.0.1",
        port: int = 41451,
        clock_speed: float = 1.0,
        lockstep: bool = False,
        control_period: float = ACTION_SECONDS,
        max_episode_steps: Optional[int] = MAX_EPISODE_STEPS,
        vehicle_name: str = "",
        pad_radius: float = 0.5,
        start_region: float = 3.0,
        min_start_height: float = 3.0,
        max_start_height: float = 5.0,
        max_touchdown_speed: float = 1.0,
        max_touchdown_tilt: float = 0.35,
        touchdown_height: float = 0.1,
        pad_ned: Sequence[float] = (0.0, 0.0, 0.0),
        rpc_timeout: float = 10.0,
    ):
        self.address, self.port, self.vehicle_name = address, port, vehicle_name
        self.clock_speed, self.lockstep, self.control_period = float(clock_speed), bool(lockstep), float(control_period)
        self.max_episode_steps = _step_limit(max_episode_steps)
        self.pad_radius, self.start_region = float(pad_radius), float(start_region)
        self.min_start_height, self.max_start_height = float(min_start_height), float(max_start_height)
        self.max_touchdown_speed, self.max_touchdown_tilt = float(max_touchdown_speed), float(max_touchdown_tilt)
        self.touchdown_height, self.rpc_timeout = float(touchdown_height), float(rpc_timeout)
        self.pad_ned = np.asarray(pad_ned, dtype=np.float64).reshape(3)
        self._check_options()
        self.observation_space = self._observation_box()
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._rpc: Optional[RpcClient] = None
        self._craft: Optional[_Craft] = None
        self._steps, self._ended, self._airborne = 0, False, False
        self._collision_stamp, self._wake = 0, 0.0

    @property
    def rpc(self) -> Optional[RpcClient]:
        """The connection to AirSim (after the first reset), for other calls."""
        return self._rpc

    # ---- gymnasium API ----

    def reset(self, *, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None):
        super().reset(seed=seed)
        rpc, name = self._connect(), self.vehicle_name
        if self.lockstep:
            # AirSim's reset completes on the simulator's ticks: let it run.
            rpc.call("simPause", False)
        # reset also disarms SimpleFlight and takes API control back.
        rpc.call("reset")
        rpc.call("enableApiControl", True, name)
        rpc.call("armDisarm", True, name)
        if self.lockstep:
            rpc.call("simPause", True)
        rpc.call("simSetVehiclePose", _pose(self._to_ned(self._draw_start())), True, name)
        self._craft = self._read()
        self._steps, self._ended, self._airborne = 0, False, not self._craft.landed
        # Armed but idle, SimpleFlight would let the craft drop until the
        # first step: command the descent at once.
        self._command(np.zeros(2))
        self._wake = time.monotonic()
        self._collision_stamp = rpc.call("simGetCollisionInfo", name).get("time_stamp", 0)
        return self._observation(self._craft), {}

    def step(self, action):
        if self._craft is None or self._ended:
            why = "call reset() first" if self._craft is None else "the episode has ended; call reset()"
            raise RuntimeError(f"AirSimLanding: {why}")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (2,) or not np.all(np.isfinite(a)):
            raise ValueError(f"AirSimLanding: the action must be 2 finite numbers, got {action!r}")
        before = self._craft
        self._command(np.clip(a, -1.0, 1.0))
        self._advance()
        craft = self._craft = self._read()
        outcome = self._outcome(before, craft, self._new_collision())
        self._airborne = self._airborne or not craft.landed
        self._steps += 1
        terminated = outcome != "flying"
        truncated = self.max_episode_steps is not None and self._steps >= self.max_episode_steps
        reward = -craft.pad_distance * self.control_period + _bonus(outcome)
        info: Dict[str, Any] = {"outcome": outcome}
        if terminated or truncated:
            self._ended = True
            info["episode_metrics"] = {"success": float(outcome == "landed"), "touchdown_error": craft.pad_distance}
        return self._observation(craft), float(reward), terminated, bool(truncated), info

    def close(self):
        rpc, self._rpc = self._rpc, None
        if rpc is not None:
            try:
                if self.lockstep:
                    rpc.call("simPause", False)  # don't leave the simulator frozen
            except (OSError, RuntimeError):
                pass  # closing anyway
            finally:
                rpc.close()
        super().close()

    # ---- options and spaces ----

    def _check_options(self) -> None:
        positive = ("pad_radius", "min_start_height", "control_period", "clock_speed", "max_touchdown_speed",
                    "max_touchdown_tilt", "touchdown_height", "rpc_timeout")  # fmt: skip
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"AirSimLanding: {name} must be positive, got {getattr(self, name)}")
        if not self.start_region >= 0:
            raise ValueError(f"AirSimLanding: start_region must be >= 0, got {self.start_region}")
        if not self.max_start_height >= self.min_start_height:
            raise ValueError(f"AirSimLanding: max_start_height ({self.max_start_height}) must be >= min_start_height ({self.min_start_height})")

    def _observation_box(self) -> spaces.Box:
        # uav_landing.rs's bounds; unbounded quantities as float32's max.
        bound, top, big, pi = self.start_region + BOUNDS_MARGIN, self.max_start_height + BOUNDS_MARGIN, np.finfo(np.float32).max, math.pi
        low = [-bound, -bound, 0.0, -big, -big, -big, -pi, -pi, -pi, -big, -big, -big, -2 * bound, -2 * bound, 0.0]
        high = [bound, bound, top, big, big, big, pi, pi, pi, big, big, big, 2 * bound, 2 * bound, big]
        return spaces.Box(np.array(low, dtype=np.float32), np.array(high, dtype=np.float32), dtype=np.float32)

    # ---- talking to AirSim ----

    def _connect(self) -> RpcClient:
        if self._rpc is None:
            rpc = RpcClient(self.address, self.port, timeout=self.rpc_timeout)
            try:
                if not rpc.call("ping"):
                    raise ConnectionError(f"AirSim at {self.address}:{self.port} did not answer ping")
                server, wanted = rpc.call("getServerVersion"), rpc.call("getMinRequiredClientVersion")
                if wanted > CLIENT_VERSION:
                    where = f"AirSim at {self.address}:{self.port} (API version {server})"
                    raise RuntimeError(f"{where} wants client version {wanted}; this adapter speaks {CLIENT_VERSION}")
                self._check_clock_speed(rpc)
            except BaseException:
                rpc.close()
                raise
            self._rpc = rpc
        return self._rpc

    def _check_clock_speed(self, rpc: RpcClient) -> None:
        """A clock_speed other than the simulator's ClockSpeed would pace
        every step wrongly: refuse it. AirSim before 1.5 has no
        getSettingsString; then the caller is trusted."""
        try:
            settings = json.loads(rpc.call("getSettingsString"))
        except RpcError:
            return
        speed = float(settings.get("ClockSpeed", 1.0))
        if not math.isclose(speed, self.clock_speed, rel_tol=1e-9):
            where = f"the simulator at {self.address}:{self.port}"
            raise ValueError(f"AirSimLanding: {where} runs at ClockSpeed {speed:g}, but clock_speed is {self.clock_speed:g}")

    def _read(self) -> _Craft:
        return _craft(self._rpc.call("getMultirotorState", self.vehicle_name), self.pad_ned)

    def _command(self, a: np.ndarray) -> None:
        """Sends rate goals for actions `a` and the descent's z goal."""
        roll, pitch, yaw = self._craft.euler
        roll_rate, pitch_rate = _limited_rate(a[0], roll), _limited_rate(a[1], pitch)
        yaw_rate = MAX_RATE * float(np.clip(ANGLE_P * -yaw, -1.0, 1.0))
        z_goal = self._z_goal(float(self._craft.position[2]))
        # AirSim's rates are FRD: pitch and yaw change sign (as the airsim
        # package's moveByAngleRatesZAsync does before sending).
        duration = COMMAND_PERIODS * self.control_period
        self._rpc.call_async("moveByAngleRatesZ", roll_rate, -pitch_rate, -yaw_rate, z_goal, duration, self.vehicle_name)

    def _z_goal(self, height: float) -> float:
        """The NED z to aim at so that SimpleFlight descends at uav_landing.rs's speed."""
        speed = min(max(DESCENT_RATE_PER_METRE * max(height, 0.0), MIN_DESCENT_SPEED), MAX_DESCENT_SPEED)
        return float(self.pad_ned[2] - height + speed / Z_SPEED_PER_METRE)

    def _advance(self) -> None:
        """Lets one control period pass in the simulator."""
        if self.lockstep:
            # Wall seconds: AirSim runs them at ClockSpeed.
            self._rpc.call("simContinueForTime", self.control_period / self.clock_speed)
            self._wait_paused()
        else:
            # Wake a period after the last wake-up, not after this step's
            # RPCs; a late step does not shorten the next one.
            now = time.monotonic()
            self._wake = max(self._wake + self.control_period / self.clock_speed, now)
            time.sleep(self._wake - now)

    def _wait_paused(self) -> None:
        wall = self.control_period / self.clock_speed
        patience = max(10.0, 100.0 * wall)
        deadline = time.monotonic() + patience
        while not self._rpc.call("simIsPaused"):
            if time.monotonic() > deadline:
                raise TimeoutError(f"AirSim did not pause after simContinueForTime({wall:g}) in {patience:g} s")
            time.sleep(min(0.002, wall / 20))

    def _new_collision(self) -> Optional[str]:
        """'floor', 'obstacle' or None: a collision since the last look.
        AirSim clears its collision info on reading it (older releases keep
        it, so a collision is new only if its time stamp is)."""
        info = self._rpc.call("simGetCollisionInfo", self.vehicle_name)
        stamp = info.get("time_stamp", 0)
        if not info.get("has_collided") or stamp <= self._collision_stamp:
            return None
        self._collision_stamp = stamp
        return "floor" if _vec(info["normal"])[2] < -FLOOR_NORMAL else "obstacle"

    # ---- the task ----

    def _draw_start(self) -> np.ndarray:
        r, rng = self.start_region, self.np_random
        x, y = rng.uniform(-r, r), rng.uniform(-r, r)
        return np.array([x, y, rng.uniform(self.min_start_height, self.max_start_height)])

    def _to_ned(self, position: np.ndarray) -> np.ndarray:
        return self.pad_ned + position * _FLIP

    def _outcome(self, before: _Craft, craft: _Craft, collision: Optional[str]) -> str:
        if craft.tilt > CRASH_TILT:
            return "crashed"
        touched = craft.position[2] <= self.touchdown_height or (craft.landed and self._airborne) or collision == "floor"
        if touched:
            speed, tilt = max(before.speed, craft.speed), max(before.tilt, craft.tilt)
            soft = speed <= self.max_touchdown_speed and tilt <= self.max_touchdown_tilt
            return "landed" if soft and craft.pad_distance <= self.pad_radius else "crashed"
        if collision is not None:
            return "crashed"
        bound = self.start_region + BOUNDS_MARGIN
        x, y, z = craft.position
        if abs(x) > bound or abs(y) > bound or z > self.max_start_height + BOUNDS_MARGIN:
            return "out_of_bounds"
        return "flying"

    def _observation(self, craft: _Craft) -> np.ndarray:
        pad = -craft.position[:2]  # the pad relative to the craft
        parts = (craft.position, craft.velocity, craft.euler, craft.rates, pad, [self.pad_radius])
        return np.concatenate(parts).astype(np.float32)


def _step_limit(n: Any) -> Optional[int]:
    """max_episode_steps as an int (a job file's 300.0 is 300), None for no limit."""
    if n is None:
        return None
    if isinstance(n, bool) or not isinstance(n, (int, float, np.integer, np.floating)) or n != int(n) or n < 1:
        raise ValueError(f"AirSimLanding: max_episode_steps must be a positive whole number or None, got {n!r}")
    return int(n)


def _bonus(outcome: str) -> float:
    return {"landed": SUCCESS_BONUS, "flying": 0.0}.get(outcome, -CRASH_PENALTY)


def _limited_rate(command: float, angle: float) -> float:
    """uav_landing.rs's rate goal: the command times MAX_RATE, bounded by
    the angle loop near +-MAX_TILT so the craft can roll back but not past."""
    hi = MAX_RATE * float(np.clip(ANGLE_P * (MAX_TILT - angle), -1.0, 1.0))
    lo = MAX_RATE * float(np.clip(ANGLE_P * (-MAX_TILT - angle), -1.0, 1.0))
    return float(np.clip(command * MAX_RATE, lo, hi))


def _vec(v: Dict[str, float]) -> np.ndarray:
    return np.array([v["x_val"], v["y_val"], v["z_val"]], dtype=np.float64)


def _pose(ned: np.ndarray) -> Dict[str, Dict[str, float]]:
    """An AirSim Pose at `ned`, level, yaw 0."""
    x, y, z = (float(c) for c in ned)
    return {
        "position": {"x_val": x, "y_val": y, "z_val": z},
        "orientation": {"w_val": 1.0, "x_val": 0.0, "y_val": 0.0, "z_val": 0.0},
    }


def _craft(state: Dict[str, Any], pad_ned: np.ndarray) -> _Craft:
    """The task's view of AirSim's getMultirotorState."""
    k = state["kinematics_estimated"]
    q = k["orientation"]
    # Changing both frames by a half turn about x keeps w and x of the
    # body-to-world quaternion and negates y and z.
    w, x, y, z = q["w_val"], q["x_val"], -q["y_val"], -q["z_val"]
    return _Craft(
        position=(_vec(k["position"]) - pad_ned) * _FLIP,
        velocity=_vec(k["linear_velocity"]) * _FLIP,
        euler=np.array(_euler(w, x, y, z)),
        rates=_vec(k["angular_velocity"]) * _FLIP,  # AirSim's are body (FRD) rates
        tilt=math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y)))),
        landed=state.get("landed_state") == LANDED,
    )


def _euler(w: float, x: float, y: float, z: float) -> Tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw) of a unit quaternion."""
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw
