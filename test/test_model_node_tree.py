"""modrobot_model on a tree: its services through ROS against the reference.

The real ModelNode runs in-process (real rclpy, own context and domain); a
probe publishes the two-arm torso as discovery would (blobs with each module's
parent and parent connector) and calls ``~/forward_kinematics`` and
``~/compute_dynamics``. Every number is checked against the independent
reference model (test/reference_model.py) of the blob-quantised records.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from modrobot_msgs.srv import ComputeDynamics, ForwardKinematics
from modrobot_ros import codec
from modrobot_ros.assembly import Assembly
from modrobot_ros.library import load_assembly
from reference_model import ReferenceArm
from ros_helpers import ModelNodeHarness

TREE = Path(__file__).resolve().parent.parent / "config" / "assemblies" / "two_arm_torso.yaml"
TIMEOUT = 20.0
#: The float32 blobs perturb the exact right angles of the YAML by ~1e-8 rad; the
#: D-H path then agrees with the raw geometry to ~1e-10, inside the
#: 1e-9 used for every reference comparison.
Q = np.array([0.3, -0.4, 0.5, 0.05, -0.6, 0.7, 0.1])


def _pose_matrix(pose) -> np.ndarray:
    q = pin.Quaternion(pose.orientation.w, pose.orientation.x, pose.orientation.y,
                       pose.orientation.z)
    t = np.eye(4)
    t[:3, :3] = q.toRotationMatrix()
    t[:3, 3] = [pose.position.x, pose.position.y, pose.position.z]
    return t


class Harness(ModelNodeHarness):
    def __init__(self, context) -> None:
        super().__init__(context, "tree_probe", TIMEOUT)
        self.fk = self.client(ForwardKinematics, "forward_kinematics")
        self.dyn = self.client(ComputeDynamics, "compute_dynamics")

    def publish_tree(self) -> Assembly:
        """Serve the two-arm torso; returns it as the node sees it (float32 records)."""
        asm = load_assembly(TREE)
        self.serve(asm, "cfg-tree")
        return Assembly.tree([codec.quantize(m) for m in asm.modules], asm.parents,
                             asm.parent_connectors)


@pytest.fixture
def harness(ros_context):
    h = Harness(ros_context)
    yield h
    h.close()


def test_forward_kinematics_reports_every_flange(harness: Harness) -> None:
    ref = ReferenceArm(harness.publish_tree())
    assert list(harness.models[-1].parents) == [-1, 0, 1, 2, 0, 4, 5]
    assert 'name="flange_4"' in harness.urdf[-1] and 'name="flange_7"' in harness.urdf[-1]
    response = harness.call(harness.fk, ForwardKinematics.Request(q=Q.tolist()))
    assert response.success, response.message
    assert list(response.flange_names) == ["flange_4", "flange_7"]
    for got, want in zip(response.flanges, ref.flanges(Q), strict=True):
        assert np.max(np.abs(_pose_matrix(got) - want)) < 1e-9
    assert np.max(np.abs(_pose_matrix(response.flange) - ref.flanges(Q)[0])) < 1e-9
    jac = np.array(response.jacobian).reshape(6, 7)
    assert np.max(np.abs(jac - ref.jacobian(Q, leaf=3))) < 1e-9


def test_dynamics_of_the_tree(harness: Harness) -> None:
    ref = ReferenceArm(harness.publish_tree())
    rng = np.random.default_rng(11)
    dq, ddq = rng.uniform(-1, 1, (2, 7))
    response = harness.call(harness.dyn, ComputeDynamics.Request(q=Q.tolist(), dq=dq.tolist(),
                                                                 ddq=ddq.tolist()))
    assert response.success, response.message
    tau = ref.inverse_dynamics(Q, dq, ddq)
    assert np.max(np.abs(np.array(response.tau) - tau)) <= 1e-9 * max(1.0, np.max(np.abs(tau)))
    assert np.max(np.abs(np.array(response.mass_matrix).reshape(7, 7) - ref.mass_matrix(Q))) < 1e-9
    assert np.max(np.abs(np.array(response.gravity) - ref.gravity(Q))) < 1e-9
    # The two arms hang on the torso only: no inertial coupling between them.
    m = np.array(response.mass_matrix).reshape(7, 7)
    assert np.max(np.abs(m[1:4, 4:7])) < 1e-12


def test_bad_requests_get_clear_answers(harness: Harness) -> None:
    response = harness.call(harness.fk, ForwardKinematics.Request(q=[0.0] * 7))
    assert not response.success and "no model yet" in response.message
    harness.publish_tree()
    response = harness.call(harness.fk, ForwardKinematics.Request(q=[0.0] * 5))
    assert not response.success and "7 joints" in response.message
