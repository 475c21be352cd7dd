"""Shared machinery of the experiments: JSON, progress, process pool, tables, machine info.

- :func:`write_json`: strict JSON (non-finite floats become ``null``, numpy types become
  Python numbers).
- :func:`progress_bar`: a tqdm progress bar on stderr (sparse when not a terminal).
- :func:`run_trials`: map a top-level worker over picklable tasks, in this process
  (``jobs <= 1``) or in a spawn-safe ``ProcessPoolExecutor``. Workers build each
  controller once (:func:`get_controller` caches them per process) and reuse it, and end
  when the run that started them is killed (:func:`exit_with_parent`).
- :func:`format_table`: plain-text tables for the summaries.
- :func:`cpu_model`, :func:`machine_info`, :func:`speed_probe_ms`, :func:`steal_fraction`:
  what the numbers were measured on.
- :class:`CachedSource`: a trajectory source that memoizes its flat outputs, so
  repeated flights along one trajectory do not re-evaluate it.

Every experiment uses one weight set per controller: the defaults of
:class:`~dq_nmpc_ros.controllers.config.ControllerConfig` (:func:`controller_config`).
"""

import concurrent.futures
import json
import math
import multiprocessing
import os
import platform
import sys
import threading
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from dq_nmpc_ros.controllers.config import POSE_ERROR_BRANCHES, ControllerConfig
from dq_nmpc_ros.trajectories.base import TrajectorySource
from dq_nmpc_ros.vehicles.config import load_vehicle

#: The vehicle of every experiment (the paper's, config/vehicles/paper_quad.yaml).
VEHICLE_NAME = 'paper_quad'
CONTROLLERS = ('dq', 'baseline')
#: The disturbance estimator's switch in the experiments (``--estimator``).
ESTIMATOR_CHOICES = ('off', 'on')
#: Display names.
LABELS = {'dq': 'DQ-NMPC', 'baseline': 'Baseline'}

_VEHICLES = {}
_CONTROLLERS = {}


# --- configuration and cached objects -----------------------------------------------------
def vehicle():
    """The experiments' :class:`~dq_nmpc_ros.vehicles.config.VehicleConfig` (cached)."""
    if VEHICLE_NAME not in _VEHICLES:
        _VEHICLES[VEHICLE_NAME] = load_vehicle(VEHICLE_NAME)
    return _VEHICLES[VEHICLE_NAME]


def controller_config(controller_type, estimator=None, **options):
    """``ControllerConfig`` defaults for ``controller_type``, with solver ``options`` replaced.

    Only solver options (horizon, QP solver, SQP switches) may be passed; the
    weights are always the defaults (ValueError if a weight set is passed).
    ``estimator``: 'on' / 'off' switches the disturbance estimator (None: the default,
    the estimator's tuning is always the default).
    """
    if controller_type not in CONTROLLERS:
        raise ValueError(f'controller must be one of {CONTROLLERS}, got {controller_type!r}')
    for name in options:
        if name in ('dq', 'baseline', 'disturbance'):
            raise ValueError(f'experiments use the default weights; got an override of {name!r}')
    config = ControllerConfig(controller_type=controller_type, **options)
    if estimator is not None:
        if estimator not in ESTIMATOR_CHOICES:
            raise ValueError(f'estimator must be one of {ESTIMATOR_CHOICES}, got {estimator!r}')
        config = config.replace(disturbance__enabled=estimator == 'on')
    return config


def blasfeo_build(qp):
    """(name, reason) of the BLASFEO build a controller's QP back end ``qp`` runs HPIPM on.

    (None, 'not HPIPM') for DAQP and the other solvers; CasADi's conic interface runs the
    generic build (its reason: the direct binding's absence, see
    :mod:`dq_nmpc_ros.controllers.hpipm_build`).
    """
    from dq_nmpc_ros.controllers import hpipm_build
    name = getattr(qp, 'blasfeo_build', None)
    if name is None:
        return None, 'not HPIPM'
    build = getattr(qp.primary, 'build', None)
    if build is not None:
        return build.name, build.reason
    return name, f'CasADi\'s conic interface; the direct binding\'s: {hpipm_build.select().reason}'


def get_controller(config, arena=None):
    """An :class:`~dq_nmpc_ros.controllers.nmpc.NmpcController` for ``config``, built once.

    Cached per process by the (hashable, frozen) config and ``arena`` (an
    :class:`~dq_nmpc_ros.mission.arena.Arena` or None); ``reset()`` it before a flight.
    """
    from dq_nmpc_ros.controllers.nmpc import NmpcController
    key = config if arena is None else (config, arena)
    if key not in _CONTROLLERS:
        _CONTROLLERS[key] = NmpcController(config, vehicle(), arena=arena)
    return _CONTROLLERS[key]


class CachedSource(TrajectorySource):
    """``source`` with its flat outputs memoized by time (rounded to 1 µs).

    Closed loops sample the same stage times again and again (the horizon grid
    slides by the control period); memoizing skips re-evaluating the source.
    """

    def __init__(self, source, max_entries=200000):
        self.source = source
        self._cache = {}
        self._max_entries = max_entries

    @property
    def duration_s(self):
        """The wrapped source's duration (s)."""
        return self.source.duration_s

    def flat_output(self, t):
        """The wrapped source's flat output at ``t`` (s), from the cache when possible."""
        key = round(float(t) * 1e6)
        value = self._cache.get(key)
        if value is None:
            value = self.source.flat_output(t)
            if len(self._cache) < self._max_entries:
                self._cache[key] = value
        return value


# --- numbers --------------------------------------------------------------------------------
def finite_or_none(value):
    """``float(value)`` if finite, else None (JSON has no NaN)."""
    value = float(value)
    return value if math.isfinite(value) else None


def summary(values):
    """``{'mean', 'std', 'median', 'max', 'min', 'count'}`` of the finite ``values``."""
    values = np.asarray([v for v in np.asarray(values, dtype=float).reshape(-1)
                         if math.isfinite(v)])
    if not values.size:
        nan = float('nan')
        return {'mean': nan, 'std': nan, 'median': nan, 'max': nan, 'min': nan, 'count': 0}
    return {'mean': float(np.mean(values)), 'std': float(np.std(values)),
            'median': float(np.median(values)), 'max': float(np.max(values)),
            'min': float(np.min(values)), 'count': int(values.size)}


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return finite_or_none(value)
    return value


def to_json(data):
    """Strict-JSON text of ``data`` (numpy values converted; NaN and inf become null)."""
    return json.dumps(_jsonable(data), indent=2, allow_nan=False)


def write_json(path, data):
    """Write ``data`` to ``path`` as strict JSON (creating the folder); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(to_json(data) + '\n')
    return path


# --- progress and the process pool ------------------------------------------------------
def progress_bar(total, label='', stream=None):
    """A :class:`tqdm.tqdm` bar for ``total`` items on ``stream`` (default stderr).

    On a terminal it redraws in place; elsewhere (CI, a log file) it writes in ASCII at most
    every 30 s, so a log gets a few lines instead of one per item. Nothing for ``total <= 0``.
    """
    stream = sys.stderr if stream is None else stream
    tty = bool(getattr(stream, 'isatty', lambda: False)())
    return tqdm(total=total, desc=label, file=stream, ascii=not tty,
                mininterval=0.1 if tty else 30.0, disable=total <= 0)


def run_trials(worker, tasks, jobs=1, label=''):
    """``[worker(task) for task in tasks]``, over ``jobs`` processes, with a progress bar.

    ``worker`` must be a top-level (picklable) function and the tasks picklable;
    the pool uses the spawn start method, so workers import the package afresh
    and build their controllers once each (see :func:`get_controller`). Results
    come back in task order.
    """
    tasks = list(tasks)
    if jobs is None or jobs < 1:
        raise ValueError(f'jobs must be >= 1, got {jobs}')
    progress = progress_bar(len(tasks), label)
    results = [None] * len(tasks)
    try:
        if jobs == 1 or len(tasks) <= 1:
            for i, task in enumerate(tasks):
                results[i] = worker(task)
                progress.update()
            return results
        context = multiprocessing.get_context('spawn')
        with concurrent.futures.ProcessPoolExecutor(max_workers=min(jobs, len(tasks)),
                                                    mp_context=context,
                                                    initializer=exit_with_parent,
                                                    initargs=(os.getpid(),)) as pool:
            futures = {pool.submit(worker, task): i for i, task in enumerate(tasks)}
            for future in concurrent.futures.as_completed(futures):
                results[futures[future]] = future.result()
                progress.update()
        return results
    finally:
        progress.close()


def exit_with_parent(parent_pid, poll_s=1.0):
    """Pool-worker initializer: end this process once ``parent_pid`` is gone.

    A run killed with SIGTERM or SIGKILL never shuts its pool down, and its workers would
    stay behind (idle, holding their memory). A daemon thread polls the parent's pid every
    ``poll_s`` seconds and exits the worker (status 1) when the worker has been reparented.
    """
    def watch():
        while os.getppid() == parent_pid:
            time.sleep(poll_s)
        os._exit(1)

    threading.Thread(target=watch, name='exit-with-parent', daemon=True).start()


# --- tables -----------------------------------------------------------------------------------
def format_table(headers, rows, title=None):
    """Plain-text table: ``headers`` (list of str), ``rows`` (lists of str/numbers)."""
    cells = [[str(h) for h in headers]] + [[_cell(c) for c in row] for row in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(headers))]
    lines = [] if title is None else [title]
    lines.append('  '.join(c.ljust(w) for c, w in zip(cells[0], widths)))
    lines.append('  '.join('-' * w for w in widths))
    lines += ['  '.join(c.ljust(w) for c, w in zip(row, widths)) for row in cells[1:]]
    return '\n'.join(lines)


def markdown_table(headers, rows):
    """The same table in GitHub markdown."""
    lines = ['| ' + ' | '.join(str(h) for h in headers) + ' |',
             '|' + '|'.join('---' for _ in headers) + '|']
    lines += ['| ' + ' | '.join(_cell(c) for c in row) + ' |' for row in rows]
    return '\n'.join(lines)


def _cell(value):
    if value is None:
        return '-'
    if isinstance(value, float):
        if not math.isfinite(value):
            return '-'
        return f'{value:.4g}'
    return str(value)


def mean_std(stats, digits=3):
    """``'m ± s'`` of a ``{'mean', 'std'}`` dict."""
    if stats is None or stats.get('mean') is None or not math.isfinite(stats['mean']):
        return '-'
    return f'{stats["mean"]:.{digits}f} ± {stats["std"]:.{digits}f}'


# --- machine --------------------------------------------------------------------------------
def cpu_model():
    """The CPU model string from /proc/cpuinfo (or platform.processor())."""
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.lower().startswith('model name'):
                return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or 'unknown'


def speed_probe_ms(repeats=5):
    """Median wall time (ms) of a fixed single-threaded workload, over ``repeats`` runs.

    A Python loop of 200 000 float operations plus 200 small numpy products: about what
    one control step spends its time on. Machines of the same CPU model can differ by
    a factor of two or more (a host that shares its cores); this number lets two runs
    of the report be compared.
    """
    matrix = np.random.default_rng(0).standard_normal((20, 20))
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        total = 0.0
        for i in range(200_000):
            total += i * 0.5
        product = matrix
        for _ in range(200):
            product = np.tanh(product @ matrix)
        times.append(time.perf_counter() - started)
    return float(np.median(times) * 1e3)


def cpu_times():
    """The machine's cumulative CPU times (s) from /proc/stat, or None where there is none.

    -> dict with ``busy``, ``idle`` and ``steal`` (time the host gave to other guests).
    """
    try:
        fields = Path('/proc/stat').read_text().splitlines()[0].split()[1:]
        ticks = [int(value) for value in fields]
    except (OSError, IndexError, ValueError):
        return None
    hz = os.sysconf('SC_CLK_TCK') if hasattr(os, 'sysconf') else 100
    idle = ticks[3] + (ticks[4] if len(ticks) > 4 else 0)
    steal = ticks[7] if len(ticks) > 7 else 0
    return {'busy': (sum(ticks[:8]) - idle - steal) / hz, 'idle': idle / hz, 'steal': steal / hz}


def steal_fraction(before, after):
    """Share of the CPU time between two :func:`cpu_times` readings that the host took.

    A virtual machine's "steal"; None if either reading is missing or no time passed.
    """
    if not before or not after:
        return None
    spans = {key: after[key] - before[key] for key in ('busy', 'idle', 'steal')}
    total = sum(spans.values())
    return spans['steal'] / total if total > 0 else None


def machine_info():
    """Dict: CPU model, cores, load, OS, Python, numpy, CasADi, BLAS threads, speed.

    BLAS threads: ``OPENBLAS_NUM_THREADS`` (the experiments package sets 1).

    The speed is :func:`speed_probe_ms`, with the :func:`cpu_times` beside it.
    """
    import casadi
    try:
        load = list(os.getloadavg())
    except OSError:
        load = None
    return {'cpu': cpu_model(), 'cores': os.cpu_count(), 'load_average': load,
            'platform': platform.platform(), 'python': platform.python_version(),
            'numpy': np.__version__, 'casadi': casadi.__version__,
            'blas_threads': os.environ.get('OPENBLAS_NUM_THREADS'),
            'speed_probe_ms': speed_probe_ms(), 'cpu_times': cpu_times()}


# --- plotting and arguments ---------------------------------------------------------------
def pyplot():
    """matplotlib.pyplot with the non-interactive Agg backend."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def save_figure(figure, path):
    """Save ``figure`` to ``path`` (PNG, folder created) and close it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=110, bbox_inches='tight')
    pyplot().close(figure)
    return path


def add_common_arguments(parser, jobs=True, plot=True, seed=0):
    """Add ``--seed``, ``--json`` and (optionally) ``--jobs`` and ``--plot`` to ``parser``."""
    parser.add_argument('--seed', type=int, default=seed, help='random seed (default %(default)s)')
    parser.add_argument('--json', metavar='FILE', help='write the results as JSON to FILE')
    if jobs:
        parser.add_argument('--jobs', type=positive_int, default=1,
                            help='worker processes (default %(default)s)')
    if plot:
        parser.add_argument('--plot', metavar='FILE.png', help='write a figure to FILE.png')


def add_pose_error_branch_argument(parser):
    """Add ``--pose-error-branch`` (DQ-NMPC's ControllerConfig.pose_error_branch)."""
    parser.add_argument('--pose-error-branch', choices=POSE_ERROR_BRANCHES,
                        default=ControllerConfig.pose_error_branch,
                        help="DQ-NMPC's pose-error branch (default "
                             f'{ControllerConfig.pose_error_branch}; controllers/dq_ocp.py)')


def config_options(task, fields):
    """The ControllerConfig fields a task sets: ``{fields[key]: task[key]}`` for its keys."""
    return {name: task[key] for key, name in fields.items() if key in task}


def positive_int(text):
    """Argument type: an integer >= 1."""
    value = int(text)
    if value < 1:
        raise ValueError(f'must be >= 1, got {value}')
    return value


def positive_float(text):
    """Argument type: a finite float > 0."""
    value = float(text)
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f'must be a positive number, got {text!r}')
    return value


# --- flights -----------------------------------------------------------------------------------
#: Tracking metrics skip the first second (start offsets, the first SQP solve).
METRICS_AFTER_S = 1.0
INPUT_MODES = ('rates_thrust', 'wrench')


def ideal_plant_config(input_mode='rates_thrust', **fields):
    """``PlantConfig`` of the ideal model: the controller's rigid body, no motor lag.

    ``fields`` (mismatch, disturbances, noise, seed) are set on top. In
    ``rates_thrust`` mode the PX4-like rate loop stays in the loop.
    """
    from dq_nmpc_ros.simulation.config import PlantConfig
    return PlantConfig(input_mode=input_mode, motor_time_constant_s=0.0, **fields)


def reference_state(source, time_s=0.0):
    """Newton-Euler state (13,) of ``source``'s full reference at ``time_s`` (s)."""
    from dq_nmpc_ros.trajectories.flatness import sample_reference
    start = sample_reference(source, [time_s], vehicle())
    return np.concatenate([start.position[0], start.velocity[0], start.rotation[0],
                           start.body_rates[0]])


def status_counts(statuses):
    """``{status: count}`` of a list of step statuses."""
    counts = {}
    for status in statuses:
        counts[status] = counts.get(status, 0) + 1
    return counts


def fly(config, source, plant_config, duration_s, control_rate_hz=100.0, initial_state=None,
        arena=None, wrap=None):
    """Fly ``source`` with the controller of ``config`` on a plant; -> ClosedLoopResult.

    ``arena``: the controller's arena (None: none); ``wrap``: a callable that returns what
    flies in place of the controller (e.g. one that records its predictions), or None.
    """
    from dq_nmpc_ros.simulation.closed_loop import run_closed_loop
    from dq_nmpc_ros.simulation.plant import Plant
    # The estimator learns what the plant applies: torque (wrench) or rates (rate loop).
    config = config.replace(disturbance__input_mode=plant_config.input_mode)
    controller = get_controller(config, arena)
    if wrap is not None:
        controller = wrap(controller)
    plant = Plant(vehicle(), plant_config)
    return run_closed_loop(controller, source, plant, duration_s, control_rate_hz,
                           initial_state=initial_state)
