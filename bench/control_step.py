"""The control-law step inside modrobot_controller's callback, against a bare Pinocchio step.

Question (issue 5, benchmark 1): how much does the controller add to the
arithmetic of its control law? Target: the step inside the node's callback at
most 1.5x a bare ``pinocchio.rnea`` + numpy PD step, for computed torque and
PD+g, 5 and 7 modules.

Candidates, per law and arm, on one prebuilt ``sensor_msgs/JointState`` (off the
hold position and moving, so the whole law is computed):

* ``bare``: the law written directly on numpy arrays with one preallocated
  ``pinocchio.Data`` (the baseline):
  computed torque ``pin.rnea(q, dq, ddq_r + kp (q_r - q) + kd (dq_r - dq)) + FJ dq``,
  PD+g ``kp (q_r - q) + kd (dq_r - dq) + pin.computeGeneralizedGravity(q)``
  (the gravity-only pass of RNEA, what ``rnea(q, 0, 0)`` returns, and cheaper);
* ``step``: :meth:`ControllerNode._update`, the step the node's joint-state
  callback runs: the message's stamp, names, positions and velocities into
  :meth:`ControllerCore.update` (name mapping, finiteness and time checks, the
  reference, the law, the effort clip); this is the line the target is about;
* ``callback``: the node's whole joint-state callback (``_on_joint_state``):
  the step plus filling and publishing the effort command and ``~/state``
  (no subscriber, so the middleware's delivery cost is not in it; that is
  ``bench/loop_latency.py``'s question);
* ``tracking``: the step of a second node that is following the paper's
  quintic (``move_to``, sampled inside the motion): the step plus evaluating
  the reference, which the bare step does not do, so its ratio to the bare
  step is an upper bound of what the target is about, printed for
  information.

Before timing, the bench checks that the step's effort equals the bare step's
to 1e-12 N·m (same law, same numbers). Every candidate is timed as the mean of
a batch of calls; batches of the candidates are interleaved, repeated, and the
median batch reported, with its ratio to the bare step.

Arms: the paper's [b-a-b-a-c] (5 modules) and [b-a-b-a-b-a-c] from
config/modules/paper_table3.yaml (7 modules). Gains: Kp = 250, Kd = 30 for
computed torque; for PD+g Kd as :func:`modrobot_ros.control.limit_gains` lowers
it (the paper's Kd is unstable for PD+g at 1 kHz and the controller would
refuse it).

Run: ``. scripts/env.sh && python bench/control_step.py`` (about 30 s).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _timing import load_average  # noqa: E402

from loop_latency import default_domain_id  # noqa: E402

from modrobot_ros import control  # noqa: E402
from modrobot_ros.assembly import Assembly  # noqa: E402
from modrobot_ros.library import derived_uid, load_assembly, load_library, make_record  # noqa: E402
from modrobot_ros.model import RobotModel  # noqa: E402
from modrobot_ros.synthesis import synthesize  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
LIBRARY = ROOT / "config" / "modules" / "paper_table3.yaml"
CHAINS = {5: ["b", "a", "b", "a", "c"], 7: ["b", "a", "b", "a", "b", "a", "c"]}
KP, KD = 250.0, 30.0
DT = 1e-3
SEED = 5
#: Calls per timed batch, and interleaved batches per candidate.
BATCH, BATCHES = 2000, 25
#: Same law, same numbers: the two efforts agree to rounding, N·m or N.
EFFORT_TOL = 1e-12


def chain_model(types: list[str]) -> RobotModel:
    library = load_library(LIBRARY)
    records = [make_record(library, t, derived_uid(t, i)) for i, t in enumerate(types)]
    return RobotModel(synthesize(Assembly.chain(records)))


def batch_time(fn, n: int) -> float:
    """Mean time of one call of ``fn`` over ``n`` calls, s."""
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n


def setup(robot: RobotModel, law: str, rng: np.random.Generator, context, *,
          check: bool = True):
    """The node armed at q_hold, a joint state off it, and the bare step on the same numbers.

    :param check: assert that the step's effort equals the bare step's and is not clipped.
    :return: the nodes (destroy them all; the first is the holding one) and the
        candidates ``{"bare", "step", "callback", "tracking"}``.
    """
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState

    from modrobot_ros.nodes.controller import ControllerNode
    from modrobot_ros.nodes.conversions import model_to_msg

    n = robot.nq
    q_hold = rng.uniform(-0.5, 0.5, n)
    kp = np.full(n, KP)
    kd = np.full(n, KD)
    if law == "pd_gravity":
        kd = control.limit_gains(robot, q_hold, law, kp, kd, DT)
    names = robot.joint_names
    arm = JointState(name=names, position=q_hold.tolist(), velocity=[0.0] * n)
    arm.header.stamp.sec = 1
    nodes = []
    for namespace in ("holding", "tracking"):  # (one logger name per node)
        node = ControllerNode(context=context, namespace=namespace, parameter_overrides=[
            Parameter("control_law", value=law), Parameter("kd", value=[float(v) for v in kd]),
            Parameter("state_timeout_ms", value=1e9)])
        nodes.append(node)
        node._on_model(model_to_msg(robot.dh, "bench", node.get_clock().now().to_msg()))
        node._on_joint_state(arm)  # arms the controller: HOLDING at q_hold
        assert node.core.state.name == "HOLDING", node.core.message
    node, tracker = nodes
    # A 10 s quintic from q_hold, sampled at 5 s (inside it, never at a waypoint).
    q_goal = np.clip(q_hold + 0.05, [j.position_min for j in robot.dh.joints],
                     [j.position_max for j in robot.dh.joints])
    assert tracker.core.move_to(q_goal, 10.0)[0]
    q = q_hold + rng.uniform(-0.01, 0.01, n)
    dq = rng.uniform(-0.2, 0.2, n)
    msg = JointState(name=names, position=q.tolist(), velocity=dq.tolist(), effort=[0.0] * n)
    msg.header.stamp.sec = 2
    node._on_joint_state(msg)
    moving = JointState(name=names, position=q.tolist(), velocity=dq.tolist(), effort=[0.0] * n)
    moving.header.stamp.sec = 6
    tracker._on_joint_state(moving)
    assert tracker.core.state.name == "TRACKING" and tracker.core.reason.name == "TRACKING"

    model, data, friction = robot.pin_model, robot.create_data(), robot.friction
    q_r, dq_r, ddq_r = q_hold.copy(), np.zeros(n), np.zeros(n)
    if law == "computed_torque":
        def bare():
            v = ddq_r + kp * (q_r - q) + kd * (dq_r - dq)
            return pin.rnea(model, data, q, dq, v) + friction * dq
    else:
        def bare():
            return kp * (q_r - q) + kd * (dq_r - dq) + pin.computeGeneralizedGravity(
                model, data, q)

    def step():
        return node._update(msg)

    def callback():
        node._on_joint_state(msg)

    def tracking():
        return tracker._update(moving)

    if check:
        effort = step().effort
        assert np.max(np.abs(effort - bare())) <= EFFORT_TOL, (effort, bare())
        assert np.all(np.abs(effort) < node.core.effort_limits), "clipped: pick another state"
    return nodes, {"bare": bare, "step": step, "callback": callback, "tracking": tracking}


def operations(n: int = 7) -> list[tuple[str, str, float]]:
    """Per-operation costs behind the choices in the controller's step, µs per call.

    Each group times the form the controller uses against the obvious one, on a
    joint vector of ``n`` entries (the lines docs/PERFORMANCE.md points to).
    """
    import array
    import timeit

    from modrobot_ros.controller import ControlOutput, Reason, State
    from modrobot_ros.trajectory import quintic

    rng = np.random.default_rng(SEED)
    x = rng.uniform(-1.0, 1.0, n)
    lim = np.full(n, 20.0)
    neg = -lim
    clip_free = 20.0 ** 2
    # A joint state as a message holds it, and the buffers the step reads it into.
    position = array.array("d", rng.uniform(-1.0, 1.0, n))
    identity = np.arange(n)
    buffer = np.zeros(6 * n)
    q_view = memoryview(buffer[4 * n:5 * n])
    # The linear terms of PD+g: elementwise as the bare step, or one product
    # with the controller's (2N x 6N) gain matrix on x = [q_r, dq_r, ddq_r, g, q, dq].
    q_r, dq_r, q, dq, kp, kd = (rng.uniform(-1.0, 1.0, n) for _ in range(6))
    gain = np.asfortranarray(rng.uniform(-1.0, 1.0, (2 * n, 6 * n)))
    y = np.zeros(2 * n)
    out = np.zeros(n)
    # The paper's quintic, sampled inside the motion.
    reference = quintic(np.zeros(n), x, 1.0)
    sampled = np.zeros(3 * n)

    @dataclasses.dataclass(frozen=True)
    class FrozenOutput:  # ControlOutput as it was before issue 5
        effort: np.ndarray
        state: State
        message: str
        q_ref: np.ndarray
        dq_ref: np.ndarray
        error: np.ndarray
        reference_time: float
        q: np.ndarray
        dq: np.ndarray
        reason: Reason

    def bytes_copy():
        out = array.array("d")
        out.frombytes(np.asarray(x, dtype=np.float64).tobytes())
        return out

    def copy_in():
        q_view[:] = position

    args = (x, State.HOLDING, "", x, x, x, 0.0, x, x, Reason.HOLDING)
    groups = [
        ("joint state into model order", [
            ("np.asarray(a, float)[perm]", lambda: np.asarray(position, np.float64)[identity]),
            ("memoryview slice copy [used]", copy_in),
        ]),
        ("finiteness check", [
            ("np.all(np.isfinite(x))", lambda: np.all(np.isfinite(x))),
            ("np.isfinite(x).all()", lambda: np.isfinite(x).all()),
            ("math.isfinite(x.dot(x)) [used]", lambda: math.isfinite(x.dot(x))),
        ]),
        ("linear terms of the law", [
            ("kp * (q_r - q) + kd * (dq_r - dq)", lambda: kp * (q_r - q) + kd * (dq_r - dq)),
            ("gain.dot(x, y), (2N x 6N) [used]", lambda: gain.dot(buffer, y)),
        ]),
        ("output argument", [
            ("np.add(a, b, out=c)", lambda: np.add(q, dq, out=out)),
            ("np.add(a, b, c) [used]", lambda: np.add(q, dq, out)),
        ]),
        ("quintic reference", [
            ("PiecewiseQuintic.sample(t)", lambda: reference.sample(0.3)),
            ("sample_into(t, out) [used]", lambda: reference.sample_into(0.3, sampled)),
        ]),
        ("effort clip", [
            ("np.clip(x, -lim, lim)", lambda: np.clip(x, neg, lim)),
            ("x.clip(neg, lim, x) [if needed]", lambda: x.clip(neg, lim, x)),
            ("x.dot(x) <= min(lim)**2 [used]", lambda: x.dot(x) <= clip_free),
        ]),
        ("building the output", [
            ("frozen dataclass", lambda: FrozenOutput(*args)),
            ("NamedTuple ControlOutput", lambda: ControlOutput(*args)),
            ("tuple.__new__(ControlOutput, ..) [used]",
             lambda: tuple.__new__(ControlOutput, args)),
        ]),
        ("array into a message field", [
            ("array.array('d', x)", lambda: array.array("d", x)),
            ("array.array frombytes [used]", bytes_copy),
        ]),
    ]
    rows = []
    for group, cases in groups:
        for label, fn in cases:
            best = min(timeit.repeat(fn, number=20000, repeat=7)) / 20000
            rows.append((group, label, best * 1e6))
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batches", type=int, default=BATCHES)
    parser.add_argument("--batch", type=int, default=BATCH)
    args = parser.parse_args(argv)

    import rclpy
    import rclpy.logging
    from rclpy.context import Context

    for namespace in ("holding", "tracking"):
        rclpy.logging.set_logger_level(f"{namespace}.modrobot_controller",
                                       rclpy.logging.LoggingSeverity.WARN)
    print(f"control step: median of {args.batches} interleaved batches of {args.batch} calls; "
          f"pin {pin.__version__}, numpy {np.__version__}")
    print(f"machine: {os.cpu_count()} cores, load average "
          f"{load_average()} at the start")
    ctx = Context()
    rclpy.init(context=ctx, domain_id=default_domain_id("control_step"))
    rng = np.random.default_rng(SEED)
    robots = {5: RobotModel(synthesize(load_assembly(
        ROOT / "config" / "assemblies" / "paper_babac.yaml"))), 7: chain_model(CHAINS[7])}
    rows = []
    try:
        for law in ("computed_torque", "pd_gravity"):
            for size, robot in robots.items():
                nodes, fns = setup(robot, law, rng, ctx)
                try:
                    samples = {name: [] for name in fns}
                    for fn in fns.values():  # warm-up
                        batch_time(fn, args.batch)
                    for _ in range(args.batches):
                        for name, fn in fns.items():
                            samples[name].append(batch_time(fn, args.batch))
                finally:
                    for node in nodes:
                        node.destroy_node()
                med = {name: statistics.median(v) * 1e6 for name, v in samples.items()}
                rows.append((law, size, med))
    finally:
        rclpy.try_shutdown(context=ctx)
        ctx.destroy()
    print(f"\n{'law':>16} {'modules':>7} {'bare us':>8} {'step us':>8} {'step/bare':>9} "
          f"{'callback us':>11} {'callback/bare':>13} {'tracking us':>11} {'tracking/bare':>13}")
    for law, size, med in rows:
        print(f"{law:>16} {size:>7} {med['bare']:>8.2f} {med['step']:>8.2f} "
              f"{med['step'] / med['bare']:>9.2f} {med['callback']:>11.2f} "
              f"{med['callback'] / med['bare']:>13.2f} {med['tracking']:>11.2f} "
              f"{med['tracking'] / med['bare']:>13.2f}")
    print("\nper-operation costs (best of 7 x 20000 calls, 7 joints), us:")
    for group, label, cost in operations():
        print(f"  {group:<28} {label:<40} {cost:6.3f}")
    worst = max(med["step"] / med["bare"] for _, _, med in rows)
    verdict = "met" if worst <= 1.5 else "NOT met"
    print(f"\nworst step/bare ratio {worst:.2f} (target <= 1.5: {verdict})")
    print(f"load average at the end: {load_average()}")


if __name__ == "__main__":
    main()
