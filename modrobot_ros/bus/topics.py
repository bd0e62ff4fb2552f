"""The simulated module bus over ROS topics (the ``topics`` backend).

Modules (``modrobot_sim``) answer on ``<ns>/bus/announce`` with
``modrobot_msgs/ModuleAnnouncement`` whenever discovery publishes
``std_msgs/Empty`` on ``<ns>/bus/request``, and every heartbeat period: its
position in bus order, its parent's position and connector, and the output
connectors something is plugged into (``modrobot_ros.discovery``). This is
the only module outside ``modrobot_ros.nodes`` that imports rclpy: it needs the
discovery node to create its publisher and subscription.

Received messages are queued by the subscription callback (run by the node's
executor) and handed out by :meth:`TopicBus.recv`; waiting with a timeout only
makes sense when the executor spins in another thread.
"""

from __future__ import annotations

import collections
import threading

from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy
from std_msgs.msg import Empty

from modrobot_msgs.msg import ModuleAnnouncement
from modrobot_ros.bus import ModuleBus
from modrobot_ros.discovery import Announcement

#: Announcements are a stream: every module answers each request and each
#: heartbeat. Reliable, depth 100 so that a burst of 100 modules fits.
ANNOUNCE_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                          history=HistoryPolicy.KEEP_LAST)
REQUEST_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         history=HistoryPolicy.KEEP_LAST)

ANNOUNCE_TOPIC = "bus/announce"
REQUEST_TOPIC = "bus/request"


def announcement_from_msg(msg: ModuleAnnouncement) -> Announcement:
    """The core record of one announcement message."""
    return Announcement(uid=int(msg.uid), position=int(msg.position),
                        has_successor=bool(msg.has_successor), blob=bytes(msg.blob),
                        parent=int(msg.parent), parent_connector=int(msg.parent_connector),
                        connected_outputs=tuple(int(c) for c in msg.connected_outputs))


def announcement_to_msg(ann: Announcement, stamp=None) -> ModuleAnnouncement:
    """The message a module sends for ``ann`` (``stamp``: builtin_interfaces/Time or None)."""
    msg = ModuleAnnouncement(uid=ann.uid, position=ann.position, parent=ann.parent,
                             parent_connector=ann.parent_connector,
                             has_successor=ann.has_successor,
                             connected_outputs=list(ann.connected_outputs), blob=ann.blob)
    if stamp is not None:
        msg.stamp = stamp
    return msg


class TopicBus(ModuleBus):
    """Module announcements over ROS topics, relative to the node's namespace.

    :param node: the node that owns the publisher and the subscription.
    :param topic_prefix: prefix of the bus topics (default ``modrobot``).
    :param max_queue: announcements kept before the oldest are dropped.
    """

    name = "topics"

    def __init__(self, *, node: Node, topic_prefix: str = "modrobot", max_queue: int = 10000):
        super().__init__()
        self._node = node
        self._queue: collections.deque[Announcement] = collections.deque(maxlen=max_queue)
        self._cond = threading.Condition()
        prefix = topic_prefix.rstrip("/") + "/" if topic_prefix else ""
        self._pub = node.create_publisher(Empty, prefix + REQUEST_TOPIC, REQUEST_QOS)
        self._sub = node.create_subscription(ModuleAnnouncement, prefix + ANNOUNCE_TOPIC,
                                             self._on_announce, ANNOUNCE_QOS)

    def _on_announce(self, msg: ModuleAnnouncement) -> None:
        with self._cond:
            self._queue.append(announcement_from_msg(msg))
            self._cond.notify()

    def _recv_internal(self, timeout: float | None) -> tuple[Announcement | None, bool]:
        with self._cond:
            if not self._queue and timeout != 0.0:
                self._cond.wait(timeout)
            return (self._queue.popleft() if self._queue else None), True

    def _request_scan(self) -> None:
        self._pub.publish(Empty())

    def _shutdown(self) -> None:
        self._node.destroy_subscription(self._sub)
        self._node.destroy_publisher(self._pub)
