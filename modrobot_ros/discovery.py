"""Learning the assembled chain from module announcements (plain Python).

Giusti & Althoff 2015, Sec. III: after assembly, the central unit collects
every module's parameters and unique id and detects the configuration. The
bus backends (:mod:`modrobot_ros.bus`) turn whatever the wire carries into
:class:`Announcement` records; :class:`ChainAssembler` decides, from those
alone, whether a complete and valid chain is on the bus.

Order. Each announcement carries the module's position along the chain,
which a shared bus cannot reveal by itself: it comes from the daisy-chained
enable line (a module answers only once its predecessor enabled it), and
``has_successor`` tells whether anything is plugged into its output.

A chain is **complete** when positions ``0..K-1`` have all answered, each
exactly once, module ``K-1`` reports no successor, every blob decodes and
validates, each blob's uid matches the announced uid, and the records form a
valid :class:`~modrobot_ros.assembly.Assembly`. Anything else is either
*scanning* (still waiting, within ``settle_time``) or a *fault* naming the
module and the reason. A module silent for ``heartbeat_timeout`` is gone.
"""

from __future__ import annotations

import enum
import hashlib
from dataclasses import dataclass, field

from modrobot_ros import codec
from modrobot_ros.assembly import Assembly
from modrobot_ros.errors import AssemblyError, BlobError
from modrobot_ros.records import ModuleRecord


@dataclass(frozen=True, slots=True)
class Announcement:
    """One module's answer: who it is, where it sits, and its blob.

    :ivar uid: the id the module announced.
    :ivar position: place along the chain, 0 = on the base.
    :ivar has_successor: something is plugged into its output connector.
    :ivar blob: the raw parameter blob.
    :ivar parent: position of its parent, -1 for the base.
    :ivar parent_connector: the parent's output connector (0 for chains).
    """

    uid: int
    position: int
    has_successor: bool
    blob: bytes
    parent: int = -1
    parent_connector: int = 0


@dataclass(frozen=True, slots=True)
class DiscoveredModule:
    """A module of a complete chain: its announcement and decoded record."""

    record: ModuleRecord
    blob: bytes
    position: int
    parent: int
    parent_connector: int


def configuration_id(modules: list[DiscoveredModule] | tuple[DiscoveredModule, ...]) -> str:
    """16 hex digits of BLAKE2b over the ordered (parent, connector, blob) list."""
    h = hashlib.blake2b(digest_size=8)
    for m in modules:
        h.update(m.parent.to_bytes(4, "little", signed=True))
        h.update(m.parent_connector.to_bytes(1, "little"))
        h.update(len(m.blob).to_bytes(2, "little"))
        h.update(m.blob)
    return h.hexdigest()


@dataclass(frozen=True, slots=True)
class Chain:
    """A complete, valid chain as discovered on one bus.

    :ivar modules: base first.
    :ivar configuration_id: see :func:`configuration_id`.
    :ivar source: the bus backend name (``"topics"`` or ``"can"``).
    """

    modules: tuple[DiscoveredModule, ...]
    configuration_id: str
    source: str

    def assembly(self, *, world2base=None, gravity=None) -> Assembly:
        """The :class:`Assembly` of this chain (mounting and gravity are not on the bus)."""
        kwargs = {}
        if world2base is not None:
            kwargs["world2base"] = world2base
        if gravity is not None:
            kwargs["gravity"] = gravity
        return Assembly(modules=tuple(m.record for m in self.modules),
                        parents=tuple(m.parent for m in self.modules), **kwargs)


class BusState(enum.IntEnum):
    """Mirrors ``modrobot_msgs/BusStatus`` states."""

    SCANNING = 0
    COMPLETE = 1
    FAULT = 2


@dataclass(frozen=True, slots=True)
class ModuleFault:
    """Why one module (or the chain) is not usable."""

    uid: int
    position: int
    reason: str

    def __str__(self) -> str:
        return f"module {self.uid:#018x} at position {self.position}: {self.reason}"


@dataclass(frozen=True)
class Evaluation:
    """The verdict of :meth:`ChainAssembler.evaluate`."""

    state: BusState
    chain: Chain | None = None
    faults: tuple[ModuleFault, ...] = ()
    message: str = ""
    modules_seen: int = 0


@dataclass
class _Seen:
    announcement: Announcement
    last_heard: float


@dataclass
class ChainAssembler:
    """Collects announcements and decides what chain is on the bus.

    Time is passed in explicitly (seconds on any monotonic clock), so the
    logic is testable without a clock.

    :param source: the bus name recorded in the chain.
    :param heartbeat_timeout: a module silent this long is considered removed, s.
    :param settle_time: how long an incomplete chain may wait for a missing
        module before it is reported as a fault, s.
    """

    source: str = "topics"
    heartbeat_timeout: float = 1.0
    settle_time: float = 1.0
    _seen: dict[int, _Seen] = field(default_factory=dict)
    _decoded: dict[bytes, ModuleRecord | BlobError] = field(default_factory=dict)
    _incomplete_since: float | None = None

    def clear(self) -> None:
        """Forget every module (a rescan)."""
        self._seen.clear()
        self._incomplete_since = None

    def add(self, announcement: Announcement, now: float) -> None:
        """Record one announcement heard at time ``now``."""
        self._seen[announcement.uid] = _Seen(announcement, now)

    def expire(self, now: float) -> list[Announcement]:
        """Drop modules not heard for ``heartbeat_timeout``; return what was dropped."""
        gone = [uid for uid, s in self._seen.items() if now - s.last_heard > self.heartbeat_timeout]
        return [self._seen.pop(uid).announcement for uid in gone]

    def _drop_beyond_end(self) -> None:
        """Forget modules the enable line says are gone.

        When a module reports no successor, anything heard at a later position
        *before* that report has been unplugged: drop it now instead of
        waiting for its heartbeat to time out, so a removed tail is noticed at
        once (the controller holds without a model for milliseconds, not a
        heartbeat timeout).
        """
        ends = [s for s in self._seen.values() if not s.announcement.has_successor]
        if not ends:
            return
        end = min(ends, key=lambda s: s.announcement.position)
        stale = [uid for uid, s in self._seen.items()
                 if s.announcement.position > end.announcement.position
                 and s.last_heard < end.last_heard]
        for uid in stale:
            del self._seen[uid]

    def _decode(self, blob: bytes) -> ModuleRecord | BlobError:
        # Blobs repeat with every heartbeat: decode each distinct blob once.
        if blob not in self._decoded:
            if len(self._decoded) > 4096:
                self._decoded.clear()
            try:
                self._decoded[blob] = codec.decode(blob)
            except BlobError as err:
                self._decoded[blob] = err
        return self._decoded[blob]

    def evaluate(self, now: float) -> Evaluation:
        """The current verdict: scanning, complete (with the chain) or fault (with reasons)."""
        self.expire(now)
        self._drop_beyond_end()
        seen = [s.announcement for s in self._seen.values()]
        count = len(seen)
        if not seen:
            self._incomplete_since = None
            return Evaluation(BusState.SCANNING, message="no module answers", modules_seen=0)
        faults: list[ModuleFault] = []
        by_position: dict[int, list[Announcement]] = {}
        for ann in seen:
            by_position.setdefault(ann.position, []).append(ann)
        for pos, anns in sorted(by_position.items()):
            if len(anns) > 1:
                uids = ", ".join(f"{a.uid:#018x}" for a in anns)
                faults.append(ModuleFault(anns[0].uid, pos,
                                          f"{len(anns)} modules ({uids}) claim position {pos}"))
        records: dict[int, ModuleRecord] = {}
        for ann in seen:
            result = self._decode(ann.blob)
            if isinstance(result, BlobError):
                faults.append(ModuleFault(ann.uid, ann.position, f"bad blob: {result}"))
            elif result.uid != ann.uid:
                faults.append(ModuleFault(ann.uid, ann.position,
                                          f"announced uid {ann.uid:#018x} but its blob holds "
                                          f"uid {result.uid:#018x}"))
            else:
                records[ann.uid] = result
        if faults:
            return Evaluation(BusState.FAULT, faults=tuple(faults),
                              message="; ".join(str(f) for f in faults), modules_seen=count)
        positions = sorted(by_position)
        ends = [a for a in seen if not a.has_successor]
        missing = [p for p in range(positions[-1] + 1) if p not in by_position]
        last = by_position[positions[-1]][0]
        waiting = ""
        if missing:
            waiting = f"position(s) {missing} have not answered"
        elif last.has_successor:
            waiting = (f"module {last.uid:#018x} at position {last.position} reports a successor "
                       f"that has not answered")
        elif len(ends) > 1:
            early = [a for a in ends if a is not last]
            waiting = (f"module {early[0].uid:#018x} at position {early[0].position} reports no "
                       f"successor but positions continue to {last.position}")
        if waiting:
            if self._incomplete_since is None:
                self._incomplete_since = now
            if now - self._incomplete_since >= self.settle_time:
                fault = ModuleFault(last.uid, last.position, f"incomplete chain: {waiting}")
                return Evaluation(BusState.FAULT, faults=(fault,), message=str(fault),
                                  modules_seen=count)
            return Evaluation(BusState.SCANNING, message=f"scanning: {waiting}",
                              modules_seen=count)
        self._incomplete_since = None
        ordered = [by_position[p][0] for p in positions]
        modules = tuple(DiscoveredModule(record=records[a.uid], blob=bytes(a.blob),
                                         position=a.position, parent=a.parent,
                                         parent_connector=a.parent_connector) for a in ordered)
        chain = Chain(modules=modules, configuration_id=configuration_id(modules),
                      source=self.source)
        try:
            chain.assembly()
        except AssemblyError as err:
            fault = ModuleFault(ordered[0].uid, 0, f"the modules do not form a valid assembly: {err}")
            return Evaluation(BusState.FAULT, faults=(fault,), message=str(fault),
                              modules_seen=count)
        return Evaluation(BusState.COMPLETE, chain=chain,
                          message=f"{count} modules, configuration {chain.configuration_id}",
                          modules_seen=count)
