"""Robot truth motion: routes driven at a speed, frame changes, odometry with noise."""

from __future__ import annotations

import bisect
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

    def corner_times(self, t0: float, t1: float) -> list[float]:
        """``t0``, ``t1`` and every leg boundary between them: the robot's position is
        linear between consecutive times, so these bound where it goes in [t0, t1]."""
        d = self.start_delay_s
        bounds = [0.0, *self._t1.tolist()]
        if self.loop and t1 - t0 > self.lap_s:
            t1 = t0 + self.lap_s  # one lap covers every position
        out = {t0, t1}
        first = math.floor((t0 - d) / self.lap_s) if self.loop else 0
        last = math.floor((t1 - d) / self.lap_s) if self.loop else 0
        for n in range(max(first, 0), max(last, 0) + 1):
            out.update(t for b in bounds if t0 < (t := d + n * self.lap_s + b) < t1)
        return sorted(out)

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


class KidnappedRoute:
    """A route whose truth pose is teleported at given times (the kidnapped robot).

    ``kidnaps`` are (at_s, (x, y, theta)) in time order. From ``at_s`` on, the truth is the
    route rigidly moved so that its pose at ``at_s`` lands on the kidnap pose; the wheels do
    not feel the jump, so :meth:`odometry_pose_at` (from which odometry is differenced) is the
    route itself and the odometry stream is exactly that of the route without kidnaps.
    """

    def __init__(
        self, driver: RouteDriver, kidnaps: list[tuple[float, tuple[float, float, float]]]
    ) -> None:
        self.driver = driver
        self._at = [float(at) for at, _ in kidnaps]
        self._moves: list[tuple[float, float, float, float]] = []  # cos, sin, tx, ty
        self._dtheta: list[float] = []
        for at, (x, y, theta) in kidnaps:
            bx, by, bth = driver.pose_at(at)
            dth = float(angle_diff(theta, bth))
            c, s = math.cos(dth), math.sin(dth)
            self._moves.append((c, s, x - (c * bx - s * by), y - (s * bx + c * by)))
            self._dtheta.append(dth)

    def odometry_pose_at(self, t: float) -> FloatArray:
        """The pose the odometry integrates (the route, never kidnapped)."""
        return self.driver.pose_at(t)

    def pose_at(self, t: float) -> FloatArray:
        """The true pose at ``t``: the route moved by the latest kidnap at or before ``t``."""
        pose = self.driver.pose_at(t)
        k = bisect.bisect_right(self._at, t + 1e-9) - 1
        if k < 0:
            return pose
        c, s, tx, ty = self._moves[k]
        x, y = pose[0], pose[1]
        return np.array(
            [c * x - s * y + tx, s * x + c * y + ty, wrap_angle(pose[2] + self._dtheta[k])]
        )

    def corner_times(self, t0: float, t1: float) -> list[float]:
        """As :meth:`RouteDriver.corner_times` (a rigid move keeps motion piecewise linear)."""
        return self.driver.corner_times(t0, t1)
