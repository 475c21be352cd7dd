"""A reference solution of the SQP's NLP: IPOPT with the exact Hessian of the Lagrangian.

The full SQP (:mod:`.sqp`) uses a Gauss-Newton Hessian. To judge where it ends, this
module solves the *same* NLP (the linearization's own stage model: dynamics,
weighted residuals, unit-norm rows, bounds, the arena's soft position rows with explicit
slacks, the weights and disturbance currently loaded in the solver) by a different method,
CasADi's IPOPT with the exact Hessian of the Lagrangian, in multiple shooting from a given
guess. It is a diagnostic for experiments and tests, not a controller: it allocates, takes
tens to hundreds of milliseconds, and prints nothing.

:func:`gauss_newton_growth` measures what the SQP meets at that solution: the
ratio by which successive full Gauss-Newton steps grow or shrink when the SQP is
started there. Below 1 the solution attracts Gauss-Newton (linear convergence at
that rate); above 1 it repels it, and no globalization can make Gauss-Newton
converge to it (its iterates stay near it, with steps that do not vanish).
"""

import dataclasses
import time

import casadi as ca
import numpy as np

from dq_nmpc_ros.controllers.sqp import SolveStats


@dataclasses.dataclass
class ReferenceSolution:
    """IPOPT's result on the SQP's NLP."""

    #: Decision variables (nw,) in the SQP's layout (``SqpSolver.w``).
    w: np.ndarray
    cost: float
    iterations: int
    #: IPOPT's return status ('Solve_Succeeded', 'Maximum_Iterations_Exceeded', ...).
    status: str
    success: bool
    solve_s: float


def _arena_rows(solver, w):
    """The arena's soft sides with explicit slacks: (slacks, cost, rows, lower, upper).

    Slacks ``s`` >= 0, two per constrained axis and node 1..N (below, above); rows
    ``p + s_below >= low`` and ``p - s_above <= high``; cost ``l1 Σ s + l2 Σ s² / 2``, the
    bounds and weights the solver's ``arena`` input holds. Empty without an arena.
    """
    lin = solver.lin
    if lin.arena is None:
        return ca.MX(0, 1), 0.0, [], [], []
    arena = lin.arena
    low, high, l1, l2 = solver.lin_call.inputs['arena'].reshape(4, arena.count, order='F')
    slacks = ca.MX.sym('arena_slacks', 2 * arena.count * lin.N)
    below, above = ca.vertsplit(slacks, [0, arena.count * lin.N, 2 * arena.count * lin.N])
    positions = ca.vertcat(*[lin.ocp.position(w[k * lin.nz:k * lin.nz + lin.nx])[
        arena.axes.tolist()] for k in range(1, lin.N + 1)])
    weight_l1, weight_l2 = np.tile(l1, lin.N), np.tile(l2, lin.N)
    cost = (ca.dot(weight_l1, below + above)
            + 0.5 * ca.dot(weight_l2, below * below + above * above))
    rows = [positions + below, positions - above]
    inf = np.full(arena.count * lin.N, np.inf)
    return slacks, cost, rows, [np.tile(low, lin.N), -inf], [inf, np.tile(high, lin.N)]


def _nlp(solver, x0, refs):
    """The multiple-shooting NLP of ``solver`` (an SqpSolver) as CasADi expressions.

    Variables: ``w`` (nw,), then the arena's slacks (:func:`_arena_rows`), if any.
    """
    lin = solver.lin
    inputs = solver.lin_call.inputs
    N, nx, nz = lin.N, lin.nx, lin.nz
    w = ca.MX.sym('w', lin.nw)
    refs = solver.oriented_references(refs).T  # (N+1, 17), the SQP's pose-error branches
    sqrt_w, sqrt_wn = inputs['sqrt_w'], inputs['sqrt_wn']
    disturbance = inputs['disturbance'].reshape(-1, N, order='F')
    cost, rows, lower, upper = 0.0, [w[0:nx] - x0], [np.zeros(nx)], [np.zeros(nx)]
    band = lin.norm_bounds()
    for k in range(N):
        x, u = w[k * nz:k * nz + nx], w[k * nz + nx:(k + 1) * nz]
        x_next = w[(k + 1) * nz:(k + 1) * nz + nx]
        x_plus, stage_cost, norm_value = lin.stage_model(x, u, refs[k], sqrt_w, disturbance[:, k])
        cost += stage_cost
        rows.append(x_plus - x_next)
        lower.append(np.zeros(nx))
        upper.append(np.zeros(nx))
        if lin.nh and k > 0:
            rows.append(norm_value)
            lower.append(band[:1])
            upper.append(band[1:])
    terminal_cost, norm_value = lin.terminal_model(w[N * nz:], refs[N], sqrt_wn,
                                                   disturbance[:, N - 1])
    cost += terminal_cost
    if lin.nh:
        rows.append(norm_value)
        lower.append(band[:1])
        upper.append(band[1:])
    slacks, arena_cost, arena_rows, arena_lower, arena_upper = _arena_rows(solver, w)
    rows, lower, upper = rows + arena_rows, lower + arena_lower, upper + arena_upper
    lbw = np.concatenate([np.tile(np.concatenate([lin.lbs, lin.lbu]), N), lin.lbs,
                          np.zeros(slacks.numel())])
    ubw = np.concatenate([np.tile(np.concatenate([lin.ubs, lin.ubu]), N), lin.ubs,
                          np.full(slacks.numel(), np.inf)])
    lbw[:nx], ubw[:nx] = -np.inf, np.inf  # x_0 is fixed by its equality row
    return ({'x': ca.vertcat(w, slacks), 'f': cost + arena_cost, 'g': ca.vertcat(*rows)},
            {'lbx': lbw, 'ubx': ubw, 'lbg': np.concatenate(lower), 'ubg': np.concatenate(upper)})


def solve_reference(solver, x0, refs, guess=None, tolerance=1e-9, max_iterations=3000):
    """Solve ``solver``'s NLP from measured state ``x0`` (nx,) with IPOPT, exact Hessian.

    ``refs``: (N+1, 17) or (17, N+1) stage references, as for ``SqpSolver.solve``.
    ``guess`` (nw,): the starting point (default: the solver's current iterate, or
    ``x0`` at every node with hover inputs; the arena's slacks start at zero). Never raises
    on a failed solve: see :attr:`ReferenceSolution.success`.
    """
    x0 = np.asarray(x0, dtype=float).reshape(-1)
    if guess is None:
        if solver.w is None:
            solver.initialize(x0)
        guess = solver.w
    problem, bounds = _nlp(solver, x0, refs)
    nlp = ca.nlpsol('reference', 'ipopt', problem, {
        'print_time': False, 'ipopt.print_level': 0, 'ipopt.sb': 'yes',
        'ipopt.tol': float(tolerance), 'ipopt.max_iter': int(max_iterations)})
    start = time.perf_counter()
    start_point = np.zeros(bounds['lbx'].size)
    start_point[:solver.lin.nw] = guess
    result = nlp(x0=start_point, **bounds)
    elapsed = time.perf_counter() - start
    stats = nlp.stats()
    return ReferenceSolution(w=np.asarray(result['x'], dtype=float).reshape(-1)[:solver.lin.nw],
                             cost=float(result['f']), iterations=int(stats['iter_count']),
                             status=str(stats['return_status']),
                             success=bool(stats['success']), solve_s=elapsed)


def gauss_newton_growth(solver, x0, refs, w, steps=6):
    """Median ratio ``|Δw_{k+1}| / |Δw_k|`` of full Gauss-Newton steps started at ``w`` (nw,).

    Gauss-Newton's whatever the solver's ``sqp_hessian``. The first step only sets the
    multipliers (they start at zero) and is not counted.
    Leaves the solver's iterate where the steps took it; call ``initialize`` after.
    Returns NaN when a QP fails.
    """
    solver.initialize(np.asarray(x0, dtype=float).reshape(-1))
    solver.w = np.array(w, dtype=float)
    refs = solver.oriented_references(refs)
    sizes = []
    for _ in range(steps):
        before = solver.w.copy()
        if solver.iterate(x0, refs, SolveStats(), precise=True, gauss_newton=True) is None:
            return float('nan')
        sizes.append(float(np.max(np.abs(solver.w - before))))
    ratios = [b / a for a, b in zip(sizes[1:], sizes[2:]) if a > 0.0]
    return float(np.median(ratios)) if ratios else float('nan')
