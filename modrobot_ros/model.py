"""The robot model the controllers use: a Pinocchio model built from the synthesis.

:class:`RobotModel` turns a :class:`~modrobot_ros.synthesis.DHModel` into a
``pinocchio.Model`` (the description) and computes with a ``pinocchio.Data``
(the workspace), following Pinocchio's own ``model`` / ``model.createData()``
split. Viscous friction ``FJ * dq`` (Giusti & Althoff eq. (1), f(dq)) is added
on top of Pinocchio's rigid-body terms.

Frames. Pinocchio joint ``k`` (0-based) sits on the axis z_k of D-H frame
``k`` (1-based frame of the paper), offset by ``T_z(-p) R_z(γ)`` of the link it
moves, so its motion is exactly ``R_z(q)`` (revolute) or ``T_z(q)``
(prismatic)::

    frame_{i-1}2frame_i = [T_z(-p_i) R_z(γ_i)] · R_z(q) · [T_x(a_i) R_x(α_i) T_z(n_i)]
                           joint placement       motion    body placement

Pinocchio's universe frame is the world; the base pose and gravity of the
assembly are folded into the first placement and ``model.gravity``. Operational
frames ``dh_0`` … ``dh_{N+1}`` are the D-H frames and ``flange`` the output
connector of the last module.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from modrobot_ros.errors import ModelError
from modrobot_ros.frames import rot_x, rot_z, trans_x, trans_z
from modrobot_ros.records import JointType
from modrobot_ros.synthesis import DHLink, DHModel

FLANGE_FRAME = "flange"


def joint_placement(link: DHLink) -> np.ndarray:
    """T_z(-p) R_z(γ): from D-H frame i-1 to the Pinocchio joint frame on z_{i-1}."""
    return trans_z(-link.p) @ rot_z(link.gamma)


def body_placement(link: DHLink) -> np.ndarray:
    """T_x(a) R_x(α) T_z(n): from the Pinocchio joint frame to D-H frame i."""
    return trans_x(link.a) @ rot_x(link.alpha) @ trans_z(link.n)


def _se3(t: np.ndarray) -> pin.SE3:
    return pin.SE3(np.array(t[:3, :3]), np.array(t[:3, 3]))


def build_pinocchio_model(dh: DHModel) -> pin.Model:
    """The ``pinocchio.Model`` of a synthesised serial robot.

    Link 1 is fixed to the base: its inertia does not enter the dynamics of a
    fixed-base arm, so it is not attached (it appears in the URDF base link).

    :param dh: the synthesis result.
    :return: a model with N joints named like ``dh.joint_names``.
    """
    model = pin.Model()
    model.name = "modrobot"
    model.gravity = pin.Motion(np.array(dh.gravity, dtype=np.float64), np.zeros(3))
    links = dh.links
    frame_0 = np.array(dh.world2base)
    model.addFrame(pin.Frame("dh_0", 0, 0, _se3(frame_0), pin.FrameType.OP_FRAME))
    # Pose of the parent D-H frame in the parent Pinocchio joint's frame.
    parent_joint = 0
    parent2frame = frame_0 @ links[0].transform()
    model.addFrame(pin.Frame("dh_1", 0, 0, _se3(parent2frame), pin.FrameType.OP_FRAME))
    for i, link in enumerate(links[1:], start=2):
        info = dh.joints[link.joint]
        if info.joint_type is JointType.REVOLUTE:
            jmodel = pin.JointModelRZ()
        else:
            jmodel = pin.JointModelPZ()
        placement = parent2frame @ joint_placement(link)
        jid = model.addJoint(
            parent_joint, jmodel, _se3(placement), info.name,
            np.array([info.effort_max]), np.array([info.velocity_max]),
            np.array([info.position_min]), np.array([info.position_max]))
        body = body_placement(link)
        inertia = pin.Inertia(link.mass, np.array(link.com), np.array(link.inertia_com))
        model.appendBodyToJoint(jid, inertia, _se3(body))
        model.addFrame(pin.Frame(f"dh_{i}", jid, 0, _se3(body), pin.FrameType.OP_FRAME))
        parent_joint, parent2frame = jid, body
    model.addFrame(pin.Frame(FLANGE_FRAME, parent_joint, 0,
                             _se3(parent2frame @ dh.last2flange), pin.FrameType.OP_FRAME))
    return model


class RobotModel:
    """Kinematics and dynamics of a synthesised robot, computed with Pinocchio.

    Methods take the state explicitly (``q``, ``dq``, ``ddq``, in that order)
    and use a workspace: pass ``data=model.create_data()`` to keep one per
    thread; without it the model's own default workspace is used, which is
    not thread-safe.

    :param dh: the synthesis result (kept as :attr:`dh`).
    :param pin_model: an existing Pinocchio model of the same robot (e.g. parsed
        from the exported URDF); built from ``dh`` when omitted.
    """

    def __init__(self, dh: DHModel, *, pin_model: pin.Model | None = None) -> None:
        self.dh = dh
        self.pin_model = build_pinocchio_model(dh) if pin_model is None else pin_model
        if self.pin_model.nq != dh.nq:
            raise ModelError(
                f"the Pinocchio model has {self.pin_model.nq} joints, the synthesis {dh.nq}")
        self.friction = np.array(dh.friction)
        self.friction.setflags(write=False)
        self.flange_id = self.pin_model.getFrameId(FLANGE_FRAME)
        self._frame_ids = [self.pin_model.getFrameId(f"dh_{i}") for i in range(dh.nq + 2)]
        # The default workspace is made on first use: pinocchio.Data holds 6×N
        # matrices per joint, so allocating it costs O(N²) and dominates the
        # build of a long chain (bench/bench_synthesis.py).
        self._data: pin.Data | None = None

    @property
    def nq(self) -> int:
        return self.dh.nq

    @property
    def joint_names(self) -> list[str]:
        return self.dh.joint_names

    def create_data(self) -> pin.Data:
        """A fresh workspace for this model."""
        return self.pin_model.createData()

    def _ws(self, data: pin.Data | None) -> pin.Data:
        if data is not None:
            return data
        if self._data is None:
            self._data = self.pin_model.createData()
        return self._data

    def forward_kinematics(self, q: np.ndarray, *, data: pin.Data | None = None
                           ) -> tuple[np.ndarray, list[np.ndarray]]:
        """World poses of the flange and of the D-H frames 0..N+1.

        :return: ``(world2flange, [world2dh_0, ..., world2dh_{N+1}])``, 4×4 each.
        """
        q = self.dh.check_q(q)
        d = self._ws(data)
        pin.framesForwardKinematics(self.pin_model, d, q)
        frames = [d.oMf[i].homogeneous for i in self._frame_ids]
        return d.oMf[self.flange_id].homogeneous, frames

    def flange(self, q: np.ndarray, *, data: pin.Data | None = None) -> np.ndarray:
        """``world2flange`` at ``q``, 4×4."""
        q = self.dh.check_q(q)
        d = self._ws(data)
        pin.framesForwardKinematics(self.pin_model, d, q)
        return d.oMf[self.flange_id].homogeneous

    def jacobian(self, q: np.ndarray, *, data: pin.Data | None = None) -> np.ndarray:
        """Geometric Jacobian of the flange origin, 6×N, rows [v; ω] in world axes."""
        q = self.dh.check_q(q)
        d = self._ws(data)
        jac = pin.computeFrameJacobian(self.pin_model, d, q, self.flange_id,
                                       pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        # eigenpy hands a 6×1 matrix back as a flat array: keep the 2-D shape.
        return np.array(jac).reshape(6, self.nq)

    def inverse_dynamics(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, *,
                         data: pin.Data | None = None) -> np.ndarray:
        """NE_mod(q, dq, ddq) = M ddq + C dq + g + FJ dq, shape (N,)."""
        q, dq, ddq = self.dh.check_q(q), self.dh.check_q(dq, "dq"), self.dh.check_q(ddq, "ddq")
        return pin.rnea(self.pin_model, self._ws(data), q, dq, ddq) + self.friction * dq

    def gravity(self, q: np.ndarray, *, data: pin.Data | None = None) -> np.ndarray:
        """g(q), shape (N,)."""
        q = self.dh.check_q(q)
        return pin.computeGeneralizedGravity(self.pin_model, self._ws(data), q).copy()

    def mass_matrix(self, q: np.ndarray, *, data: pin.Data | None = None) -> np.ndarray:
        """M(q), symmetric N×N."""
        q = self.dh.check_q(q)
        m = np.array(pin.crba(self.pin_model, self._ws(data), q)).reshape(self.nq, self.nq)
        # crba fills the upper triangle only.
        return np.triu(m) + np.triu(m, 1).T

    def coriolis(self, q: np.ndarray, dq: np.ndarray, *, data: pin.Data | None = None
                 ) -> np.ndarray:
        """C(q, dq) dq, shape (N,)."""
        q, dq = self.dh.check_q(q), self.dh.check_q(dq, "dq")
        d = self._ws(data)
        return pin.nonLinearEffects(self.pin_model, d, q, dq) - pin.computeGeneralizedGravity(
            self.pin_model, d, q)

    def forward_dynamics(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, *,
                         data: pin.Data | None = None) -> np.ndarray:
        """ddq for applied efforts ``tau``, friction included (Pinocchio ABA)."""
        q, dq, tau = self.dh.check_q(q), self.dh.check_q(dq, "dq"), self.dh.check_q(tau, "tau")
        return pin.aba(self.pin_model, self._ws(data), q, dq, tau - self.friction * dq).copy()
