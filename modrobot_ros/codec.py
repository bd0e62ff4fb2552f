"""The versioned binary blob that one module stores about itself.

A module keeps its parameters in local memory and forwards them to the central
control unit when the arm is assembled (Giusti & Althoff 2015, Sec. II and
III). The blob holds exactly the information of the paper's Table I
(kinematics: a, α, p, n, δ of the proximal and distal parts, δ^j and the joint
type) and Table II (dynamics: m, I and r_C of both parts and the joint
friction FJ), plus the module's unique id, its type name and the joint limits
that :class:`~modrobot_ros.records.JointParams` carries. The byte-by-byte
description, the error messages and a worked example (Table III, module b) are
in ``docs/blob_format.md``.

Format version 1, little-endian throughout, :data:`BLOB_SIZE` = 178 bytes::

    offset  size  content
         0    30  header   (:data:`HEADER`)
        30   144  payload  (:data:`PAYLOAD`: 36 float32, :data:`PAYLOAD_FIELDS`)
       174     4  CRC-32   (:data:`CRC`, zlib.crc32 over bytes 0..173)

Format version 2, for a module with K output connectors (1 <= K <=
:data:`~modrobot_ros.records.OUTPUTS_MAX`; ``docs/trees.md``), the same header
and CRC rules, ``blob_size(K)`` = 119 + 60·K bytes::

    offset    size  content
         0      30  header   (:data:`HEADER`, version 2, length 85 + 60·K)
        30       1  K, the output count (:data:`OUTPUT_COUNT`)
        31      84  proximal part (15 float32), joint (6 float32), as in version 1
       115    60·K  distal part of output connector c at 115 + 60·c (15 float32 each,
                    the field layout of the version-1 distal part)
    115+60·K     4  CRC-32 over every byte before it

:func:`encode` writes version 1 for a single-output module (so its blob, its
size and its CAN frame count are those of every earlier build) and version 2
only when the module has several output connectors, unless asked for a
version; :func:`decode` reads both.

On a classic CAN bus (8 data bytes per frame) a version-1 blob needs
ceil(178/8) = 23 frames sent raw, or ceil(178/7) = 26 frames with a 1-byte
segment header per frame. The values are float32 rather than float64 to keep
discovery cheap: at 1 Mbit/s a full 8-byte frame with an 11-bit id takes 111
bits (135 with worst-case bit stuffing), so a 7-module arm costs 7 × 26 = 182
frames, at most ~25 ms of bus time; float64 would need 322 bytes, 46 frames
per module and ~43 ms. A version-2 blob of K outputs needs ceil((119 + 60·K)/8)
raw frames: 30 for K = 2, 75 for K = 8 (599 bytes).

Precision: the uid, the type name and the joint type are stored exactly. Every
other value is rounded to the nearest float32: a relative error of at most
2**-24 ≈ 6e-8 for magnitudes >= 2**-126 ≈ 1.2e-38, an absolute error of at most
2**-150 below that. :func:`quantize` gives the record as the blob stores it.
The off-diagonal inertia entries are stored once each: a record's tensor is
exactly symmetric (PartParams stores the mean of each pair it was given).

All values are SI, in the units and frames of :mod:`modrobot_ros.records`.

:references: M. Giusti and M. Althoff, "Automatic centralized controller
    design for modular and reconfigurable robot manipulators", 2015,
    Tables I and II.
"""

from __future__ import annotations

import struct
import zlib

import numpy as np

from modrobot_ros.errors import BlobError, ValidationError
from modrobot_ros.records import (
    TYPE_NAME_MAX,
    JointParams,
    OUTPUTS_MAX,
    JointType,
    ModuleRecord,
    PartParams,
    inertia_from_six,
    inertia_to_six,
)

#: First two bytes of every blob, of every format version.
MAGIC = b"MR"
#: Format version of single-output modules (one distal part).
FORMAT_VERSION_1 = 1
#: Format version of modules with several output connectors (one distal part each).
FORMAT_VERSION_2 = 2
#: The newest format version this build reads and writes.
FORMAT_VERSION = FORMAT_VERSION_2
#: Every format version this build reads and writes, oldest first.
FORMAT_VERSIONS = (FORMAT_VERSION_1, FORMAT_VERSION_2)

#: Joint type codes, bits 0-3 of the flags byte.
JOINT_TYPE_REVOLUTE = 0
JOINT_TYPE_PRISMATIC = 1
_JOINT_TYPE_CODES = {JointType.REVOLUTE: JOINT_TYPE_REVOLUTE,
                     JointType.PRISMATIC: JOINT_TYPE_PRISMATIC}
_JOINT_TYPES = {code: jt for jt, code in _JOINT_TYPE_CODES.items()}
#: Bits of the flags byte that hold the joint type code.
JOINT_TYPE_MASK = 0x0F
#: Bits of the flags byte reserved for later versions; versions 1 and 2 require 0.
RESERVED_FLAGS_MASK = 0xF0

# Header, 30 bytes: magic (2s), format version (B), flags (B: bits 0-3 joint
# type code, bits 4-7 reserved), payload length in bytes (H: from the end of
# the header up to but excluding the CRC), uid (Q), type name (16s: ASCII,
# NUL-padded).
HEADER = struct.Struct("<2sBBHQ16s")

# Payload, 144 bytes: 36 float32 in this order --
#   proximal part (15): a, alpha, p, n, delta, mass, com x, com y, com z,
#                       ixx, iyy, izz, ixy, ixz, iyz
#   joint (6):          delta, friction, position_min, position_max,
#                       velocity_max, effort_max
#   distal part (15):   as the proximal part.
PAYLOAD = struct.Struct("<36f")

# Version 2 payload, 85 + 60·K bytes for K output connectors: the output count
# K (B, 1..OUTPUTS_MAX), then 21 + 15·K float32 --
#   proximal part (15), joint (6):  as in version 1
#   distal part of connector c (15), c = 0..K-1: as the version-1 distal part.
OUTPUT_COUNT = struct.Struct("<B")
#: Version-2 payload layouts by output count K.
PAYLOAD_V2 = {k: struct.Struct(f"<B{21 + 15 * k}f") for k in range(1, OUTPUTS_MAX + 1)}

# Trailer, 4 bytes: CRC-32 (I) of every byte before it (zlib.crc32).
CRC = struct.Struct("<I")

#: Total size of a version-1 blob in bytes (178).
BLOB_SIZE = HEADER.size + PAYLOAD.size + CRC.size
#: Bytes of one distal part (15 float32) in a version-2 blob.
PART_SIZE = 60
#: Size of a version-2 blob without its distal parts (119): blob_size(K) = 119 + 60·K.
BLOB_SIZE_V2_FIXED = HEADER.size + OUTPUT_COUNT.size + 21 * 4 + CRC.size
#: The largest blob this build writes or reads: version 2 with OUTPUTS_MAX outputs (599).
BLOB_SIZE_MAX = BLOB_SIZE_V2_FIXED + PART_SIZE * OUTPUTS_MAX

_PART_FIELDS = ("a", "alpha", "p", "n", "delta", "mass", "com.x", "com.y", "com.z",
                "inertia.ixx", "inertia.iyy", "inertia.izz",
                "inertia.ixy", "inertia.ixz", "inertia.iyz")
_JOINT_FIELDS = ("delta", "friction", "position_min", "position_max",
                 "velocity_max", "effort_max")


def _fields(part_names: tuple[str, ...]) -> tuple[str, ...]:
    """Payload value names in blob order for the parts ``part_names`` (proximal first)."""
    return (tuple(f"{part_names[0]}.{f}" for f in _PART_FIELDS)
            + tuple(f"joint.{f}" for f in _JOINT_FIELDS)
            + tuple(f"{name}.{f}" for name in part_names[1:] for f in _PART_FIELDS))


#: Names of the 36 payload values of a version-1 blob, in blob order.
PAYLOAD_FIELDS: tuple[str, ...] = _fields(("proximal", "distal"))

_OFFSET_VERSION = 2
_OFFSET_FLAGS = 3
_OFFSET_LENGTH = 4
_OFFSET_TYPE_NAME = 14
_OFFSET_OUTPUT_COUNT = HEADER.size


def blob_crc(blob: bytes | bytearray | memoryview) -> int:
    """The CRC-32 a blob must carry: zlib.crc32 of all but its last 4 bytes.

    :param blob: a whole blob, CRC included (its stored CRC is ignored).
    :return: the CRC as an unsigned 32-bit integer.
    """
    return zlib.crc32(memoryview(blob)[:-CRC.size]) & 0xFFFFFFFF


def blob_size(n_outputs: int = 1, *, version: int | None = None) -> int:
    """Size in bytes of the blob :func:`encode` writes for ``n_outputs`` output connectors.

    :param n_outputs: number of output connectors, 1 to :data:`OUTPUTS_MAX`.
    :param version: the format version, or ``None`` for the one :func:`encode`
        picks (1 for a single output, 2 otherwise).
    :return: 178 for version 1; ``119 + 60 * n_outputs`` for version 2.
    :raises ValidationError: if ``n_outputs`` or ``version`` is out of range, or
        version 1 is asked for several outputs.
    """
    n_outputs, version = _blob_args(n_outputs, version)
    if version == FORMAT_VERSION_1:
        return BLOB_SIZE
    return BLOB_SIZE_V2_FIXED + PART_SIZE * n_outputs


def payload_fields(n_outputs: int = 1, *, version: int | None = None) -> tuple[str, ...]:
    """Names of the float32 payload values, in blob order.

    Version 1 names the distal part ``distal``; version 2 names the part of
    output connector ``c`` ``distal[c]`` (as the module-library YAML does).
    The output count byte of version 2 is not a float32 and is not listed.

    :param n_outputs: number of output connectors, 1 to :data:`OUTPUTS_MAX`.
    :param version: as for :func:`blob_size`.
    :return: 36 names for version 1, 21 + 15·``n_outputs`` for version 2.
    :raises ValidationError: as :func:`blob_size`.
    """
    return _fields(_part_names(*_blob_args(n_outputs, version)))


def _blob_args(n_outputs: int, version: int | None) -> tuple[int, int]:
    """``n_outputs`` and the format version of :func:`blob_size`'s arguments, checked."""
    if isinstance(n_outputs, bool) or not isinstance(n_outputs, (int, np.integer)):
        raise ValidationError(f"n_outputs (={n_outputs!r}) must be an integer")
    if not 1 <= n_outputs <= OUTPUTS_MAX:
        raise ValidationError(f"n_outputs (={n_outputs}) must be in 1..{OUTPUTS_MAX}")
    return int(n_outputs), _writable_version(version, int(n_outputs), "a blob")


def _part_names(n_outputs: int, version: int) -> tuple[str, ...]:
    """Names of the parts in blob order: ``proximal``, then the distal parts."""
    if version == FORMAT_VERSION_1:
        return ("proximal", "distal")
    return ("proximal",) + tuple(f"distal[{c}]" for c in range(n_outputs))


def _writable_version(version: int | None, n_outputs: int, what: str) -> int:
    """The format version to write for ``n_outputs`` outputs (``None``: the oldest that fits)."""
    if version is None:
        return FORMAT_VERSION_1 if n_outputs == 1 else FORMAT_VERSION_2
    if isinstance(version, bool) or not isinstance(version, (int, np.integer)):
        raise ValidationError(f"version (={version!r}) must be an integer or None")
    if version not in FORMAT_VERSIONS:
        raise ValidationError(
            f"format version {version} cannot be written; this build writes versions "
            f"{', '.join(str(v) for v in FORMAT_VERSIONS)}")
    if version == FORMAT_VERSION_1 and n_outputs > 1:
        raise ValidationError(
            f"{what} with {n_outputs} output connectors does not fit format version 1 "
            f"(one output connector); use version 2, or version=None to pick it")
    return int(version)


def _part_values(part: PartParams) -> list[float]:
    return [part.a, part.alpha, part.p, part.n, part.delta, part.mass,
            *(float(x) for x in part.com), *inertia_to_six(part.inertia)]


def _payload_values(record: ModuleRecord) -> list[float]:
    """The float32 payload values in blob order: proximal, joint, every output connector."""
    j = record.joint
    values = (_part_values(record.proximal)
              + [j.delta, j.friction, j.position_min, j.position_max,
                 j.velocity_max, j.effort_max])
    for part in record.outputs:
        values += _part_values(part)
    return values


def _part_from_values(name: str, v: tuple[float, ...]) -> PartParams:
    try:
        return PartParams(a=v[0], alpha=v[1], p=v[2], n=v[3], delta=v[4], mass=v[5],
                          com=np.array(v[6:9]), inertia=inertia_from_six(v[9:15]))
    except ValidationError as err:
        # PartParams does not know which part it is; say so, as from_yaml_dict does.
        raise ValidationError(f"{name}.{err}") from err


def _record_from_values(uid: int, type_name: str, joint_type: JointType,
                        v: tuple[float, ...], version: int) -> ModuleRecord:
    """Build and validate a record from the float32 payload values (blob order).

    ``v`` holds 21 + 15·K values for K output connectors. The parts and the
    joint are built in blob order, so the first invalid value in the blob is
    the one reported.
    """
    n_outputs = (len(v) - 21) // 15
    names = _part_names(n_outputs, version)
    proximal = _part_from_values(names[0], v[:15])
    joint = JointParams(joint_type=joint_type, delta=v[15], friction=v[16],
                        position_min=v[17], position_max=v[18],
                        velocity_max=v[19], effort_max=v[20])
    outputs = [_part_from_values(names[1 + c], v[21 + 15 * c:36 + 15 * c])
               for c in range(n_outputs)]
    return ModuleRecord(uid=uid, type_name=type_name, proximal=proximal, joint=joint,
                        distal=outputs[0], extra_outputs=tuple(outputs[1:]))


def encode(record: ModuleRecord, *, version: int | None = None) -> bytes:
    """Serialise a module record into a blob.

    :param record: the record to store.
    :param version: the format version to write. ``None`` (the default) writes
        version 1 for a single-output module, bit for bit what earlier builds
        wrote, and version 2 only when ``record.n_outputs > 1``. ``2`` forces
        version 2 also for a single output (tooling, tests of version-2
        readers); ``1`` refuses a module with several outputs.
    :return: ``blob_size(record.n_outputs, version=version)`` bytes: 178 for
        version 1, 119 + 60·K for version 2 with K outputs.
    :raises TypeError: if ``record`` is not a :class:`ModuleRecord`.
    :raises ValidationError: if ``version`` is not 1, 2 or ``None``, or is 1
        for a module with several outputs; if a value is finite in float64 but
        overflows float32 (the message names the module and the field); or if
        the record is no longer valid once rounded to float32 (for instance
        position limits 1e-9 rad apart that round to the same float32): such a
        blob would not decode, so it is never written.
    """
    if not isinstance(record, ModuleRecord):
        raise TypeError(f"encode() needs a ModuleRecord, got {type(record).__name__}")
    n_outputs = record.n_outputs
    version = _writable_version(version, n_outputs, f"module {record.uid_hex}")
    if version == FORMAT_VERSION_1:
        layout, prefix = PAYLOAD, ()
    else:
        layout, prefix = PAYLOAD_V2[n_outputs], (n_outputs,)
    values = _payload_values(record)
    try:
        payload = layout.pack(*prefix, *values)
    except OverflowError:
        # struct refuses exactly the values that round to ±inf in float32;
        # find them to name them.
        bad = []
        for name, value in zip(payload_fields(n_outputs, version=version), values):
            try:
                struct.pack("<f", value)
            except OverflowError:
                bad.append(f"{name} (={value!r})")
        raise ValidationError(
            f"module {record.uid_hex}: {', '.join(bad)} overflows float32 (|x| must round to "
            f"at most {float(np.finfo(np.float32).max):.9g}); the blob stores float32") from None
    # Check that the stored values still make a valid record, so that every
    # blob written here decodes.
    try:
        _record_from_values(record.uid, record.type_name, record.joint.joint_type,
                            layout.unpack(payload)[len(prefix):], version)
    except ValidationError as err:
        raise ValidationError(
            f"module {record.uid_hex}: not storable in a float32 blob; after rounding "
            f"to float32: {err}") from err
    header = HEADER.pack(MAGIC, version, _JOINT_TYPE_CODES[record.joint.joint_type],
                         layout.size, record.uid, record.type_name.encode("ascii"))
    body = header + payload
    return body + CRC.pack(zlib.crc32(body) & 0xFFFFFFFF)


def decode(blob: bytes | bytearray | memoryview) -> ModuleRecord:
    """Parse and validate a blob of format version 1 or 2.

    The checks run in this order, and the first that fails raises: type,
    header size, magic, format version, flags (reserved bits, then joint type
    code), for version 2 the output count byte (present, then 1 to
    :data:`OUTPUTS_MAX`), payload length field (against the version and the
    output count), total size, CRC-32, type name, and finally the validation
    of the values as a :class:`ModuleRecord`.

    The version is not part of the record: ``blob[2]`` tells it, and
    ``encode(decode(blob), version=blob[2]) == blob`` for every accepted blob.

    :param blob: the blob; it is copied before it is parsed.
    :return: the validated record, with ``n_outputs`` distal parts.
    :raises BlobError: if any check fails; the message says what is wrong, at
        which byte offset, what was expected and what was found. A
        :class:`ValidationError` of the values is kept as ``__cause__``.
    """
    if not isinstance(blob, (bytes, bytearray, memoryview)):
        raise BlobError(
            f"blob must be bytes-like (bytes, bytearray or memoryview), got "
            f"{type(blob).__name__}")
    try:
        data = blob.tobytes() if isinstance(blob, memoryview) else bytes(blob)
    except ValueError as err:  # a released memoryview
        raise BlobError(f"blob cannot be read: {err}") from err
    size = len(data)
    if size < HEADER.size:
        raise BlobError(f"truncated: {size} bytes, the header needs {HEADER.size}")
    magic, version, flags, length, uid, raw_name = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise BlobError(
            f"bad magic at offset 0: expected {MAGIC!r} ({MAGIC.hex(' ')}), found {magic!r} "
            f"({magic.hex(' ')})")
    if version not in FORMAT_VERSIONS:
        supported = " and ".join(str(v) for v in FORMAT_VERSIONS)
        raise BlobError(
            f"format version {version} is not supported; this build reads versions "
            f"{supported} (offset {_OFFSET_VERSION})")
    if flags & RESERVED_FLAGS_MASK:
        raise BlobError(
            f"reserved flag bits set at offset {_OFFSET_FLAGS}: flags byte is {flags:#04x}, "
            f"bits {RESERVED_FLAGS_MASK:#04x} must be 0 in format version {version}")
    code = flags & JOINT_TYPE_MASK
    if code not in _JOINT_TYPES:
        known = ", ".join(f"{c} {jt.value}" for c, jt in sorted(_JOINT_TYPES.items()))
        raise BlobError(
            f"unknown joint type code {code} at offset {_OFFSET_FLAGS} (flags byte "
            f"{flags:#04x}); known codes: {known}")
    if version == FORMAT_VERSION_1:
        layout = PAYLOAD
        if length != layout.size:
            raise BlobError(
                f"bad length: payload length field at offset {_OFFSET_LENGTH} is {length}, "
                f"format version 1 needs {layout.size}")
    else:
        layout = _v2_layout(data, length)
    expected_size = HEADER.size + length + CRC.size
    if size != expected_size:
        what = "truncated" if size < expected_size else "trailing bytes"
        raise BlobError(
            f"bad length: blob is {size} bytes, expected {HEADER.size} (header) + {length} "
            f"(payload) + {CRC.size} (CRC) = {expected_size} ({what})")
    crc_offset = HEADER.size + length
    (stored_crc,) = CRC.unpack_from(data, crc_offset)
    computed_crc = blob_crc(data)  # the size check above put the CRC in the last 4 bytes
    if stored_crc != computed_crc:
        raise BlobError(
            f"CRC mismatch: stored CRC-32 at offset {crc_offset} is {stored_crc:#010x}, "
            f"CRC-32 of bytes 0..{crc_offset - 1} is {computed_crc:#010x}")
    where = f"blob of module {uid:#018x}"
    type_name = _decode_type_name(raw_name, where)
    values = layout.unpack_from(data, HEADER.size)
    if version != FORMAT_VERSION_1:
        values = values[OUTPUT_COUNT.size:]  # drop the output count
    try:
        return _record_from_values(uid, type_name, _JOINT_TYPES[code], values, version)
    except ValidationError as err:
        # ModuleRecord prefixes some messages with the module id; say it once.
        msg = str(err).removeprefix(f"module {uid:#018x}: ")
        raise BlobError(f"invalid values in {where}: {msg}") from err


def _v2_layout(data: bytes, length: int) -> struct.Struct:
    """The version-2 payload layout for the output count at offset 30, checked
    against the payload length field (before the CRC, like the rest of the header)."""
    if len(data) < _OFFSET_OUTPUT_COUNT + OUTPUT_COUNT.size:
        raise BlobError(
            f"truncated: {len(data)} bytes, a format version 2 blob needs "
            f"{_OFFSET_OUTPUT_COUNT + OUTPUT_COUNT.size} for its header and the output count "
            f"at offset {_OFFSET_OUTPUT_COUNT}")
    (n_outputs,) = OUTPUT_COUNT.unpack_from(data, _OFFSET_OUTPUT_COUNT)
    if not 1 <= n_outputs <= OUTPUTS_MAX:
        raise BlobError(
            f"bad output count: {n_outputs} at offset {_OFFSET_OUTPUT_COUNT}; format version 2 "
            f"holds 1 to {OUTPUTS_MAX} output connectors")
    layout = PAYLOAD_V2[n_outputs]
    if length != layout.size:
        raise BlobError(
            f"bad length: payload length field at offset {_OFFSET_LENGTH} is {length}, "
            f"format version 2 with {n_outputs} output connector{'s' if n_outputs > 1 else ''} "
            f"(count at offset {_OFFSET_OUTPUT_COUNT}) needs 1 + 84 + {n_outputs} × "
            f"{PART_SIZE} = {layout.size}")
    return layout


def _decode_type_name(raw: bytes, where: str) -> str:
    """The type name field: 1 to 16 ASCII characters, then NULs to the end."""
    end = raw.find(b"\0")
    end = len(raw) if end < 0 else end
    for i, byte in enumerate(raw[:end]):
        if byte >= 0x80:
            raise BlobError(
                f"type name of {where} is not ASCII: byte {byte:#04x} at offset "
                f"{_OFFSET_TYPE_NAME + i}")
    if end == 0:
        raise BlobError(
            f"type name of {where} is empty: offset {_OFFSET_TYPE_NAME} is NUL; expected 1 to "
            f"{TYPE_NAME_MAX} ASCII characters")
    for i in range(end, len(raw)):
        if raw[i] != 0:
            raise BlobError(
                f"type name of {where} is not NUL-padded: byte {raw[i]:#04x} at offset "
                f"{_OFFSET_TYPE_NAME + i} follows the NUL at offset {_OFFSET_TYPE_NAME + end}")
    return raw[:end].decode("ascii")


def quantize(record: ModuleRecord) -> ModuleRecord:
    """The record as the blob stores it: ``decode(encode(record))``.

    Every float is rounded to the nearest float32 and the inertia tensors are
    made exactly symmetric, for every output connector; uid, type name, joint
    type and the number of outputs are unchanged. Versions 1 and 2 store the
    same float32 values, so the result does not depend on the version.

    :param record: a valid record.
    :return: the record a module bus delivers for ``record``.
    :raises ValidationError: as :func:`encode`.
    """
    return decode(encode(record))
