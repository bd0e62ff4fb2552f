"""Where the installed YAML files live (config/); see library.load_assembly_and_library for an
assembly file's module library."""

from __future__ import annotations

from pathlib import Path

PACKAGE = "modrobot_ros"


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
