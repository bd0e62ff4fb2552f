"""ChainAssembler: complete, scanning and fault verdicts from announcements alone."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from modrobot_ros import codec
from modrobot_ros.discovery import Announcement, BusState, ChainAssembler, configuration_id
from modrobot_ros.library import load_assembly
from modrobot_ros.sim_bus import SimBus
from random_modules import random_module

PAPER = "config/assemblies/paper_babac.yaml"


def fresh_bus() -> SimBus:
    return SimBus.from_file(PAPER)


def feed(assembler: ChainAssembler, anns, now: float) -> None:
    for a in anns:
        assembler.add(a, now)


def test_paper_chain_is_complete_and_matches_yaml() -> None:
    bus = fresh_bus()
    asm = ChainAssembler()
    feed(asm, bus.announcements(), 0.0)
    result = asm.evaluate(0.0)
    assert result.state is BusState.COMPLETE, result.message
    expected = load_assembly(PAPER)
    # The chain's records are the blobs' (float32) versions of the YAML records.
    assert [m.record for m in result.chain.modules] == [codec.quantize(m) for m in expected.modules]
    assert [m.record.type_name for m in result.chain.modules] == list("babac")
    assert result.chain.assembly().is_chain


@pytest.mark.parametrize("seed", range(5))
def test_arrival_order_does_not_matter(seed: int) -> None:
    bus = fresh_bus()
    anns = bus.announcements()
    order = np.random.default_rng(seed).permutation(len(anns))
    asm = ChainAssembler()
    feed(asm, [anns[i] for i in order], 0.0)
    result = asm.evaluate(0.0)
    assert result.state is BusState.COMPLETE
    reference = ChainAssembler()
    feed(reference, anns, 0.0)
    assert result.chain.configuration_id == reference.evaluate(0.0).chain.configuration_id


def test_configuration_id_changes_with_order_and_blobs() -> None:
    bus = fresh_bus()
    asm = ChainAssembler()
    feed(asm, bus.announcements(), 0.0)
    chain = asm.evaluate(0.0).chain
    base_id = chain.configuration_id
    assert base_id == configuration_id(chain.modules)  # deterministic
    swapped = list(chain.modules)
    swapped[1], swapped[2] = swapped[2], swapped[1]
    assert configuration_id(swapped) != base_id
    bus.unplug_tail()
    asm2 = ChainAssembler()
    feed(asm2, bus.announcements(), 0.0)
    assert asm2.evaluate(0.0).chain.configuration_id != base_id


def test_corrupt_blob_is_a_fault_naming_the_module() -> None:
    bus = fresh_bus()
    bus.corrupt(2)
    asm = ChainAssembler()
    feed(asm, bus.announcements(), 0.0)
    result = asm.evaluate(0.0)
    assert result.state is BusState.FAULT and result.chain is None
    uid = bus.modules[2].record.uid
    assert [f.uid for f in result.faults] == [uid]
    assert f"{uid:#018x}" in result.message and "CRC" in result.message
    bus.repair(2)
    feed(asm, bus.announcements(), 0.1)
    assert asm.evaluate(0.1).state is BusState.COMPLETE


def test_uid_mismatch_and_duplicate_position_are_faults() -> None:
    bus = fresh_bus()
    anns = bus.announcements()
    asm = ChainAssembler()
    feed(asm, [dataclasses.replace(anns[0], uid=anns[0].uid ^ 1)] + anns[1:], 0.0)
    result = asm.evaluate(0.0)
    assert result.state is BusState.FAULT and "blob holds uid" in result.message
    asm = ChainAssembler()
    other = random_module(np.random.default_rng(3), uid=12345)
    intruder = Announcement(uid=other.uid, position=1, has_successor=True,
                            blob=codec.encode(other), parent=0)
    feed(asm, anns + [intruder], 0.0)
    result = asm.evaluate(0.0)
    assert result.state is BusState.FAULT and "claim position 1" in result.message


def test_missing_module_scans_then_faults_after_settle_time() -> None:
    bus = fresh_bus()
    anns = bus.announcements()
    asm = ChainAssembler(settle_time=0.5, heartbeat_timeout=10.0)
    feed(asm, anns[:2] + anns[3:], 0.0)  # position 2 silent
    first = asm.evaluate(0.0)
    assert first.state is BusState.SCANNING and "position(s) [2]" in first.message
    late = asm.evaluate(0.6)
    assert late.state is BusState.FAULT and "incomplete chain" in late.message
    # A module whose successor never answers.
    asm = ChainAssembler(settle_time=0.5, heartbeat_timeout=10.0)
    feed(asm, anns[:3], 0.0)
    assert "successor" in asm.evaluate(0.0).message


def test_removed_tail_is_noticed_without_waiting_for_the_heartbeat() -> None:
    bus = fresh_bus()
    asm = ChainAssembler(heartbeat_timeout=10.0)
    feed(asm, bus.announcements(), 0.0)
    assert len(asm.evaluate(0.0).chain.modules) == 5
    bus.unplug_tail()
    feed(asm, bus.announcements(), 0.05)
    result = asm.evaluate(0.05)
    assert result.state is BusState.COMPLETE and len(result.chain.modules) == 4


def test_silent_modules_expire_and_plugged_module_appears() -> None:
    bus = fresh_bus()
    asm = ChainAssembler(heartbeat_timeout=1.0)
    feed(asm, bus.announcements(), 0.0)
    assert asm.evaluate(0.5).state is BusState.COMPLETE
    assert asm.evaluate(1.5).state is BusState.SCANNING  # everything went silent
    bus.plug("b")
    feed(asm, bus.announcements(), 2.0)
    result = asm.evaluate(2.0)
    assert result.state is BusState.COMPLETE and len(result.chain.modules) == 6


def test_clear_forgets_everything() -> None:
    asm = ChainAssembler()
    feed(asm, fresh_bus().announcements(), 0.0)
    asm.clear()
    assert asm.evaluate(0.0).state is BusState.SCANNING


def test_truncated_and_garbage_blobs_are_faults_not_crashes() -> None:
    anns = fresh_bus().announcements()
    rng = np.random.default_rng(0)
    for k in range(50):
        bad = dataclasses.replace(anns[0], blob=bytes(rng.integers(0, 256, int(rng.integers(0, 200)),
                                                                   dtype=np.uint8)))
        asm = ChainAssembler()
        feed(asm, [bad] + anns[1:], 0.0)
        assert asm.evaluate(0.0).state is BusState.FAULT
