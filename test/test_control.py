"""Tests of the control laws and their sampled-time stability check (:mod:`modrobot_ros.control`).

References, all independent of the code under test:

* the laws against their formulas (Giusti & Althoff 2015, Sec. III-C, and the
  notes' item 7) assembled here from numpy pieces of the model: ``M(q)``,
  ``C(q, dq) dq``, ``g(q)`` on a fresh workspace and ``FJ * dq``;
* :func:`sampled_closed_loop` against the zero-order-hold matrices of
  ``m ddx = u - f dx`` derived by hand below, and against Jury's criterion
  for the frictionless double integrator (hand derivation in
  :func:`jury_kd_interval`);
* stability verdicts against a brute-force simulation written here: the
  scalar plant integrated with fine RK4 steps, the effort held over each
  period and optionally delayed by one period, run for thousands of periods.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import sys
from pathlib import Path

import numpy as np
import pytest

if os.path.dirname(__file__) not in sys.path:  # harmless if conftest.py does it too
    sys.path.insert(0, os.path.dirname(__file__))

from random_modules import random_module  # noqa: E402

from modrobot_ros.assembly import Assembly  # noqa: E402
from modrobot_ros.control import (ControlLaw, check_gains, computed_torque,  # noqa: E402
                                  effective_inertia, gain_vector, largest_stable_gain,
                                  limit_gains, pd_gravity, sampled_closed_loop, spectral_radius)
from modrobot_ros.errors import ModelError  # noqa: E402
from modrobot_ros.library import load_assembly  # noqa: E402
from modrobot_ros.model import RobotModel  # noqa: E402
from modrobot_ros.synthesis import synthesize  # noqa: E402

BABAC = Path(__file__).resolve().parent.parent / "config" / "assemblies" / "paper_babac.yaml"
EPS = np.finfo(float).eps
DT = 1e-3  # the 1 kHz loop of the issue, s
#: Section IV gains (Kp = 250 I, Kd = 30 I).
PAPER_KP, PAPER_KD = 250.0, 30.0


@pytest.fixture(scope="module")
def paper_arm() -> RobotModel:
    """The [b-a-b-a-c] arm of Sec. IV (read-only use: every test passes its own data)."""
    return RobotModel(synthesize(load_assembly(BABAC)))


def random_robot(seed: int) -> tuple[RobotModel, np.random.Generator]:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 7))
    return RobotModel(synthesize(Assembly.chain([random_module(rng) for _ in range(n)]))), rng


def low_friction_paper_arm(friction: float) -> RobotModel:
    """The paper arm with every FJ set to ``friction`` (N m s/rad, N s/m)."""
    asm = load_assembly(BABAC)
    modules = [dataclasses.replace(m, joint=dataclasses.replace(m.joint, friction=friction))
               for m in asm.modules]
    return RobotModel(synthesize(Assembly.chain(modules)))


# --------------------------------------------------------------------------- brute force

def brute_force_log_growth(m, f, kp, kd, dt: float, *, delay_steps: int, periods: int,
                           substeps: int = 20) -> np.ndarray:
    """Simulate ``m ddx = u - f dx`` with ``u = -kp x - kd dx`` sampled and held.

    Vectorised over arrays of plant/gain values. At the start of period k the
    state is sampled and ``u_k = -kp x_k - kd dx_k`` is computed; the effort
    applied during period k is ``u_k`` (no delay) or ``u_{k-1}`` (one period of
    delay, ``u_{-1} = 0``). Each period is integrated with ``substeps`` classic
    RK4 steps (20 steps of 50 µs keep |λ| h <= 0.25 for every plant here, where
    RK4's relative error per step is ~(λh)⁵/120 < 1e-5). The system is linear,
    so the state is renormalised every period (no overflow) and the log of the
    norm accumulated.

    :return: log of the state norm after each period, shape (periods + 1, G),
        starting from x = 1, dx = 1.
    """
    m, f, kp, kd = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (m, f, kp, kd)))
    x, v, u_prev = np.ones(m.shape), np.ones(m.shape), np.zeros(m.shape)
    h = dt / substeps
    log_norm = np.zeros((periods + 1,) + m.shape)
    acc = np.zeros(m.shape)

    def accel(vel, u):
        return (u - f * vel) / m

    for k in range(periods):
        u_now = -kp * x - kd * v
        if delay_steps == 0:
            u = u_now
        else:
            u, u_prev = u_prev, u_now
        for _ in range(substeps):
            k1x, k1v = v, accel(v, u)
            k2x, k2v = v + 0.5 * h * k1v, accel(v + 0.5 * h * k1v, u)
            k3x, k3v = v + 0.5 * h * k2v, accel(v + 0.5 * h * k2v, u)
            k4x, k4v = v + h * k3v, accel(v + h * k3v, u)
            x = x + h / 6 * (k1x + 2 * k2x + 2 * k3x + k4x)
            v = v + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        # Any norm works for the growth rate; this one weighs the three state
        # entries in comparable units (m, m/s · dt, N · dt²/m).
        norm = np.sqrt(x**2 + (v * dt) ** 2 + (u_prev * dt**2 / m) ** 2)
        x, v, u_prev = x / norm, v / norm, u_prev / norm
        acc = acc + np.log(norm)
        log_norm[k + 1] = acc
    return log_norm


#: Periods of the brute-force runs. The grid points are >= 5 % in gain from the
#: boundary, where |log ρ| >= 2.4e-3 (the slowest, CT near kd_min), so the
#: state grows or shrinks by at least e^4.9 over 2000 periods.
PERIODS = 2000
#: A run counts as diverged (converged) if its norm grew (shrank) by more than
#: e^2 ≈ 7: well inside the >= e^4.9 the grid produces, and beyond the
#: transient amplification of these 2-3 dimensional loops (observed < e^1).
LOG_VERDICT = 2.0
#: The least-squares slope of log|z| over the last 1000 periods estimates
#: log ρ to within (oscillation of log|z|, < 2) / 1000 plus the RK4 error per
#: period (~1e-5, see above): 2e-3 bounds both.
RATE_TOL = 2e-3


def empirical_radius(log_norm: np.ndarray) -> np.ndarray:
    half = (log_norm.shape[0] - 1) // 2
    k = np.arange(half, log_norm.shape[0])
    return np.exp(np.polyfit(k, log_norm[half:], 1)[0])


def radius(m, f, kp, kd, dt=DT, delay_steps=0) -> float:
    one = np.ones((1, 1))
    return spectral_radius(sampled_closed_loop(m * one, f * one, kp * one, kd * one, dt,
                                               delay_steps=delay_steps))


def jury_kd_interval(kp: float, dt: float) -> tuple[float, float]:
    """Stable kd of the unit-mass frictionless double integrator, ZOH, no delay.

    Hand derivation: with T = dt, Φ = [[1, T], [0, 1]], Γ = [T²/2, T] and
    u = -kp x - kd v, the closed loop is A = [[1 - kp T²/2, T - kd T²/2],
    [-kp T, 1 - kd T]] with tr A = 2 - kp T²/2 - kd T and det A = 1 - kd T
    + kp T²/2. Jury's conditions for z² - tr z + det: 1 - tr + det = kp T² > 0,
    1 + tr + det = 4 - 2 kd T > 0 (kd < 2/T) and |det| < 1 (kd > kp T/2 and
    kd < 2/T + kp T/2). So kp T/2 < kd < 2/T.
    """
    return kp * dt / 2, 2.0 / dt


def _grid():
    """(m, f, kp, kd, delay, expected_stable, label) around the stability boundary."""
    rows = []
    # Frictionless unit mass (what computed torque leaves), no delay: both Jury
    # boundaries, 5 % to 2x away; stable exactly between them.
    for kp in (2e5, 1e6):
        lo, hi = jury_kd_interval(kp, DT)
        for s in (0.5, 0.9, 0.95, 1.05, 1.1, 1.5):
            rows.append((1.0, 0.0, kp, s * lo, 0, s > 1, f"unit-kp={kp:g}-kd={s:g}xjury_min"))
        for s in (0.5, 0.9, 0.95, 1.05, 1.1, 1.5):
            rows.append((1.0, 0.0, kp, s * hi, 0, s < 1, f"unit-kp={kp:g}-kd={s:g}xjury_max"))
    # Light modules with the paper's FJ = 3 (effective inertias of joints 1 and 3
    # of [b-a-b-a-c] are ~2.6e-3 and ~1.4e-3 kg m²), with and without delay:
    # around the largest stable kd that largest_stable_gain reports.
    for delay in (0, 1):
        for m, f, kp in ((2.6e-3, 3.0, 50.0), (2.6e-3, 3.0, 250.0), (1.4e-3, 3.0, 250.0)):
            kd_max = largest_stable_gain(ControlLaw.PD_GRAVITY, m, f, kp, 0.0, DT, which="kd",
                                         delay_steps=delay)
            for s in (0.3, 0.7, 0.95, 1.05, 1.3, 2.0):
                rows.append((m, f, kp, s * kd_max, delay, s < 1,
                             f"m={m:g}-f={f:g}-kp={kp:g}-kd={s:g}xkd_max-delay{delay}"))
    return rows


GRID = _grid()


@pytest.fixture(scope="module")
def grid_runs():
    """Brute-force log-norm histories of every grid point, one vectorised run per delay."""
    out = {}
    for delay in (0, 1):
        idx = [i for i, r in enumerate(GRID) if r[4] == delay]
        cols = np.array([GRID[i][:4] for i in idx]).T
        log_norm = brute_force_log_growth(*cols, DT, delay_steps=delay, periods=PERIODS)
        for j, i in enumerate(idx):
            out[i] = log_norm[:, j]
    return out


@pytest.mark.parametrize("index", range(len(GRID)), ids=[r[-1] for r in GRID])
def test_sampled_closed_loop_agrees_with_brute_force(grid_runs, index):
    m, f, kp, kd, delay, expected_stable, _ = GRID[index]
    rho = radius(m, f, kp, kd, delay_steps=delay)
    log_norm = grid_runs[index]
    # The verdict of the eigenvalues, of the simulation and of the boundary agree.
    assert (rho < 1.0) == expected_stable, rho
    if expected_stable:
        assert log_norm[-1] < -LOG_VERDICT, (rho, log_norm[-1])
    else:
        assert log_norm[-1] > LOG_VERDICT, (rho, log_norm[-1])
    # And the growth rate per period is the spectral radius.
    assert abs(empirical_radius(log_norm[:, None])[0] / rho - 1.0) < RATE_TOL


@pytest.mark.parametrize("m, f", [(2.6e-3, 3.0), (0.25, 3.0), (1.0, 1e-6), (0.5, 40.0)])
@pytest.mark.parametrize("delay", [0, 1, 2])
def test_sampled_closed_loop_matches_hand_zoh(m, f, delay):
    """Hand derivation with a = f/m, E = e^{-aT}: x(T) = x + v (1-E)/a + u (T - (1-E)/a)/f,
    v(T) = v E + u (1-E)/f, so Φ = [[1, (1-E)/a], [0, E]], Γ = [(T-(1-E)/a)/f, (1-E)/f]."""
    kp, kd = 123.0, 4.5
    a = f / m
    e = math.exp(-a * DT)
    one_minus_e = -math.expm1(-a * DT)
    phi = np.array([[1.0, one_minus_e / a], [0.0, e]])
    # T - (1-E)/a loses digits for small aT: use its series when aT < 1e-3.
    at = a * DT
    rest = DT * (at / 2 - at**2 / 6 + at**3 / 24) if at < 1e-3 else DT - one_minus_e / a
    gamma = np.array([[rest / f if f > 0 else DT**2 / (2 * m)], [one_minus_e / f]])
    k = np.array([[kp, kd]])
    if delay == 0:
        want = phi - gamma @ k
    else:
        size = 2 + delay
        want = np.zeros((size, size))
        want[:2, :2] = phi
        want[:2, -1:] = gamma        # the oldest effort u_{k-d} drives the plant
        want[2:3, :2] = -k           # the newest effort u_k = -K z_k
        for i in range(1, delay):    # the history shifts by one
            want[2 + i, 1 + i] = 1.0
    got = sampled_closed_loop(np.array([[m]]), np.array([[f]]), np.array([[kp]]),
                              np.array([[kd]]), DT, delay_steps=delay)
    # Entries are O(1)·(1, T, T², kp T², ...) built from a handful of exp/expm1
    # evaluations; the Taylor expm of the code is accurate to ~1e-15 relative
    # after scaling. 1e-10 relative to each entry's scale (plus 1e-18 for the
    # T²-sized ones) leaves a wide margin and still catches any wrong term.
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-18)


def test_sampled_closed_loop_unit_mass_by_hand():
    """The matrix of :func:`jury_kd_interval`'s derivation, entry by entry."""
    kp, kd, t = 2e5, 300.0, DT
    want = np.array([[1 - kp * t**2 / 2, t - kd * t**2 / 2], [-kp * t, 1 - kd * t]])
    got = sampled_closed_loop(np.eye(1), np.zeros((1, 1)), kp * np.eye(1), kd * np.eye(1), t)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-18)


def test_sampled_closed_loop_decouples_diagonal_plants():
    """A diagonal n-joint loop has the eigenvalues of its scalar loops."""
    m, f = np.array([2.6e-3, 0.16, 0.25]), np.array([3.0, 3.0, 0.5])
    kp, kd = np.array([250.0, 100.0, 40.0]), np.array([2.0, 30.0, 5.0])
    for delay in (0, 1):
        big = sampled_closed_loop(np.diag(m), np.diag(f), np.diag(kp), np.diag(kd), DT,
                                  delay_steps=delay)
        scalar = max(radius(*args, delay_steps=delay) for args in zip(m, f, kp, kd))
        assert spectral_radius(big) == pytest.approx(scalar, rel=1e-12)


# --------------------------------------------------------------------------- control laws

#: The laws vs. their numpy assembly: RNEA and CRBA + nonlinear effects are
#: different O(N) recursions over <= 6 links, observed to agree to ~1 eps
#: relative to the largest term; 1e3 eps relative leaves room for other builds.
LAW_RTOL = 1e3 * EPS


def _robots():
    return [pytest.param(None, id="paper")] + [pytest.param(s, id=f"seed{s}") for s in range(8)]


@pytest.mark.parametrize("seed", _robots())
def test_pd_gravity_formula(paper_arm, seed):
    robot, rng = (paper_arm, np.random.default_rng(100)) if seed is None else random_robot(seed)
    n = robot.nq
    for _ in range(5):
        q, dq, q_r, dq_r = (rng.uniform(-2, 2, n) for _ in range(4))
        kp, kd = rng.uniform(0, 300, n), rng.uniform(0, 40, n)
        g = robot.gravity(q, data=robot.create_data())
        want = kp * (q_r - q) + kd * (dq_r - dq) + g
        scale = 1 + np.abs(want).max() + np.abs(g).max()
        for data in (None, robot.create_data()):
            got = pd_gravity(robot, q, dq, q_r, dq_r, kp=kp, kd=kd, data=data)
            np.testing.assert_allclose(got, want, rtol=0, atol=LAW_RTOL * scale)


@pytest.mark.parametrize("seed", _robots())
def test_computed_torque_formula(paper_arm, seed):
    robot, rng = (paper_arm, np.random.default_rng(200)) if seed is None else random_robot(seed)
    n = robot.nq
    for _ in range(5):
        q, dq, q_r, dq_r, ddq_r = (rng.uniform(-2, 2, n) for _ in range(5))
        kp, kd = rng.uniform(0, 300, n), rng.uniform(0, 40, n)
        d = robot.create_data()
        v = ddq_r + kp * (q_r - q) + kd * (dq_r - dq)
        mass = robot.mass_matrix(q, data=d)
        want = mass @ v + robot.coriolis(q, dq, data=d) + robot.gravity(q, data=d) \
            + robot.friction * dq
        scale = 1 + np.abs(mass).max() * np.abs(v).max() + np.abs(want).max()
        for data in (None, robot.create_data()):
            got = computed_torque(robot, q, dq, q_r, dq_r, ddq_r, kp=kp, kd=kd, data=data)
            np.testing.assert_allclose(got, want, rtol=0, atol=LAW_RTOL * scale)


def test_effective_inertia_definition(paper_arm):
    q = np.array([0.2, 0.4, 0.6, 0.8, 0.1])
    m_inv = np.linalg.inv(paper_arm.mass_matrix(q, data=paper_arm.create_data()))
    np.testing.assert_allclose(effective_inertia(paper_arm, q), 1.0 / np.diag(m_inv),
                               rtol=1e2 * EPS)
    # The notes' figure: the smallest effective inertia of [b-a-b-a-c] is about 1e-3 kg m².
    assert 5e-4 < effective_inertia(paper_arm, np.zeros(5)).min() < 5e-3


# --------------------------------------------------------------------------- check_gains

_KD_RE = re.compile(r"largest stable kd is ([0-9.eE+-]+)")


def test_paper_pd_gains_refused_at_1khz(paper_arm):
    q = np.zeros(5)
    kp, kd = np.full(5, PAPER_KP), np.full(5, PAPER_KD)
    result = check_gains(paper_arm, q, "pd_gravity", kp, kd, DT)
    assert not result.ok
    assert "largest stable kd" in result.message
    # The named joint is the first one whose own delayed loop (check_gains'
    # default delay_steps=1) is unstable, by the brute-force simulation.
    m_eff = 1.0 / np.diag(np.linalg.inv(paper_arm.mass_matrix(q, data=paper_arm.create_data())))
    fric = paper_arm.friction
    log_norm = brute_force_log_growth(m_eff, fric, kp, kd, DT, delay_steps=1, periods=200)
    # Kd dt / m ≈ 12-30 on the light joints: divergence is violent, 200 periods suffice.
    unstable = [j for j in range(5) if log_norm[-1, j] > LOG_VERDICT]
    assert unstable, log_norm[-1]
    first = paper_arm.joint_names[unstable[0]]
    assert f"for {first} " in result.message
    for other in paper_arm.joint_names:
        if other != first:
            assert f"for {other} " not in result.message

    # The reported largest stable kd: stable itself, and 5 % more is unstable.
    j = unstable[0]
    kd_max = float(_KD_RE.search(result.message).group(1))
    assert kd_max > 0
    assert radius(m_eff[j], fric[j], PAPER_KP, kd_max, delay_steps=1) < 1.0
    log_norm = brute_force_log_growth([m_eff[j]] * 2, [fric[j]] * 2, [PAPER_KP] * 2,
                                      [0.95 * kd_max, 1.05 * kd_max], DT, delay_steps=1,
                                      periods=PERIODS)
    assert log_norm[-1, 0] < -LOG_VERDICT  # 5 % below: converges
    assert log_norm[-1, 1] > LOG_VERDICT   # 5 % above: diverges
    assert radius(m_eff[j], fric[j], PAPER_KP, 1.05 * kd_max, delay_steps=1) > 1.0


def test_paper_computed_torque_accepted_at_1khz(paper_arm):
    kp, kd = np.full(5, PAPER_KP), np.full(5, PAPER_KD)
    for q in (np.zeros(5), np.array([0.2, 0.4, 0.6, 0.8, 0.1])):
        result = check_gains(paper_arm, q, ControlLaw.COMPUTED_TORQUE, kp, kd, DT)
        assert result.ok, result.message
        assert result.spectral_radius < 1.0
    # Independently: the unit-mass loop that exact linearisation leaves is
    # stable with one period of delay at these gains (brute force).
    log_norm = brute_force_log_growth(1.0, 0.0, PAPER_KP, PAPER_KD, DT, delay_steps=1,
                                      periods=PERIODS)
    assert log_norm[-1] < -LOG_VERDICT


def test_paper_pd_gains_near_continuous_time(paper_arm):
    """At 50 µs (the experiments' stand-in for the paper's continuous-time loop).

    Without loop delay (as in the in-process experiment) Kd dt / m ≈ 1.1 on
    joint_3 is inside the limit of ~2 and the gains pass; one period of delay
    lowers the limit below 1.1 and they are refused for joint_3, which the
    brute-force simulation confirms.
    """
    kp, kd = np.full(5, PAPER_KP), np.full(5, PAPER_KD)
    q = np.zeros(5)
    assert check_gains(paper_arm, q, "pd_gravity", kp, kd, 50e-6, delay_steps=0).ok
    delayed = check_gains(paper_arm, q, "pd_gravity", kp, kd, 50e-6, delay_steps=1)
    assert not delayed.ok and "for joint_3 " in delayed.message
    m_eff = 1.0 / np.diag(np.linalg.inv(paper_arm.mass_matrix(q, data=paper_arm.create_data())))
    log_norm = brute_force_log_growth(m_eff[2], paper_arm.friction[2], PAPER_KP, PAPER_KD, 50e-6,
                                      delay_steps=1, periods=PERIODS)
    assert log_norm[-1] > LOG_VERDICT


@pytest.mark.parametrize("q", [np.zeros(5), np.array([0.2, 0.4, 0.6, 0.8, 0.1])],
                         ids=["q0", "qf"])
def test_limit_gains_pd_output_passes_check(paper_arm, q):
    kp, kd = np.full(5, PAPER_KP), np.full(5, PAPER_KD)
    kd_limited = limit_gains(paper_arm, q, "pd_gravity", kp, kd, DT)
    assert kd_limited.shape == (5,)
    assert np.all(kd_limited <= kd) and np.all(kd_limited > 0)
    result = check_gains(paper_arm, q, "pd_gravity", kp, kd_limited, DT)
    assert result.ok, result.message
    # Each limited joint loop converges in the brute-force simulation too.
    m_eff = 1.0 / np.diag(np.linalg.inv(paper_arm.mass_matrix(q, data=paper_arm.create_data())))
    log_norm = brute_force_log_growth(m_eff, paper_arm.friction, kp, kd_limited, DT,
                                      delay_steps=1, periods=PERIODS)
    assert np.all(log_norm[-1] < -LOG_VERDICT), log_norm[-1]


def test_limit_gains_computed_torque_output_passes_check(paper_arm):
    kp, kd = np.full(5, PAPER_KP), np.full(5, PAPER_KD)
    kd_limited = limit_gains(paper_arm, np.zeros(5), "computed_torque", kp, kd, DT)
    assert check_gains(paper_arm, np.zeros(5), "computed_torque", kp, kd_limited, DT).ok


#: Low-friction variant of the paper arm for the limit_gains bug below, N m s/rad.
LOW_FRICTION = 0.1


def test_preconditions_of_the_xfail_cases(paper_arm):
    """What the xfail tests below rely on, checked where a failure is visible."""
    # Low-friction arm: every joint has a band of stable kd below 30 (and kd = 0
    # itself is unstable, which is what trips largest_stable_gain).
    robot = low_friction_paper_arm(LOW_FRICTION)
    m_eff = 1.0 / np.diag(np.linalg.inv(robot.mass_matrix(np.zeros(5), data=robot.create_data())))
    for j in range(5):
        stable = [c for c in np.geomspace(0.01, 30.0, 200)
                  if radius(m_eff[j], LOW_FRICTION, PAPER_KP, c, delay_steps=1) < 1.0]
        assert stable, j
        log_norm = brute_force_log_growth(m_eff[j], LOW_FRICTION, PAPER_KP,
                                          stable[len(stable) // 2], DT, delay_steps=1,
                                          periods=PERIODS)
        assert log_norm[-1] < -LOG_VERDICT
    assert any(radius(m, LOW_FRICTION, PAPER_KP, 0.0, delay_steps=1) >= 1.0 for m in m_eff)
    # kp = 300 is stable with kd = 1 on a 2.6e-3 kg m² joint with FJ = 3 (radius
    # and brute force), so "the largest stable kp" there is at least 300.
    assert radius(2.6e-3, 3.0, 300.0, 1.0, delay_steps=1) < 1.0
    assert brute_force_log_growth(2.6e-3, 3.0, 300.0, 1.0, DT, delay_steps=1,
                                  periods=PERIODS)[-1] < -LOG_VERDICT
    # The unit-mass loop of computed torque is stable at the paper's gains with delay.
    assert radius(1.0, 0.0, PAPER_KP, PAPER_KD, delay_steps=1) < 1.0


def test_limit_gains_pd_low_friction_output_passes_check():
    robot = low_friction_paper_arm(LOW_FRICTION)
    kp, kd = np.full(5, PAPER_KP), np.full(5, PAPER_KD)
    kd_limited = limit_gains(robot, np.zeros(5), "pd_gravity", kp, kd, DT)
    assert check_gains(robot, np.zeros(5), "pd_gravity", kp, kd_limited, DT).ok


def test_largest_stable_kp_is_positive_when_some_kp_is_stable():
    kp_max = largest_stable_gain(ControlLaw.PD_GRAVITY, 2.6e-3, 3.0, 1e4, 1.0, DT, which="kp",
                                 delay_steps=1)
    assert kp_max >= 300.0


def test_largest_stable_kd_computed_torque():
    kd_max = largest_stable_gain(ControlLaw.COMPUTED_TORQUE, 2.6e-3, 3.0, PAPER_KP, PAPER_KD, DT,
                                 which="kd", delay_steps=1)
    assert kd_max >= PAPER_KD


# --------------------------------------------------------------------------- gain_vector

@pytest.mark.parametrize("value, expected", [
    pytest.param(30.0, [30.0] * 5, id="scalar"),
    pytest.param([30.0], [30.0] * 5, id="one-element"),
    pytest.param(np.arange(5.0), [0.0, 1.0, 2.0, 3.0, 4.0], id="per-joint"),
    pytest.param(0, [0.0] * 5, id="zero"),
])
def test_gain_vector_accepts(value, expected):
    out = gain_vector(value, 5, "kd")
    assert out.dtype == np.float64
    np.testing.assert_array_equal(out, expected)


@pytest.mark.parametrize("value, expected", [
    # Sizes.
    pytest.param([1.0, 2.0, 3.0], "kp has 3 entries; give one value or one per joint (5)",
                 id="three-for-five"),
    pytest.param(np.ones(6), "kp has 6 entries", id="six-for-five"),
    pytest.param(np.ones((5, 1)), "kp has 5 entries", id="column"),
    pytest.param([], "kp has 0 entries", id="empty"),
    # Values.
    pytest.param(-1.0, "kp (=[-1.0, -1.0, -1.0, -1.0, -1.0]) must be finite and >= 0",
                 id="negative"),
    pytest.param([1.0, 2.0, math.nan, 4.0, 5.0], "must be finite and >= 0", id="nan"),
    pytest.param(math.inf, "must be finite and >= 0", id="inf"),
])
def test_gain_vector_errors(value, expected):
    with pytest.raises(ModelError) as info:
        gain_vector(value, 5, "kp")
    assert expected in str(info.value)
