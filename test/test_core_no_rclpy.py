"""The plain-Python core must import without rclpy or message packages (STYLE.md)."""

from __future__ import annotations

import subprocess
import sys

CORE_MODULES = [
    "modrobot_ros.errors", "modrobot_ros.records", "modrobot_ros.assembly",
    "modrobot_ros.frames", "modrobot_ros.library", "modrobot_ros.codec",
    "modrobot_ros.synthesis", "modrobot_ros.newton_euler", "modrobot_ros.model",
    "modrobot_ros.urdf", "modrobot_ros.trajectory", "modrobot_ros.control",
    "modrobot_ros.simulation", "modrobot_ros.experiments", "modrobot_ros.discovery",
    "modrobot_ros.bus", "modrobot_ros.sim_bus", "modrobot_ros.model_service",
    "modrobot_ros.report", "modrobot_ros.yaml_paths", "modrobot_ros.cli.inspect",
    "modrobot_ros.can_protocol", "modrobot_ros.ik", "modrobot_ros.aim",
    "modrobot_ros.cli.aim2assembly", "modrobot_ros.plant",
]

# Run in a fresh interpreter so modules imported by other tests do not hide an import.
PROBE = """
import sys
class Block:
    def find_spec(self, name, path=None, target=None):
        top = name.split('.')[0]
        if top in ('rclpy', 'modrobot_msgs', 'std_msgs', 'sensor_msgs', 'diagnostic_msgs',
                   'trajectory_msgs', 'geometry_msgs', 'can'):
            raise ImportError(f'blocked import of {name}')
        return None
sys.meta_path.insert(0, Block())
import importlib, importlib.util
for name in sys.argv[1:]:
    importlib.import_module(name)
optional = [m for m in ('modrobot_ros.controller',) if importlib.util.find_spec(m)]
for name in optional:
    importlib.import_module(name)
print('ok')
"""


def test_core_imports_without_rclpy() -> None:
    result = subprocess.run([sys.executable, "-c", PROBE, *CORE_MODULES], capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().endswith("ok")
