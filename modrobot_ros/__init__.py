"""modrobot_ros: plug-and-play modular robot arms on ROS 2 Jazzy.

The plain-Python core (no rclpy) lives in this package's top-level modules:
``records`` (module parameters), ``codec`` (the binary blob), ``library`` (YAML
module libraries and assembly files), ``synthesis`` (extended D-H and link
dynamics, Giusti & Althoff 2015 Sec. III), ``newton_euler`` (the paper's
recursive N-E in numpy), ``model`` (the Pinocchio robot model) and ``urdf``.
ROS nodes live in ``modrobot_ros.nodes`` and are thin adapters on top.
"""

__version__ = "0.1.0"
