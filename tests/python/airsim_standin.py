"""A stand-in AirSim server for testing irl.envs.airsim without Unreal.

    python tests/python/airsim_standin.py PORT [--clock-speed 10] [--vehicle-name Drone1]

PORT 0 picks a free port; the first line on stdout is `listening on PORT`.
It speaks msgpack-RPC (as AirSim's rpclib server) on 127.0.0.1 and answers
exactly the calls irl.envs.airsim makes, with AirSim's names, argument
layouts and struct fields: ping, getServerVersion,
getMinRequiredClientVersion, getSettingsString, reset, enableApiControl,
armDisarm, simPause, simIsPaused, simContinueForTime, simSetVehiclePose,
getMultirotorState, simGetCollisionInfo, moveByAngleRatesZ; and one of its
own, standinSimTime (simulated seconds so far), for tests.

The vehicle is a point mass with an attitude: body rates follow the
commanded rates through a 30 ms lag, the attitude integrates them, thrust
acts along the body's up axis, with gravity and linear drag. The thrust
comes from a SimpleFlight-like z loop (moveByAngleRatesZ's z goal: 1.5 m/s
of vertical speed goal per metre, then a P loop on vertical speed). The
ground is NED z = 0, the start point: touching it sets landed; touching it
tilted by more than 1 rad is a collision. Frames are AirSim's: NED world,
FRD body, body-to-world quaternions.

The sim clock runs at --clock-speed times wall time when not paused (the
physics, in fixed 3 ms steps, is caught up whenever a call comes, and
every 10 ms; on a machine too busy for that speed the clock slips behind,
as AirSim's does).
simContinueForTime(seconds) unpauses for `seconds` of wall time, as AirSim's
multirotor mode does, i.e. exactly seconds x clock speed of simulated time
(AirSim: to within a physics step), then pauses.
As in AirSim, moveByAngleRatesZ is answered when its duration has passed
(or a newer command replaces it); the goal stays after that. One asyncio
thread, any number of clients, one after another or at once.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import time
from typing import Any, Callable, Dict, List, Optional, Tuple

import msgpack
import numpy as np

STEP_NS = 3_000_000  # AirSim's physics step
# Physics steps one catch-up runs (about 50 ms of Python): 6 s of sim time
# at clock speed 1, 60 ms at 100.
MAX_CATCH_UP_STEPS = 2000
GRAVITY = 9.80665
MASS = 1.0
MAX_THRUST = 2.5 * MASS * GRAVITY
IDLE_THRUST = 0.05 * MAX_THRUST  # armed, no goal: SimpleFlight's min angling throttle
DRAG = 0.3  # N per m/s
RATE_LAG = 0.03  # s
Z_SPEED_PER_METRE, MAX_Z_SPEED = 1.5, 6.0  # SimpleFlight's z position loop
VERTICAL_P = 4.0  # 1/s
CRASH_TILT = 1.0
LANDED, FLYING = 0, 1
VERSION = 1


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ])  # fmt: skip


def body_z_in_world(q: np.ndarray) -> np.ndarray:
    """The body z axis (FRD: down) in world coordinates: R's third column."""
    w, x, y, z = q
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


def vec(v: np.ndarray) -> Dict[str, float]:
    return {"x_val": float(v[0]), "y_val": float(v[1]), "z_val": float(v[2])}


def quat(q: np.ndarray) -> Dict[str, float]:
    return {"w_val": float(q[0]), "x_val": float(q[1]), "y_val": float(q[2]), "z_val": float(q[3])}


class RpcFailure(Exception):
    """Answered as an rpclib error."""


class Vehicle:
    """The quadrotor and its firmware's state, NED/FRD."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.position, self.velocity = np.zeros(3), np.zeros(3)
        self.orientation, self.rates = np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3)
        self.api_control = self.armed = False
        self.grounded, self.landed = True, True
        self.goal: Optional[Tuple[float, float, float, float]] = None  # FRD rates, NED z
        self.collision = {"has_collided": False, "penetration_depth": 0.0, "time_stamp": 0, "normal": vec(np.zeros(3)),
                          "impact_point": vec(np.zeros(3)), "position": vec(np.zeros(3)), "object_name": "", "object_id": -1}  # fmt: skip

    def thrust(self, tilt_cos: float) -> float:
        if not self.armed:
            return 0.0
        if self.goal is None:
            return IDLE_THRUST
        speed_goal = float(np.clip((self.goal[3] - self.position[2]) * Z_SPEED_PER_METRE, -MAX_Z_SPEED, MAX_Z_SPEED))
        accel = VERTICAL_P * (speed_goal - self.velocity[2])  # NED: + is down
        return float(np.clip(MASS * (GRAVITY - accel) / max(tilt_cos, 0.3), 0.0, MAX_THRUST))

    def step(self, dt: float, now_ns: int) -> None:
        down = body_z_in_world(self.orientation)
        thrust = self.thrust(down[2])
        if self.grounded and thrust * down[2] <= MASS * GRAVITY:
            return  # resting on the ground
        self.grounded = False
        goal = np.array(self.goal[:3]) if self.goal is not None and self.armed else np.zeros(3)
        self.rates += (goal - self.rates) * (1.0 - math.exp(-dt / RATE_LAG))
        half = self.rates * dt / 2.0
        self.orientation = quat_multiply(self.orientation, np.array([1.0, *half]))
        self.orientation /= np.linalg.norm(self.orientation)
        force = -thrust * down + np.array([0.0, 0.0, MASS * GRAVITY]) - DRAG * self.velocity
        self.velocity += force / MASS * dt
        self.position += self.velocity * dt
        if self.landed and abs(self.velocity[2]) > 0.01 and thrust > 0.1 * MAX_THRUST:
            self.landed = False  # SimpleFlight's take-off detection
        if self.position[2] >= 0.0:
            self.touch_ground(now_ns)

    def touch_ground(self, now_ns: int) -> None:
        tilt = math.acos(float(np.clip(body_z_in_world(self.orientation)[2], -1.0, 1.0)))
        if tilt > CRASH_TILT:
            self.collision.update(has_collided=True, penetration_depth=float(self.position[2]), time_stamp=now_ns,
                                  normal=vec(np.array([0.0, 0.0, -1.0])), impact_point=vec(self.position),
                                  position=vec(self.position), object_name="Ground", object_id=0)  # fmt: skip
        self.position[2] = 0.0
        self.velocity[:] = 0.0
        self.rates[:] = 0.0
        self.grounded = self.landed = True

    def state(self, now_ns: int) -> Dict[str, Any]:
        kinematics = {"position": vec(self.position), "orientation": quat(self.orientation),
                      "linear_velocity": vec(self.velocity), "angular_velocity": vec(self.rates),
                      "linear_acceleration": vec(np.zeros(3)), "angular_acceleration": vec(np.zeros(3))}  # fmt: skip
        gps = {"latitude": 47.641468, "longitude": -122.140165, "altitude": 122.0 - float(self.position[2])}
        rc = {"timestamp": 0, "pitch": 0.0, "roll": 0.0, "throttle": 0.0, "yaw": 0.0, "switches": 0,
              "vendor_id": "", "is_initialized": False, "is_valid": False}  # fmt: skip
        return {"collision": dict(self.collision), "kinematics_estimated": kinematics, "gps_location": gps,
                "timestamp": now_ns, "landed_state": LANDED if self.landed else FLYING, "rc_data": rc,
                "ready": True, "ready_message": "", "can_arm": True}  # fmt: skip


class Sim:
    """The world: one vehicle, the sim clock, the pending move answers."""

    def __init__(self, clock_speed: float, vehicle_name: str) -> None:
        self.clock_speed, self.vehicle_name = clock_speed, vehicle_name
        self.vehicle = Vehicle()
        self.now_ns, self.paused, self.until_ns = 0, False, None
        self._anchor()
        # (answer, end) of the running move command: answer(result) replies to its caller.
        self.move: Optional[Tuple[Callable[[Any], None], int]] = None
        self.methods: Dict[str, Callable[..., Any]] = {
            "ping": lambda: True,
            "getServerVersion": lambda: VERSION,
            "getMinRequiredClientVersion": lambda: VERSION,
            "reset": self.reset,
            "enableApiControl": self.enable_api_control,
            "armDisarm": self.arm_disarm,
            "simPause": self.pause,
            "simIsPaused": lambda: self.paused,
            "simContinueForTime": self.continue_for_time,
            "simSetVehiclePose": self.set_pose,
            "getMultirotorState": lambda name: self.check(name).state(self.now_ns),
            "simGetCollisionInfo": self.collision_info,
            "getSettingsString": self.settings_string,
            "standinSimTime": lambda: self.now_ns / 1e9,
        }

    # ---- the clock ----

    def _anchor(self) -> None:
        self.wall_anchor, self.sim_anchor = time.monotonic(), self.now_ns

    def catch_up(self) -> None:
        """Runs the physics up to where the clock has got to, at most
        MAX_CATCH_UP_STEPS at a time: on a machine too busy to keep up, the
        sim clock slips behind the wall (as AirSim's does when its physics
        cannot keep the ClockSpeed), where catching up whole would take ever
        longer and leave calls unanswered. A simContinueForTime still runs
        exactly its sim time, in more wall time."""
        if self.paused:
            return
        target = self.sim_anchor + int((time.monotonic() - self.wall_anchor) * self.clock_speed * 1e9)
        slipped = target > self.now_ns + MAX_CATCH_UP_STEPS * STEP_NS
        target = min(target, self.now_ns + MAX_CATCH_UP_STEPS * STEP_NS)
        if self.until_ns is not None and target >= self.until_ns:
            self.run_to(self.until_ns)
            self.paused, self.until_ns = True, None
        else:
            self.run_to(target)
            if slipped:
                self._anchor()

    def run_to(self, target_ns: int) -> None:
        # Physics steps on a fixed 3 ms grid, as AirSim's: how often the
        # clock is caught up must not change the flight.
        for k in range(self.now_ns // STEP_NS + 1, target_ns // STEP_NS + 1):
            self.vehicle.step(STEP_NS / 1e9, k * STEP_NS)
        self.now_ns = target_ns
        if self.move is not None and self.now_ns >= self.move[1]:
            self.end_move(True)

    # ---- calls ----

    def check(self, name: str) -> Vehicle:
        if name not in ("", self.vehicle_name):
            raise RpcFailure(f"Vehicle API for '{name}' is not available: no such vehicle")
        return self.vehicle

    def reset(self) -> None:
        self.end_move(False)
        self.vehicle.reset()

    def settings_string(self) -> str:
        vehicles = {self.vehicle_name: {"VehicleType": "SimpleFlight", "AutoCreate": True}}
        return json.dumps({"SettingsVersion": 1.2, "SimMode": "Multirotor", "ClockSpeed": self.clock_speed, "Vehicles": vehicles})

    def enable_api_control(self, enabled: bool, name: str) -> None:
        self.check(name).api_control = bool(enabled)

    def arm_disarm(self, arm: bool, name: str) -> bool:
        vehicle = self.check(name)
        if not vehicle.api_control:
            return False
        vehicle.armed, vehicle.goal = bool(arm), None
        return True

    def pause(self, is_paused: bool) -> None:
        if is_paused:
            self.paused, self.until_ns = True, None
        elif self.paused:
            self.paused = False
            self._anchor()

    def continue_for_time(self, seconds: float) -> None:
        # AirSim's multirotor mode times this on the wall clock, so it runs
        # `seconds` times the clock speed of simulated time (here exactly).
        self.until_ns = self.now_ns + round(float(seconds) * self.clock_speed * 1e9)
        if self.paused:
            self.paused = False
            self._anchor()

    def set_pose(self, pose: Dict[str, Any], ignore_collision: bool, name: str) -> None:
        vehicle = self.check(name)
        p, q = pose["position"], pose["orientation"]
        new_p = np.array([p["x_val"], p["y_val"], p["z_val"]], dtype=float)
        new_q = np.array([q["w_val"], q["x_val"], q["y_val"], q["z_val"]], dtype=float)
        # NaN components keep the current value, as in AirSim.
        vehicle.position = np.where(np.isnan(new_p), vehicle.position, new_p)
        if not np.isnan(new_q).any():
            vehicle.orientation = new_q / np.linalg.norm(new_q)
        vehicle.grounded = vehicle.position[2] >= 0.0

    def collision_info(self, name: str) -> Dict[str, Any]:
        vehicle = self.check(name)
        info = dict(vehicle.collision)
        vehicle.collision["has_collided"] = False  # read and reset, as getCollisionInfoAndReset
        return info

    def move_by_angle_rates_z(self, answer: Callable[[Any], None], args: List[Any]) -> None:
        roll_rate, pitch_rate, yaw_rate, z, duration, name = args
        vehicle = self.check(name)
        if not vehicle.api_control:
            raise RpcFailure("requestApiControl() must be called before using API control")
        self.end_move(False)  # a new command cancels the running one
        vehicle.goal = (float(roll_rate), float(pitch_rate), float(yaw_rate), float(z))
        self.move = (answer, self.now_ns + round(float(duration) * 1e9))

    def end_move(self, completed: bool) -> None:
        if self.move is not None:
            answer, self.move = self.move[0], None
            answer(completed)

    # ---- dispatch ----

    def dispatch(self, message: Any, send: Callable[[Any], None]) -> None:
        """Handles one request; `send` writes a message to its caller."""
        if not (isinstance(message, list) and len(message) == 4 and message[0] == 0):
            return  # notifications and junk: nothing to answer
        _, msgid, method, params = message
        answer = lambda result: send([1, msgid, None, result])  # noqa: E731
        self.catch_up()
        try:
            if method == "moveByAngleRatesZ":
                self.arity(method, params, 6)
                self.move_by_angle_rates_z(answer, params)
                return
            function = self.methods.get(method)
            if function is None:
                raise RpcFailure(f"rpclib: server could not find function '{method}' with argument count {len(params)}.")
            self.arity(method, params, function.__code__.co_argcount - (1 if hasattr(function, "__self__") else 0))
            answer(function(*params))
        except RpcFailure as e:
            send([1, msgid, str(e), None])
        except Exception as e:  # as rpclib answers for a handler that throws
            send([1, msgid, f"rpclib: function '{method}' (called with {len(params)} arg(s)) threw an exception: {e!r}", None])

    @staticmethod
    def arity(method: str, params: List[Any], n: int) -> None:
        if len(params) != n:
            raise RpcFailure(f"rpclib: function '{method}' (taking {n} arg(s)) called with {len(params)} arg(s)")


async def serve_client(sim: Sim, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    unpacker = msgpack.Unpacker(raw=False)

    def send(message: Any) -> None:
        if not writer.is_closing():
            writer.write(msgpack.packb(message, use_bin_type=True))

    try:
        while True:
            data = await reader.read(1 << 16)
            if not data:
                break
            unpacker.feed(data)
            for message in unpacker:
                sim.dispatch(message, send)
            await writer.drain()
    except (ConnectionError, OSError):
        pass
    finally:
        writer.close()


async def tick(sim: Sim) -> None:
    """Keeps the clock moving between calls, so that moves are answered on time."""
    while True:
        sim.catch_up()
        await asyncio.sleep(0.01)


async def main(argv: List[str]) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("port", type=int, help="TCP port on 127.0.0.1; 0 picks one")
    parser.add_argument("--clock-speed", type=float, default=1.0, help="simulated seconds per wall second")
    parser.add_argument("--vehicle-name", default="Drone1", help="the vehicle's name (\"\" also reaches it)")
    args = parser.parse_args(argv)
    if not args.clock_speed > 0:
        parser.error("--clock-speed must be positive")
    sim = Sim(args.clock_speed, args.vehicle_name)
    server = await asyncio.start_server(lambda r, w: serve_client(sim, r, w), "127.0.0.1", args.port)
    print(f"listening on {server.sockets[0].getsockname()[1]}", flush=True)
    ticker = asyncio.ensure_future(tick(sim))
    try:
        async with server:
            await server.serve_forever()
    finally:
        ticker.cancel()


if __name__ == "__main__":
    try:
        asyncio.run(main(sys.argv[1:]))
    except KeyboardInterrupt:
        pass
