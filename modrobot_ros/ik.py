"""Numerical inverse kinematics: damped least squares on the geometric Jacobian.

Yang 1999 (thesis), §4.4, solves the inverse kinematics of a modular robot
numerically from its automatically generated forward kinematics and
Jacobian; see ``../shared/papers/thesis-spec.md``. This module does the same
on a :class:`~modrobot_ros.model.RobotModel`, with the damped least-squares
(Levenberg–Marquardt) step

    dq = Jᵀ (J Jᵀ + λ² I)⁻¹ W e

where ``e`` stacks the position error (m) and the orientation error (the
rotation vector of R_target R(q)ᵀ, rad, world axes) and ``W`` weights them.
The thesis mixes mm and rad unweighted; here ``length_scale`` (m per rad)
says how many metres one radian of orientation error is worth, so the
residual is in metres throughout.

Targets may constrain the full pose, the position only or the orientation
only. Joint limits are respected by projecting every iterate into them. A
target that is not reached within the tolerance gives ``success = False``
with the residual; :func:`solve_ik` never returns a silent best effort as a
success.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from modrobot_ros.errors import ModelError
from modrobot_ros.model import RobotModel


#: An attempt whose cost fell by less than 0.1 % over this many iterations has stalled.
STALL_WINDOW = 10


@dataclass(frozen=True)
class IKTarget:
    """What the flange should reach (world frame).

    :ivar position: flange origin, m, shape (3,), or None to leave it free.
    :ivar orientation: flange rotation matrix (3, 3), or None to leave it free.
    """

    position: np.ndarray | None = None
    orientation: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.position is None and self.orientation is None:
            raise ModelError("an IK target needs a position, an orientation or both")
        if self.position is not None:
            p = np.asarray(self.position, dtype=np.float64)
            if p.shape != (3,) or not np.all(np.isfinite(p)):
                raise ModelError(f"target position (={self.position!r}) must be 3 finite numbers")
            object.__setattr__(self, "position", p)
        if self.orientation is not None:
            r = np.asarray(self.orientation, dtype=np.float64)
            if (r.shape != (3, 3) or not np.all(np.isfinite(r))
                    or np.max(np.abs(r.T @ r - np.eye(3))) > 1e-6 or np.linalg.det(r) < 0):
                raise ModelError("target orientation must be a 3x3 rotation matrix")
            object.__setattr__(self, "orientation", r)

    @classmethod
    def from_pose(cls, world2flange: np.ndarray) -> "IKTarget":
        """A full-pose target from a 4×4 transform."""
        t = np.asarray(world2flange, dtype=np.float64)
        return cls(position=t[:3, 3], orientation=t[:3, :3])


@dataclass(frozen=True)
class IKOptions:
    """Solver settings.

    :ivar tolerance: residual to reach, m (orientation counted via length_scale).
    :ivar max_iterations: iteration cap per attempt.
    :ivar length_scale: metres per radian of orientation error (weighting).
    :ivar damping: initial λ, m; adapted Levenberg–Marquardt style.
    :ivar respect_limits: project iterates into the joint position limits.
    :ivar restarts: extra attempts from random configurations within the limits
        when the first (from the seed) fails.
    :ivar random_seed: seed of those restarts (reproducible results).
    """

    tolerance: float = 1e-6
    max_iterations: int = 100
    length_scale: float = 0.1
    damping: float = 1e-2
    respect_limits: bool = True
    restarts: int = 20
    random_seed: int = 0

    def __post_init__(self) -> None:
        for name in ("tolerance", "length_scale", "damping"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ModelError(f"IK option {name} (={value}) must be finite and > 0")
        if self.max_iterations < 1 or self.restarts < 0:
            raise ModelError("IK options: max_iterations must be >= 1 and restarts >= 0")


@dataclass(frozen=True)
class IKResult:
    """The outcome of :func:`solve_ik`.

    :ivar q: the solution (or the best iterate when ``success`` is False).
    :ivar success: the residual is within the tolerance.
    :ivar residual: weighted error norm at ``q``, m.
    :ivar position_error: m. :ivar orientation_error: rad.
    :ivar iterations: iterations used in total, over all attempts.
    :ivar message: why it failed, or "converged".
    """

    q: np.ndarray
    success: bool
    residual: float
    position_error: float
    orientation_error: float
    iterations: int
    message: str


def _error(robot: RobotModel, q: np.ndarray, target: IKTarget, scale: float, data
           ) -> tuple[np.ndarray, np.ndarray, float, float]:
    """(weighted error vector, selected Jacobian rows, position error, orientation error)."""
    pose = robot.flange(q, data=data)
    jac = robot.jacobian(q, data=data)
    parts, rows = [], []
    pos_err = ori_err = 0.0
    if target.position is not None:
        e_p = target.position - pose[:3, 3]
        pos_err = float(np.linalg.norm(e_p))
        parts.append(e_p)
        rows.append(jac[:3])
    if target.orientation is not None:
        # Rotation vector of R_e = R_t Rᵀ: the world-frame rotation still to go.
        # dR_e = -R_e [ω]×, so d log(R_e) = -Jlog3(R_e) ω: the exact first-order
        # model, which keeps convergence quadratic away from small errors too.
        r_e = target.orientation @ pose[:3, :3].T
        e_o = pin.log3(r_e)
        ori_err = float(np.linalg.norm(e_o))
        parts.append(scale * e_o)
        rows.append(scale * (pin.Jlog3(r_e) @ jac[3:]))
    return np.concatenate(parts), np.vstack(rows), pos_err, ori_err


def _attempt(robot: RobotModel, q0: np.ndarray, target: IKTarget, opts: IKOptions,
             lo: np.ndarray, hi: np.ndarray, data) -> tuple[np.ndarray, float, float, float, int]:
    q = np.clip(q0, lo, hi) if opts.respect_limits else q0.copy()
    e, jac, pe, oe = _error(robot, q, target, opts.length_scale, data)
    cost = float(e @ e)
    lam = opts.damping
    history = [cost]
    for it in range(1, opts.max_iterations + 1):
        if np.sqrt(cost) <= opts.tolerance:
            return q, np.sqrt(cost), pe, oe, it - 1
        # A stalled attempt (a local minimum, or a limit in the way) gives up
        # early, so the restarts get the iterations.
        if lam >= 1e3 or (len(history) > STALL_WINDOW
                          and cost > (1.0 - 1e-3) * history[-STALL_WINDOW - 1]):
            return q, np.sqrt(cost), pe, oe, it - 1
        jjt = jac @ jac.T
        dq = jac.T @ np.linalg.solve(jjt + lam * lam * np.eye(jjt.shape[0]), e)
        q_new = q + dq
        if opts.respect_limits:
            q_new = np.clip(q_new, lo, hi)
        e_new, jac_new, pe_new, oe_new = _error(robot, q_new, target, opts.length_scale, data)
        cost_new = float(e_new @ e_new)
        if cost_new < cost:
            q, e, jac, pe, oe, cost = q_new, e_new, jac_new, pe_new, oe_new, cost_new
            lam = max(lam * 0.5, 1e-9)
        else:
            lam = min(lam * 4.0, 1e3)
        history.append(cost)
    return q, np.sqrt(cost), pe, oe, opts.max_iterations


def solve_ik(robot: RobotModel, target: IKTarget, *, seed: np.ndarray | None = None,
             options: IKOptions = IKOptions()) -> IKResult:
    """Joint positions that bring the flange to ``target``.

    :param robot: the model.
    :param target: the pose, position or orientation to reach (world frame).
    :param seed: the start configuration; default a pseudo-random configuration
        within the limits drawn from ``options.random_seed`` (the middle of the
        limits is the straight, singular arm for many module sets).
    :param options: tolerance, iteration cap, weighting, limits, restarts.
    :return: an :class:`IKResult`; ``success`` False with the residual if the
        target is not reached (unreachable, outside the limits, or a local minimum).
    """
    lo = np.array([j.position_min for j in robot.dh.joints])
    hi = np.array([j.position_max for j in robot.dh.joints])
    rng = np.random.default_rng(options.random_seed)
    q0 = rng.uniform(lo, hi) if seed is None else robot.dh.check_q(seed, "seed")
    data = robot.create_data()
    best = None
    total = 0
    for attempt in range(options.restarts + 1):
        start = q0 if attempt == 0 else rng.uniform(lo, hi)
        q, res, pe, oe, its = _attempt(robot, start, target, options, lo, hi, data)
        total += its
        if best is None or res < best[1]:
            best = (q, res, pe, oe)
        if res <= options.tolerance:
            return IKResult(q=q, success=True, residual=res, position_error=pe,
                            orientation_error=oe, iterations=total, message="converged")
    q, res, pe, oe = best
    return IKResult(
        q=q, success=False, residual=res, position_error=pe, orientation_error=oe,
        iterations=total,
        message=(f"did not converge: residual {res:.3g} m (position {pe:.3g} m, orientation "
                 f"{oe:.3g} rad) after {options.restarts + 1} attempts of at most "
                 f"{options.max_iterations} iterations; the target may be unreachable or "
                 f"outside the joint limits"))
