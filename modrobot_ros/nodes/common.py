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


#: Longest single wait of :class:`SteppedEventsExecutor`, s. It also bounds how late
#: the watchdog can be when rclpy 7.1.5's EventsExecutor misses the re-timed timer
#: (seen once in CI: zero effort 1.0 s after the states stopped with a 0.5 s wait);
#: while joint states arrive every spin_once returns on an event, so this costs nothing.
EVENTS_WAIT_S = 0.05


class SteppedEventsExecutor:
    """rclpy's EventsExecutor, always waiting with a finite timeout.

    In rclpy 7.1 (Jazzy) the EventsExecutor's ``spin()``, and its
    ``spin_once()`` without a timeout (which ``rclpy.spin()`` calls), busy-spin
    at 100 % CPU and run no callback at all, not even a timer's, and SIGTERM
    does not stop them; ``spin_once(timeout_sec=...)`` works
    (docs/PERFORMANCE.md, "Control loop (issue 5)"). This wrapper gives
    ``rclpy.spin()`` what it calls, replacing "no timeout" by
    :data:`EVENTS_WAIT_S`: waking up every ``EVENTS_WAIT_S`` when idle costs
    nothing measurable.
    """

    def __init__(self, *, context=None) -> None:
        from rclpy.experimental import EventsExecutor

        self._executor = EventsExecutor(context=context)

    @property
    def context(self):
        return self._executor.context

    def add_node(self, node: Node) -> bool:
        return self._executor.add_node(node)

    def remove_node(self, node: Node) -> None:
        self._executor.remove_node(node)

    def spin_once(self, timeout_sec: float | None = None) -> None:
        if timeout_sec is None or timeout_sec < 0:
            timeout_sec = EVENTS_WAIT_S
        self._executor.spin_once(timeout_sec=timeout_sec)

    def shutdown(self, timeout_sec: float | None = None) -> bool:
        return self._executor.shutdown(timeout_sec)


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
