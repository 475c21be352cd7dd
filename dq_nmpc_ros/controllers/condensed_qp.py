"""DAQP (dense active set) on the QP condensed onto the inputs (``qp_solver: daqp``).

The sparse QP's Hessian is singular for the 8-number dual-quaternion state (a 6-number
residual) and DAQP diverges on it; condensed onto Δu_0 ... Δu_{N-1} it is positive definite
(Gauss-Newton). With ``sqp_hessian: exact`` the condensed Newton Hessian is made positive
definite first (:func:`convexified_newton_qp`). Returns the step and the multipliers of the
sparse QP in CasADi's convention, as :mod:`.qp`'s back ends do.
"""

import casadi as ca
import numpy as np

from dq_nmpc_ros.controllers.qp_solution import QpBackend, QpSolution, failed_solution


class DenseScatter:
    """Dense numpy matrices of one sparsity pattern from its nonzeros (CasADi's order).

    A numpy scatter with the pattern's indices found once: ``ca.DM(...).full()`` costs
    about 2.5 ms per call on the condensed QP's matrices.
    """

    def __init__(self, sparsity):
        rows, cols = sparsity.get_triplet()
        self.shape = (sparsity.size1(), sparsity.size2())
        self.index = (np.asarray(rows, dtype=int), np.asarray(cols, dtype=int))

    def __call__(self, nonzeros):
        """The (size1, size2) matrix whose nonzeros are ``nonzeros`` (nnz,)."""
        matrix = np.zeros(self.shape)
        matrix[self.index] = nonzeros
        return matrix


#: DAQP with a Newton Hessian: eigenvalue floor of the condensed Hessian, relative to its
#: largest. sqp-iterations, with the augmentation: DQ-NMPC 20/20 at 1e-12; at 1e-8 a pose's
#: last iterations mirrored eigenvalues of -1.4e3 (largest 2.8e8) and converged linearly.
NEWTON_EIGENVALUE_FLOOR = 1e-12
#: DAQP with a Newton Hessian: weights, relative to the largest eigenvalue, tried in turn
#: on the active constraints' curvature (:func:`convexified_newton_qp`).
AUGMENTATION_WEIGHTS = (1e-3, 1e-2, 1e-1, 1.0)


def _mirrored(matrix, relative_floor):
    """Symmetric ``matrix`` with eigenvalues ``max(|λ|, floor · λ_max)``; unchanged if PD."""
    values, vectors = np.linalg.eigh(matrix)
    floor = relative_floor * max(values[-1], 1e-300)
    if values[0] >= floor:
        return matrix
    return (vectors * np.maximum(np.abs(values), floor)) @ vectors.T


def convexified_newton_qp(hessian, gradient, rows, lower, upper, active):
    """A positive definite Newton QP ``(H, g)`` with, where it can, the same solution.

    The QP is ``min ½ xᵀ hessian x + gradientᵀ x`` s.t. ``lower <= rows x <= upper``;
    shapes (n, n), (n,), (m, n), (m,), (m,), and ``active`` (m,) the signs of the last QP's
    multipliers (CasADi's: + upper bound active, - lower, 0 inactive; equalities count as
    active). Returns ``(hessian, gradient)`` themselves when the Hessian's smallest
    eigenvalue is at least :data:`NEWTON_EIGENVALUE_FLOOR` times its largest.

    Where active constraints fix a direction, HPIPM's barrier supplies its curvature; an
    active-set solver needs it in the Hessian. So ``ρ Σ (aᵢᵀx - bᵢ)²`` (rows normalized, bᵢ
    the active side) is added: zero on that face, so the solution is unchanged while the
    active set holds, and Newton's convergence is kept (without it DAQP converged on 12/20
    and 17/20 sqp-iterations poses). ρ takes :data:`AUGMENTATION_WEIGHTS` times the largest
    eigenvalue in turn until the Hessian is positive definite; failing that, its eigenvalues
    are mirrored (:func:`_mirrored`) and the gradient kept.
    """
    values = np.linalg.eigvalsh(hessian)
    scale = max(values[-1], 1e-300)
    floor = NEWTON_EIGENVALUE_FLOOR * scale
    if values[0] >= floor:
        return hessian, gradient
    active = np.where(lower == upper, 1.0, np.sign(active))
    chosen = active != 0
    targets = np.where(active > 0, upper, lower)[chosen]
    if chosen.any() and np.all(np.isfinite(targets)):
        norms = np.maximum(np.linalg.norm(rows[chosen], axis=1), 1e-300)
        normalized, targets = rows[chosen] / norms[:, None], targets / norms
        curvature, pull = normalized.T @ normalized, normalized.T @ targets
        for weight in AUGMENTATION_WEIGHTS:
            augmented = hessian + weight * scale * curvature
            if np.linalg.eigvalsh(augmented)[0] >= floor:
                return augmented, gradient - weight * scale * pull
    return _mirrored(hessian, NEWTON_EIGENVALUE_FLOOR), gradient


class CondensedDaqp(QpBackend):
    """DAQP on the QP condensed onto the input steps (Δu_0 ... Δu_{N-1})."""

    def __init__(self, linearization, config):
        self.lin = linearization
        lin = linearization
        self.N, self.nx, self.nu, self.nz, self.nh = lin.N, lin.nx, lin.nu, lin.nz, lin.nh
        self.n_inputs = self.N * self.nu
        self.input_index = np.concatenate(
            [k * self.nz + self.nx + np.arange(self.nu) for k in range(self.N)])
        bounded = np.isfinite(lin.lbs) | np.isfinite(lin.ubs)
        self.state_index = np.concatenate(
            [k * self.nz + np.flatnonzero(bounded) for k in range(1, self.N)]
            + [self.N * self.nz + np.flatnonzero(bounded)]).astype(int)
        n_general = len(self.state_index) + self.N * self.nh
        self.dense = {'H': DenseScatter(lin.sparsity_h), 'A': DenseScatter(lin.sparsity_a),
                      **{name: DenseScatter(lin.function.sparsity_out(name))
                         for name in ('jac_x', 'jac_u')}}
        # Signs of the last QP's multipliers, inputs then general rows (none active at first).
        self._active = np.zeros(self.n_inputs + n_general)
        self.solver = ca.conic('qp_daqp', 'daqp', {
            'h': ca.Sparsity.dense(self.n_inputs, self.n_inputs),
            'a': ca.Sparsity.dense(n_general, self.n_inputs)}, {'error_on_fail': False})

    def _affine_map(self, jac_x, jac_u, gaps, step_x0):
        """``Δw = M Δu + m`` from the linearized dynamics, shapes (nw, N nu), (nw,)."""
        nx, nu, nz, N = self.nx, self.nu, self.nz, self.N
        matrix = np.zeros((self.lin.nw, self.n_inputs))
        offset = np.zeros(self.lin.nw)
        x_matrix = np.zeros((nx, self.n_inputs))
        x_offset = step_x0.copy()
        for k in range(N):
            rows = slice(k * nz, k * nz + nx)
            matrix[rows] = x_matrix
            offset[rows] = x_offset
            matrix[k * nz + nx + np.arange(nu), k * nu + np.arange(nu)] = 1.0
            a_k = jac_x[:, k * nx:(k + 1) * nx]
            b_k = jac_u[:, k * nu:(k + 1) * nu]
            x_matrix = a_k @ x_matrix
            x_matrix[:, k * nu:(k + 1) * nu] += b_k
            x_offset = a_k @ x_offset + gaps[:, k]
        matrix[N * nz:] = x_matrix
        offset[N * nz:] = x_offset
        return matrix, offset

    def solve(self, out, precise=False, newton=False, lam_x=None):
        """Solve from the linearization's outputs (dict of nonzero arrays) -> QpSolution.

        ``precise`` and ``lam_x`` are accepted for the interface; DAQP is always solved to
        its tolerance.
        ``newton`` (an indefinite Hessian is possible): DAQP needs a positive definite
        condensed Hessian, which :func:`convexified_newton_qp` makes, on the active set of
        this solver's last QP.
        """
        lin = self.lin
        hessian = self.dense['H'](out['H'])
        gradient = out['g']
        lbx, ubx = out['lbx'], out['ubx']
        nx, N = self.nx, self.N
        jac_x = self.dense['jac_x'](out['jac_x'])
        jac_u = self.dense['jac_u'](out['jac_u'])
        gaps = out['gaps'].reshape((nx, N), order='F')
        if not (np.all(np.isfinite(hessian)) and np.all(np.isfinite(gradient))):
            return failed_solution(lin, 'non-finite QP data')
        matrix, offset = self._affine_map(jac_x, jac_u, gaps, lbx[:lin.nx])
        h_c = matrix.T @ hessian @ matrix
        g_c = matrix.T @ (hessian @ offset + gradient)
        rows_a, lower_a, upper_a = [], [], []
        if len(self.state_index):
            rows_a.append(matrix[self.state_index])
            lower_a.append(lbx[self.state_index] - offset[self.state_index])
            upper_a.append(ubx[self.state_index] - offset[self.state_index])
        a_full = self.dense['A'](out['A'])
        lba, uba = out['lba'], out['uba']
        norm_rows = np.asarray(self.lin.norm_rows(), dtype=int)
        if len(norm_rows):
            rows_a.append(a_full[norm_rows] @ matrix)
            shift = a_full[norm_rows] @ offset
            lower_a.append(lba[norm_rows] - shift)
            upper_a.append(uba[norm_rows] - shift)
        a_c = np.vstack(rows_a) if rows_a else np.zeros((0, self.n_inputs))
        lower_c = np.concatenate(lower_a) if lower_a else np.zeros(0)
        upper_c = np.concatenate(upper_a) if upper_a else np.zeros(0)
        h_c = 0.5 * (h_c + h_c.T)
        lower_u, upper_u = lbx[self.input_index], ubx[self.input_index]
        if newton:
            h_c, g_c = convexified_newton_qp(
                h_c, g_c, np.vstack([np.eye(self.n_inputs), a_c]),
                np.concatenate([lower_u, lower_c]), np.concatenate([upper_u, upper_c]),
                self._active)
        try:
            sol = self.solver(h=h_c, g=g_c, a=a_c, lba=lower_c, uba=upper_c,
                              lbx=lower_u, ubx=upper_u)
        except RuntimeError as error:
            return failed_solution(lin, str(error).splitlines()[-1][:200])
        stats = self.solver.stats()
        du = np.asarray(sol['x'].nonzeros())
        lam_inputs = np.asarray(sol['lam_x'].nonzeros())
        lam_general = np.asarray(sol['lam_a'].nonzeros())
        self._active = np.sign(np.concatenate([lam_inputs, lam_general]))
        step = matrix @ du + offset
        lam_x, lam_a = self._multipliers(hessian, gradient, a_full, step, lam_inputs,
                                         lam_general, norm_rows)
        success = bool(stats.get('success', False)) and bool(np.all(np.isfinite(step)))
        return QpSolution(step, lam_a, lam_x, success, int(stats.get('iter_count', -1) or 0),
                          str(stats.get('return_status', '')))

    def _multipliers(self, hessian, gradient, a_full, step, lam_inputs, lam_general, norm_rows):
        """Recover the sparse QP's multipliers from the condensed ones (backward sweep)."""
        lin, nx, nz, N = self.lin, self.nx, self.nz, self.N
        lam_x = np.zeros(lin.nw)
        lam_x[self.input_index] = lam_inputs
        n_state = len(self.state_index)
        lam_x[self.state_index] = lam_general[:n_state]
        lam_a = np.zeros(a_full.shape[0])
        lam_a[norm_rows] = lam_general[n_state:]
        residual = hessian @ step + gradient + lam_x + a_full.T @ lam_a
        gap_rows = self.lin.gap_rows()
        # Column of x_{k+1} holds -I from gap k and A_{k+1}ᵀ from gap k+1.
        lam_next = np.zeros(nx)
        for k in range(N - 1, -1, -1):
            cols = slice((k + 1) * nz, (k + 1) * nz + nx)
            lam_k = residual[cols] + (a_full[gap_rows[k + 1]][:, cols].T @ lam_next
                                      if k + 1 < N else 0.0)
            lam_a[gap_rows[k]] = lam_k
            lam_next = lam_k
        # x_0 is fixed by its bounds: its multiplier closes stationarity.
        full = hessian @ step + gradient + a_full.T @ lam_a + lam_x
        lam_x[:nx] -= full[:nx]
        return lam_x, lam_a
