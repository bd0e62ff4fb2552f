"""Seeded random module records for tests (valid by construction).

Every function takes a ``numpy.random.Generator`` so a failing case can be
replayed from its seed.
"""

from __future__ import annotations

import numpy as np

from modrobot_ros.records import JointParams, JointType, ModuleRecord, PartParams


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation matrix (QR of a Gaussian matrix)."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q @ np.diag(np.sign(np.diag(r)))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def random_inertia_about_origin(rng: np.random.Generator, mass: float,
                                com: np.ndarray) -> np.ndarray:
    """A physically valid tensor about the connector origin for ``mass`` at ``com``.

    Principal moments about the centre of mass are drawn so that the triangle
    inequality holds with margin, rotated randomly, then shifted by Steiner.
    """
    if mass == 0.0:
        return np.zeros((3, 3))
    # I1 = m(b²+c²)/5-style moments of a random box-like body keep I1+I2 >= I3.
    half = rng.uniform(0.01, 0.1, size=3)
    b2 = half ** 2
    moments = mass / 3.0 * np.array([b2[1] + b2[2], b2[0] + b2[2], b2[0] + b2[1]])
    r = random_rotation(rng)
    i_c = r @ np.diag(moments) @ r.T
    return i_c + mass * (float(com @ com) * np.eye(3) - np.outer(com, com))


def random_part(rng: np.random.Generator, *, zero_mass: bool = False) -> PartParams:
    """A random part: lengths within ±0.2 m, angles within ±π, mass 0.1 to 2 kg."""
    mass = 0.0 if zero_mass else float(rng.uniform(0.1, 2.0))
    com = rng.uniform(-0.1, 0.1, size=3)
    return PartParams(
        a=float(rng.uniform(-0.2, 0.2)), alpha=float(rng.uniform(-np.pi, np.pi)),
        p=float(rng.uniform(-0.2, 0.2)), n=float(rng.uniform(-0.2, 0.2)),
        delta=float(rng.uniform(-np.pi, np.pi)), mass=mass, com=com,
        inertia=random_inertia_about_origin(rng, mass, com))


def random_joint(rng: np.random.Generator, joint_type: JointType | None = None) -> JointParams:
    """A random joint with plausible limits."""
    if joint_type is None:
        joint_type = JointType.REVOLUTE if rng.random() < 0.6 else JointType.PRISMATIC
    lo = float(rng.uniform(-3.0, -0.5)) if joint_type is JointType.REVOLUTE else float(
        rng.uniform(-0.3, -0.05))
    return JointParams(joint_type=joint_type, delta=float(rng.uniform(-np.pi, np.pi)),
                       friction=float(rng.uniform(0.0, 5.0)), position_min=lo,
                       position_max=-lo, velocity_max=float(rng.uniform(0.5, 5.0)),
                       effort_max=float(rng.uniform(1.0, 100.0)))


def random_module(rng: np.random.Generator, *, uid: int | None = None,
                  joint_type: JointType | None = None) -> ModuleRecord:
    """A random valid module record."""
    if uid is None:
        uid = int(rng.integers(0, 2**63)) * 2 + int(rng.integers(0, 2))
    name_len = int(rng.integers(1, 17))
    alphabet = list("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-.")
    type_name = "".join(rng.choice(alphabet, size=name_len))
    return ModuleRecord(uid=uid, type_name=type_name, proximal=random_part(rng),
                        joint=random_joint(rng, joint_type), distal=random_part(rng))
