"""``sqp-iterations``: full-SQP iterations to convergence from large pose errors (Fig. SQP).

For each of ``--poses`` random initial poses (position uniform in the
regulation box at >= ``--min-distance`` m from the origin, angle uniform in
[``--min-angle-deg``, 180]°, at rest), each controller and each QP solver
solve the regulation OCP once (target: origin, identity, hover) with
``SqpSolver.solve(max_iterations=--max-iterations, tolerance=--tolerance)``
from a hover guess at the initial state, with the configured globalization
(``sqp_globalization``, default IPOPT's filter line search; ``--no-line-search``:
full steps, as acados' default SQP). A solve converged only with status ``ok``
(every KKT residual below the tolerance); ``max_iter``, ``line_search_failed``,
``qp_failed`` and ``nonfinite`` are failures. The summary (mean, median, std)
is over **every** pose, a failure counted at the cap (``--max-iterations``),
so both formulations are compared on the same poses; the converged-only mean
is reported beside it.

With ``--reference`` (default) each pose's NLP is also solved by IPOPT with the
exact Hessian (:mod:`~dq_nmpc_ros.controllers.reference_nlp`): its iterations,
its cost (the SQP's final cost is compared with it) and the growth factor of
Gauss-Newton steps started at IPOPT's solution (> 1: that solution repels the
Gauss-Newton SQP).
"""

import argparse
import numpy as np

from dq_nmpc_ros.controllers.config import SQP_HESSIANS, ControllerConfig
from dq_nmpc_ros.controllers.ocp import hover_reference
from dq_nmpc_ros.controllers.reference_nlp import gauss_newton_growth, solve_reference
from dq_nmpc_ros.experiments import common
from dq_nmpc_ros.experiments.regulation import GUESSES, full_sqp, random_pose, start_from

NAME = 'sqp-iterations'
HELP = 'full-SQP iterations to convergence on random large-error poses (Fig. SQP)'
QP_SOLVERS = ('hpipm', 'daqp')
#: Optional task keys and the ControllerConfig fields they set.
TASK_OPTIONS = {'branch': 'pose_error_branch', 'newton_mu0': 'hpipm_newton_mu0',
                'blocks': 'hpipm_sqp_blocks'}


def add_arguments(parser):
    """Arguments of ``sqp-iterations``."""
    parser.add_argument('--poses', type=common.positive_int, default=20)
    parser.add_argument('--min-distance', type=float, default=3.0, help='m (default 3)')
    parser.add_argument('--min-angle-deg', type=float, default=120.0)
    parser.add_argument('--max-iterations', type=common.positive_int, default=50)
    parser.add_argument('--tolerance', type=common.positive_float, default=1e-4)
    parser.add_argument('--qp-solvers', nargs='+', choices=QP_SOLVERS, default=list(QP_SOLVERS))
    parser.add_argument('--line-search', action=argparse.BooleanOptionalAction, default=True,
                        help='backtracking line search (default on; --no-line-search: full '
                             'Gauss-Newton steps, as acados\' default SQP)')
    parser.add_argument('--sqp-hessian', choices=SQP_HESSIANS, default='exact',
                        help="QP Hessian (default exact: the Lagrangian's, Gauss-Newton where "
                             'its step is refused; see controllers/sqp.py)')
    parser.add_argument('--initial-guess', choices=GUESSES, default='interpolated',
                        help='initial guess (default interpolated: a constant-twist path to '
                             'the target over the horizon; hover: the initial state held)')
    parser.add_argument('--hpipm-newton-mu0', type=common.positive_float,
                        default=ControllerConfig.hpipm_newton_mu0,
                        help="HPIPM's initial barrier parameter for the Newton QPs (default: "
                             "HPIPM's own; see hpipm_newton_mu0 in controllers/config.py)")
    parser.add_argument('--hpipm-sqp-blocks', type=_block_count,
                        default=ControllerConfig.hpipm_sqp_blocks,
                        help='HPIPM on the QPs partially condensed into this many stage blocks '
                             '(0: none; see hpipm_sqp_blocks in controllers/config.py)')
    common.add_pose_error_branch_argument(parser)
    parser.add_argument('--reference', action=argparse.BooleanOptionalAction, default=True,
                        help='also solve each pose with IPOPT, exact Hessian (default on)')
    common.add_common_arguments(parser)


def _block_count(text):
    """Argument type: hpipm_sqp_blocks, validated as ControllerConfig does."""
    try:
        return ControllerConfig(hpipm_sqp_blocks=int(text)).hpipm_sqp_blocks
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def large_error_poses(seed, count, min_distance_m=3.0, min_angle_deg=120.0):
    """The experiment's ``count`` poses, drawn from ``default_rng(seed)``.

    Each is ``random_pose``'s (position (3,) m, rotation (4,), angle rad), at least
    ``min_distance_m`` from the origin and ``min_angle_deg`` from level.
    """
    rng = np.random.default_rng(seed)
    return [random_pose(rng, angle_range=(np.radians(min_angle_deg), np.pi),
                        min_distance_m=min_distance_m) for _ in range(count)]


def _setup(task):
    """The controller of ``task``, its references and its initial state in the OCP's form."""
    options = common.config_options(task, TASK_OPTIONS)
    config = common.controller_config(task['controller'], qp_solver=task['qp_solver'],
                                      sqp_hessian=task['hessian'], **options)
    controller = common.get_controller(config)
    v = common.vehicle()
    refs = hover_reference(np.zeros(3), mass_kg=v.mass_kg, gravity=v.gravity_m_s2,
                           count=controller.N + 1)
    x = np.concatenate([task['position'], np.zeros(3), task['rotation'], np.zeros(3)])
    return controller, refs, x


def _reference(task):
    """Worker: IPOPT on one pose's NLP, and Gauss-Newton's growth at its solution."""
    controller, refs, x = _setup(task)
    x0 = start_from(controller, x, refs, task['guess'])  # the SQP's guess
    solution = solve_reference(controller.solver, x0, refs)
    growth = (gauss_newton_growth(controller.solver, x0, refs, solution.w)
              if solution.success else float('nan'))
    controller.reset()
    return {'controller': task['controller'], 'index': task['index'],
            'iterations': solution.iterations, 'status': solution.status,
            'converged': solution.success, 'cost': solution.cost,
            'solve_ms': solution.solve_s * 1e3, 'gauss_newton_growth': growth}


def _solve(task):
    """Worker: one full SQP solve (top level, for the process pool)."""
    controller, refs, x = _setup(task)
    try:
        stats = full_sqp(controller, x, refs, max_iterations=task['max_iterations'],
                         tolerance=task['tolerance'], line_search=task['line_search'],
                         guess=task['guess'])
    except Exception as error:  # noqa: BLE001 - a broken solver path is a result, not a crash
        return {'controller': task['controller'], 'qp_solver': task['qp_solver'],
                'index': task['index'], 'iterations': 0,
                'status': f'exception: {type(error).__name__}: {error}'[:160],
                'converged': False, 'iterations_capped': task['max_iterations'], 'kkt': {},
                'solve_ms': float('nan'), 'second_order_corrections': 0,
                'line_search_evaluations': 0, 'exact_steps': 0}
    converged = stats.status == 'ok'
    return {'controller': task['controller'], 'qp_solver': task['qp_solver'],
            'index': task['index'], 'iterations': stats.sqp_iterations, 'status': stats.status,
            'converged': converged,
            'iterations_capped': stats.sqp_iterations if converged else task['max_iterations'],
            'kkt': dict(stats.kkt), 'cost': stats.cost, 'solve_ms': stats.step_ms,
            'second_order_corrections': stats.second_order_corrections,
            'line_search_evaluations': stats.line_search_evaluations,
            'exact_steps': stats.exact_steps}


def run(args):
    """Solve from every pose with every controller and QP solver."""
    poses = large_error_poses(args.seed, args.poses, args.min_distance, args.min_angle_deg)
    tasks = [{'controller': c, 'qp_solver': q, 'index': i, 'position': p, 'rotation': r,
              'max_iterations': args.max_iterations, 'tolerance': args.tolerance,
              'line_search': args.line_search, 'hessian': args.sqp_hessian,
              'guess': args.initial_guess, 'branch': args.pose_error_branch,
              'newton_mu0': args.hpipm_newton_mu0, 'blocks': args.hpipm_sqp_blocks}
             for c in common.CONTROLLERS for q in args.qp_solvers
             for i, (p, r, _) in enumerate(poses)]
    solves = common.run_trials(_solve, tasks, args.jobs, label=NAME)
    references = []
    if args.reference:
        references = common.run_trials(
            _reference, [t for t in tasks if t['qp_solver'] == args.qp_solvers[0]], args.jobs,
            label=f'{NAME} reference')
    result = {}
    for c in common.CONTROLLERS:
        result[c] = {}
        for q in args.qp_solvers:
            mine = [s for s in solves if s['controller'] == c and s['qp_solver'] == q]
            done = [s['iterations'] for s in mine if s['converged']]
            converged_only = common.summary(done)
            # Over every pose, a failure counted at the cap: the same poses for both.
            every = common.summary([s['iterations_capped'] for s in mine])
            result[c][q] = {
                'mean': every['mean'], 'std': every['std'], 'median': every['median'],
                'max': every['max'], 'converged_mean': converged_only['mean'],
                'converged': len(done), 'trials': len(mine),
                'statuses': common.status_counts([s['status'] for s in mine]),
                'iterations': [s['iterations'] for s in mine],
                'final_cost': [s['cost'] for s in mine],
                'second_order_corrections': sum(s['second_order_corrections'] for s in mine),
                'exact_steps': sum(s['exact_steps'] for s in mine),
                'solve_ms': common.summary([s['solve_ms'] for s in mine])}
        if references:
            result[c]['reference'] = _reference_summary(
                sorted((r for r in references if r['controller'] == c),
                       key=lambda r: r['index']))
    result['settings'] = {
        'poses': args.poses, 'min_distance_m': args.min_distance,
        'min_angle_deg': args.min_angle_deg, 'max_iterations': args.max_iterations,
        'tolerance': args.tolerance, 'line_search': args.line_search,
        'reference': 'IPOPT, exact Hessian' if args.reference else None,
        'globalization': common.controller_config('dq').sqp_globalization,
        'hessian': args.sqp_hessian, 'initial_guess': args.initial_guess,
        'pose_error_branch': args.pose_error_branch, 'hpipm_newton_mu0': args.hpipm_newton_mu0,
        'hpipm_sqp_blocks': args.hpipm_sqp_blocks,
        'seed': args.seed, 'initial_distance_m': [float(np.linalg.norm(p)) for p, _, _ in poses],
        'initial_angle_rad': [a for _, _, a in poses]}
    return result


def _reference_summary(runs):
    """Per-controller summary of the IPOPT runs (ordered by pose)."""
    growth = [r['gauss_newton_growth'] for r in runs]
    finite = [g for g in growth if np.isfinite(g)]
    return {'iterations': common.summary([r['iterations'] for r in runs]),
            'converged': sum(r['converged'] for r in runs), 'trials': len(runs),
            'statuses': common.status_counts([r['status'] for r in runs]),
            'cost': [r['cost'] for r in runs],
            'solve_ms': common.summary([r['solve_ms'] for r in runs]),
            'gauss_newton_growth': growth,
            'repelling': sum(g > 1.0 for g in finite),
            'growth_summary': common.summary(finite)}


def cost_above_reference(result, controller, qp_solver):
    """Per pose, the SQP's final cost relative to IPOPT's, in percent (None without it)."""
    reference = result[controller].get('reference')
    if reference is None:
        return None
    return [100.0 * (f / r - 1.0) for f, r in zip(result[controller][qp_solver]['final_cost'],
                                                  reference['cost'])]


def table(result):
    """Mean ± std and median iterations (all poses, failures at the cap) per controller and QP."""
    rows = []
    solvers = [q for q in QP_SOLVERS if q in result['dq']]
    for c in common.CONTROLLERS:
        for q in solvers:
            s = result[c][q]
            rows.append([common.LABELS[c], q, common.mean_std(s, 1), s['median'],
                         s['converged_mean'], f'{s["converged"]}/{s["trials"]}', s['statuses'],
                         s['solve_ms']['median']])
    st = result['settings']
    title = (f'sqp-iterations: {st["poses"]} poses (>= {st["min_distance_m"]} m, '
             f'>= {st["min_angle_deg"]}°), tolerance {st["tolerance"]}, cap '
             f'{st["max_iterations"]} (paper Fig. SQP: DQ-NMPC needs fewer iterations with '
             'both QP solvers; it gives no numbers)')
    text = common.format_table(['', 'QP', 'iterations mean ± std (all, failures at the cap)',
                                'median (all)', 'mean (converged only)', 'converged',
                                'statuses', 'solve ms median'], rows, title)
    if 'reference' not in result['dq']:
        return text
    rows = []
    for c in common.CONTROLLERS:
        ref = result[c]['reference']
        above = cost_above_reference(result, c, solvers[0])
        rows.append([common.LABELS[c], common.mean_std(ref['iterations'], 1),
                     ref['iterations']['median'], f'{ref["converged"]}/{ref["trials"]}',
                     f'{ref["repelling"]}/{ref["trials"]}', ref['growth_summary']['median'],
                     common.summary(above)['median']])
    return text + '\n' + common.format_table(
        ['', 'IPOPT iterations mean ± std', 'median', 'converged',
         'optimum repels Gauss-Newton', 'growth median',
         f'SQP ({solvers[0]}) cost above, % median'],
        rows, 'reference: the same NLP solved by IPOPT with the exact Hessian')


def plot(result, path):
    """Bar chart of mean ± std iterations (Fig. SQP)."""
    plt = common.pyplot()
    solvers = [q for q in QP_SOLVERS if q in result['dq']]
    figure, axis = plt.subplots(figsize=(6, 4))
    width = 0.35
    for k, c in enumerate(common.CONTROLLERS):
        means = [result[c][q]['mean'] or 0.0 for q in solvers]
        stds = [result[c][q]['std'] or 0.0 for q in solvers]
        axis.bar(np.arange(len(solvers)) + (k - 0.5) * width, means, width, yerr=stds,
                 capsize=4, label=common.LABELS[c])
    axis.set_xticks(np.arange(len(solvers)), solvers)
    axis.set_ylabel('SQP iterations to KKT tolerance')
    axis.legend()
    common.save_figure(figure, path)
