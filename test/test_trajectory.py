"""Tests of the reference trajectories (:mod:`modrobot_ros.trajectory`).

References: the paper's point-to-point quintic with zero end velocities and
accelerations (Giusti & Althoff 2015, Sec. IV) is the minimum-jerk polynomial
``q0 + (qf - q0)(10 s³ - 15 s⁴ + 6 s⁵)``, s = t / t_f, written out here with
its derivatives. For general segments the samples are checked against a
quintic fitted here through six samples of the segment (an exact
interpolation, independent of the coefficient formulas under test), and the
derivatives against central finite differences of the positions.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from modrobot_ros.errors import ModelError
from modrobot_ros.trajectory import PiecewiseQuintic, TrajectoryPoint, quintic

EPS = np.finfo(float).eps


def min_jerk(q0, qf, t_f, t):
    """Closed-form minimum-jerk q, dq, ddq (hand derivation of 10s³ − 15s⁴ + 6s⁵)."""
    q0, qf = np.asarray(q0, float), np.asarray(qf, float)
    s = t / t_f
    h = qf - q0
    q = q0 + h * (10 * s**3 - 15 * s**4 + 6 * s**5)
    dq = h * (30 * s**2 - 60 * s**3 + 30 * s**4) / t_f
    ddq = h * (60 * s - 180 * s**2 + 120 * s**3) / t_f**2
    return q, dq, ddq


def fit_segment(traj: PiecewiseQuintic, t_a: float, t_b: float):
    """The quintic through six samples strictly inside (t_a, t_b), as a function of t.

    Chebyshev nodes on the normalised time keep the 6×6 Vandermonde system
    well conditioned (condition number ~1e2), so the fit reproduces a quintic
    to ~1e2·eps relative, and its value and derivatives at the ends are the
    one-sided limits of the segment.
    """
    k = np.arange(6)
    nodes = 0.5 - 0.5 * np.cos((2 * k + 1) * np.pi / 12)  # in (0, 1), ends excluded
    span = t_b - t_a
    samples = np.array([traj.sample(t_a + x * span)[0] for x in nodes])  # (6, nq)
    coef = np.linalg.solve(np.vander(nodes, 6, increasing=True), samples)  # in powers of x

    def evaluate(t: float):
        x = (t - t_a) / span
        powers = x ** k
        q = powers @ coef
        dq = (k[1:] * x ** (k[1:] - 1)) @ coef[1:] / span
        ddq = (k[2:] * (k[2:] - 1) * x ** (k[2:] - 2)) @ coef[2:] / span**2
        return q, dq, ddq

    return evaluate, samples


def random_points(rng: np.random.Generator, count: int, nq: int, *, t0: float = 0.0):
    """Waypoints: random positions (±1), velocities (±2), accelerations (±5), gaps 0.2–1 s."""
    times = t0 + np.concatenate([[0.0], np.cumsum(rng.uniform(0.2, 1.0, count - 1))])
    return [TrajectoryPoint(float(t), rng.uniform(-1, 1, nq), rng.uniform(-2, 2, nq),
                            rng.uniform(-5, 5, nq)) for t in times]



def random_quintic(rng: np.random.Generator, *, max_nq: int):
    """``(q0, qf, t_f, quintic(q0, qf, t_f), scale)``: 1 to ``max_nq`` joints, ends
    within ±2, t_f in 0.1–5 s; ``scale`` is the size of (q, dq, ddq) for tolerances.

    Both sides of a comparison are ~10 flops on O(1) numbers scaled by 1/t_f^k
    (t_f >= 0.1, so ddq is up to ~|h|·6/t_f² ≈ 2e3): 1e3 eps relative to
    ``scale`` is loose enough.
    """
    nq = int(rng.integers(1, max_nq + 1))
    q0, qf = rng.uniform(-2, 2, nq), rng.uniform(-2, 2, nq)
    t_f = float(rng.uniform(0.1, 5.0))
    scale = np.array([1.0, 1.0 / t_f, 1.0 / t_f**2]) * (1 + np.abs(qf - q0).max())
    return q0, qf, t_f, quintic(q0, qf, t_f), scale


# --------------------------------------------------------------------------- the paper's quintic

@pytest.mark.parametrize("seed", range(10), ids=lambda s: f"seed{s}")
def test_quintic_is_minimum_jerk(seed):
    rng = np.random.default_rng(seed)
    q0, qf, t_f, traj, scale = random_quintic(rng, max_nq=6)
    assert traj.duration == t_f
    for t in np.concatenate([np.linspace(0.0, t_f, 23)[1:-1], [1e-9 * t_f, t_f * (1 - 1e-9)]]):
        for got, want, sc in zip(traj.sample(float(t)), min_jerk(q0, qf, t_f, t), scale):
            np.testing.assert_allclose(got, want, rtol=0, atol=1e3 * EPS * sc)


@pytest.mark.parametrize("q0, qf, t_f", [
    # The paper's Section IV motion.
    pytest.param([0.0] * 5, [0.2, 0.4, 0.6, 0.8, 0.1], 1.0, id="section-iv"),
    # A single joint, a zero move and a negative move.
    pytest.param([0.3], [-1.2], 0.25, id="one-joint"),
    pytest.param([0.5, -0.5], [0.5, -0.5], 2.0, id="no-motion"),
])
def test_quintic_boundary_conditions(q0, qf, t_f):
    traj = quintic(q0, qf, t_f)
    # Exactly at the ends: rest at q0 and at qf.
    for t, q_end in ((0.0, q0), (t_f, qf)):
        q, dq, ddq = traj.sample(t)
        np.testing.assert_array_equal(q, q_end)
        np.testing.assert_array_equal(dq, 0.0)
        np.testing.assert_array_equal(ddq, 0.0)
    # Approaching the ends from inside (one-sided limits of the polynomial): at
    # a distance tau, q - q_end ~ 10|h| s³, dq ~ 30|h| s²/t_f and ddq ~ 60|h| s/t_f²
    # with s = tau/t_f; the bounds below are those leading terms with a factor 2,
    # plus rounding of O(|q|) numbers.
    h = np.abs(np.subtract(qf, q0)).max()
    for tau in (1e-3 * t_f, 1e-5 * t_f):
        s = tau / t_f
        for t, q_end in ((tau, q0), (t_f - tau, qf)):
            q, dq, ddq = traj.sample(t)
            assert np.abs(q - q_end).max() <= 20 * h * s**3 + 10 * EPS
            assert np.abs(dq).max() <= 60 * h * s**2 / t_f + 1e3 * EPS / t_f
            assert np.abs(ddq).max() <= 120 * h * s / t_f**2 + 1e3 * EPS / t_f**2


def test_quintic_midpoint_by_hand():
    """At s = 1/2: q = (q0 + qf)/2, dq = 15/8 h/t_f, ddq = 0 (hand evaluation)."""
    q, dq, ddq = quintic([1.0], [3.0], 2.0).sample(1.0)
    assert q[0] == pytest.approx(2.0, abs=4 * EPS)
    assert dq[0] == pytest.approx(15 / 8 * 2.0 / 2.0, abs=8 * EPS)
    assert ddq[0] == pytest.approx(0.0, abs=16 * EPS)


# --------------------------------------------------------------------------- piecewise quintic

#: Continuity and waypoint matching, from the fitted quintic: the fit is exact up
#: to ~cond·eps ≈ 1e2 eps ≈ 2e-14 relative to the sample scale (|q| up to ~3);
#: its derivatives at the ends lose 1/span and 1/span² (span >= 0.2 s) and the
#: factors k, k(k-1) <= 20 of the monomials, i.e. ~1e-12 on dq and ~1e-10 on
#: ddq (observed on these seeds: 1e-14, 2e-13, 1.4e-11). The bounds below are
#: ~500x the observed errors and still far below any real discontinuity
#: (waypoint values differ by >= 1e-3).
FIT_ATOL = (1e-11, 1e-10, 1e-8)


@pytest.mark.parametrize("seed", range(8), ids=lambda s: f"seed{s}")
def test_piecewise_continuity_and_waypoints(seed):
    rng = np.random.default_rng(seed)
    nq = int(rng.integers(1, 6))
    points = random_points(rng, int(rng.integers(3, 6)), nq)
    traj = PiecewiseQuintic(points)
    times = [p.time for p in points]
    np.testing.assert_array_equal(traj.times, times)
    fits = [fit_segment(traj, a, b) for a, b in zip(times, times[1:])]
    for k, (evaluate, samples) in enumerate(fits):
        t_a, t_b = times[k], times[k + 1]
        # The samples inside a segment lie on one quintic, whose derivatives are
        # the sampled dq, ddq (C² within the segment).
        for x in (0.13, 0.5, 0.91):
            t = t_a + x * (t_b - t_a)
            for got, want, tol in zip(traj.sample(t), evaluate(t), FIT_ATOL):
                np.testing.assert_allclose(got, want, rtol=0, atol=tol)
        # Both one-sided limits at each end equal the waypoint's q, dq, ddq.
        for t, point in ((t_a, points[k]), (t_b, points[k + 1])):
            want = (point.positions, point.velocities, point.accelerations)
            for got, wanted, tol in zip(evaluate(t), want, FIT_ATOL):
                np.testing.assert_allclose(got, wanted, rtol=0, atol=tol)
    # Sampling exactly at an interior waypoint gives that waypoint (the segment
    # starting there, evaluated at 0).
    for point in points[1:-1]:
        for got, want in zip(traj.sample(point.time),
                             (point.positions, point.velocities, point.accelerations)):
            np.testing.assert_allclose(got, want, rtol=0, atol=10 * EPS * (1 + np.abs(want).max()))


@pytest.mark.parametrize("seed", range(5), ids=lambda s: f"seed{s}")
def test_derivatives_match_finite_differences(seed):
    """Central differences with step H: truncation H²/6·|q'''| (|q'''| <~ 1e3 here,
    ≈ 2e-8) plus round-off eps·|q|/H (≈ 1e-11); 1e-6 relative to the derivative's
    scale covers both with margin."""
    rng = np.random.default_rng(seed)
    points = random_points(rng, 4, 3)
    traj = PiecewiseQuintic(points)
    step = 1e-5
    for t in rng.uniform(points[0].time + 0.01, points[-1].time - 0.01, 30):
        # Stay off the waypoints, where the third derivative jumps.
        if min(abs(t - p.time) for p in points) < 2 * step:
            continue
        q_m, dq_m, _ = traj.sample(t - step)
        q_p, dq_p, _ = traj.sample(t + step)
        _, dq, ddq = traj.sample(t)
        np.testing.assert_allclose(dq, (q_p - q_m) / (2 * step), rtol=0,
                                   atol=1e-6 * (1 + np.abs(dq).max()))
        np.testing.assert_allclose(ddq, (dq_p - dq_m) / (2 * step), rtol=0,
                                   atol=1e-6 * (1 + np.abs(ddq).max()))


def test_holds_after_the_end():
    rng = np.random.default_rng(3)
    points = random_points(rng, 3, 4)
    traj = PiecewiseQuintic(points)
    # Exactly at the last point: the point's own values (it may be reached moving).
    q, dq, ddq = traj.sample(points[-1].time)
    np.testing.assert_array_equal(q, points[-1].positions)
    np.testing.assert_array_equal(dq, points[-1].velocities)
    np.testing.assert_array_equal(ddq, points[-1].accelerations)
    for t in (points[-1].time + 1e-9, points[-1].time + 10.0, 1e9):
        q, dq, ddq = traj.sample(t)
        np.testing.assert_array_equal(q, points[-1].positions)
        np.testing.assert_array_equal(dq, 0.0)
        np.testing.assert_array_equal(ddq, 0.0)
    # The returned arrays are copies: changing them does not change the trajectory.
    q, dq, _ = traj.sample(1e9)
    q += 1.0
    dq += 1.0
    np.testing.assert_array_equal(traj.sample(1e9)[0], points[-1].positions)
    np.testing.assert_array_equal(traj.sample(1e9)[1], 0.0)


def test_start_is_inserted_when_first_time_is_positive():
    start = np.array([0.1, -0.2])
    first = TrajectoryPoint(0.8, np.array([1.0, 0.5]), np.zeros(2), np.zeros(2))
    second = TrajectoryPoint(1.5, np.array([0.0, 0.0]), np.zeros(2), np.zeros(2))
    traj = PiecewiseQuintic([first, second], start=start)
    np.testing.assert_array_equal(traj.times, [0.0, 0.8, 1.5])
    assert traj.duration == 1.5
    q, dq, ddq = traj.sample(0.0)
    np.testing.assert_array_equal(q, start)
    np.testing.assert_array_equal(dq, 0.0)
    np.testing.assert_array_equal(ddq, 0.0)
    # From the start at rest to a point at rest: the first segment is minimum jerk.
    for t in (0.1, 0.4, 0.7):
        for got, want in zip(traj.sample(t), min_jerk(start, first.positions, 0.8, t)):
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    # Before t = 0 the reference is the start at rest.
    np.testing.assert_array_equal(traj.sample(-1.0)[0], start)


def test_single_point_at_zero_holds_it():
    point = TrajectoryPoint(0.0, np.array([0.3]), np.zeros(1), np.zeros(1))
    traj = PiecewiseQuintic([point])
    for t in (0.0, 1.0):
        np.testing.assert_array_equal(traj.sample(t)[0], [0.3])


# --------------------------------------------------------------------------- sample_into

def sample_into(traj: PiecewiseQuintic, t: float):
    """``traj.sample_into`` at ``t`` as ``(q, dq, ddq)``, into a buffer of stale values."""
    out = np.full(3 * traj.nq, 123.0)  # every entry must be overwritten
    traj.sample_into(t, out)
    return np.split(out, 3)


@pytest.mark.parametrize("seed", range(6), ids=lambda s: f"seed{s}")
def test_sample_into_is_minimum_jerk(seed):
    """The controller's evaluation (one matrix product) against the closed form."""
    rng = np.random.default_rng(seed)
    # The monomial form sums six O(|h|) terms, the same order of rounding as the
    # nested form: the tolerance of test_quintic_is_minimum_jerk holds.
    q0, qf, t_f, traj, scale = random_quintic(rng, max_nq=7)
    # Forward as a control loop samples, then in a random order (the segment
    # remembered from the last call must never be used outside its span).
    times = np.linspace(0.0, t_f, 23)[1:-1]
    for t in np.concatenate([times, rng.permutation(times), [1e-9 * t_f, t_f * (1 - 1e-9)]]):
        for got, want, sc in zip(sample_into(traj, float(t)), min_jerk(q0, qf, t_f, t), scale):
            np.testing.assert_allclose(got, want, rtol=0, atol=1e3 * EPS * sc)
    # Exactly at the ends, before the start and after the end: rest at q0 or qf, exactly.
    for t, q_end in ((0.0, q0), (t_f, qf), (-1.0, q0), (t_f + 1e-9, qf), (1e9, qf)):
        q, dq, ddq = sample_into(traj, t)
        np.testing.assert_array_equal(q, q_end)
        np.testing.assert_array_equal(dq, 0.0)
        np.testing.assert_array_equal(ddq, 0.0)


@pytest.mark.parametrize("seed", range(6), ids=lambda s: f"seed{s}")
def test_sample_into_piecewise(seed):
    """Inside each segment against the quintic fitted through its samples; at the
    waypoints, before the start and after the end exactly as :meth:`sample`."""
    rng = np.random.default_rng(seed)
    nq = int(rng.integers(1, 6))
    points = random_points(rng, int(rng.integers(3, 6)), nq)
    traj = PiecewiseQuintic(points)
    times = [p.time for p in points]
    checks = []
    for a, b in zip(times, times[1:]):
        evaluate, _ = fit_segment(traj, a, b)
        checks += [(a + x * (b - a), evaluate) for x in (0.07, 0.5, 0.93)]
    for k in rng.permutation(len(checks)):
        t, evaluate = checks[k]
        for got, want, tol in zip(sample_into(traj, t), evaluate(t), FIT_ATOL):
            np.testing.assert_allclose(got, want, rtol=0, atol=tol)
    for point in points:
        for got, want in zip(sample_into(traj, point.time),
                             (point.positions, point.velocities, point.accelerations)):
            np.testing.assert_array_equal(got, want)
    for t, q_end in ((-0.5, points[0].positions), (times[-1] + 0.5, points[-1].positions)):
        q, dq, ddq = sample_into(traj, t)
        np.testing.assert_array_equal(q, q_end)
        np.testing.assert_array_equal(dq, 0.0)
        np.testing.assert_array_equal(ddq, 0.0)
    # A single point at t = 0 is held, as by sample().
    single = PiecewiseQuintic([points[0]])
    for t in (0.0, 1.0):
        np.testing.assert_array_equal(sample_into(single, t)[0], points[0].positions)


# --------------------------------------------------------------------------- bad inputs

def _pt(t, q=(0.0, 0.0), dq=(0.0, 0.0), ddq=(0.0, 0.0)):
    return TrajectoryPoint(t, np.array(q, float), np.array(dq, float), np.array(ddq, float))


@pytest.mark.parametrize("points, kwargs, expected", [
    # Times.
    pytest.param([_pt(0.0), _pt(1.0), _pt(1.0)], {},
                 "point 2: time_from_start (=1.0) must be after", id="repeated-time"),
    pytest.param([_pt(0.0), _pt(2.0), _pt(1.0)], {},
                 "point 2: time_from_start (=1.0) must be after", id="decreasing-time"),
    pytest.param([_pt(-0.5), _pt(1.0)], {}, "point 0: time_from_start (=-0.5)", id="negative-time"),
    pytest.param([_pt(0.0), _pt(math.nan)], {}, "point 1: time_from_start (=nan)", id="nan-time"),
    pytest.param([_pt(0.0), _pt(math.inf)], {}, "point 1: time_from_start (=inf)", id="inf-time"),
    # Non-finite values.
    pytest.param([_pt(0.0), _pt(1.0, q=(0.0, math.nan))], {}, "point 1: positions must be finite",
                 id="nan-position"),
    pytest.param([_pt(0.0, dq=(math.inf, 0.0)), _pt(1.0)], {}, "point 0: velocities must be finite",
                 id="inf-velocity"),
    pytest.param([_pt(0.0), _pt(1.0, ddq=(0.0, -math.inf))], {},
                 "point 1: accelerations must be finite", id="inf-acceleration"),
    # Sizes.
    pytest.param([_pt(0.0), _pt(1.0, q=(0.0, 0.0, 0.0))], {}, "point 1: positions has 3 entries",
                 id="positions-size"),
    pytest.param([_pt(0.0), _pt(1.0, dq=(0.0,))], {}, "point 1: velocities has 1 entries",
                 id="velocities-size"),
    pytest.param([_pt(0.0, ddq=(0.0, 0.0, 0.0))], {}, "point 0: accelerations has 3 entries",
                 id="accelerations-size"),
    # The start position.
    pytest.param([_pt(0.5)], {}, "a start position is needed", id="no-start"),
    pytest.param([_pt(0.5)], {"start": [0.0]}, "start must be 2 finite numbers", id="start-size"),
    pytest.param([_pt(0.5)], {"start": [0.0, math.nan]}, "start must be 2 finite numbers",
                 id="start-nan"),
    # Nothing at all.
    pytest.param([], {}, "at least one point", id="empty"),
])
def test_bad_trajectories(points, kwargs, expected):
    with pytest.raises(ModelError) as info:
        PiecewiseQuintic(points, **kwargs)
    assert expected in str(info.value)


@pytest.mark.parametrize("q0, qf, t_f, expected", [
    pytest.param([0.0], [1.0], 0.0, "duration (=0.0)", id="zero-duration"),
    pytest.param([0.0], [1.0], -1.0, "duration (=-1.0)", id="negative-duration"),
    pytest.param([0.0], [1.0], math.nan, "duration (=nan)", id="nan-duration"),
    pytest.param([0.0, 0.0], [1.0], 1.0, "positions has 1 entries", id="size-mismatch"),
    pytest.param([0.0], [math.nan], 1.0, "positions must be finite", id="nan-target"),
])
def test_bad_quintic(q0, qf, t_f, expected):
    with pytest.raises(ModelError) as info:
        quintic(q0, qf, t_f)
    assert expected in str(info.value)
