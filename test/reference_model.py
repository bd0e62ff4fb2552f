"""An independent rigid-body reference model of a modular arm, for tests.

The model under test (:mod:`modrobot_ros.synthesis`, ``newton_euler`` and
``model``) goes through the extended Denavit–Hartenberg synthesis of Giusti &
Althoff (2015), Sec. III-A/B, and a recursive Newton–Euler. This module does
neither, and imports none of them. It composes each module's raw transforms
(``/work/shared/papers/giusti-althoff-notes.md``, "Module geometry")::

    T_module(q) = Rz(-δpl) Tz(-ppl) Tx(apl) Rx(αpl) Tz(npl)     (in2pj)
                · J(q)                                        (pj2joint)
                · Tz(-pdl) Tx(adl) Rx(αdl) Tz(ndl) Rz(δdl)    (joint2out)
    J(q) = Rz(δj + q) revolute,   Rz(δj) Tz(q) prismatic
    world2flange = world2base · T_1(q_1) · T_2(q_2) ··· T_N(q_N)     (a chain)

For a tree (``docs/trees.md``) module k's input frame is the output connector
``parent_connectors[k]`` of module ``parents[k]``, each module having one
distal transform per output connector, and each leaf has a flange.

and obtains the dynamics from the Lagrangian in its Jacobian form (Siciliano
et al. 2009, Sec. 7.1-7.2, the paper's [12])::

    M(q)       = Σ_b m_b Jv_bᵀ Jv_b + Jω_bᵀ I_b Jω_b
    c(q, dq)   = Σ_b m_b Jv_bᵀ (J̇v_b dq) + Jω_bᵀ (I_b J̇ω_b dq + ω_b × I_b ω_b)
    g(q)       = −Σ_b m_b Jv_bᵀ g₀
    tau        = M ddq + c + g + FJ ∘ dq                           (eq. (1))

where ``Jv_b`` is the Jacobian of body b's centre of mass, ``Jω_b`` its
angular Jacobian, ``I_b`` its inertia about the centre of mass in the world
frame and ``g₀`` the gravity vector in the world. ``J̇`` comes from analytic
derivatives of the joint axes and points, not from finite differences, and no
recursion over link velocities or forces is used, so the model is
algorithmically independent of both our Newton–Euler and Pinocchio's RNEA.

:meth:`ReferenceArm.pinocchio_model` is a second, separate construction: a
Pinocchio model built from the same raw geometry (not from a D-H table).

Frames (all 4×4 homogeneous transforms, ``parent2child`` is the pose of
``child`` expressed in ``parent``):

* ``world``: the assembly's world frame; ``Assembly.gravity`` is given in it.
* ``in_k``: input connector frame of module k (``world2in_0 = world2base``).
* ``pj_k``: the frame at the joint point PJ_k after the proximal transform and
  before the joint motion; it is fixed to the body *before* joint k. Its z
  axis is the joint axis.
* ``joint_k``: ``pj_k · J(q_k)``, the same point and axis, moved with the body
  driven by joint k (for a prismatic joint its origin is PJ_k + q_k z_k).
  These are the frames returned by :meth:`ReferenceArm.joint_frames`; they
  equal Pinocchio's ``data.oMi[k + 1]`` of :meth:`ReferenceArm.pinocchio_model`.
* ``out_k``: output connector frame of module k (= ``in_{k+1}``); the flange
  is ``out_{N-1}``. In a tree ``out_{k,c}`` is connector c of module k, and
  every leaf's ``out_{k,0}`` is a flange.

Bodies (notes, "Module geometry"): the proximal part of module 0 is fixed to
the base; body k (k = 0 … N−1) is the distal part of module k plus the
proximal part of module k+1, both described in ``out_k``, and is moved by
joint k (in a tree: all distal parts of module k, one per output connector,
plus the proximal parts of its children). Part inertias are about the connector-frame origin (Table III values
are solid cylinders about their ends); Steiner's theorem moves them to the
centre of mass.

Units are SI: m, rad, kg, kg·m², N, N·m, s.

:references: A. Giusti and M. Althoff, "Automatic Centralized Controller
    Design for Modular and Reconfigurable Robot Manipulators", IROS 2015;
    B. Siciliano et al., *Robotics: Modelling, Planning and Control*,
    Springer 2009, Ch. 7.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np

from modrobot_ros.assembly import Assembly
from modrobot_ros.errors import ModelError
from modrobot_ros.records import JointParams, JointType, PartParams

if TYPE_CHECKING:  # pinocchio is imported lazily, only by the Pinocchio helpers.
    import pinocchio


def rot_x(angle: float) -> np.ndarray:
    """Homogeneous rotation about x by ``angle`` (rad), counterclockwise."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0, 0.0], [0.0, c, -s, 0.0],
                     [0.0, s, c, 0.0], [0.0, 0.0, 0.0, 1.0]])


def rot_z(angle: float) -> np.ndarray:
    """Homogeneous rotation about z by ``angle`` (rad), counterclockwise."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0, 0.0], [s, c, 0.0, 0.0],
                     [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def trans_x(length: float) -> np.ndarray:
    """Homogeneous translation along x by ``length`` (m)."""
    t = np.eye(4)
    t[0, 3] = length
    return t


def trans_z(length: float) -> np.ndarray:
    """Homogeneous translation along z by ``length`` (m)."""
    t = np.eye(4)
    t[2, 3] = length
    return t


def proximal_transform(part: PartParams) -> np.ndarray:
    """``in2pj``: input connector frame to the joint frame at PJ (Table I).

    :param part: the module's proximal part.
    :return: 4×4 ``Rz(-δpl) Tz(-ppl) Tx(apl) Rx(αpl) Tz(npl)``.
    """
    return (rot_z(-part.delta) @ trans_z(-part.p) @ trans_x(part.a) @ rot_x(part.alpha)
            @ trans_z(part.n))


def distal_transform(part: PartParams) -> np.ndarray:
    """``joint2out``: moving joint frame at PJ to the output connector frame.

    :param part: the module's distal part.
    :return: 4×4 ``Tz(-pdl) Tx(adl) Rx(αdl) Tz(ndl) Rz(δdl)``.
    """
    return (trans_z(-part.p) @ trans_x(part.a) @ rot_x(part.alpha) @ trans_z(part.n)
            @ rot_z(part.delta))


def joint_transform(joint: JointParams, q: float) -> np.ndarray:
    """``pj2joint``: the joint motion J(q), including the zero offset δj.

    :param joint: the module's joint.
    :param q: joint position, rad (revolute) or m (prismatic).
    :return: 4×4 ``Rz(δj + q)`` or ``Rz(δj) Tz(q)``.
    """
    if joint.joint_type is JointType.REVOLUTE:
        return rot_z(joint.delta + q)
    return rot_z(joint.delta) @ trans_z(q)


def inertia_about_com(mass: float, com: np.ndarray, inertia_origin: np.ndarray) -> np.ndarray:
    """Steiner: the tensor about the centre of mass from the one about the origin.

    ``I_O = I_C + m (|r|² 1 − r rᵀ)``, all in the same frame.

    :param mass: kg.
    :param com: centre of mass r from the origin, m, shape (3,).
    :param inertia_origin: I_O, kg·m², shape (3, 3).
    :return: I_C, kg·m², shape (3, 3).
    """
    com = np.asarray(com, dtype=np.float64)
    return np.asarray(inertia_origin) - mass * (float(com @ com) * np.eye(3) - np.outer(com, com))


@dataclass(frozen=True)
class Body:
    """One moving rigid body of the chain at a configuration q.

    :ivar joint: index k of the joint that moves it (body k).
    :ivar mass: kg.
    :ivar com: centre of mass in the world frame, m, shape (3,).
    :ivar inertia: inertia about the centre of mass, expressed in the world
        frame, kg·m², shape (3, 3).
    """

    joint: int
    mass: float
    com: np.ndarray
    inertia: np.ndarray


@dataclass(frozen=True)
class ChainFrames:
    """World poses of every frame of the assembly at one configuration (4×4 each).

    :ivar world2in: input connector frame of each module.
    :ivar world2pj: frame at PJ_k before the joint motion (fixed to the parent's body).
    :ivar world2joint: frame at PJ_k after J(q_k) (moves with body k).
    :ivar world2out: output connector 0 frame of each module.
    :ivar world2outs: per module, the frames of all its output connectors
        (``world2outs[k][0] is world2out[k]``).
    """

    world2in: tuple[np.ndarray, ...]
    world2pj: tuple[np.ndarray, ...]
    world2joint: tuple[np.ndarray, ...]
    world2out: tuple[np.ndarray, ...]
    world2outs: tuple[tuple[np.ndarray, ...], ...] = ()


class ReferenceArm:
    """Kinematics and dynamics of a modular arm (a chain or a tree) from first principles.

    Everything is recomputed from ``q`` (and ``dq``) on each call; nothing is
    cached but the constant per-module transforms and body data. The cost is
    O(N²) small numpy operations per call, which is slow next to a recursive
    algorithm but fine for tests of up to a few dozen modules.

    Trees (``docs/trees.md``): module k's input frame is output connector
    ``parent_connectors[k]`` of module ``parents[k]``; body k is the union of
    *all* distal parts of module k (one per output connector, in that
    connector's frame) and the proximal parts of the modules plugged into
    them. A point fixed to body k moves with the joints on the path from the
    base to module k (its ancestors), which is all the Jacobians need.

    :param assembly: the modules, parents and connectors, base pose and gravity.
    """

    def __init__(self, assembly: Assembly) -> None:
        self.assembly = assembly
        modules = assembly.modules
        #: Number of joints (= modules) N.
        self.n = len(modules)
        #: Parent module of each module (-1 for module 0) and its output connector.
        self.parents = tuple(assembly.parents)
        self.connectors = tuple(assembly.parent_connectors)
        #: Modules nothing hangs on, in bus order: one flange each (output connector 0).
        self.leaves = tuple(k for k in range(self.n) if k not in set(self.parents))
        #: True where joint k is revolute, shape (N,).
        self.revolute = np.array(
            [m.joint.joint_type is JointType.REVOLUTE for m in modules], dtype=bool)
        #: Viscous friction FJ per joint, N·m·s/rad or N·s/m (Table II).
        self.friction = np.array([m.joint.friction for m in modules])
        self.world2base = np.array(assembly.world2base)
        #: Gravity g₀ in the world frame, m/s².
        self.g0 = np.array(assembly.gravity)
        #: ancestors[b, k]: joint k moves body b (k is b or on the path from the base to b).
        self.ancestors = np.zeros((self.n, self.n), dtype=bool)
        for b in range(self.n):
            k = b
            while k >= 0:
                self.ancestors[b, k] = True
                k = self.parents[k]
        self._in2pj = [proximal_transform(m.proximal) for m in modules]
        self._joint2outs = [[distal_transform(part) for part in m.outputs] for m in modules]
        self._joint2out = [outs[0] for outs in self._joint2outs]
        # Body k, described in joint_k's frame: every distal part of module k in
        # its connector frame, and every child's proximal part in the frame of
        # the connector it is plugged into (the two frames coincide).
        self._body_parts = [
            [(self._joint2outs[k][c], part) for c, part in enumerate(modules[k].outputs)]
            + [(self._joint2outs[k][c], modules[child].proximal)
               for child, (p, c) in enumerate(zip(self.parents, self.connectors)) if p == k]
            for k in range(self.n)]
        self._body_mass = np.zeros(self.n)
        self._body_com_joint = np.zeros((self.n, 3))
        self._body_inertia_joint = np.zeros((self.n, 3, 3))
        for k in range(self.n):
            mass = sum(part.mass for _, part in self._body_parts[k])
            if mass == 0.0:
                continue
            coms = [t[:3, :3] @ part.com + t[:3, 3] for t, part in self._body_parts[k]]
            com = sum(part.mass * c for (_, part), c in zip(self._body_parts[k], coms)) / mass
            inertia = np.zeros((3, 3))
            for (t, part), c in zip(self._body_parts[k], coms):
                # Steiner to the part's own centre of mass in its connector frame,
                # rotate into joint_k's axes, then Steiner out to the body's.
                r = t[:3, :3]
                i_c = r @ inertia_about_com(part.mass, part.com, part.inertia) @ r.T
                d = c - com
                inertia += i_c + part.mass * (float(d @ d) * np.eye(3) - np.outer(d, d))
            self._body_mass[k] = mass
            self._body_com_joint[k] = com
            self._body_inertia_joint[k] = inertia

    # ------------------------------------------------------------------ kinematics

    def _check(self, name: str, value: Sequence[float]) -> np.ndarray:
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape != (self.n,) or not np.all(np.isfinite(arr)):
            raise ModelError(
                f"{name} must be {self.n} finite numbers, got shape {arr.shape}: {value!r}")
        return arr

    def frames(self, q: Sequence[float]) -> ChainFrames:
        """World poses of all the assembly's frames (see the module docstring).

        :param q: joint positions, shape (N,), rad or m.
        :return: the frames.
        """
        q = self._check("q", q)
        world2in, world2pj, world2joint, world2outs = [], [], [], []
        for k, module in enumerate(self.assembly.modules):
            p = self.parents[k]
            world2in.append(self.world2base if p < 0 else world2outs[p][self.connectors[k]])
            world2pj.append(world2in[k] @ self._in2pj[k])
            world2joint.append(world2pj[k] @ joint_transform(module.joint, q[k]))
            world2outs.append(tuple(world2joint[k] @ t for t in self._joint2outs[k]))
        return ChainFrames(tuple(world2in), tuple(world2pj), tuple(world2joint),
                           tuple(outs[0] for outs in world2outs), tuple(world2outs))

    def joint_frames(self, q: Sequence[float]) -> list[np.ndarray]:
        """World poses ``world2joint_k`` of the N joint frames.

        Each is the frame at PJ_k *after* the joint motion J(q_k): its z axis
        is joint k's axis, it moves with body k, and for a prismatic joint its
        origin is PJ_k + q_k z_k (for a revolute joint, PJ_k itself).

        :param q: joint positions, shape (N,).
        :return: N 4×4 transforms.
        """
        return list(self.frames(q).world2joint)

    def module_input_frames(self, q: Sequence[float]) -> list[np.ndarray]:
        """World poses ``world2in_k`` of the N modules' input connector frames."""
        return list(self.frames(q).world2in)

    def module_output_frames(self, q: Sequence[float]) -> list[np.ndarray]:
        """World poses ``world2out_k`` of the N modules' output connector 0 frames."""
        return list(self.frames(q).world2out)

    def free_connector_frames(self, q: Sequence[float]) -> list[tuple[int, int, np.ndarray]]:
        """``(module, connector, world2out)`` of every output connector nothing is
        plugged into, in bus order of the module and then connector order."""
        taken = set(zip(self.parents, self.connectors))
        outs = self.frames(q).world2outs
        return [(k, c, t) for k in range(self.n) for c, t in enumerate(outs[k])
                if (k, c) not in taken]

    def flanges(self, q: Sequence[float]) -> list[np.ndarray]:
        """World poses of the flanges: output connector 0 of each leaf, in :attr:`leaves` order."""
        outs = self.frames(q).world2out
        return [outs[k] for k in self.leaves]

    def flange(self, q: Sequence[float], leaf: int | None = None) -> np.ndarray:
        """World pose ``world2flange`` of a leaf's flange (default: the first leaf;
        for a chain the output frame of module N−1)."""
        return self.frames(q).world2out[self.leaves[0] if leaf is None else leaf]

    def joint_axes(self, q: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
        """Points and unit directions of the joint axes in the world frame.

        :param q: joint positions, shape (N,).
        :return: ``(o, z)``, each shape (3, N): o[:, k] is PJ_k, z[:, k] the
            axis of joint k.
        """
        return self._axes(self.frames(q))

    @staticmethod
    def _axes(frames: ChainFrames) -> tuple[np.ndarray, np.ndarray]:
        # The pj frame is fixed to the parent's body, which is what the
        # derivative rules ż_k = ω_{parent} × z_k and ȯ_k = v_{parent}(o_k) assume.
        o = np.array([t[:3, 3] for t in frames.world2pj]).T
        z = np.array([t[:3, 2] for t in frames.world2pj]).T
        return o, z

    def _point_jacobian(self, point: np.ndarray, k: int, o: np.ndarray,
                        z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Linear and angular Jacobians (3×N each) of a point fixed to body k."""
        moved = self.ancestors[k]
        lever = np.cross(z.T, (point[:, None] - o).T).T
        jv = np.where(moved & self.revolute, lever, np.where(moved, z, 0.0))
        jw = np.where(moved & self.revolute, z, 0.0)
        return jv, jw

    def jacobian(self, q: Sequence[float], leaf: int | None = None) -> np.ndarray:
        """Geometric Jacobian of a flange origin in the world frame.

        Column k is ``[z_k × (p − o_k); z_k]`` for a revolute joint on the path
        to the leaf, ``[z_k; 0]`` for a prismatic one and zero for any other,
        with p the flange origin.

        :param q: joint positions, shape (N,).
        :param leaf: module index of the leaf (default: the first leaf).
        :return: 6×N, rows ``[v; ω]`` (linear first), m/s and rad/s per unit dq.
        """
        leaf = self.leaves[0] if leaf is None else leaf
        frames = self.frames(q)
        o, z = self._axes(frames)
        jv, jw = self._point_jacobian(frames.world2out[leaf][:3, 3], leaf, o, z)
        return np.vstack([jv, jw])

    # ------------------------------------------------------------------ bodies

    def _bodies(self, frames: ChainFrames) -> list[Body]:
        bodies = []
        for k in range(self.n):
            world2joint = frames.world2joint[k]
            r = world2joint[:3, :3]
            bodies.append(Body(joint=k, mass=float(self._body_mass[k]),
                               com=r @ self._body_com_joint[k] + world2joint[:3, 3],
                               inertia=r @ self._body_inertia_joint[k] @ r.T))
        return bodies

    def bodies(self, q: Sequence[float]) -> list[Body]:
        """The N moving bodies at ``q`` (body k moved by joint k).

        The fixed proximal part of module 0 is not listed: it does no work.

        :param q: joint positions, shape (N,).
        :return: N :class:`Body` records in the world frame.
        """
        return self._bodies(self.frames(q))

    def com_jacobians(self, q: Sequence[float]) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per body, the Jacobians ``(Jv_b, Jω_b)`` of its centre of mass.

        :param q: joint positions, shape (N,).
        :return: N pairs of 3×N arrays in the world frame.
        """
        frames = self.frames(q)
        o, z = self._axes(frames)
        return [self._point_jacobian(b.com, b.joint, o, z) for b in self._bodies(frames)]

    # ------------------------------------------------------------------ dynamics

    def dynamics_terms(self, q: Sequence[float],
                       dq: Sequence[float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """M(q), c(q, dq) = C(q, dq) dq and g(q) from one kinematic pass.

        J̇ is analytic. With ω_b the angular velocity of body b (ω = 0 for the
        base) and v_b(p) the velocity of a point p fixed to body b: the axis z_k
        and point o_k = PJ_k are fixed to the parent body π(k), so
        ż_k = ω_{π(k)} × z_k and ȯ_k = v_{π(k)}(o_k); then for a centre of mass
        p of a body b that joint k moves, d/dt[z_k × (p − o_k)] = ż_k × (p − o_k)
        + z_k × (ṗ − ȯ_k) (revolute), d/dt z_k = ż_k (prismatic).

        :param q: joint positions, shape (N,), rad or m.
        :param dq: joint velocities, shape (N,), rad/s or m/s.
        :return: ``(M, c, g)``: N×N kg·m² (or kg), N and N, N·m or N.
        """
        q = self._check("q", q)
        dq = self._check("dq", dq)
        frames = self.frames(q)
        o, z = self._axes(frames)
        n = self.n
        # Body angular velocities: omega[:, b] = Σ_{k moving b, revolute} z_k dq_k.
        omega = np.where(self.revolute, z * dq, 0.0) @ self.ancestors.T.astype(float)
        omega_parent = np.array([omega[:, p] if p >= 0 else np.zeros(3)
                                 for p in self.parents]).T
        dz = np.cross(omega_parent.T, z.T).T
        do = np.zeros((3, n))
        for k in range(n):
            if self.parents[k] >= 0:
                jv, _ = self._point_jacobian(o[:, k], self.parents[k], o, z)
                do[:, k] = jv @ dq
        M = np.zeros((n, n))
        c = np.zeros(n)
        g = np.zeros(n)
        for body in self._bodies(frames):
            k = body.joint
            if body.mass == 0.0:
                continue
            jv, jw = self._point_jacobian(body.com, k, o, z)
            dp = jv @ dq
            moved = self.ancestors[k]
            rev = moved & self.revolute
            r = body.com[:, None] - o
            djv = np.where(
                rev,
                np.cross(dz.T, r.T).T + np.cross(z.T, (dp[:, None] - do).T).T,
                np.where(moved, dz, 0.0))
            djw = np.where(rev, dz, 0.0)
            w = omega[:, k]
            inertia = body.inertia
            M += body.mass * jv.T @ jv + jw.T @ inertia @ jw
            c += (body.mass * jv.T @ (djv @ dq)
                  + jw.T @ (inertia @ (djw @ dq) + np.cross(w, inertia @ w)))
            g -= body.mass * jv.T @ self.g0
        return M, c, g

    def mass_matrix(self, q: Sequence[float]) -> np.ndarray:
        """M(q) = Σ_b m_b Jv_bᵀ Jv_b + Jω_bᵀ I_b Jω_b, shape (N, N)."""
        return self.dynamics_terms(q, np.zeros(self.n))[0]

    def coriolis(self, q: Sequence[float], dq: Sequence[float]) -> np.ndarray:
        """The Coriolis and centrifugal vector c(q, dq) = C(q, dq) dq, shape (N,)."""
        return self.dynamics_terms(q, dq)[1]

    def gravity(self, q: Sequence[float]) -> np.ndarray:
        """The gravity vector g(q) = −Σ_b m_b Jv_bᵀ g₀, N·m or N, shape (N,)."""
        return self.dynamics_terms(q, np.zeros(self.n))[2]

    def inverse_dynamics(self, q: Sequence[float], dq: Sequence[float],
                         ddq: Sequence[float]) -> np.ndarray:
        """tau = M(q) ddq + c(q, dq) + g(q) + FJ ∘ dq (eq. (1), viscous friction).

        :param q: joint positions, shape (N,).
        :param dq: joint velocities, shape (N,).
        :param ddq: joint accelerations, shape (N,), rad/s² or m/s².
        :return: joint torques/forces tau, shape (N,), N·m or N.
        """
        ddq = self._check("ddq", ddq)
        M, c, g = self.dynamics_terms(q, dq)
        return M @ ddq + c + g + self.friction * np.asarray(dq, dtype=np.float64)

    def kinetic_energy(self, q: Sequence[float], dq: Sequence[float]) -> float:
        """½ dqᵀ M(q) dq, J."""
        dq = self._check("dq", dq)
        return 0.5 * float(dq @ self.mass_matrix(q) @ dq)

    def potential_energy(self, q: Sequence[float]) -> float:
        """Gravitational potential −Σ_b m_b g₀ᵀ p_b relative to the world origin, J."""
        return -sum(b.mass * float(self.g0 @ b.com) for b in self.bodies(q))

    # ------------------------------------------------------------------ Pinocchio

    def flange_names(self) -> list[str]:
        """Flange names of ``docs/trees.md``: ``flange`` for one leaf, else ``flange_<k+1>``."""
        if len(self.leaves) == 1:
            return ["flange"]
        return [f"flange_{k + 1}" for k in self.leaves]

    def pinocchio_model(self) -> "pinocchio.Model":
        """A Pinocchio model built directly from the raw module geometry.

        Joint k is a ``JointModelRZ`` or ``JointModelPZ`` under the joint of
        its parent module, placed at ``joint2out_{p,c} · in2pj_k · Rz(δj_k)``
        in the parent's joint frame (p = parents[k], c its connector;
        ``world2base · in2pj_0 · Rz(δj_0)`` for module 0, so that the universe
        frame is the world). Each part's inertia is converted from its
        connector frame (about the origin) to about its centre of mass, wrapped
        in ``pin.Inertia`` and moved into joint k's frame by ``SE3.act``;
        Pinocchio adds the parts of a body itself. One frame per leaf at its
        output connector 0, named by :meth:`flange_names`. ``model.gravity``
        is ``Assembly.gravity``.

        :return: a fresh ``pinocchio.Model``; make a ``Data`` per use.
        """
        import pinocchio as pin

        modules = self.assembly.modules
        model = pin.Model()
        model.name = "reference_arm"
        joint_ids: list[int] = []
        for k, module in enumerate(modules):
            p = self.parents[k]
            parent = joint_ids[p] if p >= 0 else 0
            parent2in = self._joint2outs[p][self.connectors[k]] if p >= 0 else self.world2base
            placement = parent2in @ self._in2pj[k] @ rot_z(module.joint.delta)
            joint_model = pin.JointModelRZ() if self.revolute[k] else pin.JointModelPZ()
            joint_id = model.addJoint(parent, joint_model, pin.SE3(placement), f"joint_{k}")
            joint_ids.append(joint_id)
            for joint2out, part in self._body_parts[k]:
                inertia_out = pin.Inertia(
                    part.mass, np.array(part.com),
                    inertia_about_com(part.mass, part.com, part.inertia))
                model.appendBodyToJoint(joint_id, pin.SE3(joint2out).act(inertia_out),
                                        pin.SE3.Identity())
        for name, k in zip(self.flange_names(), self.leaves):
            model.addFrame(pin.Frame(name, joint_ids[k], pin.SE3(self._joint2out[k]),
                                     pin.FrameType.OP_FRAME))
        model.gravity = pin.Motion(np.concatenate([self.g0, np.zeros(3)]))
        return model

    def pinocchio_inverse_dynamics(self, q: Sequence[float], dq: Sequence[float],
                                   ddq: Sequence[float]) -> np.ndarray:
        """``pin.rnea`` on :meth:`pinocchio_model` plus the viscous friction FJ ∘ dq.

        Builds a fresh model and data on each call (slow, but nothing is shared).

        :return: tau, shape (N,), N·m or N.
        """
        import pinocchio as pin

        q, dq, ddq = (self._check(name, v) for name, v in (("q", q), ("dq", dq), ("ddq", ddq)))
        model = self.pinocchio_model()
        return pin.rnea(model, model.createData(), q, dq, ddq) + self.friction * dq
