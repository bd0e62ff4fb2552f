"""The paper's recursive Newton–Euler NE_mod on the extended D-H model, in numpy.

Giusti & Althoff 2015, Sec. III-B and III-C: ``u = NE_mod(q, dq, ddq, ModRob)``
with the recursive N-E algorithm of Siciliano et al. (the paper's [12],
Sec. 7.5) without motor inertia, plus viscous friction ``FJ * dq``.

Everything is expressed in the D-H frame of each link (origin D_i = the frame
origin, axes of frame i). The recursions run over the tree of D-H rows
(``DHLink.parent_frame``, ``docs/trees.md``): the forward pass takes each row's
motion from the frame it starts at, the backward pass adds the wrenches of all
rows leaving a frame, and the joint of a branching module collects the torques
of all the rows it moves. A chain is the tree with one row per frame. Link ``i`` is moved by the joint on z_{i-1}, whose
axis passes through the origin of frame ``i-1``. The vector from frame ``i-1``
to frame ``i`` is taken from ``A_i^{i-1}(q)`` at every state, so prismatic joints
are handled exactly (notes, item 6). Inertia tensors are about the centre of
mass (notes, item 5). Gravity enters as a base acceleration ``a_0 = -g``.

This implementation is the readable reference; the controllers use the
Pinocchio model in :mod:`modrobot_ros.model`.
"""

from __future__ import annotations

import numpy as np

from modrobot_ros.records import JointType
from modrobot_ros.synthesis import DHModel

_EZ = np.array([0.0, 0.0, 1.0])
_REVOLUTE = JointType.REVOLUTE.value
_PRISMATIC = JointType.PRISMATIC.value


def rnea(dh: DHModel, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, *,
         gravity: np.ndarray | None = None, friction: bool = True) -> np.ndarray:
    """NE_mod(q, dq, ddq): joint efforts for a motion.

    :param dh: the synthesised model.
    :param q: joint positions, shape (N,), rad or m.
    :param dq: joint velocities, shape (N,).
    :param ddq: joint accelerations, shape (N,).
    :param gravity: gravity in the world frame, m/s²; default ``dh.gravity``.
    :param friction: add the viscous friction ``FJ * dq``.
    :return: tau, shape (N,), N·m or N.
    :raises ModelError: if a vector has the wrong shape or is not finite.
    """
    q = dh.check_q(q)
    dq = dh.check_q(dq, "dq")
    ddq = dh.check_q(ddq, "ddq")
    g_world = dh.gravity if gravity is None else np.asarray(gravity, dtype=np.float64)
    links = dh.links
    count = len(links)
    transforms = [link.transform(q[link.joint] if link.joint >= 0 else 0.0) for link in links]

    # Forward recursion over the tree: row j takes the motion of the frame it
    # starts from (frame_motion[link.parent_frame]) to frame j + 1. Rows are in
    # bus order, so a parent frame is always done before its children.
    zero = np.zeros(3)
    a_0 = -(dh.world2base[:3, :3].T @ g_world)  # a_0 = -g, in frame 0
    frame_motion = [(zero, zero, a_0)]
    acc_com = []
    for link, t in zip(links, transforms):
        w, dw, acc = frame_motion[link.parent_frame]
        rot, r = t[:3, :3], t[:3, 3]
        if link.joint_type == _REVOLUTE:
            j = link.joint
            w_new = w + dq[j] * _EZ
            dw = dw + ddq[j] * _EZ + dq[j] * np.cross(w, _EZ)
            w = w_new
            acc = acc + np.cross(dw, r) + np.cross(w, np.cross(w, r))
        elif link.joint_type == _PRISMATIC:
            j = link.joint
            acc = (acc + np.cross(dw, r) + np.cross(w, np.cross(w, r))
                   + 2.0 * dq[j] * np.cross(w, _EZ) + ddq[j] * _EZ)
        else:
            acc = acc + np.cross(dw, r) + np.cross(w, np.cross(w, r))
        # Express the link's motion in its own frame j + 1.
        w, dw, acc = rot.T @ w, rot.T @ dw, rot.T @ acc
        c = link.com
        acc_com.append(acc + np.cross(dw, c) + np.cross(w, np.cross(w, c)))
        frame_motion.append((w, dw, acc))

    # Backward recursion: the wrench (f, n) that row j's parent exerts on it, in
    # frame j + 1 about its origin, collects the wrenches of the rows that start
    # at frame j + 1 (its children in the tree), which are done first.
    # -0.0 is the additive identity (-0.0 + x == x bit for bit, also for x = ±0.0),
    # so a joint that moves one row gets exactly that row's value, as in a chain.
    tau = np.full(dh.nq, -0.0)
    forces: list[np.ndarray | None] = [None] * count
    moments: list[np.ndarray | None] = [None] * count
    for i in range(count - 1, -1, -1):
        link = links[i]
        w, dw, _ = frame_motion[i + 1]
        c = link.com
        f_c = link.mass * acc_com[i]
        inertia = link.inertia_com
        n = inertia @ dw + np.cross(w, inertia @ w) + np.cross(c, f_c)
        f = f_c
        for child in dh.child_links(i + 1):
            # Wrench of the child row, moved from its frame to frame i + 1 (about O_{i+1}).
            t_child = transforms[child]
            f_child = t_child[:3, :3] @ forces[child]
            n = n + t_child[:3, :3] @ moments[child] + np.cross(t_child[:3, 3], f_child)
            f = f + f_child
        forces[i], moments[i] = f, n
        if link.joint >= 0:
            # The joint acts on z of the parent frame through its origin: express
            # the wrench there. Several rows leave a branching module's PJ frame
            # (one per output connector): their torques on its joint add.
            t = transforms[i]
            f_prev = t[:3, :3] @ f
            if link.joint_type == _REVOLUTE:
                tau[link.joint] += (t[:3, :3] @ n + np.cross(t[:3, 3], f_prev))[2]
            else:
                tau[link.joint] += f_prev[2]
    if friction:
        tau = tau + dh.friction * dq
    return tau


def gravity(dh: DHModel, q: np.ndarray) -> np.ndarray:
    """g(q) = NE_mod(q, 0, 0) (Sec. III-C)."""
    zero = np.zeros(dh.nq)
    return rnea(dh, q, zero, zero)


def mass_matrix(dh: DHModel, q: np.ndarray) -> np.ndarray:
    """M(q), column j = NE_mod(q, 0, e_j) without gravity (N calls, O(N²))."""
    zero = np.zeros(dh.nq)
    no_g = np.zeros(3)
    m = np.empty((dh.nq, dh.nq))
    for j in range(dh.nq):
        e = np.zeros(dh.nq)
        e[j] = 1.0
        m[:, j] = rnea(dh, q, zero, e, gravity=no_g, friction=False)
    return m


def coriolis(dh: DHModel, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """C(q, dq) dq = NE_mod(q, dq, 0) without gravity and friction."""
    return rnea(dh, q, dq, np.zeros(dh.nq), gravity=np.zeros(3), friction=False)


def forward_dynamics(dh: DHModel, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """ddq solving M(q) ddq + C dq + FJ dq + g(q) = tau."""
    tau = dh.check_q(tau, "tau")
    bias = rnea(dh, q, dq, np.zeros(dh.nq))
    return np.linalg.solve(mass_matrix(dh, q), tau - bias)
