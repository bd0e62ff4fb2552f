"""Damped least-squares IK, checked with the independent reference's forward kinematics."""

from __future__ import annotations

import numpy as np
import pytest

from modrobot_ros.errors import ModelError
from modrobot_ros.ik import IKOptions, IKTarget, solve_ik
from modrobot_ros.library import load_assembly, load_library, make_record
from modrobot_ros.assembly import Assembly
from modrobot_ros.model import RobotModel
from modrobot_ros.synthesis import synthesize
from reference_model import ReferenceArm

LIB = "config/modules/paper_table3.yaml"


def six_r_arm() -> Assembly:
    """A 6R arm from the paper's modules: [b, a, b, a, b, a] (alternating roll and pitch)."""
    lib = load_library(LIB)
    return Assembly.chain([make_record(lib, t, k + 1) for k, t in enumerate("bababa")])


def rotation_angle(r1: np.ndarray, r2: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(r1.T @ r2) - 1) / 2, -1, 1)))


@pytest.mark.parametrize("seed", range(20))
def test_full_pose_targets_of_random_configurations_are_reached(seed: int) -> None:
    asm = six_r_arm()
    robot = RobotModel(synthesize(asm))
    ref = ReferenceArm(asm)
    rng = np.random.default_rng(seed)
    q_true = rng.uniform(-2.5, 2.5, 6)
    target = IKTarget.from_pose(ref.flange(q_true))
    result = solve_ik(robot, target, options=IKOptions(tolerance=1e-9))
    assert result.success, result.message
    # Checked with the reference FK, not with the solver's own numbers.
    reached = ref.flange(result.q)
    assert np.linalg.norm(reached[:3, 3] - target.position) < 1e-8
    assert rotation_angle(reached[:3, :3], target.orientation) < 1e-7
    assert np.all(result.q >= -3.1416) and np.all(result.q <= 3.1416)


def test_position_only_and_orientation_only() -> None:
    asm = load_assembly("config/assemblies/paper_babac.yaml")
    robot = RobotModel(synthesize(asm))
    ref = ReferenceArm(asm)
    q_true = np.array([0.3, 0.5, -0.4, 0.7, 0.05])
    pose = ref.flange(q_true)
    pos = solve_ik(robot, IKTarget(position=pose[:3, 3]), options=IKOptions(tolerance=1e-9))
    assert pos.success and np.linalg.norm(ref.flange(pos.q)[:3, 3] - pose[:3, 3]) < 1e-8
    ori = solve_ik(robot, IKTarget(orientation=pose[:3, :3]), options=IKOptions(tolerance=1e-9))
    assert ori.success and rotation_angle(ref.flange(ori.q)[:3, :3], pose[:3, :3]) < 1e-7


def test_unreachable_target_fails_clearly() -> None:
    robot = RobotModel(synthesize(load_assembly("config/assemblies/paper_babac.yaml")))
    # The arm is at most 0.95 m + 0.2 m of stroke long: 3 m away is out of reach.
    result = solve_ik(robot, IKTarget(position=np.array([3.0, 0.0, 0.5])))
    assert not result.success
    assert "did not converge" in result.message and result.residual > 1.0


def test_joint_limits_are_respected() -> None:
    asm = load_assembly("config/assemblies/paper_babac.yaml")
    robot = RobotModel(synthesize(asm))
    ref = ReferenceArm(asm)
    # A flange height only reachable with the prismatic joint beyond its 0.2 m limit.
    target = IKTarget(position=ref.flange(np.array([0, 0, 0, 0, 0.35]))[:3, 3])
    result = solve_ik(robot, target)
    assert not result.success
    assert result.q[4] <= 0.2 + 1e-12
    free = solve_ik(robot, target, options=IKOptions(respect_limits=False))
    assert free.success


@pytest.mark.parametrize("bad", [
    dict(), dict(position=[0, 0]), dict(position=[0, 0, np.nan]),
    dict(orientation=np.diag([1.0, 1.0, -1.0])),
])
def test_bad_targets_are_refused(bad: dict) -> None:
    with pytest.raises(ModelError):
        IKTarget(**bad)
