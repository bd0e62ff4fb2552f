"""URDF export of a synthesised robot, for ``/robot_description``.

The URDF mirrors :func:`modrobot_ros.model.build_pinocchio_model` exactly:

* ``base_link`` is the world frame; it carries link 1 (the proximal part of
  the first module, fixed to the base) as its inertial.
* ``link_k`` (k = 1..N) is the frame of joint ``joint_k``, on the joint axis
  z, and carries the rigid body that joint moves (D-H link k+1). Its
  ``<inertial>`` origin is the centre of mass, with the tensor about the
  centre of mass along the link axes (full tensor, off-diagonal terms kept).
* ``flange`` hangs on ``link_N`` by a fixed joint: the output connector frame
  of the last module.

Joint origins are written as ``xyz`` + ``rpy`` (URDF's fixed-axis roll, pitch,
yaw) with 17 significant digits, so a parser recovers the model to ~1e-15.
Limits are the modules' position, velocity and effort limits.
"""

from __future__ import annotations

import numpy as np

from modrobot_ros.frames import matrix_to_rpy
from modrobot_ros.model import body_placement, joint_placement
from modrobot_ros.records import JointType
from modrobot_ros.synthesis import DHModel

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


def _body_in_joint_frame(body: np.ndarray, com: np.ndarray, inertia: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Centre of mass and tensor about it, moved from a D-H frame into its joint frame."""
    rot = body[:3, :3]
    return body[:3, :3] @ com + body[:3, 3], rot @ inertia @ rot.T


def to_urdf(dh: DHModel, *, name: str = "modrobot") -> str:
    """The URDF text of a synthesised serial robot.

    :param dh: the synthesis result.
    :param name: the robot name attribute.
    :return: a complete URDF document.
    """
    lines = ['<?xml version="1.0"?>',
             f'<!-- Synthesised by modrobot_ros from modules {", ".join(f"{u:#018x}" for u in dh.module_uids)} -->',
             f'<robot name="{name}">']
    links = dh.links
    base2frame1 = np.array(dh.world2base) @ links[0].transform()
    com_0, inertia_0 = _body_in_joint_frame(base2frame1, links[0].com, links[0].inertia_com)
    lines += [f'  <link name="{BASE_LINK}">', *_inertial(links[0].mass, com_0, inertia_0),
              "  </link>"]
    parent, parent2frame = BASE_LINK, base2frame1
    for link in links[1:]:
        info = dh.joints[link.joint]
        child = link_name(link.joint)
        body = body_placement(link)
        com, inertia = _body_in_joint_frame(body, link.com, link.inertia_com)
        kind = "revolute" if info.joint_type is JointType.REVOLUTE else "prismatic"
        lines += [
            f'  <link name="{child}">', *_inertial(link.mass, com, inertia), "  </link>",
            f'  <joint name="{info.name}" type="{kind}">',
            f'    <parent link="{parent}"/>',
            f'    <child link="{child}"/>',
            f"    {_origin(parent2frame @ joint_placement(link))}",
            '    <axis xyz="0 0 1"/>',
            f'    <limit lower="{_num(info.position_min)}" upper="{_num(info.position_max)}" '
            f'effort="{_num(info.effort_max)}" velocity="{_num(info.velocity_max)}"/>',
            f'    <dynamics damping="{_num(info.friction)}" friction="0.0"/>',
            "  </joint>",
        ]
        parent, parent2frame = child, body
    lines += ['  <link name="flange"/>',
              '  <joint name="flange_joint" type="fixed">',
              f'    <parent link="{parent}"/>',
              '    <child link="flange"/>',
              f"    {_origin(parent2frame @ dh.last2flange)}",
              "  </joint>",
              "</robot>", ""]
    return "\n".join(lines)
