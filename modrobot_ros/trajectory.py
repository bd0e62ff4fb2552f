"""Reference trajectories: the paper's quintic and piecewise-quintic interpolation.

Giusti & Althoff 2015, Sec. IV: each joint follows a quintic polynomial with
zero initial and final velocity and acceleration, from ``q0`` at ``t = 0`` to
``qf`` at ``t = t_f``. :class:`PiecewiseQuintic` generalises this to a
``trajectory_msgs/JointTrajectory``: between two points, each joint follows
the quintic that matches both points' positions, velocities and
accelerations (missing velocities/accelerations are zero), and after the last
point the reference holds the last position.

Times are in seconds relative to the trajectory start; positions in rad or m.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from modrobot_ros.errors import ModelError


def quintic_coefficients(t_f: float, q0: np.ndarray, qf: np.ndarray, dq0: np.ndarray,
                         dqf: np.ndarray, ddq0: np.ndarray, ddqf: np.ndarray) -> np.ndarray:
    """Coefficients c0..c5 (shape (6, N)) of q(t) = Σ c_k t^k matching both ends."""
    t = t_f
    c0, c1, c2 = q0, dq0, ddq0 / 2.0
    # Solve the 3x3 system for c3, c4, c5 from q, dq, ddq at t_f (closed form).
    h = qf - (c0 + c1 * t + c2 * t**2)
    v = dqf - (c1 + 2 * c2 * t)
    a = ddqf - 2 * c2
    c3 = (10 * h - 4 * v * t + 0.5 * a * t**2) / t**3
    c4 = (-15 * h + 7 * v * t - a * t**2) / t**4
    c5 = (6 * h - 3 * v * t + 0.5 * a * t**2) / t**5
    return np.array([c0, c1, c2, c3, c4, c5])


def _derivative_matrix(c: np.ndarray) -> np.ndarray:
    """The (3N, 6) matrix P with ``[q; dq; ddq](t) = P @ [1, t, t², t³, t⁴, t⁵]``.

    Rows 0..N-1 are the coefficients c0..c5 of q, rows N..2N-1 those of dq
    (k c_k moved down one power), rows 2N..3N-1 those of ddq.
    """
    n = c.shape[1]
    p = np.zeros((3 * n, 6))
    p[:n] = c.T
    for k in range(1, 6):
        p[n:2 * n, k - 1] = k * c[k]
    for k in range(2, 6):
        p[2 * n:, k - 2] = k * (k - 1) * c[k]
    return p


def _evaluate(c: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    q = c[0] + t * (c[1] + t * (c[2] + t * (c[3] + t * (c[4] + t * c[5]))))
    dq = c[1] + t * (2 * c[2] + t * (3 * c[3] + t * (4 * c[4] + t * 5 * c[5])))
    ddq = 2 * c[2] + t * (6 * c[3] + t * (12 * c[4] + t * 20 * c[5]))
    return q, dq, ddq


@dataclass(frozen=True)
class TrajectoryPoint:
    """One waypoint: time from start (s), positions, velocities, accelerations."""

    time: float
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray


class PiecewiseQuintic:
    """A joint-space reference through waypoints, C² within each segment.

    :param points: waypoints with strictly increasing times >= 0. If the
        first point's time is > 0, the trajectory starts at ``start`` (the
        current position, at rest) at t = 0.
    :param start: the position at t = 0, required if the first point's time > 0.
    :raises ModelError: on non-finite values, inconsistent sizes or times.
    """

    def __init__(self, points: Sequence[TrajectoryPoint], *, start: np.ndarray | None = None):
        if not points:
            raise ModelError("a trajectory needs at least one point")
        n = len(points[0].positions)
        zero = np.zeros(n)
        # Missing (empty) velocities or accelerations mean zero, as in JointTrajectory.
        pts = [TrajectoryPoint(float(p.time), np.asarray(p.positions, dtype=np.float64),
                               zero if len(p.velocities) == 0 else np.asarray(p.velocities, float),
                               zero if len(p.accelerations) == 0 else
                               np.asarray(p.accelerations, float)) for p in points]
        for k, p in enumerate(pts):
            for name in ("positions", "velocities", "accelerations"):
                arr = getattr(p, name)
                if len(arr) != n:
                    raise ModelError(f"point {k}: {name} has {len(arr)} entries, expected {n}")
                if not np.all(np.isfinite(arr)):
                    raise ModelError(f"point {k}: {name} must be finite")
            if not np.isfinite(p.time) or p.time < 0:
                raise ModelError(f"point {k}: time_from_start (={p.time}) must be finite and >= 0")
            if k and p.time <= pts[k - 1].time:
                raise ModelError(
                    f"point {k}: time_from_start (={p.time}) must be after point {k - 1} "
                    f"(={pts[k - 1].time})")
        if pts[0].time > 0.0:
            if start is None:
                raise ModelError("the first point is after t = 0, so a start position is needed")
            start = np.asarray(start, dtype=np.float64)
            if start.shape != (n,) or not np.all(np.isfinite(start)):
                raise ModelError(f"start must be {n} finite numbers")
            zero = np.zeros(n)
            pts.insert(0, TrajectoryPoint(0.0, start, zero, zero))
        self.nq = n
        self.times = np.array([p.time for p in pts])
        self._segments = [
            quintic_coefficients(b.time - a.time, np.asarray(a.positions, float),
                                 np.asarray(b.positions, float), np.asarray(a.velocities, float),
                                 np.asarray(b.velocities, float), np.asarray(a.accelerations, float),
                                 np.asarray(b.accelerations, float))
            for a, b in zip(pts, pts[1:])]
        self._points = pts
        self._final = pts[-1].positions
        self._first = pts[0].positions
        # For sample_into: the times as floats (bisect, no numpy call), each
        # segment's derivative matrix, each point's [q; dq; ddq] and the holds
        # before the start and after the end, all (3N,) or (3N, 6).
        self._time_list = [float(t) for t in self.times]
        self._matrices = [_derivative_matrix(c) for c in self._segments]
        self._stacked = [np.concatenate([p.positions, p.velocities, p.accelerations])
                         for p in pts]
        zeros = np.zeros(2 * n)
        self._first_hold = np.concatenate([self._first, zeros])
        self._final_hold = np.concatenate([self._final, zeros])
        self._powers = np.ones(6)
        self._powers_view = memoryview(self._powers)
        self._segment = 0

    @property
    def duration(self) -> float:
        """Time of the last point, s."""
        return float(self.times[-1])

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(q_r, dq_r, ddq_r)`` at time ``t`` from the start; holds after the end."""
        zero = np.zeros(self.nq)
        if t < self.times[0] or not self._segments:
            return self._first.copy(), zero, zero.copy()
        if t > self.times[-1]:
            return self._final.copy(), zero, zero.copy()
        k = int(np.searchsorted(self.times, t, side="right")) - 1
        if t == self.times[k]:
            # Exactly at a point: its own values, free of polynomial rounding.
            p = self._points[k]
            return p.positions.copy(), p.velocities.copy(), p.accelerations.copy()
        return _evaluate(self._segments[k], t - self.times[k])

    def sample_into(self, t: float, out: np.ndarray) -> None:
        """:meth:`sample` at ``t``, written into ``out`` as ``[q_r, dq_r, ddq_r]``.

        The same cases as :meth:`sample` (the first position before the start,
        a point's own values exactly at its time, the last position after the
        end); inside a segment one matrix-vector product of its (3N, 6)
        derivative matrix with ``[1, τ, ..., τ⁵]`` instead of :meth:`sample`'s
        fifteen small numpy operations, so the two agree to rounding (a few
        eps of the sample's scale), not bit for bit: 0.6 µs against 15 µs
        (``bench/control_step.py``, "quintic reference"). It allocates nothing
        and remembers the segment of the last call: the controller calls it
        once per control step, from one thread.

        :param t: time from the start, s.
        :param out: a C-contiguous float64 array of shape (3N,), overwritten.
        """
        times = self._time_list
        k = self._segment  # the segment of the last call: a motion samples forward
        if not (times[k] < t < times[k + 1] if k + 1 < len(times) else False):
            if t < times[0] or len(times) == 1:
                np.copyto(out, self._first_hold)
                return
            if not t <= times[-1]:  # after the end (or NaN: hold, never an IndexError)
                np.copyto(out, self._final_hold)
                return
            k = bisect.bisect_right(times, t) - 1
            if t == times[k]:
                np.copyto(out, self._stacked[k])  # exactly at a point, as sample()
                return
            self._segment = k
        tau = t - times[k]
        tau2 = tau * tau
        # memoryview item writes: 15 ns each against numpy's 30 ns.
        p = self._powers_view
        p[1] = tau
        p[2] = tau2
        p[3] = tau2 * tau
        p[4] = tau2 * tau2
        p[5] = tau2 * tau2 * tau
        self._matrices[k].dot(self._powers, out)


def quintic(q0: Sequence[float], qf: Sequence[float], t_f: float) -> PiecewiseQuintic:
    """The paper's point-to-point quintic: rest at ``q0`` (t = 0) to rest at ``qf`` (t = t_f)."""
    if not np.isfinite(t_f) or t_f <= 0:
        raise ModelError(f"duration (={t_f}) must be finite and > 0 s")
    q0 = np.asarray(q0, dtype=np.float64)
    qf = np.asarray(qf, dtype=np.float64)
    zero = np.zeros(len(q0))
    return PiecewiseQuintic([TrajectoryPoint(0.0, q0, zero, zero),
                             TrajectoryPoint(float(t_f), qf, zero, zero)])
