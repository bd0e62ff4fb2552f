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
frames ``dh_0`` … ``dh_{L}`` are the D-H frames (``L = len(dh.links)``: N + 1
for a chain) and ``flange`` the output connector of the last module.

Trees (``docs/trees.md``). Joint ``k``'s parent joint is the joint of module
``parents[k]`` (the universe for module 0). A branching module's joint moves
several D-H rows (one per output connector), each with its own ``T_z(-p)
R_z(γ)``: the Pinocchio joint sits where the first of them (its *lead row*)
puts it, and every other row ``r`` is attached with the constant placement
``joint_placement(lead)⁻¹ · joint_placement(r) · body_placement(r)`` (z
rotations and z translations commute with the joint motion). Every row's body
is appended to that joint, so it carries the union of its outgoing bodies.
There is one operational frame per flange, named as in ``DHModel.flanges``
(``flange`` for a chain, ``flange_<k>`` per leaf of a tree).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from modrobot_ros.errors import ModelError
from modrobot_ros.frames import inverse, rot_x, rot_z, trans_x, trans_z
from modrobot_ros.records import JointType
from modrobot_ros.synthesis import DHLink, DHModel

FLANGE_FRAME = "flange"


def joint_placement(link: DHLink) -> np.ndarray:
    """T_z(-p) R_z(γ): from D-H frame i-1 to the Pinocchio joint frame on z_{i-1}."""
    return trans_z(-link.p) @ rot_z(link.gamma)


def body_placement(link: DHLink) -> np.ndarray:
    """T_x(a) R_x(α) T_z(n): from the Pinocchio joint frame to D-H frame i."""
    return trans_x(link.a) @ rot_x(link.alpha) @ trans_z(link.n)


def se3(t: np.ndarray) -> pin.SE3:
    """A 4×4 homogeneous transform as a ``pinocchio.SE3``."""
    return pin.SE3(np.array(t[:3, :3]), np.array(t[:3, 3]))


@dataclass(frozen=True, slots=True, eq=False)
class JointMount:
    """Where one joint of a synthesised robot sits and which D-H rows it moves.

    :ivar parent: the joint that carries this joint's frame (module ``k``'s PJ
        frame ``k + 1``), -1 for the base.
    :ivar parent2joint: pose of the joint frame (on the joint axis z) in the
        parent's joint frame (in the world frame for the base).
    :ivar bodies: ``(row, joint2frame)`` of every D-H row the joint moves, lead
        row first: the row index and the pose of the frame it ends at
        (``row + 1``) in the joint frame; the row's body is attached there.
    """

    parent: int
    parent2joint: np.ndarray
    bodies: tuple[tuple[int, np.ndarray], ...]


def joint_mounts(dh: DHModel) -> tuple[list[JointMount], dict[int, tuple[int, np.ndarray]]]:
    """The joint tree of a synthesised robot, shared by the Pinocchio model and the URDF.

    :return: ``(mounts, carriers)``: one :class:`JointMount` per joint, in joint
        order; ``carriers[f] = (joint, pose)`` for every D-H frame ``f >= 1``:
        the joint that carries frame ``f`` (-1 for the base, which carries
        frame 1 through the fixed link 1) and the pose of ``f`` in that joint's
        frame (in the world frame for the base).
    """
    links = dh.links
    carriers: dict[int, tuple[int, np.ndarray]] = {
        1: (-1, np.array(dh.world2base) @ links[0].transform())}
    mounts = []
    for k in range(dh.nq):
        # Joint k acts on z of frame k + 1 (module k's PJ frame); its parent joint
        # carries that frame. Parents come first in bus order, so it is known.
        parent, parent2frame = carriers[k + 1]
        rows = dh.child_links(k + 1)
        lead = links[rows[0]]
        lead2joint = inverse(joint_placement(lead))
        bodies = []
        for r in rows:
            link = links[r]
            body = body_placement(link) if r == rows[0] else (
                lead2joint @ joint_placement(link) @ body_placement(link))
            bodies.append((r, body))
            carriers[r + 1] = (k, body)
        mounts.append(JointMount(parent=parent, parent2joint=parent2frame @ joint_placement(lead),
                                 bodies=tuple(bodies)))
    return mounts, carriers


def build_pinocchio_model(dh: DHModel) -> pin.Model:
    """The ``pinocchio.Model`` of a synthesised robot (a chain or a tree).

    Link 1 is fixed to the base: its inertia does not enter the dynamics of a
    fixed-base arm, so it is not attached (it appears in the URDF base link).

    :param dh: the synthesis result.
    :return: a model with N joints named like ``dh.joint_names``, in the same
        order (``q`` indices are joint indices), frames ``dh_0..dh_{L}`` and
        one frame per flange.
    """
    model = pin.Model()
    model.name = "modrobot"
    model.gravity = pin.Motion(np.array(dh.gravity, dtype=np.float64), np.zeros(3))
    links = dh.links
    mounts, carriers = joint_mounts(dh)
    # Pinocchio joint ids: 0 is the universe (the base), joint k is k + 1.
    model.addFrame(pin.Frame("dh_0", 0, 0, se3(dh.world2base), pin.FrameType.OP_FRAME))
    model.addFrame(pin.Frame("dh_1", 0, 0, se3(carriers[1][1]), pin.FrameType.OP_FRAME))
    for info, mount in zip(dh.joints, mounts):
        if info.joint_type is JointType.REVOLUTE:
            jmodel = pin.JointModelRZ()
        else:
            jmodel = pin.JointModelPZ()
        jid = model.addJoint(
            mount.parent + 1, jmodel, se3(mount.parent2joint), info.name,
            np.array([info.effort_max]), np.array([info.velocity_max]),
            np.array([info.position_min]), np.array([info.position_max]))
        for r, body in mount.bodies:
            link = links[r]
            inertia = pin.Inertia(link.mass, np.array(link.com), np.array(link.inertia_com))
            model.appendBodyToJoint(jid, inertia, se3(body))
            model.addFrame(pin.Frame(f"dh_{r + 1}", jid, 0, se3(body), pin.FrameType.OP_FRAME))
    for flange in dh.flanges:
        joint, body = carriers[flange.frame]
        model.addFrame(pin.Frame(flange.name, joint + 1, 0, se3(body @ flange.frame2flange),
                                 pin.FrameType.OP_FRAME))
    return model


def is_depth_first(model: pin.Model) -> bool:
    """True if every joint's subtree is a contiguous range of joint indices.

    That holds iff each joint's parent lies on the path from the universe to
    the joint added just before it.
    """
    path = [0]
    for i in range(1, model.njoints):
        parent = model.parents[i]
        while path and path[-1] != parent:
            path.pop()
        if not path:
            return False
        path.append(i)
    return True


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
        #: Names of the flanges, as in ``dh.flanges`` (``["flange"]`` for a chain).
        self.flange_names = dh.flange_names
        self.flange_ids = [self._frame_id(name) for name in self.flange_names]
        #: Frame id of the first flange (the only one of a chain).
        self.flange_id = self.flange_ids[0]
        self._frame_ids = [self.pin_model.getFrameId(f"dh_{i}") for i in range(len(dh.links) + 1)]
        #: True if the joints are in depth-first order (every chain), which
        #: Pinocchio's CRBA, Cholesky and ``Model.check`` need; RNEA, ABA,
        #: gravity and the kinematics and Jacobians work in any parents-first order.
        self.depth_first = is_depth_first(self.pin_model)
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

    def _frame_id(self, name: str) -> int:
        if not self.pin_model.existFrame(name):
            raise ModelError(f"the Pinocchio model has no frame {name!r}; the flanges are "
                             f"{self.dh.flange_names}")
        return self.pin_model.getFrameId(name)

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
                           ) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """World poses of every flange and of every D-H frame.

        :return: ``(flanges, frames)``: ``flanges[i]`` is ``world2flange`` of
            :attr:`flange_names` ``[i]`` (one for a chain), ``frames`` the D-H
            frames ``world2dh_0 .. world2dh_{L}`` (L = N + 1 for a chain), 4×4 each.
        """
        q = self.dh.check_q(q)
        d = self._ws(data)
        pin.framesForwardKinematics(self.pin_model, d, q)
        frames = [d.oMf[i].homogeneous for i in self._frame_ids]
        return [d.oMf[i].homogeneous for i in self.flange_ids], frames

    def flange(self, q: np.ndarray, *, data: pin.Data | None = None) -> np.ndarray:
        """``world2flange`` at ``q``, 4×4: the only flange of a chain, the first
        leaf's of a tree (:meth:`forward_kinematics` gives them all)."""
        q = self.dh.check_q(q)
        d = self._ws(data)
        pin.framesForwardKinematics(self.pin_model, d, q)
        return d.oMf[self.flange_id].homogeneous

    def jacobian(self, q: np.ndarray, *, frame: str | None = None,
                 data: pin.Data | None = None) -> np.ndarray:
        """Geometric Jacobian of a frame's origin, 6×N, rows [v; ω] in world axes.

        :param frame: a flange name (:attr:`flange_names`) or another frame of
            the model (``dh_<i>``); default the first flange.
        :raises ModelError: if ``q`` is bad or there is no such frame.
        """
        q = self.dh.check_q(q)
        frame_id = self.flange_id if frame is None else self._frame_id(frame)
        d = self._ws(data)
        jac = pin.computeFrameJacobian(self.pin_model, d, q, frame_id,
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
        """M(q), symmetric N×N.

        Pinocchio's CRBA writes each joint's row over the contiguous block of
        its subtree, so it needs the joints in depth-first order (Pinocchio
        issue #1897). Bus order is only parents-first; for a tree whose bus
        order is not depth-first, M is built column by column from RNEA
        (M e_j = rnea(q, 0, e_j) - g(q)), which needs no ordering: N + 1
        recursions instead of one CRBA.
        """
        q = self.dh.check_q(q)
        d = self._ws(data)
        if self.depth_first:
            m = np.array(pin.crba(self.pin_model, d, q)).reshape(self.nq, self.nq)
            # crba fills the upper triangle only.
            return np.triu(m) + np.triu(m, 1).T
        zero = np.zeros(self.nq)
        g = pin.computeGeneralizedGravity(self.pin_model, d, q).copy()
        m = np.column_stack([pin.rnea(self.pin_model, d, q, zero, e) - g
                             for e in np.eye(self.nq)])
        return 0.5 * (m + m.T)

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
