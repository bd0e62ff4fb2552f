"""Helpers shared by the nodes: parameter declaration and QoS profiles."""

from __future__ import annotations

from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from modrobot_ros.yaml_paths import default_assembly_path  # noqa: F401  (re-exported)

#: State-like topics late joiners need (chain, model, robot_description, bus status):
#: transient local, reliable, keep last 1 (as nav2's amcl_pose_qos).
LATCHED_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL,
                         history=HistoryPolicy.KEEP_LAST)


def declare(node: Node, name: str, default: Any, description: str, *,
            read_only: bool = True) -> Any:
    """Declare one parameter with a descriptor and return its value."""
    node.declare_parameter(name, default, ParameterDescriptor(description=description,
                                                              read_only=read_only))
    return node.get_parameter(name).value
