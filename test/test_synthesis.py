"""The extended D-H synthesis and both dynamics implementations against the reference.

The reference (``reference_model.ReferenceArm``) composes each module's raw
transforms and rigid bodies and computes M, c, g by a Jacobian/Lagrangian
formulation: it shares no code with the D-H synthesis, the numpy NE_mod or
the Pinocchio model built from the synthesis. Agreement to 1e-9 on random
heterogeneous chains, with every axis case of eq. (3), is the check that the
corrections of giusti-althoff-notes.md are in place.

Tolerance: 1e-9 relative to max(1, |reference|). Products of ~30 4×4
transforms and O(N) recursions accumulate ~1e-14; 1e-9 leaves room for the
shared axis tolerance (AXIS_TOL = 1e-9) while catching any wrong term, which
shows up at 1e-3 or more.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

from modrobot_ros import newton_euler as ne
from modrobot_ros.assembly import Assembly
from modrobot_ros.errors import AssemblyError, ModelError
from modrobot_ros.library import load_assembly
from modrobot_ros.model import RobotModel
from modrobot_ros.synthesis import DHModel, synthesize
from modrobot_ros.urdf import to_urdf
from random_modules import (random_chain, random_module, random_multi_output_module,
                            random_state, random_tree)
from reference_model import ReferenceArm

TOL = 1e-9
PAPER = "config/assemblies/paper_babac.yaml"


def close(actual: np.ndarray, expected: np.ndarray, tol: float = TOL) -> bool:
    expected = np.asarray(expected)
    return float(np.max(np.abs(np.asarray(actual) - expected), initial=0.0)) <= tol * max(
        1.0, float(np.max(np.abs(expected), initial=0.0)))


def assert_joint_axes(ref: ReferenceArm, frames: list[np.ndarray], q: np.ndarray) -> None:
    """The joint of module k acts on z of D-H frame k+1, whose origin lies on the
    joint axis (through PJ_k, not necessarily at it)."""
    axes_o, axes_z = ref.joint_axes(q)
    for k in range(axes_z.shape[1]):
        z, o = frames[k + 1][:3, 2], frames[k + 1][:3, 3]
        assert close(z, axes_z[:, k]), f"joint axis {k}"
        offset = o - axes_o[:, k]
        assert close(offset - (offset @ z) * z, np.zeros(3)), f"axis line {k}"


def assert_dynamics_match(ref: ReferenceArm, dh: DHModel, robot: RobotModel, q: np.ndarray,
                          dq: np.ndarray, ddq: np.ndarray) -> None:
    """M, g, c and tau of the numpy NE_mod and of Pinocchio vs the reference, and
    id(fd(tau)) == tau with fd from Pinocchio's ABA and id from the reference."""
    m_ref, g_ref = ref.mass_matrix(q), ref.gravity(q)
    c_ref, tau_ref = ref.coriolis(q, dq), ref.inverse_dynamics(q, dq, ddq)
    assert close(ne.mass_matrix(dh, q), m_ref), "NE M"
    assert close(robot.mass_matrix(q), m_ref), "Pinocchio M"
    assert close(ne.gravity(dh, q), g_ref), "NE g"
    assert close(robot.gravity(q), g_ref), "Pinocchio g"
    assert close(ne.coriolis(dh, q, dq), c_ref), "NE c"
    assert close(robot.coriolis(q, dq), c_ref), "Pinocchio c"
    assert close(ne.rnea(dh, q, dq, ddq), tau_ref), "NE tau"
    assert close(robot.inverse_dynamics(q, dq, ddq), tau_ref), "Pinocchio tau"
    ddq_fd = robot.forward_dynamics(q, dq, tau_ref)
    assert close(ref.inverse_dynamics(q, dq, ddq_fd), tau_ref), "fd/id round trip"


def compare_all(assembly: Assembly, rng: np.random.Generator, states: int = 3) -> None:
    """FK, Jacobian, g, M, c, tau and forward dynamics of all three models vs the reference."""
    ref = ReferenceArm(assembly)
    dh = synthesize(assembly)
    robot = RobotModel(dh)
    for _ in range(states):
        q, dq, ddq = random_state(rng, assembly)
        # Kinematics: the flange and every module output frame / joint axis.
        assert close(dh.flange(q), ref.flange(q)), "D-H flange"
        assert close(robot.flange(q), ref.flange(q)), "Pinocchio flange"
        frames = dh.frames(q)
        assert_joint_axes(ref, frames, q)
        assert close(robot.jacobian(q), ref.jacobian(q)), "Jacobian"
        assert_dynamics_match(ref, dh, robot, q, dq, ddq)


def test_paper_arm_against_reference() -> None:
    compare_all(load_assembly(PAPER), np.random.default_rng(0), states=20)


@pytest.mark.parametrize("mount", ["floor", "ceiling", "wall"])
def test_paper_arm_mounts(mount: str) -> None:
    """Gravity direction and base pose are configurable (notes: 'Make both configurable')."""
    asm = load_assembly(PAPER)
    base = np.eye(4)
    if mount == "ceiling":
        base[:3, :3] = np.diag([1.0, -1.0, -1.0])
        base[2, 3] = 2.0
    elif mount == "wall":
        base[:3, :3] = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    mounted = Assembly.chain(asm.modules, world2base=base, gravity=asm.gravity)
    compare_all(mounted, np.random.default_rng(1), states=5)


# Hundreds of random heterogeneous chains, 1-12 modules, mixed joint types,
# δ offsets, |α| > π/2 and random axis cases per connection; seed in the id.
@pytest.mark.parametrize("seed", range(300))
def test_random_chains_against_reference(seed: int) -> None:
    rng = np.random.default_rng(seed)
    compare_all(random_chain(rng, int(rng.integers(1, 13))), rng, states=2)


# Each axis case of eq. (3) on every connection of a chain, both joint types.
@pytest.mark.parametrize("kind", ["generic", "intersecting", "parallel", "antiparallel",
                                  "coincident"])
@pytest.mark.parametrize("seed", range(8))
def test_axis_cases_against_reference(kind: str, seed: int) -> None:
    rng = np.random.default_rng(1000 + seed)
    compare_all(random_chain(rng, 6, connections=kind), rng, states=2)


@pytest.mark.parametrize("kind", ["parallel", "antiparallel", "coincident"])
def test_parallel_cases_give_zero_alpha_or_pi(kind: str) -> None:
    """Parallel axes: s_z = 0, so n = 0 and α ∈ {0, ±π} (notes, item 4)."""
    rng = np.random.default_rng(7)
    dh = synthesize(random_chain(rng, 5, connections=kind))
    for link in dh.links[1:-1]:
        assert link.case in ("parallel", "overlap")
        assert link.n == 0.0
        assert min(abs(link.alpha), abs(abs(link.alpha) - np.pi)) < 1e-9
        if kind == "coincident":
            assert link.case == "overlap" and abs(link.a) < 1e-9


def test_single_module_and_one_joint_types() -> None:
    # Single-module chains of each joint type are the smallest assemblies.
    for seed, jt in ((1, "revolute"), (2, "prismatic")):
        rng = np.random.default_rng(seed)
        compare_all(random_chain(rng, 1, joint_types=jt), rng, states=5)


def test_table_iii_dh_table() -> None:
    """The [b-a-b-a-c] D-H table, derived by hand from Table III and docs/conventions.md.

    Link 1: base input frame to PJ of b: p = -(-0.1) along z → p = -0.1 (frame 1 is
    0.1 above the base). Link 2: PJ_b → PJ_a: b's distal (p=-0.1) then a's proximal
    (p=-0.1, α=-π/2) → p = -0.2, α = -π/2. Link 3: PJ_a → PJ_b: a's distal
    (α=-π/2, n=0.1) then b's proximal (p=-0.1) → n = 0.2, α = -π/2, γ = δj(a) = π.
    Links 4, 5 repeat 2, 3. Link 6: PJ_c → out: p = -0.05 along the prismatic axis.
    """
    dh = synthesize(load_assembly(PAPER))
    expected = [  # (a, alpha, p, n, gamma, joint_type)
        (0.0, 0.0, -0.1, 0.0, 0.0, "fixed"),
        (0.0, -np.pi / 2, -0.2, 0.0, 0.0, "revolute"),
        (0.0, -np.pi / 2, 0.0, 0.2, np.pi, "revolute"),
        (0.0, -np.pi / 2, -0.2, 0.0, 0.0, "revolute"),
        (0.0, -np.pi / 2, 0.0, 0.2, np.pi, "revolute"),
        (0.0, 0.0, -0.05, 0.0, 0.0, "prismatic"),
    ]
    for row, exp in zip(dh.dh_table(), expected):
        got = (row["a"], row["alpha"], row["p"], row["n"], row["gamma"])
        assert np.allclose(got, exp[:5], atol=1e-12), (row, exp)
        assert row["joint_type"] == exp[5]
    # Straight arm at q = 0: flange 0.1 + 0.2 + 0.2 + 0.2 + 0.2 + 0.05 = 0.95 m up.
    assert np.allclose(dh.flange(np.zeros(5)), np.diag([1.0, 1, 1, 1]) + np.array(
        [[0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0.95], [0, 0, 0, 0]]), atol=1e-12)


@pytest.mark.parametrize("seed", range(40))
def test_urdf_parses_to_same_dynamics(seed: int) -> None:
    """Pinocchio's URDF parser reading the exported text gives the same dynamics."""
    rng = np.random.default_rng(5000 + seed)
    asm = load_assembly(PAPER) if seed == 0 else random_chain(rng, int(rng.integers(1, 13)))
    ref = ReferenceArm(asm)
    dh = synthesize(asm)
    parsed = pin.buildModelFromXML(to_urdf(dh))
    parsed.gravity = pin.Motion(np.array(asm.gravity), np.zeros(3))
    robot = RobotModel(dh, pin_model=parsed)
    assert list(parsed.names)[1:] == dh.joint_names
    q, dq, ddq = random_state(rng, asm)
    assert close(robot.inverse_dynamics(q, dq, ddq), ref.inverse_dynamics(q, dq, ddq))
    assert close(robot.mass_matrix(q), ref.mass_matrix(q))
    assert close(robot.flange(q), ref.flange(q))
    limits = [(j.position_min, j.position_max, j.velocity_max, j.effort_max) for j in dh.joints]
    assert np.allclose(parsed.lowerPositionLimit, [l[0] for l in limits])
    assert np.allclose(parsed.upperPositionLimit, [l[1] for l in limits])
    assert np.allclose(parsed.velocityLimit, [l[2] for l in limits])
    assert np.allclose(parsed.effortLimit, [l[3] for l in limits])


def test_urdf_has_flange_and_names() -> None:
    text = to_urdf(synthesize(load_assembly(PAPER)))
    for name in ("base_link", "link_1", "link_5", "flange", "joint_1", "joint_5"):
        assert f'name="{name}"' in text
    assert 'type="prismatic"' in text and text.count('type="revolute"') == 4


def test_two_modules_on_one_connector_are_refused_clearly() -> None:
    asm = load_assembly(PAPER)
    with pytest.raises(AssemblyError, match="a connector takes one module"):
        Assembly(modules=asm.modules, parents=(-1, 0, 0, 2, 3))


@pytest.mark.parametrize("bad", [np.zeros(4), np.array([0, 0, np.nan, 0, 0]),
                                 np.array([[0.0] * 5])])
def test_bad_state_vectors_are_refused(bad: np.ndarray) -> None:
    dh = synthesize(load_assembly(PAPER))
    robot = RobotModel(dh)
    with pytest.raises(ModelError):
        robot.gravity(bad)
    with pytest.raises(ModelError):
        ne.gravity(dh, bad)


def test_model_from_blobs_matches_yaml_to_float32() -> None:
    """The model discovery synthesises from blobs equals the YAML one to float32 precision."""
    from modrobot_ros import codec

    asm = load_assembly(PAPER)
    from_blobs = Assembly.chain([codec.decode(codec.encode(m)) for m in asm.modules])
    robot_a, robot_b = RobotModel(synthesize(asm)), RobotModel(synthesize(from_blobs))
    q = np.array([0.2, 0.4, 0.6, 0.8, 0.1])
    # float32 keeps 2**-24 ≈ 6e-8 relative per parameter; a few parameters combine.
    assert close(robot_b.gravity(q), robot_a.gravity(q), 1e-6)
    assert close(robot_b.mass_matrix(q), robot_a.mass_matrix(q), 1e-6)


# --------------------------------------------------------------------------- trees
# docs/trees.md: the same checks on trees of modules with several output
# connectors. The reference composes raw module transforms over the parent
# array and sums bodies (all distal parts of a module plus its children's
# proximal parts); it shares no code with the D-H synthesis.

TWO_ARMS = "config/assemblies/two_arm_torso.yaml"


def free_connectors(assembly: Assembly) -> list[tuple[int, int]]:
    """The (module, connector) pairs nothing is plugged into, in bus then connector order."""
    taken = set(zip(assembly.parents, assembly.parent_connectors))
    return [(k, c) for k, m in enumerate(assembly.modules) for c in range(m.n_outputs)
            if (k, c) not in taken]


def compare_tree(assembly: Assembly, rng: np.random.Generator, states: int = 2) -> None:
    """FK of every flange and D-H frame, Jacobians, g, M, c, tau (both models) vs the reference."""
    ref = ReferenceArm(assembly)
    dh = synthesize(assembly)
    robot = RobotModel(dh)
    n = len(assembly)
    ends = free_connectors(assembly)
    assert len(dh.links) == n + len(ends)
    assert robot.flange_names == ref.flange_names() == dh.flange_names
    for _ in range(states):
        q, dq, ddq = random_state(rng, assembly)
        flanges_ref = ref.flanges(q)
        pin_flanges, pin_frames = robot.forward_kinematics(q)
        for name, f_dh, f_pin, f_ref in zip(robot.flange_names, dh.flange_poses(q),
                                            pin_flanges, flanges_ref, strict=True):
            assert close(f_dh, f_ref), f"D-H {name}"
            assert close(f_pin, f_ref), f"Pinocchio {name}"
        assert close(dh.flange(q), flanges_ref[0]) and close(robot.flange(q), flanges_ref[0])
        frames = dh.frames(q)
        assert len(frames) == len(pin_frames) == n + len(ends) + 1
        for k, (f_dh, f_pin) in enumerate(zip(frames, pin_frames)):
            assert close(f_pin, f_dh), f"Pinocchio dh_{k}"
        assert close(frames[0], assembly.world2base)
        assert_joint_axes(ref, frames, q)
        for e, (k, c, world2out) in enumerate(ref.free_connector_frames(q)):
            # End frame N+1+e sits at the free connector's origin, z along z_out.
            assert (k, c) == ends[e]
            assert close(frames[n + 1 + e][:3, 3], world2out[:3, 3]), f"end frame {k}/{c}"
            assert close(frames[n + 1 + e][:3, 2], world2out[:3, 2]), f"end axis {k}/{c}"
        for name, leaf in zip(robot.flange_names, ref.leaves):
            assert close(robot.jacobian(q, frame=name), ref.jacobian(q, leaf)), f"J {name}"
        assert_dynamics_match(ref, dh, robot, q, dq, ddq)


# 240 random trees of 1-15 modules: modules with 1-3 output connectors (extra
# connectors sometimes massless), random branching, a random axis case per
# connection, random mount and gravity; seed in the id.
@pytest.mark.parametrize("seed", range(240))
def test_random_trees_against_reference(seed: int) -> None:
    rng = np.random.default_rng(20_000 + seed)
    compare_tree(random_tree(rng, int(rng.integers(1, 16))), rng)


@pytest.mark.parametrize("kind", ["generic", "intersecting", "parallel", "antiparallel",
                                  "coincident"])
@pytest.mark.parametrize("seed", range(4))
def test_tree_axis_cases_against_reference(kind: str, seed: int) -> None:
    rng = np.random.default_rng(30_000 + seed)
    compare_tree(random_tree(rng, 10, connections=kind), rng)


def test_random_trees_really_branch() -> None:
    """The generator gives children on connectors > 0 and modules with several children."""
    rng = np.random.default_rng(20_000)
    trees = [random_tree(rng, int(rng.integers(1, 16))) for _ in range(50)]
    assert sum(max(a.parent_connectors) > 0 for a in trees) > 25
    assert sum(len(a.leaves) > 2 for a in trees) > 10
    assert sum(any(len(a.children(k)) > 1 for k in range(len(a))) for a in trees) > 20
    assert max(len(a) for a in trees) == 15


def test_two_arm_torso_by_hand() -> None:
    """Two [a-b-c] arms on the torso t of branching_kit.yaml, derived by hand at q = 0.

    t: PJ 0.1 above the base; connector 0 is Tz(0.1) Rx(-π/2) Tz(0.1) from PJ, at
    (0, 0.1, 0.2) with z_out = +y; connector 1 mirrors it (Rx(+π/2)): (0, -0.1, 0.2),
    z_out = -y. At q = 0 module a is Rz(π) Tz(0.2) from its input frame (its two
    Rx(-π/2) about the turned x cancel), b is Tz(0.2), c is Tz(0.15): each arm is
    0.55 m straight along z_out, turned by Rz(π). The torso axis is vertical, so
    its gravity torque is 0 at every q.
    """
    asm = load_assembly(TWO_ARMS)
    dh = synthesize(asm)
    robot = RobotModel(dh)
    assert dh.flange_names == robot.flange_names == ["flange_4", "flange_7"]
    assert [f.module for f in dh.flanges] == [3, 6]
    assert [l.parent_frame for l in dh.links] == [0, 1, 2, 3, 1, 5, 6, 4, 7]
    assert dh.end_connectors == ((3, 0), (6, 0))
    left = np.array([[-1.0, 0, 0, 0], [0, 0, 1, 0.65], [0, 1, 0, 0.2], [0, 0, 0, 1]])
    right = np.array([[-1.0, 0, 0, 0], [0, 0, -1, -0.65], [0, -1, 0, 0.2], [0, 0, 0, 1]])
    flanges, _ = robot.forward_kinematics(np.zeros(7))
    for got in (dh.flange_poses(np.zeros(7)), flanges, ReferenceArm(asm).flanges(np.zeros(7))):
        assert np.allclose(got[0], left, atol=1e-12) and np.allclose(got[1], right, atol=1e-12)
    rng = np.random.default_rng(3)
    for _ in range(5):
        q, _, _ = random_state(rng, asm)
        assert abs(robot.gravity(q)[0]) < 1e-12 and abs(ne.gravity(dh, q)[0]) < 1e-12
    compare_tree(asm, rng, states=10)


def _two_branch(connector_of_second: int, free_mass: float) -> Assembly:
    """A three-output root with two random arms and one free connector carrying ``free_mass``."""
    rng = np.random.default_rng(77 + connector_of_second)
    root = random_multi_output_module(rng, 3)
    outputs = list(root.outputs)
    free = 3 - 1 - connector_of_second if connector_of_second else 1
    free = {0, 1, 2}.difference({0 if connector_of_second != 0 else 1, connector_of_second})
    (free_c,) = free
    outputs[free_c] = dataclasses.replace(outputs[free_c], mass=free_mass,
                                          inertia=free_mass * 1e-3 * np.eye(3),
                                          com=np.zeros(3))
    root = dataclasses.replace(root, distal=outputs[0], extra_outputs=tuple(outputs[1:]))
    arm = [random_module(rng) for _ in range(4)]
    first = 0 if connector_of_second != 0 else 1
    return Assembly.tree([root] + arm, [-1, 0, 1, 0, 3], [0, first, 0, connector_of_second, 0],
                         world2base=np.eye(4), gravity=[0.0, -3.0, -9.0])


@pytest.mark.parametrize("connector_of_second", [0, 1, 2])
@pytest.mark.parametrize("free_mass", [0.0, 1.5])
def test_hand_built_two_branches(connector_of_second: int, free_mass: float) -> None:
    """Two 2-module branches on a 3-output root; the free connector's mass is counted."""
    asm = _two_branch(connector_of_second, free_mass)
    dh = synthesize(asm)
    assert len(dh.flanges) == 2 and len(dh.end_connectors) == 3
    # All mass of all parts is in the rows (the base part of module 0 in row 0).
    total = sum(p.mass for m in asm.modules for p in (m.proximal, *m.outputs))
    assert abs(sum(l.mass for l in dh.links) - total) < 1e-12
    compare_tree(asm, np.random.default_rng(5), states=5)


def test_free_extra_connector_mass_moves_with_its_joint() -> None:
    """A single module whose connector 1 is free: its mass loads the joint (vs. massless)."""
    rng = np.random.default_rng(9)
    base = random_multi_output_module(rng, 2)
    heavy = dataclasses.replace(base, extra_outputs=(dataclasses.replace(
        base.extra_outputs[0], mass=2.0, com=np.array([0.1, 0.0, 0.0]),
        inertia=2.0 * (0.01 * np.eye(3) + 0.01 * np.diag([0.0, 1.0, 1.0]))),))
    light = dataclasses.replace(base, extra_outputs=(dataclasses.replace(
        base.extra_outputs[0], mass=0.0, com=np.zeros(3), inertia=np.zeros((3, 3))),))
    q = np.array([0.4])
    m_heavy = ne.mass_matrix(synthesize(Assembly.chain([heavy])), q)
    m_light = ne.mass_matrix(synthesize(Assembly.chain([light])), q)
    assert m_heavy[0, 0] > m_light[0, 0] + 1e-3
    compare_tree(Assembly.chain([heavy], world2base=np.eye(4), gravity=[1.0, 2.0, -9.0]), rng)


def test_chain_keeps_single_flange_and_frames() -> None:
    """A chain's model is unchanged: one flange named "flange" on frame N+1, N+2 frames."""
    dh = synthesize(load_assembly(PAPER))
    assert dh.flange_names == ["flange"] and dh.flanges[0].frame == 6 and dh.is_chain
    assert [l.parent_frame for l in dh.links] == list(range(6))
    assert np.array_equal(dh.last2flange, dh.flanges[0].frame2flange)
    robot = RobotModel(dh)
    flanges, frames = robot.forward_kinematics(np.full(5, 0.1))
    assert len(flanges) == 1 and len(frames) == 7
    assert np.array_equal(flanges[0], robot.flange(np.full(5, 0.1)))


def test_jacobian_of_unknown_frame_is_refused() -> None:
    robot = RobotModel(synthesize(load_assembly(TWO_ARMS)))
    with pytest.raises(ModelError, match="flange_4"):
        robot.jacobian(np.zeros(7), frame="flange")
    # Any D-H frame may be asked for too; dh_0 is the base, which no joint moves.
    assert np.array_equal(robot.jacobian(np.zeros(7), frame="dh_0"), np.zeros((6, 7)))


@pytest.mark.parametrize("good", [
    [0.1, 0.2, 0.3, 0.4, 0.5], (1, 2, 3, 4, 5), np.arange(5), np.arange(5, dtype=np.float32),
    np.full(5, 1e200),  # finite, though its squared norm overflows: the slow path takes it
    np.arange(10.0)[::2], -np.zeros(5)])
@pytest.mark.filterwarnings("ignore:overflow encountered")
def test_check_q_accepts_every_finite_vector(good) -> None:
    dh = synthesize(load_assembly(PAPER))
    out = dh.check_q(good)
    assert out.dtype == np.float64 and out.shape == (5,)
    assert np.array_equal(out, np.asarray(good, dtype=np.float64))


@pytest.mark.parametrize("bad", [np.zeros(4), np.zeros((1, 5)), np.array([0, 0, np.inf, 0, 0]),
                                 np.array([np.nan] * 5), [0, 0, 0, 0, float("-inf")],
                                 np.zeros(6), "abcde"])
def test_check_q_refuses_bad_vectors(bad) -> None:
    dh = synthesize(load_assembly(PAPER))
    with pytest.raises((ModelError, ValueError)):
        dh.check_q(bad, "dq")
