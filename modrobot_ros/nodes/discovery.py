"""modrobot_discovery: collect module blobs, learn the order, publish the chain.

Thin adapter around :class:`modrobot_ros.discovery.ChainAssembler` and a
:class:`modrobot_ros.bus.ModuleBus` picked by the ``bus`` parameter.

* ``modrobot/chain`` (modrobot_msgs/ModuleChain, transient local): published
  only when the chain is complete and valid, and again whenever it changes.
* ``modrobot/bus_status`` (modrobot_msgs/BusStatus, transient local): SCANNING,
  COMPLETE or FAULT, on every change. A consumer that must not act on an
  outdated chain watches this.
* ``/diagnostics`` (diagnostic_msgs/DiagnosticArray): one ERROR status per
  failing module, naming its id and the reason; OK once the chain is valid.
* ``~/rescan`` (modrobot_msgs/Rescan): forget everything and enumerate again.
"""

from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from modrobot_msgs.msg import BusStatus, ModuleChain
from modrobot_msgs.srv import Rescan
from modrobot_ros.bus import open_bus
from modrobot_ros.discovery import BusState, ChainAssembler, Evaluation
from modrobot_ros.errors import ModRobotError
from modrobot_ros.nodes.common import LATCHED_QOS, declare, run_node
from modrobot_ros.nodes.conversions import chain_to_msg

#: How often a persisting fault is re-reported on /diagnostics, s.
DIAGNOSTICS_PERIOD = 1.0


class DiscoveryNode(Node):
    """ROS adapter: bus → ChainAssembler → chain, status and diagnostics."""

    def __init__(self, **kwargs) -> None:
        super().__init__("modrobot_discovery", **kwargs)
        # Declare all parameters.
        bus_name = declare(self, "bus", "topics", "module bus backend: topics (can: see docs)")
        prefix = declare(self, "topic_prefix", "modrobot", "prefix of the bus topics")
        period = declare(self, "poll_period_s", 0.02, "how often the bus is read and judged, s")
        heartbeat_timeout = declare(self, "heartbeat_timeout_s", 1.0,
                                    "a module silent this long is considered removed, s")
        settle = declare(self, "settle_time_s", 1.0,
                         "how long an incomplete chain may wait for a module before it is a "
                         "fault, s")
        for name, value in (("poll_period_s", period), ("heartbeat_timeout_s", heartbeat_timeout),
                            ("settle_time_s", settle)):
            if not value > 0:
                raise ValueError(f"parameter {name} (={value}) must be > 0")
        self.bus = open_bus(bus_name, node=self, topic_prefix=prefix) if bus_name == "topics" \
            else open_bus(bus_name)
        self.assembler = ChainAssembler(source=self.bus.name, heartbeat_timeout=heartbeat_timeout,
                                        settle_time=settle)
        self._chain_pub = self.create_publisher(ModuleChain, "modrobot/chain", LATCHED_QOS)
        self._status_pub = self.create_publisher(BusStatus, "modrobot/bus_status", LATCHED_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_service(Rescan, "~/rescan", self._on_rescan)
        self._published_id: str | None = None
        self._last_status: tuple | None = None
        self._last_diag = -1e9
        self.create_timer(period, self._poll)
        self.bus.request_scan()
        self.get_logger().info(f"discovering modules on the {self.bus.name} bus")

    def _on_rescan(self, _request: Rescan.Request, response: Rescan.Response):
        self.assembler.clear()
        self._published_id = None
        self._last_status = None
        try:
            self.bus.request_scan()
            response.success, response.message = True, "rescan requested"
        except ModRobotError as err:
            response.success, response.message = False, f"rescan failed: {err}"
        self.get_logger().info(response.message)
        return response

    def _poll(self) -> None:
        now = time.monotonic()
        try:
            while (ann := self.bus.recv(0.0)) is not None:
                self.assembler.add(ann, now)
        except ModRobotError as err:
            self.get_logger().error(f"bus read failed: {err}", throttle_duration_sec=1.0)
        result = self.assembler.evaluate(now)
        self._publish_status(result)
        if result.state is BusState.COMPLETE and result.chain is not None:
            if result.chain.configuration_id != self._published_id:
                self._chain_pub.publish(chain_to_msg(result.chain, self.get_clock().now().to_msg()))
                self._published_id = result.chain.configuration_id
                types = "-".join(m.record.type_name for m in result.chain.modules)
                self.get_logger().info(
                    f"chain complete: [{types}], {len(result.chain.modules)} modules, "
                    f"configuration {self._published_id}")
                self._publish_diagnostics(result, force=True)
        elif result.state is BusState.FAULT:
            self._publish_diagnostics(result)

    def _publish_status(self, result: Evaluation) -> None:
        config = result.chain.configuration_id if result.chain is not None else ""
        key = (int(result.state), config, result.modules_seen, result.message)
        if key == self._last_status:
            return
        if result.state is BusState.FAULT:
            self.get_logger().error(f"bus fault, no chain published: {result.message}")
        elif result.state is BusState.SCANNING and self._last_status is not None:
            self.get_logger().info(result.message)
        self._last_status = key
        msg = BusStatus(state=int(result.state), configuration_id=config,
                        modules_seen=result.modules_seen, message=result.message)
        msg.header.stamp = self.get_clock().now().to_msg()
        self._status_pub.publish(msg)

    def _publish_diagnostics(self, result: Evaluation, *, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_diag < DIAGNOSTICS_PERIOD:
            return
        self._last_diag = now
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        if result.state is BusState.COMPLETE and result.chain is not None:
            array.status.append(DiagnosticStatus(
                level=DiagnosticStatus.OK, name="modrobot_discovery: chain",
                message=result.message, hardware_id=self.bus.name,
                values=[KeyValue(key="configuration_id", value=result.chain.configuration_id)]))
        for fault in result.faults:
            array.status.append(DiagnosticStatus(
                level=DiagnosticStatus.ERROR, name=f"modrobot_discovery: module {fault.uid:#018x}",
                message=fault.reason, hardware_id=f"{fault.uid:#018x}",
                values=[KeyValue(key="uid", value=f"{fault.uid:#018x}"),
                        KeyValue(key="position", value=str(fault.position))]))
        self._diag_pub.publish(array)

    def destroy_node(self) -> None:
        self.bus.shutdown()
        super().destroy_node()


def main(args=None) -> None:
    run_node(DiscoveryNode, args, name="modrobot_discovery")


if __name__ == "__main__":
    main()
