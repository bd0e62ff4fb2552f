"""URDF export of a synthesised robot, for ``/robot_description``.

The URDF mirrors :func:`modrobot_ros.model.build_pinocchio_model` exactly (both walk
the joint tree of :func:`modrobot_ros.model.joint_mounts`):

* ``base_link`` is the world frame; it carries link 1 (the proximal part of
  the first module, fixed to the base) as its inertial.
* ``link_k`` (k = 1..N) is the frame of joint ``joint_k``, on the joint axis
  z, and carries the rigid body that joint moves (D-H link k+1 of a chain; on
  a tree the union of every D-H row leaving module k's frame). Its
  ``<inertial>`` origin is the centre of mass, with the tensor about the
  centre of mass along the link axes (full tensor, off-diagonal terms kept).
* ``link_k``'s parent is the link of the joint of module k's parent module
  (``base_link`` for module 0), so a tree comes out as a URDF tree.
* ``flange`` (chain) or ``flange_<k>`` (one per leaf of a tree) hangs on the
  leaf's link by a fixed joint: the output connector 0 frame of that leaf.

Joint origins are written as ``xyz`` + ``rpy`` (URDF's fixed-axis roll, pitch,
yaw) with 17 significant digits, so a parser recovers the model to ~1e-15.
Limits are the modules' position, velocity and effort limits.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from modrobot_ros.frames import matrix_to_rpy
from modrobot_ros.model import joint_mounts, se3
from modrobot_ros.records import JointType
from modrobot_ros.synthesis import DHLink, DHModel

BASE_LINK = "base_link"


def link_name(index: int) -> str:
    """URDF link moved by the 0-based joint ``index``."""
    return f"link_{index + 1}"


def _num(x: float) -> str:
    return repr(float(x))


def _origin(t: np.ndarray) -> str:
    rpy = matrix_to_rpy(t[:3, :3])
    xyz = " ".join(_num(v) for v in t[:3, 3])
    return f'<origin xyz="{xyz}" rpy="{" ".join(_num(v) for v in rpy)}"/>'


def _inertial(mass: float, com: np.ndarray, inertia: np.ndarray) -> list[str]:
    if mass <= 0.0:
        return []
    i = inertia
    return [
        "    <inertial>",
        f'      <origin xyz="{" ".join(_num(v) for v in com)}" rpy="0 0 0"/>',
        f'      <mass value="{_num(mass)}"/>',
        f'      <inertia ixx="{_num(i[0, 0])}" ixy="{_num(i[0, 1])}" ixz="{_num(i[0, 2])}" '
        f'iyy="{_num(i[1, 1])}" iyz="{_num(i[1, 2])}" izz="{_num(i[2, 2])}"/>',
        "    </inertial>",
    ]


def _link_inertia(rows: list[tuple[np.ndarray, DHLink]]) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass, centre of mass and tensor about it of the union of ``(placement, row)`` bodies.

    URDF has one ``<inertial>`` per link, so the bodies of every D-H row a
    joint moves (several on a tree) are summed, each moved into the link frame.
    """
    total = pin.Inertia.Zero()
    for placement, row in rows:
        body = pin.Inertia(row.mass, np.array(row.com), np.array(row.inertia_com))
        total += se3(placement).act(body)
    return float(total.mass), np.array(total.lever), np.array(total.inertia)


def to_urdf(dh: DHModel, *, name: str = "modrobot") -> str:
    """The URDF text of a synthesised robot, a chain or a tree.

    :param dh: the synthesis result.
    :param name: the robot name attribute.
    :return: a complete URDF document.
    """
    lines = ['<?xml version="1.0"?>',
             f'<!-- Synthesised by modrobot_ros from modules {", ".join(f"{u:#018x}" for u in dh.module_uids)} -->',
             f'<robot name="{name}">']
    links = dh.links
    mounts, carriers = joint_mounts(dh)

    def carrier_link(joint: int) -> str:
        return BASE_LINK if joint < 0 else link_name(joint)

    mass, com, inertia = _link_inertia([(carriers[1][1], links[0])])
    lines += [f'  <link name="{BASE_LINK}">', *_inertial(mass, com, inertia), "  </link>"]
    for k, (info, mount) in enumerate(zip(dh.joints, mounts)):
        child = link_name(k)
        mass, com, inertia = _link_inertia([(body, links[r]) for r, body in mount.bodies])
        kind = "revolute" if info.joint_type is JointType.REVOLUTE else "prismatic"
        lines += [
            f'  <link name="{child}">', *_inertial(mass, com, inertia), "  </link>",
            f'  <joint name="{info.name}" type="{kind}">',
            f'    <parent link="{carrier_link(mount.parent)}"/>',
            f'    <child link="{child}"/>',
            f"    {_origin(mount.parent2joint)}",
            '    <axis xyz="0 0 1"/>',
            f'    <limit lower="{_num(info.position_min)}" upper="{_num(info.position_max)}" '
            f'effort="{_num(info.effort_max)}" velocity="{_num(info.velocity_max)}"/>',
            f'    <dynamics damping="{_num(info.friction)}" friction="0.0"/>',
            "  </joint>",
        ]
    for flange in dh.flanges:
        joint, joint2frame = carriers[flange.frame]
        lines += [f'  <link name="{flange.name}"/>',
                  f'  <joint name="{flange.name}_joint" type="fixed">',
                  f'    <parent link="{carrier_link(joint)}"/>',
                  f'    <child link="{flange.name}"/>',
                  f"    {_origin(joint2frame @ flange.frame2flange)}",
                  "  </joint>"]
    lines += ["</robot>", ""]
    return "\n".join(lines)
