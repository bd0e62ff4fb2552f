"""``modrobot_inspect``: check a synthesised arm before powering it.

Usage::

    modrobot_inspect ASSEMBLY.yaml [--q=v1,v2,...] [--qd=...] [--qdd=...] [--via-blobs]

Prints one JSON object: ``joint_names``, ``dh`` (the extended D-H table,
Giusti & Althoff Sec. III-A, one row per link, the first fixed to the base),
``flange`` (one entry per leaf module: ``name``, ``module`` and ``pose``
world2flange 4×4; a chain has one, named ``flange``), ``parents`` (each
module's parent, -1 for the base), ``gravity`` g(q), ``mass_matrix`` M(q) and
``tau`` (inverse dynamics at q, q̇, q̈ with viscous friction), plus ``links``
(mass, centre of mass and inertia of every link in its D-H frame), ``limits``
and ``module_uids``. Omitted vectors are zero. Negative values need the ``=``
form (``--q=-0.1,0.2``) because argparse reads ``-0.1`` as an option.

With ``--via-blobs`` every module record goes through the binary blob first,
so the numbers are those a controller would see after discovery (float32).

Exit status 0 on success, 2 with a message on stderr for bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Sequence

import numpy as np

from modrobot_ros.assembly import Assembly
from modrobot_ros.errors import ModRobotError
from modrobot_ros.library import load_assembly
from modrobot_ros.model import RobotModel
from modrobot_ros.synthesis import synthesize


def parse_vector(text: str) -> list[float]:
    """``"0.1,-0.2, 3"`` → ``[0.1, -0.2, 3.0]``; raises ValueError naming the bad item."""
    items = [s.strip() for s in text.split(",") if s.strip()]
    out = []
    for item in items:
        try:
            out.append(float(item))
        except ValueError as err:
            raise ValueError(f"{item!r} is not a number") from err
    return out


def quantized(assembly: Assembly) -> Assembly:
    """The assembly with every record passed through its blob (as discovery sees it)."""
    from modrobot_ros import codec

    return Assembly(modules=tuple(codec.decode(codec.encode(m)) for m in assembly.modules),
                    parents=assembly.parents, parent_connectors=assembly.parent_connectors,
                    world2base=assembly.world2base,
                    gravity=assembly.gravity)


def inspect_assembly(assembly: Assembly, q: Sequence[float] | None = None,
                     dq: Sequence[float] | None = None,
                     ddq: Sequence[float] | None = None) -> dict:
    """The JSON-ready report of an assembly at one state.

    :raises ModelError: if a vector does not have one entry per joint.
    """
    dh = synthesize(assembly)
    robot = RobotModel(dh)
    zero = np.zeros(dh.nq)
    q_, dq_, ddq_ = (zero if v is None else dh.check_q(v, name)
                     for v, name in ((q, "q"), (dq, "qd"), (ddq, "qdd")))
    return {
        "joint_names": dh.joint_names,
        "module_uids": [f"{u:#018x}" for u in dh.module_uids],
        "dh": dh.dh_table(),
        "links": [{"mass": l.mass, "com": l.com.tolist(), "inertia_com": l.inertia_com.tolist(),
                   "moved_by": dh.joints[l.joint].name if l.joint >= 0 else None}
                  for l in dh.links],
        "limits": [{"name": j.name, "type": j.joint_type.value, "position": [j.position_min,
                    j.position_max], "velocity": j.velocity_max, "effort": j.effort_max,
                    "friction": j.friction} for j in dh.joints],
        "q": q_.tolist(),
        "flange": [{"name": f.name, "module": f.module, "pose": pose.tolist()}
                   for f, pose in zip(dh.flanges, dh.flange_poses(q_))],
        "parents": list(dh.parents),
        "gravity": robot.gravity(q_).tolist(),
        "mass_matrix": robot.mass_matrix(q_).tolist(),
        "tau": robot.inverse_dynamics(q_, dq_, ddq_).tolist(),
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="modrobot_inspect",
        description="Synthesise an assembly and print its kinematics and dynamics as JSON.")
    parser.add_argument("assembly", help="assembly YAML file (config/assemblies/...)")
    parser.add_argument("--q", default=None, help="joint positions, comma-separated (rad, m)")
    parser.add_argument("--qd", default=None, help="joint velocities, comma-separated")
    parser.add_argument("--qdd", default=None, help="joint accelerations, comma-separated")
    parser.add_argument("--via-blobs", action="store_true",
                        help="pass every module through its binary blob first")
    parser.add_argument("--indent", type=int, default=None, help="pretty-print with this indent")
    args = parser.parse_args(argv)
    try:
        vectors = [None if v is None else parse_vector(v) for v in (args.q, args.qd, args.qdd)]
    except ValueError as err:
        parser.error(str(err))
    try:
        assembly = load_assembly(args.assembly)
        if args.via_blobs:
            assembly = quantized(assembly)
        report = inspect_assembly(assembly, *vectors)
    except ModRobotError as err:
        print(f"modrobot_inspect: {err}", file=sys.stderr)
        return 2
    json.dump(report, sys.stdout, indent=args.indent)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
