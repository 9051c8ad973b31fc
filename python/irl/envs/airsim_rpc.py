"""A small msgpack-RPC client for AirSim's API server.

AirSim serves its API with rpclib, which speaks msgpack-RPC over TCP: a
request is `[0, msgid, method, params]`, its response
`[1, msgid, error, result]` (error None on success). `pip install airsim`
fails on Python 3.11: its setup.py imports the package, which needs numpy
and msgpack-rpc-python before they are there. Installed by hand first,
msgpack-rpc-python brings tornado 4 and the old `msgpack-python`, whose
`msgpack` module replaces msgpack 1.x's. This client needs only msgpack.

    >>> from irl.envs.airsim_rpc import RpcClient
    >>> rpc = RpcClient("127.0.0.1", 41451)
    >>> rpc.call("ping")
    True
    >>> state = rpc.call("getMultirotorState", "")  # a dict, as AirSim sends it
    >>> sorted(state["kinematics_estimated"]["position"])
    ['x_val', 'y_val', 'z_val']
    >>> rpc.close()

Structs travel as msgpack maps with AirSim's field names, e.g. a Vector3r
is `{"x_val": ..., "y_val": ..., "z_val": ...}` and a Pose
`{"position": Vector3r, "orientation": Quaternionr}`.

One connection, no reconnecting: a transport error closes the client and
every later call raises ConnectionError. A call that times out leaves the
connection open (its answer, if it comes, is matched by id and dropped).
Not thread-safe: one caller at a time.
"""

from __future__ import annotations

import itertools
import socket
import time
from typing import Any, Dict, Optional

import msgpack

REQUEST, RESPONSE = 0, 1
# msgpack-RPC message ids are 32-bit.
_MSGID_LIMIT = 2**32


class RpcError(RuntimeError):
    """The server answered a call with an error."""

    def __init__(self, method: str, error: Any):
        super().__init__(f"AirSim RPC {method}: {error}")
        self.method = method
        self.error = error


class RpcClient:
    """A blocking msgpack-RPC client; `timeout` bounds each call, in seconds."""

    def __init__(self, address: str = "127.0.0.1", port: int = 41451, timeout: float = 10.0):
        self.address, self.port, self.timeout = address, port, timeout
        try:
            self._sock: Optional[socket.socket] = socket.create_connection((address, port), timeout=timeout)
        except OSError as e:
            raise ConnectionError(f"AirSim RPC: cannot connect to {address}:{port}: {e}") from None
        # Small requests back to back: don't let Nagle hold them.
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._unpacker = msgpack.Unpacker(raw=False)
        self._ids = itertools.count(1)
        # Responses nobody waits for (call_async), by message id.
        self._detached: Dict[int, str] = {}
        self._deferred: Optional[RpcError] = None

    def call(self, method: str, *params: Any) -> Any:
        """Calls `method` and returns its result; raises RpcError if the
        server answers with an error, TimeoutError after `timeout` seconds."""
        msgid = self._send(method, params)
        result = self._wait(msgid, method)
        self._raise_deferred()
        return result

    def call_async(self, method: str, *params: Any) -> None:
        """Sends a call without waiting for its answer. AirSim answers its
        move* calls only when the command's duration is over (or a newer one
        replaces it), as the airsim package's `...Async` methods expect; the
        answer is read and dropped later, and an error in it is raised by
        the next `call`."""
        self._detached[self._send(method, params)] = method

    def close(self) -> None:
        if self._sock is not None:
            try:
                self._sock.close()
            finally:
                self._sock = None

    def __enter__(self) -> "RpcClient":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _send(self, method: str, params: tuple) -> int:
        sock = self._connected(method)
        msgid = next(self._ids) % _MSGID_LIMIT
        try:
            sock.sendall(msgpack.packb([REQUEST, msgid, method, list(params)], use_bin_type=True))
        except OSError as e:
            self.close()
            raise ConnectionError(f"AirSim RPC {method}: sending failed: {e}") from None
        return msgid

    def _wait(self, msgid: int, method: str) -> Any:
        deadline = time.monotonic() + self.timeout
        while True:
            for message in self._unpacker:
                done, result = self._take(message, msgid, method)
                if done:
                    return result
            self._receive(method, deadline)

    def _take(self, message: Any, msgid: int, method: str):
        """(True, result) if `message` answers `msgid`, else (False, None)."""
        if not (isinstance(message, list) and len(message) == 4 and message[0] == RESPONSE):
            self.close()
            raise ConnectionError(f"AirSim RPC {method}: not a msgpack-RPC response: {message!r:.200}")
        _, rid, error, result = message
        if rid == msgid:  # anything else is an answer to call_async or to a timed-out call
            if error is not None:
                raise RpcError(method, error)
            return True, result
        earlier = self._detached.pop(rid, None)
        if earlier is not None and error is not None and self._deferred is None:
            self._deferred = RpcError(earlier, error)
        return False, None

    def _receive(self, method: str, deadline: float) -> None:
        sock = self._connected(method)
        left = deadline - time.monotonic()
        if left <= 0:
            self._timed_out(method)
        sock.settimeout(left)
        try:
            data = sock.recv(1 << 16)
        except socket.timeout:
            self._timed_out(method)
        except OSError as e:
            self.close()
            raise ConnectionError(f"AirSim RPC {method}: receiving failed: {e}") from None
        if not data:
            self.close()
            raise ConnectionError(f"AirSim RPC {method}: the server closed the connection")
        self._unpacker.feed(data)

    def _timed_out(self, method: str) -> None:
        raise TimeoutError(f"AirSim RPC {method}: no answer from {self.address}:{self.port} in {self.timeout} s")

    def _raise_deferred(self) -> None:
        error, self._deferred = self._deferred, None
        if error is not None:
            raise error

    def _connected(self, method: str) -> socket.socket:
        if self._sock is None:
            raise ConnectionError(f"AirSim RPC {method}: the connection to {self.address}:{self.port} is closed")
        return self._sock
