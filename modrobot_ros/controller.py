"""The joint-space controller of modrobot_controller as a plain-Python state machine.

Control laws: Giusti & Althoff 2015, Sec. III-C, as implemented in
:mod:`modrobot_ros.control` (PD+g in tracking form, computed torque through
NE_mod); references: the paper's quintic of Sec. IV and the piecewise quintic
of :mod:`modrobot_ros.trajectory`. Before it enables torque with a model, the
controller checks its gains against M(q) and the loop period
(``giusti-althoff-notes.md``, "Control in sampled time"): the paper's
Kp = 250, Kd = 30 are unstable for PD+g at 1 kHz on the light modules.

:class:`ControllerCore` never imports rclpy; the node
(:mod:`modrobot_ros.nodes.controller`) feeds it and publishes its outputs.
Time is passed in explicitly, in seconds:

* ``now``: the controller's monotonic clock, only for the staleness of joint
  states;
* ``stamp``: a joint state's header time, the time base of references
  (trajectory start times are in the same base).

States (numbered as ``modrobot_msgs/ControllerState``):

* IDLE: no model, or the model does not match the bus (never computed from);
* HOLDING: servo to a fixed hold position with zero velocity reference. The
  safety cases that are not faults (stale, missing or mismatched joint
  states, non-finite values) are also reported as HOLDING, with the reason in
  the message: they drop the reference and the next valid joint state holds
  at the measured position. A joint state stamped earlier than the previous
  one (a reset simulation) also drops the reference and holds at once;
* TRACKING: following a reference (``move_to`` or ``set_trajectory``); once
  the reference has ended it keeps tracking its final point;
* FAULT: zero effort, for this model, until a new model is set: the gain
  check failed or the per-joint gains or effort limits do not fit the model.

Safety rules (every case below is also a distinct :class:`Reason`):

* zero effort with no model, with a model that the bus status contradicts
  (never even g(q) from it), with joint names that are not exactly the
  model's set, with a non-finite or missing q, with stale joint states
  (a stale q cannot be trusted), and in FAULT;
* g(q) instead of zero (with ``hold_gravity``) only when q is finite and the
  names match, i.e. when only dq is unusable;
* the effort is clipped to ± the effort limits.

Bus status. A model is trusted while no bus status was ever received, so the
controller works for users who publish a model themselves without discovery.
Once a bus status arrived, the controller computes only from a model whose
configuration id equals that of the last status, and only while that status
is complete.

Units are SI (rad, m, rad/s, m/s, N·m, N, s).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np
import pinocchio as pin

from modrobot_ros.control import ControlLaw, check_gains, gain_vector, hold_effort
from modrobot_ros.errors import ModelError, ValidationError
from modrobot_ros.model import RobotModel
from modrobot_ros.trajectory import PiecewiseQuintic, TrajectoryPoint, quintic


def _float_tuple(name: str, value: Sequence[float]) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError) as err:
        raise ValidationError(f"{name} (={value!r}) must be a list of numbers") from err
    return out


#: When the controller computes: on every joint state, or on its own timer.
TRIGGERS = ("joint_state", "timer")


@dataclass(frozen=True)
class ControllerConfig:
    """Settings of the controller; the defaults are the single source of defaults.

    The node declares one ROS parameter per field, with the same name, and
    ``config/controller.yaml`` repeats these defaults (a test checks it).
    Sequences are stored as tuples of floats.

    :ivar control_law: ``"computed_torque"`` or ``"pd_gravity"`` (Sec. III-C).
    :ivar kp: stiffness gain, 1/s² for computed torque (it multiplies M(q)),
        N·m/rad or N/m for PD+g; one value for all joints or one per joint.
    :ivar kd: damping gain, 1/s (computed torque) or N·m·s/rad, N·s/m (PD+g);
        one value or one per joint. Defaults: the paper's Sec. IV gains.
    :ivar rate_hz: control rate, Hz; the gain check uses the period 1/rate_hz.
    :ivar effort_limits: N·m or N; empty: each module's ``effort_max`` from the
        model; one value: all joints; else one per joint.
    :ivar state_timeout_ms: joint states older than this are stale, ms.
    :ivar hold_gravity: in a safe state with a trustworthy q, hold against
        gravity with g(q) instead of zero effort.
    :ivar check_delay_steps: loop delay in periods assumed by the gain check
        (1: the effort reaches the arm one period after the state it used).
    :ivar trigger: ``"joint_state"``: compute one command per received joint
        state, at once (the state's period then bounds the loop delay, and a
        lockstep simulator applies it within the same cycle); ``"timer"``:
        compute every 1/rate_hz with the latest state. Either way a watchdog
        at rate_hz sends zero effort when states go stale.
    :raises ValidationError: naming the field, its value and what is allowed.
    """

    control_law: str = ControlLaw.COMPUTED_TORQUE.value
    kp: tuple[float, ...] = (250.0,)
    kd: tuple[float, ...] = (30.0,)
    rate_hz: float = 1000.0
    effort_limits: tuple[float, ...] = ()
    state_timeout_ms: float = 50.0
    hold_gravity: bool = True
    check_delay_steps: int = 1
    trigger: str = "joint_state"

    def __post_init__(self) -> None:
        if self.trigger not in TRIGGERS:
            raise ValidationError(
                f"trigger (={self.trigger!r}) must be one of {', '.join(TRIGGERS)}")
        laws = [law.value for law in ControlLaw]
        if self.control_law not in laws:
            raise ValidationError(
                f"control_law (={self.control_law!r}) must be one of {', '.join(laws)}")
        for name in ("kp", "kd"):
            values = _float_tuple(name, getattr(self, name))
            if not values or not all(math.isfinite(v) and v >= 0 for v in values):
                raise ValidationError(
                    f"{name} (={list(values)}) must be one or more finite values >= 0 "
                    f"(one for all joints or one per joint)")
            object.__setattr__(self, name, values)
        limits = _float_tuple("effort_limits", self.effort_limits)
        if not all(math.isfinite(v) and v > 0 for v in limits):
            raise ValidationError(
                f"effort_limits (={list(limits)}) must be finite and > 0 N m or N (empty: the "
                f"modules' limits)")
        object.__setattr__(self, "effort_limits", limits)
        for name in ("rate_hz", "state_timeout_ms"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not (math.isfinite(value) and value > 0):
                raise ValidationError(f"{name} (={value!r}) must be finite and > 0")
            object.__setattr__(self, name, float(value))
        if not isinstance(self.hold_gravity, (bool, np.bool_)):
            raise ValidationError(f"hold_gravity (={self.hold_gravity!r}) must be true or false")
        object.__setattr__(self, "hold_gravity", bool(self.hold_gravity))
        steps = self.check_delay_steps
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
            raise ValidationError(f"check_delay_steps (={steps!r}) must be an integer >= 0")
        object.__setattr__(self, "check_delay_steps", int(steps))

    @property
    def dt(self) -> float:
        """Control period, s."""
        return 1.0 / self.rate_hz


class State(enum.IntEnum):
    """Controller states, numbered as the constants of ``modrobot_msgs/ControllerState``."""

    IDLE = 0
    HOLDING = 1
    TRACKING = 2
    FAULT = 3


class Reason(str, enum.Enum):
    """Why the controller is in its state; a change of reason is worth one log line."""

    NO_MODEL = "no_model"            # IDLE: nothing to compute with yet
    BAD_MODEL = "bad_model"          # IDLE: the last model message was unusable
    BUS_MISMATCH = "bus_mismatch"    # IDLE: the bus contradicts the model
    BAD_GAINS = "bad_gains"          # FAULT: gains/limits of the wrong size for this model
    UNSTABLE_GAINS = "unstable_gains"  # FAULT: the sampled-loop gain check failed
    NO_STATE = "no_state"            # HOLDING: model set, no joint state yet
    STALE = "stale"                  # HOLDING: joint states older than the timeout
    JOINT_NAMES = "joint_names"      # HOLDING: names/sizes differ from the model
    NON_FINITE = "non_finite"        # HOLDING: q or dq not finite
    BAD_EFFORT = "bad_effort"        # HOLDING: the law produced a non-finite effort
    TIME_JUMP = "time_jump"          # HOLDING: stamps went back; re-armed at the measured q
    HOLDING = "holding"              # HOLDING: servoing to the hold position
    TRACKING = "tracking"            # TRACKING: following the reference
    FINISHED = "finished"            # TRACKING: reference ended, holding its final point

    @property
    def is_safety(self) -> bool:
        """True for the cases that stop normal control (logged as errors)."""
        return self not in (Reason.NO_MODEL, Reason.NO_STATE, Reason.HOLDING, Reason.TRACKING,
                            Reason.FINISHED)


_EMPTY = np.zeros(0)
_EMPTY.setflags(write=False)


def _vector(values: Sequence[float]) -> np.ndarray:
    """``values`` (a list, an ``array.array`` of a message, an array) as a 1-D float64 array."""
    arr = np.asarray(values, dtype=np.float64)
    return arr if arr.ndim == 1 else arr.reshape(-1)


def _all_finite(x: np.ndarray) -> bool:
    """Are all entries of ``x`` finite?

    ``x @ x`` is finite only if every entry is (a NaN or an infinity makes it
    NaN or infinite); only when it is not, which includes a harmless overflow
    of huge finite values, are the entries checked one by one. Three times
    faster than ``np.isfinite(x).all()`` on a joint vector and six times
    faster than ``np.all(np.isfinite(x))`` (``bench/control_step.py``,
    "finiteness check"), and it runs three times per step.
    """
    return math.isfinite(x.dot(x)) or bool(np.isfinite(x).all())


class ControlOutput(NamedTuple):
    """The result of one control step, all vectors in the model's joint order.

    :ivar effort: the command, N·m or N, shape (N,); zero in safe states. With
        no model it has the size of the joint state (empty if there is none):
        publish nothing when it is empty.
    :ivar state: the controller's :class:`State`.
    :ivar message: why the controller is not tracking, or "reference finished";
        empty while tracking normally.
    :ivar q_ref, dq_ref: the reference used, rad or m, rad/s or m/s; empty
        when no effort was computed from a reference.
    :ivar error: ``q_ref - q``, empty like ``q_ref``.
    :ivar reference_time: ``stamp`` minus the reference start, s (0 unless tracking).
    :ivar q, dq: the measured state mapped to the model's order (empty when it
        cannot be mapped).
    :ivar reason: the :class:`Reason` for ``state``.

    A named tuple rather than a frozen dataclass: it is made once per control
    step, and a frozen dataclass takes 1 µs longer to build (``bench/control_step.py``,
    "building the output").
    """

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

    @property
    def error_norm(self) -> float:
        """Euclidean norm of :attr:`error` (0 when empty)."""
        return float(np.linalg.norm(self.error)) if self.error.size else 0.0


class ControllerCore:
    """The controller's state machine: inputs in, one :class:`ControlOutput` per step.

    Not thread-safe: call it from one thread (the node's single-threaded
    executor). It keeps its own Pinocchio workspace per model.

    :param config: the settings; default :class:`ControllerConfig()`.
    """

    def __init__(self, config: ControllerConfig | None = None) -> None:
        self.config = ControllerConfig() if config is None else config
        self.law = ControlLaw(self.config.control_law)
        self._robot: RobotModel | None = None
        self._data = None
        self._zeros = _EMPTY  # the zero reference velocity and acceleration while holding
        self._configuration_id = ""
        self._kp = self._kd = self._limits = self._neg_limits = _EMPTY
        # Bus status: None until the first one (then the model is trusted).
        self._bus_complete: bool | None = None
        self._bus_id = ""
        # Per model: the gain check result; a fault message makes FAULT sticky.
        self._checked = False
        self._fault = ""
        self._fault_reason = Reason.BAD_GAINS
        # The hold position; None = disarmed: the next valid state re-arms at
        # the measured q. Only an armed controller accepts references.
        self._hold: np.ndarray | None = None
        self._reference: PiecewiseQuintic | None = None
        self._ref_start = 0.0
        # The latest joint state passed to update() (mapped to model order
        # when it matched) and its receive time on the `now` clock.
        self._last_stamp: float | None = None
        self._last_q: np.ndarray | None = None
        self._last_names: tuple[str, ...] = ()
        self._received: float | None = None
        self._perm_key: tuple[str, ...] | None = None
        self._perm: np.ndarray | None = None
        self._state = State.IDLE
        self._reason = Reason.NO_MODEL
        self._message = "no model received yet"

    # --- read-only views ---------------------------------------------------
    @property
    def state(self) -> State:
        return self._state

    @property
    def message(self) -> str:
        return self._message

    @property
    def reason(self) -> Reason:
        return self._reason

    @property
    def robot(self) -> RobotModel | None:
        return self._robot

    @property
    def configuration_id(self) -> str:
        """Configuration id of the current model, empty without one."""
        return self._configuration_id

    @property
    def joint_names(self) -> list[str]:
        """The model's joint names (the command order), empty without a model."""
        return [] if self._robot is None else self._robot.joint_names

    @property
    def kp(self) -> np.ndarray:
        """Per-joint kp for the current model (empty without one)."""
        return self._kp.copy()

    @property
    def kd(self) -> np.ndarray:
        return self._kd.copy()

    @property
    def effort_limits(self) -> np.ndarray:
        """Per-joint effort limits in use, N·m or N (empty without a model)."""
        return self._limits.copy()

    @property
    def hold_position(self) -> np.ndarray | None:
        return None if self._hold is None else self._hold.copy()

    # --- inputs ------------------------------------------------------------
    def set_model(self, robot: RobotModel, configuration_id: str) -> None:
        """Use a new model (a new configuration): stop tracking and re-arm.

        The reference is dropped; the next valid joint state runs the gain
        check and starts HOLDING at the measured q. Per-joint gains or effort
        limits whose length does not fit the model put the controller in FAULT
        for this model.

        :param robot: the model to compute with.
        :param configuration_id: the chain it was synthesised from.
        """
        self._robot = robot
        self._data = robot.create_data()
        self._zeros = np.zeros(robot.nq)
        self._zeros.setflags(write=False)
        self._configuration_id = str(configuration_id)
        self._checked = False
        self._fault = ""
        self._perm_key = self._perm = None
        self._disarm()
        self._kp = self._kd = self._limits = self._neg_limits = _EMPTY
        try:
            self._kp = gain_vector(self.config.kp, robot.nq, "kp")
            self._kd = gain_vector(self.config.kd, robot.nq, "kd")
            limits = self.config.effort_limits or [j.effort_max for j in robot.dh.joints]
            self._limits = gain_vector(limits, robot.nq, "effort_limits")
            self._neg_limits = -self._limits
        except ModelError as err:
            self._set_fault(Reason.BAD_GAINS, f"configuration {self._configuration_id}: {err}; "
                                              f"torque stays off for this model")
            return
        if not self._bus_matches():
            self._set(State.IDLE, Reason.BUS_MISMATCH, self._bus_message())
        else:
            self._set(State.HOLDING, Reason.NO_STATE,
                      f"new configuration {self._configuration_id}; waiting for a joint state")

    def clear_model(self, message: str) -> None:
        """Forget the model (e.g. the last model message was unusable): IDLE, zero effort.

        :param message: why, for the state message.
        """
        self._robot = None
        self._data = None
        self._configuration_id = ""
        self._kp = self._kd = self._limits = self._neg_limits = _EMPTY
        self._checked = False
        self._fault = ""
        self._perm_key = self._perm = None
        self._disarm()
        self._set(State.IDLE, Reason.BAD_MODEL, message)

    def set_bus_status(self, complete: bool, configuration_id: str) -> None:
        """What discovery says is on the bus.

        While the status is not complete or names another configuration than
        the model's, the controller is IDLE with zero effort. When the status
        matches the model again, the next valid state holds at the measured q.

        :param complete: the published chain matches the bus (BusStatus COMPLETE).
        :param configuration_id: the id of that chain (empty unless complete).
        """
        matched_before = self._robot is not None and self._bus_matches()
        self._bus_complete = bool(complete)
        self._bus_id = str(configuration_id)
        if self._robot is None:
            return
        if not self._bus_matches():
            self._disarm()
            self._set(State.IDLE, Reason.BUS_MISMATCH, self._bus_message())
        elif not matched_before:
            if self._fault:
                self._set(State.FAULT, self._fault_reason, self._fault)
            else:
                self._set(State.HOLDING, Reason.NO_STATE,
                          f"bus matches configuration {self._configuration_id}; waiting for a "
                          f"joint state")

    def set_trajectory(self, names: Sequence[str], points: Sequence[TrajectoryPoint],
                       start_stamp: float | None) -> tuple[bool, str]:
        """Follow a piecewise-quintic reference through ``points``.

        :param names: joint names of the points' columns; exactly the model's
            set, in any order.
        :param points: waypoints, times relative to the start (s); if the first
            is after 0, the reference starts at rest at the current reference
            position (the hold position, or the reference being tracked).
        :param start_stamp: start time in the joint-state time base, s; None:
            the latest joint state's stamp.
        :return: ``(accepted, message)``; rejected without an armed model
            (no model, no valid joint state, bus mismatch, FAULT), on names
            that differ from the model's, or on invalid points.
        """
        ok, why = self._can_accept()
        if not ok:
            return False, why
        robot = self._robot
        perm = self._permutation(tuple(names))
        if perm is None:
            return False, (f"trajectory joint names {list(names)} are not the model's "
                           f"{robot.joint_names}")
        n = robot.nq
        mapped = []
        for k, p in enumerate(points):
            fields = []
            for field in ("positions", "velocities", "accelerations"):
                arr = np.asarray(getattr(p, field), dtype=np.float64)
                if arr.shape != (n,):
                    return False, f"point {k}: {field} has {arr.size} entries, expected {n}"
                fields.append(arr[perm])
            if np.all(np.isfinite(fields[0])):
                bad = self._outside_limits(fields[0])
                if bad:
                    return False, f"point {k}: {bad}"
            mapped.append(TrajectoryPoint(float(p.time), *fields))
        start = self._reference_position()
        try:
            reference = PiecewiseQuintic(mapped, start=start)
        except ModelError as err:
            return False, f"trajectory rejected: {err}"
        self._start_reference(reference, self._last_stamp if start_stamp is None
                              else float(start_stamp))
        return True, (f"tracking a trajectory of {len(mapped)} points over "
                      f"{reference.duration:g} s")

    def move_to(self, positions: Sequence[float], duration: float) -> tuple[bool, str]:
        """The paper's quintic (Sec. IV) to ``positions``, at rest, in ``duration`` s.

        It starts now (the latest joint state's stamp) at rest from the current
        reference position: the hold position when holding, the reference
        being tracked when tracking.

        :param positions: goal in the model's joint order, rad or m, within
            the joint position limits.
        :param duration: motion time, s, finite and > 0.
        :return: ``(accepted, message)``.
        """
        ok, why = self._can_accept()
        if not ok:
            return False, why
        robot = self._robot
        qf = np.asarray(positions, dtype=np.float64).reshape(-1)
        if qf.shape != (robot.nq,):
            return False, f"positions has {qf.size} entries; the model has {robot.nq} joints"
        if not np.all(np.isfinite(qf)):
            return False, f"positions (={qf.tolist()}) must be finite"
        if not (math.isfinite(duration) and duration > 0):
            return False, f"duration (={duration}) must be finite and > 0 s"
        bad = self._outside_limits(qf)
        if bad:
            return False, bad
        self._start_reference(quintic(self._reference_position(), qf, float(duration)),
                              self._last_stamp)
        return True, f"moving to {qf.tolist()} in {duration:g} s"

    # --- outputs -----------------------------------------------------------
    def update(self, now: float, stamp: float, names: Sequence[str], q: Sequence[float],
               dq: Sequence[float]) -> ControlOutput:
        """One control step with a joint state.

        :param now: the controller's monotonic clock when this joint state was
            received, s (:meth:`stale_output` measures the staleness from it).
        :param stamp: the joint state's header time, s; references run on it.
        :param names: joint names of ``q`` and ``dq``, any order, exactly the
            model's set.
        :param q: positions, rad or m. :param dq: velocities, rad/s or m/s.
        :return: the effort and the state, in the model's joint order.
        """
        self._received = float(now)
        names = tuple(names)
        self._last_names = names
        q, dq = _vector(q), _vector(dq)
        robot = self._robot
        if robot is None:
            self._last_q = None
            return self._no_model_output(size=len(names))
        if not self._bus_matches():
            self._disarm()
            return self._zero(State.IDLE, Reason.BUS_MISMATCH, self._bus_message())
        if self._fault:
            return self._zero(State.FAULT, self._fault_reason, self._fault)
        perm = self._permutation(names)
        if perm is None or q.shape != (len(names),) or dq.shape != (len(names),):
            self._disarm()
            self._last_q = None
            return self._zero(State.HOLDING, Reason.JOINT_NAMES, (
                f"joint state has names {list(names)} with {q.size} positions and {dq.size} "
                f"velocities; the model needs exactly {robot.joint_names}; zero effort"))
        q, dq = q[perm], dq[perm]  # copies: the output never aliases the caller's arrays
        if not _all_finite(q):
            self._disarm()
            self._last_q = None
            return self._zero(State.HOLDING, Reason.NON_FINITE,
                              f"joint state positions (={q.tolist()}) are not finite; zero "
                              f"effort", q=q, dq=dq)
        self._last_q = q
        went_back = self._last_stamp is not None and stamp < self._last_stamp
        if went_back:
            # A reset simulation or a restarted driver: the reference's time base
            # no longer holds, so hold where the arm is now.
            back = self._last_stamp - float(stamp)
            self._disarm()
        self._last_stamp = float(stamp)
        if not _all_finite(dq):
            self._disarm()
            # q is finite and mapped, so it can be trusted for g(q).
            effort = hold_effort(robot, q, hold_gravity=self.config.hold_gravity, data=self._data)
            action = "holding against gravity" if self.config.hold_gravity else "zero effort"
            return self._out(np.clip(effort, -self._limits, self._limits), State.HOLDING,
                             Reason.NON_FINITE,
                             f"joint state velocities (={dq.tolist()}) are not finite; {action}",
                             q=q, dq=dq)
        if not self._checked:
            check = check_gains(robot, q, self.law, self._kp, self._kd, self.config.dt,
                                delay_steps=self.config.check_delay_steps)
            if not check.ok:
                self._set_fault(Reason.UNSTABLE_GAINS,
                                f"configuration {self._configuration_id}: {check.message}; "
                                f"torque stays off for this model")
                return self._zero(State.FAULT, Reason.UNSTABLE_GAINS, self._fault, q=q, dq=dq)
            self._checked = True
        if self._hold is None:
            self._hold = q.copy()
            self._reference = None
            if went_back:
                self._set(State.HOLDING, Reason.TIME_JUMP,
                          f"joint state time went back by {back:.6g} s; holding at the measured "
                          f"position {np.round(q, 6).tolist()}")
            else:
                self._set(State.HOLDING, Reason.HOLDING,
                          f"holding at the measured position {np.round(q, 6).tolist()}")
        t = 0.0
        if self._reference is not None:
            t = float(stamp) - self._ref_start
            q_r, dq_r, ddq_r = self._reference.sample(t)
            if t >= self._reference.duration:
                self._set(State.TRACKING, Reason.FINISHED, "reference finished")
        else:
            q_r, dq_r, ddq_r = self._hold, self._zeros, self._zeros
        error = q_r - q
        effort = self._law(q, dq, error, dq_r - dq, ddq_r)
        if not _all_finite(effort):
            self._disarm()
            return self._zero(State.HOLDING, Reason.BAD_EFFORT,
                              f"{self.law.value} gave a non-finite effort {effort.tolist()}; "
                              f"zero effort", q=q, dq=dq)
        effort.clip(self._neg_limits, self._limits, out=effort)
        return ControlOutput(effort, self._state, self._message, q_r, dq_r, error, t, q, dq,
                             self._reason)

    def _law(self, q: np.ndarray, dq: np.ndarray, error: np.ndarray, derror: np.ndarray,
             ddq_r: np.ndarray) -> np.ndarray:
        """The effort of the control law on arrays :meth:`update` has validated.

        The expressions of :func:`modrobot_ros.control.computed_torque` and
        :func:`~modrobot_ros.control.pd_gravity` (Sec. III-C), with
        ``error = q_r - q`` and ``derror = dq_r - dq``, evaluated in the same
        order, so the efforts are the same to the last bit (``bench/control_step.py``
        checks it). They call Pinocchio directly: through :class:`RobotModel`
        each call would check the shape and finiteness of every argument again,
        three ``np.all(np.isfinite())`` of about 1.8 µs each ("finiteness
        check" there), more than the whole bare law costs (about 3.5 µs).

        :return: a new array, the unclipped effort in the model's joint order.
        """
        robot = self._robot
        if self.law is ControlLaw.COMPUTED_TORQUE:
            # NE_mod(q, dq, v) = M v + C dq + g + FJ dq (RobotModel.inverse_dynamics).
            v = ddq_r + self._kp * error + self._kd * derror
            return pin.rnea(robot.pin_model, self._data, q, dq, v) + robot.friction * dq
        return self._kp * error + self._kd * derror + pin.computeGeneralizedGravity(
            robot.pin_model, self._data, q)

    def stale_output(self, now: float) -> ControlOutput:
        """The output when the latest joint state is older than the timeout, or there is none.

        Zero effort (a stale q cannot be trusted, so not even g(q)), of the
        model's size; the reference is dropped and the next valid joint state
        holds at the measured q.

        :param now: the controller's monotonic clock, s.
        """
        age = "no joint state received yet" if self._received is None else \
            f"joint states stale for {(now - self._received) * 1e3:.0f} ms"
        if self._robot is None:
            return self._no_model_output(size=len(self._last_names))
        self._disarm()
        if not self._bus_matches():
            return self._zero(State.IDLE, Reason.BUS_MISMATCH, f"{self._bus_message()}; {age}")
        if self._fault:
            return self._zero(State.FAULT, self._fault_reason, self._fault)
        reason = Reason.NO_STATE if self._received is None else Reason.STALE
        return self._zero(State.HOLDING, reason, f"{age}; zero effort")

    def is_stale(self, now: float, received: float | None) -> bool:
        """Is a joint state received at ``received`` (None: none) stale at ``now``?

        :param now: the monotonic clock, s. :param received: receive time, s.
        """
        return received is None or (now - received) * 1e3 > self.config.state_timeout_ms

    # --- helpers -----------------------------------------------------------
    def _no_model_output(self, *, size: int) -> ControlOutput:
        # Zero of the joint state's size: the best guess of what the drives take.
        if self._reason is Reason.BAD_MODEL:
            return self._zero(State.IDLE, Reason.BAD_MODEL, self._message, size=size)
        return self._zero(State.IDLE, Reason.NO_MODEL, "no model received yet", size=size)

    def _set_fault(self, reason: Reason, message: str) -> None:
        self._fault, self._fault_reason = message, reason
        self._set(State.FAULT, reason, message)

    def _set(self, state: State, reason: Reason, message: str) -> None:
        self._state, self._reason, self._message = state, reason, message

    def _zero(self, state: State, reason: Reason, message: str, *, size: int | None = None,
              q: np.ndarray = _EMPTY, dq: np.ndarray = _EMPTY) -> ControlOutput:
        self._set(state, reason, message)
        n = self._robot.nq if size is None else size
        return ControlOutput(np.zeros(n), state, message, _EMPTY, _EMPTY, _EMPTY, 0.0, q, dq,
                             reason)

    def _out(self, effort: np.ndarray, state: State, reason: Reason, message: str, *,
             q: np.ndarray, dq: np.ndarray) -> ControlOutput:
        self._set(state, reason, message)
        return ControlOutput(effort, state, message, _EMPTY, _EMPTY, _EMPTY, 0.0, q, dq, reason)

    def _disarm(self) -> None:
        self._hold = None
        self._reference = None

    def _bus_matches(self) -> bool:
        if self._bus_complete is None:
            return True  # no discovery: trust the model (see the module docstring)
        return self._bus_complete and self._bus_id == self._configuration_id

    def _bus_message(self) -> str:
        if not self._bus_complete:
            return (f"bus not complete; waiting for a matching model (model is configuration "
                    f"{self._configuration_id}); zero effort")
        return (f"bus reports configuration {self._bus_id}, the model is "
                f"{self._configuration_id}; waiting for a matching model; zero effort")

    def _permutation(self, names: tuple[str, ...]) -> np.ndarray | None:
        """Indices taking ``names`` order to the model's order, or None if the sets differ."""
        if names == self._perm_key:
            return self._perm
        model_names = self._robot.joint_names
        index = {name: k for k, name in enumerate(names)}
        perm = None
        if len(index) == len(names) == len(model_names) and set(index) == set(model_names):
            perm = np.array([index[name] for name in model_names], dtype=np.intp)
        self._perm_key, self._perm = names, perm
        return perm

    def _can_accept(self) -> tuple[bool, str]:
        if self._robot is None:
            return False, "no model: cannot accept a reference"
        if self._fault:
            return False, f"controller is in FAULT: {self._fault}"
        if not self._bus_matches():
            return False, self._bus_message()
        if self._hold is None or self._last_stamp is None:
            return False, (f"no valid joint state since the last change ({self._message}): "
                           f"cannot accept a reference")
        return True, ""

    def _reference_position(self) -> np.ndarray:
        """Where a new reference starts: the reference being tracked, else the hold position."""
        if self._reference is not None:
            return self._reference.sample(self._last_stamp - self._ref_start)[0]
        if self._hold is not None:
            return self._hold.copy()
        return self._last_q.copy()

    def _start_reference(self, reference: PiecewiseQuintic, start: float) -> None:
        self._reference = reference
        self._ref_start = float(start)
        self._set(State.TRACKING, Reason.TRACKING, "")

    def _outside_limits(self, positions: np.ndarray) -> str:
        """A message naming the first joint outside its position limits, or ''."""
        for j, (value, info) in enumerate(zip(positions, self._robot.dh.joints)):
            if not info.position_min <= value <= info.position_max:
                return (f"{info.name} position {value:g} is outside its limits "
                        f"[{info.position_min:g}, {info.position_max:g}]")
        return ""
