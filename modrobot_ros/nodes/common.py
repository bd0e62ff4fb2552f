"""Helpers shared by the nodes: parameter declaration, QoS profiles and ``main()``."""

from __future__ import annotations

import sys
from typing import Any, Callable, Sequence

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from modrobot_ros.errors import ModRobotError
from modrobot_ros.realtime import GcPacer, configure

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


def run_node(factory: Callable[[], Node | Sequence[Node]], args: list[str] | None = None, *,
             name: str, executor: Callable[[], Any] | None = None) -> None:
    """The Jazzy ``main()`` of every node: init, spin, shut down on Ctrl-C or external shutdown.

    :param factory: builds the node, or several nodes spun by one executor (after
        ``rclpy.init``).
    :param args: command-line arguments for ``rclpy.init`` (``--ros-args ...``).
    :param name: the node's (or program's) name, for the start-up error log.
    :param executor: builds the executor to spin with; default rclpy's global
        single-threaded executor.
    """
    rclpy.init(args=args)
    nodes: list[Node] = []
    failed = False
    spinner = None
    try:
        made = factory()
        nodes = [made] if isinstance(made, Node) else list(made)
        # Process-wide real-time settings, once every thread (DDS's too) exists.
        for node in nodes:
            if hasattr(node, "start_realtime"):
                node.start_realtime()
        # What rclpy.spin() does, for any number of nodes.
        spinner = rclpy.get_global_executor() if executor is None else executor()
        for node in nodes:
            spinner.add_node(node)
        while spinner.context.ok():
            spinner.spin_once()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ModRobotError, ValueError) as err:
        # A bad parameter or file at start-up: one clear line, not a traceback.
        rclpy.logging.get_logger(name).fatal(f"cannot start: {err}")
        failed = True
    finally:
        for node in reversed(nodes):
            if spinner is not None:
                spinner.remove_node(node)
            node.destroy_node()
        rclpy.try_shutdown()
    if failed:
        sys.exit(2)


def start_realtime(node: Node, priority: int, lock_memory: bool, pacer: GcPacer) -> None:
    """Apply :func:`modrobot_ros.realtime.configure` to this process for ``node``, and
    log what it achieved (one warning per refused step)."""
    report = configure(priority, memory=lock_memory and priority > 0, pacer=pacer)
    for warning in report.warnings:
        node.get_logger().warn(warning)
    node.get_logger().info(f"real-time: {report.summary()}")
