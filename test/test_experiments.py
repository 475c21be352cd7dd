"""Small versions of every experiment subcommand: outputs parse, keys are stable, values sane."""

import io
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from dq_nmpc_ros.algebra import quat_exp
from dq_nmpc_ros.experiments import common, regulation, robustness, sqp_iterations
from dq_nmpc_ros.experiments.__main__ import main, run_command

CHECKOUT = Path(__file__).resolve().parent.parent


def _run(tmp_path, argv, name='out.json'):
    path = tmp_path / name
    run_command([*argv, '--json', path], quiet=True)
    return json.loads(path.read_text())


def _finite(*values):
    return all(v is not None and math.isfinite(v) for v in values)


def test_track_circle_keys_and_accuracy(tmp_path):
    out = _run(tmp_path, ['track', '--controller', 'dq', '--trajectory', 'circle', '--v-max', '2',
                          '--duration', '2', '--plot', tmp_path / 'track.png'])
    for key in ('controller', 'trajectory', 'v_max', 'pos_rmse_m', 'ori_rmse_rad', 'du_rate',
                'step_ms', 'converged'):
        assert key in out
    assert out['controller'] == 'dq' and out['trajectory'] == 'circle' and out['v_max'] == 2.0
    assert set(out['step_ms']) == {'p50', 'p90', 'p99', 'max'}
    assert out['converged'] is True
    assert 0.0 <= out['pos_rmse_m'] < 0.05 and 0.0 <= out['ori_rmse_rad'] < 0.1
    assert len(out['du_rate']) == 2 and all(v > 0.0 for v in out['du_rate'])
    assert (tmp_path / 'track.png').stat().st_size > 1000
    # Which BLASFEO build HPIPM ran on, and why (the aarch64 smoke flight prints it).
    from dq_nmpc_ros.controllers import hpipm_build
    chosen = hpipm_build.select()
    assert (out['blasfeo_build'], out['blasfeo_reason']) == (chosen.name, chosen.reason)


def test_solve_time_keys_and_order(tmp_path):
    out = _run(tmp_path, ['solve-time', '--controller', 'baseline', '--horizon-steps', '20',
                          '--steps', '40', '--warmup', '20'])
    for key in ('controller', 'horizon_steps', 'qp_solver', 'steps', 'step_ms',
                'linearization_ms', 'qp_ms', 'cpu'):
        assert key in out
    assert out['controller'] == 'baseline' and out['horizon_steps'] == 20
    assert out['qp_solver'] == 'hpipm' and out['steps'] == 40
    s = out['step_ms']
    assert 0.0 < s['p50'] <= s['p90'] <= s['p99'] <= s['max']
    # The parts of a step cannot take longer than the step.
    assert out['linearization_ms']['p50'] + out['qp_ms']['p50'] <= s['max']
    assert isinstance(out['cpu'], str) and out['cpu']
    # The Lissajous' QPs have no active bound: the Riccati recursion solves them, HPIPM not.
    assert out['riccati_first'] and out['riccati_first_qps'] == out['rti_steps'] == 40
    assert out['trajectory'] == 'lissajous' and out['v_max_m_s'] == 4.68
    assert out['arena'] is None
    # NaN (null): no QP went to HPIPM.
    assert out['hpipm_iterations'] == {'p50': None, 'p99': None, 'max': 0, 'hpipm_qps': 0,
                                       'riccati_first_qps': 40}
    assert out['hpipm_us_per_iteration'] == {'p50': None, 'p99': None}
    hpipm = _run(tmp_path, ['solve-time', '--controller', 'baseline', '--steps', '40',
                            '--warmup', '20', '--no-riccati-first'])
    assert not hpipm['riccati_first'] and hpipm['riccati_first_qps'] == 0
    iterations = hpipm['hpipm_iterations']
    assert 1 <= iterations['p50'] <= iterations['max'] <= 50
    assert out['blasfeo_build'] in ('x64-haswell', 'armv8a-cortex-a57', 'generic')
    assert out['blasfeo_reason']
    generic = _run(tmp_path, ['solve-time', '--controller', 'baseline', '--steps', '20',
                              '--warmup', '5', '--hpipm-build', 'generic'])
    assert generic['blasfeo_build'] == 'generic' and generic['blasfeo_reason'] == 'requested'
    # DAQP has no BLASFEO build: the run still reports (the report's DAQP row once raised).
    daqp = _run(tmp_path, ['solve-time', '--controller', 'dq', '--qp-solver', 'daqp',
                           '--steps', '10', '--warmup', '5'])
    assert daqp['qp_solver'] == 'daqp' and daqp['blasfeo_build'] is None
    assert daqp['blasfeo_reason'] == 'not HPIPM' and daqp['step_ms']['p50'] > 0.0


def test_solve_time_on_the_aggressive_lissajous_reports_hpipm_per_iteration(tmp_path):
    # 1.0-1.2 s into the 13.66 m/s Lissajous' ramp: bounds are active, HPIPM runs.
    out = _run(tmp_path, ['solve-time', '--trajectory', 'aggressive', '--controller',
                          'baseline', '--steps', '20', '--warmup', '100'])
    assert out['trajectory'] == 'aggressive' and out['v_max_m_s'] == 13.66
    assert out['steps'] == out['rti_steps'] == 20 and not out['diverged']
    iterations = out['hpipm_iterations']
    assert iterations['hpipm_qps'] + iterations['riccati_first_qps'] == 20
    assert iterations['riccati_first_qps'] == out['riccati_first_qps']
    assert iterations['hpipm_qps'] >= 10
    assert 1 <= iterations['p50'] <= iterations['p99'] <= iterations['max'] <= 50
    per = out['hpipm_us_per_iteration']
    assert set(per) == {'p50', 'p99'} and 0.0 < per['p50'] <= per['p99']
    # Per iteration is the QP time (ms -> µs) over the iterations, on the steps HPIPM ran
    # (most of these): at most the slowest QP's time, and times the typical iteration count
    # near the typical QP time (a factor 4: the percentiles are of different step sets).
    assert per['p50'] <= 1e3 * out['qp_ms']['max']
    typical = per['p50'] * iterations['p50'] / (1e3 * out['qp_ms']['p50'])
    assert 0.25 < typical < 4.0, typical
    with pytest.raises(SystemExit):
        _run(tmp_path, ['solve-time', '--trajectory', 'circle'])


def test_regulation_in_a_process_pool(tmp_path):
    # The real command line, in a subprocess, with two spawned workers.
    path = tmp_path / 'regulation.json'
    plot = tmp_path / 'regulation.png'
    env = dict(os.environ, PYTHONPATH=str(CHECKOUT))
    result = subprocess.run(
        [sys.executable, '-m', 'dq_nmpc_ros.experiments', 'regulation', '--trials', '2',
         '--duration', '5', '--jobs', '2', '--seed', '3', '--json', str(path), '--plot',
         str(plot)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stderr[-3000:]
    assert 'regulation: 100%' in result.stderr and '4/4' in result.stderr  # the progress bar
    assert 'DQ-NMPC' in result.stdout and 'Baseline' in result.stdout
    out = json.loads(path.read_text())
    assert set(out['controllers']) == {'dq', 'baseline'}
    for summary in out['controllers'].values():
        for key in ('trials', 'converged', 'final_pos_err_m', 'final_ori_err_rad',
                    'settling_time_s', 'kkt'):
            assert key in summary
        # The counts agree with the per-trial list of failures.
        assert summary['trials'] == 2
        assert summary['converged'] + len(summary['not_converged']) == 2
        assert summary['diverged'] <= len(summary['not_converged'])
        assert sorted(t['index'] for t in summary['not_converged']) == \
            sorted({t['index'] for t in summary['not_converged']})
        assert set(summary['kkt']) == {'stationarity', 'equality', 'inequality',
                                       'complementarity'}
        # From up to 6.9 m and π rad, 5 s of control must bring the vehicle close.
        assert 0.0 <= summary['final_pos_err_m']['max'] < 0.5
        assert 0.0 <= summary['final_ori_err_rad']['max'] < 0.5
        if summary['converged']:
            assert 0.0 <= summary['settling_time_s']['max'] <= 4.0
        # The slowest converged trials, slowest first, with their settling times.
        slowest = summary['slowest']
        assert len(slowest) == summary['converged']
        assert [t['settling_time_s'] for t in slowest] == sorted(
            (t['settling_time_s'] for t in slowest), reverse=True)
        if slowest:
            assert slowest[0]['settling_time_s'] == summary['settling_time_s']['max']
        if summary['converged'] == 2:  # converged: inside 5 cm and 0.05 rad at the end
            assert summary['final_pos_err_m']['max'] < regulation.POSITION_TOLERANCE_M
            assert summary['final_ori_err_rad']['max'] < regulation.ANGLE_TOLERANCE_RAD
    # The paper's claim (DQ-NMPC converges from every pose); these two settle in about 2 s.
    assert out['controllers']['dq']['converged'] == 2, out['controllers']['dq']['not_converged']
    assert plot.stat().st_size > 1000
    assert (tmp_path / 'regulation_kkt.png').stat().st_size > 1000


def _regulation_task(controller, position, angle, duration_s, index=0):
    axis = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    return {'controller': controller, 'index': index, 'position': np.asarray(position, float),
            'rotation': quat_exp(axis * angle), 'angle': angle, 'duration_s': duration_s,
            'control_rate_hz': 50.0, 'input_mode': 'wrench', 'seed': index,
            'line_search': True, 'sqp_hessian': 'exact', 'initial_guess': 'interpolated'}


@pytest.mark.parametrize('controller', ['dq', 'baseline'])
def test_regulation_trial_outcomes(controller):
    """Both outcomes of the convergence criterion, and a summary that counts them."""
    # Small offsets (seeded draw: within 0.3 m and 0.3 rad): both controllers settle in 1.1 s.
    rng = np.random.default_rng(11)
    small = [regulation._trial(_regulation_task(controller, rng.uniform(-0.3, 0.3, 3),
                                                float(rng.uniform(0.0, 0.3)), 3.0, index))
             for index in range(2)]
    for trial in small:
        assert trial['converged'] and not trial['diverged'], trial['final_pos_err_m']
        assert trial['final_pos_err_m'] < regulation.POSITION_TOLERANCE_M
        assert trial['final_ori_err_rad'] < regulation.ANGLE_TOLERANCE_RAD
        assert 0.0 <= trial['settling_time_s'] <= 3.0 - regulation.HOLD_S
    # 4.1 m and 1 rad away with 0.5 s to go (settling from there takes about 2 s): still far
    # off at the end, so not converged (nor diverged), and listed as such.
    far = regulation._trial(_regulation_task(controller, (4.0, 0.0, 1.0), 1.0, 0.5, index=7))
    assert not far['converged'] and not far['diverged'] and far['final_pos_err_m'] > 1.0
    assert math.isnan(far['settling_time_s'])
    summary = regulation.summarize([*small, far])
    assert (summary['trials'], summary['converged'], summary['diverged']) == (3, 2, 0)
    assert [t['index'] for t in summary['not_converged']] == [7]
    assert summary['settling_time_s']['count'] == 2


def test_sqp_iterations_keys(tmp_path):
    out = _run(tmp_path, ['sqp-iterations', '--poses', '1', '--qp-solvers', 'hpipm',
                          '--max-iterations', '6', '--plot', tmp_path / 'sqp.png'])
    for controller in ('dq', 'baseline'):
        entry = out[controller]['hpipm']
        assert 'mean' in entry and 'std' in entry
        assert entry['trials'] == 1 and sum(entry['statuses'].values()) == 1
        assert entry['converged'] == entry['statuses'].get('ok', 0)
        assert all(1 <= n <= 6 for n in entry['iterations'])
        assert entry['median'] == (entry['iterations'][0] if entry['converged'] else 6)
        if entry['converged']:
            assert 1 <= entry['mean'] <= 6
        else:  # >= 3 m and >= 120° away: 6 iterations are not enough, and it says so
            assert entry['mean'] == 6  # failures counted at the cap
            assert entry['statuses'] in ({'max_iter': 1}, {'qp_failed': 1}, {'nonfinite': 1})
            if 'max_iter' in entry['statuses']:
                assert entry['iterations'] == [6]
    distance = out['settings']['initial_distance_m'][0]
    angle = out['settings']['initial_angle_rad'][0]
    assert distance >= 3.0 and math.radians(120.0) <= angle <= math.pi
    for controller in ('dq', 'baseline'):  # the IPOPT reference on the same pose
        reference = out[controller]['reference']
        assert reference['trials'] == 1 and reference['converged'] == 1, reference
        assert reference['statuses'] == {'Solve_Succeeded': 1}
        assert len(reference['gauss_newton_growth']) == 1 and reference['cost'][0] > 0.0
        assert reference['repelling'] == int(reference['gauss_newton_growth'][0] > 1.0)
        above = sqp_iterations.cost_above_reference(out, controller, 'hpipm')
        # 6 iterations from the same guess end above the optimum.
        assert len(above) == 1 and above[0] > 0.0
    settings = out['settings']
    assert (settings['hessian'], settings['initial_guess']) == ('exact', 'interpolated')
    assert all(0 <= out[c]['hpipm']['exact_steps'] <= 6 for c in ('dq', 'baseline'))


@pytest.mark.parametrize('controller', ['dq', 'baseline'])
def test_sqp_iterations_solve_reports_convergence_truthfully(controller):
    """A small offset converges below the tolerance; a large one capped at 2 iterations does
    not, and says so."""
    def task(position, angle, max_iterations):
        t = _regulation_task(controller, position, angle, 0.0)
        return {**t, 'qp_solver': 'hpipm', 'max_iterations': max_iterations,
                'tolerance': 1e-4, 'hessian': 'exact', 'guess': t['initial_guess']}

    easy = sqp_iterations._solve(task((0.2, -0.1, 0.3), 0.2, 50))
    assert easy['converged'] and easy['status'] == 'ok', easy
    assert 1 <= easy['iterations'] < 50 and max(easy['kkt'].values()) < 1e-4
    hard = sqp_iterations._solve(task((3.0, -2.0, 3.0), 3.0, 2))
    assert not hard['converged'] and hard['status'] == 'max_iter', hard
    assert hard['iterations'] == 2 and max(hard['kkt'].values()) >= 1e-4


def test_robustness_keys_and_sanity(tmp_path):
    out = _run(tmp_path, ['robustness', '--seeds', '1', '--duration', '2', '--scenarios',
                          'ideal', 'mass', '--trajectories', 'circle', '--input-modes',
                          'rates_thrust', '--plot', tmp_path / 'rob.png'])
    entries = out['scenarios']
    for e in entries:
        for key in ('name', 'trajectory', 'controller', 'pos_rmse_m', 'ori_rmse_rad', 'du'):
            assert key in e
        assert set(e['pos_rmse_m']) == {'mean', 'std'} and len(e['du']) == 2
        assert _finite(e['pos_rmse_m']['mean'], e['ori_rmse_rad']['mean'], *e['du'])
    assert {e['trajectory'] for e in entries} == {'circle', 'both'}
    ideal = [e for e in entries if e['name'] == 'ideal']
    assert {e['controller'] for e in ideal} == {'dq', 'baseline'}
    assert all(e['pos_rmse_m']['mean'] < 0.1 for e in ideal)
    # +20 % mass the model does not know about sags the vehicle below the reference.
    for controller in ('dq', 'baseline'):
        heavy = [e for e in entries if e['name'] == 'mass' and e['controller'] == controller]
        light = [e for e in ideal if e['controller'] == controller]
        assert heavy[0]['pos_rmse_m']['mean'] > light[0]['pos_rmse_m']['mean']
    assert out['paper_input_mode'] == 'rates_thrust'
    # The table puts each measured row beside the paper's row of the same scenario, with
    # DQ-NMPC and the baseline in their own columns (ours from this run, the paper's from the
    # JSON's 'paper' block).
    rows = robustness.table_rows(out, 'rates_thrust')
    for name in ('ideal', 'mass'):
        labels = [row[0] for row in rows]
        ours, paper = rows[labels.index(robustness.SCENARIO_LABELS[name] + ' (here)'):][:2]
        assert paper[0].strip() == 'paper', rows
        for column, (controller, estimator) in enumerate(robustness.COLUMNS, start=1):
            mine = robustness.entry(out, name, controller, 'rates_thrust', estimator=estimator)
            assert ours[column] == (common.mean_std(mine['pos_rmse_m']) if mine else '-')
        for column, controller in ((1, 'dq'), (3, 'baseline')):  # the paper's: estimator off
            assert paper[column] == '%.3f ± %.3f' % tuple(
                out['paper'][name][controller]['pos_rmse_m'])


def test_aggressive_reports_both_outcomes(tmp_path):
    out = _run(tmp_path, ['aggressive', '--duration', '2', '--plot', tmp_path / 'agg.png'])
    assert set(out['controllers']) == {'dq', 'baseline'}
    for flight in out['controllers'].values():
        # 2 s of the 4 s start ramp (reference up to 4.6 m/s): every step solved, the whole
        # run flown, not diverged, and the reported outcome says exactly that.
        assert flight['statuses'] == {'ok': 200}
        assert flight['diverged'] is False and flight['diverged_at_s'] is None
        assert flight['flown_s'] == pytest.approx(1.99)
        assert flight['converged'] is True and flight['inside_arena'] is True
        assert flight['pos_rmse_m'] < 0.05
        assert flight['max_speed_m_s'] == pytest.approx(flight['reference_max_speed_m_s'],
                                                        rel=0.1)
        assert 0.0 <= flight['max_speed_m_s'] < 20.0
        assert flight['reference_max_speed_m_s'] <= 13.7
    assert (tmp_path / 'agg.png').stat().st_size > 1000


def test_cost_landscape_baseline_flattens(tmp_path):
    out = _run(tmp_path, ['cost-landscape', '--points', '37'])
    angles = out['angles_rad']
    assert len(angles) == 37 and angles[0] == 0.0 and abs(angles[-1] - math.pi) < 1e-12
    for controller in ('dq', 'baseline'):
        for axis in ('roll (x)', 'yaw (z)'):
            cost = out[controller][axis]['cost']
            assert cost[0] == pytest.approx(0.0, abs=1e-12)
            assert all(b > a for a, b in zip(cost, cost[1:]))
    ratio = out['slope_at_pi_over_max_slope']
    assert ratio['dq roll (x)'] > 0.9 and ratio['baseline roll (x)'] < 0.1


def test_report_writes_a_page(tmp_path):
    page = tmp_path / 'docs' / 'results.md'
    result = run_command(['report', '--only', 'cost-landscape', '--out', page,
                          '--json-dir', tmp_path / 'json'], quiet=True)
    text = page.read_text()
    assert '## Orientation cost' in text and '## Machine' in text
    assert common.cpu_model() in text
    assert 'speed probe before/after' in text and '(steal): ' in text
    assert '](figures/cost_landscape.png)' in text
    assert (tmp_path / 'docs' / 'figures' / 'cost_landscape.png').is_file()
    assert json.loads((tmp_path / 'json' / 'cost-landscape.json').read_text())['angles_rad']
    assert result['failures'] == {}
    assert 'Sections from an earlier run' not in text
    # --reuse: experiments outside --only come from their JSON of an earlier run.
    run_command(['sqp-iterations', '--poses', '1', '--qp-solvers', 'hpipm', '--max-iterations',
                 '3', '--json', tmp_path / 'json' / 'sqp-iterations.json'], quiet=True)
    run_command(['report', '--only', 'cost-landscape', '--reuse', '--out', page,
                 '--json-dir', tmp_path / 'json'], quiet=True)
    text = page.read_text()
    header = text.split('## Choices')[0]
    assert 'Sections from an earlier run' in header and 'sqp-iterations: ' in header
    assert 'cost-landscape: ' not in header  # rerun, not reused
    assert '## Orientation cost' in text and '## SQP iterations' in text
    assert '### Reference: the same NLP solved by IPOPT' in text


def test_bad_arguments_are_refused(capsys):
    with pytest.raises(SystemExit):
        main(['regulation', '--trials', '0'])
    with pytest.raises(SystemExit):
        main(['track', '--trajectory', 'spiral'])
    with pytest.raises(ValueError, match='weights'):
        common.controller_config('dq', dq=None)
    with pytest.raises(ValueError, match='jobs'):
        common.run_trials(abs, [1], jobs=0)


def test_speed_probe_and_steal():
    assert 0.0 < common.speed_probe_ms(repeats=1) < 10_000.0
    before = {'busy': 10.0, 'idle': 5.0, 'steal': 1.0}
    after = {'busy': 16.0, 'idle': 7.0, 'steal': 3.0}
    assert common.steal_fraction(before, after) == pytest.approx(2.0 / 10.0)
    assert common.steal_fraction(None, after) is None
    assert common.steal_fraction(before, before) is None
    times = common.cpu_times()
    assert times is None or (times['busy'] > 0.0 and times['steal'] >= 0.0)


def test_common_helpers():
    text = common.to_json({'a': float('nan'), 'b': [1, float('inf')], 'c': True})
    assert json.loads(text) == {'a': None, 'b': [1, None], 'c': True}
    stream = io.StringIO()
    progress = common.progress_bar(3, 'x', stream=stream)
    progress.update(2)
    progress.close()
    assert '2/3' in stream.getvalue() and stream.getvalue().endswith('\n')
    assert stream.getvalue().count('\r') <= 2  # not a terminal: no redraw per item
    assert common.run_trials(abs, [-3, 2, -1], jobs=1) == [3, 2, 1]
    table = common.format_table(['a', 'bb'], [[1.23456, 'x'], [float('nan'), None]])
    assert '1.235' in table and table.count('\n') == 3
    s = common.summary([1.0, 3.0, float('nan')])
    assert s['mean'] == 2.0 and s['count'] == 2


def test_report_names_the_slowest_regulation_trials():
    from dq_nmpc_ros.experiments import report_sections
    slow = {'slowest': [{'index': 504, 'initial_distance_m': 4.54, 'initial_angle_rad': np.pi / 2,
                         'settling_time_s': 4.16}]}
    line = report_sections._slowest_lines({'dq': slow, 'baseline': {'slowest': []}})[0]
    assert 'DQ-NMPC 504 (4.5 m, 90°: 4.16 s)' in line and 'Baseline' not in line
    assert report_sections._slowest_lines({'dq': {}, 'baseline': {}}) == []


_ORPHAN_SCRIPT = '''
import os, sys, time
from pathlib import Path
from dq_nmpc_ros.experiments import common

def hold(folder):
    Path(folder, str(os.getpid())).write_text('')
    time.sleep(120.0)
    return 0

if __name__ == '__main__':
    common.run_trials(hold, [sys.argv[1]] * 4, jobs=2)
'''


def _alive(pid):
    """Whether ``pid`` runs (a zombie left unreaped by a container's init counts as gone)."""
    try:
        return Path(f'/proc/{pid}/status').read_text().split('State:')[1].split()[0] != 'Z'
    except (FileNotFoundError, IndexError):
        return False


def test_pool_workers_end_when_their_run_is_killed(tmp_path):
    """SIGKILL the run (no pool shutdown): its two workers exit within seconds."""
    script = tmp_path / 'run.py'
    script.write_text(_ORPHAN_SCRIPT)
    folder = tmp_path / 'pids'
    folder.mkdir()
    run = subprocess.Popen([sys.executable, str(script), str(folder)], cwd=CHECKOUT)
    try:
        deadline = time.monotonic() + 60.0
        while len(list(folder.iterdir())) < 2 and time.monotonic() < deadline:
            time.sleep(0.1)
        workers = [int(path.name) for path in folder.iterdir()]
        assert len(workers) == 2 and all(_alive(pid) for pid in workers)
    finally:
        run.kill()
        run.wait()
    deadline = time.monotonic() + 10.0
    while any(_alive(pid) for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = [pid for pid in workers if _alive(pid)]
    for pid in left:
        os.kill(pid, 9)
    assert not left, f'workers {left} outlived their run'
