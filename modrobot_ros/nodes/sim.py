"""modrobot_sim: the simulated module bus plus the simulated arm.

It loads an assembly file and then plays two roles:

* **the modules**: each virtual module answers discovery requests on
  ``modrobot/bus/request`` and every ``heartbeat_period_s`` with its blob on
  ``modrobot/bus/announce``, in bus order (the enable line gives positions);
* **the arm**: :class:`~modrobot_ros.simulation.SimulatedArm` integrates the
  true dynamics, applies the effort commands of ``effort_controller/commands``
  (``std_msgs/Float64MultiArray``, model joint order; see the modules' command
  lifetime below) and publishes ``joint_states`` at
  ``rate_hz``. ``~/true_joint_states`` carries the noise-free state.

Stamps are simulation time: the wall-clock start plus the simulated time, so
a controller that uses stamps stays consistent even if the simulation lags.

Lockstep (``lockstep: true``, the default). Like a synchronous fieldbus cycle
(EtherCAT, CAN SYNC) or ros2_control's read-update-write loop, each cycle
applies the command that answers the state published at the end of the
previous cycle: when a cycle is due and that answer has not arrived yet, the
step waits for it (at most ``lockstep_timeout_ms``, then it goes on with the
previous command and warns). Simulated time then runs slower than the wall
clock if the loop through DDS takes longer than a period; the stamps stay
exact. While no module holds a live command (all past their command
lifetime) the simulation runs freely. With ``lockstep: false``
every cycle applies whatever command arrived last, which adds one to two
periods of loop delay through DDS and the executors.

The modules hold the arm on their own (:class:`~modrobot_ros.simulation.ModuleDrives`):
each applies an effort command for at most ``command_lifetime_ms`` of plant
time, then takes its safe action (``safe_action``, per module
``safe_actions``: ``hold`` on its own encoder with its last command as
feed-forward, ``brake`` or ``limp``) until the next command. Each change is
logged and published on ``~/drives`` (``diagnostic_msgs/DiagnosticArray``, one
status per module: WARN while in its safe action, with ``hold_position``).
Before its first command a module is in its safe action too (power-up).

``~/command`` (``modrobot_msgs/SimCommand``) unplugs and plugs modules at
runtime, corrupts and repairs blobs and resets the arm.

Behind CAN (``bus: can``) the modules are CAN firmware instead
(:class:`~modrobot_ros.can_firmware.CanModuleSet` on ``can_interface``,
``can_channel``, ``can_bitrate``), as a real CAN arm: the node neither
announces on topics nor publishes ``joint_states`` nor subscribes to effort
commands. The bus master (``modrobot_can_bridge``) drives it: each SYNC
steps the arm by 1/``rate_hz`` with the effort commands the modules received
(each module's command lifetime and safe action as over topics), and the
modules answer with the measured joint state.
``~/true_joint_states`` carries the noise-free state of each SYNC, stamped
with the time the first SYNC arrived plus k/``rate_hz`` for the k-th: the
bridge's lockstep stamps up to the constant latency of that first SYNC
(:attr:`SimNode.sync_epoch_ns`). ``lockstep`` does not apply (the bridge is
the master). SYNC frames are handled in the module set's thread; a lock keeps
``~/command``'s changes of the arm out of a step.
"""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from sensor_msgs.msg import JointState
from std_msgs.msg import Empty, Float64MultiArray

from modrobot_msgs.msg import ModuleAnnouncement
from modrobot_msgs.srv import SimCommand
from modrobot_ros.bus.topics import ANNOUNCE_QOS, ANNOUNCE_TOPIC, REQUEST_QOS, REQUEST_TOPIC
from modrobot_ros.can_firmware import CanModuleSet
from modrobot_ros.errors import ModRobotError
from modrobot_ros.nodes.common import SteppedEventsExecutor, declare, run_node, start_realtime
from modrobot_ros.yaml_paths import default_assembly_path
from modrobot_ros.plant import PlantErrors
from modrobot_ros.realtime import GcPacer, check_priority
from modrobot_ros.sim_bus import SimBus
from modrobot_ros.simulation import (DEFAULT_LIFETIME, REALTIME_SUBSTEP, DriveSafety,
                                     ModuleDrives, SafeAction)

#: joint_states: reliable, shallow; a controller may subscribe best effort.
STATE_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                       history=HistoryPolicy.KEEP_LAST)
#: The simulator's default priority: normal scheduling. It stands in for the modules'
#: hardware, and its 1 kHz physics takes 0.6-0.9 of a core: at SCHED_FIFO that met
#: Linux's real-time throttling (950 ms of each second per CPU) and stopped it for 50 ms
#: every second (docs/realtime.md). The controller keeps its priority.
SIM_RT_PRIORITY = 0
#: ~/true_joint_states: a recording stream; a reliable writer keeps 1 s of samples for
#: a recorder that falls behind (a writer history of 10 lost samples to a starved one).
TRUE_STATE_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                            history=HistoryPolicy.KEEP_LAST)
#: ~/drives: every change of a module's command state, none lost.
DRIVES_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                        history=HistoryPolicy.KEEP_LAST)
#: Effort commands: only the newest matters.
COMMAND_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                         history=HistoryPolicy.KEEP_LAST)


class SimNode(Node):
    """ROS adapter around :class:`modrobot_ros.sim_bus.SimBus`."""

    def __init__(self, **kwargs) -> None:
        super().__init__("modrobot_sim", **kwargs)
        # Declare all parameters.
        assembly = declare(self, "assembly", "",
                           "assembly YAML file to simulate; empty: the installed "
                           "config/assemblies/paper_babac.yaml") or default_assembly_path()
        rate_hz = declare(self, "rate_hz", 1000.0, "simulation and joint_states rate, Hz")
        substep_us = declare(self, "substep_us", REALTIME_SUBSTEP * 1e6,
                             "RK4 integration sub-step, µs")
        lifetime_ms = declare(self, "command_lifetime_ms", DEFAULT_LIFETIME * 1e3,
                              "each module applies a command for at most this long (plant "
                              "time), then takes its safe action, ms")
        safe_action = declare(self, "safe_action", SafeAction.HOLD.value,
                              "what a module does when its command lifetime expires: hold "
                              "(position hold on its encoder with its last command), brake "
                              "(joint locked) or limp (zero torque)")
        safe_actions = declare(self, "safe_actions", [""],
                               "per-module safe action in bus order, overriding safe_action "
                               "(empty entries and missing modules use safe_action)")
        hold_kp = declare(self, "hold_kp", DriveSafety.hold_kp,
                          "stiffness of a module's hold, N m/rad or N/m")
        hold_kd = declare(self, "hold_kd", DriveSafety.hold_kd,
                          "damping of a module's hold, N m s/rad or N s/m")
        rt_priority = declare(self, "rt_priority", SIM_RT_PRIORITY,
                              "SCHED_FIFO priority of the simulation cycle's process, 0: "
                              "normal scheduling (the default: docs/realtime.md)")
        lock_memory = declare(self, "lock_memory", True,
                              "lock the process's memory (mlockall) when rt_priority > 0")
        sigma_q = declare(self, "sigma_q", 0.0, "std of measurement noise on q, rad or m")
        sigma_dq = declare(self, "sigma_dq", 0.0, "std of measurement noise on dq, rad/s or m/s")
        sigma_u = declare(self, "sigma_u", 0.0, "std of the input disturbance, N m or N")
        seed = declare(self, "seed", 0, "seed of the noise generator")
        heartbeat = declare(self, "heartbeat_period_s", 0.2,
                            "period of the modules' heartbeat announcements, s")
        prefix = declare(self, "topic_prefix", "modrobot", "prefix of the bus topics")
        self.lockstep = declare(self, "lockstep", True,
                                "apply the command answering the last published state in each "
                                "cycle, waiting for it up to lockstep_timeout_ms")
        lockstep_timeout_ms = declare(self, "lockstep_timeout_ms", 20.0,
                                      "longest wait for the controller's answer in lockstep, ms")
        bus = declare(self, "bus", "topics",
                      "topics: announce and run on ROS topics; can: CAN module firmware, "
                      "stepped by the bus master's SYNC frames")
        can_interface = declare(self, "can_interface", "socketcan",
                                "bus can: python-can interface (virtual only within one process)")
        can_channel = declare(self, "can_channel", "can0", "bus can: python-can channel")
        can_bitrate = declare(self, "can_bitrate", 1_000_000, "bus can: bit rate, bit/s")
        plant_seed = declare(self, "plant_error_seed", -1,
                             "seed of the true arm's errors against the modules' records "
                             "(docs/plant.md); -1: the exact plant")
        plant_mass = declare(self, "plant_mass_error", 0.05,
                             "bound of the relative mass error of each part (0.05 = ±5 %)")
        plant_position = declare(self, "plant_position_error_m", 0.002,
                                 "bound of each length and centre-of-mass error, m")
        plant_angle = declare(self, "plant_angle_error_rad", 0.02,
                              "bound of each part angle and inertia-axis error, rad")
        # Validate once, failing at start-up with the parameter's name.
        for name, value in (("rate_hz", rate_hz), ("substep_us", substep_us),
                            ("command_lifetime_ms", lifetime_ms),
                            ("heartbeat_period_s", heartbeat),
                            ("lockstep_timeout_ms", lockstep_timeout_ms),
                            ("can_bitrate", can_bitrate)):
            if not value > 0:
                raise ValueError(f"parameter {name} (={value}) must be > 0")
        if bus not in ("topics", "can"):
            raise ValueError(f"parameter bus (={bus!r}) must be topics or can")
        self.bus = bus
        self.rt_priority = check_priority(rt_priority)
        self.lock_memory = bool(lock_memory)
        try:
            # DriveSafety names the field: lifetime_s, hold_kp, hold_kd, or the action.
            self._safety = DriveSafety(lifetime_s=lifetime_ms * 1e-3, action=safe_action,
                                       hold_kp=hold_kp, hold_kd=hold_kd)
        except ModRobotError as err:
            raise ValueError(f"parameter {err}") from err
        allowed = [a.value for a in SafeAction]
        bad = [a for a in safe_actions if a and a not in allowed]
        if bad:
            raise ValueError(f"parameter safe_actions (={list(safe_actions)}): {bad[0]!r} is not "
                             f"one of {', '.join(allowed)} (or '' for safe_action)")
        self._safe_actions = [SafeAction(a) if a else None for a in safe_actions]
        self.sim = SimBus.from_file(assembly, substep=substep_us * 1e-6, sigma_q=sigma_q,
                                    sigma_dq=sigma_dq, sigma_u=sigma_u, seed=seed,
                                    plant=PlantErrors(seed=plant_seed, mass_error=plant_mass,
                                                      position_error_m=plant_position,
                                                      angle_error_rad=plant_angle))
        self.dt = 1.0 / rate_hz
        self.drives = self._make_drives()
        # Lockstep bookkeeping: a command arrived since the last published state;
        # a cycle is due and waits for that command.
        self._answered = False
        self._due_since: float | None = None
        self._lockstep_timeout = lockstep_timeout_ms * 1e-3
        self._start_ns = self.get_clock().now().nanoseconds
        self._steps = 0
        self._true_pub = self.create_publisher(JointState, "~/true_joint_states", TRUE_STATE_QOS)
        self._drives_pub = self.create_publisher(DiagnosticArray, "~/drives", DRIVES_QOS)
        self.create_service(SimCommand, "~/command", self._on_sim_command)
        self.modules: CanModuleSet | None = None
        if self.bus == "can":
            self._start_can(can_interface, can_channel, can_bitrate, heartbeat)
            mode = f"behind CAN ({can_interface} {can_channel}), one step per SYNC"
        else:
            p = prefix.rstrip("/") + "/" if prefix else ""
            self._announce_pub = self.create_publisher(ModuleAnnouncement, p + ANNOUNCE_TOPIC,
                                                       ANNOUNCE_QOS)
            self.create_subscription(Empty, p + REQUEST_TOPIC, self._on_request, REQUEST_QOS)
            self._state_pub = self.create_publisher(JointState, "joint_states", STATE_QOS)
            self.create_subscription(Float64MultiArray, "effort_controller/commands",
                                     self._on_command, COMMAND_QOS)
            self.create_timer(self.dt, self._on_cycle)
            self.create_timer(heartbeat, self._announce)
            mode = 'lockstep' if self.lockstep else 'free-running'
        self.get_logger().info(
            f"simulating {self.sim.describe()} from {assembly} at {rate_hz:g} Hz "
            f"(sub-step {substep_us:g} µs, noise σq={sigma_q:g} σdq={sigma_dq:g} σu={sigma_u:g}, "
            f"{mode}); modules: command lifetime {lifetime_ms:g} ms, then "
            f"{self._describe_actions()}")
        self._gc = GcPacer()
        self._announce()

    def start_realtime(self) -> None:
        """The process-wide real-time settings (``main()`` calls this)."""
        start_realtime(self, self.rt_priority, self.lock_memory, self._gc)

    # --- the modules' own command handling -----------------------------------
    def _make_drives(self) -> ModuleDrives:
        """The modules' command lifetime and safe action, per bus position."""
        per_module = []
        for k in range(self.sim.nq):
            action = self._safe_actions[k] if k < len(self._safe_actions) else None
            per_module.append(self._safety if action is None
                              else dataclasses.replace(self._safety, action=action))
        return ModuleDrives(self.sim.arm, per_module)

    def _describe_actions(self) -> str:
        actions = [d.action.value for d in self.drives.settings]
        if len(set(actions)) == 1:
            return f"{actions[0]} (every module)"
        return "[" + ", ".join(actions) + "] by bus position"

    def _drives(self) -> ModuleDrives:
        """The drives of the current arm (rebuilt after a reset, a plug or an unplug)."""
        if self.drives.arm is not self.sim.arm:
            self.drives = self._make_drives()
        return self.drives

    def _log_drive_events(self) -> None:
        events, self.drives.events = self.drives.events, []
        if not events:
            return
        names = self.sim.joint_names
        entered = [k for _, k, e in events if e]
        left = [k for _, k, e in events if not e]
        log = self.get_logger()
        if entered:
            t = events[0][0]
            what = "; ".join(f"{names[k]} {self.drives.describe(k)}" for k in entered)
            log.warn(f"t={t:.3f} s: no command for {self._safety.lifetime_s * 1e3:g} ms: {what}",
                     throttle_duration_sec=1.0)
        if left:
            log.info(f"commands resumed for {', '.join(names[k] for k in left)}",
                     throttle_duration_sec=1.0)
        self._publish_drives()

    def _publish_drives(self) -> None:
        """~/drives (diagnostic_msgs/DiagnosticArray): each module's command state."""
        d = self.drives
        statuses = []
        for k, name in enumerate(self.sim.joint_names):
            safe = bool(d.safe[k])
            statuses.append(DiagnosticStatus(
                level=DiagnosticStatus.WARN if safe else DiagnosticStatus.OK,
                name=f"modrobot_sim: {name} drive", hardware_id=f"position {k}",
                message=d.describe(k) if safe else "commanded",
                values=[KeyValue(key="safe_action", value=d.settings[k].action.value),
                        KeyValue(key="in_safe_action", value=str(safe).lower()),
                        KeyValue(key="hold_position", value=repr(float(d.q_hold[k]))),
                        KeyValue(key="hold_effort", value=repr(float(d.tau_hold[k]))),
                        KeyValue(key="plant_time", value=repr(float(d.arm.time)))]))
        msg = DiagnosticArray(status=statuses)
        # Stamped like joint_states (over topics): the start plus the plant's time.
        msg.header.stamp = Time(nanoseconds=self._start_ns + int(round(d.arm.time * 1e9))).to_msg()
        try:
            self._drives_pub.publish(msg)
        except _rclpy.RCLError:
            if self.context.ok():
                raise

    # --- behind CAN ----------------------------------------------------------
    def _start_can(self, interface: str, channel: str, bitrate: int, heartbeat: float) -> None:
        # The module set's thread steps the arm on SYNC (_on_sync) while the
        # executor may run ~/command: this lock keeps the arm whole. Lock order:
        # the set's own lock, then this one; ~/command takes this one alone and
        # calls modules.sync() only after releasing it.
        self._arm_lock = threading.Lock()
        self._sample: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        #: ROS time of the first SYNC, ns (None before it): true states are stamped
        #: sync_epoch_ns + k / rate_hz.
        self.sync_epoch_ns: int | None = None
        self._syncs = 0
        try:
            self.modules = CanModuleSet(self.sim, interface=interface, channel=channel,
                                        bitrate=bitrate, heartbeat_period=heartbeat,
                                        on_sync=self._on_sync, state=self._sampled)
        except ModRobotError:
            self.destroy_node()
            raise

    def _on_sync(self, _cycle: int) -> None:
        """One SYNC (in the module set's thread): step, sample, publish the true state."""
        now_ns = self.get_clock().now().nanoseconds
        with self._arm_lock:
            if self.sync_epoch_ns is None:
                self.sync_epoch_ns = now_ns
            stamp = Time(nanoseconds=self.sync_epoch_ns + int(round(self._syncs * self.dt * 1e9)))
            self._syncs += 1
            drives = self._drives()
            for position, effort in self.modules.new_efforts():
                # The modules changed and the set has not followed yet: its next
                # frame does (sync); until then a module past the arm's end is ignored.
                if position < self.sim.nq:
                    drives.receive(effort, position)
            self._advance()
            q, dq = self.sim.arm.measure()
            effort = self.sim.arm.tau_applied.copy()
            self._sample = (q, dq, effort)
            true_q, true_dq = self.sim.arm.q.tolist(), self.sim.arm.dq.tolist()
            names = self.sim.joint_names
        msg = JointState(header=_header(stamp.to_msg()), name=names, position=true_q,
                         velocity=true_dq, effort=effort.tolist())
        try:
            self._true_pub.publish(msg)
        except _rclpy.RCLError:
            # Ctrl-C shuts the context down before destroy_node() stops this thread.
            if self.context.ok():
                raise

    def _sampled(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What the modules answer a SYNC with: the state sampled by _on_sync."""
        assert self._sample is not None  # the set calls on_sync first
        return self._sample

    # --- the modules -------------------------------------------------------
    def _on_request(self, _msg: Empty) -> None:
        self._announce()

    def _announce(self) -> None:
        if self.modules is not None:
            return  # behind CAN the firmware answers (INFO, heartbeats)
        stamp = self.get_clock().now().to_msg()
        for ann in self.sim.announcements():
            self._announce_pub.publish(ModuleAnnouncement(
                stamp=stamp, uid=ann.uid, position=ann.position, parent=ann.parent,
                parent_connector=ann.parent_connector, has_successor=ann.has_successor,
                connected_outputs=list(ann.connected_outputs), blob=ann.blob))

    # --- the arm -----------------------------------------------------------
    def _on_command(self, msg: Float64MultiArray) -> None:
        tau = np.asarray(msg.data, dtype=np.float64)
        if tau.shape != (self.sim.nq,) or not np.all(np.isfinite(tau)):
            self.get_logger().warn(
                f"ignoring effort command with {tau.size} entries (need {self.sim.nq} finite "
                f"values)", throttle_duration_sec=1.0)
            return
        self._drives().receive(tau)
        self._answered = True
        if self._due_since is not None:
            self._step()

    def _on_cycle(self) -> None:
        now = time.monotonic()
        if self.lockstep and self._drives().commanded and not self._answered:
            if self._due_since is None:
                self._due_since = now  # the step happens when the answer arrives
                return
            if now - self._due_since < self._lockstep_timeout:
                return
            self.get_logger().warn(
                f"lockstep: no answer to the last joint state within "
                f"{self._lockstep_timeout * 1e3:g} ms; stepping with the previous command",
                throttle_duration_sec=1.0)
        self._step()

    def _step(self) -> None:
        try:
            self._step_and_publish()
        except KeyboardInterrupt:
            # Ctrl-C inside the step: rclpy's handler has shut the context down, and
            # the spin loop ends; not an error of the step (it logged FATAL before).
            return
        except _rclpy.RCLError:
            if self.context.ok():
                raise

    def _step_and_publish(self) -> None:
        self._due_since = None
        self._answered = False
        self._advance()
        stamp = Time(nanoseconds=self._start_ns + int(round(self.sim.arm.time * 1e9))).to_msg()
        q, dq = self.sim.arm.measure()
        names = self.sim.joint_names
        effort = self.sim.arm.tau_applied.tolist()
        self._state_pub.publish(JointState(header=_header(stamp), name=names, position=q.tolist(),
                                           velocity=dq.tolist(), effort=effort))
        self._true_pub.publish(JointState(header=_header(stamp), name=names,
                                          position=self.sim.arm.q.tolist(),
                                          velocity=self.sim.arm.dq.tolist(), effort=effort))

    def _advance(self) -> None:
        """Step the arm by one period with the modules' commands or safe actions; a
        step that fails resets the arm (and its drives)."""
        drives = self._drives()
        try:
            drives.step(self.dt)
        except ModRobotError as err:
            self.get_logger().error(f"simulation step failed, resetting the arm: {err}")
            self.sim.arm.reset()
            self.drives = self._make_drives()
        self._steps += 1
        if drives.events:
            self._log_drive_events()
        self._gc.cycle()

    # --- runtime changes ---------------------------------------------------
    def _on_sim_command(self, request: SimCommand.Request, response: SimCommand.Response):
        if self.modules is None:
            return self._sim_command(request, response)
        with self._arm_lock:
            response = self._sim_command(request, response)
        if response.success:
            # Boot new or power-cycled firmware, send changed connector states now.
            self.modules.sync()
        return response

    def _sim_command(self, request: SimCommand.Request, response: SimCommand.Response):
        try:
            if request.command == SimCommand.Request.UNPLUG_TAIL:
                response.message = self.sim.unplug_tail()
            elif request.command == SimCommand.Request.PLUG:
                response.message = self.sim.plug(request.module_type, request.position,
                                                 request.uid or None)
            elif request.command == SimCommand.Request.CORRUPT_BLOB:
                response.message = self.sim.corrupt(request.position)
            elif request.command == SimCommand.Request.REPAIR_BLOB:
                response.message = self.sim.repair(request.position)
            elif request.command == SimCommand.Request.RESET:
                self.sim.arm.reset()
                response.message = "arm reset to rest at zero"
            else:
                raise ValueError(f"unknown command {request.command}")
            self.drives = self._make_drives()  # a new arm, or the clock back at 0
            response.success = True
            self.get_logger().info(response.message)
            self._announce()
        except (ModRobotError, ValueError) as err:
            response.success = False
            response.message = str(err)
            self.get_logger().error(f"sim command refused: {err}")
        return response

    def destroy_node(self) -> None:
        if getattr(self, "modules", None) is not None:
            self.modules.shutdown()
        super().destroy_node()


def _header(stamp):
    from std_msgs.msg import Header

    return Header(stamp=stamp, frame_id="")


def main(args=None) -> None:
    # The EventsExecutor: the simulator's 1 kHz cycle took most of a core with the
    # SingleThreadedExecutor, and a real-time process that saturates a core is
    # throttled by Linux for 50 ms every second (docs/realtime.md).
    run_node(SimNode, args, name="modrobot_sim", executor=SteppedEventsExecutor)


if __name__ == "__main__":
    main()
