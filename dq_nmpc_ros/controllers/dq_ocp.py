"""DQ-NMPC (paper, section III): pose error in the Lie algebra of unit dual quaternions.

State (14,): unit dual quaternion q̂ (8) and dual twist (ω, v_b) (6); input
``(f, τ)``. Stage residual, weighted by the roots of the diagonal weights:
``Ln(q̂_d* ⊠ q̂)`` (6, short way), ``ω̂_d - ω̂`` (6), ``û_d - û`` (4).

The twist error (the paper's ``ω̂_e = ω̂_d - ω̂``, eq. "error_twist") subtracts two
body-frame twists; the paper leaves implicit that ω̂_d lives in the *desired* body
frame and ω̂ in the current one, which differ by the attitude error ``r_e = r_d* ⊗ r``.
Here ω̂_d is first expressed in the current body frame, ``r* ⊗ r_d ⊗ ω̂_d ⊗ r_d* ⊗ r``
(both parts rotated, no translation coupling), so that the error is a difference of
vectors in one frame: ``(r* (r_d ω_d r_d*) r - ω, r* v_d r - v_b)`` with ``v_d`` the
reference's world velocity. With the isotropic twist weights this is the world-frame
velocity error (as in the authors' acados code) and the world-frame rate error. At
zero pose error both forms coincide, so the tuning rule (the same quadratic
approximation as the baseline's) is unchanged; regulation (ω̂_d = 0) is unaffected.

The short-way log jumps where the error rotation crosses π: ``½φ`` goes from ``+½π n`` to
``-½π n``, so the cost has a ridge there, and a Gauss-Newton model built on one side knows
nothing of the other. With ``pose_error_branch: hysteresis`` the residual the OCP minimizes
(:meth:`DqOcp.stage_residual`) is the log of ``q̂_d* ⊠ q̂`` as it comes, without the
short-way pick. Its branch is the sign of the reference's rotation, set per node from the
iterate before each SQP iteration (:meth:`DqOcp.pose_error_signs`,
``SqpSolver.oriented_references``) with hysteresis, as in hybrid attitude control (Mayhew,
Sanfelice and Teel, IEEE TAC 2011): a node keeps its branch through π until the other one
is shorter by the margin, and its residual stays continuous. Measured no better than the
short way on fresh poses, so it is not the default (controllers/config.py). The
baseline's ``sin(θ/2) n`` error needs none of this: its cost ``sin²(θ/2)`` is smooth at π,
and so are its Gauss-Newton terms.
"""

import numpy as np

from dq_nmpc_ros.algebra.backend import ops_for
from dq_nmpc_ros.algebra.dual_quaternion import (
    dq_error, dq_from_pose, dq_log, dq_normalize, dq_translation,
)
from dq_nmpc_ros.algebra.quaternion import rotate, rotate_inverse
from dq_nmpc_ros.controllers.ocp_definition import OcpDefinition, split_reference
from dq_nmpc_ros.vehicles.dynamics import (
    disturbance_loads, dq_dynamics, dq_to_ne_state, ne_to_dq_state,
)


class DqOcp(OcpDefinition):
    """The DQ-NMPC optimal control problem."""

    name = 'dq'
    nx = 14
    body_rates_slice = slice(8, 11)
    unit_quaternion_slice = slice(0, 4)
    sign_slice = slice(0, 8)

    def continuous_dynamics(self, x, u, disturbance=None):
        """Eq. 7, (14,), (4,) -> (14,); the disturbance (6,) as a dual force and torque."""
        v = self.vehicle
        return dq_dynamics(x, u, v.mass_kg, self.inertia, v.gravity_m_s2,
                           **disturbance_loads(disturbance))

    def project(self, x):
        """The state with q̂ made a unit dual quaternion (:func:`dq_normalize`), (14,)."""
        return ops_for(x).concat([dq_normalize(x[0:8]), x[8:14]])

    def from_ne_state(self, x_ne):
        """(p, v, r, ω) -> (q̂, ω, v_b)."""
        return ne_to_dq_state(x_ne)

    def to_ne_state(self, x):
        """(q̂, ω, v_b) -> (p, v, r, ω)."""
        return dq_to_ne_state(x)

    def position(self, x):
        """``p = 2 D ⊗ P*`` (3,) m of the state's dual quaternion (bilinear in q̂)."""
        return dq_translation(x[0:8])

    def _pose_and_twist_error(self, x, ref, short_way=True):
        position_d, velocity_d, rotation_d, rates_d, _, _ = split_reference(ref)
        pose_error = dq_log(dq_error(dq_from_pose(position_d, rotation_d), x[0:8]),
                            short_way=short_way)
        r = x[0:4]
        # The desired twist in the current body frame (see the module docstring).
        rates_error = rotate_inverse(r, rotate(rotation_d, rates_d)) - x[8:11]
        velocity_error = rotate_inverse(r, velocity_d) - x[11:14]
        return ops_for(x).concat([pose_error, rates_error, velocity_error])

    def stage_error(self, x, u, ref):
        """(Ln(q̂_d* ⊠ q̂), ω̂_d - ω̂, û_d - û), (16,)."""
        return ops_for(x).concat([self._pose_and_twist_error(x, ref), self.input_error(u, ref)])

    def terminal_error(self, x, ref):
        """(Ln(q̂_d* ⊠ q̂), ω̂_d - ω̂), (12,)."""
        return self._pose_and_twist_error(x, ref)

    @property
    def branched_pose_error(self):
        """True with ``pose_error_branch: hysteresis`` (see the module docstring)."""
        return self.config.pose_error_branch == 'hysteresis'

    def stage_residual(self, x, u, ref):
        """:meth:`stage_error`; with ``hysteresis`` on the branch of ``ref``'s sign."""
        twist_error = self._pose_and_twist_error(x, ref, not self.branched_pose_error)
        return ops_for(x).concat([twist_error, self.input_error(u, ref)])

    def terminal_residual(self, x, ref):
        """:meth:`terminal_error`; with ``hysteresis`` on the branch of ``ref``'s sign."""
        return self._pose_and_twist_error(x, ref, not self.branched_pose_error)

    def pose_error_signs(self, states, refs, previous, hysteresis):
        """Each node's branch: the short way, unless the last solve's branch is kept.

        ``w_k = r_d,k · r_k`` is the scalar part of the node's error quaternion
        ``r_d,k* ⊗ r_k``. A node keeps its previous sign ``s`` while ``s w_k >= -hysteresis``
        (on that branch the error angle is at most ``π + 2 asin(hysteresis)``), else takes
        the short way's, ``sign(w_k)``. Shapes: see the base class. None with
        ``pose_error_branch: short_way`` (the residual picks the short way itself).
        """
        if not self.branched_pose_error:
            return None
        scalar = np.einsum('ij,ji->i', states[:, 0:4], refs[6:10, :])
        if previous is None:
            return np.where(scalar >= 0.0, 1.0, -1.0)
        kept = previous * scalar
        if kept.min() >= -hysteresis:  # the usual case: ``previous`` itself (one reduction)
            return previous
        # A node leaves its branch only when s w_k < -hysteresis <= 0: the short way is -s.
        return np.where(kept >= -hysteresis, previous, -previous)

    def stage_weights(self):
        """(pose (6), twist (6), input (4))."""
        w = self.config.dq
        return np.concatenate([w.pose, w.twist, w.input])

    def terminal_weights(self):
        """(terminal_pose (6), terminal_twist (6))."""
        w = self.config.dq
        return np.concatenate([w.terminal_pose, w.terminal_twist])

    @staticmethod
    def pose_of(position, rotation):
        """Unit dual quaternion of a pose (helper for tests and tools)."""
        return dq_from_pose(position, rotation)
