"""Tests of the module parameter blob (``modrobot_ros.codec``, ``docs/blob_format.md``).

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
from modrobot_ros.records import JointType, ModuleRecord, PartParams  # noqa: E402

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
    """``body`` (bytes 0..173) followed by a correct CRC."""
    return body + struct.pack("<I", zlib.crc32(body))


def patch(blob: bytes, offset: int, new: bytes, *, fix_crc: bool) -> bytes:
    out = blob[:offset] + new + blob[offset + len(new):]
    return with_crc(out[:OFF_CRC]) if fix_crc else out


def set_f32(blob: bytes, slot: str, value: float) -> bytes:
    """Overwrite one payload value (raw float32, so nan/inf are allowed), fix the CRC."""
    return patch(blob, SLOT[slot], struct.pack("<f", value), fix_crc=True)


def set_u8(blob: bytes, offset: int, value: int) -> bytes:
    return patch(blob, offset, bytes([value]), fix_crc=False)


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
                 "format version 7 is not supported; this build reads version 1", id="version-7"),
    pytest.param(set_u8(_B, OFF_VERSION, 0), "format version 0 is not supported", id="version-0"),
    pytest.param(set_u8(_B, OFF_VERSION, 2), "format version 2 is not supported", id="version-2"),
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
    with pytest.raises(BlobError) as info:
        decode(blob)
    assert type(info.value) is BlobError
    assert needle in str(info.value), str(info.value)
    if "invalid values" in str(info.value):
        assert isinstance(info.value.__cause__, ValidationError)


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
    """Corrupt bytes 0..173 without changing the size, then recompute the CRC."""
    b = bytearray(blob[:OFF_CRC])
    kind = int(rng.integers(4))
    # Mostly the payload, so that the validation path is exercised.
    lo = 0 if rng.random() < 0.15 else OFF_PAYLOAD
    if kind == 0:
        for pos in rng.integers(lo, OFF_CRC, size=int(rng.integers(1, 4))):
            b[pos] ^= 1 << int(rng.integers(8))
    elif kind == 1:
        for pos in rng.integers(lo, OFF_CRC, size=int(rng.integers(1, 5))):
            b[pos] = int(rng.integers(256))
    elif kind == 2:  # a special float32 (nan, inf, subnormal, huge, ...) into a value slot
        slot = OFF_PAYLOAD + 4 * int(rng.integers(36))
        b[slot:slot + 4] = struct.pack("<f", _SPECIAL_F32[int(rng.integers(len(_SPECIAL_F32)))])
    else:  # a random float32 bit pattern into a value slot
        slot = OFF_PAYLOAD + 4 * int(rng.integers(36))
        b[slot:slot + 4] = rng.integers(0, 256, size=4, dtype=np.uint8).tobytes()
    return with_crc(bytes(b))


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
    assert encode(record) == blob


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
