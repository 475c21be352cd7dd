"""The full SQP's Newton step (``sqp_hessian: exact``): the Lagrangian's Hessian on a ladder.

:class:`NewtonStep` is a mixin of :class:`~.sqp.SqpSolver` (it uses the solver's ``qp``,
``config``, ``w``, the multipliers, ``_step``, ``_hessian_diagonal``, the line search's
``_filter`` and ``_merit_penalty``, and its state ``_newton_pause`` and ``_newton_rung``).
See the module docstring of :mod:`~.sqp` for what the step does.
"""

from dq_nmpc_ros.controllers.linearization import LAGRANGIAN_HESSIAN

#: ``sqp_hessian: exact``: a Newton step cut shorter than this is refused.
EXACT_MIN_STEP = 0.5
#: ``sqp_hessian: exact``: the Levenberg-Marquardt terms tried in turn on the Lagrangian's
#: Hessian (entries ~1e2-1e4) before Gauss-Newton's step is taken, per QP solver. HPIPM's
#: Riccati recursion needs every reduced Hessian positive definite; the direct binding checks
#: that first (qp.NOT_POSITIVE_DEFINITE, about half an interior-point iteration), so a fine
#: ladder is cheap. sqp-iterations, seeds 0-9 (20 poses each), against (0, 1, 4, 16, 64)
#: without the check: DQ-NMPC 199/200 converged (195/200), 44 % fewer HPIPM iterations;
#: the baseline 199/200 (200/200), 15 % fewer. DAQP's Newton QP is convexified already
#: (condensed_qp.convexified_newton_qp); there a ladder measured worse (DQ-NMPC medians
#: 21/21/21.5/19/23 against 20/24.5/18/20/19.5, seeds 0-4), so it and the rest keep (0, 1).
NEWTON_REGULARIZATIONS = {'hpipm': (0.0, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0, 256.0)}
NEWTON_REGULARIZATIONS_OTHERS = (0.0, 1.0)
#: ``sqp_hessian: exact``: after a refused Newton step, this many iterations go straight to
#: Gauss-Newton (far from a solution the refusals come in runs; sqp-iterations: the same
#: convergence, DQ-NMPC's median solve 46 -> 40 ms, the baseline's 16 -> 13 ms).
NEWTON_PAUSE = 1
#: The linearization's outputs that a step writes (the Hessian: its rung, damping or
#: convexification; the rows and gaps: a second-order correction). A refused Newton attempt
#: puts these back before the next; the others (the Lagrangian's Hessian included) stay as
#: the linearization left them.
STEP_MODIFIED_OUTPUTS = ('H', 'lba', 'uba', 'gaps')


class NewtonStep:
    """The Newton step of a full-SQP iteration and its curvature search (mixin of SqpSolver)."""

    def _newton_step(self, out, x0, refs, stats, damping, line_search):
        """The Lagrangian's step, regularized in turn, else Gauss-Newton's (module docstring)."""
        data = {name: out[name].copy() for name in STEP_MODIFIED_OUTPUTS}
        saved = (self.w, self.lam_a, self.lam_x, list(self._filter), self._merit_penalty)
        ladder = NEWTON_REGULARIZATIONS.get(self.config.qp_solver, NEWTON_REGULARIZATIONS_OTHERS)
        for regularization in ladder[self._first_convex_rung(out, ladder, damping):]:
            out['H'][:] = out[LAGRANGIAN_HESSIAN]
            solution = self._step(out, x0, refs, stats, damping + regularization, line_search,
                                  True, True)
            if solution is not None and self.step_length >= EXACT_MIN_STEP:
                stats.exact_steps += 1
                return solution
            self.w, self.lam_a, self.lam_x = saved[:3]
            self._filter, self._merit_penalty = list(saved[3]), saved[4]
            stats.sqp_iterations -= 1  # the same iteration, tried again
            for name, value in data.items():
                out[name][:] = value
        self._newton_pause = NEWTON_PAUSE
        return self._step(out, x0, refs, stats, damping, line_search, True, False)

    def _first_convex_rung(self, out, ladder, damping):
        """Index of the first rung of ``ladder`` whose Newton QP passes the curvature check.

        ``len(ladder)`` if none does. The check is monotone in the regularization δ (the
        reduced Hessian is Zᵀ(H + δI)Z = ZᵀHZ + δZᵀZ), so the search starts at the rung this
        solve last found and walks down while the check passes, up while it fails: about
        two checks (~30 µs each) per Newton step where the rung holds still, against one per
        rung from zero. The rungs above it need no check. The check reads the Lagrangian's
        Hessian where the linearization left it; ``out`` is not changed.
        """
        lagrangian = out[LAGRANGIAN_HESSIAN]

        def convex(index):  # the check adds the rung to the diagonal as _prepare does
            return self.qp.newton_curvature_ok(self.lam_x, damping + ladder[index], lagrangian)

        index = min(self._newton_rung, len(ladder) - 1)
        if convex(index):
            while index > 0 and convex(index - 1):
                index -= 1
        else:
            index += 1
            while index < len(ladder) and not convex(index):
                index += 1
        self._newton_rung = min(index, len(ladder) - 1)
        return index
