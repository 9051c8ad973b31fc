"""Observation and action spaces as irl describes them.

JSON (demo files' metadata, policy architectures): {"type": "discrete",
"n": 2} or {"type": "box", "low": [...], "high": [...]}. JSON has no
infinity, so an infinite bound is written as null and read back as -inf in
"low" and +inf in "high"; the strings "inf" and "-inf" are read too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Optional, Sequence

import numpy as np


@dataclass(frozen=True)
class Space:
    """Discrete(n) when n is set, else a box with these bounds."""

    n: Optional[int] = None
    low: tuple = ()
    high: tuple = ()

    @staticmethod
    def discrete(n: int) -> "Space":
        return Space(n=int(n))

    @staticmethod
    def box(low: Sequence[float], high: Sequence[float]) -> "Space":
        low, high = tuple(float(x) for x in low), tuple(float(x) for x in high)
        if len(low) != len(high) or not low:
            raise ValueError(f"a box needs as many low as high bounds, at least one: {len(low)} and {len(high)}")
        return Space(low=low, high=high)

    @property
    def is_discrete(self) -> bool:
        return self.n is not None

    @property
    def flat_dim(self) -> int:
        """Numbers one element takes in a flat buffer (1 for discrete)."""
        return 1 if self.is_discrete else len(self.low)

    @property
    def encoded_dim(self) -> int:
        """Width of the network encoding (one-hot for discrete)."""
        return self.n if self.is_discrete else len(self.low)

    def describe(self) -> str:
        return f"Discrete({self.n})" if self.is_discrete else f"Box({len(self.low)})"

    # ------------------------------------------------------------ JSON --
    def to_json(self) -> dict:
        if self.is_discrete:
            return {"type": "discrete", "n": self.n}
        finite = lambda xs: [x if math.isfinite(x) else None for x in xs]  # noqa: E731
        return {"type": "box", "low": finite(self.low), "high": finite(self.high)}

    @staticmethod
    def from_json(value: dict) -> "Space":
        kind = value.get("type")
        if kind == "discrete":
            return Space.discrete(value["n"])
        if kind == "box":
            return Space.box([_bound(b, -math.inf) for b in value["low"]], [_bound(b, math.inf) for b in value["high"]])
        raise ValueError(f"space type {kind!r}: expected 'discrete' or 'box'")

    # ------------------------------------------------------- gymnasium --
    @staticmethod
    def from_gymnasium(space: Any) -> "Space":
        """A gymnasium Discrete or Box space (a Box is flattened)."""
        if hasattr(space, "n") and not hasattr(space, "low"):
            if getattr(space, "start", 0) != 0:
                raise ValueError("Discrete spaces must start at 0")
            return Space.discrete(int(space.n))
        if hasattr(space, "low") and hasattr(space, "high"):
            return Space.box(np.asarray(space.low, dtype=np.float64).ravel(), np.asarray(space.high, dtype=np.float64).ravel())
        raise ValueError(f"{type(space).__name__}: irl takes Discrete and Box spaces")

    # ------------------------------------------------------------ wire --
    def to_proto(self, pb2) -> Any:
        if self.is_discrete:
            return pb2.SpaceDescription(discrete_n=self.n)
        return pb2.SpaceDescription(low=list(self.low), high=list(self.high))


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
