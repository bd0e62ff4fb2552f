"""config/*.yaml hold exactly the defaults the nodes declare.

Each node is started in a fresh rclpy context (its own domain) without
parameter overrides (but for the CAN interface of the bridge, see
BRIDGE_HERE), and every declared parameter is compared with the YAML.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from rclpy.parameter import Parameter

from modrobot_ros.can_runtime import BridgeConfig
from modrobot_ros.nodes.can_bridge import CanBridgeNode
from modrobot_ros.nodes.controller import ControllerNode
from modrobot_ros.nodes.discovery import DiscoveryNode
from modrobot_ros.nodes.model import ModelNode
from modrobot_ros.nodes.sim import SimNode

CONFIG = Path(__file__).resolve().parent.parent / "config"


# The bridge opens its CAN bus at start-up, and its default (socketcan can0) does not
# exist here (shared/ENVIRONMENT.md §3): it starts on `virtual`, and the YAML's value of
# that one parameter is compared with BridgeConfig, whose fields are the declared defaults.
BRIDGE_HERE = {"can_interface": "virtual"}


@pytest.mark.parametrize("node_class, file, name, overrides", [
    (SimNode, "sim.yaml", "modrobot_sim", {}),
    (DiscoveryNode, "discovery.yaml", "modrobot_discovery", {}),
    (ModelNode, "model.yaml", "modrobot_model", {}),
    (ControllerNode, "controller.yaml", "modrobot_controller", {}),
    (CanBridgeNode, "can_bridge.yaml", "modrobot_can_bridge", BRIDGE_HERE),
])
def test_yaml_matches_declared_defaults(ros_context, node_class, file, name, overrides) -> None:
    expected = yaml.safe_load((CONFIG / file).read_text())[name]["ros__parameters"]
    node = node_class(context=ros_context, parameter_overrides=[
        Parameter(k, value=v) for k, v in overrides.items()])
    try:
        for key in overrides:
            assert expected[key] == getattr(BridgeConfig(), key), f"{file}: {key}"
        # _parameters holds the declared Parameter objects, set or not (rclpy's
        # get_parameter() raises for a typed parameter without a value).
        declared = {p: node._parameters[p] for p in node._parameters
                    if p not in ("use_sim_time", "start_type_description_service")}
        assert set(declared) == set(expected), (sorted(declared), sorted(expected))
        for key, param in declared.items():
            if key in overrides:
                continue  # compared with BridgeConfig above
            value = param.value
            if value is None:  # declared by type with no default: the YAML writes []
                value = []
            if isinstance(value, (list, tuple)) or hasattr(value, "tolist"):
                value = list(value)
            assert value == expected[key], f"{file}: {key} is {expected[key]!r}, node declares {value!r}"
    finally:
        node.destroy_node()
