"""YAML module libraries and assembly files (``config/modules``, ``config/assemblies``).

A module library maps type names to module parameters (Giusti & Althoff 2015,
Tables I–II, SI units; inertia as ``[ixx, iyy, izz, ixy, ixz, iyz]`` about the
connector-frame origin)::

    modules:
      b:
        joint_type: revolute
        proximal: {a: 0.0, alpha: 0.0, p: -0.1, n: 0.0, delta: 0.0, mass: 0.5,
                   com: [0, 0, 0.05], inertia: [2.0e-3, 2.0e-3, 0.65e-3, 0, 0, 0]}
        distal:   {...}
        joint:    {delta: 0.0, friction: 3.0,
                   limits: {position: [-3.1416, 3.1416], velocity: 3.0, effort: 20.0}}

An assembly file names a library (relative to itself) and the modules in bus
order, base first::

    library: ../modules/paper_table3.yaml
    chain: [b, a, b, a, c]          # an entry may also be {type: b, uid: 0x1234}
    base: {xyz: [0, 0, 0], rpy: [0, 0, 0]}   # optional, world2base
    gravity: [0, 0, -9.81]          # optional, world frame, m/s²

A module without an explicit uid gets :func:`derived_uid` of its type and
position, so every run sees the same ids.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import yaml

from modrobot_ros.assembly import DEFAULT_GRAVITY, Assembly
from modrobot_ros.errors import AssemblyError, ValidationError
from modrobot_ros.frames import rpy_to_matrix
from modrobot_ros.records import ModuleRecord


def derived_uid(type_name: str, index: int) -> int:
    """A deterministic 64-bit uid for the ``index``-th module (0-based) of type ``type_name``.

    The top bit is set so derived ids never collide with small hand-given ids.
    """
    digest = hashlib.blake2b(f"modrobot:{type_name}:{index}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big") | (1 << 63)


def _read_yaml(path: Path, what: str) -> Any:
    try:
        with open(path, encoding="utf-8") as f:
            return yaml.safe_load(f)
    except FileNotFoundError as err:
        raise AssemblyError(f"{what} file {str(path)!r} does not exist") from err
    except OSError as err:
        raise AssemblyError(f"cannot read {what} file {str(path)!r}: {err}") from err
    except yaml.YAMLError as err:
        raise AssemblyError(f"{what} file {str(path)!r} is not valid YAML: {err}") from err


def load_library(path: str | os.PathLike[str]) -> dict[str, Mapping[str, Any]]:
    """Read a module library file.

    Every entry is validated once (with a placeholder uid) so that a bad
    library fails on load, naming the file, the module type and the field.

    :param path: the YAML file.
    :return: type name → the entry's mapping (use :func:`make_record`).
    :raises AssemblyError: if the file is missing, not YAML or has no ``modules`` mapping.
    :raises ValidationError: if an entry is invalid.
    """
    path = Path(path)
    data = _read_yaml(path, "module library")
    if not isinstance(data, Mapping) or not isinstance(data.get("modules"), Mapping):
        raise AssemblyError(f"module library {str(path)!r} must contain a 'modules:' mapping")
    library: dict[str, Mapping[str, Any]] = {}
    for name, entry in data["modules"].items():
        name = str(name)
        try:
            ModuleRecord.from_yaml_dict(0, name, entry)
        except ValidationError as err:
            raise ValidationError(f"{path}: module type {name!r}: {err}") from err
        library[name] = entry
    return library


def make_record(library: Mapping[str, Mapping[str, Any]], type_name: str, uid: int) -> ModuleRecord:
    """The record of a module of ``type_name`` with id ``uid``.

    :raises AssemblyError: if the library has no such type.
    :raises ValidationError: if the entry or the uid is invalid.
    """
    if type_name not in library:
        raise AssemblyError(
            f"module type {type_name!r} is not in the library; known types: {sorted(library)}")
    return ModuleRecord.from_yaml_dict(uid, type_name, library[type_name])


def parse_base(base: Any) -> np.ndarray:
    """``{xyz: [x, y, z], rpy: [roll, pitch, yaw]}`` (m, rad; URDF order) → world2base 4×4."""
    if base is None:
        return np.eye(4)
    if not isinstance(base, Mapping) or set(base) - {"xyz", "rpy"}:
        raise AssemblyError(f"base (={base!r}) must be a mapping with keys xyz and rpy")
    try:
        xyz = np.asarray(base.get("xyz", [0, 0, 0]), dtype=np.float64).reshape(3)
        rpy = np.asarray(base.get("rpy", [0, 0, 0]), dtype=np.float64).reshape(3)
    except (TypeError, ValueError) as err:
        raise AssemblyError(f"base (={base!r}): xyz and rpy must be three numbers each") from err
    if not (np.all(np.isfinite(xyz)) and np.all(np.isfinite(rpy))):
        raise AssemblyError(f"base (={base!r}) must be finite")
    t = np.eye(4)
    t[:3, :3] = rpy_to_matrix(rpy)
    t[:3, 3] = xyz
    return t


def load_assembly(path: str | os.PathLike[str]) -> Assembly:
    """Read an assembly file and its library into an :class:`Assembly`.

    :param path: the assembly YAML file.
    :raises AssemblyError: on a missing file, unknown module type, bad entry or bad base/gravity.
    :raises ValidationError: if a module's parameters are invalid.
    """
    path = Path(path)
    data = _read_yaml(path, "assembly")
    if not isinstance(data, Mapping):
        raise AssemblyError(f"assembly file {str(path)!r} must be a mapping")
    unknown = set(data) - {"library", "chain", "base", "gravity"}
    if unknown:
        raise AssemblyError(
            f"assembly file {str(path)!r}: unknown key(s) {sorted(unknown)}; allowed: library, "
            f"chain, base, gravity")
    if "library" not in data:
        raise AssemblyError(f"assembly file {str(path)!r} has no 'library:' entry")
    library = load_library(path.parent / str(data["library"]))
    chain = data.get("chain")
    if not isinstance(chain, list) or not chain:
        raise AssemblyError(f"assembly file {str(path)!r}: 'chain:' must be a non-empty list")
    records = []
    for index, entry in enumerate(chain):
        if isinstance(entry, str):
            type_name, uid = entry, derived_uid(entry, index)
        elif isinstance(entry, Mapping) and "type" in entry and set(entry) <= {"type", "uid"}:
            type_name = str(entry["type"])
            uid = entry.get("uid", derived_uid(type_name, index))
            if isinstance(uid, bool) or not isinstance(uid, int):
                raise AssemblyError(
                    f"assembly file {str(path)!r}: chain[{index}] uid (={uid!r}) must be an integer")
        else:
            raise AssemblyError(
                f"assembly file {str(path)!r}: chain[{index}] (={entry!r}) must be a type name or "
                f"{{type: NAME, uid: INT}}")
        try:
            records.append(make_record(library, type_name, uid))
        except (AssemblyError, ValidationError) as err:
            raise type(err)(f"assembly file {str(path)!r}: chain[{index}]: {err}") from err
    gravity = data.get("gravity", list(DEFAULT_GRAVITY))
    try:
        gravity_arr = np.asarray(gravity, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise AssemblyError(f"gravity (={gravity!r}) must be three numbers") from err
    return Assembly.chain(records, world2base=parse_base(data.get("base")), gravity=gravity_arr)
