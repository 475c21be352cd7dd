"""Page sections of the solver experiments (regulation, SQP iterations) for ``report``.

Also the small page helpers every section uses (:func:`_f`, :func:`_figure`,
:func:`_command_block`). Each sentence that compares with the paper or with a target
is computed from the numbers it sits next to.
"""

import math

from dq_nmpc_ros.controllers.config import ControllerConfig
from dq_nmpc_ros.experiments import common


def _f(value, digits=3):
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return '-'
    return f'{value:.{digits}f}'


def _figure(lines, figures, out, name, caption):
    path = figures / name
    if path.is_file():
        try:
            rel = path.resolve().relative_to(out.parent.resolve())
        except ValueError:
            rel = path
        lines += [f'![{caption}]({rel.as_posix()})', '']


def _section_start(lines, title, command):
    """A section's heading and its command line."""
    lines += [title, '']
    _command_block(lines, command)


#: How the page names the SQP's Hessians and initial guesses.
HESSIAN_WORDS = {
    'gauss_newton': 'Gauss-Newton Hessian',
    'exact_cost': "the cost's exact Hessian, convexified per stage",
    'exact': "the Lagrangian's exact Hessian (Newton steps; Gauss-Newton where a Newton step "
             'is refused)'}
#: How the page names the RTI steps' Hessian (ControllerConfig.large_error_hessian).
LARGE_ERROR_HESSIAN_WORDS = {
    'auto': "for DQ-NMPC the cost's exact Hessian, convexified per stage, from errors above "
            '1 m or 1 rad and Gauss-Newton below, for the baseline Gauss-Newton '
            '(`large_error_hessian: '
            'auto`, the default)',
    'gauss_newton': 'Gauss-Newton',
    'exact_cost': "the cost's exact Hessian, convexified per stage, from errors above 1 m or "
                  '1 rad, Gauss-Newton below'}
GUESS_WORDS = {'hover': 'hover guess at the initial state',
               'interpolated': 'interpolated guess (a constant-twist path to the target over '
                               'the horizon)'}


def _command_block(lines, command):
    lines += ['```', command, '```', '']


def _regulation_section(lines, r, command, figures, out):
    c = r['controllers']
    st = r['settings']
    search = ('with a line search' if st['line_search']
              else "full steps without a line search, as acados' default SQP")
    _section_start(lines, '## Pose regulation (Fig. "all_simulation_pose", Fig. "KKT")', command)
    lines += [
        f'{st["trials"]} random initial poses (position uniform in [-4,-4,0]-[4,4,4] m, axis '
        f'uniform, angle uniform in [0, π]), target the origin; ideal model, '
        f'`{st["input_mode"]}` mode, {st["duration_s"]} s at {st["control_rate_hz"]:.0f} Hz. '
        f'Solver schedule: **{st["schedule"]}** (full SQP: '
        f'{HESSIAN_WORDS[st.get("sqp_hessian", "gauss_newton")]}, from the '
        f'{st.get("initial_guess", "hover")} guess, {search}, to KKT < '
        f'{st["sqp_tolerance"]:g}, at most {st["sqp_max_iterations"]} iterations; RTI: '
        f'{LARGE_ERROR_HESSIAN_WORDS[st.get("large_error_hessian", "gauss_newton")]}). '
        'The paper ran SQP throughout; full SQP at every step does not fit 600 '
        'trials in 10 minutes here. Converged: errors below 5 cm and 0.05 rad over the last '
        f'{st["hold_s"]} s. The weights were not re-tuned for similar settling times (one '
        'weight set everywhere); the settling times below show how similar they are.',
        '',
        common.markdown_table(
            ['', 'converged', 'final pos err median / max (m)',
             'final ori err median / max (rad)', 'settling median / max (s)',
             'start SQP iterations mean', 'start SQP statuses'],
            [[common.LABELS[k], f'{s["converged"]}/{s["trials"]}',
              f'{_f(s["final_pos_err_m"]["median"], 4)} / {_f(s["final_pos_err_m"]["max"], 4)}',
              f'{_f(s["final_ori_err_rad"]["median"], 4)} / '
              f'{_f(s["final_ori_err_rad"]["max"], 4)}',
              f'{_f(s["settling_time_s"]["median"], 2)} / {_f(s["settling_time_s"]["max"], 2)}',
              _f(s['initial_sqp']['iterations']['mean'], 1),
              s['initial_sqp']['statuses']] for k, s in c.items()]),
        '',
        'KKT residuals of the solves (per trial: median and max over its solves; then over '
        'trials). RTI solves start from the shifted warm start at a new measured state, so the '
        'equality residual is dominated by the initial-state mismatch.',
        '',
        common.markdown_table(
            ['', 'residual', 'median of trial medians', 'median of trial max',
             'max of trial max'],
            [[common.LABELS[k], name, _f(v['median_of_trial_medians'], 6),
              _f(v['median_of_trial_max'], 6), _f(v['max_of_trial_max'], 6)]
             for k, s in c.items() for name, v in s['kkt'].items()]),
        '']
    if 'dq' in c and 'baseline' in c:
        dq, base = c['dq'], c['baseline']
        lines += [_regulation_verdict(dq, base), '']
        lines += _slowest_lines(c)
        dq_kkt = dq['kkt']['stationarity']['median_of_trial_medians']
        base_kkt = base['kkt']['stationarity']['median_of_trial_medians']
        if dq_kkt is not None and base_kkt is not None:
            lines += [f'Median stationarity residual: DQ-NMPC {dq_kkt:.3g}, baseline '
                      f'{base_kkt:.3g} ('
                      + ('lower for DQ-NMPC, as the paper\'s Fig. KKT shows' if dq_kkt < base_kkt
                         else 'not lower for DQ-NMPC, unlike the paper\'s Fig. KKT')
                      + '; the two residuals are in different variables and scalings, so the '
                      'comparison is indicative only).', '']
    _figure(lines, figures, out, 'regulation.png', 'regulation error histories')
    _figure(lines, figures, out, 'regulation_kkt.png', 'KKT residuals per trial')


def _slowest_lines(controllers, count=5):
    """The slowest-settling trials of each controller (index: distance, angle, time)."""
    parts = []
    for key, s in controllers.items():
        slowest = s.get('slowest') or []
        if slowest:
            parts.append(f'{common.LABELS[key]} ' + ', '.join(
                f'{t["index"]} ({t["initial_distance_m"]:.1f} m, '
                f'{math.degrees(t["initial_angle_rad"]):.0f}°: {t["settling_time_s"]:.2f} s)'
                for t in slowest[:count]))
    return [f'Slowest trials (index: initial distance, angle: settling): {"; ".join(parts)}.',
            ''] if parts else []


def _regulation_verdict(dq, base):
    """The sentence comparing the converged counts and worst settling times with the paper."""
    counts = (f'DQ-NMPC converged in {dq["converged"]} of {dq["trials"]} trials, the baseline '
              f'in {base["converged"]} of {base["trials"]}')
    dq_max, base_max = dq['settling_time_s']['max'], base['settling_time_s']['max']
    settling = ''
    if dq_max is not None and base_max is not None and math.isfinite(dq_max) \
            and math.isfinite(base_max):
        settling = (f'; worst settling time {dq_max:.2f} s for DQ-NMPC, {base_max:.2f} s for '
                    'the baseline (' + ('no worse' if dq_max <= base_max else 'worse')
                    + ' for DQ-NMPC)')
    if dq['converged'] == dq['trials'] and base['converged'] < base['trials']:
        return f'**Agrees with the paper**: {counts}{settling}.'
    if dq['converged'] == dq['trials']:
        return (f'**Differs from the paper** in part: {counts}{settling}; the paper reports the '
                'baseline failing to converge from large errors.')
    return f'**Differs from the paper**: {counts}{settling} (paper: DQ-NMPC from all poses).'


def _regulation_schedule_section(lines, r, command):
    """The same regulation under the controller's own schedule: counts and settling times."""
    c = r['controllers']
    lines += ['### The same poses under the controller\'s own schedule', '']
    _command_block(lines, command)
    lines += [
        f'Schedule: **{r["settings"]["schedule"]}**, the default `ControllerConfig` (as the '
        'ROS node runs it).', '',
        common.markdown_table(
            ['', 'converged', 'diverged', 'final pos err max (m)', 'settling median / max (s)',
             'first-step statuses'],
            [[common.LABELS[k], f'{s["converged"]}/{s["trials"]}', s['diverged'],
              _f(s['final_pos_err_m']['max'], 4),
              f'{_f(s["settling_time_s"]["median"], 2)} / {_f(s["settling_time_s"]["max"], 2)}',
              s['initial_sqp']['statuses']] for k, s in c.items()]), '']
    if 'dq' in c and 'baseline' in c:
        lines += [_regulation_verdict(c['dq'], c['baseline']), '']
        lines += _slowest_lines(c)


def _regulation_hessian_section(lines, default, swapped):
    """Regulation with each formulation on the other's large-error Hessian, beside the defaults.

    ``default``: the experiment-schedule result; ``swapped``: [(result, command)].
    """
    lines += ["### The same poses with the large-error Hessians swapped", '']
    for _, command in swapped:
        _command_block(lines, command)
    def resolved(key, hessian):
        config = ControllerConfig(controller_type=key, large_error_hessian=hessian)
        return 'exact_cost' if config.large_error_exact_cost else 'gauss_newton'

    rows = [(key, resolved(key, default['settings'].get('large_error_hessian', 'auto')), True, s)
            for key, s in default['controllers'].items()]
    rows += [(key, resolved(key, r['settings']['large_error_hessian']), False, s)
             for r, _ in swapped for key, s in r['controllers'].items()]
    lines += [
        "The experiment's schedule; the RTI steps from errors above 1 m or 1 rad take the "
        "Hessian stated (`large_error_hessian`), Gauss-Newton's below. DQ-NMPC's default is the "
        "DQ-NMPC authors' set-up (acados, EXTERNAL cost with GAUSS_NEWTON: the cost's exact "
        "Hessian); the baseline's Gauss-Newton is that of a least-squares cost.", '',
        common.markdown_table(
            ['', 'large-error Hessian', 'converged', 'settling median / max (s)'],
            [[common.LABELS[key], f'`{hessian}`' + (' (default)' if default_run else ''),
              f'{s["converged"]}/{s["trials"]}',
              f'{_f(s["settling_time_s"]["median"], 2)} / {_f(s["settling_time_s"]["max"], 2)}']
             for key, hessian, default_run, s in rows]), '']
    same = {}
    for key, hessian, _, s in rows:
        same.setdefault(hessian, {})[key] = s['settling_time_s']['max']
    for hessian, worst in same.items():
        if len(worst) == 2 and all(v is not None and math.isfinite(v) for v in worst.values()):
            lines += [f'Both with `{hessian}`: worst settling {worst["dq"]:.2f} s for DQ-NMPC, '
                      f'{worst["baseline"]:.2f} s for the baseline ('
                      + ('no worse' if worst['dq'] <= worst['baseline'] else 'worse')
                      + ' for DQ-NMPC).', '']


def _sqp_section(lines, r, command, figures, out):
    st = r['settings']
    solvers = [q for q in ('hpipm', 'daqp') if q in r['dq']]
    _section_start(lines, '## SQP iterations from large errors (Fig. "SQP")', command)
    search = (f'{st.get("globalization", "merit")} line search' if st['line_search']
              else 'full steps, no line search')
    lines += [
        f'{st["poses"]} random poses at >= {st["min_distance_m"]} m and >= '
        f'{st["min_angle_deg"]}°, one full SQP solve each from the '
        f'{GUESS_WORDS[st.get("initial_guess", "hover")]} ({search}, '
        f'{HESSIAN_WORDS[st.get("hessian", "gauss_newton")]}), until every KKT '
        f'residual < {st["tolerance"]:g} (cap {st["max_iterations"]}). A solve converged only '
        'with status `ok`; every other status is a failure. Mean, std and median are over '
        '**all** poses, a failure counted at the cap, so both formulations are compared on the '
        'same poses (a lower bound for the failures); the converged-only mean is beside them.',
        '',
        common.markdown_table(
            ['', 'QP solver', 'iterations mean ± std (all poses)', 'median (all poses)',
             'mean (converged only)', 'converged', 'statuses', 'Newton steps',
             'solve time median (ms)'],
            [[common.LABELS[c], q, common.mean_std(r[c][q], 1), _f(r[c][q]['median'], 1),
              _f(r[c][q].get('converged_mean'), 1),
              f'{r[c][q]["converged"]}/{r[c][q]["trials"]}', r[c][q]['statuses'],
              f'{r[c][q].get("exact_steps", 0)}/{sum(r[c][q]["iterations"])}',
              _f(r[c][q]['solve_ms']['median'], 1)]
             for c in common.CONTROLLERS for q in solvers]),
        '']
    for q in solvers:
        dq, base = r['dq'][q], r['baseline'][q]
        if dq['median'] is None or base['median'] is None:
            continue
        fewer = dq['mean'] < base['mean'] and dq['median'] <= base['median']
        lines.append(
            f'- {q}: DQ-NMPC mean {dq["mean"]:.1f}, median {dq["median"]:.1f} '
            f'({dq["converged"]}/{dq["trials"]} converged) vs baseline mean {base["mean"]:.1f}, '
            f'median {base["median"]:.1f} ({base["converged"]}/{base["trials"]}): '
            + ('**agrees with the paper** (fewer for DQ-NMPC).' if fewer else
               '**disagrees with the paper** (DQ-NMPC did not need fewer).'))
    missed = _sqp_targets_missed(r, solvers)
    lines += ['', 'Issue 13\'s targets (every pose converged within 50 iterations, median <= 20, '
              'median solve <= 20 ms with HPIPM): '
              + ('met.' if not missed else '**not met**: ' + '; '.join(missed) + '.'),
              '', 'A failed QP or line search stops the solve with that status and keeps the '
              'last accepted iterate; it is counted at the cap above.', '']
    if 'reference' in r['dq']:
        _sqp_reference_lines(lines, r, solvers[0])
    _figure(lines, figures, out, 'sqp_iterations.png', 'SQP iterations')


def _sqp_targets_missed(r, solvers):
    """The sqp-iterations targets of issue 13 that the results miss, as phrases."""
    missed = []
    for c in common.CONTROLLERS:
        for q in solvers:
            row, label = r[c][q], f'{common.LABELS[c]} with {q}'
            if row['converged'] != row['trials']:
                missed.append(f'{label} converged from {row["converged"]}/{row["trials"]}')
            if row['median'] is None or row['median'] > 20:
                missed.append(f'{label} median {_f(row["median"], 1)} iterations > 20')
        hpipm = r[c].get('hpipm')
        if hpipm and hpipm['solve_ms']['median'] > 20.0:
            missed.append(f'{common.LABELS[c]}\'s median solve with HPIPM '
                          f'{hpipm["solve_ms"]["median"]:.1f} ms > 20 ms')
    return missed


def _sqp_reference_lines(lines, r, qp_solver):
    """The IPOPT reference of ``sqp-iterations`` and what it says about the Gauss-Newton SQP."""
    from dq_nmpc_ros.experiments.sqp_iterations import cost_above_reference
    rows = []
    for c in common.CONTROLLERS:
        ref = r[c]['reference']
        above = common.summary(cost_above_reference(r, c, qp_solver))
        rows.append([common.LABELS[c], common.mean_std(ref['iterations'], 1),
                     _f(ref['iterations']['median'], 1), _f(ref['iterations']['max'], 0),
                     f'{ref["converged"]}/{ref["trials"]}', ref['statuses'],
                     f'{ref["repelling"]}/{ref["trials"]}',
                     f'{_f(ref["growth_summary"]["min"], 2)} / '
                     f'{_f(ref["growth_summary"]["median"], 2)}',
                     _f(above['median'], 2), _f(above['max'], 1)])
    dq, base = r['dq']['reference'], r['baseline']['reference']
    fewer = dq['iterations']['median'] < base['iterations']['median']
    guess = GUESS_WORDS[r['settings'].get('initial_guess', 'hover')]
    lines += [
        '### Reference: the same NLP solved by IPOPT with the exact Hessian', '',
        'Each pose\'s NLP (the same dynamics, residuals, weights and bounds, built from the '
        'linearization\'s own stage model: `controllers/reference_nlp.py`) solved by CasADi\'s '
        f'IPOPT with the exact Hessian of the Lagrangian (tolerance 1e-9) from the same {guess}. '
        'Then a Gauss-Newton SQP is started at IPOPT\'s solution and takes full steps: '
        '"growth" is the median ratio of successive step sizes. Above 1 the solution **repels** '
        'the full-step Gauss-Newton iteration: the second-order terms it neglects (residual '
        'times curvature, and the multipliers times the dynamics\' curvature, large at these '
        'errors) outweigh JᵀJ, so each full step overshoots. A Gauss-Newton SQP then stays '
        'near the solution with steps that do not vanish, and no line search on cost and '
        'infeasibility cures that; Newton steps (the `exact` Hessian) converge there. The last '
        f'two columns compare the SQP\'s final cost with IPOPT\'s ({qp_solver}).', '',
        common.markdown_table(
            ['', 'IPOPT iterations mean ± std', 'median', 'max', 'converged', 'statuses',
             'optimum repels Gauss-Newton', 'growth min / median',
             'SQP cost above IPOPT, median %', 'max %'], rows), '',
        f'- With the exact Hessian, DQ-NMPC needs a median {dq["iterations"]["median"]:.0f} '
        f'IPOPT iterations, the baseline {base["iterations"]["median"]:.0f}: '
        + ('DQ-NMPC needs fewer, **as the paper says**.' if fewer else
           '**DQ-NMPC does not need fewer** (the paper\'s claim is not reproduced by IPOPT '
           'either).'),
        f'- On {dq["repelling"] + base["repelling"]} of the {dq["trials"] + base["trials"]} '
        'poses the optimum repels full Gauss-Newton steps. (A cost slightly below IPOPT\'s: '
        'the SQP\'s last iterate is feasible only to the tolerance; a cost well above it: '
        'another local minimum, or a solve that did not converge.)',
        '']
