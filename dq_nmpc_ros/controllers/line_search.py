"""The full SQP's globalization: a filter or an l1-merit line search, one second-order correction.

:class:`LineSearch` is a mixin of :class:`~.sqp.SqpSolver` (it uses the solver's
``w``, ``qp``, ``config``, ``_trial_values`` (cost and bounds at a trial point), the row
indices of A (``_a_rows``, ``_a_cols``, ``_a_size``, ``_gap_rows``), the arena's soft sides
(``_soft_rows`` of A, ``_soft_entries`` of w: in the cost, never a violation) and its line-search
state ``_filter``, ``_theta_max``, ``_theta_min``, ``_merit_penalty``). See the module docstring of
:mod:`~.sqp` for what the searches do; each returns ``(step, alpha)`` to take, or None
when no step length down to :data:`ALPHA_MIN` passes.
"""

import numpy as np

#: Armijo fraction of the merit's directional derivative that a step must achieve.
ARMIJO = 1e-4
#: Smallest step length of the backtracking search.
ALPHA_MIN = 2.0 ** -10
#: The penalty exceeds the largest multiplier of a violated constraint by this factor.
PENALTY_MARGIN = 1.1
#: Filter line search: the margin of sufficient decrease in θ or f (IPOPT's γ_θ = γ_f).
FILTER_GAMMA = 1e-5
#: A step this small relative to the iterate is taken without a test (round-off decides).
TINY_STEP = 1e-9
#: No second-order correction from an iterate whose l1 constraint violation is at least this:
#: the Maratos effect it cures is a near-feasible one. sqp-iterations (seeds 0-4, filter search):
#: from iterates at or above 10 the correction passed 10 of 151 tries (DQ-NMPC) and 16 of 188
#: (baseline), below it 80 of 335 and 37 of 78. Each try is a QP. Seeds 0-9, 200 poses: DQ-NMPC
#: 198/200 converged either way, 7.8 % fewer HPIPM iterations; baseline 199/200, 16 % fewer.
SOC_MAX_VIOLATION = 10.0


class LineSearch:
    """Line searches over the QP step of an SQP iteration (mixin of SqpSolver)."""

    def _violations(self, out):
        """Per-row violations of the QP rows and of the variable bounds at the point of ``out``.

        The arena's soft sides count zero: their slacks' penalty is in the cost.
        """
        rows = np.maximum(out['lba'], 0.0) + np.maximum(-out['uba'], 0.0)
        bounds = np.maximum(out['lbx'], 0.0) + np.maximum(-out['ubx'], 0.0)
        if self._soft_rows.size or self._soft_entries.size:
            rows[self._soft_rows] = 0.0
            bounds[self._soft_entries] = 0.0
        return rows, bounds

    def _cost_slope(self, out, step):
        """Directional derivative of the cost along ``step``: ``gᵀ step``, plus the arena's.

        The arena's slack penalty (in the cost) changes along the step where a side is
        violated (:meth:`~.arena_constraints.ArenaConstraints.violation_slope`).
        """
        slope = float(out['g'] @ step)
        arena = self.lin.arena
        if arena is None:
            return slope
        if arena.boxes:
            entries = self._soft_entries
            low, high, change = out['lbx'][entries], out['ubx'][entries], step[entries]
        else:
            rows = self._soft_rows
            low, high = out['lba'][rows], out['uba'][rows]
            change = self._constraint_product(out, step)[rows]
        return slope + arena.violation_slope(low, high, change, self.config.arena_slack_l1,
                                             self.config.arena_slack_l2)

    def _merit(self, out, penalty):
        """l1 merit ``f + ν c`` (every constraint) and ``c``, at the point of ``out``."""
        rows, bounds = self._violations(out)
        violation = float(rows.sum() + bounds.sum())  # methods: no wrappers (hot in the search)
        return float(out['cost'][0]) + penalty * violation, violation

    def _update_penalty(self, out, solution):
        """Powell's rule from the multipliers of the constraints violated at the iterate."""
        rows, bounds = self._violations(out)
        largest = max(np.max(np.abs(solution.lam_a[rows > 0.0]), initial=0.0),
                      np.max(np.abs(solution.lam_x[bounds > 0.0]), initial=0.0))
        required = PENALTY_MARGIN * float(largest)
        self._merit_penalty = max(required, 0.5 * (self._merit_penalty + required))
        return self._merit_penalty

    def _constraint_product(self, out, step):
        """``A step`` (rows of the QP) from the nonzeros of A in ``out``."""
        return np.bincount(self._a_rows, weights=out['A'] * step[self._a_cols],
                           minlength=self._a_size)

    def _filter_acceptable(self, theta, f, theta0, f0, slope, alpha):
        """IPOPT's filter test of a trial ``(θ, f)`` from the iterate's ``(θ0, f0)``.

        Returns None (rejected), 'f' (an f-type step: Armijo on the cost) or 'h' (a
        step that reduces θ or f enough; the filter grows by the iterate's corner).
        """
        if not (np.isfinite(theta) and np.isfinite(f)) or theta > self._theta_max:
            return None
        noise = 1e-12 * max(1.0, abs(f0))  # round-off of the cost itself
        for theta_j, f_j in self._filter:
            if theta >= theta_j and f >= f_j + noise:
                return None
        switching = slope < 0.0 and alpha * (-slope) ** 2.3 > theta0 ** 1.1
        if switching and theta0 <= self._theta_min:
            return 'f' if f <= f0 + ARMIJO * alpha * slope + noise else None
        if theta <= (1.0 - FILTER_GAMMA) * theta0 + 1e-14 or \
                f <= f0 - FILTER_GAMMA * theta0 + noise:
            return 'h'
        return None

    def _filter_search(self, out, solution, x0, refs, stats):
        """Filter line search (Wächter and Biegler): backtracking, one second-order correction."""
        f0 = float(out['cost'][0])
        theta0 = self._merit(out, 0.0)[1]
        if self._theta_max is None:
            self._theta_max = 1e4 * max(1.0, theta0)
            self._theta_min = 1e-4 * max(1.0, theta0)
        slope = self._cost_slope(out, solution.step)
        if (np.abs(solution.step) / (1.0 + np.abs(self.w))).max() < TINY_STEP:
            return solution.step, 1.0  # nothing left to decide (IPOPT's tiny-step rule)
        alpha = 1.0
        while alpha >= ALPHA_MIN:
            trial = self._trial_values(self.w + alpha * solution.step, x0, refs)
            stats.line_search_evaluations += 1
            f, theta = float(trial['cost'][0]), self._merit(trial, 0.0)[1]
            kind = self._filter_acceptable(theta, f, theta0, f0, slope, alpha)
            step = solution.step
            if kind is None and alpha == 1.0 and theta >= theta0 and \
                    theta0 < SOC_MAX_VIOLATION:
                corrected = self._second_order_correction(trial, solution, out)
                if corrected is not None:
                    trial = self._trial_values(self.w + corrected, x0, refs)
                    stats.line_search_evaluations += 1
                    f, theta = float(trial['cost'][0]), self._merit(trial, 0.0)[1]
                    kind = self._filter_acceptable(theta, f, theta0, f0, slope, alpha)
                    if kind is not None:
                        stats.second_order_corrections += 1
                        step = corrected
            if kind is not None:
                if kind == 'h':
                    self._filter.append(((1.0 - FILTER_GAMMA) * theta0,
                                         f0 - FILTER_GAMMA * theta0))
                return step, alpha
            alpha *= 0.5
        return None

    def _line_search(self, out, solution, x0, refs, stats):
        if self.config.sqp_globalization == 'filter':
            return self._filter_search(out, solution, x0, refs, stats)
        return self._merit_search(out, solution, x0, refs, stats)

    def _merit_search(self, out, solution, x0, refs, stats):
        """Armijo backtracking on the l1 merit with one second-order correction.

        ``out`` holds the QP data at the iterate. Returns ``(step, alpha)`` to take, or
        None when no step length down to :data:`ALPHA_MIN` passes.
        """
        penalty = self._update_penalty(out, solution)
        merit0, violation0 = self._merit(out, penalty)
        slope = self._cost_slope(out, solution.step) - penalty * violation0
        slack = 1e-12 * max(1.0, abs(merit0))  # round-off of the merit itself
        if not np.isfinite(merit0):
            return None
        if slope > -slack:  # a negligible (or non-descent) step: nothing left to gain
            return (solution.step, 1.0) if slope <= slack else None
        trial = self._trial_values(self.w + solution.step, x0, refs)
        stats.line_search_evaluations += 1
        if self._merit(trial, penalty)[0] <= merit0 + ARMIJO * slope + slack:
            return solution.step, 1.0
        corrected = (self._second_order_correction(trial, solution, out)
                     if violation0 < SOC_MAX_VIOLATION else None)
        if corrected is not None:
            trial = self._trial_values(self.w + corrected, x0, refs)
            stats.line_search_evaluations += 1
            if self._merit(trial, penalty)[0] <= merit0 + ARMIJO * slope + slack:
                stats.second_order_corrections += 1
                return corrected, 1.0
        alpha = 0.5
        while alpha >= ALPHA_MIN:
            trial = self._trial_values(self.w + alpha * solution.step, x0, refs)
            stats.line_search_evaluations += 1
            if self._merit(trial, penalty)[0] <= merit0 + ARMIJO * alpha * slope + slack:
                return solution.step, alpha
            alpha *= 0.5
        return None

    def _second_order_correction(self, trial, solution, out):
        """The QP at the iterate with its rows shifted to their values at the trial point.

        Solves ``A d = c(w + Δw) - A Δw`` style rows (bounds, linear, stay) and returns
        the corrected step, or None if that QP failed. ``out``: the iterate's QP data (trial
        points are evaluated into other arrays, so it still holds them); it is left with the
        shifted rows. Called at most once per line search, before any other change to ``out``.
        """
        shift = self._constraint_product(out, solution.step)
        lba = trial['lba'] + shift
        uba = trial['uba'] + shift
        out['lba'][:] = lba
        out['uba'][:] = uba
        out['gaps'][:] = -lba[self._gap_rows]
        corrected = self.qp.solve(out, precise=True)
        if not corrected.success:
            return None
        return corrected.step
