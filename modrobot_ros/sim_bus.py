"""The simulated module bus: virtual modules plus the true arm they form (plain Python).

:class:`SimBus` holds the modules of an assembly file in bus order, each with
its blob, and the :class:`~modrobot_ros.simulation.SimulatedArm` they make.
It answers discovery with one :class:`~modrobot_ros.discovery.Announcement`
per module, positions given by the order of the daisy-chained enable line,
and supports the runtime changes a user makes with a screwdriver: unplug the
tail, plug a module in, and (for tests) a module whose blob is corrupt.

When the assembly changes, the arm is rebuilt from the new modules; the
joints that remain keep their position and velocity, a new joint starts at
rest at zero.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any, Mapping

import numpy as np

from modrobot_ros import codec
from modrobot_ros.assembly import Assembly
from modrobot_ros.discovery import Announcement
from modrobot_ros.errors import AssemblyError
from modrobot_ros.library import assembly_library, derived_uid, load_assembly, make_record
from modrobot_ros.model import RobotModel
from modrobot_ros.records import ModuleRecord
from modrobot_ros.simulation import SimulatedArm
from modrobot_ros.synthesis import synthesize


@dataclasses.dataclass
class VirtualModule:
    """One simulated module: its record, its stored blob and whether that blob is corrupt."""

    record: ModuleRecord
    blob: bytes
    corrupt: bool = False

    @property
    def stored_blob(self) -> bytes:
        """What the module sends: its blob, or a copy with one payload byte flipped."""
        if not self.corrupt:
            return self.blob
        bad = bytearray(self.blob)
        bad[len(bad) // 2] ^= 0xFF  # inside the payload: the CRC no longer matches
        return bytes(bad)


class SimBus:
    """Virtual modules and the arm they form.

    :param assembly: the initial modules, base pose and gravity.
    :param library: module types available to :meth:`plug` (type → YAML entry).
    :param arm_options: keyword arguments of :class:`SimulatedArm` (substep, noise, seed).
    """

    def __init__(self, assembly: Assembly, *, library: Mapping[str, Mapping[str, Any]] | None = None,
                 **arm_options: Any) -> None:
        self.library = dict(library or {})
        self.world2base = np.array(assembly.world2base)
        self.gravity = np.array(assembly.gravity)
        self._arm_options = arm_options
        self.modules = [VirtualModule(m, codec.encode(m)) for m in assembly.modules]
        self.arm = self._build_arm(None)

    @classmethod
    def from_file(cls, path: str | os.PathLike[str], **arm_options: Any) -> "SimBus":
        """Load an assembly file; its library provides the types :meth:`plug` can add."""
        assembly = load_assembly(path)
        return cls(assembly, library=assembly_library(path), **arm_options)

    @property
    def nq(self) -> int:
        return len(self.modules)

    @property
    def joint_names(self) -> list[str]:
        return self.arm.robot.joint_names

    def describe(self) -> str:
        types = "-".join(m.record.type_name for m in self.modules)
        return f"[{types}] ({self.nq} modules)"

    def assembly(self) -> Assembly:
        return Assembly.chain([m.record for m in self.modules], world2base=self.world2base,
                              gravity=self.gravity)

    def _build_arm(self, old: SimulatedArm | None, keep: list[int] | None = None) -> SimulatedArm:
        robot = RobotModel(synthesize(self.assembly()))
        arm = SimulatedArm(robot, **self._arm_options)
        if old is not None and keep is not None:
            # keep[i] is the old joint index of new joint i, or -1 for a new one.
            for i, k in enumerate(keep):
                if k >= 0:
                    arm.q[i], arm.dq[i] = old.q[k], old.dq[k]
        return arm

    def announcements(self) -> list[Announcement]:
        """What every module answers to a discovery request, in bus order."""
        last = len(self.modules) - 1
        return [Announcement(uid=m.record.uid, position=i, has_successor=i < last,
                             blob=m.stored_blob, parent=i - 1, parent_connector=0)
                for i, m in enumerate(self.modules)]

    def unplug_tail(self) -> str:
        """Remove the last module."""
        if len(self.modules) <= 1:
            raise AssemblyError("cannot unplug the last remaining module")
        gone = self.modules.pop()
        self.arm = self._build_arm(self.arm, list(range(len(self.modules))))
        return f"unplugged {gone.record.type_name} {gone.record.uid_hex}; now {self.describe()}"

    def plug(self, type_name: str, position: int = -1, uid: int | None = None) -> str:
        """Insert a module of ``type_name`` at ``position`` (-1 = after the tail)."""
        count = len(self.modules)
        pos = count if position < 0 else position
        if not 0 <= pos <= count:
            raise AssemblyError(f"position {position} is outside 0..{count}")
        if uid is None:
            used = {m.record.uid for m in self.modules}
            k = pos
            uid = derived_uid(type_name, k)
            while uid in used:
                k += 1000
                uid = derived_uid(type_name, k)
        record = make_record(self.library, type_name, uid)
        candidate = self.modules[:pos] + [VirtualModule(record, codec.encode(record))] + \
            self.modules[pos:]
        Assembly.chain([m.record for m in candidate])  # refuse duplicate uids before changing
        self.modules = candidate
        keep = list(range(pos)) + [-1] + list(range(pos, count))
        self.arm = self._build_arm(self.arm, keep)
        return f"plugged {type_name} {record.uid_hex} at position {pos}; now {self.describe()}"

    def _module_at(self, position: int) -> VirtualModule:
        if not 0 <= position < len(self.modules):
            raise AssemblyError(f"no module at position {position} (0..{len(self.modules) - 1})")
        return self.modules[position]

    def corrupt(self, position: int) -> str:
        """Make the blob of the module at ``position`` corrupt (its CRC fails)."""
        m = self._module_at(position)
        m.corrupt = True
        return f"corrupted the blob of {m.record.uid_hex} at position {position}"

    def repair(self, position: int) -> str:
        """Restore the blob of the module at ``position``."""
        m = self._module_at(position)
        m.corrupt = False
        return f"repaired the blob of {m.record.uid_hex} at position {position}"
