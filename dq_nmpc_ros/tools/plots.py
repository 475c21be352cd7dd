"""Flight plots (matplotlib): a flight's bag, and a replay of it, in one figure.

:func:`plot_flight` draws, from a loaded :class:`~dq_nmpc_ros.tools.replay.bag_inputs.
FlightBag` (and optionally a :class:`~dq_nmpc_ros.tools.replay.offline.ReplayResult`), the
panels of :data:`PANELS` (axes titles), each labelled with units:

- ``Path``: the 3-D path (odometry; the true state of ``sim/ground_truth`` when recorded)
  and the reference (the windows' points, each until the next window), m, world ENU;
- ``Position error`` (m) and ``Attitude error`` (rad) over time: the odometry against the
  reference in force at each solved odometry (the replay's stage-0 reference; without a
  replay the newest window stamped at or before it);
- ``Thrust`` (N) and ``Body rates`` (rad/s, FLU) over time: the recorded commands (and the
  replayed ones, dashed) against the vehicle's bounds (dotted);
- ``Solve time`` (ms): the flight's (``controller/step``, else the diagnostics' per-step
  times at each window) and the replay's, against the budget (one odometry period);
- ``Disturbance estimate``: ``disturbance/estimate`` (force, N, body axes), else the
  replay's estimate (force, N, world).

Flight phases (``flight/state``) mark the time panels. Times are seconds from the first
odometry stamp. :func:`plot_flight_bag` reads a bag folder with the parameters the flight
ran with and draws it (the main job's ``out/flight.png``). No pyplot: the figure has its
own Agg canvas, so nothing global changes.
"""

import math
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from dq_nmpc_ros.simulation.metrics import orientation_errors, position_errors

PANELS = ('Path', 'Position error', 'Attitude error', 'Thrust', 'Body rates', 'Solve time',
          'Disturbance estimate')
AXES = ('x', 'y', 'z')
COLORS = ('tab:red', 'tab:green', 'tab:blue')
TIME_LABEL = 'time (s)'


def _reference_path(bag):
    """(K, 3) reference positions: each window's points until the next window's stamp."""
    windows = sorted((w for w in bag.windows if w[2] is not None), key=lambda w: w[1])
    parts = []
    for k, (_, stamp_s, window, _) in enumerate(windows):
        samples = window.samples
        until = windows[k + 1][1] if k + 1 < len(windows) else math.inf
        keep = (samples.time_s >= stamp_s) & (samples.time_s < until)
        parts.append(samples.position[keep])
    return np.concatenate(parts) if parts else np.zeros((0, 3))


def _tracking(bag, replay):
    """``(stamps (K,), positions (K, 3), rotations (K, 4), reference (K, 17))`` tracked."""
    if replay is not None:
        solved = [(c.stamp_s, c.reference) for c in replay.commands if c.kind != 'idle']
        stamps = [s for s, _ in solved]
        refs = np.array([r for _, r in solved]).reshape(-1, 17)
    else:
        windows = sorted((w for w in bag.windows if w[2] is not None), key=lambda w: w[1])
        starts = np.array([w[1] for w in windows])
        stamps, rows = [], []
        for odometry in bag.odometry:
            k = int(np.searchsorted(starts, odometry.stamp_s, side='right')) - 1
            if odometry.state is not None and k >= 0:
                stamps.append(odometry.stamp_s)
                rows.append(windows[k][2].at(np.array([odometry.stamp_s]))[0])
        refs = np.array(rows).reshape(-1, 17)
    states = [bag.odometry_index.find(s) for s in stamps]
    keep = [k for k, o in enumerate(states) if o is not None and o.state is not None]
    measured = np.array([states[k].state for k in keep]).reshape(-1, 13)
    return (np.array(stamps)[keep], measured[:, 0:3], measured[:, 6:10], refs[keep])


def _no_data(axes, text):
    axes.text(0.5, 0.5, text, transform=axes.transAxes, ha='center', va='center',
              color='gray')


def _phases(axes, bag, t0):
    """Mark the flight phases' changes (dotted lines, named)."""
    previous = None
    for bag_ns, phase in bag.phases:
        if phase == previous:
            continue
        previous = phase
        t = bag_ns * 1e-9 - t0
        axes.axvline(t, color='0.6', linestyle=':', linewidth=0.8)
        axes.text(t, 1.0, f' {phase}', transform=axes.get_xaxis_transform(), rotation=90,
                  va='top', ha='left', fontsize=7, color='0.4')


def _path_panel(axes, bag):
    reference = _reference_path(bag)
    measured = np.array([o.state[0:3] for o in bag.odometry if o.state is not None])
    if reference.size:
        axes.plot(*reference.T, color='black', linestyle='--', linewidth=1.0,
                  label='reference')
    if measured.size:
        axes.plot(*measured.T, color='tab:blue', linewidth=1.0,
                  label=f'odometry ({bag.odometry_topic})')
    truth = bag.truth[1]
    if truth.size:
        axes.plot(*truth[:, 0:3].T, color='tab:orange', linewidth=0.8, alpha=0.8,
                  label='true state')
    axes.set_xlabel('x (m)')
    axes.set_ylabel('y (m)')
    axes.set_zlabel('z (m)')
    axes.legend(loc='upper left', fontsize=7)


def _command_panels(thrust_axes, rates_axes, bag, replay, vehicle, t0):
    recorded = bag.setpoints
    if recorded:
        t = np.array([s.stamp_s for s in recorded]) - t0
        thrust_axes.plot(t, [s.thrust_n for s in recorded], color='tab:blue', linewidth=0.8,
                         label='recorded')
        rates = np.array([s.body_rates_rad_s for s in recorded])
        for k in range(3):
            rates_axes.plot(t, rates[:, k], color=COLORS[k], linewidth=0.8,
                            label=f'{AXES[k]} recorded')
    if replay is not None and replay.commands:
        t = np.array([c.stamp_s for c in replay.commands]) - t0
        thrust_axes.plot(t, [c.thrust_n for c in replay.commands], color='black',
                         linestyle='--', linewidth=0.8, label='replayed')
        rates = np.array([c.body_rates_rad_s for c in replay.commands])
        for k in range(3):
            rates_axes.plot(t, rates[:, k], color=COLORS[k], linestyle='--', linewidth=0.8,
                            alpha=0.7, label=f'{AXES[k]} replayed')
    for bound, name in ((vehicle.thrust_min_n, 'min'), (vehicle.thrust_max_n, 'max')):
        thrust_axes.axhline(bound, color='0.3', linestyle=':', linewidth=0.8)
        thrust_axes.annotate(f'thrust {name} {bound:g} N', (0.01, bound),
                             xycoords=('axes fraction', 'data'), fontsize=7, color='0.3')
    for k, bound in enumerate(vehicle.body_rate_max_rad_s):
        for sign in (-1.0, 1.0):
            rates_axes.axhline(sign * bound, color=COLORS[k], linestyle=':', linewidth=0.7)
    if not recorded and replay is None:
        _no_data(thrust_axes, 'no commands in the bag')
        _no_data(rates_axes, 'no commands in the bag')
    thrust_axes.set_ylabel('thrust (N)')
    rates_axes.set_ylabel('body rate (rad/s)')
    rates_axes.set_ylim(-1.1 * max(vehicle.body_rate_max_rad_s),
                        1.1 * max(vehicle.body_rate_max_rad_s))
    for axes in (thrust_axes, rates_axes):
        if axes.lines:
            axes.legend(loc='upper right', fontsize=7, ncol=2)


def _solve_panel(axes, bag, replay, t0, budget_ms):
    records = [(r.odom_stamp_s, r.solve_ms) for _, r in bag.steps
               if r.reference_kind != 'idle' and math.isfinite(r.solve_ms)]
    if records:
        t, ms = np.array(records).T
        axes.plot(t - t0, ms, '.', markersize=2, color='tab:blue', label='flight')
    else:
        windows = [(bag_ns * 1e-9, [float(v) for v in values.get('solve_ms_window', '')
                                    .split()])
                   for bag_ns, name, values in bag.diagnostics if name.endswith(': solver')]
        windows = [(t, ms) for t, ms in windows if ms]
        if windows:
            t = np.concatenate([[w[0]] * len(w[1]) for w in windows])
            axes.plot(t - t0, np.concatenate([w[1] for w in windows]), '.', markersize=2,
                      color='tab:blue', label='flight (per diagnostics window)')
    if replay is not None:
        solved = [(c.stamp_s, c.solve_ms) for c in replay.commands
                  if math.isfinite(c.solve_ms)]
        if solved:
            t, ms = np.array(solved).T
            axes.plot(t - t0, ms, '.', markersize=2, color='black', label='replay')
    if budget_ms is not None and math.isfinite(budget_ms):
        axes.axhline(budget_ms, color='tab:red', linestyle=':', linewidth=0.8,
                     label=f'budget {budget_ms:.3g} ms')
    if axes.lines:
        axes.set_yscale('log')
        axes.legend(loc='upper right', fontsize=7)
    else:
        _no_data(axes, 'no solve times in the bag')
    axes.set_ylabel('solve time (ms)')


def _disturbance_panel(axes, bag, replay, t0):
    stamps, force, _ = bag.disturbance
    if stamps.size:
        for k in range(3):
            axes.plot(stamps - t0, force[:, k], color=COLORS[k], linewidth=0.8,
                      label=f'{AXES[k]} (body)')
        axes.set_ylabel('force (N, body axes)')
    elif replay is not None and replay.commands:
        t = np.array([c.stamp_s for c in replay.commands]) - t0
        estimate = np.array([c.disturbance_force_n for c in replay.commands])
        for k in range(3):
            axes.plot(t, estimate[:, k], color=COLORS[k], linewidth=0.8,
                      label=f'{AXES[k]} (world, replay)')
        axes.set_ylabel('force (N, world)')
    else:
        _no_data(axes, 'no disturbance/estimate in the bag')
        axes.set_ylabel('force (N)')
    if axes.lines:
        axes.legend(loc='upper right', fontsize=7)


def plot_flight(bag, out_path=None, replay=None, title=None):
    """The flight figure (see the module docstring); saved to ``out_path`` when given.

    ``bag``: a loaded FlightBag; ``replay``: a ReplayResult of it or None. The format follows
    ``out_path``'s suffix (PNG, PDF, SVG). Returns the matplotlib Figure.
    """
    vehicle = bag.vehicle
    stamps = [o.stamp_s for o in bag.odometry]
    t0 = min(stamps) if stamps else bag.start_s()
    figure = Figure(figsize=(15, 13), layout='constrained')
    FigureCanvasAgg(figure)
    grid = figure.add_gridspec(4, 2)
    path_axes = figure.add_subplot(grid[0:2, 0], projection='3d')
    axes = {'Path': path_axes}
    for name, cell in (('Position error', grid[0, 1]), ('Attitude error', grid[1, 1]),
                       ('Thrust', grid[2, 0]), ('Body rates', grid[2, 1]),
                       ('Solve time', grid[3, 0]), ('Disturbance estimate', grid[3, 1])):
        axes[name] = figure.add_subplot(cell)
    for name, panel in axes.items():
        panel.set_title(name)
    _path_panel(path_axes, bag)
    t, positions, rotations, refs = _tracking(bag, replay)
    if t.size:
        axes['Position error'].plot(t - t0, position_errors(refs[:, 0:3], positions),
                                    color='tab:blue', linewidth=0.8)
        axes['Attitude error'].plot(t - t0, orientation_errors(refs[:, 6:10], rotations),
                                    color='tab:blue', linewidth=0.8)
    else:
        _no_data(axes['Position error'], 'no reference to compare with')
        _no_data(axes['Attitude error'], 'no reference to compare with')
    axes['Position error'].set_ylabel('position error (m)')
    axes['Attitude error'].set_ylabel('attitude error (rad)')
    _command_panels(axes['Thrust'], axes['Body rates'], bag, replay, vehicle, t0)
    budget = replay.summary['budget_ms'] if replay is not None else \
        1e3 / bag.odometry_rate_hz() if bag.odometry else None
    _solve_panel(axes['Solve time'], bag, replay, t0, budget)
    _disturbance_panel(axes['Disturbance estimate'], bag, replay, t0)
    for name in PANELS[1:]:
        axes[name].set_xlabel(TIME_LABEL)
        axes[name].grid(True, alpha=0.3)
        _phases(axes[name], bag, t0)
    heading = title or f'{Path(str(bag.path)).name}: {bag.config.nmpc.controller_type} NMPC'
    if replay is not None:
        summary = replay.summary
        heading += (f' | replay {summary["mode"]}, '
                    f'{"exact" if summary["exact"] else "approximate"}, '
                    f'{summary["commands_compared"]} commands compared')
    figure.suptitle(heading)
    if out_path is not None:
        Path(out_path).parent.mkdir(parents=True, exist_ok=True)
        figure.savefig(out_path, dpi=110)
    return figure


def plot_flight_bag(bag_dir, out_path, params=None, namespace='', odom_topic=None):
    """Read ``bag_dir`` with the flight's parameters and draw it to ``out_path``.

    ``params``: a parameter file over the bag's ``params.yaml``. Returns the Figure; raises
    ReplayError for a bag without odometry, BagError for a path that is not a bag.
    """
    from dq_nmpc_ros.tools.replay.offline import load_flight
    bag, _, _, _ = load_flight(bag_dir, params, None, namespace, odom_topic)
    return plot_flight(bag, out_path)
