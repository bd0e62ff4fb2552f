"""Seeded random module records and chains for tests (valid by construction).

Every function takes a ``numpy.random.Generator`` so a failing case can be
replayed from its seed. :func:`random_chain` controls how consecutive joint
axes relate (skew, intersecting, parallel, antiparallel, coincident), the
special cases of the extended D-H convention (Giusti & Althoff 2015,
Sec. III-A), by constraining the parts on either side of each connection.
:func:`random_tree` does the same for trees of modules with several output
connectors (``docs/trees.md``), each connection with its own axis case.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

from modrobot_ros.assembly import Assembly
from modrobot_ros.records import JointParams, JointType, ModuleRecord, PartParams
from reference_model import distal_transform, proximal_transform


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


# --------------------------------------------------------------------------- chains

#: How the axes of two consecutive joints k−1 and k may relate (Sec. III-A's
#: cases): ``generic`` skew lines, ``intersecting`` (not parallel),
#: ``parallel`` and ``antiparallel`` (distinct lines), ``coincident`` (the same
#: line, either direction).
CONNECTION_KINDS = ("generic", "intersecting", "parallel", "antiparallel", "coincident")

#: Smallest angle between the axes of a ``generic`` or ``intersecting``
#: connection, rad, so that "not parallel" is far from any tolerance.
MIN_AXIS_ANGLE = 0.3
#: Smallest distance between the axes of a ``generic``, ``parallel`` or
#: ``antiparallel`` connection, m, so that "not intersecting" is unambiguous.
MIN_AXIS_DISTANCE = 0.02

def _wrap(angle: float) -> float:
    """``angle`` wrapped to [−π, π)."""
    return float((angle + np.pi) % (2.0 * np.pi) - np.pi)


def _random_geometry(rng: np.random.Generator) -> dict[str, float]:
    """Random part geometry in the ranges of :func:`random_part`."""
    return {"a": float(rng.uniform(-0.2, 0.2)), "alpha": float(rng.uniform(-np.pi, np.pi)),
            "p": float(rng.uniform(-0.2, 0.2)), "n": float(rng.uniform(-0.2, 0.2)),
            "delta": float(rng.uniform(-np.pi, np.pi))}


def axis_relation(distal: PartParams, proximal: PartParams) -> tuple[float, float]:
    """Cosine of the angle and distance between two consecutive joint axes.

    The axes are joint k−1's (of the module owning ``distal``) and joint k's
    (of the module owning ``proximal``), compared in joint frame k−1. Neither
    q_{k−1} nor δj_{k−1} matters: they rotate about, or slide along, axis
    k−1 itself.

    :param distal: distal part of module k−1.
    :param proximal: proximal part of module k.
    :return: ``(cos θ, distance)``; for parallel axes the distance is the one
        between the two lines, m.
    """
    joint2pj = distal_transform(distal) @ proximal_transform(proximal)
    t, u = joint2pj[:3, 3], joint2pj[:3, 2]
    normal = np.cross([0.0, 0.0, 1.0], u)
    if np.linalg.norm(normal) > 1e-9:
        return float(u[2]), float(abs(t @ normal) / np.linalg.norm(normal))
    return float(u[2]), float(np.hypot(t[0], t[1]))


def _constrain(rng: np.random.Generator, kind: str, d: dict[str, float],
               p: dict[str, float]) -> None:
    """Overwrite distal ``d`` (module k−1) and proximal ``p`` (module k) geometry.

    From joint frame k−1 to PJ_k the parts compose to
    ``Tz(-pd) Tx(ad) Rx(αd) Tz(nd − pp) Rz(β) Tx(ap) Rx(αp) Tz(np)`` with
    β = δd − δp, so axis k has direction ``Rx(αd) Rz(β) Rx(αp) e_z`` and,
    when it is ±e_z, lateral offset ``(ad + ap cos β, −sin αd (nd − pp)
    + ap sin β cos αd)`` from axis k−1. The constraints below follow.
    """
    if kind == "generic":
        return
    if kind == "intersecting":
        # No common-normal offsets; then axis k passes through a point of axis
        # k−1 if the z step between them is zero or taken along axis k−1.
        d["a"] = p["a"] = 0.0
        if rng.random() < 0.5:
            p["p"] = d["n"]
        else:
            d["alpha"] = float(rng.choice([0.0, np.pi]))
        return
    # s is the angle between the axes: 0 (parallel) or π (antiparallel).
    if kind == "coincident":
        s = float(rng.choice([0.0, np.pi]))
    else:
        s = 0.0 if kind == "parallel" else np.pi
    variant = int(rng.integers(3))
    if variant == 0:
        # β = 0: Rx(αd) Rx(αp) = Rx(αd + αp) with αd + αp = s.
        p["delta"] = d["delta"]
        p["alpha"] = _wrap(s - d["alpha"])
    elif variant == 1:
        # β = π: Rx(αd) Rz(π) Rx(αp) = Rz(π) Rx(αp − αd) with αp − αd = s.
        p["delta"] = _wrap(d["delta"] - np.pi)
        p["alpha"] = _wrap(d["alpha"] + s)
    else:
        # αd, αp ∈ {0, π}: every factor keeps e_z on ±e_z, whatever β is.
        d["alpha"] = float(rng.choice([0.0, np.pi]))
        p["alpha"] = _wrap(s - d["alpha"])
    if kind == "coincident":
        if variant == 2:
            d["a"] = p["a"] = 0.0
        else:
            p["a"] = -d["a"] if variant == 0 else d["a"]
            p["p"] = d["n"]


def _acceptable(kind: str, distal: PartParams, proximal: PartParams) -> bool:
    cos_angle, distance = axis_relation(distal, proximal)
    if kind in ("generic", "intersecting") and abs(cos_angle) > np.cos(MIN_AXIS_ANGLE):
        return False
    return not (kind in ("generic", "parallel", "antiparallel") and distance < MIN_AXIS_DISTANCE)


def _connection_kinds(rng: np.random.Generator, connections: str | Sequence[str] | None,
                      n: int) -> list[str]:
    """The ``n − 1`` connection kinds of :func:`random_chain` / :func:`random_tree`."""
    if connections is None:
        kinds = [str(k) for k in rng.choice(CONNECTION_KINDS, size=n - 1)]
    elif isinstance(connections, str):
        kinds = [connections] * (n - 1)
    else:
        kinds = list(connections)
    if len(kinds) != n - 1 or not set(kinds) <= set(CONNECTION_KINDS):
        raise ValueError(f"connections (={connections!r}) must be one of {CONNECTION_KINDS} "
                         f"or a list of {n - 1} of them")
    return kinds


def _connect(rng: np.random.Generator, kind: str, distal: PartParams,
             proximal: PartParams) -> tuple[PartParams, PartParams]:
    """``distal`` and ``proximal`` with their geometry redrawn to make a ``kind`` connection.

    Masses, centres of mass and inertias are kept.
    """
    for _ in range(10_000):
        d, p = _random_geometry(rng), _random_geometry(rng)
        _constrain(rng, kind, d, p)
        new_distal = dataclasses.replace(distal, **d)
        new_proximal = dataclasses.replace(proximal, **p)
        if _acceptable(kind, new_distal, new_proximal):
            return new_distal, new_proximal
    raise RuntimeError(f"could not draw a {kind!r} connection")  # pragma: no cover


def random_world2base(rng: np.random.Generator) -> np.ndarray:
    """A random base pose: uniform rotation, translation within ±1 m."""
    world2base = np.eye(4)
    world2base[:3, :3] = random_rotation(rng)
    world2base[:3, 3] = rng.uniform(-1.0, 1.0, size=3)
    return world2base


def random_gravity(rng: np.random.Generator, *, magnitude: float = 9.81) -> np.ndarray:
    """Gravity of ``magnitude`` m/s² along a uniformly random world direction."""
    direction = rng.normal(size=3)
    return magnitude * direction / np.linalg.norm(direction)


def random_chain(rng: np.random.Generator, n: int, *,
                 connections: str | Sequence[str] | None = None,
                 joint_types: JointType | Sequence[JointType] | None = None,
                 random_mount: bool = True) -> Assembly:
    """A random serial chain of ``n`` valid modules with controlled axis cases.

    Every module starts as :func:`random_module` (non-zero δ offsets, twists
    anywhere in [−π, π), so |α| > π/2 about half the time). Then, for each
    connection k = 1 … n−1, the geometry (a, α, p, n, δ) of module k−1's
    distal part and module k's proximal part is redrawn and constrained to
    the requested :data:`CONNECTION_KINDS` entry; masses, centres of mass and
    inertias are kept. ``generic`` and ``intersecting`` axes are at least
    :data:`MIN_AXIS_ANGLE` from parallel, ``generic``, ``parallel`` and
    ``antiparallel`` ones at least :data:`MIN_AXIS_DISTANCE` apart.

    :param rng: the random generator (seed it to replay a case).
    :param n: number of modules, >= 1.
    :param connections: one kind for every connection, or ``n − 1`` kinds in
        connection order, or ``None`` to draw each uniformly.
    :param joint_types: one type for every module, ``n`` types, or ``None``
        for a random mix (60 % revolute).
    :param random_mount: if true, a random :func:`random_world2base` and a
        random gravity direction with |g| = 9.81 m/s²; otherwise the identity
        and the default gravity.
    :return: the chain.
    :raises ValueError: on an unknown kind or a list of the wrong length.
    """
    if n < 1:
        raise ValueError(f"n (={n}) must be >= 1")
    kinds = _connection_kinds(rng, connections, n)
    if joint_types is None or isinstance(joint_types, (JointType, str)):
        types = [None if joint_types is None else JointType(joint_types)] * n
    else:
        types = [JointType(t) for t in joint_types]
        if len(types) != n:
            raise ValueError(f"joint_types has {len(types)} entries for {n} modules")
    modules: list[ModuleRecord] = []
    for joint_type in types:
        module = random_module(rng, joint_type=joint_type)
        while any(m.uid == module.uid for m in modules):
            module = random_module(rng, joint_type=joint_type)
        modules.append(module)
    for k, kind in enumerate(kinds, start=1):
        distal, proximal = _connect(rng, kind, modules[k - 1].distal, modules[k].proximal)
        modules[k - 1] = dataclasses.replace(modules[k - 1], distal=distal)
        modules[k] = dataclasses.replace(modules[k], proximal=proximal)
    if random_mount:
        return Assembly.chain(modules, world2base=random_world2base(rng),
                              gravity=random_gravity(rng))
    return Assembly.chain(modules)


def random_state(rng: np.random.Generator,
                 assembly: Assembly) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random ``(q, dq, ddq)`` of plausible size for each joint's type.

    Revolute: q in [−π, π) rad, dq within ±2 rad/s, ddq within ±5 rad/s²;
    prismatic: q within ±0.3 m, dq within ±0.5 m/s, ddq within ±2 m/s².
    """
    revolute = np.array([m.joint.joint_type is JointType.REVOLUTE for m in assembly.modules])
    n = len(assembly)
    q = np.where(revolute, rng.uniform(-np.pi, np.pi, n), rng.uniform(-0.3, 0.3, n))
    dq = np.where(revolute, rng.uniform(-2.0, 2.0, n), rng.uniform(-0.5, 0.5, n))
    ddq = np.where(revolute, rng.uniform(-5.0, 5.0, n), rng.uniform(-2.0, 2.0, n))
    return q, dq, ddq


# --------------------------------------------------------------------------- trees

def random_multi_output_module(rng: np.random.Generator, n_outputs: int, *,
                               uid: int | None = None,
                               joint_type: JointType | None = None) -> ModuleRecord:
    """A random valid module with ``n_outputs`` output connectors.

    The extra connectors get random geometry; about a third of them carry no
    mass (a library that puts the whole distal body into connector 0).
    """
    module = random_module(rng, uid=uid, joint_type=joint_type)
    extra = tuple(random_part(rng, zero_mass=bool(rng.random() < 1 / 3))
                  for _ in range(n_outputs - 1))
    return dataclasses.replace(module, extra_outputs=extra)


def _with_output(module: ModuleRecord, connector: int, part: PartParams) -> ModuleRecord:
    """``module`` with the distal part of output ``connector`` replaced by ``part``."""
    outputs = list(module.outputs)
    outputs[connector] = part
    return dataclasses.replace(module, distal=outputs[0], extra_outputs=tuple(outputs[1:]))


def random_tree(rng: np.random.Generator, n: int, *,
                connections: str | Sequence[str] | None = None,
                max_outputs: int = 3, random_mount: bool = True) -> Assembly:
    """A random tree of ``n`` valid modules, random branching, controlled axis cases.

    Each module has 1 output connector (probability 1/2) or 2 to
    ``max_outputs``. Modules are in bus order; module ``k >= 1`` hangs on a
    free output connector of an earlier module, drawn uniformly among all
    free ones (so trees range from chains to stars, and children sit on
    connectors 1, 2, … as well as 0). As in :func:`random_chain`, the geometry
    of the parent's distal part on that connector and the child's proximal
    part is then redrawn and constrained to a :data:`CONNECTION_KINDS` entry;
    free connectors keep their random geometry and their mass.

    :param rng: the random generator (seed it to replay a case).
    :param n: number of modules, >= 1.
    :param connections: one kind for every connection, ``n − 1`` kinds in bus
        order of the child, or ``None`` to draw each uniformly.
    :param max_outputs: most output connectors per module, 1 to 8.
    :param random_mount: random base pose and gravity direction, as in :func:`random_chain`.
    :return: the tree.
    :raises ValueError: on an unknown kind or a list of the wrong length.
    """
    if n < 1:
        raise ValueError(f"n (={n}) must be >= 1")
    if not 1 <= max_outputs <= 8:
        raise ValueError(f"max_outputs (={max_outputs}) must be 1 to 8")
    kinds = _connection_kinds(rng, connections, n)
    modules: list[ModuleRecord] = []
    for _ in range(n):
        outputs = 1 if max_outputs == 1 or rng.random() < 0.5 else int(
            rng.integers(2, max_outputs + 1))
        module = random_multi_output_module(rng, outputs)
        while any(m.uid == module.uid for m in modules):
            module = random_multi_output_module(rng, outputs)
        modules.append(module)
    parents, connectors = [-1], [0]
    for k in range(1, n):
        taken = set(zip(parents, connectors))
        free = [(p, c) for p in range(k) for c in range(modules[p].n_outputs)
                if (p, c) not in taken]
        p, c = free[int(rng.integers(len(free)))]
        parents.append(p)
        connectors.append(c)
        kind = kinds[k - 1]
        distal, proximal = _connect(rng, kind, modules[p].outputs[c], modules[k].proximal)
        modules[p] = _with_output(modules[p], c, distal)
        modules[k] = dataclasses.replace(modules[k], proximal=proximal)
    if random_mount:
        return Assembly.tree(modules, parents, connectors, world2base=random_world2base(rng),
                             gravity=random_gravity(rng))
    return Assembly.tree(modules, parents, connectors)
