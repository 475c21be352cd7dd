"""Baseline NMPC of Sun, Romero, Foehn, Kaufmann and Scaramuzza (T-RO 2022).

State (13,): ``(p, v, r, ω)``; input ``(f, τ)``, the same as DQ-NMPC so that
the comparison isolates the formulation. Stage residual: ``p - p_d``,
``v - v_d``, ``e_q`` = vector part of ``r_d* ⊗ r`` taken the short way,
``ω - ω_d`` and ``u_d - u``.
"""

import numpy as np

from dq_nmpc_ros.algebra.backend import ops_for
from dq_nmpc_ros.algebra.quaternion import (
    quat_conjugate, quat_multiply, short_way_sign, vector_part,
)
from dq_nmpc_ros.controllers.ocp_definition import OcpDefinition, split_reference
from dq_nmpc_ros.vehicles.dynamics import disturbance_loads, newton_euler_dynamics


def attitude_error(r_desired, r):
    """Short-way vector part of ``r_d* ⊗ r`` (3,); ``sin(θ/2) n`` for an error θ about n."""
    error = quat_multiply(quat_conjugate(r_desired), r)
    return short_way_sign(error[0]) * vector_part(error)


class BaselineOcp(OcpDefinition):
    """The baseline NMPC optimal control problem."""

    name = 'baseline'
    nx = 13
    body_rates_slice = slice(10, 13)
    unit_quaternion_slice = slice(6, 10)
    sign_slice = slice(6, 10)
    position_slice = slice(0, 3)

    def continuous_dynamics(self, x, u, disturbance=None):
        """Eqs. 1-2 with the optional disturbance (6,) (force world N, torque body N·m)."""
        v = self.vehicle
        return newton_euler_dynamics(x, u, v.mass_kg, self.inertia, v.gravity_m_s2,
                                     **disturbance_loads(disturbance))

    def from_ne_state(self, x_ne):
        """The measured state is already (p, v, r, ω)."""
        return x_ne

    def to_ne_state(self, x):
        """Identity."""
        return x

    def position(self, x):
        """``p`` (3,) m: the state's first three entries."""
        return x[self.position_slice]

    def _state_error(self, x, ref):
        position, velocity, rotation, rates, _, _ = split_reference(ref)
        return ops_for(x).concat([x[0:3] - position, x[3:6] - velocity,
                                  attitude_error(rotation, x[6:10]), x[10:13] - rates])

    def stage_error(self, x, u, ref):
        """(p - p_d, v - v_d, e_q, ω - ω_d, u_d - u), (16,)."""
        return ops_for(x).concat([self._state_error(x, ref), self.input_error(u, ref)])

    def terminal_error(self, x, ref):
        """(p - p_d, v - v_d, e_q, ω - ω_d), (12,)."""
        return self._state_error(x, ref)

    def stage_weights(self):
        """(position, velocity, attitude, rates, input)."""
        w = self.config.baseline
        return np.concatenate([w.position, w.velocity, w.attitude, w.rates, w.input])

    def terminal_weights(self):
        """Terminal (position, velocity, attitude, rates)."""
        w = self.config.baseline
        return np.concatenate([w.terminal_position, w.terminal_velocity, w.terminal_attitude,
                               w.terminal_rates])
