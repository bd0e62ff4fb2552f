"""The built modrobot_msgs interface package: its types serialise and travel over DDS.

Checks that ``msg_defs/`` was generated and installed by colcon (scripts/setup.sh)
and that the workspace environment (scripts/env.sh) finds it: a fully filled
ModuleDescriptor survives rclpy's CDR serialisation unchanged, and one published
by a node arrives at another node over real Fast DDS.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

try:
    from modrobot_msgs.msg import JointParameters, ModuleDescriptor, PartParameters
except ImportError as err:  # pragma: no cover - only without the workspace environment
    raise ImportError(
        'modrobot_msgs is not importable: build it with scripts/setup.sh and run the '
        'tests with the environment of scripts/env.sh (make test)') from err

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message

from ros_helpers import spin_until

#: How long the DDS test waits for discovery and delivery, s. Discovery on
#: loopback takes well under a second; the margin is for a loaded CI machine.
DELIVERY_TIMEOUT = 20.0


def _part(seed: float) -> PartParameters:
    """A part with every field set to a distinct, non-default value."""
    return PartParameters(
        a=0.1 * seed, alpha=-math.pi / 2, p=0.25 + seed, n=-0.125, delta=math.pi / 3 * seed,
        mass=1.5 + seed,
        com=[0.01, -0.02, 0.03 * seed],
        inertia=[1e-2, 2e-2, 3e-2 * seed, -1e-4, 2e-4, -3e-4],
    )


def _filled_descriptor() -> ModuleDescriptor:
    """A ModuleDescriptor with every field, nested ones included, away from its default.

    Edge values where a width or sign matters: the largest uint64 uid, the
    base parent -1, every byte value in the blob and a non-ASCII-safe-looking
    but ASCII type name.
    """
    return ModuleDescriptor(
        uid=2**64 - 1,
        type_name='babac_a-1.0',
        parent=-1,
        parent_connector=3,
        blob=bytes(range(256)),
        proximal=_part(1.0),
        joint=JointParameters(
            joint_type=JointParameters.PRISMATIC, delta=-math.pi, friction=0.7,
            position_min=-0.5, position_max=0.5, velocity_max=2.0, effort_max=40.0),
        distal=_part(2.0),
        extra_outputs=[_part(3.0), _part(4.0)],
    )


def _fields(msg: Any) -> list[tuple[str, Any]]:
    """Flatten a message into ``(dotted name, plain Python value)`` pairs, leaves only."""
    out = []
    for name in msg.get_fields_and_field_types():
        value = getattr(msg, name)
        if hasattr(value, 'get_fields_and_field_types'):
            out += [(f'{name}.{sub}', v) for sub, v in _fields(value)]
        elif isinstance(value, (np.ndarray, list, tuple)) or type(value).__name__ == 'array':
            out.append((name, [float(x) if isinstance(x, float) else x for x in value]))
        else:
            out.append((name, value))
    return out


def assert_fields_equal(got: Any, want: Any) -> None:
    """Assert that two messages agree in every leaf field, naming the first that differs."""
    got_fields, want_fields = _fields(got), _fields(want)
    assert [n for n, _ in got_fields] == [n for n, _ in want_fields]
    for (name, g), (_, w) in zip(got_fields, want_fields):
        # Exact: CDR copies float64 bit for bit, so nothing may be rounded.
        assert g == w, f'field {name}: got {g!r}, sent {w!r}'


def test_every_field_is_filled():
    """The fixture message sets each leaf field, so the round trips below check them all."""
    defaults = dict(_fields(ModuleDescriptor()))
    unset = [name for name, value in _fields(_filled_descriptor()) if value == defaults[name]]
    assert not unset, f'fields left at their default: {unset}'


def test_serialisation_round_trip():
    msg = _filled_descriptor()
    data = serialize_message(msg)
    assert isinstance(data, bytes) and len(data) > 256  # the blob alone is 256 bytes
    assert_fields_equal(deserialize_message(data, ModuleDescriptor), msg)


def test_publish_and_receive_over_fast_dds(ros_context):
    assert rclpy.utilities.get_rmw_implementation_identifier() == 'rmw_fastrtps_cpp'
    # State-like topic (STYLE.md: the assembled chain): a late-joining subscription
    # still gets the last message, so one publish suffices whatever the discovery order.
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    sent = _filled_descriptor()
    received: list[ModuleDescriptor] = []

    executor = SingleThreadedExecutor(context=ros_context)
    talker = rclpy.create_node('descriptor_talker', context=ros_context)
    listener = rclpy.create_node('descriptor_listener', context=ros_context)
    try:
        publisher = talker.create_publisher(ModuleDescriptor, 'module_descriptor', qos)
        listener.create_subscription(ModuleDescriptor, 'module_descriptor', received.append, qos)
        executor.add_node(talker)
        executor.add_node(listener)
        publisher.publish(sent)

        assert spin_until(executor, lambda: bool(received), DELIVERY_TIMEOUT), (
            f'no ModuleDescriptor arrived within {DELIVERY_TIMEOUT} s on domain '
            f'{ros_context.get_domain_id()}')
        assert len(received) == 1
        assert_fields_equal(received[0], sent)
    finally:
        executor.shutdown()
        talker.destroy_node()
        listener.destroy_node()


@pytest.mark.parametrize('value, constant', [
    (0, 'REVOLUTE'),
    (1, 'PRISMATIC'),
])
def test_joint_type_constants(value, constant):
    # msg_defs/msg/JointParameters.msg fixes these; the blob codec and nodes rely on them.
    assert getattr(JointParameters, constant) == value


def test_model_message_round_trip_and_bad_values() -> None:
    """RobotModel carries the synthesis exactly; broken messages give ModelError, not a crash."""
    import copy

    import numpy as np
    from builtin_interfaces.msg import Time

    from modrobot_ros.errors import ModelError
    from modrobot_ros.library import load_assembly
    from modrobot_ros.model import RobotModel
    from modrobot_ros.nodes.conversions import model_from_msg, model_to_msg
    from modrobot_ros.synthesis import synthesize

    dh = synthesize(load_assembly("config/assemblies/paper_babac.yaml"))
    msg = model_to_msg(dh, "abc", Time())
    rebuilt = model_from_msg(msg)
    q = np.array([0.2, 0.4, 0.6, 0.8, 0.1])
    # Field copies only: the rebuilt model computes the same numbers to the last bit.
    assert np.array_equal(RobotModel(rebuilt).inverse_dynamics(q, q, q),
                          RobotModel(dh).inverse_dynamics(q, q, q))
    bad_cases = []
    m = copy.deepcopy(msg); m.dh[2].inertia_com = [1.0, 1.0, 5.0, 0.0, 0.0, 0.0]; bad_cases.append(m)
    m = copy.deepcopy(msg); m.dh[2].mass = -1.0; bad_cases.append(m)
    m = copy.deepcopy(msg); m.dh[1].a = float("nan"); bad_cases.append(m)
    m = copy.deepcopy(msg); m.dh.pop(); bad_cases.append(m)
    m = copy.deepcopy(msg); m.dh[3].joint_type = 7; bad_cases.append(m)
    for bad in bad_cases:
        try:
            model_from_msg(bad)
        except ModelError:
            continue
        raise AssertionError("a broken RobotModel message was accepted")
