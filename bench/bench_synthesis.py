"""Synthesis cost and inverse-dynamics cost: blobs → model, NE_mod vs Pinocchio.

Questions:
1. How long does blobs → validated records → D-H synthesis → Pinocchio model
   take for 1, 7, 25 and 100 modules, and does it grow linearly? (target:
   7 modules under 5 ms; the per-module cost roughly constant)
2. How does the numpy NE_mod compare with Pinocchio's rnea on the same
   model? (ratio, Pinocchio = 1)
3. What does a 15-module tree (docs/trees.md) cost, from its blobs (format
   version 2 for the modules with several outputs), next to a 15-module chain?
   (ratio, chain = 1)

Inputs come from a fixed seed; every measurement is the median of repeated
timings after a warm-up, and the candidates are interleaved in one process so
machine noise hits them alike. Run: ``make bench`` or
``. scripts/env.sh && python bench/bench_synthesis.py`` (``--tree-only``: section 3 alone).
"""

from __future__ import annotations

import statistics
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "test"))

from modrobot_ros import codec, newton_euler  # noqa: E402
from modrobot_ros.model import RobotModel  # noqa: E402
from modrobot_ros.model_service import build_served_model  # noqa: E402
from modrobot_ros.synthesis import synthesize  # noqa: E402
from _timing import median_time  # noqa: E402
from random_modules import random_chain, random_state, random_tree  # noqa: E402

SIZES = (1, 7, 25, 100)
TREE_SIZE = 15
REPEATS = 30


def main() -> None:
    rng = np.random.default_rng(2026)
    if "--tree-only" in sys.argv[1:]:
        tree_vs_chain(np.random.default_rng(2027))
        return
    chains = {n: random_chain(rng, n, random_mount=False) for n in SIZES}
    blobs = {n: [codec.encode(m) for m in chains[n].modules] for n in SIZES}
    parents = {n: list(chains[n].parents) for n in SIZES}
    for n in SIZES:  # warm-up
        build_served_model(blobs[n], parents[n], configuration_id="bench")

    print("1. synthesis: blobs -> validated records -> D-H -> Pinocchio model (+URDF)")
    print(f"{'modules':>8} {'decode ms':>10} {'synth ms':>9} {'pinocchio ms':>13} "
          f"{'total ms':>9} {'ms/module':>10} {'per-module vs 7':>16} {'pin.Data ms':>12}")
    results = {}
    for n in SIZES:
        records = [codec.decode(b) for b in blobs[n]]
        decode = median_time(lambda: [codec.decode(b) for b in blobs[n]], REPEATS)
        synth = median_time(lambda: synthesize(chains[n]), REPEATS)
        dh = synthesize(chains[n])
        pin_build = median_time(lambda: RobotModel(dh), REPEATS)
        pin_model = RobotModel(dh).pin_model
        workspace = median_time(pin_model.createData, max(3, REPEATS // 5))
        total = median_time(lambda: build_served_model(blobs[n], parents[n],
                                                        configuration_id="bench"), REPEATS)
        results[n] = total
        del records
        print(f"{n:>8} {decode * 1e3:>10.3f} {synth * 1e3:>9.3f} {pin_build * 1e3:>13.3f} "
              f"{total * 1e3:>9.3f} {total / n * 1e3:>10.4f} "
              f"{(total / n) / (results.get(7, total) / 7) if 7 in results else float('nan'):>16.2f}"
              f" {workspace * 1e3:>12.3f}")
    per7 = results[7] / 7
    print("   per-module cost ratio to the 7-module run: " + ", ".join(
        f"{n}: {(results[n] / n) / per7:.2f}" for n in SIZES))
    print(f"   7 modules: {results[7] * 1e3:.2f} ms (target < 5 ms): "
          f"{'met' if results[7] < 5e-3 else 'NOT met'}")
    print("   pin.Data (the computation workspace, made once on first use) is not part of the"
          " synthesis: Pinocchio allocates 6xN matrices per joint, O(N^2).")

    print("\n2. inverse dynamics: numpy NE_mod vs Pinocchio rnea (same model, same state)")
    print(f"{'modules':>8} {'pinocchio us':>13} {'numpy NE us':>12} {'ratio NE/pin':>13}")
    for n in SIZES:
        robot = RobotModel(synthesize(chains[n]))
        data = robot.create_data()
        q, dq, ddq = random_state(rng, chains[n])
        pin_samples, ne_samples = [], []
        for _ in range(5):  # interleave the two candidates
            pin_samples.append(median_time(lambda: robot.inverse_dynamics(q, dq, ddq, data=data),
                                           200))
            ne_samples.append(median_time(lambda: newton_euler.rnea(robot.dh, q, dq, ddq), 20))
        t_pin, t_ne = statistics.median(pin_samples), statistics.median(ne_samples)
        print(f"{n:>8} {t_pin * 1e6:>13.2f} {t_ne * 1e6:>12.1f} {t_ne / t_pin:>13.1f}")

    tree_vs_chain(np.random.default_rng(2027))


def tree_vs_chain(rng: np.random.Generator, n: int = TREE_SIZE) -> None:
    """Section 3: blobs -> model for an n-module tree and an n-module chain, interleaved."""
    tree = random_tree(rng, n, random_mount=False)
    while len(tree.leaves) < 3:  # a real tree: at least three branches
        tree = random_tree(rng, n, random_mount=False)
    chain = random_chain(rng, n, random_mount=False)
    cases = {}
    for name, asm in (("chain", chain), ("tree", tree)):
        blobs = [codec.encode(m) for m in asm.modules]
        cases[name] = (asm, blobs, list(asm.parents), list(asm.parent_connectors))
    versions = sorted({codec.HEADER.unpack_from(b)[1] for b in cases["tree"][1]})
    print(f"\n3. {n}-module tree from blobs (format versions {versions}; "
          f"{len(tree.leaves)} leaves, {len(synthesize(tree).links)} D-H rows) vs a {n}-module "
          f"chain")
    print(f"{'case':>8} {'decode ms':>10} {'synth ms':>9} {'pinocchio ms':>13} {'total ms':>9} "
          f"{'ratio':>6}")
    samples: dict[str, dict[str, list[float]]] = {k: {"decode": [], "synth": [], "pin": [],
                                                      "total": []} for k in cases}
    for _ in range(5):  # interleave the two cases
        for name, (asm, blobs, parents, connectors) in cases.items():
            dh = synthesize(asm)
            samples[name]["decode"].append(
                median_time(lambda: [codec.decode(b) for b in blobs], REPEATS))
            samples[name]["synth"].append(median_time(lambda: synthesize(asm), REPEATS))
            samples[name]["pin"].append(median_time(lambda: RobotModel(dh), REPEATS))
            samples[name]["total"].append(median_time(
                lambda: build_served_model(blobs, parents, parent_connectors=connectors,
                                           configuration_id="bench"), REPEATS))
    medians = {name: {k: statistics.median(v) for k, v in d.items()} for name, d in samples.items()}
    for name in cases:
        m = medians[name]
        print(f"{name:>8} {m['decode'] * 1e3:>10.3f} {m['synth'] * 1e3:>9.3f} "
              f"{m['pin'] * 1e3:>13.3f} {m['total'] * 1e3:>9.3f} "
              f"{m['total'] / medians['chain']['total']:>6.2f}")
    print("   total = decode + validate + Assembly + synthesis + Pinocchio model + URDF "
          "(build_served_model)")


if __name__ == "__main__":
    main()
