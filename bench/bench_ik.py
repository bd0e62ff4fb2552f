"""IK solve time and success rate on random reachable targets (6- and 7-module arms).

Targets are flange poses of random configurations within the joint limits
(so they are reachable), drawn from a fixed seed. Two starts per target:

* ``random``: the solver's default, a pseudo-random start within the limits
  with up to 40 restarts, the IKOptions default (what ``~/solve_ik`` and
  ``modrobot_inspect --ik`` do without a seed);
* ``near``: seeded 0.2 rad (0.02 m for a prismatic joint) off the
  configuration the target came from, per joint, uniformly: the controller's
  ``~/move_to_pose`` case, which seeds with the current reference.

The baseline measured in the same run, interleaved, is one forward
kinematics + Jacobian evaluation, the unit of work of one solver iteration,
so the ratio reads as "iterations' worth".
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
from modrobot_ros.records import JointType
from modrobot_ros.synthesis import synthesize

ARMS = {"6 modules [b-a-b-a-b-a]": "bababa", "7 modules [b-a-b-a-b-a-b]": "bababab"}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--targets", type=int, default=1000)
    args = parser.parse_args()
    lib = load_library("config/modules/paper_table3.yaml")
    options = IKOptions(tolerance=1e-6)
    print(f"{'arm':<28} {'start':<7} {'success':>8} {'median ms':>10} {'p95 ms':>8} "
          f"{'median it':>10} {'FK+J us':>8} {'ratio':>8}")
    for label, types in ARMS.items():
        robot = RobotModel(synthesize(Assembly.chain(
            [make_record(lib, t, k + 1) for k, t in enumerate(types)])))
        lo = np.array([j.position_min for j in robot.dh.joints])
        hi = np.array([j.position_max for j in robot.dh.joints])
        offset = np.array([0.02 if j.joint_type is JointType.PRISMATIC else 0.2
                           for j in robot.dh.joints])
        rng = np.random.default_rng(7)
        data = robot.create_data()
        q_probe = rng.uniform(lo, hi)
        for _ in range(200):  # warm-up
            robot.flange(q_probe, data=data), robot.jacobian(q_probe, data=data)
        unit = []
        stats = {"random": ([], [], 0), "near": ([], [], 0)}
        for _ in range(args.targets):
            t0 = time.perf_counter()
            robot.flange(q_probe, data=data)
            robot.jacobian(q_probe, data=data)
            unit.append(time.perf_counter() - t0)
            q_true = rng.uniform(lo, hi)
            target = IKTarget.from_pose(robot.flange(q_true, data=data))
            near = np.clip(q_true + rng.uniform(-offset, offset), lo, hi)
            for start, seed in (("random", None), ("near", near)):
                times, iterations, successes = stats[start]
                t0 = time.perf_counter()
                result = solve_ik(robot, target, seed=seed, options=options)
                times.append(time.perf_counter() - t0)
                iterations.append(result.iterations)
                stats[start] = (times, iterations, successes + result.success)
        base = statistics.median(unit)
        for start, (times, iterations, successes) in stats.items():
            med = statistics.median(times)
            p95 = float(np.percentile(times, 95))
            print(f"{label:<28} {start:<7} {successes / args.targets:>8.1%} {med * 1e3:>10.2f} "
                  f"{p95 * 1e3:>8.2f} {statistics.median(iterations):>10.0f} "
                  f"{base * 1e6:>8.1f} {med / base:>8.0f}")


if __name__ == "__main__":
    main()
