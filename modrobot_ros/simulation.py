"""The simulated arm: the true plant behind the simulated module bus.

Equation (1) of Giusti & Althoff 2015, M(q) ddq + C dq + FJ dq + g(q) = u,
integrated with Pinocchio's ABA (forward dynamics) and classic RK4 over
sub-steps of ``substep`` seconds, with the effort held constant over one
control period (zero-order hold, as a real drive does).

Stiffness. Viscous friction on light links makes the arm stiff: with
FJ = 3 N·m·s/rad and the smallest effective inertia of [b-a-b-a-c] (about
1.4e-3 kg·m²) the fastest mode is λ ≈ -FJ/m ≈ -2.2e3 1/s. RK4 is stable for
|λ| h < 2.78 and accurate to ~1e-6 per step for |λ| h ≈ 0.2, hence the
default sub-step of 100 µs (10 sub-steps per 1 ms control period); the notes
suggest 25 µs, which the ``substep`` argument allows.

Noise (Sec. IV): Gaussian measurement noise ``sigma_q`` on q and ``sigma_dq``
on dq (rad, m, rad/s, m/s) and an input disturbance ``sigma_u`` (N·m, N)
drawn once per :meth:`SimulatedArm.step` and held, like the command.

The simulation has no joint end stops: limits are the controller's business.
"""

from __future__ import annotations

import numpy as np

from modrobot_ros.errors import ModelError
from modrobot_ros.model import RobotModel

#: Default integration sub-step, s (see the module docstring).
DEFAULT_SUBSTEP = 100e-6


class SimulatedArm:
    """A simulated modular arm.

    :param robot: the true robot (its Pinocchio model is the plant).
    :param q0: initial positions, default zero; the arm starts at rest.
    :param substep: RK4 sub-step, s.
    :param sigma_q: std of the measurement noise on q.
    :param sigma_dq: std of the measurement noise on dq.
    :param sigma_u: std of the input disturbance.
    :param seed: seed of the noise generator (reproducible runs).
    """

    def __init__(self, robot: RobotModel, *, q0: np.ndarray | None = None,
                 substep: float = DEFAULT_SUBSTEP, sigma_q: float = 0.0, sigma_dq: float = 0.0,
                 sigma_u: float = 0.0, seed: int | None = None) -> None:
        if not (np.isfinite(substep) and substep > 0):
            raise ModelError(f"substep (={substep}) must be > 0 s")
        for name, value in (("sigma_q", sigma_q), ("sigma_dq", sigma_dq), ("sigma_u", sigma_u)):
            if not (np.isfinite(value) and value >= 0):
                raise ModelError(f"{name} (={value}) must be finite and >= 0")
        self.robot = robot
        self.substep = float(substep)
        self.sigma_q, self.sigma_dq, self.sigma_u = float(sigma_q), float(sigma_dq), float(sigma_u)
        self._rng = np.random.default_rng(seed)
        self._data = robot.create_data()
        self.time = 0.0
        self.q = np.zeros(robot.nq)
        self.dq = np.zeros(robot.nq)
        self.tau_applied = np.zeros(robot.nq)
        self.reset(q0)

    def reset(self, q0: np.ndarray | None = None) -> None:
        """Put the arm at rest at ``q0`` (default zero) and the clock at 0."""
        self.q = np.zeros(self.robot.nq) if q0 is None else self.robot.dh.check_q(q0, "q0").copy()
        self.dq = np.zeros(self.robot.nq)
        self.tau_applied = np.zeros(self.robot.nq)
        self.time = 0.0

    def _ddq(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
        return self.robot.forward_dynamics(q, dq, tau, data=self._data)

    def step(self, tau: np.ndarray, dt: float) -> None:
        """Apply ``tau`` (plus the input disturbance), held for ``dt`` seconds.

        :raises ModelError: if ``tau`` has the wrong size or is not finite;
            the state is then unchanged.
        """
        tau = self.robot.dh.check_q(tau, "tau")
        if not (np.isfinite(dt) and dt > 0):
            raise ModelError(f"dt (={dt}) must be finite and > 0 s")
        if self.sigma_u > 0.0:
            tau = tau + self._rng.normal(0.0, self.sigma_u, self.robot.nq)
        count = max(1, int(round(dt / self.substep)))
        h = dt / count
        q, dq = self.q, self.dq
        try:
            for _ in range(count):
                k1q, k1v = dq, self._ddq(q, dq, tau)
                k2q, k2v = dq + 0.5 * h * k1v, self._ddq(q + 0.5 * h * k1q, dq + 0.5 * h * k1v,
                                                        tau)
                k3q, k3v = dq + 0.5 * h * k2v, self._ddq(q + 0.5 * h * k2q, dq + 0.5 * h * k2v,
                                                        tau)
                k4q, k4v = dq + h * k3v, self._ddq(q + h * k3q, dq + h * k3v, tau)
                q = q + (h / 6.0) * (k1q + 2 * k2q + 2 * k3q + k4q)
                dq = dq + (h / 6.0) * (k1v + 2 * k2v + 2 * k3v + k4v)
            diverged = not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq)))
        except ModelError:  # a non-finite intermediate state inside RK4
            diverged = True
        if diverged:
            raise ModelError(f"the simulation diverged at t = {self.time:.4f} s (effort "
                             f"{tau.tolist()}); state left as before the step")
        self.q, self.dq, self.tau_applied = q, dq, tau
        self.time += dt

    def measure(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured ``(q, dq)``: the true state plus measurement noise."""
        q, dq = self.q.copy(), self.dq.copy()
        if self.sigma_q > 0.0:
            q += self._rng.normal(0.0, self.sigma_q, self.robot.nq)
        if self.sigma_dq > 0.0:
            dq += self._rng.normal(0.0, self.sigma_dq, self.robot.nq)
        return q, dq
