"""Model-based control laws and their sampled-time stability check.

Giusti & Althoff 2015, Sec. III-C, with the settings of the notes (item 7):

* PD with gravity compensation (tracking form)::

      u = Kp (q_r - q) + Kd (dq_r - dq) + g(q)

* computed torque::

      v = ddq_r + Kp (q_r - q) + Kd (dq_r - dq)
      u = NE_mod(q, dq, v) = M(q) v + C(q, dq) dq + FJ dq + g(q)

Gains are diagonal (one value per joint). In a loop sampled at period ``dt``
with the effort held between samples, PD+g on light modules is unstable for
the paper's gains (notes, "Control in sampled time"): :func:`check_gains`
decides stability exactly for the discretised, linearised closed loop and
:func:`largest_stable_gain` finds the limit it reports.

Per joint j the check uses the effective inertia ``m_j = 1 / (M(q)^-1)_jj``
(the inertia felt at joint j with the other joints free), viscous friction FJ_j
and, for computed torque, the unit-mass double integrator that exact feedback
linearisation leaves. The coupled closed loop is checked as a whole as well.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from modrobot_ros.errors import ModelError
from modrobot_ros.model import RobotModel

#: Spectral radius the sampled closed loop must stay below. Stable means
#: inside the unit circle; the 1e-9 margin refuses loops that are only
#: marginally stable up to rounding (a slow but stable loop sampled fast has a
#: radius of about 1 - σ dt, far below this for any useful σ).
STABILITY_RADIUS = 1.0 - 1e-9


class ControlLaw(str, enum.Enum):
    """The model-based laws of Sec. III-C."""

    COMPUTED_TORQUE = "computed_torque"
    PD_GRAVITY = "pd_gravity"


def gain_vector(value: float | list[float] | np.ndarray, nq: int, name: str) -> np.ndarray:
    """A scalar or per-joint gain as an array of shape (nq,), all finite and >= 0.

    :raises ModelError: naming the gain if it has the wrong size or sign.
    """
    arr = np.atleast_1d(np.asarray(value, dtype=np.float64))
    if arr.size == 1:
        arr = np.full(nq, float(arr[0]))
    if arr.shape != (nq,):
        raise ModelError(f"{name} has {arr.size} entries; give one value or one per joint ({nq})")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ModelError(f"{name} (={arr.tolist()}) must be finite and >= 0")
    return arr


def pd_gravity(robot: RobotModel, q: np.ndarray, dq: np.ndarray, q_r: np.ndarray,
               dq_r: np.ndarray, *, kp: np.ndarray, kd: np.ndarray, data=None) -> np.ndarray:
    """u = Kp (q_r - q) + Kd (dq_r - dq) + g(q)."""
    return kp * (q_r - q) + kd * (dq_r - dq) + robot.gravity(q, data=data)


def computed_torque(robot: RobotModel, q: np.ndarray, dq: np.ndarray, q_r: np.ndarray,
                    dq_r: np.ndarray, ddq_r: np.ndarray, *, kp: np.ndarray, kd: np.ndarray,
                    data=None) -> np.ndarray:
    """u = NE_mod(q, dq, ddq_r + Kp (q_r - q) + Kd (dq_r - dq))."""
    v = ddq_r + kp * (q_r - q) + kd * (dq_r - dq)
    return robot.inverse_dynamics(q, dq, v, data=data)


def hold_effort(robot: RobotModel, q: np.ndarray, *, hold_gravity: bool, data=None) -> np.ndarray:
    """The safe-state effort: zero, or g(q) to hold against gravity."""
    if hold_gravity:
        return robot.gravity(q, data=data)
    return np.zeros(robot.nq)


def _expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring with a 12th-order Taylor series.

    Small dense matrices only (the 2N×2N loop matrices here); accurate to
    ~1e-15 relative once scaled to norm <= 0.5.
    """
    norm = np.linalg.norm(a, 1)
    s = max(0, int(np.ceil(np.log2(norm / 0.5)))) if norm > 0.5 else 0
    x = a / (2.0**s)
    out = np.eye(a.shape[0])
    term = np.eye(a.shape[0])
    for k in range(1, 13):
        term = term @ x / k
        out = out + term
    for _ in range(s):
        out = out @ out
    return out


def sampled_closed_loop(m: np.ndarray, f: np.ndarray, kp: np.ndarray, kd: np.ndarray,
                        dt: float, *, delay_steps: int = 0) -> np.ndarray:
    """One-period transition matrix of ``m ddx = u - f dx`` under sampled PD feedback.

    The effort ``u = -kp x - kd dx`` is computed from the state sampled
    ``delay_steps`` periods earlier and held for one period (zero-order hold).

    :param m: inertia matrix (n×n). :param f: friction matrix (n×n).
    :param kp: stiffness matrix (n×n). :param kd: damping matrix (n×n).
    :param dt: period, s. :param delay_steps: whole periods of loop delay, >= 0.
    :return: the transition matrix of the augmented state
        ``[x_k, dx_k, u_{k-1}, ..., u_{k-d}]``.
    """
    n = m.shape[0]
    minv = np.linalg.inv(m)
    a = np.zeros((2 * n, 2 * n))
    a[:n, n:] = np.eye(n)
    a[n:, n:] = -minv @ f
    b = np.zeros((2 * n, n))
    b[n:, :] = minv
    # Van Loan: exp([[A, B], [0, 0]] dt) = [[Φ, Γ], [0, I]].
    big = np.zeros((3 * n, 3 * n))
    big[:2 * n, :2 * n] = a
    big[:2 * n, 2 * n:] = b
    e = _expm(big * dt)
    phi, gamma = e[:2 * n, :2 * n], e[:2 * n, 2 * n:]
    k = np.hstack([kp, kd])
    if delay_steps == 0:
        return phi - gamma @ k
    d = delay_steps
    size = 2 * n + d * n
    out = np.zeros((size, size))
    # x_{k+1} = Φ x_k + Γ u_{k-d}; u_k = -K x_k; the input history shifts by one.
    out[:2 * n, :2 * n] = phi
    out[:2 * n, 2 * n + (d - 1) * n:] = gamma
    out[2 * n:2 * n + n, :2 * n] = -k
    for i in range(1, d):
        out[2 * n + i * n:2 * n + (i + 1) * n, 2 * n + (i - 1) * n:2 * n + i * n] = np.eye(n)
    return out


def spectral_radius(mat: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(mat))))


def _joint_radius(law: ControlLaw, m_eff: float, fric: float, kp: float, kd: float,
                  dt: float, delay_steps: int) -> float:
    one = np.ones((1, 1))
    if law is ControlLaw.COMPUTED_TORQUE:
        # Exact linearisation leaves a unit-mass double integrator driven by v.
        m_eff, fric = 1.0, 0.0
    return spectral_radius(sampled_closed_loop(m_eff * one, fric * one, kp * one, kd * one, dt,
                                               delay_steps=delay_steps))


#: Gains scanned by :func:`stable_band`: 1e-6 to ~1e9, 12 points per decade.
_GAIN_GRID = np.geomspace(1e-6, 1e9, 181)


def stable_band(law: ControlLaw, m_eff: float, fric: float, kp: float, kd: float, dt: float,
                *, which: str, delay_steps: int = 0) -> tuple[float, float] | None:
    """The highest band ``(lo, hi)`` of ``kd`` (``which="kd"``) or ``kp`` values that
    keep one joint's sampled loop stable, the other gain held; None if there is none.

    The stable set need not start at zero (kp = 0 leaves the position
    uncontrolled; a frictionless loop needs kd > kp·dt/2), so a log grid finds
    a stable gain first and bisection then sharpens both edges of its band.
    """
    def stable(gain: float) -> bool:
        args = (gain, kd) if which == "kp" else (kp, gain)
        return _joint_radius(law, m_eff, fric, *args, dt, delay_steps) < STABILITY_RADIUS

    flags = [stable(g) for g in _GAIN_GRID]
    if not any(flags):
        return None
    top = max(i for i, f in enumerate(flags) if f)
    bottom = top
    while bottom > 0 and flags[bottom - 1]:
        bottom -= 1

    def edge(inside: float, outside: float) -> float:
        for _ in range(60):
            mid = 0.5 * (inside + outside)
            inside, outside = (mid, outside) if stable(mid) else (inside, mid)
        return inside

    hi = edge(_GAIN_GRID[top], _GAIN_GRID[top + 1]) if top + 1 < len(_GAIN_GRID) else float(
        _GAIN_GRID[top])
    lo = edge(_GAIN_GRID[bottom], _GAIN_GRID[bottom - 1] if bottom > 0 else 0.0)
    return float(lo), float(hi)


def largest_stable_gain(law: ControlLaw, m_eff: float, fric: float, kp: float, kd: float,
                        dt: float, *, which: str, delay_steps: int = 0) -> float:
    """The largest ``kd`` (``which="kd"``) or ``kp`` keeping one joint's sampled loop
    stable with the other gain held; 0 if no value is stable."""
    band = stable_band(law, m_eff, fric, kp, kd, dt, which=which, delay_steps=delay_steps)
    return 0.0 if band is None else band[1]


@dataclass(frozen=True)
class GainCheck:
    """Result of :func:`check_gains`: ``ok``, and a message naming the first unstable joint."""

    ok: bool
    message: str
    spectral_radius: float
    effective_inertia: np.ndarray


def _law(law: ControlLaw | str) -> ControlLaw:
    try:
        return ControlLaw(law)
    except ValueError as err:
        raise ModelError(f"control law (={law!r}) must be one of: "
                         f"{', '.join(v.value for v in ControlLaw)}") from err


def _round_down(value: float) -> str:
    """``value`` to 4 significant digits, rounded toward zero so it stays inside the limit."""
    if value <= 0.0:
        return "0 (no value is stable)"
    scale = 10.0 ** (np.floor(np.log10(value)) - 3)
    return f"{np.floor(value / scale) * scale:.4g}"


def effective_inertia(robot: RobotModel, q: np.ndarray) -> np.ndarray:
    """m_j = 1 / (M(q)^-1)_jj for every joint, kg·m² or kg."""
    return 1.0 / np.diag(np.linalg.inv(robot.mass_matrix(q)))


def check_gains(robot: RobotModel, q: np.ndarray, law: ControlLaw | str, kp: np.ndarray,
                kd: np.ndarray, dt: float, *, delay_steps: int = 1) -> GainCheck:
    """Is ``law`` with gains ``kp``, ``kd`` stable at period ``dt`` around configuration ``q``?

    :param dt: loop period, s (the controller's 1 / rate_hz).
    :param delay_steps: loop delay in periods; 1 for a controller whose effort
        reaches the arm one period after the state it was computed from.
    :return: a :class:`GainCheck`; its message names the joint, the gain and
        the largest stable value when the check fails.
    """
    law = _law(law)
    kp = gain_vector(kp, robot.nq, "kp")
    kd = gain_vector(kd, robot.nq, "kd")
    names = robot.joint_names
    m_eff = effective_inertia(robot, q)
    fric = robot.friction
    for j in range(robot.nq):
        radius = _joint_radius(law, m_eff[j], fric[j], kp[j], kd[j], dt, delay_steps)
        if radius >= STABILITY_RADIUS:
            kd_max = largest_stable_gain(law, m_eff[j], fric[j], kp[j], kd[j], dt, which="kd",
                                         delay_steps=delay_steps)
            kp_max = largest_stable_gain(law, m_eff[j], fric[j], kp[j], kd[j], dt, which="kp",
                                         delay_steps=delay_steps)
            return GainCheck(False, (
                f"{law.value} gains are unstable at {dt * 1e3:g} ms for {names[j]} "
                f"(effective inertia {m_eff[j]:.3g}): kp={kp[j]:g}, kd={kd[j]:g} give spectral "
                f"radius {radius:.4f} >= 1; with this kp the largest stable kd "
                f"is {_round_down(kd_max)}, with this kd the largest stable kp is "
                f"{_round_down(kp_max)}"),
                radius, m_eff)
    radius = _coupled_radius(robot, q, law, kp, kd, dt, delay_steps)
    if radius >= STABILITY_RADIUS:
        return GainCheck(False, (
            f"{law.value} gains are unstable at {dt * 1e3:g} ms for the coupled arm (spectral "
            f"radius {radius:.4f}), although each joint alone is stable; lower kd"), radius, m_eff)
    return GainCheck(True, f"{law.value} gains are stable at {dt * 1e3:g} ms (spectral radius "
                           f"{radius:.4f})", radius, m_eff)


def _coupled_radius(robot: RobotModel, q: np.ndarray, law: ControlLaw, kp: np.ndarray,
                    kd: np.ndarray, dt: float, delay_steps: int) -> float:
    """Spectral radius of the sampled loop of the whole arm (computed torque: unit, uncoupled)."""
    n = robot.nq
    if law is ControlLaw.COMPUTED_TORQUE:
        m, f = np.eye(n), np.zeros((n, n))
    else:
        m, f = robot.mass_matrix(q), np.diag(robot.friction)
    return spectral_radius(sampled_closed_loop(m, f, np.diag(kp), np.diag(kd), dt,
                                               delay_steps=delay_steps))


def limit_gains(robot: RobotModel, q: np.ndarray, law: ControlLaw | str, kp: np.ndarray,
                kd: np.ndarray, dt: float, *, fraction: float = 0.5,
                delay_steps: int = 1) -> np.ndarray:
    """Per-joint ``kd`` the sampled loop tolerates, keeping the requested stiffness ``kp``.

    Joints whose loop is already stable keep their ``kd``. Elsewhere ``kd``
    becomes ``fraction`` of the way from the bottom to the top of the stable
    band of kd at this kp (the notes suggest the controller may pick its
    gains itself). If the coupled arm is still unstable, the fraction is
    lowered step by step, for every joint. A joint with no stable kd at this
    kp keeps its value, and :func:`check_gains` will refuse it.

    :return: the limited kd, shape (N,).
    """
    law = _law(law)
    kp = gain_vector(kp, robot.nq, "kp")
    requested = gain_vector(kd, robot.nq, "kd")
    m_eff = effective_inertia(robot, q)
    bands = []
    alone_stable = []
    for j in range(robot.nq):
        args = (law, m_eff[j], robot.friction[j], kp[j])
        alone_stable.append(
            _joint_radius(*args, requested[j], dt, delay_steps) < STABILITY_RADIUS)
        bands.append(stable_band(*args, requested[j], dt, which="kd", delay_steps=delay_steps))
    out = requested.copy()
    f = fraction
    for attempt in range(20):
        for j, band in enumerate(bands):
            if band is None or (alone_stable[j] and attempt == 0):
                continue
            lo, hi = band
            out[j] = min(requested[j], lo + f * (hi - lo))
        if _coupled_radius(robot, q, law, kp, out, dt, delay_steps) < STABILITY_RADIUS:
            break
        f *= 0.7
    return out
