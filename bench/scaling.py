"""Scaling: control step and synthesis time from 1 to 50 modules.

Question (issue 5, benchmark 5): how do the controller's step and the
synthesis of a new configuration grow with the number of modules?

For each size, a random serial chain (``test/random_modules.random_chain``,
fixed seed, floor mount) is timed for

* synthesis: blobs -> validated records -> D-H -> Pinocchio model and URDF
  (``model_service.build_served_model``, what the model node does per
  configuration);
* controller set-up: the node's model callback on the ``RobotModel``
  message (message -> D-H -> ``RobotModel``, its Pinocchio workspace, the
  gains), what the controller pays once per configuration;
* the step (:meth:`ControllerNode._update`, as ``bench/control_step.py``) and
  the bare ``pinocchio.rnea`` + numpy PD step on the same numbers, computed
  torque, interleaved; their ratio.

Medians of repeated, interleaved timings after a warm-up; the step's effort
may be clipped here (random effort limits), which does not change its cost.

Run: ``. scripts/env.sh && python bench/scaling.py`` (about 1 min).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
from pathlib import Path

import numpy as np

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH))
sys.path.insert(0, str(BENCH.parent / "test"))

from control_step import batch_time, setup  # noqa: E402
from loop_latency import default_domain_id  # noqa: E402
from random_modules import random_chain  # noqa: E402

from modrobot_ros import codec  # noqa: E402
from modrobot_ros.model import RobotModel  # noqa: E402
from modrobot_ros.model_service import build_served_model  # noqa: E402
from modrobot_ros.synthesis import synthesize  # noqa: E402
from _timing import median_time, load_average  # noqa: E402

SIZES = (1, 2, 5, 7, 10, 20, 30, 40, 50)
SEED = 2026


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=15, help="timings per synthesis median")
    parser.add_argument("--batches", type=int, default=15, help="interleaved step batches")
    parser.add_argument("--batch", type=int, default=1000, help="calls per step batch")
    args = parser.parse_args(argv)

    import rclpy
    import rclpy.logging
    from rclpy.context import Context

    from modrobot_ros.nodes.conversions import model_to_msg

    for namespace in ("holding", "tracking"):  # setup()'s two nodes
        rclpy.logging.set_logger_level(f"{namespace}.modrobot_controller",
                                       rclpy.logging.LoggingSeverity.WARN)
    print(f"scaling: random chains (seed {SEED}), medians; synthesis of {args.repeats} runs, "
          f"steps of {args.batches} interleaved batches of {args.batch} calls")
    print(f"machine: {os.cpu_count()} cores, load average "
          f"{load_average()} at the start")
    ctx = Context()
    rclpy.init(context=ctx, domain_id=default_domain_id("control_step"))
    rng = np.random.default_rng(SEED)
    rows = []
    try:
        for n in SIZES:
            chain = random_chain(rng, n, random_mount=False)
            blobs = [codec.encode(m) for m in chain.modules]
            parents = list(chain.parents)
            build_served_model(blobs, parents, configuration_id="bench")  # warm-up
            synthesis = median_time(lambda: build_served_model(
                blobs, parents, configuration_id="bench"), args.repeats)
            robot = RobotModel(synthesize(chain))
            nodes, fns = setup(robot, "computed_torque", rng, ctx, check=False)
            node = nodes[0]
            try:
                samples = {"bare": [], "step": []}
                for name in samples:
                    batch_time(fns[name], args.batch)
                for _ in range(args.batches):
                    for name in samples:
                        samples[name].append(batch_time(fns[name], args.batch))
                # Last: a new model disarms the node.
                msg = model_to_msg(robot.dh, "bench", node.get_clock().now().to_msg())
                set_up = median_time(lambda: node._on_model(msg), max(3, args.repeats // 3))
            finally:
                for each in nodes:
                    each.destroy_node()
            bare, step = (statistics.median(samples[k]) * 1e6 for k in ("bare", "step"))
            rows.append((n, synthesis * 1e3, set_up * 1e3, bare, step))
            print(f"  {n} modules done", flush=True)
    finally:
        rclpy.try_shutdown(context=ctx)
        ctx.destroy()
    print(f"\n{'modules':>7} {'synthesis ms':>12} {'ms/module':>9} {'ctrl set-up ms':>14} "
          f"{'bare us':>8} {'step us':>8} {'step/bare':>9} {'step-bare us':>12}")
    for n, synthesis, set_up, bare, step in rows:
        print(f"{n:>7} {synthesis:>12.3f} {synthesis / n:>9.3f} {set_up:>14.3f} {bare:>8.2f} "
              f"{step:>8.2f} {step / bare:>9.2f} {step - bare:>12.2f}")
    print(f"load average at the end: {load_average()}")


if __name__ == "__main__":
    main()
