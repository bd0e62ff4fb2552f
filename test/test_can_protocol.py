"""The CAN protocol's plain-Python parts: checks, layouts, segmentation, scaling, bit lengths.

References are independent of the code under test: CRC catalogue check values
(the "reveng" CRC catalogue entries CRC-8/SAE-J1850, CRC-32/ISCSI, CRC-15/CAN),
bitwise CRC implementations written here, byte layouts written out by hand
from docs/can_protocol.md §5, and bit counts derived by hand in the comments.
"""

from __future__ import annotations

import itertools
import math
import struct

import numpy as np
import pytest

from modrobot_ros import can_protocol as cp
from modrobot_ros import codec
from modrobot_ros.library import load_assembly

PAPER = "config/assemblies/paper_babac.yaml"


def crc8_bitwise(data: bytes) -> int:
    """CRC-8/SAE-J1850 one bit at a time (poly 0x1D, init 0xFF, xorout 0xFF)."""
    crc = 0xFF
    for byte in data:
        for i in range(8):
            bit = (byte >> (7 - i)) & 1
            top = (crc >> 7) & 1
            crc = (crc << 1) & 0xFF
            if top ^ bit:
                crc ^= 0x1D
    return crc ^ 0xFF


def seal_by_hand(can_id: int, payload: bytes) -> bytes:
    return payload + bytes([crc8_bitwise(bytes([can_id >> 8, can_id & 0xFF]) + payload)])


# --- checks --------------------------------------------------------------------------

def test_crc_check_values_from_the_catalogue() -> None:
    assert cp.crc8(b"123456789") == 0x4B          # CRC-8/SAE-J1850
    assert cp.crc32c(b"123456789") == 0xE3069283  # CRC-32/ISCSI (Castagnoli)
    bits = [(b >> (7 - i)) & 1 for b in b"123456789" for i in range(8)]
    assert cp.crc15(bits) == 0x059E               # CRC-15/CAN


@pytest.mark.parametrize("seed", range(5))
def test_crc8_table_matches_bitwise(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(50):
        data = bytes(rng.integers(0, 256, int(rng.integers(0, 10)), dtype=np.uint8))
        assert cp.crc8(data) == crc8_bitwise(data)


SEALED_FRAMES = [
    # every sealed frame kind, as the controller and modules build them
    cp.encode_reset(5),
    cp.encode_node_command(cp.OP_ASSIGN, 1, 0),
    cp.encode_node_command(cp.OP_ENABLE_NEXT, 127, 15),
    cp.encode_node_command(cp.OP_INFO_REQ, 42, 7),
    cp.encode_blob_request(3, 9, 0, (1 << 23) - 1),
    cp.encode_info(5, cp.Info(True, False, 3, 178, 0xDEADBEEF)),
    cp.encode_heartbeat(9, cp.Heartbeat(False, True, 12, 200, 0x01020304)),
]


@pytest.mark.parametrize("can_id, data", SEALED_FRAMES)
def test_every_single_corrupted_byte_is_caught(can_id: int, data: bytes) -> None:
    # A degree-8 CRC detects every burst of <= 8 bits: each byte, each XOR value.
    assert cp.unseal(can_id, data) is not None
    for offset in range(len(data)):
        for flip in range(1, 256):
            bad = bytearray(data)
            bad[offset] ^= flip
            assert cp.unseal(can_id, bytes(bad)) is None, (offset, flip)


def test_seal_covers_the_identifier() -> None:
    can_id, data = cp.encode_info(5, cp.Info(True, False, 3, 178, 1))
    assert cp.unseal(can_id + 1, data) is None
    assert cp.decode_info(can_id + 1, data) is None


# --- layouts (docs/can_protocol.md §5) ----------------------------------------------------

def test_layout_sizes_fit_classic_frames() -> None:
    assert cp.CTRL_RESET.size + cp.CHECK_SIZE == 3
    assert cp.CTRL_NODE.size + cp.CHECK_SIZE == 4
    assert cp.CTRL_BLOB_REQ.size + cp.CHECK_SIZE == 8
    assert cp.INFO.size + cp.CHECK_SIZE == 8
    assert cp.HEARTBEAT.size + cp.CHECK_SIZE == 8
    assert cp.ASSIGN_UID.size == cp.FEEDBACK.size == 8
    assert cp.SYNC.size == 1 and cp.EFFORT.size == 2


def test_ctrl_frames_byte_by_byte() -> None:
    assert cp.encode_reset(6) == (0x600, seal_by_hand(0x600, bytes([0x01, 6])))
    assert cp.encode_node_command(cp.OP_ASSIGN, 3, 7) == (
        0x600, seal_by_hand(0x600, bytes([0x02, 3, 7])))
    assert cp.encode_node_command(cp.OP_ENABLE_NEXT, 2, 7)[1][:3] == bytes([0x03, 2, 7])
    assert cp.encode_node_command(cp.OP_INFO_REQ, 2, 7)[1][:3] == bytes([0x04, 2, 7])
    # mask 0x0A0B0C little-endian after first segment 4
    assert cp.encode_blob_request(9, 1, 4, 0x0A0B0C) == (
        0x600, seal_by_hand(0x600, bytes([0x05, 9, 1, 4, 0x0C, 0x0B, 0x0A])))


def test_info_and_heartbeat_byte_by_byte() -> None:
    can_id, data = cp.encode_info(5, cp.Info(has_successor=True, enable_out=False, session=3,
                                             length=178, fingerprint=0x11223344))
    # flags: bit 0 successor, session 3 in bits 4-7 -> 0x31; 178 = 0x00b2 LE
    assert can_id == 0x585
    assert data == seal_by_hand(0x585, bytes([0x31, 0xB2, 0x00, 0x44, 0x33, 0x22, 0x11]))
    can_id, data = cp.encode_heartbeat(9, cp.Heartbeat(has_successor=False, enable_out=True,
                                                       session=15, counter=7,
                                                       fingerprint=0xA1B2C3D4))
    assert can_id == 0x709
    assert data == seal_by_hand(0x709, bytes([0xF2, 7, 0xD4, 0xC3, 0xB2, 0xA1, 1]))
    assert cp.decode_heartbeat(can_id, data) == (9, cp.Heartbeat(False, True, 15, 7, 0xA1B2C3D4))


def test_assign_uid_and_sync() -> None:
    assert cp.encode_assign_uid(4, 0x0102030405060708) == (
        0x504, bytes([8, 7, 6, 5, 4, 3, 2, 1]))
    assert cp.decode_assign_uid(0x504, bytes([8, 7, 6, 5, 4, 3, 2, 1])) == (4, 0x0102030405060708)
    assert cp.decode_assign_uid(0x504, b"\x00" * 7) is None
    assert cp.encode_sync(257) == (0x000, b"\x01")


@pytest.mark.parametrize("op, node, session", [
    (cp.OP_ASSIGN, 1, 0), (cp.OP_ENABLE_NEXT, 127, 15), (cp.OP_INFO_REQ, 64, 8)])
def test_ctrl_round_trip(op: int, node: int, session: int) -> None:
    _, data = cp.encode_node_command(op, node, session)
    assert cp.decode_ctrl(data) == cp.Ctrl(op=op, session=session, node=node)
    _, data = cp.encode_blob_request(node, session, 3, 0b101)
    assert cp.decode_ctrl(data) == cp.Ctrl(cp.OP_BLOB_REQ, session, node, 3, 0b101)


@pytest.mark.parametrize("payload", [
    bytes([0x09, 1, 1]),         # unknown opcode
    bytes([0x02, 0, 1]),         # node 0
    bytes([0x02, 128, 1]),       # node beyond 127
    bytes([0x02, 1, 16]),        # session beyond 15
    bytes([0x01, 1, 1]),         # RESET with the ASSIGN length
    b"",                         # nothing but a check byte
])
def test_ctrl_rejects_malformed_commands(payload: bytes) -> None:
    assert cp.decode_ctrl(seal_by_hand(0x600, payload)) is None


def test_info_rejects_reserved_flags_and_bad_length() -> None:
    good = bytes([0x31, 0xB2, 0x00, 0, 0, 0, 0])
    assert cp.decode_info(0x585, seal_by_hand(0x585, good)) is not None
    assert cp.decode_info(0x585, seal_by_hand(0x585, bytes([0x35]) + good[1:])) is None
    assert cp.decode_info(0x585, seal_by_hand(0x585, good[:1] + b"\x00\x00" + good[3:])) is None
    assert cp.decode_info(0x580, seal_by_hand(0x580, good)) is None  # node 0


@pytest.mark.parametrize("bad", [
    lambda: cp.encode_node_command(cp.OP_ASSIGN, 0, 1),
    lambda: cp.encode_node_command(cp.OP_RESET, 1, 1),
    lambda: cp.encode_reset(16),
    lambda: cp.encode_blob_request(1, 1, 0, 0),
    lambda: cp.encode_blob_request(1, 1, 0, 1 << 24),
    lambda: cp.seal(0x800, b""),
    lambda: cp.seal(0x600, b"\x00" * 8),
])
def test_encoders_refuse_out_of_range_values(bad) -> None:
    with pytest.raises(ValueError):
        bad()


# --- identifier map (§2) --------------------------------------------------------------------

def test_identifier_ranges_are_disjoint_and_ordered_by_priority() -> None:
    ranges = {
        "sync": range(cp.ID_SYNC, cp.ID_SYNC + 1),
        "effort": range(cp.ID_EFFORT_BASE, cp.ID_EFFORT_BASE + 32),
        "feedback": range(cp.ID_FEEDBACK_BASE + 1, cp.ID_FEEDBACK_BASE + 128),
        "segment": range(cp.ID_SEGMENT_BASE, cp.ID_SEGMENT_BASE + 256),
        "assign_uid": range(cp.ID_ASSIGN_UID_BASE + 1, cp.ID_ASSIGN_UID_BASE + 128),
        "info": range(cp.ID_INFO_BASE + 1, cp.ID_INFO_BASE + 128),
        "ctrl": range(cp.ID_CTRL, cp.ID_CTRL + 1),
        "boot": range(cp.ID_BOOT, cp.ID_BOOT + 1),
        "heartbeat": range(cp.ID_HEARTBEAT_BASE + 1, cp.ID_HEARTBEAT_BASE + 128),
    }
    seen: dict[int, str] = {}
    for name, ids in ranges.items():
        for i in ids:
            assert 0 <= i <= cp.CAN_ID_MAX
            assert i not in seen, f"{name} and {seen[i]} share id {i:#x}"
            seen[i] = name
    # Lower id = higher priority: runtime, then enumeration, then heartbeat.
    order = ["sync", "effort", "feedback", "segment", "assign_uid", "info", "ctrl", "heartbeat"]
    for a, b in zip(order, order[1:]):
        assert max(ranges[a]) < min(ranges[b]), (a, b)


def test_segment_ids_parse_back_and_neighbours_differ() -> None:
    for node in range(cp.NODE_MIN, cp.NODE_MAX + 1):
        for seq in (0, 22, 63):
            slot, got = cp.parse_segment_id(cp.segment_id(node, seq))
            assert (slot, got) == (node % 4, seq)
        if node < cp.NODE_MAX:
            assert cp.slot_of(node) != cp.slot_of(node + 1)
    assert cp.parse_segment_id(cp.ID_SEGMENT_BASE - 1) is None
    assert cp.parse_segment_id(cp.ID_SEGMENT_BASE + 256) is None


# --- segmentation (§3.4) -----------------------------------------------------------------------

def test_paper_blob_takes_23_segments_last_2_bytes() -> None:
    blob = codec.encode(load_assembly(PAPER).modules[0])
    parts = cp.segments(blob)
    # 178 = 22 * 8 + 2
    assert len(parts) == 23 == cp.minimum_frames(178)
    assert [len(p) for p in parts] == [8] * 22 + [2]
    assert b"".join(parts) == blob


@pytest.mark.parametrize("seed", range(20))
def test_reassembly_round_trip_any_order_with_duplicates(seed: int) -> None:
    rng = np.random.default_rng(seed)
    length = int(rng.integers(1, 513))
    blob = bytes(rng.integers(0, 256, length, dtype=np.uint8))
    parts = cp.segments(blob)
    r = cp.Reassembly(length)
    order = list(rng.permutation(len(parts))) + list(rng.integers(0, len(parts), 5))
    dropped = set(int(x) for x in rng.choice(len(parts), size=min(3, len(parts)), replace=False))
    for seq in order:
        if int(seq) not in dropped:
            assert r.add(int(seq), parts[int(seq)])
    assert r.missing() == sorted(dropped)
    assert not r.complete
    for seq in dropped:
        r.add(seq, parts[seq])
    assert r.complete and r.blob() == blob


def test_reassembly_refuses_wrong_numbers_and_lengths() -> None:
    r = cp.Reassembly(178)
    assert not r.add(23, b"\x00" * 8)       # beyond the last segment
    assert not r.add(0, b"\x00" * 7)        # a full segment is 8 bytes
    assert not r.add(22, b"\x00" * 8)       # the last one is 2 bytes
    assert r.add(22, b"\x00" * 2)
    assert r.prefix() == b""
    r.add(0, b"A" * 8)
    assert r.prefix() == b"A" * 8
    with pytest.raises(ValueError, match="segments"):
        r.blob()


def test_reassembly_finds_the_intact_copy_of_a_damaged_segment() -> None:
    blob = codec.encode(load_assembly(PAPER).modules[1])
    parts = cp.segments(blob)
    r = cp.Reassembly(len(blob))
    damaged = bytearray(parts[5])
    damaged[3] ^= 0x40
    for seq, part in enumerate(parts):
        r.add(seq, bytes(damaged) if seq == 5 else part)
    check = lambda b: cp.crc32c(b) == cp.crc32c(blob)  # noqa: E731
    assert r.complete and r.find(check) is None
    assert r.unconfirmed() == list(range(23))  # nothing received twice yet
    for seq, part in enumerate(parts):  # the refetch: segment 5 arrives intact this time
        r.add(seq, part)
    assert r.unconfirmed() == [5]
    assert r.find(check) == blob
    # A copy received more often ranks first.
    r.add(5, bytes(damaged))
    r.add(5, bytes(damaged))
    assert r.blob()[40:48] == bytes(damaged) and r.find(check) == blob


@pytest.mark.parametrize("seed", range(10))
def test_request_masks_ask_for_exactly_the_missing(seed: int) -> None:
    rng = np.random.default_rng(seed)
    wanted = sorted(set(int(x) for x in rng.integers(0, 64, int(rng.integers(1, 40)))))
    masks = cp.request_masks(wanted)
    got = [s for first, mask in masks for s in cp.requested_segments(first, mask)]
    assert got == wanted
    assert all(0 < mask < 1 << 24 for _, mask in masks)
    # All 23 segments of a format-1 blob fit one request.
    assert cp.request_masks(range(23)) == [(0, (1 << 23) - 1)]


# --- runtime scaling (§6) --------------------------------------------------------------------

def test_scale_of_module_b_by_hand() -> None:
    record = codec.quantize(load_assembly(PAPER).modules[0])  # module b: 3 rad/s, 20 N m
    s = cp.RuntimeScale.from_record(record)
    assert s.position_lsb == 1e-6
    assert s.velocity_lsb == 4 * 3.0 / 32768 == 0.0003662109375
    assert s.effort_lsb == 2 * 20.0 / 32768 == 0.001220703125


def test_feedback_bytes_by_hand() -> None:
    s = cp.RuntimeScale.from_limits(3.0, 20.0)
    can_id, data = cp.encode_feedback(2, s, 1.0, 3.0, -20.0)
    # 1 rad = 1_000_000 µrad; 3 rad/s / (12/32768) = 8192; -20 N m / (40/32768) = -16384
    assert can_id == 0x102
    assert data == struct.pack("<ihh", 1_000_000, 8192, -16384)
    assert cp.decode_feedback(can_id, data, {2: s}) == (2, 1.0, 3.0, -20.0)


@pytest.mark.parametrize("seed", range(5))
def test_feedback_round_trip_within_half_an_lsb(seed: int) -> None:
    rng = np.random.default_rng(seed)
    s = cp.RuntimeScale.from_limits(float(rng.uniform(0.5, 10)), float(rng.uniform(1, 200)))
    for _ in range(200):
        q, dq, tau = rng.uniform(-10, 10), rng.uniform(-3.9, 3.9) * s.velocity_lsb * 8192, \
            rng.uniform(-1.9, 1.9) * s.effort_lsb * 16384
        _, data = cp.encode_feedback(7, s, q, dq, tau)
        _, q2, dq2, tau2 = cp.decode_feedback(0x107, data, {7: s})
        # half an LSB, plus float rounding of the division (a few ulp of the value)
        for a, b, lsb in ((q, q2, s.position_lsb), (dq, dq2, s.velocity_lsb),
                          (tau, tau2, s.effort_lsb)):
            assert abs(a - b) <= 0.5 * lsb * (1 + 1e-9)


def test_feedback_saturates_and_marks_not_available() -> None:
    s = cp.RuntimeScale.from_limits(1.0, 1.0)
    _, data = cp.encode_feedback(1, s, 1e9, 1e9, -1e9)
    assert struct.unpack("<ihh", data) == (2**31 - 1, 32767, -32767)
    _, data = cp.encode_feedback(1, s, math.nan, 0.0, 0.0)
    assert struct.unpack("<ihh", data)[0] == 0
    na = struct.pack("<ihh", -2**31, -32768, -32768)
    _, q, dq, tau = cp.decode_feedback(0x101, na, {1: s})
    assert math.isnan(q) and math.isnan(dq) and math.isnan(tau)
    assert cp.decode_feedback(0x101, na, {}) is None  # no scale known for node 1


def test_effort_frames_group_four_nodes() -> None:
    scales = {n: cp.RuntimeScale.from_limits(1.0, 16.384) for n in range(1, 8)}
    # effort LSB 2 * 16.384 / 32768 = 1e-3: raw = effort * 1000
    frames = cp.encode_efforts({1: 0.001, 2: -0.002, 3: 0.0, 4: 1.0, 5: 2.0, 7: -1.0}, scales)
    assert frames == [(0x080, struct.pack("<4h", 1, -2, 0, 1000)),
                      (0x081, struct.pack("<3h", 2000, 0, -1000))]
    assert cp.effort_group(5) == (1, 0)
    for node, want in ((1, 0.001), (4, 1.0), (5, 2.0), (6, 0.0), (7, -1.0)):
        can_id, data = frames[(node - 1) // 4]
        assert cp.decode_effort(can_id, data, node, scales[node]) == pytest.approx(want, abs=1e-12)
    assert cp.decode_effort(0x081, frames[1][1][:2], 7, scales[7]) is None  # too short for node 7


# --- bit lengths and bus time (§7) -------------------------------------------------------------

def test_worst_case_frame_bits_by_hand() -> None:
    # 47 + 8n bits, plus one stuff bit after the first 5 and every 4 more of the
    # 34 + 8n stuffed bits: floor((34 + 8n - 1) / 4).
    assert cp.frame_bits(0) == 47 + 8 == 55
    assert cp.frame_bits(3) == 71 + 14 == 85
    assert cp.frame_bits(8) == 111 + 24 == 135
    assert [cp.frame_bits(n, worst_case=False) for n in (0, 8)] == [47, 111]


def test_exact_stuffing_of_the_all_zero_frame() -> None:
    # id 0, no data: SOF, id, RTR, IDE, r0, DLC are 19 zeros and the CRC-15 of
    # zeros (init 0) is 0: 34 zeros. A stuff 1 after every 5 zeros: 6 stuff bits.
    assert cp.frame_bitstream(0, b"") == [0] * 34
    assert cp.stuff_bit_count([0] * 34) == 6
    assert cp.stuffed_frame_bits(0, b"") == 47 + 6


def stuff(bits: list[int]) -> list[int]:
    """Insert stuff bits the way a transmitter does (independent of the counter)."""
    out: list[int] = []
    for bit in bits:
        out.append(bit)
        if len(out) >= 5 and len(set(out[-5:])) == 1:
            out.append(1 - bit)
    return out


@pytest.mark.parametrize("seed", range(10))
def test_stuff_count_matches_insertion_and_stays_under_the_worst_case(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(50):
        can_id = int(rng.integers(0, 0x800))
        data = bytes(rng.integers(0, 256, int(rng.integers(0, 9)), dtype=np.uint8))
        bits = cp.frame_bitstream(can_id, data)
        stuffed = stuff(bits)
        # No run of 6 equal bits survives stuffing (that would be an error frame).
        assert max(len(list(run)) for _, run in itertools.groupby(stuffed)) <= 5
        assert cp.stuff_bit_count(bits) == len(stuffed) - len(bits)
        assert cp.stuffed_frame_bits(can_id, data) <= cp.frame_bits(len(data))


def test_enumeration_of_seven_modules_by_hand() -> None:
    lengths = cp.enumeration_frame_lengths([178] * 7)
    assert len(lengths) == 1 + 7 * 25 + 6 == 182
    # RESET (3 bytes) 85, ASSIGN and ENABLE_NEXT (4 bytes) 95, INFO 135,
    # 22 full segments 135 and the 2-byte last segment 47 + 16 + 12 = 75.
    bits = sum(cp.frame_bits(n) for n in lengths)
    assert bits == 85 + 7 * (95 + 135 + 22 * 135 + 75) + 6 * 95 == 23580
    assert cp.bus_time_s(bits) == pytest.approx(23.58e-3)
    assert len(lengths) / (7 * cp.minimum_frames(178)) == pytest.approx(182 / 161)


def test_runtime_cycle_bits_by_hand() -> None:
    # SYNC (1 byte) 65, 5 FEEDBACK 135 each, EFFORT for nodes 1-4 (8 bytes) 135
    # and for node 5 (2 bytes) 75.
    assert cp.runtime_cycle_bits(5) == 65 + 5 * 135 + 135 + 75 == 950


def test_fd_frame_estimate_by_hand() -> None:
    # nominal: 17 arbitration bits + 4 worst-case stuff + 13 after the CRC = 34;
    # data: ESI + DLC + 512 = 517, + 129 stuff, + 4 stuff count + 21 CRC + 7 fixed stuff.
    assert cp.fd_frame_bits(64) == (34, 517 + 129 + 4 + 21 + 7)
    assert cp.fd_frame_bits(50) == cp.fd_frame_bits(64)  # padded to the next FD length
    with pytest.raises(ValueError):
        cp.fd_frame_bits(65)


# --- the tree extension (issue 6) -------------------------------------------------------------

def test_tree_ctrl_frames_byte_by_byte() -> None:
    # Connector 0 and the chain default keep the short version-1 frames.
    assert cp.encode_enable_next(2, 7) == cp.encode_node_command(cp.OP_ENABLE_NEXT, 2, 7)
    assert cp.encode_assign(3, 7, parent=2) == cp.encode_node_command(cp.OP_ASSIGN, 3, 7)
    assert cp.encode_assign(1, 7, parent=0) == cp.encode_node_command(cp.OP_ASSIGN, 1, 7)
    # ENABLE_NEXT of connector 2 of node 5, session 9: op, node, session, connector.
    assert cp.encode_enable_next(5, 9, 2) == (0x600, seal_by_hand(0x600, bytes([3, 5, 9, 2])))
    # ASSIGN node 8 on connector 1 of node 3: op, node, session, parent, connector.
    assert cp.encode_assign(8, 9, parent=3, connector=1) == (
        0x600, seal_by_hand(0x600, bytes([2, 8, 9, 3, 1])))
    # On connector 0 of a parent that is not node n - 1: still the long form.
    assert cp.encode_assign(8, 9, parent=3)[1][:5] == bytes([2, 8, 9, 3, 0])
    assert cp.decode_ctrl(cp.encode_enable_next(5, 9, 2)[1]) == cp.Ctrl(
        cp.OP_ENABLE_NEXT, 9, 5, connector=2)
    assert cp.decode_ctrl(cp.encode_assign(8, 9, parent=3, connector=1)[1]) == cp.Ctrl(
        cp.OP_ASSIGN, 9, 8, connector=1, parent=3)
    assert cp.decode_ctrl(cp.encode_assign(3, 9)[1]).parent == 2  # short form: node - 1


@pytest.mark.parametrize("payload", [
    bytes([3, 5, 9, 0]),        # long ENABLE_NEXT of connector 0: only the short form means that
    bytes([3, 5, 9, 8]),        # connector beyond the 8 outputs
    bytes([2, 8, 9, 7, 0]),     # long ASSIGN of the chain default
    bytes([2, 8, 9, 8, 0]),     # parent not an earlier node
    bytes([2, 8, 9, 0, 1]),     # the base has connector 0 only
    bytes([2, 8, 9, 3, 8]),     # connector beyond the 8 outputs
    bytes([4, 5, 9, 1]),        # INFO_REQ has no long form
])
def test_tree_ctrl_rejects_malformed_frames(payload: bytes) -> None:
    assert cp.decode_ctrl(seal_by_hand(0x600, payload)) is None


@pytest.mark.parametrize("bad", [
    lambda: cp.encode_enable_next(1, 0, 8),
    lambda: cp.encode_assign(3, 0, parent=3),
    lambda: cp.encode_assign(3, 0, parent=0, connector=1),
    lambda: cp.encode_topology(3, cp.Topology(0, 2, 0b100, 0, 1, 0)),
    lambda: cp.encode_topology(3, cp.Topology(0, 9, 0, 0, 1, 0)),
    lambda: cp.encode_topology(3, cp.Topology(0, 1, 0, 0, 3, 0)),
])
def test_tree_encoders_refuse_out_of_range_values(bad) -> None:
    with pytest.raises(ValueError):
        bad()


def test_topology_and_flag_byte_by_byte() -> None:
    topo = cp.Topology(session=6, outputs=3, occupied=0b101, raised=0b001, parent=2,
                       parent_connector=1)
    can_id, data = cp.encode_topology(7, topo)
    assert can_id == 0x687
    assert data == seal_by_hand(0x687, bytes([6, 3, 0b101, 0b001, 2, 1]))
    assert cp.decode_topology(can_id, data) == (7, topo)
    assert topo.connectors() == [0, 2]
    assert cp.decode_topology(can_id, seal_by_hand(0x687, bytes([6, 2, 0b101, 0, 2, 1]))) is None
    assert cp.decode_topology(0x680, seal_by_hand(0x680, data[:-1])) is None  # node 0
    # INFO flag bit 3: a TOPOLOGY follows.
    can_id, data = cp.encode_info(5, cp.Info(True, False, 3, 299, 0x11223344, topology=True))
    assert data[0] == 0x39
    assert cp.decode_info(can_id, data)[1].topology
    hb = cp.Heartbeat(True, True, 3, 1, 5, topology=True)
    assert cp.encode_heartbeat(4, hb)[1][0] == 0x3B
    assert cp.decode_heartbeat(*cp.encode_heartbeat(4, hb)) == (4, hb)


def test_long_blobs_use_the_second_segment_block() -> None:
    # Segment q of node n: 0x400 + 64 (n mod 4) + q for q < 64, 0x200 + 64 (n mod 4) + q - 64.
    assert cp.segment_id(5, 63) == 0x400 + 64 + 63
    assert cp.segment_id(5, 64) == 0x200 + 64
    assert cp.segment_id(6, 127) == 0x200 + 128 + 63
    for seq in (0, 63, 64, 100, 127):
        assert cp.parse_segment_id(cp.segment_id(7, seq)) == (3, seq)
    with pytest.raises(ValueError):
        cp.segment_id(1, 128)
    # The largest blob of any build: format 2 with 8 outputs, 119 + 8 x 60 = 599 bytes.
    assert codec.BLOB_SIZE_MAX == 599 <= cp.MAX_BLOB
    blob = bytes(range(256)) * 2 + bytes(87)
    parts = cp.segments(blob)
    assert len(parts) == 75 and len(parts[-1]) == 599 - 74 * 8 == 7
    r = cp.Reassembly(len(blob))
    for seq, part in reversed(list(enumerate(parts))):
        assert r.add(seq, part)
    assert r.blob() == blob
    assert cp.request_masks(range(60, 75)) == [(60, (1 << 15) - 1)]
    assert cp.decode_ctrl(cp.encode_blob_request(3, 1, 100, 1)[1]).first == 100


def test_identifier_map_of_the_tree_extension() -> None:
    high = range(cp.ID_SEGMENT_HIGH_BASE, cp.ID_SEGMENT_HIGH_BASE + 256)
    topology = range(cp.ID_TOPOLOGY_BASE + 1, cp.ID_TOPOLOGY_BASE + 128)
    # Below the low segment block, above feedback (runtime frames still win).
    assert max(range(cp.ID_FEEDBACK_BASE + 1, cp.ID_FEEDBACK_BASE + 128)) < min(high)
    assert max(high) < cp.ID_SEGMENT_BASE
    # Between CTRL and the heartbeats.
    assert cp.ID_CTRL < min(topology) and max(topology) < cp.ID_HEARTBEAT_BASE
    assert all(cp.parse_segment_id(i) is None for i in topology)


def passes(filters, can_id: int) -> bool:
    """python-can's rule for ``can_filters``, written out: some filter matches under its mask."""
    return any(can_id & f["can_mask"] == f["can_id"] & f["can_mask"] for f in filters)


@pytest.mark.parametrize("blocks", [
    [(0x000, 2048)],                  # everything: one filter without mask bits
    [(0x200, 256), (0x580, 128)],     # aligned blocks: one filter each
    [(0x001, 127), (0x7FF, 1)],       # unaligned: split into runs
    [(0x123, 77)],
])
def test_id_filters_pass_exactly_their_blocks(blocks) -> None:
    filters = cp.id_filters(blocks)
    wanted = {i for first, count in blocks for i in range(first, first + count)}
    assert {i for i in range(cp.CAN_ID_MAX + 1) if passes(filters, i)} == wanted
    assert all(f["extended"] is False for f in filters)
    with pytest.raises(ValueError, match="0x7ff"):
        cp.id_filters([(0x7F0, 17)])


def test_discovery_filters_pass_every_frame_the_controller_reads() -> None:
    filters = cp.id_filters(cp.DISCOVERY_RX_BLOCKS)
    # Every segment of every node, both identifier blocks (blobs up to 1024 bytes:
    # the 599 of an 8-output module need segments 64..74).
    segment_ids = {cp.segment_id(n, q) for n in range(cp.NODE_MIN, cp.NODE_MAX + 1)
                   for q in range(cp.MAX_SEGMENTS)}
    answers = {base + n for base in (cp.ID_INFO_BASE, cp.ID_TOPOLOGY_BASE, cp.ID_HEARTBEAT_BASE)
               for n in range(cp.NODE_MIN, cp.NODE_MAX + 1)}
    read = segment_ids | answers | {cp.ID_BOOT}
    assert all(passes(filters, i) for i in read)
    # ... and none of the runtime frames (7 kHz for 5 modules at 1 kHz) or its own commands.
    runtime = {cp.ID_SYNC} | set(range(cp.ID_EFFORT_BASE, cp.ID_EFFORT_BASE + 32)) | set(
        range(cp.ID_FEEDBACK_BASE, cp.ID_FEEDBACK_BASE + 128))
    own = {cp.ID_CTRL} | set(range(cp.ID_ASSIGN_UID_BASE, cp.ID_ASSIGN_UID_BASE + 128))
    assert not any(passes(filters, i) for i in runtime | own)
    # The runtime master's: FEEDBACK, INFO, CTRL (RESET), heartbeats; no segment.
    bridge = cp.id_filters(cp.RUNTIME_RX_BLOCKS)
    assert all(passes(bridge, i) for i in {cp.ID_FEEDBACK_BASE + n for n in range(1, 128)}
               | {cp.ID_INFO_BASE + 5, cp.ID_CTRL, cp.ID_HEARTBEAT_BASE + 5})
    assert not any(passes(bridge, i) for i in segment_ids | {cp.ID_SYNC})


def test_tree_enumeration_frames_by_hand() -> None:
    # A 2-output torso (blob 239 bytes: 30 segments, the last 7 bytes), a on connector 0,
    # c on connector 1: RESET; torso ASSIGN, INFO, TOPOLOGY, 30; ENABLE_NEXT(1, 0),
    # short ASSIGN, INFO, 23; ENABLE_NEXT(1, 1) (5 bytes), long ASSIGN (6 bytes), INFO,
    # TOPOLOGY (7 bytes), 23.
    lengths = cp.enumeration_frame_lengths([239, 178, 178], parents=[-1, 0, 0],
                                           parent_connectors=[0, 0, 1], outputs=[2, 1, 1])
    assert len(lengths) == 1 + (3 + 30) + (3 + 23) + (4 + 23) == 87
    assert sorted(lengths) == sorted([3, 4, 8, 7] + [8] * 29 + [7] + [4, 4, 8] + [8] * 22 + [2]
                                     + [5, 6, 8, 7] + [8] * 22 + [2])
    # A chain is unchanged: 26 per module.
    assert cp.enumeration_frame_lengths([178] * 3, outputs=[1] * 3) == \
        cp.enumeration_frame_lengths([178] * 3)
