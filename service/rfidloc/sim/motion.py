"""Robot truth motion: routes driven at a speed, frame changes, odometry with noise."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rfidloc.core.angles import angle_diff, wrap_angle

FloatArray = NDArray[np.float64]


def relative_motion(prev: ArrayLike, cur: ArrayLike) -> tuple[float, float, float]:
    """Motion from pose ``prev`` to ``cur`` expressed in the frame of ``prev`` (odometry)."""
    p, c_ = np.asarray(prev, dtype=float), np.asarray(cur, dtype=float)
    c, s = math.cos(p[2]), math.sin(p[2])
    gx, gy = c_[0] - p[0], c_[1] - p[1]
    return c * gx + s * gy, -s * gx + c * gy, float(angle_diff(c_[2], p[2]))


def to_robot_frame(pose: ArrayLike, xy: ArrayLike) -> FloatArray:
    """World points (..., 2) into the robot frame of ``pose`` (x, y, theta)."""
    p = np.asarray(pose, dtype=float)
    c, s = math.cos(p[2]), math.sin(p[2])
    d = np.asarray(xy, dtype=float) - p[:2]
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def to_world_frame(pose: ArrayLike, xy: ArrayLike) -> FloatArray:
    """Robot-frame points (..., 2) into the world."""
    p0 = np.asarray(pose, dtype=float)
    c, s = math.cos(p0[2]), math.sin(p0[2])
    p = np.asarray(xy, dtype=float)
    return np.stack(
        [p0[0] + c * p[..., 0] - s * p[..., 1], p0[1] + s * p[..., 0] + c * p[..., 1]],
        axis=-1,
    )


def noisy_odometry(
    rng: np.random.Generator,
    motion: tuple[float, float, float],
    dt: float,
    *,
    trans_std_per_s: float = 0.0,
    trans_std_frac: float = 0.0,
    rot_std_per_s: float = 0.0,
    rot_std_frac: float = 0.0,
) -> tuple[float, float, float]:
    """The odometry a robot reports for a true ``motion`` over ``dt``: Gaussian error with
    std ``per_s * dt + frac * |step|`` (Mi eq. 1's sigma * dt; Deyle's fractional error).

    Three standard normals are drawn in the order dx, dy, dtheta.
    """
    dx, dy, dth = motion
    d = math.hypot(dx, dy)
    s_t = trans_std_per_s * dt + trans_std_frac * d
    s_r = rot_std_per_s * dt + rot_std_frac * abs(dth)
    z = rng.standard_normal(3)
    return dx + s_t * float(z[0]), dy + s_t * float(z[1]), dth + s_r * float(z[2])


@dataclass(frozen=True)
class _Leg:
    t0: float
    t1: float
    start: tuple[float, float, float]
    end: tuple[float, float, float]


class RouteDriver:
    """Truth pose at any time along a polyline: wait, then per segment turn in place at
    ``turn_rate`` towards it and drive it at ``speed``; ``loop`` closes the polyline and
    repeats it, otherwise the robot stops at the last waypoint.
    """

    def __init__(
        self,
        waypoints: list[tuple[float, float]],
        speed_m_s: float,
        turn_rate_rad_s: float,
        *,
        loop: bool = True,
        start_delay_s: float = 0.0,
    ) -> None:
        pts = [tuple(map(float, p)) for p in waypoints]
        if loop and math.dist(pts[0], pts[-1]) > 1e-9:
            pts.append(pts[0])
        self.loop = loop
        first_heading = math.atan2(pts[1][1] - pts[0][1], pts[1][0] - pts[0][0])
        pose = (pts[0][0], pts[0][1], first_heading)
        self.initial_pose = pose
        legs: list[_Leg] = []
        t = 0.0
        for a, b in itertools.pairwise(pts):
            heading = math.atan2(b[1] - a[1], b[0] - a[0])
            turn = float(angle_diff(heading, pose[2]))
            if abs(turn) > 1e-12:
                dt = abs(turn) / turn_rate_rad_s
                end = (pose[0], pose[1], pose[2] + turn)
                legs.append(_Leg(t, t + dt, pose, end))
                t, pose = t + dt, end
            dist = math.dist(a, b)
            end = (b[0], b[1], pose[2])
            legs.append(_Leg(t, t + dist / speed_m_s, pose, end))
            t, pose = t + dist / speed_m_s, end
        if loop:  # turn back to the first heading so the next lap starts where this one did
            turn = float(angle_diff(first_heading, pose[2]))
            if abs(turn) > 1e-12:
                dt = abs(turn) / turn_rate_rad_s
                end = (pose[0], pose[1], pose[2] + turn)
                legs.append(_Leg(t, t + dt, pose, end))
                t = t + dt
        self._legs = legs
        self.lap_s = t
        self.start_delay_s = start_delay_s
        self._t1 = np.array([leg.t1 for leg in legs])

    def pose_at(self, t: float) -> FloatArray:
        """(x, y, theta) at time ``t`` seconds after the start."""
        s = t - self.start_delay_s
        if s <= 0.0:
            return np.array(self.initial_pose)
        if self.loop:
            s = math.fmod(s, self.lap_s)
        elif s >= self.lap_s:
            return np.array(self._legs[-1].end)
        i = min(int(np.searchsorted(self._t1, s, side="right")), len(self._legs) - 1)
        leg = self._legs[i]
        f = 0.0 if leg.t1 <= leg.t0 else (s - leg.t0) / (leg.t1 - leg.t0)
        a, b = np.array(leg.start), np.array(leg.end)
        out = a + (b - a) * f
        out[2] = float(wrap_angle(out[2]))
        return out
