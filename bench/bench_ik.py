"""IK solve time and success rate on random reachable targets (6- and 7-module arms).

Targets are flange poses of random configurations within the joint limits
(so they are reachable), drawn from a fixed seed. The baseline measured in
the same run is one forward-kinematics + Jacobian evaluation, the unit of
work of one solver iteration, so the ratio reads as "iterations' worth".
Run: ``. scripts/env.sh && python bench/bench_ik.py [--targets N]``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from modrobot_ros.assembly import Assembly
from modrobot_ros.ik import IKOptions, IKTarget, solve_ik
from modrobot_ros.library import load_library, make_record
from modrobot_ros.model import RobotModel
from modrobot_ros.synthesis import synthesize

ARMS = {"6 modules [b-a-b-a-b-a]": "bababa", "7 modules [b-a-b-a-b-a-b]": "bababab"}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--targets", type=int, default=1000)
    args = parser.parse_args()
    lib = load_library("config/modules/paper_table3.yaml")
    print(f"{'arm':<28} {'success':>8} {'median ms':>10} {'p95 ms':>8} {'median it':>10} "
          f"{'FK+J us':>8} {'ratio':>8}")
    for label, types in ARMS.items():
        robot = RobotModel(synthesize(Assembly.chain(
            [make_record(lib, t, k + 1) for k, t in enumerate(types)])))
        lo = np.array([j.position_min for j in robot.dh.joints])
        hi = np.array([j.position_max for j in robot.dh.joints])
        rng = np.random.default_rng(7)
        data = robot.create_data()
        q_probe = rng.uniform(lo, hi)
        for _ in range(200):  # warm-up
            robot.flange(q_probe, data=data), robot.jacobian(q_probe, data=data)
        unit = []
        times, iterations, successes = [], [], 0
        for _ in range(args.targets):
            t0 = time.perf_counter()
            robot.flange(q_probe, data=data)
            robot.jacobian(q_probe, data=data)
            unit.append(time.perf_counter() - t0)
            target = IKTarget.from_pose(robot.flange(rng.uniform(lo, hi), data=data))
            t0 = time.perf_counter()
            result = solve_ik(robot, target, options=IKOptions(tolerance=1e-6))
            times.append(time.perf_counter() - t0)
            iterations.append(result.iterations)
            successes += result.success
        med, base = statistics.median(times), statistics.median(unit)
        p95 = float(np.percentile(times, 95))
        print(f"{label:<28} {successes / args.targets:>8.1%} {med * 1e3:>10.2f} {p95 * 1e3:>8.2f} "
              f"{statistics.median(iterations):>10.0f} {base * 1e6:>8.1f} {med / base:>8.0f}")


if __name__ == "__main__":
    main()
