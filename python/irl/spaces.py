"""Observation and action spaces as irl describes them: gymnasium's
Discrete, Box (with a shape and a dtype: a uint8 camera frame is a Box
too) and Dict of named boxes.

JSON (demo files' metadata, policy architectures, job files): {"type":
"discrete", "n": 2}, {"type": "box", "low": [...], "high": [...]}, a
frame {"type": "box", "low": 0, "high": 255, "shape": [64, 64, 3],
"dtype": "uint8"} (one bound stands for every element), or {"type":
"dict", "spaces": {"camera": {...}, "state": {...}}}. JSON has no
infinity, so an infinite bound is written as null and read back as -inf in
"low" and +inf in "high"; the strings "inf" and "-inf" are read too.

Every element has a flat form, gymnasium's `flatten`: what segments, demo
files and networks hold. A box's numbers in C order (an HWC frame row by
row); a dict's boxes one after another in key order (gymnasium's Dict
sorts its keys):

>>> import gymnasium, numpy as np
>>> seen = gymnasium.spaces.Dict({"state": gymnasium.spaces.Box(-1, 1, (2,)),
...                               "camera": gymnasium.spaces.Box(0, 255, (4, 4, 3), np.uint8)})
>>> space = Space.from_gymnasium(seen)
>>> space.describe(), space.flat_dim
('Dict(camera: Box(4x4x3, uint8), state: Box(2))', 50)
>>> flat = space.flatten({"camera": np.full((4, 4, 3), 7, np.uint8), "state": np.array([0.5, -0.5])})
>>> flat.shape, flat.dtype, flat[0].item(), flat[-2:].tolist()
((50,), dtype('float32'), 7.0, [0.5, -0.5])
>>> Space.from_json(space.to_json()) == space
True
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Optional, Sequence, Tuple

import numpy as np

# What a space read from outside may hold before its bounds are expanded
# (irl_core::space::MAX_SPACE_ELEMENTS).
MAX_SPACE_ELEMENTS = 1 << 20
DTYPES = ("float32", "uint8")


@dataclass(frozen=True)
class Space:
    """Discrete(n) when n is set; a dict when `entries` is set (sorted
    (key, box) pairs); else a box with these flat bounds, its `shape` (empty
    for a plain vector) and `dtype` ("float32" or "uint8")."""

    n: Optional[int] = None
    low: tuple = ()
    high: tuple = ()
    shape: tuple = ()
    dtype: str = "float32"
    entries: Tuple[Tuple[str, "Space"], ...] = ()

    @staticmethod
    def discrete(n: int) -> "Space":
        return Space(n=int(n))

    @staticmethod
    def box(low: Sequence[float], high: Sequence[float], shape: Optional[Sequence[int]] = None, dtype: str = "float32") -> "Space":
        """A box of these flat bounds; with a `shape`, a single low or high
        stands for every element."""
        low = [float(x) for x in np.asarray(low, dtype=np.float64).reshape(-1)]
        high = [float(x) for x in np.asarray(high, dtype=np.float64).reshape(-1)]
        if dtype not in DTYPES:
            raise ValueError(f"dtype {dtype!r}: irl's boxes are float32 or uint8")
        if shape is not None:
            shape = tuple(int(d) for d in shape)
            if not shape or len(shape) > 4 or min(shape) < 1:
                raise ValueError(f"shape {shape}: 1 to 4 dimensions, none of them 0")
            elements = math.prod(shape)
            if elements > MAX_SPACE_ELEMENTS:
                raise ValueError(f"shape {list(shape)} holds more than {MAX_SPACE_ELEMENTS} numbers")
            low, high = (b * elements if len(b) == 1 else b for b in (low, high))
            if len(low) != elements or len(high) != elements:
                raise ValueError(f"shape {list(shape)} holds {elements} numbers: {len(low)} low and {len(high)} high bounds")
            if len(shape) == 1 and dtype == "float32":
                shape = ()
        if len(low) != len(high) or not low:
            raise ValueError(f"a box needs as many low as high bounds, at least one: {len(low)} and {len(high)}")
        return Space(low=tuple(low), high=tuple(high), shape=shape or (), dtype=dtype)

    @staticmethod
    def image(height: int, width: int, channels: int = 3) -> "Space":
        """An HWC uint8 frame, pixels 0..255."""
        return Space.box([0.0], [255.0], (height, width, channels), "uint8")

    @staticmethod
    def dict(entries: Mapping[str, "Space"]) -> "Space":
        """Named boxes, kept in key order."""
        if not entries:
            raise ValueError("a dict space needs at least one entry")
        for key, space in entries.items():
            if space.is_discrete or space.is_dict:
                raise ValueError(f"dict entry {key!r}: irl's dict spaces hold boxes, got {space.describe()}")
        return Space(entries=tuple(sorted(entries.items())))

    @property
    def is_discrete(self) -> bool:
        return self.n is not None

    @property
    def is_dict(self) -> bool:
        return bool(self.entries)

    @property
    def flat_dim(self) -> int:
        """Numbers one element takes in a flat buffer (1 for discrete)."""
        if self.is_dict:
            return sum(space.flat_dim for _, space in self.entries)
        return 1 if self.is_discrete else len(self.low)

    @property
    def encoded_dim(self) -> int:
        """Width of the network encoding (one-hot for discrete)."""
        return self.n if self.is_discrete else self.flat_dim

    def parts(self):
        """The boxes an element is made of, in flat order, with their keys:
        a dict's entries, or this space alone under the key ""."""
        return list(self.entries) if self.is_dict else [("", self)]

    @property
    def has_frames(self) -> bool:
        """Whether some part is a uint8 box (camera frames, which demo files
        store as bytes)."""
        return any(space.dtype == "uint8" for _, space in self.parts() if not space.is_discrete)

    @property
    def element_shape(self) -> tuple:
        """A box's shape: (len(low),) for a plain vector."""
        return self.shape or (len(self.low),)

    def flatten(self, value) -> np.ndarray:
        """The flat float32 form of an element (a dict's by key order),
        checked: a dict missing a key or a box of another size is refused,
        naming it."""
        if self.is_dict:
            if not isinstance(value, Mapping):
                raise ValueError(f"expected a dict with keys {[k for k, _ in self.entries]}, got {type(value).__name__}")
            parts = []
            for key, space in self.entries:
                if key not in value:
                    raise ValueError(f"the observation has no {key!r} (keys: {sorted(value)})")
                try:
                    parts.append(space.flatten(value[key]))
                except ValueError as e:
                    raise ValueError(f"{key!r}: {e}") from None
            return np.concatenate(parts)
        array = np.asarray(value)
        if not self.is_discrete and array.size != len(self.low):
            raise ValueError(f"shape {list(array.shape)} is not {list(self.element_shape)} ({len(self.low)} numbers)")
        return array.astype(np.float32).reshape(-1)

    def describe(self) -> str:
        if self.is_discrete:
            return f"Discrete({self.n})"
        if self.is_dict:
            return "Dict(" + ", ".join(f"{k}: {s.describe()}" for k, s in self.entries) + ")"
        if not self.shape:
            return f"Box({len(self.low)})"
        return f"Box({'x'.join(map(str, self.shape))}, {self.dtype})"

    def __repr__(self) -> str:
        return f"Space({self.describe()})"

    # ------------------------------------------------------------ JSON --
    def to_json(self) -> dict:
        if self.is_discrete:
            return {"type": "discrete", "n": self.n}
        if self.is_dict:
            return {"type": "dict", "spaces": {k: s.to_json() for k, s in self.entries}}
        finite = lambda xs: [x if math.isfinite(x) else None for x in xs]  # noqa: E731
        if not self.shape:
            return {"type": "box", "low": finite(self.low), "high": finite(self.high)}
        once = lambda xs: finite(xs[:1])[0] if len(set(xs)) == 1 else finite(xs)  # noqa: E731
        written = {"type": "box", "low": once(self.low), "high": once(self.high), "shape": list(self.shape)}
        return written if self.dtype == "float32" else {**written, "dtype": self.dtype}

    @staticmethod
    def from_json(value: dict) -> "Space":
        kind = value.get("type")
        if kind == "discrete":
            return Space.discrete(value["n"])
        if kind == "box":
            bounds = lambda b, side: [_bound(x, side) for x in (b if isinstance(b, list) else [b])]  # noqa: E731
            dtype = "float32" if value.get("dtype", "float32") == "float64" else value.get("dtype", "float32")
            return Space.box(bounds(value["low"], -math.inf), bounds(value["high"], math.inf), value.get("shape"), dtype)
        if kind == "dict":
            return Space.dict({k: Space.from_json(v) for k, v in value["spaces"].items()})
        raise ValueError(f"space type {kind!r}: expected 'discrete', 'box' or 'dict'")

    # ------------------------------------------------------- gymnasium --
    @staticmethod
    def from_gymnasium(space: Any) -> "Space":
        """A gymnasium Discrete, Box (float, or uint8 as a camera's) or Dict
        of boxes."""
        if hasattr(space, "spaces") and isinstance(space.spaces, Mapping):
            return Space.dict({str(k): Space.from_gymnasium(s) for k, s in space.spaces.items()})
        if hasattr(space, "n") and not hasattr(space, "low"):
            if getattr(space, "start", 0) != 0:
                raise ValueError("Discrete spaces must start at 0")
            return Space.discrete(int(space.n))
        if hasattr(space, "low") and hasattr(space, "high"):
            dtype = np.dtype(getattr(space, "dtype", np.float32))
            if dtype != np.uint8 and dtype.kind != "f":
                raise ValueError(f"a Box of {dtype}: irl takes float and uint8 boxes")
            kind = "uint8" if dtype == np.uint8 else "float32"
            return Space.box(np.asarray(space.low, dtype=np.float64), np.asarray(space.high, dtype=np.float64), space.shape, kind)
        raise ValueError(f"{type(space).__name__}: irl takes Discrete, Box and Dict spaces")

    def to_gymnasium(self):
        """This space as gymnasium's."""
        import gymnasium

        if self.is_discrete:
            return gymnasium.spaces.Discrete(self.n)
        if self.is_dict:
            return gymnasium.spaces.Dict({k: s.to_gymnasium() for k, s in self.entries})
        dtype = np.uint8 if self.dtype == "uint8" else np.float32
        shape = self.element_shape
        return gymnasium.spaces.Box(np.asarray(self.low).reshape(shape).astype(dtype), np.asarray(self.high).reshape(shape).astype(dtype), dtype=dtype)

    # ------------------------------------------------------------ wire --
    def to_proto(self, pb2) -> Any:
        if self.is_discrete:
            return pb2.SpaceDescription(discrete_n=self.n)
        if self.is_dict:
            return pb2.SpaceDescription(entries={k: s.to_proto(pb2) for k, s in self.entries})
        if not self.shape:
            return pb2.SpaceDescription(low=list(self.low), high=list(self.high))
        once = lambda xs: list(xs[:1]) if len(set(xs)) == 1 else list(xs)  # noqa: E731
        return pb2.SpaceDescription(low=once(self.low), high=once(self.high), shape=list(self.shape), dtype=self.dtype)


def _bound(value, unbounded: float) -> float:
    if value is None:
        return unbounded
    if isinstance(value, str):
        word = value.strip().lower()
        if word in ("inf", "+inf", "infinity", "+infinity"):
            return math.inf
        if word in ("-inf", "-infinity"):
            return -math.inf
        raise ValueError(f"bound {value!r} is not a number, null, 'inf' or '-inf'")
    return float(value)
