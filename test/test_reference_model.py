"""Tests of the independent reference model (``test/reference_model.py``).

The reference is what the synthesis, our Newton–Euler and the Pinocchio model
are checked against, so it is checked here on its own: against closed forms
derived by hand for single Table III modules (Giusti & Althoff 2015), against
its own Lagrangian by finite differences, against a Pinocchio model it builds
from the raw module geometry, and for the axis special cases that
``random_chain`` claims to produce.
"""

from __future__ import annotations

import numpy as np
import pytest

from modrobot_ros.assembly import Assembly
from modrobot_ros.errors import ModelError
from modrobot_ros.records import JointParams, JointType, ModuleRecord, PartParams
from random_modules import (CONNECTION_KINDS, MIN_AXIS_ANGLE, MIN_AXIS_DISTANCE,
                            random_chain, random_module, random_multi_output_module,
                            random_state, random_tree)
from reference_model import ReferenceArm, inertia_about_com, rot_x

pin = pytest.importorskip("pinocchio")

EPS = np.finfo(float).eps
G = 9.81

#: Closed forms: each side is a handful of float64 operations on O(0.1–1)
#: numbers, with cos(π/2) ≈ 6e-17 entering through Rx(−π/2); 100 eps covers it.
CLOSED_FORM_TOL = 100 * EPS
#: Forward kinematics: up to 12 modules × 11 elementary factors, each adding
#: ~eps relative error, on positions of at most a few metres: ≈ 130·3·eps ≈ 1e-13.
FK_TOL = 1e-12
#: Reference vs Pinocchio, relative to the largest entry (at least 1): both are
#: O(N²)/O(N) sums of float64 products, observed to agree to ~1e-13 on 12
#: modules; 1e-9 is the bar these tests set for the model under test too.
PIN_RTOL = 1e-9
#: Finite differences with step H: central-difference truncation (H²/6·|f'''|
#: ≈ 2e-11 for the O(1–100) derivatives here) plus round-off (eps·|f|/H ≈
#: 2e-11·|f|) stay far below 1e-6 relative.
H = 1e-5
FD_RTOL = 1e-6

# --------------------------------------------------------------------------- Table III

# Giusti & Althoff 2015, Table III: modules a (elbow), b (roll), c (prismatic).
# Inertias are about the connector-frame origin (solid cylinders about their
# ends; see the notes), diagonal, kg·m²; FJ = 3 for all.
_CYLINDER = 1e-3 * np.diag([2.0, 2.0, 0.65])
_TABLE_III = {
    "a": dict(joint=JointParams(JointType.REVOLUTE, delta=np.pi, friction=3.0),
              proximal=PartParams(alpha=-np.pi / 2, p=-0.1, mass=0.5, com=[0, 0, 0.05],
                                  inertia=_CYLINDER),
              distal=PartParams(alpha=-np.pi / 2, n=0.1, mass=0.5, com=[0, 0, -0.05],
                                inertia=_CYLINDER)),
    "b": dict(joint=JointParams(JointType.REVOLUTE, friction=3.0),
              proximal=PartParams(p=-0.1, mass=0.5, com=[0, 0, 0.05], inertia=_CYLINDER),
              distal=PartParams(p=-0.1, mass=0.5, com=[0, 0, -0.05], inertia=_CYLINDER)),
    "c": dict(joint=JointParams(JointType.PRISMATIC, friction=3.0, position_min=-0.1,
                                position_max=0.2),
              proximal=PartParams(p=-0.1, mass=0.5, com=[0, 0, 0.05], inertia=_CYLINDER),
              distal=PartParams(p=-0.05, mass=0.25, com=[0, 0, -0.025],
                                inertia=1e-3 * np.diag([0.36, 0.36, 0.31]))),
}


def table_iii_chain(names: str, **kwargs) -> Assembly:
    """A chain of Table III modules, e.g. ``"babac"``, with uids 1, 2, …"""
    modules = [ModuleRecord(uid=i + 1, type_name=name, **_TABLE_III[name])
               for i, name in enumerate(names)]
    return Assembly.chain(modules, **kwargs)


def rot_y(angle: float) -> np.ndarray:
    """Homogeneous rotation about y (only needed for mounting in these tests)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1.0]])


Q_GRID = np.linspace(-np.pi, np.pi, 13)


# Module a alone is a pendulum. From the notes' geometry with Table III values:
#   in2pj = Tz(0.1) Rx(−π/2),  J = Rz(π + q),  joint2out = Rx(−π/2) Tz(0.1).
# The joint axis is R_pj e_z = Rx(−π/2) e_z = +y_in through PJ = (0, 0, 0.1).
# The moving body is the distal part alone (m = 0.5 kg, com (0, 0, −0.05) in
# out), so com − PJ = R_pj Rz(π + q) Rx(−π/2) (0, 0, 0.1 − 0.05)
#                   = 0.05 Rx(−π/2) (sin q, −cos q, 0) = l (sin q, 0, cos q),
# l = 0.05 m: a rod standing up at q = 0 and turning positively about +y_in.
#   upright (world = in, g₀ = −9.81 e_z): V = m G (0.1 + l cos q),
#       g(q) = dV/dq = −m G l sin q;
#   laid horizontally, world2base = Ry(π/2) (z_in → +x_world, y_in = y_world):
#       com − PJ = l (cos q, 0, −sin q) in the world, V = −m G l sin q + const,
#       g(q) = −m G l cos q (largest at q = 0, where the rod is horizontal).
# M is the inertia about the axis: the axis is ∥ y_out and passes 0.05 m from
# the com, as does the out origin, so M = I_O,yy = 2e-3 kg·m² (Steiner twice:
# 2e-3 − m 0.05² + m l²). One revolute DoF with constant M: c = 0.
@pytest.mark.parametrize("world2base, g_closed_form", [
    pytest.param(np.eye(4), lambda q: -0.5 * G * 0.05 * np.sin(q), id="upright"),
    pytest.param(rot_y(np.pi / 2), lambda q: -0.5 * G * 0.05 * np.cos(q), id="horizontal"),
])
def test_table_iii_module_a_is_a_pendulum(world2base, g_closed_form):
    arm = ReferenceArm(table_iii_chain("a", world2base=world2base))
    for q in Q_GRID:
        M, c, g = arm.dynamics_terms([q], [1.7])
        np.testing.assert_allclose(g, [g_closed_form(q)], rtol=0, atol=CLOSED_FORM_TOL)
        np.testing.assert_allclose(M, [[2e-3]], rtol=0, atol=CLOSED_FORM_TOL)
        np.testing.assert_allclose(c, [0.0], rtol=0, atol=CLOSED_FORM_TOL)
        tau = arm.inverse_dynamics([q], [1.7], [-0.4])
        np.testing.assert_allclose(tau, [2e-3 * -0.4 + g_closed_form(q) + 3.0 * 1.7],
                                   rtol=0, atol=CLOSED_FORM_TOL)


# Module b is a roll joint: axis z_in through PJ = (0, 0, 0.1), moving body the
# distal part with com = out + (0, 0, −0.05) = PJ + 0.05 z_in, on the axis. Laid
# horizontally (world2base = Ry(π/2)) the axis is horizontal, but the com does
# not move with q, so g(q) ≡ 0; it is not a pendulum. M = I_C,zz = 0.65e-3
# kg·m² (a shift along z leaves the zz entry unchanged).
def test_table_iii_module_b_laid_horizontally_has_no_gravity_torque():
    arm = ReferenceArm(table_iii_chain("b", world2base=rot_y(np.pi / 2)))
    for q in Q_GRID:
        M, c, g = arm.dynamics_terms([q], [2.0])
        np.testing.assert_allclose(g, [0.0], rtol=0, atol=CLOSED_FORM_TOL)
        np.testing.assert_allclose(M, [[0.65e-3]], rtol=0, atol=CLOSED_FORM_TOL)
        np.testing.assert_allclose(c, [0.0], rtol=0, atol=CLOSED_FORM_TOL)


# Module c: in2pj = Tz(0.1), J = Tz(q), joint2out = Tz(0.05); only the distal
# part (0.25 kg) moves, along z_in. With the base tilted by θ about x, the
# height of the com is (0.125 + q) cos θ + const, so g = 0.25 G cos θ and
# M = 0.25 kg. Two c modules on one vertical line: joint 1 carries the distal
# part of c₁ and the whole of c₂ (0.25 + 0.5 + 0.25 = 1 kg), joint 2 carries
# 0.25 kg; M = [[1, 0.25], [0.25, 0.25]] (M_12 = m_2 z₁·z₂).
@pytest.mark.parametrize("names, theta, g_expected, M_expected", [
    pytest.param("c", 0.0, [0.25 * G], [[0.25]], id="c-vertical"),
    pytest.param("c", np.pi, [-0.25 * G], [[0.25]], id="c-ceiling"),
    pytest.param("c", 0.3, [0.25 * G * np.cos(0.3)], [[0.25]], id="c-tilted-0.3"),
    pytest.param("c", np.pi / 2, [0.0], [[0.25]], id="c-horizontal"),
    pytest.param("cc", 0.0, [1.0 * G, 0.25 * G], [[1.0, 0.25], [0.25, 0.25]], id="cc-vertical"),
])
def test_table_iii_prismatic_gravity_is_moving_mass_times_g(names, theta, g_expected,
                                                            M_expected):
    arm = ReferenceArm(table_iii_chain(names, world2base=rot_x(theta)))
    for q in np.linspace(-0.1, 0.2, 4):
        qs = np.full(len(names), q)
        M, c, g = arm.dynamics_terms(qs, np.full(len(names), 0.3))
        np.testing.assert_allclose(g, g_expected, rtol=0, atol=CLOSED_FORM_TOL * G)
        np.testing.assert_allclose(M, M_expected, rtol=0, atol=CLOSED_FORM_TOL)
        np.testing.assert_allclose(c, 0.0, rtol=0, atol=CLOSED_FORM_TOL)


# [b-a-b-a-c] at q = 0 is straight: b and a are 0.2 m long (joint at 0.1 m,
# output 0.1 m further), c is 0.15 m (0.1 + 0.05), and module a at q = 0 turns
# the connector frame by Rx(−π/2) Rz(π) Rx(−π/2) = Rz(π), so the two a's cancel:
# flange = Tz(4·0.2 + 0.15) = Tz(0.95).
def test_paper_arm_babac_is_straight_at_zero():
    arm = ReferenceArm(table_iii_chain("babac"))
    expected = np.eye(4)
    expected[2, 3] = 0.95
    np.testing.assert_allclose(arm.flange(np.zeros(5)), expected, rtol=0, atol=CLOSED_FORM_TOL)
    heights = [t[2, 3] for t in arm.module_input_frames(np.zeros(5))]
    np.testing.assert_allclose(heights, [0.0, 0.2, 0.4, 0.6, 0.8], rtol=0, atol=CLOSED_FORM_TOL)


# --------------------------------------------------------------------------- random chains

# Seeds are in the ids, so that a failure replays with np.random.default_rng(seed).
RANDOM_CASES = [pytest.param(n, seed, id=f"n{n}-seed{seed}")
                for n, seed in [(1, 11), (2, 12), (3, 13), (4, 14), (5, 15), (7, 17), (12, 112)]]


def _chain(n: int, seed: int) -> tuple[ReferenceArm, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    assembly = random_chain(rng, n)
    return ReferenceArm(assembly), random_state(rng, assembly)


def _scale(*arrays: np.ndarray) -> float:
    return max(1.0, *(float(np.max(np.abs(a))) for a in arrays))


@pytest.mark.parametrize("n, seed", RANDOM_CASES)
def test_mass_matrix_symmetric_positive_definite(n, seed):
    arm, (q, _, _) = _chain(n, seed)
    M = arm.mass_matrix(q)
    # Each term m Jᵀ J and Jᵀ I J is symmetric up to one rounding per entry.
    np.testing.assert_allclose(M, M.T, rtol=0, atol=10 * n * EPS * np.max(np.abs(M)))
    assert np.min(np.linalg.eigvalsh(0.5 * (M + M.T))) > 0.0


def _coriolis_by_lagrangian_differences(
        arm: ReferenceArm, q: np.ndarray,
        dq: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """c = Ṁ dq − ½ ∂(dqᵀ M dq)/∂q, both by central differences of M(q).

    :return: ``(c, Ṁ dq, ∂(dqᵀ M dq)/∂q)``.
    """
    m_dot_dq = (arm.mass_matrix(q + H * dq) - arm.mass_matrix(q - H * dq)) @ dq / (2 * H)
    grad = np.zeros(arm.n)
    for i in range(arm.n):
        e = np.zeros(arm.n)
        e[i] = H
        grad[i] = (dq @ arm.mass_matrix(q + e) @ dq - dq @ arm.mass_matrix(q - e) @ dq) / (2 * H)
    return m_dot_dq - 0.5 * grad, m_dot_dq, grad


def _assert_coriolis_matches_lagrangian_differences(arm: ReferenceArm, q: np.ndarray,
                                                    dq: np.ndarray) -> np.ndarray:
    """Assert ``arm.coriolis(q, dq)`` equals its Lagrangian finite differences; return it."""
    c = arm.coriolis(q, dq)
    c_fd, m_dot_dq, grad = _coriolis_by_lagrangian_differences(arm, q, dq)
    # Every term is a derivative of the kinetic energy T by q (per rad or m),
    # so 2T bounds the scale even where c itself vanishes (e.g. R-P-P with
    # the prismatic axes parallel to the first one).
    scale = max(np.max(np.abs(m_dot_dq)), np.max(np.abs(grad)), dq @ arm.mass_matrix(q) @ dq)
    np.testing.assert_allclose(c, c_fd, rtol=0, atol=FD_RTOL * scale)
    return c


@pytest.mark.parametrize("n, seed", RANDOM_CASES[:-1])
def test_coriolis_matches_lagrangian_finite_differences(n, seed):
    arm, (q, dq, _) = _chain(n, seed)
    c = _assert_coriolis_matches_lagrangian_differences(arm, q, dq)
    # c is quadratic in dq: c(q, 0) = 0 and c(q, 2 dq) = 4 c(q, dq).
    np.testing.assert_allclose(arm.coriolis(q, 0 * dq), 0.0, rtol=0, atol=0)
    np.testing.assert_allclose(arm.coriolis(q, 2 * dq), 4 * c, rtol=0,
                               atol=100 * n * EPS * _scale(c))


@pytest.mark.parametrize("n, seed", RANDOM_CASES)
def test_gravity_is_gradient_of_potential_energy(n, seed):
    arm, (q, _, _) = _chain(n, seed)
    g = arm.gravity(q)
    g_fd = np.array([(arm.potential_energy(q + H * e) - arm.potential_energy(q - H * e)) / (2 * H)
                     for e in np.eye(n)])
    np.testing.assert_allclose(g, g_fd, rtol=0, atol=FD_RTOL * _scale(g))


def _skew_part(m: np.ndarray) -> np.ndarray:
    return np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]]) / 2


@pytest.mark.parametrize("n, seed", RANDOM_CASES)
def test_jacobians_match_finite_differences_of_poses(n, seed):
    arm, (q, _, _) = _chain(n, seed)
    J = arm.jacobian(q)
    com_jacobians = arm.com_jacobians(q)
    for i in range(n):
        e = np.zeros(n)
        e[i] = H
        plus, minus = arm.flange(q + e), arm.flange(q - e)
        v = (plus[:3, 3] - minus[:3, 3]) / (2 * H)
        # ω̂ = Ṙ Rᵀ; its skew part removes the O(H²) symmetric error.
        w = _skew_part((plus[:3, :3] - minus[:3, :3]) / (2 * H) @ arm.flange(q)[:3, :3].T)
        np.testing.assert_allclose(J[:, i], np.concatenate([v, w]), rtol=0,
                                   atol=FD_RTOL * _scale(J))
        bodies_plus, bodies_minus = arm.bodies(q + e), arm.bodies(q - e)
        for (jv, _), b_plus, b_minus in zip(com_jacobians, bodies_plus, bodies_minus):
            np.testing.assert_allclose(jv[:, i], (b_plus.com - b_minus.com) / (2 * H),
                                       rtol=0, atol=FD_RTOL * _scale(jv))


# Reference vs a Pinocchio model built from the same raw geometry. Structured
# cases first (the paper's arm), then seeded random chains of 1 to 12 modules.
PIN_CASES = [pytest.param("babac", 0, id="table-iii-babac"),
             pytest.param("cbacb", 1, id="table-iii-cbacb-tilted")]
PIN_CASES += [pytest.param(n, 1000 + n, id=f"n{n}-seed{1000 + n}") for n in range(1, 13)]


@pytest.mark.parametrize("case, seed", PIN_CASES)
def test_matches_pinocchio_built_from_raw_geometry(case, seed):
    rng = np.random.default_rng(seed)
    if isinstance(case, str):
        assembly = table_iii_chain(case, world2base=rot_x(0.7) if seed else None,
                                   gravity=[0.0, 0.0, -G])
    else:
        assembly = random_chain(rng, case)
    arm = ReferenceArm(assembly)
    n = arm.n
    model = arm.pinocchio_model()
    assert (model.nq, model.nv) == (n, n)
    np.testing.assert_allclose(np.asarray(model.gravity.linear), assembly.gravity, rtol=0, atol=0)
    flange_id = model.getFrameId("flange")
    for _ in range(3):
        q, dq, ddq = random_state(rng, assembly)
        data = model.createData()  # fresh workspace for every state
        M_pin = pin.crba(model, data, q)
        M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T  # crba fills the upper triangle
        M, c, g = arm.dynamics_terms(q, dq)
        np.testing.assert_allclose(M, M_pin, rtol=0, atol=PIN_RTOL * _scale(M_pin))
        g_pin = pin.computeGeneralizedGravity(model, model.createData(), q)
        np.testing.assert_allclose(g, g_pin, rtol=0, atol=PIN_RTOL * _scale(g_pin))
        nle = pin.nonLinearEffects(model, model.createData(), q, dq)
        np.testing.assert_allclose(c + g, nle, rtol=0, atol=PIN_RTOL * _scale(nle))
        tau_pin = arm.pinocchio_inverse_dynamics(q, dq, ddq)
        tau = arm.inverse_dynamics(q, dq, ddq)
        np.testing.assert_allclose(tau, tau_pin, rtol=0, atol=PIN_RTOL * _scale(tau_pin))
        data = model.createData()
        pin.framesForwardKinematics(model, data, q)
        for k, world2joint in enumerate(arm.joint_frames(q)):
            np.testing.assert_allclose(world2joint, data.oMi[k + 1].homogeneous,
                                       rtol=0, atol=FK_TOL)
        np.testing.assert_allclose(arm.flange(q), data.oMf[flange_id].homogeneous,
                                   rtol=0, atol=FK_TOL)
        J_pin = pin.computeFrameJacobian(model, model.createData(), q, flange_id,
                                         pin.LOCAL_WORLD_ALIGNED).reshape(6, n)
        np.testing.assert_allclose(arm.jacobian(q), J_pin, rtol=0, atol=FK_TOL * _scale(J_pin))


@pytest.mark.parametrize("seed", [pytest.param(s, id=f"seed{s}") for s in (31, 32, 33)])
def test_part_inertia_conversion_agrees_with_pinocchio(seed):
    """Steiner to the centre of mass, checked by Pinocchio's spatial inertia.

    ``pin.Inertia(m, c, I_C).matrix()`` is the 6×6 inertia about the frame
    origin; its angular block must give back the stored tensor about the origin.
    """
    rng = np.random.default_rng(seed)
    for module in random_chain(rng, 4).modules:
        for part in (module.proximal, module.distal):
            spatial = pin.Inertia(part.mass, np.array(part.com),
                                  inertia_about_com(part.mass, part.com, part.inertia))
            np.testing.assert_allclose(spatial.matrix()[3:, 3:], part.inertia, rtol=0,
                                       atol=10 * EPS * np.max(np.abs(part.inertia)))


# --------------------------------------------------------------------------- axis cases

def _axis_angle_and_distance(o0, z0, o1, z1) -> tuple[float, float]:
    """cos of the angle between two lines and their distance (parallel-safe)."""
    normal = np.cross(z0, z1)
    offset = o1 - o0
    if np.linalg.norm(normal) > 1e-6:
        return float(z0 @ z1), float(abs(offset @ normal) / np.linalg.norm(normal))
    return float(z0 @ z1), float(np.linalg.norm(np.cross(offset, z0)))


# One chain per (kind, seed), all of its connections of that kind, with a
# random base pose, gravity and joint types, checked at random q: the relation
# of consecutive axes must not depend on q, δj or the mounting.
AXIS_CASES = [pytest.param(kind, seed, id=f"{kind}-seed{seed}")
              for kind in CONNECTION_KINDS for seed in (1, 2, 3)]


@pytest.mark.parametrize("kind, seed", AXIS_CASES)
def test_random_chain_axis_special_cases(kind, seed):
    rng = np.random.default_rng(seed)
    assembly = random_chain(rng, 5, connections=kind)
    arm = ReferenceArm(assembly)
    for _ in range(3):
        q, _, _ = random_state(rng, assembly)
        frames = arm.joint_frames(q)
        for k in range(1, arm.n):
            cos_angle, distance = _axis_angle_and_distance(
                frames[k - 1][:3, 3], frames[k - 1][:3, 2], frames[k][:3, 3], frames[k][:3, 2])
            where = f"connection {k} at q={q.tolist()}"
            if kind in ("parallel", "antiparallel", "coincident"):
                # A unit vector after ~50 products: |cos| = 1 to a few tens of eps.
                assert abs(abs(cos_angle) - 1.0) < 100 * EPS, where
            if kind == "parallel":
                assert cos_angle > 0 and distance > MIN_AXIS_DISTANCE * (1 - 1e-9), where
            if kind == "antiparallel":
                assert cos_angle < 0 and distance > MIN_AXIS_DISTANCE * (1 - 1e-9), where
            if kind in ("coincident", "intersecting"):
                assert distance < FK_TOL, where
            if kind in ("generic", "intersecting"):
                assert abs(cos_angle) < np.cos(MIN_AXIS_ANGLE) + 1e-9, where
            if kind == "generic":
                assert distance > MIN_AXIS_DISTANCE * (1 - 1e-9), where


def test_random_chain_covers_the_hard_parameters():
    """The generator really mixes types, large twists, offsets and all axis cases."""
    rng = np.random.default_rng(7)
    chains = [random_chain(rng, 6) for _ in range(10)]
    modules = [m for a in chains for m in a.modules]
    types = {m.joint.joint_type for m in modules}
    assert types == {JointType.REVOLUTE, JointType.PRISMATIC}
    parts = [p for m in modules for p in (m.proximal, m.distal)]
    assert sum(abs(p.alpha) > np.pi / 2 for p in parts) > len(parts) // 4
    assert all(m.joint.delta != 0.0 for m in modules)
    assert sum(p.delta != 0.0 for p in parts) > len(parts) // 2
    for a in chains:
        assert abs(np.linalg.norm(a.gravity) - G) < 10 * EPS * G
        assert not np.allclose(a.world2base, np.eye(4))


def test_random_chain_options():
    rng = np.random.default_rng(3)
    chain = random_chain(rng, 3, joint_types=JointType.PRISMATIC, random_mount=False)
    assert all(m.joint.joint_type is JointType.PRISMATIC for m in chain.modules)
    np.testing.assert_array_equal(chain.world2base, np.eye(4))
    np.testing.assert_array_equal(chain.gravity, [0.0, 0.0, -G])
    assert len(random_chain(rng, 1, connections=[])) == 1
    with pytest.raises(ValueError):
        random_chain(rng, 3, connections=["parallel"])
    with pytest.raises(ValueError):
        random_chain(rng, 3, connections="sideways")
    # The original signature still works for the other test files.
    module = random_module(rng, uid=5, joint_type=JointType.REVOLUTE)
    assert module.uid == 5 and module.joint.joint_type is JointType.REVOLUTE


# --------------------------------------------------------------------------- energy

def _rk4_step(arm: ReferenceArm, q: np.ndarray, dq: np.ndarray,
              dt: float) -> tuple[np.ndarray, np.ndarray]:
    def f(q, dq):
        M, c, g = arm.dynamics_terms(q, dq)
        return dq, np.linalg.solve(M, -c - g)

    k1 = f(q, dq)
    k2 = f(q + dt / 2 * k1[0], dq + dt / 2 * k1[1])
    k3 = f(q + dt / 2 * k2[0], dq + dt / 2 * k2[1])
    k4 = f(q + dt * k3[0], dq + dt * k3[1])
    return (q + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]),
            dq + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1]))


# Energy is conserved iff dqᵀ (c − ½ Ṁ dq) = 0 and g = ∂V/∂q, so this catches
# errors in the J̇ terms (a wrong sign of ż, a missing lever-arm derivative
# drift by 1e-4 to 5e-2 of the kinetic energy here) but not in ω × Iω, which
# does no work; the finite-difference and Pinocchio tests cover that term.
# Cases with a revolute joint, since all-prismatic chains have c = 0.
@pytest.mark.parametrize("names, seed", [pytest.param("babac", 0, id="table-iii-babac"),
                                         pytest.param(None, 22, id="n3-seed22"),
                                         pytest.param(None, 24, id="n3-seed24")])
def test_energy_is_conserved_without_friction(names, seed):
    """Integrate M ddq + c + g = 0 briefly; ½ dqᵀ M dq + V must stay constant."""
    rng = np.random.default_rng(seed)
    assembly = table_iii_chain(names) if names else random_chain(rng, 3)
    arm = ReferenceArm(assembly)
    q, dq, _ = random_state(rng, assembly)
    dq = 0.5 * dq
    energy0 = arm.kinetic_energy(q, dq) + arm.potential_energy(q)
    kinetic_max = 0.0
    dt = 2e-4
    for _ in range(500):  # 0.1 s
        q, dq = _rk4_step(arm, q, dq, dt)
        kinetic_max = max(kinetic_max, arm.kinetic_energy(q, dq))
    drift = abs(arm.kinetic_energy(q, dq) + arm.potential_energy(q) - energy0)
    # RK4's global error is O(dt⁴); the drift measured on these cases is
    # < 3e-14 of the largest kinetic energy, so 1e-9 leaves a wide margin.
    assert kinetic_max > 0.0
    assert drift < 1e-9 * kinetic_max


# --------------------------------------------------------------------------- errors

def test_rejects_bad_states():
    rng = np.random.default_rng(4)
    modules = [random_module(rng) for _ in range(3)]
    arm = ReferenceArm(Assembly.chain(modules))
    with pytest.raises(ModelError):
        arm.mass_matrix([0.0, 0.0])
    with pytest.raises(ModelError):
        arm.inverse_dynamics([0.0] * 3, [0.0] * 3, [np.nan] * 3)


# --------------------------------------------------------------------------- trees

# Trees of modules with several output connectors (docs/trees.md): the same
# first-principles checks as for chains, on seeded random trees of 1 to 15
# modules and on a hand-derived two-branch case.
TREE_CASES = [pytest.param(n, seed, id=f"tree-n{n}-seed{seed}")
              for n, seed in [(2, 41), (3, 42), (5, 43), (7, 44), (9, 45), (12, 46), (15, 47)]]


def _tree(n: int, seed: int) -> tuple[ReferenceArm, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    assembly = random_tree(rng, n)
    return ReferenceArm(assembly), random_state(rng, assembly)


def _two_branch_table_iii(connector_1: str, connector_0: str = "") -> Assembly:
    """A root module b whose distal part has a second output, rotated Rx(π/2), 0.1 m out."""
    b = _TABLE_III["b"]
    side = PartParams(alpha=np.pi / 2, n=0.1, p=-0.1, mass=0.5, com=[0, 0, -0.05],
                      inertia=_CYLINDER)
    root = ModuleRecord(uid=100, type_name="t", proximal=b["proximal"], joint=b["joint"],
                        distal=b["distal"], extra_outputs=(side,))
    modules, parents, connectors = [root], [-1], [0]
    for c, names in ((0, connector_0), (1, connector_1)):
        for j, name in enumerate(names):
            modules.append(ModuleRecord(uid=len(modules) + 1, type_name=name, **_TABLE_III[name]))
            parents.append(0 if j == 0 else len(modules) - 2)
            connectors.append(c if j == 0 else 0)
    return Assembly.tree(modules, parents, connectors)


# Root b with a second output, module a on it, connector 0 free. Connector 1 =
# PJ · Tz(0.1) Rx(π/2) Tz(0.1) with PJ = (0, 0, 0.1): at q = 0 it sits at
# (0, -0.1, 0.2) with z_out = Rx(π/2) e_z = -y; a joint turn q0 of the root
# (about the vertical z_in) rotates it by Rz(q0). Module a's PJ frame is
# in · Tz(0.1) Rx(-π/2), whose rotation Rx(π/2) Rx(-π/2) = 1 makes a's axis
# vertical as well (the Table III pendulum with its axis +y_in = Rx(π/2) e_y = +z):
# gravity does no work on either joint, g ≡ 0 for every q. The root is not a leaf
# (a hangs on it), and its body holds both distal parts (0.5 + 0.5 kg) plus a's
# proximal part (0.5 kg), though connector 0 is free.
def test_two_branch_table_iii_by_hand():
    arm = ReferenceArm(_two_branch_table_iii("a"))
    assert arm.leaves == (1,)
    expected_in = np.eye(4)
    expected_in[:3, :3] = rot_x(np.pi / 2)[:3, :3]
    expected_in[:3, 3] = [0.0, -0.1, 0.2]
    for q0 in Q_GRID[::3]:
        for q1 in Q_GRID[::4]:
            q = np.array([q0, q1])
            world2in = rot_z(q0) @ expected_in
            np.testing.assert_allclose(arm.module_input_frames(q)[1], world2in, rtol=0,
                                       atol=CLOSED_FORM_TOL)
            np.testing.assert_allclose(arm.gravity(q), [0.0, 0.0], rtol=0,
                                       atol=CLOSED_FORM_TOL * G)
    assert arm.bodies(np.zeros(2))[0].mass == 1.5


def rot_z(angle: float) -> np.ndarray:
    """Homogeneous rotation about z (only needed for the tree closed forms)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


@pytest.mark.parametrize("n, seed", TREE_CASES)
def test_tree_mass_matrix_symmetric_positive_definite(n, seed):
    arm, (q, _, _) = _tree(n, seed)
    M = arm.mass_matrix(q)
    np.testing.assert_allclose(M, M.T, rtol=0, atol=10 * n * EPS * np.max(np.abs(M)))
    assert np.min(np.linalg.eigvalsh(0.5 * (M + M.T))) > 0.0
    # Joints on different branches couple only through common ancestors' motion:
    # M[i, j] = 0 when neither is an ancestor of the other (no body moves with both).
    for i in range(n):
        for j in range(n):
            if not (arm.ancestors[i, j] or arm.ancestors[j, i]):
                assert M[i, j] == 0.0


@pytest.mark.parametrize("n, seed", TREE_CASES)
def test_tree_coriolis_matches_lagrangian_finite_differences(n, seed):
    arm, (q, dq, _) = _tree(n, seed)
    _assert_coriolis_matches_lagrangian_differences(arm, q, dq)


@pytest.mark.parametrize("n, seed", TREE_CASES)
def test_tree_gravity_is_gradient_of_potential_energy(n, seed):
    arm, (q, _, _) = _tree(n, seed)
    g = arm.gravity(q)
    g_fd = np.array([(arm.potential_energy(q + H * e) - arm.potential_energy(q - H * e)) / (2 * H)
                     for e in np.eye(n)])
    np.testing.assert_allclose(g, g_fd, rtol=0, atol=FD_RTOL * _scale(g))


@pytest.mark.parametrize("n, seed", TREE_CASES)
def test_tree_jacobians_match_finite_differences_of_poses(n, seed):
    arm, (q, _, _) = _tree(n, seed)
    com_jacobians = arm.com_jacobians(q)
    for leaf in arm.leaves:
        J = arm.jacobian(q, leaf)
        for i in range(n):
            e = np.zeros(n)
            e[i] = H
            plus, minus = arm.flange(q + e, leaf), arm.flange(q - e, leaf)
            v = (plus[:3, 3] - minus[:3, 3]) / (2 * H)
            w = _skew_part((plus[:3, :3] - minus[:3, :3]) / (2 * H) @ arm.flange(q, leaf)[:3, :3].T)
            np.testing.assert_allclose(J[:, i], np.concatenate([v, w]), rtol=0,
                                       atol=FD_RTOL * _scale(J))
    for i in range(n):
        e = np.zeros(n)
        e[i] = H
        for (jv, _), b_plus, b_minus in zip(com_jacobians, arm.bodies(q + e), arm.bodies(q - e)):
            np.testing.assert_allclose(jv[:, i], (b_plus.com - b_minus.com) / (2 * H),
                                       rtol=0, atol=FD_RTOL * _scale(jv))


TREE_PIN_CASES = [pytest.param(n, 2000 + n, id=f"tree-n{n}-seed{2000 + n}") for n in range(1, 16)]


@pytest.mark.parametrize("n, seed", TREE_PIN_CASES)
def test_tree_matches_pinocchio_built_from_raw_geometry(n, seed):
    """Pinocchio on the raw tree, with the joints in bus order (RNEA, ABA-free checks:
    CRBA needs depth-first order, so M is taken from RNEA columns here)."""
    rng = np.random.default_rng(seed)
    assembly = random_tree(rng, n)
    arm = ReferenceArm(assembly)
    model = arm.pinocchio_model()
    assert (model.nq, model.nv) == (n, n)
    assert list(model.parents)[1:] == [p + 1 for p in assembly.parents]
    for _ in range(2):
        q, dq, ddq = random_state(rng, assembly)
        g_pin = pin.computeGeneralizedGravity(model, model.createData(), q)
        M_pin = np.column_stack([pin.rnea(model, model.createData(), q, np.zeros(n), e) - g_pin
                                 for e in np.eye(n)])
        M, c, g = arm.dynamics_terms(q, dq)
        np.testing.assert_allclose(M, M_pin, rtol=0, atol=PIN_RTOL * _scale(M_pin))
        np.testing.assert_allclose(g, g_pin, rtol=0, atol=PIN_RTOL * _scale(g_pin))
        nle = pin.nonLinearEffects(model, model.createData(), q, dq)
        np.testing.assert_allclose(c + g, nle, rtol=0, atol=PIN_RTOL * _scale(nle))
        tau_pin = arm.pinocchio_inverse_dynamics(q, dq, ddq)
        np.testing.assert_allclose(arm.inverse_dynamics(q, dq, ddq), tau_pin, rtol=0,
                                   atol=PIN_RTOL * _scale(tau_pin))
        data = model.createData()
        pin.framesForwardKinematics(model, data, q)
        for k, world2joint in enumerate(arm.joint_frames(q)):
            np.testing.assert_allclose(world2joint, data.oMi[k + 1].homogeneous, rtol=0,
                                       atol=FK_TOL)
        for name, leaf, world2flange in zip(arm.flange_names(), arm.leaves, arm.flanges(q)):
            fid = model.getFrameId(name)
            np.testing.assert_allclose(world2flange, data.oMf[fid].homogeneous, rtol=0,
                                       atol=FK_TOL)
            J_pin = pin.computeFrameJacobian(model, model.createData(), q, fid,
                                             pin.LOCAL_WORLD_ALIGNED).reshape(6, n)
            np.testing.assert_allclose(arm.jacobian(q, leaf), J_pin, rtol=0,
                                       atol=FK_TOL * _scale(J_pin))


@pytest.mark.parametrize("kind, seed", AXIS_CASES)
def test_random_tree_axis_special_cases(kind, seed):
    """Every parent-child connection of a random tree has the requested axis relation."""
    rng = np.random.default_rng(100 + seed)
    assembly = random_tree(rng, 8, connections=kind)
    arm = ReferenceArm(assembly)
    q, _, _ = random_state(rng, assembly)
    frames = arm.joint_frames(q)
    for k in range(1, arm.n):
        p = arm.parents[k]
        cos_angle, distance = _axis_angle_and_distance(
            frames[p][:3, 3], frames[p][:3, 2], frames[k][:3, 3], frames[k][:3, 2])
        where = f"connection {p}->{k}"
        if kind in ("parallel", "antiparallel", "coincident"):
            assert abs(abs(cos_angle) - 1.0) < 100 * EPS, where
        if kind in ("coincident", "intersecting"):
            assert distance < FK_TOL, where
        if kind in ("generic", "intersecting"):
            assert abs(cos_angle) < np.cos(MIN_AXIS_ANGLE) + 1e-9, where
        if kind in ("generic", "parallel", "antiparallel"):
            assert distance > MIN_AXIS_DISTANCE * (1 - 1e-9), where


def test_random_tree_options():
    rng = np.random.default_rng(8)
    tree = random_tree(rng, 6, max_outputs=1, random_mount=False)
    assert tree.is_chain  # one output per module leaves no choice
    np.testing.assert_array_equal(tree.world2base, np.eye(4))
    assert len(random_tree(rng, 1)) == 1
    assert random_multi_output_module(rng, 4).n_outputs == 4
    with pytest.raises(ValueError):
        random_tree(rng, 3, connections=["parallel"])
    with pytest.raises(ValueError):
        random_tree(rng, 0)


@pytest.mark.parametrize("seed", [51, 52])
def test_tree_energy_is_conserved_without_friction(seed):
    rng = np.random.default_rng(seed)
    assembly = random_tree(rng, 4)
    arm = ReferenceArm(assembly)
    q, dq, _ = random_state(rng, assembly)
    dq = 0.5 * dq
    energy0 = arm.kinetic_energy(q, dq) + arm.potential_energy(q)
    kinetic_max = 0.0
    for _ in range(300):
        q, dq = _rk4_step(arm, q, dq, 2e-4)
        kinetic_max = max(kinetic_max, arm.kinetic_energy(q, dq))
    drift = abs(arm.kinetic_energy(q, dq) + arm.potential_energy(q) - energy0)
    assert kinetic_max > 0.0
    assert drift < 1e-9 * kinetic_max
