"""Shared estimator vocabulary: status, estimate with covariance, snapshots.

Poses follow ROS conventions: x, y in metres, theta in radians (wrapped to [-pi, pi)),
covariance 3x3 over (x, y, theta), row-major when flattened.
"""

from __future__ import annotations

import base64
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Protocol, Self

import numpy as np
from numpy.typing import NDArray


class Status(StrEnum):
    """What the estimator's own evidence says about its estimate.

    - ``initialising``: the evidence does not (yet, or no longer) pin the pose down: its
      spread is above the estimator's thresholds, with no sign of failure.
    - ``converged``: one mode whose spread is below the thresholds; the covariance describes
      the estimate's error.
    - ``ambiguous``: separated modes (distant poses the evidence cannot tell apart, e.g. a
      second set of power-map cells within C, a split particle cloud, or a heading the tag
      geometry leaves open); the estimate may lie in the wrong one.
    - ``lost``: the recent observations disagree with the estimate (it was converged and the
      reads no longer fit it); kept until the estimator converges again.
    """

    INITIALISING = "initialising"
    CONVERGED = "converged"
    AMBIGUOUS = "ambiguous"
    LOST = "lost"


@dataclass(frozen=True)
class Estimate:
    """A pose estimate with uncertainty.

    ``theta`` is None where the estimator does not observe heading (a tag position).
    ``range_m``/``bearing_rad`` are set for tags estimated relative to a robot.
    """

    x: float
    y: float
    theta: float | None
    cov: NDArray[np.float64]
    status: Status
    range_m: float | None = None
    bearing_rad: float | None = None
    t: float | None = None
    quality: dict[str, float] = field(default_factory=dict)


FloatArray = NDArray[np.float64]


class Estimator(Protocol):
    """What the estimation layer (:mod:`rfidloc.estimation`) needs from every estimator;
    each kind's own ``update_*`` calls are its plug-in's business."""

    def estimate(self) -> Estimate:
        """The current estimate with covariance and status."""
        ...

    @property
    def status(self) -> Status:
        """The estimator's own judgement of its estimate."""
        ...

    def snapshot(self) -> dict[str, Any]:
        """JSON-safe state; ``restore`` continues bit-exactly."""
        ...

    @classmethod
    def restore(cls, snap: dict[str, Any]) -> Self:
        """The estimator a :meth:`snapshot` describes."""
        ...


def encode_array(a: NDArray[Any]) -> dict[str, Any]:
    """Bit-exact, JSON-safe encoding of a NumPy array."""
    a = np.ascontiguousarray(a)
    return {
        "dtype": a.dtype.str,
        "shape": list(a.shape),
        "data": base64.b64encode(a.tobytes()).decode("ascii"),
    }


def decode_array(d: dict[str, Any]) -> NDArray[Any]:
    """Inverse of :func:`encode_array`."""
    raw = base64.b64decode(d["data"])
    return np.frombuffer(raw, dtype=np.dtype(d["dtype"])).reshape(d["shape"]).copy()


def rng_state(rng: np.random.Generator) -> dict[str, Any]:
    """JSON-safe state of a PCG64 generator."""
    st = rng.bit_generator.state
    return {
        "bit_generator": st["bit_generator"],
        "state": {k: str(v) for k, v in st["state"].items()},
        "has_uint32": st["has_uint32"],
        "uinteger": st["uinteger"],
    }


def rng_from_state(d: dict[str, Any]) -> np.random.Generator:
    """Inverse of :func:`rng_state`."""
    bg = getattr(np.random, d["bit_generator"])()
    bg.state = {
        "bit_generator": d["bit_generator"],
        "state": {k: int(v) for k, v in d["state"].items()},
        "has_uint32": d["has_uint32"],
        "uinteger": d["uinteger"],
    }
    return np.random.Generator(bg)
