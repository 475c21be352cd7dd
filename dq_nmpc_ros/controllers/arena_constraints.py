"""The arena's soft position constraints in both OCPs: where they sit, what they cost, KKT.

With an arena (``make_ocp(..., arena=Arena)``), the predicted world position ``p_k`` of each
node k = 1..N (node 0 is the measured state) is bounded by ``Arena.constraint_bounds()`` on each
axis with a finite side (an infinite side, the floor, gets no bound: ``-qp_inf`` stands for it,
as for the QP's other unbounded sides).
The bounds are soft: HPIPM's slacks ``s >= 0`` (``low - s <= p_k <= high + s``) cost
``l1 s + l2 s² / 2`` (``ControllerConfig.arena_slack_l1``, ``arena_slack_l2``).

- Baseline: ``p`` is part of the state, so the arena is a box on ``p_k`` (QP variable bounds).
- DQ-NMPC: ``p = 2 D ⊗ P*`` (``algebra.dual_quaternion.dq_translation``), so the arena is a
  general row per axis, ``C_k Δx_k`` in ``[low - p_k, high - p_k]`` with ``C_k = ∂p/∂x``,
  linearized at every iteration, after the node's unit-norm row (if any).

The NLP is the soft one. Its cost (the linearization's ``cost``, a line search's ``f``) adds the
penalty of the slacks the iterate needs, ``max(low - p, 0)`` and ``max(p - high, 0)``; a soft
side is never a constraint violation. Its KKT residuals take each side as the constraint with
its slack plus ``s >= 0``, the slack eliminated (:meth:`ArenaConstraints.kkt_terms`).
The bounds and weights enter the compiled functions as the input ``arena`` (4, axes): rows
low, high (m), l1, l2; :meth:`ArenaConstraints.input_matrix` fills it.
"""

import casadi as ca
import numpy as np


class ArenaConstraints:
    """The arena's constraints of one :class:`~.linearization.Linearization` (shapes there).

    ``ocp``: the OCP definition with its ``arena`` (not None); ``N``, ``nx``, ``nu``: sizes.
    The linearization sets :attr:`rows` once it has placed the general rows.
    """

    def __init__(self, ocp, N, nx, nu):
        self.ocp = ocp
        self.N, self.nx, self.nu, self.nz = N, nx, nu, nx + nu
        self.axes, self.low, self.high = ocp.arena_bounds()
        self.count = len(self.axes)  # constrained axes
        #: True: boxes on the position states (baseline); False: general rows (DQ-NMPC).
        self.boxes = ocp.position_slice is not None
        #: General rows per node (0 with boxes).
        self.rows_per_node = 0 if self.boxes else self.count
        #: DQ-NMPC: the rows' indices in A, nodes 1..N, node-major (empty with boxes).
        self.rows = np.zeros(0, dtype=int)
        #: DQ-NMPC: (position, Jacobian, curvature) of one node (:meth:`position_functions`).
        self.functions = None if self.boxes else self.position_functions()

    # --- where the soft sides are ---------------------------------------------------------
    def state_entries(self):
        """Baseline: indices (nx,) in the state of the boxed position axes; else empty."""
        if not self.boxes:
            return np.zeros(0, dtype=int)
        return self.ocp.position_slice.start + self.axes

    def soft_entries(self):
        """Indices in ``w`` of the boxed positions, nodes 1..N, node-major (empty for DQ)."""
        return np.concatenate([k * self.nz + self.state_entries()
                               for k in range(1, self.N + 1)]).astype(int)

    def input_matrix(self, config):
        """The ``arena`` input (4, axes): low, high (m), l1, l2 (``config``'s slack weights).

        An infinite side is given as ``∓config.qp_inf``, the binding's stand-in for no bound
        (it clips the boxes' bounds there, and refuses non-finite row bounds).
        """
        cap = config.qp_inf
        return np.vstack([np.clip(self.low, -cap, cap), np.clip(self.high, -cap, cap),
                          np.full(self.count, config.arena_slack_l1),
                          np.full(self.count, config.arena_slack_l2)])

    # --- symbolic pieces (MX) ---------------------------------------------------------------
    def state_bounds(self, lbs, ubs, arena):
        """Baseline: the state bounds (nx,) with the position axes' from ``arena`` (MX)."""
        column = {int(i): j for j, i in enumerate(self.state_entries())}
        lower = [arena[0, column[i]] if i in column else lbs[i] for i in range(self.nx)]
        upper = [arena[1, column[i]] if i in column else ubs[i] for i in range(self.nx)]
        return ca.vertcat(*lower), ca.vertcat(*upper)

    def position_functions(self):
        """DQ-NMPC: (positions, Jacobians, curvature) SX functions of one node.

        ``position(x)`` (axes,) m; ``jacobian(x)`` (axes, nx); ``curvature(x, lam)`` the
        Hessian of ``lamᵀ p(x)`` (nx, nx, dense), the rows' part of the Lagrangian's.
        """
        x = ca.SX.sym('x', self.nx)
        lam = ca.SX.sym('lam', self.count)
        p = self.ocp.position(x)[self.axes.tolist()]
        return (ca.Function('arena_position', [x], [p]),
                ca.Function('arena_jacobian', [x], [ca.jacobian(p, x)]),
                ca.Function('arena_curvature', [x, lam],
                            [ca.densify(ca.hessian(ca.dot(lam, p), x)[0])]))

    def positions(self, nodes):
        """DQ-NMPC: positions (axes, N) of ``nodes`` (nx, N), the states of nodes 1..N (MX)."""
        return self.functions[0].map(self.N)(nodes)

    def jacobians(self, nodes):
        """DQ-NMPC: the rows' Jacobians (axes, N nx) at ``nodes`` (nx, N) (MX)."""
        return self.functions[1].map(self.N)(nodes)

    def curvature(self, nodes, lam_a):
        """DQ-NMPC: the rows' part ``Σ λᵀ∇²p`` of the Lagrangian's Hessian, in H's layout (MX).

        ``nodes`` (nx, N): nodes 1..N; ``lam_a``: every row's multiplier (the arena's at
        :attr:`rows`). Zero on stage 0 and on the inputs.
        """
        N, nx, nu, nz = self.N, self.nx, self.nu, self.nz
        lam = ca.reshape(lam_a[self.rows.tolist()], self.count, N)
        hessians = self.functions[2].map(N)(nodes, lam)
        stages = [ca.diagcat(hessians[:, (k - 1) * nx:k * nx], ca.MX(nu, nu))
                  for k in range(1, N)]
        return ca.diagcat(ca.MX(nz, nz), *stages, hessians[:, (N - 1) * nx:])

    def margins(self, lba, uba, lower_w, upper_w):
        """(low - p, high - p) of the soft sides (N axes,), node-major (MX).

        From the rows' bounds (DQ-NMPC) or the boxes' (baseline).
        """
        if self.boxes:
            entries = self.soft_entries().tolist()
            return lower_w[entries], upper_w[entries]
        return lba[self.rows.tolist()], uba[self.rows.tolist()]

    def multipliers(self, lam_a, lam_x):
        """The soft sides' multipliers (N axes,), node-major, CasADi's sign (MX)."""
        if self.boxes:
            return lam_x[self.soft_entries().tolist()]
        return lam_a[self.rows.tolist()]

    def weights(self, arena):
        """(l1, l2) columns (N axes,), node-major, from the ``arena`` input (MX)."""
        return ca.repmat(arena[2, :].T, self.N, 1), ca.repmat(arena[3, :].T, self.N, 1)

    def penalty(self, lower_margin, upper_margin, arena):
        """The slacks' cost at the point: ``Σ l1 s + l2 s² / 2`` over both sides (MX scalar).

        ``lower_margin`` = low - p, ``upper_margin`` = high - p (N axes,), node-major.
        """
        l1, l2 = self.weights(arena)
        below, above = ca.fmax(lower_margin, 0), ca.fmax(-upper_margin, 0)
        return ca.dot(l1, below + above) + 0.5 * ca.dot(l2, below * below + above * above)

    def kkt_terms(self, lower_margin, upper_margin, lam, arena, cap):
        """(stationarity, complementarity) residuals of the soft sides (MX scalars).

        Per side, with the slack ``s = max(violation, 0)`` the point needs and the side's
        multiplier ``λ >= 0`` (CasADi's sign: ``lam > 0`` is the upper side): the slack's
        stationarity ``l1 + l2 s - λ = μ >= 0`` gives ``max(λ - l1 - l2 s, 0)`` (stationarity);
        ``λ · margin`` (the margin capped at ``cap``, as for the hard bounds) and ``μ s``
        (complementarity). ``lam`` (N axes,) node-major, as the margins.
        """
        l1, l2 = self.weights(arena)
        residuals_s, residuals_c = [], []
        for margin, multiplier in ((upper_margin, ca.fmax(lam, 0)),
                                   (-lower_margin, ca.fmax(-lam, 0))):
            slack = ca.fmax(-margin, 0)
            slope = l1 + l2 * slack
            residuals_s.append(ca.mmax(ca.fmax(multiplier - slope, 0)))
            residuals_c.append(ca.mmax(multiplier * ca.fmin(margin, cap)))
            residuals_c.append(ca.mmax(ca.fabs(slope - multiplier) * slack))
        return ca.mmax(ca.vertcat(*residuals_s)), ca.mmax(ca.vertcat(*residuals_c))

    # --- numeric (line search) --------------------------------------------------------------
    def violation_slope(self, lower_margin, upper_margin, change, l1, l2):
        """Directional derivative of the penalty along a step (float).

        ``change`` (N axes,): the step's linearized change of the positions; the sides violated
        at the point count (``l1 + l2 s`` per unit of change away from the bound).
        """
        below, above = np.maximum(lower_margin, 0.0), np.maximum(-upper_margin, 0.0)
        return float(np.sum(np.where(above > 0.0, (l1 + l2 * above) * change, 0.0))
                     - np.sum(np.where(below > 0.0, (l1 + l2 * below) * change, 0.0)))
