"""An assembly: module records connected into a tree, plus mounting and gravity.

An :class:`Assembly` is a description, not a model: it only says which module
is bolted to which. Each module ``i`` has a parent index ``parents[i]``
(``-1`` for the base, the first module's input connector) and the output
connector ``parent_connectors[i]`` of that parent its input is plugged into
(always 0 on a single-output parent). Modules are in bus order: every parent
comes before its children, so the modules form a rooted tree with module 0 on
the base; a serial chain is the tree with ``parents[i] == i - 1`` (see
``docs/trees.md``).

Frames: ``base`` is ``world2base``, the pose of the first module's input frame
in the world frame. ``gravity`` is the gravitational acceleration in the world
frame, m/s² (default ``[0, 0, -9.81]``: world z up).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from modrobot_ros.errors import AssemblyError
from modrobot_ros.records import ModuleRecord

#: Default gravity in the world frame, m/s² (world z up).
DEFAULT_GRAVITY = (0.0, 0.0, -9.81)


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, dtype=np.float64)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, slots=True, eq=False)
class Assembly:
    """Module records in bus order (base first) and how they are connected.

    :ivar modules: the records, base first.
    :ivar parents: for each module the index of its parent module, ``-1`` for
        the module mounted on the base. Must satisfy ``parents[i] < i``.
    :ivar parent_connectors: for each module the output connector of its parent
        it hangs on (0 for the base module). At most one module per connector.
    :ivar world2base: 4×4 pose of the first module's input frame in the world.
    :ivar gravity: gravity vector in the world frame, m/s², shape (3,).
    """

    modules: tuple[ModuleRecord, ...]
    parents: tuple[int, ...] = ()
    parent_connectors: tuple[int, ...] = ()
    world2base: np.ndarray = field(default_factory=lambda: np.eye(4))
    gravity: np.ndarray = field(default_factory=lambda: np.array(DEFAULT_GRAVITY))

    def __post_init__(self) -> None:
        modules = tuple(self.modules)
        if not modules:
            raise AssemblyError("an assembly needs at least one module; the chain is empty")
        for i, m in enumerate(modules):
            if not isinstance(m, ModuleRecord):
                raise AssemblyError(f"module {i} is a {type(m).__name__}, expected a ModuleRecord")
        object.__setattr__(self, "modules", modules)
        parents = tuple(int(p) for p in self.parents) if self.parents else tuple(
            range(-1, len(modules) - 1))
        if len(parents) != len(modules):
            raise AssemblyError(
                f"parents has {len(parents)} entries for {len(modules)} modules")
        for i, p in enumerate(parents):
            if not -1 <= p < i:
                raise AssemblyError(
                    f"module {i} ({modules[i].uid_hex}) has parent {p}; a parent must come "
                    f"earlier in bus order (-1 for the base, 0..{i - 1})")
        if parents.count(-1) != 1:
            raise AssemblyError(f"exactly one module must sit on the base, got {parents.count(-1)}")
        object.__setattr__(self, "parents", parents)
        connectors = tuple(int(c) for c in self.parent_connectors) if self.parent_connectors \
            else (0,) * len(modules)
        if len(connectors) != len(modules):
            raise AssemblyError(
                f"parent_connectors has {len(connectors)} entries for {len(modules)} modules")
        taken: dict[tuple[int, int], int] = {}
        for i, (p, c) in enumerate(zip(parents, connectors)):
            if p < 0:
                if c != 0:
                    raise AssemblyError(
                        f"module {i} ({modules[i].uid_hex}) sits on the base, so its parent "
                        f"connector must be 0, got {c}")
                continue
            n_out = modules[p].n_outputs
            if not 0 <= c < n_out:
                raise AssemblyError(
                    f"module {i} ({modules[i].uid_hex}) hangs on output connector {c} of module "
                    f"{p} ({modules[p].uid_hex}), which has connectors 0..{n_out - 1}")
            if (p, c) in taken:
                raise AssemblyError(
                    f"modules {taken[(p, c)]} and {i} both hang on output connector {c} of "
                    f"module {p} ({modules[p].uid_hex}); a connector takes one module")
            taken[(p, c)] = i
        object.__setattr__(self, "parent_connectors", connectors)
        seen: dict[int, int] = {}
        for i, m in enumerate(modules):
            if m.uid in seen:
                raise AssemblyError(
                    f"modules {seen[m.uid]} and {i} share uid {m.uid_hex}; uids must be unique")
            seen[m.uid] = i
        base = np.asarray(self.world2base, dtype=np.float64)
        if base.shape != (4, 4) or not np.all(np.isfinite(base)):
            raise AssemblyError(f"world2base must be a finite 4x4 transform, got {base.tolist()}")
        r = base[:3, :3]
        if (np.max(np.abs(r.T @ r - np.eye(3))) > 1e-9 or abs(np.linalg.det(r) - 1.0) > 1e-9
                or np.max(np.abs(base[3] - [0, 0, 0, 1])) > 0):
            raise AssemblyError("world2base must be a rigid transform (orthonormal, det +1)")
        object.__setattr__(self, "world2base", _frozen(base))
        g = np.asarray(self.gravity, dtype=np.float64)
        if g.shape != (3,) or not np.all(np.isfinite(g)):
            raise AssemblyError(f"gravity must be three finite numbers, got {self.gravity!r}")
        object.__setattr__(self, "gravity", _frozen(g))

    @property
    def is_chain(self) -> bool:
        """True if every module hangs on output connector 0 of the one before it."""
        return all(p == i - 1 and c == 0
                   for i, (p, c) in enumerate(zip(self.parents, self.parent_connectors)))

    def children(self, index: int) -> list[tuple[int, int]]:
        """``(connector, child)`` pairs of module ``index``, by connector."""
        return sorted((c, i) for i, (p, c) in enumerate(zip(self.parents, self.parent_connectors))
                      if p == index)

    @property
    def leaves(self) -> tuple[int, ...]:
        """Indices of the modules nothing hangs on, in bus order (one flange each)."""
        has_child = set(self.parents)
        return tuple(i for i in range(len(self.modules)) if i not in has_child)

    def __len__(self) -> int:
        return len(self.modules)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Assembly):
            return NotImplemented
        return (self.modules == other.modules and self.parents == other.parents
                and self.parent_connectors == other.parent_connectors
                and bool(np.array_equal(self.world2base, other.world2base))
                and bool(np.array_equal(self.gravity, other.gravity)))

    __hash__ = None  # type: ignore[assignment]

    @classmethod
    def tree(cls, modules: Sequence[ModuleRecord], parents: Sequence[int],
             parent_connectors: Sequence[int] | None = None, *,
             world2base: np.ndarray | None = None,
             gravity: Sequence[float] = DEFAULT_GRAVITY) -> "Assembly":
        """A tree: ``modules`` in bus order, each hanging on ``parents[i]``'s connector
        ``parent_connectors[i]`` (all 0 when omitted)."""
        return cls(modules=tuple(modules), parents=tuple(parents),
                   parent_connectors=tuple(parent_connectors) if parent_connectors is not None
                   else (0,) * len(modules),
                   world2base=np.eye(4) if world2base is None else world2base,
                   gravity=np.asarray(gravity, dtype=np.float64))

    @classmethod
    def chain(cls, modules: Sequence[ModuleRecord], *, world2base: np.ndarray | None = None,
              gravity: Sequence[float] = DEFAULT_GRAVITY) -> "Assembly":
        """A serial chain of ``modules``, base first: each on connector 0 of the one before."""
        return cls.tree(modules, range(-1, len(modules) - 1), world2base=world2base,
                        gravity=gravity)
