"""The interface of every OCP formulation (:class:`OcpDefinition`); the stage reference layout.

An OCP definition says what the solver optimizes: the state (its size and its conversion from
the measured Newton-Euler state), the continuous dynamics discretized with RK4, the
least-squares residual whose Gauss-Newton Hessian the solver builds, the path constraint on the
unit norm, and the bounds. Stage reference: 17 numbers per shooting node (world ENU, body FLU,
SI): ``p (3), v (3), r (4), ω (3), f (1), τ (3)``, the output of differential flatness.
"""

import numpy as np

from dq_nmpc_ros.algebra.backend import ops_for
from dq_nmpc_ros.algebra.quaternion import quat_norm_squared, quat_normalize
from dq_nmpc_ros.vehicles.dynamics import INPUT_SIZE, rk4_step

REFERENCE_SIZE = 17


def split_reference(ref):
    """Split a stage reference (17,) into ``(p, v, r, ω, f, τ)`` (symbolic or numeric)."""
    return ref[0:3], ref[3:6], ref[6:10], ref[10:13], ref[13], ref[14:17]


class OcpDefinition:
    """Base of the formulations: subclasses set sizes and the residual."""

    name = ''
    nx = 0
    #: Slice of the state holding the body rates (rad/s), for rate bounds.
    body_rates_slice = slice(0, 0)
    #: Slice of the state holding the quaternion that must stay unit.
    unit_quaternion_slice = slice(0, 0)
    #: Slice of the state holding the world position (m), or None when the position is a
    #: function of the state (:meth:`position`); the arena then takes general rows, not boxes.
    position_slice = None

    def __init__(self, config, vehicle, arena=None):
        self.config = config
        self.vehicle = vehicle
        #: The :class:`~dq_nmpc_ros.mission.arena.Arena` whose walls and ceiling (less the
        #: margin) bound the predicted positions of nodes 1..N, softly; None: no arena.
        self.arena = arena
        self.nu = INPUT_SIZE
        self.inertia = vehicle.inertia_matrix
        self.step_s = config.step_s

    # --- model -----------------------------------------------------------------
    def continuous_dynamics(self, x, u, disturbance=None):
        """Time derivative of the state, (nx,), (4,) -> (nx,).

        ``disturbance`` (10,): the estimate the prediction includes (see
        :func:`~dq_nmpc_ros.vehicles.dynamics.disturbance_loads`); None: none.
        """
        raise NotImplementedError

    def discrete_dynamics(self, x, u, disturbance=None):
        """RK4 over one shooting interval (eq. 9), (nx,), (4,) -> (nx,); disturbance held.

        With ``config.manifold_projection == 'normalize'`` the result is projected back
        onto the manifold (:meth:`project`): RK4 does not keep a quaternion unit, and a
        QP step moves the nodes off it to first order; projecting here makes every
        predicted node unit by construction (the gap to a non-unit node closes it).
        """
        x_next = rk4_step(lambda x_, u_: self.continuous_dynamics(x_, u_, disturbance), x, u,
                          self.step_s, self.config.integrator_substeps)
        return self.project(x_next) if self.config.manifold_projection == 'normalize' else x_next

    def project(self, x):
        """The state with its quaternion normalized (nx,) -> (nx,), numeric or symbolic."""
        ops = ops_for(x)
        s = self.unit_quaternion_slice
        return ops.concat([x[0:s.start], quat_normalize(x[s]), x[s.stop:]])

    def from_ne_state(self, x_ne):
        """Measured Newton-Euler state (13,) -> this OCP's state (nx,)."""
        raise NotImplementedError

    def to_ne_state(self, x):
        """This OCP's state (nx,) -> Newton-Euler state (13,)."""
        raise NotImplementedError

    # --- cost --------------------------------------------------------------------
    def stage_error(self, x, u, ref):
        """Unweighted stage error (ny,), whose weighted square is the stage cost."""
        raise NotImplementedError

    def terminal_error(self, x, ref):
        """Unweighted terminal error (ny_N,)."""
        raise NotImplementedError

    def stage_weights(self):
        """Diagonal stage weights (ny,) from the config (the residual uses their roots)."""
        raise NotImplementedError

    def terminal_weights(self):
        """Diagonal terminal weights (ny_N,)."""
        raise NotImplementedError

    def unit_norm_residual(self, x):
        """``|r|² - 1`` of the state's quaternion (the primary part for DQ)."""
        return quat_norm_squared(x[self.unit_quaternion_slice])

    def input_error(self, u, ref):
        """``u_d - u`` (4,): thrust (N) then torque (N·m)."""
        _, _, _, _, thrust, torque = split_reference(ref)
        return ops_for(u, ref).concat([thrust, torque]) - u

    # --- bounds --------------------------------------------------------------------
    def input_bounds(self):
        """Lower and upper input bounds (4,), (4,): thrust N, torque N·m."""
        v = self.vehicle
        torque = np.asarray(v.torque_max_n_m)
        return (np.concatenate([[v.thrust_min_n], -torque]),
                np.concatenate([[v.thrust_max_n], torque]))

    def state_bounds(self):
        """Lower and upper state bounds (nx,), ±inf where unbounded."""
        lower = np.full(self.nx, -np.inf)
        upper = np.full(self.nx, np.inf)
        if self.config.bound_body_rates:
            rates = np.asarray(self.vehicle.body_rate_max_rad_s)
            lower[self.body_rates_slice] = -rates
            upper[self.body_rates_slice] = rates
        return lower, upper

    def position(self, x):
        """World position (3,) m, ENU, of the state (nx,), numeric or symbolic."""
        raise NotImplementedError

    def arena_bounds(self):
        """``(axes, low, high)``: the arena's constrained axes (int array) and their bounds (m).

        From :meth:`~dq_nmpc_ros.mission.arena.Arena.constraint_bounds`, ``arena_backoff_m``
        inside them: an axis with a finite bound on either side is constrained (an infinite
        side, the floor, stays ±inf). Empty arrays without an arena.
        """
        if self.arena is None:
            return np.zeros(0, dtype=int), np.zeros(0), np.zeros(0)
        backoff = float(self.config.arena_backoff_m)
        low, high = (np.asarray(b, dtype=float) for b in self.arena.constraint_bounds())
        low, high = low + backoff, high - backoff
        axes = np.flatnonzero(np.isfinite(low) | np.isfinite(high))
        return axes, low[axes], high[axes]

    def hover_input(self):
        """Input that balances gravity with zero torque (4,)."""
        return np.array([self.vehicle.hover_thrust_n, 0.0, 0.0, 0.0])

    def align_sign(self, x, x_reference):
        """Return ``x`` with its quaternion's sign flipped if it points away from the reference's.

        ``q`` and ``-q`` are the same attitude; numeric arrays (nx,).
        """
        q = x[self.unit_quaternion_slice]
        q_ref = x_reference[self.unit_quaternion_slice]
        if float(np.dot(q, q_ref)) < 0.0:
            x = x.copy()
            x[self.sign_slice] = -x[self.sign_slice]
        return x

    #: Part of the state whose sign flips together (the whole dual quaternion for DQ).
    sign_slice = slice(0, 0)

    # --- the residual the OCP minimizes ------------------------------------------------
    #: Whether the residual's pose error takes its branch from the reference's sign.
    branched_pose_error = False

    def stage_residual(self, x, u, ref):
        """The stage error the OCP minimizes (:meth:`stage_error`, :attr:`branched_pose_error`)."""
        return self.stage_error(x, u, ref)

    def terminal_residual(self, x, ref):
        """The terminal error the OCP minimizes (see :meth:`stage_residual`)."""
        return self.terminal_error(x, ref)

    def pose_error_signs(self, states, refs, previous, hysteresis):
        """Signs (N+1,) to multiply each node's reference rotation by, or None (no branch).

        ``states`` (N+1, >= 4) the iterate's states, or just their first four entries (the
        rotation; numpy arrays), ``refs`` (17, N+1) an array, ``previous`` (N+1,) the
        signs of the last solve (shifted with the iterate) or None, ``hysteresis`` the
        margin on the error quaternion's scalar part before a node changes branch. This
        formulation's error is smooth: None.
        """
        return None
