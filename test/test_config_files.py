"""config/*.yaml hold exactly the defaults the nodes declare.

Each node is started in a fresh rclpy context (its own domain) without
parameter overrides, and every declared parameter is compared with the YAML.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from modrobot_ros.nodes.controller import ControllerNode
from modrobot_ros.nodes.discovery import DiscoveryNode
from modrobot_ros.nodes.model import ModelNode
from modrobot_ros.nodes.sim import SimNode

CONFIG = Path(__file__).resolve().parent.parent / "config"


@pytest.mark.parametrize("node_class, file, name", [
    (SimNode, "sim.yaml", "modrobot_sim"),
    (DiscoveryNode, "discovery.yaml", "modrobot_discovery"),
    (ModelNode, "model.yaml", "modrobot_model"),
    (ControllerNode, "controller.yaml", "modrobot_controller"),
])
def test_yaml_matches_declared_defaults(ros_context, node_class, file, name) -> None:
    expected = yaml.safe_load((CONFIG / file).read_text())[name]["ros__parameters"]
    node = node_class(context=ros_context)
    try:
        # _parameters holds the declared Parameter objects, set or not (rclpy's
        # get_parameter() raises for a typed parameter without a value).
        declared = {p: node._parameters[p] for p in node._parameters
                    if p not in ("use_sim_time", "start_type_description_service")}
        assert set(declared) == set(expected), (sorted(declared), sorted(expected))
        for key, param in declared.items():
            value = param.value
            if value is None:  # declared by type with no default: the YAML writes []
                value = []
            if isinstance(value, (list, tuple)) or hasattr(value, "tolist"):
                value = list(value)
            assert value == expected[key], f"{file}: {key} is {expected[key]!r}, node declares {value!r}"
    finally:
        node.destroy_node()
