"""Where the YAML files live: the library an assembly file names, and the installed config."""

from __future__ import annotations

import os
from pathlib import Path

import yaml

from modrobot_ros.errors import AssemblyError

PACKAGE = "modrobot_ros"


def library_path_of(assembly_path: str | os.PathLike[str]) -> Path:
    """The module library file named by an assembly file (relative to that file)."""
    path = Path(assembly_path)
    try:
        with open(path, encoding="utf-8") as f:
            data = yaml.safe_load(f)
    except (OSError, yaml.YAMLError) as err:
        raise AssemblyError(f"cannot read assembly file {str(path)!r}: {err}") from err
    if not isinstance(data, dict) or "library" not in data:
        raise AssemblyError(f"assembly file {str(path)!r} has no 'library:' entry")
    return path.parent / str(data["library"])


def config_dir() -> Path:
    """The package's config/ directory: installed share/ first, then the source tree."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

        try:
            share = Path(get_package_share_directory(PACKAGE)) / "config"
            if share.is_dir():
                return share
        except PackageNotFoundError:
            pass
    except ImportError:
        pass
    return Path(__file__).resolve().parent.parent / "config"


def default_assembly_path() -> str:
    """The paper's [b-a-b-a-c] assembly file."""
    return str(config_dir() / "assemblies" / "paper_babac.yaml")
