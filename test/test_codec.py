"""Tests of the module parameter blob (``modrobot_ros.codec``, ``docs/blob_format.md``),
format versions 1 (one output connector) and 2 (one distal part per output connector).

References are independent of the codec: expected values are rounded to
float32 by numpy (``np.float32``), payloads are read back with
``np.frombuffer`` at hand-computed offsets, header bytes are written out by
hand, and the CRC is checked against a bitwise CRC-32 written here from its
definition.

Tolerance: a float64 value rounded to the nearest float32 is off by at most
half an ulp, i.e. 2**-24·|x| for normal float32 magnitudes and 2**-150 (half
the smallest subnormal) below 2**-126, hence ``REL_F32 * |x| + ABS_F32``.
"""

from __future__ import annotations

import dataclasses
import math
import os
import string
import struct
import sys
import zlib

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

if os.path.dirname(__file__) not in sys.path:  # harmless if conftest.py does it too
    sys.path.insert(0, os.path.dirname(__file__))

from random_modules import random_module, random_part  # noqa: E402

from modrobot_ros import codec  # noqa: E402
from modrobot_ros.codec import BLOB_SIZE, decode, encode, quantize  # noqa: E402
from modrobot_ros.errors import BlobError, ValidationError  # noqa: E402
from modrobot_ros.records import OUTPUTS_MAX, JointType, ModuleRecord, PartParams  # noqa: E402

#: Largest relative rounding error of float64 -> nearest float32 (half an ulp).
REL_F32 = 2.0**-24
#: Largest absolute rounding error in float32's subnormal range.
ABS_F32 = 2.0**-150
F32_MAX = float(np.finfo(np.float32).max)  # (2 - 2**-23) * 2**127
#: Smallest float64 that rounds to inf in float32: FLT_MAX + half an ulp
#: (2**103), where round-half-to-even goes up because FLT_MAX's mantissa is odd.
F32_OVERFLOW = 2.0**128 - 2.0**103

NAME_CHARS = string.ascii_letters + string.digits + "_-."

# Byte offsets, from the layout in docs/blob_format.md (header 30 bytes, then
# 36 float32: proximal 15, joint 6, distal 15, then the CRC).
OFF_VERSION, OFF_FLAGS, OFF_LENGTH, OFF_UID, OFF_NAME, OFF_PAYLOAD, OFF_CRC = (
    2, 3, 4, 6, 14, 30, 174)
PART_SLOTS = ("a", "alpha", "p", "n", "delta", "mass", "com_x", "com_y", "com_z",
              "ixx", "iyy", "izz", "ixy", "ixz", "iyz")
JOINT_SLOTS = ("delta", "friction", "position_min", "position_max", "velocity_max",
               "effort_max")
SLOT = {**{f"proximal.{n}": OFF_PAYLOAD + 4 * i for i, n in enumerate(PART_SLOTS)},
        **{f"joint.{n}": OFF_PAYLOAD + 60 + 4 * i for i, n in enumerate(JOINT_SLOTS)},
        **{f"distal.{n}": OFF_PAYLOAD + 84 + 4 * i for i, n in enumerate(PART_SLOTS)}}

# Version 2 (docs/blob_format.md): the same 30-byte header, the output count K
# at offset 30, proximal part and joint (21 float32) from offset 31, the distal
# part of connector c (15 float32) from 115 + 60·c, then the CRC: 119 + 60·K bytes.
V2_OFF_COUNT, V2_OFF_FLOATS, V2_OFF_PARTS, V2_PART_BYTES = 30, 31, 115, 60
V2_SLOT = {**{f"proximal.{n}": V2_OFF_FLOATS + 4 * i for i, n in enumerate(PART_SLOTS)},
           **{f"joint.{n}": V2_OFF_FLOATS + 60 + 4 * i for i, n in enumerate(JOINT_SLOTS)},
           **{f"distal[{c}].{n}": V2_OFF_PARTS + V2_PART_BYTES * c + 4 * i
              for c in range(8) for i, n in enumerate(PART_SLOTS)}}

# Table III of Giusti & Althoff (2015), module b, as a module-library entry.
MODULE_B_YAML = """
joint_type: revolute
proximal: {a: 0.0, alpha: 0.0, p: -0.1, n: 0.0, delta: 0.0, mass: 0.5, com: [0, 0, 0.05],
           inertia: [2.0e-3, 2.0e-3, 0.65e-3, 0, 0, 0]}
distal: {a: 0.0, alpha: 0.0, p: -0.1, n: 0.0, delta: 0.0, mass: 0.5, com: [0, 0, -0.05],
         inertia: [2.0e-3, 2.0e-3, 0.65e-3, 0, 0, 0]}
joint: {delta: 0.0, friction: 3.0, limits: {position: [-3.1416, 3.1416], velocity: 3.0,
        effort: 20.0}}
"""

#: Hypothesis's deadline is a wall-clock check; unit tests don't time things.
CODEC_SETTINGS = settings(deadline=None, max_examples=200,
                          suppress_health_check=[HealthCheck.too_slow])


# --------------------------------------------------------------------------- helpers

def module_b(uid: int = 1) -> ModuleRecord:
    return ModuleRecord.from_yaml_dict(uid, "b", yaml.safe_load(MODULE_B_YAML))


def f32(x: float) -> float:
    """Independent reference rounding: numpy's float64 -> float32 cast."""
    return float(np.float32(x))


def blob_order(record: ModuleRecord) -> list[float]:
    """The 36 stored quantities of a record in blob order (off-diagonals: mean)."""
    def part(p: PartParams) -> list[float]:
        i = p.inertia
        return [p.a, p.alpha, p.p, p.n, p.delta, p.mass, *map(float, p.com),
                i[0, 0], i[1, 1], i[2, 2], (i[0, 1] + i[1, 0]) / 2, (i[0, 2] + i[2, 0]) / 2,
                (i[1, 2] + i[2, 1]) / 2]
    j = record.joint
    return part(record.proximal) + [j.delta, j.friction, j.position_min, j.position_max,
                                    j.velocity_max, j.effort_max] + part(record.distal)


def assert_float32_close(original: ModuleRecord, decoded: ModuleRecord) -> None:
    """``decoded`` is ``original`` to float32 precision; exact fields are exact."""
    assert decoded.uid == original.uid
    assert decoded.type_name == original.type_name
    assert decoded.joint.joint_type is original.joint.joint_type
    for part in (decoded.proximal, decoded.distal):
        assert np.array_equal(part.inertia, part.inertia.T)  # stored once per pair
    for k, (x, y) in enumerate(zip(blob_order(original), blob_order(decoded))):
        assert abs(x - y) <= REL_F32 * abs(x) + ABS_F32, (k, x, y)
        assert y == f32(x), (k, x, y)  # and it is *the* nearest float32


def with_crc(body: bytes) -> bytes:
    """``body`` (every byte before the CRC) followed by a correct CRC."""
    return body + struct.pack("<I", zlib.crc32(body))


def patch(blob: bytes, offset: int, new: bytes, *, fix_crc: bool) -> bytes:
    """``blob`` with ``new`` written at ``offset``; the CRC is its last 4 bytes (any version)."""
    out = blob[:offset] + new + blob[offset + len(new):]
    return with_crc(out[:-4]) if fix_crc else out


def set_f32(blob: bytes, slot: str, value: float) -> bytes:
    """Overwrite one payload value (raw float32, so nan/inf are allowed), fix the CRC."""
    return patch(blob, SLOT[slot], struct.pack("<f", value), fix_crc=True)


def set_u8(blob: bytes, offset: int, value: int) -> bytes:
    return patch(blob, offset, bytes([value]), fix_crc=False)


def assert_rejected(blob, needle: str) -> None:
    """decode raises exactly BlobError, whose message contains ``needle``; a rejection of the
    values keeps the ValidationError as its cause."""
    with pytest.raises(BlobError) as info:
        decode(blob)
    assert type(info.value) is BlobError
    assert needle in str(info.value), str(info.value)
    if "invalid values" in str(info.value):
        assert isinstance(info.value.__cause__, ValidationError)


def reference_crc32(data: bytes) -> int:
    """CRC-32 from its definition: reflected polynomial 0x04C11DB7 (0xEDB88320),
    init 0xFFFFFFFF, final XOR 0xFFFFFFFF."""
    crc = 0xFFFFFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xEDB88320 if crc & 1 else crc >> 1
    return crc ^ 0xFFFFFFFF


def seeded(seed: int) -> ModuleRecord:
    return random_module(np.random.default_rng(seed))


seeded_modules = st.integers(0, 2**32 - 1).map(seeded)


@st.composite
def edge_modules(draw: st.DrawFn) -> ModuleRecord:
    """Random modules with the edge cases mixed in: extreme uids, name lengths,
    zero-mass parts, both joint types."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    uid = draw(st.sampled_from([0, 2**64 - 1]) | st.integers(0, 2**64 - 1))
    base = random_module(rng, uid=uid, joint_type=draw(st.sampled_from(list(JointType))))
    name = draw(st.sampled_from(["b", "x" * 16]) | st.text(NAME_CHARS, min_size=1, max_size=16))
    proximal = random_part(rng, zero_mass=True) if draw(st.booleans()) else base.proximal
    distal = random_part(rng, zero_mass=True) if draw(st.booleans()) else base.distal
    return dataclasses.replace(base, type_name=name, proximal=proximal, distal=distal)


# --------------------------------------------------------------------------- layout

def test_sizes() -> None:
    # 2 + 1 + 1 + 2 + 8 + 16 header, 36 * 4 payload, 4 CRC.
    assert codec.HEADER.size == 30
    assert codec.PAYLOAD.size == 144
    assert BLOB_SIZE == 178
    assert len(codec.PAYLOAD_FIELDS) == 36
    assert len(encode(module_b())) == 178
    assert codec.FORMAT_VERSIONS == (1, 2)


def test_module_b_bytes_by_hand() -> None:
    """Header and selected payload bytes of module b, uid 1, written out by hand."""
    blob = encode(module_b(uid=1))
    assert blob[:OFF_PAYLOAD] == (
        b"MR"                        # magic
        + b"\x01"                    # format version 1
        + b"\x00"                    # flags: revolute (0), no reserved bits
        + b"\x90\x00"                # payload length 144 = 0x0090, little-endian
        + b"\x01" + b"\x00" * 7      # uid 1, little-endian uint64
        + b"b" + b"\x00" * 15)       # type name, NUL-padded to 16
    # float32 bit patterns (IEEE 754 binary32, little-endian):
    # -0.1 -> 0xBDCCCCCD, 0.5 -> 0x3F000000, 0.05 -> 0x3D4CCCCD, -0.05 -> 0xBD4CCCCD,
    # 2e-3 -> 0x3B03126F, 0.65e-3 -> 0x3A2A64C3, 3.0 -> 0x40400000, 20.0 -> 0x41A00000.
    expected = {"proximal.p": "cdccccbd", "proximal.mass": "0000003f",
                "proximal.com_z": "cdcc4c3d", "proximal.ixx": "6f12033b",
                "proximal.izz": "c3642a3a", "joint.friction": "00004040",
                "joint.velocity_max": "00004040", "joint.effort_max": "0000a041",
                "distal.p": "cdccccbd", "distal.com_z": "cdcc4cbd", "distal.iyy": "6f12033b"}
    for slot, hex_le in expected.items():
        assert blob[SLOT[slot]:SLOT[slot] + 4].hex() == hex_le, slot
    for zero in ("proximal.a", "proximal.alpha", "proximal.ixy", "joint.delta", "distal.iyz"):
        assert blob[SLOT[zero]:SLOT[zero] + 4] == b"\x00" * 4, zero
    assert struct.unpack_from("<I", blob, OFF_CRC)[0] == reference_crc32(blob[:OFF_CRC])


def test_crc_definition_check_value() -> None:
    # The standard CRC-32 check value: CRC of b"123456789" is 0xCBF43926.
    assert reference_crc32(b"123456789") == 0xCBF43926
    assert codec.blob_crc(b"123456789" + b"\0" * 4) == 0xCBF43926


#: Module b of Table III, uid 1, as a version-1 blob: the hexdump in
#: docs/blob_format.md, written by the first (version-1 only) codec and checked
#: there byte by byte. Old blobs must keep decoding, and a single-output
#: module must keep encoding to exactly these bytes.
GOLDEN_V1_MODULE_B = bytes.fromhex(
    "4d52010090000100000000000000620000000000000000000000000000000000"
    "000000000000cdccccbd00000000000000000000003f0000000000000000cdcc"
    "4c3d6f12033b6f12033bc3642a3a000000000000000000000000000000000000"
    "4040f90f49c0f90f4940000040400000a0410000000000000000cdccccbd0000"
    "0000000000000000003f0000000000000000cdcc4cbd6f12033b6f12033bc364"
    "2a3a000000000000000000000000dc7731e0")


def test_golden_v1_blob_still_decodes() -> None:
    assert len(GOLDEN_V1_MODULE_B) == 178
    record = decode(GOLDEN_V1_MODULE_B)
    assert (record.uid, record.type_name, record.n_outputs) == (1, "b", 1)
    assert record.joint.joint_type is JointType.REVOLUTE
    # Table III, module b, each value rounded to float32 by numpy.
    assert record.proximal.p == record.distal.p == f32(-0.1)
    assert record.proximal.mass == record.distal.mass == 0.5
    assert record.proximal.com.tolist() == [0.0, 0.0, f32(0.05)]
    assert record.distal.com.tolist() == [0.0, 0.0, f32(-0.05)]
    assert np.array_equal(record.distal.inertia, np.diag([f32(2e-3), f32(2e-3), f32(0.65e-3)]))
    assert record.joint.friction == 3.0 and record.joint.effort_max == 20.0
    assert record.joint.position_min == f32(-3.1416) and record.joint.position_max == f32(3.1416)
    # The single-output module is still written as exactly these version-1 bytes.
    assert encode(module_b(uid=1)) == GOLDEN_V1_MODULE_B
    assert decode(GOLDEN_V1_MODULE_B) == quantize(module_b(uid=1))


# --------------------------------------------------------------------------- (a) round trip

@CODEC_SETTINGS
@given(seeded_modules)
def test_round_trip_seeded(record: ModuleRecord) -> None:
    blob = encode(record)
    assert len(blob) == BLOB_SIZE
    decoded = decode(blob)
    assert decoded == quantize(record)
    assert_float32_close(record, decoded)
    assert encode(decoded) == blob  # idempotent: a decoded blob re-encodes bit for bit
    # Independent read of the payload: 36 little-endian float32 from offset 30.
    stored = np.frombuffer(blob, dtype="<f4", count=36, offset=OFF_PAYLOAD)
    assert np.array_equal(stored, np.array(blob_order(record), dtype=np.float32))


@CODEC_SETTINGS
@given(edge_modules())
@example(dataclasses.replace(seeded(0), uid=0, type_name="b"))
@example(dataclasses.replace(seeded(1), uid=2**64 - 1, type_name="A" * 16))
def test_round_trip_edge_cases(record: ModuleRecord) -> None:
    blob = encode(record)
    decoded = decode(blob)
    assert decoded == quantize(record)
    assert_float32_close(record, decoded)
    assert encode(decoded) == blob


@pytest.mark.parametrize("seed, changes", [
    # extreme uids
    (10, {"uid": 0}),
    (11, {"uid": 2**64 - 1}),
    # shortest and longest type names
    (12, {"type_name": "b"}),
    (13, {"type_name": "Module_x-1.23456"}),
    # zero-mass parts (inertia all zero)
    (14, {"proximal": "zero-mass"}),
    (15, {"proximal": "zero-mass", "distal": "zero-mass"}),
    # both joint types
    (16, {"joint_type": JointType.PRISMATIC}),
    (17, {"joint_type": JointType.REVOLUTE}),
], ids=lambda v: f"seed={v}" if isinstance(v, int) else "-".join(
    f"{k}={getattr(x, 'value', x)}" for k, x in v.items()))
def test_round_trip_structured(seed: int, changes: dict) -> None:
    rng = np.random.default_rng(seed)
    record = random_module(rng, joint_type=changes.get("joint_type"))
    kw = {k: v for k, v in changes.items() if k in ("uid", "type_name")}
    for part in ("proximal", "distal"):
        if changes.get(part) == "zero-mass":
            kw[part] = random_part(rng, zero_mass=True)
    record = dataclasses.replace(record, **kw)
    blob = encode(record)
    assert blob[OFF_FLAGS] == (1 if record.joint.joint_type is JointType.PRISMATIC else 0)
    assert int.from_bytes(blob[OFF_UID:OFF_UID + 8], "little") == record.uid
    assert blob[OFF_NAME:OFF_PAYLOAD].rstrip(b"\0").decode("ascii") == record.type_name
    decoded = decode(blob)
    assert_float32_close(record, decoded)
    assert encode(decoded) == blob


_any_f32_range = st.floats(-F32_MAX, F32_MAX, allow_nan=False)


@CODEC_SETTINGS
@given(st.tuples(*[_any_f32_range] * 5), st.sampled_from([0.0, 2.0**-149, 1e-45, 1e-300]))
def test_round_trip_any_float32_magnitude(kin: tuple[float, ...], tiny: float) -> None:
    # The kinematic fields are unconstrained, so they can take any float32-range
    # value, including subnormals and values that underflow to 0.
    a, alpha, p, n, delta = kin
    record = dataclasses.replace(
        seeded(3), proximal=PartParams(a=a, alpha=alpha, p=p, n=n, delta=delta),
        distal=PartParams(a=tiny, p=-tiny))
    assert_float32_close(record, decode(encode(record)))


def test_bytes_like_inputs() -> None:
    blob = encode(module_b())
    expected = decode(blob)
    assert decode(bytearray(blob)) == expected
    assert decode(memoryview(blob)) == expected
    assert decode(memoryview(b"xx" + blob)[2:]) == expected


def test_quantize_never_raises_on_random_valid_records() -> None:
    # float32 rounding must stay inside records.INERTIA_RTOL for valid tensors.
    for seed in range(2000):
        record = seeded(seed)
        assert_float32_close(record, quantize(record))


# --------------------------------------------------------------------------- encode refusals

@pytest.mark.parametrize("field, build", [
    ("proximal.a", lambda r: dataclasses.replace(r, proximal=PartParams(a=1e39))),
    ("distal.com.z", lambda r: dataclasses.replace(r, distal=PartParams(com=[0, 0, -1e39]))),
    ("distal.inertia.ixx", lambda r: dataclasses.replace(
        r, distal=PartParams(inertia=np.diag([1e39, 1e39, 1e39])))),
    ("joint.effort_max", lambda r: dataclasses.replace(
        r, joint=dataclasses.replace(r.joint, effort_max=F32_OVERFLOW))),
    ("joint.position_min", lambda r: dataclasses.replace(
        r, joint=dataclasses.replace(r.joint, position_min=-1e300))),
])
def test_encode_refuses_float32_overflow(field: str, build) -> None:
    record = build(seeded(5))
    with pytest.raises(ValidationError, match="overflows float32") as info:
        encode(record)
    assert type(info.value) is ValidationError
    assert record.uid_hex in str(info.value)
    assert field in str(info.value)


def test_encode_overflow_boundary() -> None:
    # Just below FLT_MAX + half an ulp rounds to FLT_MAX: stored, not refused.
    below = math.nextafter(F32_OVERFLOW, 0.0)
    record = dataclasses.replace(seeded(6), proximal=PartParams(a=below, p=-F32_MAX))
    decoded = decode(encode(record))
    assert decoded.proximal.a == F32_MAX and decoded.proximal.p == -F32_MAX
    with pytest.raises(ValidationError, match=r"proximal\.a .*overflows float32"):
        encode(dataclasses.replace(record, proximal=PartParams(a=F32_OVERFLOW)))


def test_encode_refuses_record_invalid_after_rounding() -> None:
    # Limits 1e-12 apart are distinct in float64, equal in float32: the blob
    # would not decode, so encode refuses it.
    record = seeded(7)
    record = dataclasses.replace(record, joint=dataclasses.replace(
        record.joint, position_min=1.0, position_max=1.0 + 1e-12))
    with pytest.raises(ValidationError, match="not storable in a float32 blob") as info:
        encode(record)
    assert record.uid_hex in str(info.value) and "position_min" in str(info.value)


def test_encode_refuses_non_record() -> None:
    with pytest.raises(TypeError, match="needs a ModuleRecord"):
        encode(module_b().to_yaml_dict())  # type: ignore[arg-type]


# --------------------------------------------------------------------------- (b) YAML -> blob

def _assert_tree_float32(original, decoded, path: str = "") -> None:
    if isinstance(original, dict):
        assert set(original) <= set(decoded), path
        for key in original:
            _assert_tree_float32(original[key], decoded[key], f"{path}.{key}")
    elif isinstance(original, (list, tuple)):
        assert len(original) == len(decoded), path
        for k, (x, y) in enumerate(zip(original, decoded)):
            _assert_tree_float32(x, y, f"{path}[{k}]")
    elif isinstance(original, str):
        assert original == decoded, path
    else:
        assert decoded == f32(original), (path, original, decoded)
        assert abs(decoded - original) <= REL_F32 * abs(original) + ABS_F32, path


def test_yaml_to_blob_to_record_loses_only_float32_rounding() -> None:
    entry = yaml.safe_load(MODULE_B_YAML)
    record = ModuleRecord.from_yaml_dict(0x1, "b", entry)
    decoded = decode(encode(record))
    assert decoded.uid == 1 and decoded.type_name == "b"
    # Compare with the YAML text itself, not with anything the codec computed.
    _assert_tree_float32(entry, decoded.to_yaml_dict())
    # Values that are exact in binary come back exactly (Table III).
    assert decoded.proximal.mass == 0.5 and decoded.joint.friction == 3.0
    assert decoded.joint.effort_max == 20.0
    # And the rest within float32 precision, e.g. p = -0.1 m:
    assert decoded.proximal.p == -0.10000000149011612
    # A second trip through YAML and the blob is exact.
    again = ModuleRecord.from_yaml_dict(1, "b", yaml.safe_load(yaml.safe_dump(
        decoded.to_yaml_dict())))
    assert encode(again) == encode(record)


# --------------------------------------------------------------------------- (c) malformed

_B = encode(module_b(uid=1))
_CRC_B = struct.unpack_from("<I", _B, OFF_CRC)[0]


@pytest.mark.parametrize("blob, needle", [
    # not bytes-like
    pytest.param("MR" + "\0" * 176,
                 "must be bytes-like (bytes, bytearray or memoryview), got str", id="str"),
    pytest.param(list(_B), "got list", id="list"),
    pytest.param(None, "got NoneType", id="None"),
    pytest.param(178, "got int", id="int"),
    # shorter than the header
    pytest.param(b"", "truncated: 0 bytes, the header needs 30", id="empty"),
    pytest.param(_B[:5], "truncated: 5 bytes, the header needs 30", id="5-bytes"),
    pytest.param(_B[:29], "truncated: 29 bytes, the header needs 30", id="29-bytes"),
    # wrong magic
    pytest.param(b"RM" + _B[2:],
                 "bad magic at offset 0: expected b'MR' (4d 52), found b'RM' (52 4d)",
                 id="magic-RM"),
    pytest.param(b"\0\0" + _B[2:], "found b'\\x00\\x00' (00 00)", id="magic-NUL"),
    pytest.param(b"mr" + _B[2:], "bad magic at offset 0", id="magic-lowercase"),
    # unknown format version
    pytest.param(set_u8(_B, OFF_VERSION, 7),
                 "format version 7 is not supported; this build reads versions 1 and 2",
                 id="version-7"),
    pytest.param(set_u8(_B, OFF_VERSION, 0), "format version 0 is not supported", id="version-0"),
    pytest.param(set_u8(_B, OFF_VERSION, 3), "format version 3 is not supported", id="version-3"),
    # a version-1 blob relabelled as version 2: offset 30 (proximal.a = +0.0 of
    # module b, first byte 0x00) is read as the output count
    pytest.param(set_u8(_B, OFF_VERSION, 2),
                 "bad output count: 0 at offset 30; format version 2 holds 1 to 8 output "
                 "connectors", id="version-1-relabelled-2"),
    pytest.param(set_u8(_B, OFF_VERSION, 255), "format version 255 is not supported",
                 id="version-255"),
    # reserved flag bits, unknown joint type code
    pytest.param(set_u8(_B, OFF_FLAGS, 0x10),
                 "reserved flag bits set at offset 3: flags byte is 0x10", id="flags-0x10"),
    pytest.param(set_u8(_B, OFF_FLAGS, 0x81),
                 "reserved flag bits set at offset 3: flags byte is 0x81", id="flags-0x81"),
    pytest.param(set_u8(_B, OFF_FLAGS, 0x02), "unknown joint type code 2 at offset 3",
                 id="joint-code-2"),
    pytest.param(set_u8(_B, OFF_FLAGS, 0x0F), "unknown joint type code 15 at offset 3",
                 id="joint-code-15"),
    # payload length field != 144 (checked before the CRC, so a fixed CRC changes nothing)
    pytest.param(patch(_B, OFF_LENGTH, b"\x8f\x00", fix_crc=True),
                 "bad length: payload length field at offset 4 is 143, format version 1 "
                 "needs 144", id="length-143"),
    pytest.param(patch(_B, OFF_LENGTH, b"\x91\x00", fix_crc=False), "field at offset 4 is 145",
                 id="length-145"),
    pytest.param(patch(_B, OFF_LENGTH, b"\x00\x00", fix_crc=False), "field at offset 4 is 0,",
                 id="length-0"),
    pytest.param(patch(_B, OFF_LENGTH, b"\xff\xff", fix_crc=False),
                 "field at offset 4 is 65535", id="length-65535"),
    # total size != header + length + CRC
    pytest.param(_B[:-1], "bad length: blob is 177 bytes, expected 30 (header) + 144 (payload) "
                 "+ 4 (CRC) = 178 (truncated)", id="size-177"),
    pytest.param(_B + b"\0", "bad length: blob is 179 bytes, expected", id="size-179"),
    pytest.param(_B + _B, "blob is 356 bytes, expected 30 (header) + 144 (payload) + 4 (CRC) "
                 "= 178 (trailing bytes)", id="size-356"),
    # CRC mismatch (both CRCs in hex: stored, then computed)
    pytest.param(patch(_B, OFF_CRC, b"\0\0\0\0", fix_crc=False),
                 f"CRC mismatch: stored CRC-32 at offset 174 is 0x00000000, CRC-32 of bytes "
                 f"0..173 is {_CRC_B:#010x}", id="crc-zeroed"),
    pytest.param(patch(_B, SLOT["proximal.mass"], b"\x01", fix_crc=False), "CRC mismatch",
                 id="crc-payload-byte"),
    pytest.param(patch(_B, OFF_UID, b"\x02", fix_crc=False), "CRC mismatch", id="crc-uid-byte"),
    pytest.param(patch(_B, OFF_NAME, b"c", fix_crc=False), "CRC mismatch", id="crc-name-byte"),
    # type name (CRC fixed): not ASCII, not NUL-padded, empty, a disallowed character
    pytest.param(patch(_B, OFF_NAME, b"b\xe9", fix_crc=True),
                 "type name of blob of module 0x0000000000000001 is not ASCII: byte 0xe9 at "
                 "offset 15", id="name-non-ascii"),
    pytest.param(patch(_B, OFF_NAME, b"\xff" * 16, fix_crc=True),
                 "not ASCII: byte 0xff at offset 14", id="name-all-0xff"),
    pytest.param(patch(_B, OFF_NAME, b"b\0x", fix_crc=True),
                 "is not NUL-padded: byte 0x78 at offset 16 follows the NUL at offset 15",
                 id="name-not-nul-padded"),
    pytest.param(patch(_B, OFF_NAME + 15, b"\x80", fix_crc=True),
                 "not NUL-padded: byte 0x80 at offset 29", id="name-high-byte-in-padding"),
    pytest.param(patch(_B, OFF_NAME, b"\0" * 16, fix_crc=True), "is empty: offset 14 is NUL",
                 id="name-empty"),
    pytest.param(patch(_B, OFF_NAME, b"b c", fix_crc=True),
                 "invalid values in blob of module 0x0000000000000001: type_name (='b c') "
                 "must be 1 to 16 characters of [A-Za-z0-9_.-]", id="name-space"),
    # non-finite values (CRC recomputed over the bad payload)
    pytest.param(set_f32(_B, "proximal.mass", math.nan),
                 "invalid values in blob of module 0x0000000000000001: proximal.mass (=nan) "
                 "must be finite", id="mass-nan"),
    pytest.param(set_f32(_B, "proximal.a", math.inf), "proximal.a (=inf) must be finite",
                 id="a-inf"),
    pytest.param(set_f32(_B, "distal.com_y", -math.inf), "distal.com (=[0.0, -inf, -0.05",
                 id="com-minus-inf"),
    pytest.param(set_f32(_B, "distal.ixz", math.nan), "distal.inertia (", id="inertia-nan"),
    pytest.param(set_f32(_B, "joint.friction", math.inf),
                 "joint.friction (=inf) must be finite", id="friction-inf"),
    pytest.param(set_f32(_B, "joint.position_max", math.nan),
                 "joint.position_max (=nan) must be finite", id="position-max-nan"),
    # finite values out of range (CRC recomputed)
    pytest.param(set_f32(_B, "distal.mass", -0.5), "distal.mass (=-0.5) must be >= 0 kg",
                 id="mass-negative"),
    pytest.param(set_f32(_B, "joint.friction", -1.0), "joint.friction (=-1.0) must be >= 0",
                 id="friction-negative"),
    pytest.param(set_f32(_B, "joint.position_min", 4.0),
                 "position_min (=4.0) must be < position_max", id="limits-reversed"),
    pytest.param(set_f32(_B, "joint.velocity_max", 0.0),
                 "joint.velocity_max (=0.0) must be > 0", id="velocity-zero"),
    pytest.param(set_f32(_B, "joint.effort_max", -20.0),
                 "joint.effort_max (=-20.0) must be > 0", id="effort-negative"),
    # physically impossible inertia (CRC recomputed); Table III b: diag(2, 2, 0.65)e-3
    # about the connector, m = 0.5 kg at 0.05 m, so diag(0.75, 0.75, 0.65)e-3 about the com
    pytest.param(set_f32(_B, "proximal.ixx", -2e-3), "must be positive semi-definite",
                 id="inertia-not-psd"),
    pytest.param(set_f32(_B, "proximal.izz", 2e-2), "violate the triangle inequality",
                 id="inertia-triangle"),
    pytest.param(set_f32(_B, "distal.ixx", 1e-3),
                 "inertia about the connector origin is too small", id="inertia-below-steiner"),
])
def test_malformed_blob(blob, needle: str) -> None:
    assert_rejected(blob, needle)


def test_released_memoryview() -> None:
    view = memoryview(bytearray(_B))
    view.release()
    with pytest.raises(BlobError, match="cannot be read"):
        decode(view)


def test_check_order_header_before_crc() -> None:
    # A blob with a bad version *and* a bad CRC reports the version: the header
    # is checked first, as docs/blob_format.md says.
    blob = patch(set_u8(_B, OFF_VERSION, 9), OFF_CRC, b"\0\0\0\0", fix_crc=False)
    with pytest.raises(BlobError, match="format version 9"):
        decode(blob)


# --------------------------------------------------------------------------- (d) truncation

def test_every_truncation_raises() -> None:
    for seed in (0, 1, 2):
        blob = encode(seeded(seed))
        for n in range(BLOB_SIZE):
            with pytest.raises(BlobError) as info:
                decode(blob[:n])
            assert type(info.value) is BlobError
            msg = str(info.value)
            if n < 30:
                assert msg == f"truncated: {n} bytes, the header needs 30"
            else:
                assert msg.startswith(f"bad length: blob is {n} bytes"), msg


@CODEC_SETTINGS
@given(st.integers(0, 2**32 - 1), st.binary(min_size=1, max_size=400))
@example(0, b"\0")
@example(0, _B)
def test_every_extension_raises(seed: int, extra: bytes) -> None:
    blob = encode(seeded(seed % 64))
    with pytest.raises(BlobError, match=f"bad length: blob is {BLOB_SIZE + len(extra)} bytes"):
        decode(blob + extra)


# --------------------------------------------------------------------------- (e) mutations

MUTATION_SEEDS = (101, 202, 303, 404, 505)
MUTATIONS_PER_SEED = 4000  # 5 seeds x 4000 = 20,000 per test


def _mutate(rng: np.random.Generator, blob: bytes) -> bytes:
    """One random corruption: bit flips, byte overwrites, insertion, deletion, truncation."""
    b = bytearray(blob)
    kind = int(rng.integers(5))
    if kind == 0:
        for pos in rng.integers(0, len(b), size=int(rng.integers(1, 4))):
            b[pos] ^= 1 << int(rng.integers(8))
    elif kind == 1:
        for pos in rng.integers(0, len(b), size=int(rng.integers(1, 5))):
            b[pos] = int(rng.integers(256))
    elif kind == 2:
        pos = int(rng.integers(0, len(b) + 1))
        b[pos:pos] = rng.integers(0, 256, size=int(rng.integers(1, 9)), dtype=np.uint8).tobytes()
    elif kind == 3:
        pos = int(rng.integers(0, len(b)))
        del b[pos:pos + int(rng.integers(1, 9))]
    else:
        del b[int(rng.integers(0, len(b))):]
    return bytes(b)


_SPECIAL_F32 = (math.nan, math.inf, -math.inf, 0.0, -0.0, -1.0, 1e-45, 1e-38, F32_MAX, -F32_MAX)


def _mutate_body(rng: np.random.Generator, blob: bytes) -> bytes:
    """Corrupt every byte but the CRC without changing the size, then recompute the CRC."""
    crc_off = len(blob) - 4
    # The float32 values start at 30 (version 1) or after the output count (version 2).
    first = OFF_PAYLOAD if blob[OFF_VERSION] == 1 else V2_OFF_FLOATS
    n_values = (crc_off - first) // 4
    b = bytearray(blob[:crc_off])
    kind = int(rng.integers(4))
    # Mostly the payload, so that the validation path is exercised.
    lo = 0 if rng.random() < 0.15 else OFF_PAYLOAD
    if kind == 0:
        for pos in rng.integers(lo, crc_off, size=int(rng.integers(1, 4))):
            b[pos] ^= 1 << int(rng.integers(8))
    elif kind == 1:
        for pos in rng.integers(lo, crc_off, size=int(rng.integers(1, 5))):
            b[pos] = int(rng.integers(256))
    elif kind == 2:  # a special float32 (nan, inf, subnormal, huge, ...) into a value slot
        slot = first + 4 * int(rng.integers(n_values))
        b[slot:slot + 4] = struct.pack("<f", _SPECIAL_F32[int(rng.integers(len(_SPECIAL_F32)))])
    else:  # a random float32 bit pattern into a value slot
        slot = first + 4 * int(rng.integers(n_values))
        b[slot:slot + 4] = rng.integers(0, 256, size=4, dtype=np.uint8).tobytes()
    return bytes(b) + struct.pack("<I", zlib.crc32(bytes(b)))


def _decode_or_blob_error(blob: bytes) -> tuple[ModuleRecord | None, BlobError | None]:
    """Decode; a BlobError is an allowed outcome, any other exception fails the test."""
    try:
        return decode(blob), None
    except BlobError as err:
        assert type(err) is BlobError
        assert str(err)  # every error carries a message
        return None, err
    except Exception as err:  # noqa: BLE001 - the point of the test is to catch anything
        pytest.fail(f"decode raised {type(err).__name__}, not BlobError: {err!r}; "
                    f"blob {blob.hex()}")


def _check_accepted(blob: bytes, record: ModuleRecord) -> None:
    # An accepted blob holds a valid record and is exactly its canonical encoding.
    assert isinstance(record, ModuleRecord)
    assert encode(record, version=blob[OFF_VERSION]) == blob


@pytest.mark.parametrize("seed", MUTATION_SEEDS, ids=lambda s: f"seed={s}")
def test_random_corruptions(seed: int) -> None:
    rng = np.random.default_rng(seed)
    blobs = [encode(seeded(seed + k)) for k in range(4)]
    rejected = 0
    for _ in range(MUTATIONS_PER_SEED):
        original = blobs[int(rng.integers(len(blobs)))]
        mutated = _mutate(rng, original)
        record, err = _decode_or_blob_error(mutated)
        if err is not None:
            rejected += 1
        else:  # e.g. a flip that was undone by the next one
            _check_accepted(mutated, record)
    assert rejected > 0.9 * MUTATIONS_PER_SEED


@pytest.mark.parametrize("seed", MUTATION_SEEDS, ids=lambda s: f"seed={s}")
def test_random_corruptions_with_valid_crc(seed: int) -> None:
    rng = np.random.default_rng(seed)
    blobs = [encode(seeded(seed + k)) for k in range(4)]
    accepted = invalid_values = 0
    for _ in range(MUTATIONS_PER_SEED):
        mutated = _mutate_body(rng, blobs[int(rng.integers(len(blobs)))])
        record, err = _decode_or_blob_error(mutated)
        if err is None:
            accepted += 1
            _check_accepted(mutated, record)
        elif str(err).startswith("invalid values"):
            invalid_values += 1
            assert isinstance(err.__cause__, ValidationError)
    # Both outcomes must actually occur, or this test exercises nothing.
    assert accepted > 0 and invalid_values > 0


# =========================================================================== format version 2
# Modules with several output connectors (docs/trees.md): one distal part per
# output connector. References: blobs assembled here byte by byte from the
# layout in docs/blob_format.md, float32 rounding by numpy, the bitwise CRC.

# Module b of Table III with a second output connector, as a module-library
# entry (the list form of docs/trees.md): connector 0 is b's distal part,
# connector 1 a massless part 0.15 m to the side, twisted by 90 degrees.
TWO_OUTPUT_YAML = """
joint_type: revolute
proximal: {a: 0.0, alpha: 0.0, p: -0.1, n: 0.0, delta: 0.0, mass: 0.5, com: [0, 0, 0.05],
           inertia: [2.0e-3, 2.0e-3, 0.65e-3, 0, 0, 0]}
distal:
  - {a: 0.0, alpha: 0.0, p: -0.1, n: 0.0, delta: 0.0, mass: 0.5, com: [0, 0, -0.05],
     inertia: [2.0e-3, 2.0e-3, 0.65e-3, 0, 0, 0]}
  - {a: 0.15, alpha: 1.5708, p: -0.1, n: 0.0, delta: 0.0, mass: 0.0}
joint: {delta: 0.0, friction: 3.0, limits: {position: [-3.1416, 3.1416], velocity: 3.0,
        effort: 20.0}}
"""

#: TWO_OUTPUT_YAML, uid 1, type name "b2", as a version-2 blob: 239 bytes. It
#: equals hand_v2() of that record (test_golden_v2_blob) and freezes the released
#: layout: a change to version 2 must take a new version number.
GOLDEN_V2_TWO_OUTPUT = bytes.fromhex(
    "4d520200cd000100000000000000623200000000000000000000000000000200"
    "00000000000000cdccccbd00000000000000000000003f0000000000000000cd"
    "cc4c3d6f12033b6f12033bc3642a3a0000000000000000000000000000000000"
    "004040f90f49c0f90f4940000040400000a0410000000000000000cdccccbd00"
    "000000000000000000003f0000000000000000cdcc4cbd6f12033b6f12033bc3"
    "642a3a0000000000000000000000009a99193ef90fc93fcdccccbd0000000000"
    "0000000000000000000000000000000000000000000000000000000000000000"
    "0000000000000000000000f4b7a294")


def two_output(uid: int = 1) -> ModuleRecord:
    return ModuleRecord.from_yaml_dict(uid, "b2", yaml.safe_load(TWO_OUTPUT_YAML))


def blob_order_all(record: ModuleRecord) -> list[float]:
    """The stored quantities in blob order for every output: proximal, joint,
    distal[0], distal[1], ... (off-diagonals: mean of the pair)."""
    values = blob_order(record)  # proximal, joint, distal[0]
    for part in record.extra_outputs:
        values += blob_order(dataclasses.replace(record, distal=part))[21:]
    return values


def hand_v2(record: ModuleRecord) -> bytes:
    """A version-2 blob assembled byte by byte from docs/blob_format.md."""
    k = record.n_outputs
    body = (b"MR" + bytes([2])                                   # magic, version 2
            + bytes([1 if record.joint.joint_type is JointType.PRISMATIC else 0])  # flags
            + (1 + 21 * 4 + 15 * 4 * k).to_bytes(2, "little")    # payload length
            + record.uid.to_bytes(8, "little")
            + record.type_name.encode("ascii").ljust(16, b"\0")
            + bytes([k])                                         # output count
            + np.array(blob_order_all(record), dtype="<f4").tobytes())
    return body + reference_crc32(body).to_bytes(4, "little")


def random_multi(rng: np.random.Generator, n_outputs: int, **kw) -> ModuleRecord:
    """A random valid module with ``n_outputs`` output connectors (some massless)."""
    base = random_module(rng, **kw)
    extra = tuple(random_part(rng, zero_mass=bool(rng.random() < 0.3))
                  for _ in range(n_outputs - 1))
    return dataclasses.replace(base, extra_outputs=extra)


def assert_outputs_float32_close(original: ModuleRecord, decoded: ModuleRecord) -> None:
    assert decoded.n_outputs == original.n_outputs
    assert_float32_close(original, decoded)  # uid, name, joint type, proximal, joint, distal[0]
    for x, y in zip(blob_order_all(original), blob_order_all(decoded)):
        assert y == f32(x) and abs(x - y) <= REL_F32 * abs(x) + ABS_F32, (x, y)
    for part in decoded.outputs:
        assert np.array_equal(part.inertia, part.inertia.T)


def set_f32_v2(blob: bytes, slot: str, value: float) -> bytes:
    return patch(blob, V2_SLOT[slot], struct.pack("<f", value), fix_crc=True)


# --------------------------------------------------------------------------- v2 layout

@pytest.mark.parametrize("k", range(1, OUTPUTS_MAX + 1))
def test_v2_size_formula(k: int) -> None:
    # 30 header + 1 count + 21 float32 (proximal, joint) + 15 float32 per output + 4 CRC.
    expected = 30 + 1 + 21 * 4 + k * 15 * 4 + 4
    assert codec.blob_size(k, version=2) == expected == 119 + 60 * k
    assert codec.blob_size(k) == (178 if k == 1 else expected)  # what encode() picks
    record = random_multi(np.random.default_rng(k), k)
    assert len(encode(record, version=2)) == expected
    assert len(encode(record)) == codec.blob_size(k)
    assert len(codec.payload_fields(k, version=2)) == 21 + 15 * k
    assert int.from_bytes(encode(record, version=2)[OFF_LENGTH:OFF_LENGTH + 2], "little") == (
        1 + 84 + 60 * k)


def test_v2_size_constants_and_argument_checks() -> None:
    assert codec.BLOB_SIZE_MAX == 119 + 60 * 8 == 599
    assert codec.BLOB_SIZE_V2_FIXED == 119 and codec.PART_SIZE == 60
    assert codec.blob_size() == codec.blob_size(1, version=1) == BLOB_SIZE == 178
    assert codec.payload_fields(1) == codec.PAYLOAD_FIELDS
    assert codec.payload_fields(2)[-15:][0] == "distal[1].a"
    for bad, needle in [(0, "must be in 1..8"), (9, "must be in 1..8"),
                        (True, "must be an integer"), (2.0, "must be an integer")]:
        with pytest.raises(ValidationError, match=needle):
            codec.blob_size(bad)
    with pytest.raises(ValidationError, match="does not fit format version 1"):
        codec.blob_size(2, version=1)
    with pytest.raises(ValidationError, match="format version 3 cannot be written"):
        codec.blob_size(1, version=3)


def test_golden_v2_blob() -> None:
    record = two_output(uid=1)
    assert record.n_outputs == 2
    assert hand_v2(record) == GOLDEN_V2_TWO_OUTPUT
    assert encode(record) == GOLDEN_V2_TWO_OUTPUT  # several outputs: version 2 by default
    blob = GOLDEN_V2_TWO_OUTPUT
    assert len(blob) == 239
    # Bytes by hand: version 2, length 205 = 0x00cd, count 2 at offset 30,
    # distal[1].a = 0.15 -> 0x3E19999A, distal[1].alpha = 1.5708 -> 0x3FC90FF9
    # at 175 and 179, CRC at 235.
    assert blob[:4] == b"MR\x02\x00" and blob[4:6] == b"\xcd\x00" and blob[30] == 2
    assert blob[175:179].hex() == "9a99193e" and blob[179:183].hex() == "f90fc93f"
    assert struct.unpack_from("<I", blob, 235)[0] == reference_crc32(blob[:235])
    decoded = decode(blob)
    assert decoded == quantize(record)
    assert_outputs_float32_close(record, decoded)
    # Connector 0 is stored exactly as in module b's version-1 blob (same values).
    assert blob[V2_OFF_PARTS:V2_OFF_PARTS + 60] == GOLDEN_V1_MODULE_B[114:174]
    assert blob[V2_OFF_FLOATS:V2_OFF_PARTS] == GOLDEN_V1_MODULE_B[30:114]


def test_v2_yaml_list_round_trip_loses_only_float32_rounding() -> None:
    entry = yaml.safe_load(TWO_OUTPUT_YAML)
    decoded = decode(encode(ModuleRecord.from_yaml_dict(1, "b2", entry)))
    assert isinstance(decoded.to_yaml_dict()["distal"], list)
    _assert_tree_float32(entry, decoded.to_yaml_dict())


# --------------------------------------------------------------------------- v2 round trip

@CODEC_SETTINGS
@given(st.integers(0, 2**32 - 1), st.integers(1, OUTPUTS_MAX), st.booleans())
@example(0, OUTPUTS_MAX, False)
@example(1, 1, True)
def test_v2_round_trip_seeded(seed: int, k: int, force_v2: bool) -> None:
    record = random_multi(np.random.default_rng(seed), k)
    version = 2 if force_v2 else None
    blob = encode(record, version=version)
    expected_version = 2 if (force_v2 or k > 1) else 1
    assert blob[OFF_VERSION] == expected_version
    assert len(blob) == (119 + 60 * k if expected_version == 2 else 178)
    if expected_version == 2:
        assert blob == hand_v2(record)
        # Independent read: the count byte, then 21 + 15·k little-endian float32 from 31.
        assert blob[V2_OFF_COUNT] == k
        stored = np.frombuffer(blob, dtype="<f4", count=21 + 15 * k, offset=V2_OFF_FLOATS)
        assert np.array_equal(stored, np.array(blob_order_all(record), dtype=np.float32))
    decoded = decode(blob)
    assert decoded == quantize(record)
    assert_outputs_float32_close(record, decoded)
    assert encode(decoded, version=blob[OFF_VERSION]) == blob


@pytest.mark.parametrize("seed", range(20, 26))
def test_v1_and_forced_v2_decode_to_the_same_record(seed: int) -> None:
    record = seeded(seed)
    v1, v2 = encode(record), encode(record, version=2)
    assert (len(v1), len(v2)) == (178, 179) and (v1[2], v2[2]) == (1, 2)
    assert decode(v1) == decode(v2)
    assert encode(record, version=1) == v1
    # Same float32 bytes, shifted by the count byte.
    assert v2[V2_OFF_FLOATS:-4] == v1[OFF_PAYLOAD:OFF_CRC]


def test_quantize_handles_extra_outputs() -> None:
    for seed in range(400):
        k = 1 + seed % OUTPUTS_MAX
        record = random_multi(np.random.default_rng(10_000 + seed), k)
        q = quantize(record)
        assert q.n_outputs == k
        assert_outputs_float32_close(record, q)
        assert quantize(q) == q  # rounding is idempotent


# --------------------------------------------------------------------------- v2 encode refusals

def test_encode_version_argument() -> None:
    record = two_output()
    with pytest.raises(ValidationError, match=r"module 0x0000000000000001 with 2 output "
                       r"connectors does not fit format version 1"):
        encode(record, version=1)
    for bad, needle in [(3, "format version 3 cannot be written; this build writes versions "
                            "1, 2"), (0, "format version 0 cannot be written"),
                        ("2", "must be an integer or None"), (True, "must be an integer")]:
        with pytest.raises(ValidationError, match=needle):
            encode(record, version=bad)


def test_encode_names_the_extra_output_that_overflows() -> None:
    record = dataclasses.replace(two_output(), extra_outputs=(
        PartParams(a=0.1), PartParams(inertia=np.diag([1e39, 1e39, 1e39]))))
    with pytest.raises(ValidationError, match="overflows float32") as info:
        encode(record)
    msg = str(info.value)
    assert "0x0000000000000001" in msg and "distal[2].inertia.ixx (=1e+39)" in msg
    assert "distal[1]" not in msg


def test_encode_refuses_extra_output_invalid_after_rounding() -> None:
    # diag(1e-40, 1e-40, 2e-40) meets the triangle inequality I1 + I2 >= I3 with
    # equality in float64. In float32 these are subnormals, multiples of 2**-149:
    # 1e-40 / 2**-149 = 71362.38 rounds down to 71362 and 2e-40 / 2**-149 =
    # 142724.77 rounds up to 142725 > 2 * 71362, so the stored tensor breaks it.
    part = PartParams(mass=0.0, inertia=np.diag([1e-40, 1e-40, 2e-40]))
    record = dataclasses.replace(two_output(), extra_outputs=(part,))
    with pytest.raises(ValidationError, match=r"not storable in a float32 blob; after rounding "
                       r"to float32: distal\[1\]\.inertia: .*triangle inequality"):
        encode(record)


# --------------------------------------------------------------------------- v2 malformed

_B2 = GOLDEN_V2_TWO_OUTPUT
_CRC_B2 = struct.unpack_from("<I", _B2, 235)[0]
_LEN = OFF_LENGTH


def _count(blob: bytes, k: int) -> bytes:
    return patch(blob, V2_OFF_COUNT, bytes([k]), fix_crc=False)


def _length(blob: bytes, n: int) -> bytes:
    return patch(blob, _LEN, n.to_bytes(2, "little"), fix_crc=False)


@pytest.mark.parametrize("blob, needle", [
    # truncated: before the header ends, before the count byte, inside the payload
    pytest.param(_B2[:29], "truncated: 29 bytes, the header needs 30", id="29-bytes"),
    pytest.param(_B2[:30], "truncated: 30 bytes, a format version 2 blob needs 31 for its "
                 "header and the output count at offset 30", id="30-bytes"),
    pytest.param(_B2[:31], "bad length: blob is 31 bytes, expected 30 (header) + 205 "
                 "(payload) + 4 (CRC) = 239 (truncated)", id="31-bytes"),
    pytest.param(_B2[:178], "bad length: blob is 178 bytes, expected 30 (header) + 205 "
                 "(payload) + 4 (CRC) = 239 (truncated)", id="cut-to-v1-size"),
    pytest.param(_B2[:-1], "blob is 238 bytes, expected", id="238-bytes"),
    pytest.param(_B2 + b"\0", "blob is 240 bytes, expected 30 (header) + 205 (payload) + 4 "
                 "(CRC) = 239 (trailing bytes)", id="trailing-byte"),
    # output count out of range (checked before the length and the CRC)
    pytest.param(_count(_B2, 0), "bad output count: 0 at offset 30; format version 2 holds "
                 "1 to 8 output connectors", id="count-0"),
    pytest.param(_count(_B2, 9), "bad output count: 9 at offset 30", id="count-9"),
    pytest.param(patch(_B2, V2_OFF_COUNT, b"\xff", fix_crc=True),
                 "bad output count: 255 at offset 30", id="count-255-crc-fixed"),
    # wrong length for the declared output count
    pytest.param(_count(_B2, 3), "bad length: payload length field at offset 4 is 205, format "
                 "version 2 with 3 output connectors (count at offset 30) needs 1 + 84 + 3 × 60 "
                 "= 265", id="count-3-length-205"),
    pytest.param(patch(_B2, V2_OFF_COUNT, b"\x01", fix_crc=True),
                 "is 205, format version 2 with 1 output connector (count at offset 30) needs "
                 "1 + 84 + 1 × 60 = 145", id="count-1-length-205"),
    pytest.param(_length(_B2, 204), "payload length field at offset 4 is 204, format version 2 "
                 "with 2 output connectors", id="length-204"),
    pytest.param(_length(_B2, 65535), "payload length field at offset 4 is 65535",
                 id="length-65535"),
    pytest.param(_length(_count(_B2, 3), 265), "bad length: blob is 239 bytes, expected 30 "
                 "(header) + 265 (payload) + 4 (CRC) = 299 (truncated)", id="count-3-length-265"),
    # count and length say one output, the blob is cut to fit, the CRC is stale
    pytest.param(_length(_count(_B2, 1), 145)[:175] + _B2[-4:],
                 "CRC mismatch: stored CRC-32 at offset 175", id="count-1-cut-stale-crc"),
    # a version-2 blob relabelled as version 1
    pytest.param(set_u8(_B2, OFF_VERSION, 1), "payload length field at offset 4 is 205, "
                 "format version 1 needs 144", id="relabelled-v1"),
    pytest.param(set_u8(_B2, OFF_VERSION, 3), "format version 3 is not supported; this build "
                 "reads versions 1 and 2 (offset 2)", id="version-3"),
    # flags: same rules as version 1
    pytest.param(set_u8(_B2, OFF_FLAGS, 0x20), "reserved flag bits set at offset 3: flags byte "
                 "is 0x20, bits 0xf0 must be 0 in format version 2", id="flags-0x20"),
    pytest.param(set_u8(_B2, OFF_FLAGS, 0x03), "unknown joint type code 3 at offset 3",
                 id="joint-code-3"),
    # CRC mismatch
    pytest.param(patch(_B2, 235, b"\0\0\0\0", fix_crc=False),
                 f"CRC mismatch: stored CRC-32 at offset 235 is 0x00000000, CRC-32 of bytes "
                 f"0..234 is {_CRC_B2:#010x}", id="crc-zeroed"),
    pytest.param(patch(_B2, V2_SLOT["distal[1].a"], b"\x00", fix_crc=False),
                 "CRC mismatch", id="crc-extra-output-byte"),
    # type name (CRC fixed)
    pytest.param(patch(_B2, OFF_NAME, b"b\xe9", fix_crc=True),
                 "type name of blob of module 0x0000000000000001 is not ASCII: byte 0xe9 at "
                 "offset 15", id="name-non-ascii"),
    # non-finite and out-of-range values (CRC recomputed), named by connector
    pytest.param(set_f32_v2(_B2, "distal[1].mass", math.nan),
                 "invalid values in blob of module 0x0000000000000001: distal[1].mass (=nan) "
                 "must be finite", id="extra-mass-nan"),
    pytest.param(set_f32_v2(_B2, "distal[1].com_x", math.inf), "distal[1].com (=[inf, 0.0, 0.0]",
                 id="extra-com-inf"),
    pytest.param(set_f32_v2(_B2, "distal[1].iyz", math.nan), "distal[1].inertia (",
                 id="extra-inertia-nan"),
    pytest.param(set_f32_v2(_B2, "distal[0].a", -math.inf), "distal[0].a (=-inf) must be finite",
                 id="connector-0-a-inf"),
    pytest.param(set_f32_v2(_B2, "proximal.mass", math.nan), "proximal.mass (=nan) must be "
                 "finite", id="proximal-mass-nan"),
    pytest.param(set_f32_v2(_B2, "joint.friction", math.nan), "joint.friction (=nan) must be "
                 "finite", id="friction-nan"),
    pytest.param(set_f32_v2(_B2, "distal[1].mass", -1.0), "distal[1].mass (=-1.0) must be >= 0 kg",
                 id="extra-mass-negative"),
    pytest.param(set_f32_v2(_B2, "distal[1].ixx", -1e-3), "distal[1].inertia", id="extra-not-psd"),
])
def test_malformed_v2_blob(blob, needle: str) -> None:
    assert_rejected(blob, needle)


def test_every_v2_truncation_raises() -> None:
    for k in (1, 2, OUTPUTS_MAX):
        blob = encode(random_multi(np.random.default_rng(k), k), version=2)
        for n in range(len(blob)):
            with pytest.raises(BlobError) as info:
                decode(blob[:n])
            assert type(info.value) is BlobError
            msg = str(info.value)
            if n < 30:
                assert msg == f"truncated: {n} bytes, the header needs 30"
            elif n == 30:
                assert msg.startswith("truncated: 30 bytes, a format version 2 blob needs 31")
            else:
                assert msg.startswith(f"bad length: blob is {n} bytes"), msg


@pytest.mark.parametrize("seed", MUTATION_SEEDS[:2], ids=lambda s: f"seed={s}")
def test_random_v2_corruptions(seed: int) -> None:
    rng = np.random.default_rng(seed)
    blobs = [encode(random_multi(rng, k), version=2) for k in (1, 2, 3, OUTPUTS_MAX)]
    rejected = accepted = invalid_values = 0
    for _ in range(MUTATIONS_PER_SEED):
        original = blobs[int(rng.integers(len(blobs)))]
        for mutated in (_mutate(rng, original), _mutate_body(rng, original)):
            record, err = _decode_or_blob_error(mutated)
            if err is None:
                accepted += 1
                _check_accepted(mutated, record)
            else:
                rejected += 1
                if str(err).startswith("invalid values"):
                    invalid_values += 1
                    assert isinstance(err.__cause__, ValidationError)
    assert accepted > 0 and invalid_values > 0 and rejected > MUTATIONS_PER_SEED
