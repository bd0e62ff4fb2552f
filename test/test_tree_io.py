"""Trees through the exports: URDF and the RobotModel message.

The URDF is parsed back by Pinocchio's own parser and the message rebuilt by
``model_from_msg``; both must give the dynamics and flange poses of the
independent reference (test/reference_model.py: raw module transforms and
Lagrangian dynamics, no D-H).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from builtin_interfaces.msg import Time

from modrobot_ros.errors import ModelError
from modrobot_ros.library import load_assembly
from modrobot_ros.model import RobotModel
from modrobot_ros.nodes.conversions import model_from_msg, model_to_msg
from modrobot_ros.synthesis import synthesize
from modrobot_ros.urdf import to_urdf
from random_modules import random_state, random_tree
from reference_model import ReferenceArm

TWO_ARMS = Path(__file__).resolve().parents[1] / "config" / "assemblies" / "two_arm_torso.yaml"
TOL = 1e-9


def _close(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and float(np.max(np.abs(a - b), initial=0.0)) <= TOL * max(
        1.0, float(np.max(np.abs(b), initial=0.0)))


def _cases():
    yield "two_arm_torso", load_assembly(TWO_ARMS)
    for seed in range(30):
        rng = np.random.default_rng(9100 + seed)
        yield f"random_{seed}", random_tree(rng, int(rng.integers(2, 16)))


CASES = list(_cases())


@pytest.mark.parametrize("name, asm", CASES, ids=[c[0] for c in CASES])
def test_urdf_of_a_tree_parses_to_the_reference(name, asm) -> None:
    """Pinocchio's URDF parser numbers joints depth-first, not in bus order: the
    comparison maps them by name (robot_state_publisher and ros2_control do too)."""
    rng = np.random.default_rng(abs(hash(name)) % 2**32)
    ref = ReferenceArm(asm)
    dh = synthesize(asm)
    parsed = pin.buildModelFromXML(to_urdf(dh))
    parsed.gravity = pin.Motion(np.array(asm.gravity), np.zeros(3))
    names = list(parsed.names)[1:]
    assert sorted(names) == sorted(dh.joint_names)
    order = [dh.joint_names.index(n) for n in names]  # parsed index -> our index
    for k in range(1, dh.nq):  # every joint hangs on the joint of its parent module
        jid = parsed.getJointId(dh.joint_names[k])
        assert parsed.names[parsed.parents[jid]] == dh.joint_names[asm.parents[k]]
    data = parsed.createData()
    for _ in range(3):
        q, dq, ddq = random_state(rng, asm)
        tau = pin.rnea(parsed, data, q[order], dq[order], ddq[order]) + dh.friction[order] * dq[order]
        assert _close(tau, ref.inverse_dynamics(q, dq, ddq)[order])
        m = pin.crba(parsed, data, q[order])
        m = np.triu(m) + np.triu(m, 1).T
        assert _close(m, ref.mass_matrix(q)[np.ix_(order, order)])
        pin.framesForwardKinematics(parsed, data, q[order])
        for fname, want in zip(dh.flange_names, ref.flanges(q), strict=True):
            assert _close(data.oMf[parsed.getFrameId(fname)].homogeneous, want)


@pytest.mark.parametrize("name, asm", CASES, ids=[c[0] for c in CASES])
def test_model_message_round_trip_of_a_tree(name, asm) -> None:
    rng = np.random.default_rng(abs(hash(name)) % 2**32 + 1)
    dh = synthesize(asm)
    again = model_from_msg(model_to_msg(dh, "cfg", Time()))
    assert again.parents == dh.parents
    assert again.end_connectors == dh.end_connectors
    assert again.flange_names == dh.flange_names
    ref = ReferenceArm(asm)
    robot = RobotModel(again)
    q, dq, ddq = random_state(rng, asm)
    assert _close(robot.inverse_dynamics(q, dq, ddq), ref.inverse_dynamics(q, dq, ddq))
    for got, want in zip(again.flange_poses(q), ref.flanges(q), strict=True):
        assert _close(got, want)


def test_two_arm_torso_flanges() -> None:
    dh = synthesize(load_assembly(TWO_ARMS))
    assert dh.flange_names == ["flange_4", "flange_7"]
    left, right = dh.flange_poses(np.zeros(dh.nq))
    # The arms leave the torso along +y and -y: mirror images in y at q = 0.
    assert left[1, 3] > 0.1 and right[1, 3] < -0.1
    assert abs(left[1, 3] + right[1, 3]) < 1e-12
    assert abs(left[2, 3] - right[2, 3]) < 1e-12
    text = to_urdf(dh)
    assert 'name="flange_4"' in text and 'name="flange_7"' in text


def _msg():
    return model_to_msg(synthesize(load_assembly(TWO_ARMS)), "cfg", Time())


@pytest.mark.parametrize("breakage, match", [
    (lambda m: m.parents.__setitem__(3, 5), "module 3 has parent 5"),
    (lambda m: m.parents.__setitem__(4, 1), "starts at frame 1 but module 4's parent 1"),
    (lambda m: setattr(m, "parents", list(m.parents)[:-1]), "parents"),
    (lambda m: m.flange_modules.__setitem__(0, 2), "connector 0 has no end row"),
    (lambda m: setattr(m, "flange_names", []), "flange names"),
    (lambda m: m.dh[5].__setattr__("parent_frame", 6), "D-H row 5 starts at frame 6"),
    (lambda m: m.end_modules.__setitem__(0, 2), "end row 7 belongs to module 2"),
])
def test_broken_tree_messages_are_refused(breakage, match) -> None:
    msg = _msg()
    breakage(msg)
    with pytest.raises(ModelError, match=match):
        model_from_msg(msg)


def test_inspect_reports_every_flange_of_a_tree() -> None:
    from modrobot_ros.cli.inspect import inspect_assembly, quantized

    asm = load_assembly(TWO_ARMS)
    q = np.linspace(-0.5, 0.6, 7)
    report = inspect_assembly(quantized(asm), q)
    assert [f["name"] for f in report["flange"]] == ["flange_4", "flange_7"]
    assert [f["module"] for f in report["flange"]] == [3, 6]
    assert report["parents"] == [-1, 0, 1, 2, 0, 4, 5]
    ref = ReferenceArm(quantized(asm))
    for got, want in zip(report["flange"], ref.flanges(q), strict=True):
        assert _close(got["pose"], want)


def test_shipped_ik_examples(capsys) -> None:
    """config/ik/*.yaml, as the README runs them; solutions checked with the reference FK."""
    import json

    from modrobot_ros.cli.inspect import main

    config = TWO_ARMS.parents[1]
    assert main([str(TWO_ARMS), "--ik", str(config / "ik" / "two_arm_torso.yaml")]) == 0
    report = json.loads(capsys.readouterr().out)
    ref = ReferenceArm(load_assembly(TWO_ARMS))
    both, left = report["ik"]
    assert both["success"] and left["success"]
    left_hand, right_hand = ref.flanges(np.array(both["q"]))
    assert np.linalg.norm(left_hand[:3, 3] - [-0.0042, 0.7383, 0.2]) < 1e-5
    assert np.linalg.norm(right_hand[:3, 3] - [0.0092, -0.6886, 0.2]) < 1e-5
    paper = config / "assemblies" / "paper_babac.yaml"
    assert main([str(paper), "--ik", str(config / "ik" / "paper_babac.yaml")]) == 1
    reach, far = json.loads(capsys.readouterr().out)["ik"]
    assert reach["success"] and not far["success"]
