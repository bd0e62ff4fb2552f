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
from modrobot_ros.frames import matrix_to_rpy, rpy_to_matrix
from modrobot_ros.records import ModuleRecord


def derived_uid(type_name: str, index: int) -> int:
    """A deterministic 64-bit uid for the ``index``-th module (0-based) of type ``type_name``.

    The top bit is set so derived ids never collide with small hand-given ids.
    """
    digest = hashlib.blake2b(f"modrobot:{type_name}:{index}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big") | (1 << 63)


def read_yaml(path: str | os.PathLike[str], what: str) -> Any:
    """The parsed content of a YAML file, every failure an :class:`AssemblyError`.

    :param path: the file.
    :param what: what the file is, for the message (``"assembly"`` → "assembly file ...").
    :raises AssemblyError: if the file is missing, unreadable or not valid YAML.
    """
    path = Path(path)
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
    return _library_from_mapping(read_yaml(path, "module library"), repr(str(path)))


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


def _library_from_mapping(data: Any, where: str) -> dict[str, Mapping[str, Any]]:
    """Validate every entry of a ``{modules: {...}}`` mapping (a file's or an inline one)."""
    if not isinstance(data, Mapping) or not isinstance(data.get("modules"), Mapping):
        raise AssemblyError(f"module library {where} must contain a 'modules:' mapping")
    library: dict[str, Mapping[str, Any]] = {}
    for name, entry in data["modules"].items():
        name = str(name)
        try:
            ModuleRecord.from_yaml_dict(0, name, entry)
        except ValidationError as err:
            raise ValidationError(f"{where}: module type {name!r}: {err}") from err
        library[name] = entry
    return library


def _entry_type_uid(entry: Any, index: int, where: str, keys: set[str]) -> tuple[str, int]:
    if isinstance(entry, str):
        return entry, derived_uid(entry, index)
    if isinstance(entry, Mapping) and "type" in entry and set(entry) <= keys:
        type_name = str(entry["type"])
        uid = entry.get("uid", derived_uid(type_name, index))
        if isinstance(uid, bool) or not isinstance(uid, int):
            raise AssemblyError(f"{where} uid (={uid!r}) must be an integer")
        return type_name, uid
    allowed = ", ".join(sorted(keys))
    raise AssemblyError(f"{where} (={entry!r}) must be a type name or a mapping with keys "
                        f"{allowed} (type required)")


_TREE_KEYS = {"type", "uid", "name", "parent", "connector"}


def load_assembly(path: str | os.PathLike[str]) -> Assembly:
    """Read an assembly file and its library into an :class:`Assembly`.

    See :func:`load_assembly_and_library` for the file format and errors.
    """
    return load_assembly_and_library(path)[0]


def load_assembly_and_library(path: str | os.PathLike[str]
                              ) -> tuple[Assembly, dict[str, Mapping[str, Any]]]:
    """Read an assembly file: the :class:`Assembly` and the module library it uses
    (type name → entry; the simulator plugs further modules from it).

    A serial arm is given as ``chain: [b, a, ...]``; a tree as ``modules:``, a
    list in bus order (parents before children) whose entries are
    ``{type, uid?, name?, parent?, connector?}``: ``parent`` names an earlier
    entry (by ``name``, or by 0-based index), ``connector`` is the parent's
    output connector (default 0). An entry without ``parent`` hangs on the
    entry before it (the first one on the base). ``library`` is a path
    (relative to the assembly file), a list of paths (merged; a type defined
    twice is an error) or an inline ``{modules: {...}}`` mapping.

    :param path: the assembly YAML file.
    :raises AssemblyError: on a missing file, unknown module type, bad entry or bad base/gravity.
    :raises ValidationError: if a module's parameters are invalid.
    """
    path = Path(path)
    where = f"assembly file {str(path)!r}"
    data = read_yaml(path, "assembly")
    if not isinstance(data, Mapping):
        raise AssemblyError(f"{where} must be a mapping")
    unknown = set(data) - {"library", "chain", "modules", "base", "gravity"}
    if unknown:
        raise AssemblyError(
            f"{where}: unknown key(s) {sorted(unknown)}; allowed: library, chain, modules, base, "
            f"gravity")
    if "library" not in data:
        raise AssemblyError(f"{where} has no 'library:' entry")
    library = _assembly_library(data["library"], path, where)
    if ("chain" in data) == ("modules" in data):
        raise AssemblyError(f"{where}: give exactly one of 'chain:' (a serial arm) or 'modules:' "
                            f"(a tree)")
    key = "chain" if "chain" in data else "modules"
    entries = data[key]
    if not isinstance(entries, list) or not entries:
        raise AssemblyError(f"{where}: '{key}:' must be a non-empty list")
    records, parents, connectors = [], [], []
    names: dict[str, int] = {}
    for index, entry in enumerate(entries):
        at = f"{where}: {key}[{index}]"
        keys = {"type", "uid"} if key == "chain" else _TREE_KEYS
        type_name, uid = _entry_type_uid(entry, index, at, keys)
        parent, connector = index - 1, 0
        if isinstance(entry, Mapping) and key == "modules":
            name = entry.get("name")
            if name is not None:
                name = str(name)
                if name in names:
                    raise AssemblyError(f"{at}: name {name!r} is already used by entry {names[name]}")
                names[name] = index
            if "parent" in entry:
                parent = _parent_index(entry["parent"], names, index, at)
            connector = entry.get("connector", 0)
            if isinstance(connector, bool) or not isinstance(connector, int) or connector < 0:
                raise AssemblyError(f"{at}: connector (={connector!r}) must be an integer >= 0")
        try:
            records.append(make_record(library, type_name, uid))
        except (AssemblyError, ValidationError) as err:
            raise type(err)(f"{at}: {err}") from err
        parents.append(parent)
        connectors.append(connector)
    gravity = data.get("gravity", list(DEFAULT_GRAVITY))
    try:
        gravity_arr = np.asarray(gravity, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise AssemblyError(f"gravity (={gravity!r}) must be three numbers") from err
    try:
        assembly = Assembly.tree(records, parents, connectors,
                                 world2base=parse_base(data.get("base")), gravity=gravity_arr)
    except AssemblyError as err:
        raise AssemblyError(f"{where}: {err}") from err
    return assembly, library


def _assembly_library(spec: Any, path: Path, where: str) -> dict[str, Mapping[str, Any]]:
    """The library of an assembly file: a path, a list of paths, or an inline mapping."""
    if isinstance(spec, Mapping):
        return _library_from_mapping(spec, f"{where} (inline library)")
    if isinstance(spec, str):
        return load_library(path.parent / spec)
    if not isinstance(spec, list) or not spec:
        raise AssemblyError(f"{where}: 'library:' (={spec!r}) must be a path, a list of paths or "
                            f"an inline {{modules: ...}} mapping")
    merged: dict[str, Mapping[str, Any]] = {}
    origin: dict[str, str] = {}
    for item in spec:
        if not isinstance(item, str):
            raise AssemblyError(f"{where}: library entry {item!r} must be a path")
        for name, entry in load_library(path.parent / item).items():
            if name in merged:
                raise AssemblyError(f"{where}: module type {name!r} is defined in both "
                                    f"{origin[name]!r} and {item!r}")
            merged[name], origin[name] = entry, item
    return merged


def _parent_index(parent: Any, names: Mapping[str, int], index: int, at: str) -> int:
    if parent is None or parent == "base":
        return -1
    if isinstance(parent, bool):
        raise AssemblyError(f"{at}: parent (={parent!r}) must be a name or an index")
    if isinstance(parent, int):
        if not 0 <= parent < index:
            raise AssemblyError(f"{at}: parent index {parent} must name an earlier entry "
                                f"(0..{index - 1})")
        return parent
    if str(parent) not in names:
        raise AssemblyError(f"{at}: parent {parent!r} is not the name of an earlier entry; "
                            f"known: {sorted(names)}")
    return names[str(parent)]


def assembly_to_yaml(assembly: Assembly, type_names: Mapping[int, str] | None = None
                     ) -> dict[str, Any]:
    """An assembly-file mapping with an inline library that :func:`load_assembly` reads back.

    Each module becomes its own library type (``<type_name>`` when all modules of
    that type have equal parameters, else ``<type_name>_<index>``), so the file is
    self-contained.

    :param type_names: optional uid → library type name overrides.
    """
    types: dict[str, dict[str, Any]] = {}
    entries = []
    for i, m in enumerate(assembly.modules):
        name = (type_names or {}).get(m.uid, m.type_name)
        entry = m.to_yaml_dict()
        if name in types and types[name] != entry:
            name = f"{name}_{i}"
        types[name] = entry
        item: dict[str, Any] = {"name": f"m{i}", "type": name, "uid": m.uid}
        if assembly.parents[i] >= 0:
            item["parent"] = f"m{assembly.parents[i]}"
            item["connector"] = assembly.parent_connectors[i]
        else:
            item["parent"] = "base"
        entries.append(item)
    base = np.asarray(assembly.world2base)
    return {"library": {"modules": types}, "modules": entries,
            "base": {"xyz": [float(x) for x in base[:3, 3]],
                     "rpy": [float(x) for x in matrix_to_rpy(base[:3, :3])]},
            "gravity": [float(x) for x in assembly.gravity]}
