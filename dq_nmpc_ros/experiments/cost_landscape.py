"""``cost-landscape``: each formulation's orientation cost against the rotation angle.

Paper Fig. "comparison".

The costs are the OCPs' own stage residuals (``DqOcp.stage_error`` and
``BaselineOcp.stage_error``) with the default weights, evaluated for a
vehicle at the reference position, at rest, rotated by ``θ`` in [0, π] about
a body axis, and keeping only the attitude terms:

- DQ-NMPC: ``|½ φ|²_Q`` of the rotation part of ``Ln(q̂_d* ⊠ q̂)``: grows like ``θ²``;
- baseline: ``|sin(θ/2) n|²_Q`` of the short-way vector part of ``r_d* ⊗ r``:
  its slope ``∝ sin θ`` vanishes at π (the cost flattens).

The slopes are central differences of the costs.
"""

import numpy as np

from dq_nmpc_ros.algebra import quat_exp
from dq_nmpc_ros.controllers.ocp import hover_reference, make_ocp
from dq_nmpc_ros.experiments import common

NAME = 'cost-landscape'
HELP = 'orientation cost of each formulation against the rotation angle (Fig. comparison)'
AXES = {'roll (x)': (1.0, 0.0, 0.0), 'yaw (z)': (0.0, 0.0, 1.0)}
#: Rows of each stage residual that hold the attitude error.
ATTITUDE_ROWS = {'dq': slice(0, 3), 'baseline': slice(6, 9)}


def add_arguments(parser):
    """Arguments of ``cost-landscape``."""
    parser.add_argument('--points', type=common.positive_int, default=181)
    common.add_common_arguments(parser, jobs=False, plot=True)


def orientation_cost(controller_type, angle_rad, axis):
    """Attitude part of the stage cost of ``controller_type`` at a rotation error (rad)."""
    v = common.vehicle()
    ocp = make_ocp(common.controller_config(controller_type), v)
    ref = hover_reference(np.zeros(3), mass_kg=v.mass_kg, gravity=v.gravity_m_s2)[0]
    rotation = quat_exp(np.asarray(axis, dtype=float) * angle_rad)
    x_ne = np.concatenate([np.zeros(3), np.zeros(3), rotation, np.zeros(3)])
    x = np.asarray(ocp.from_ne_state(x_ne), dtype=float).reshape(-1)
    error = np.asarray(ocp.stage_error(x, ocp.hover_input(), ref), dtype=float).reshape(-1)
    rows = ATTITUDE_ROWS[controller_type]
    return float(np.sum(ocp.stage_weights()[rows] * error[rows] ** 2))


def run(args):
    """Costs and slopes over the angle grid, for both formulations and two axes."""
    if args.points < 3:
        raise ValueError(f'--points must be >= 3, got {args.points}')
    angles = np.linspace(0.0, np.pi, args.points)
    result = {'angles_rad': angles.tolist()}
    flattening = {}
    for c in common.CONTROLLERS:
        result[c] = {}
        for axis_name, axis in AXES.items():
            # Stay a hair below π: at exactly π the short-way sign is ambiguous.
            costs = np.array([orientation_cost(c, min(a, np.pi - 1e-9), axis) for a in angles])
            slopes = np.gradient(costs, angles)
            result[c][axis_name] = {'cost': costs.tolist(), 'slope': slopes.tolist()}
            flattening[f'{c} {axis_name}'] = float(slopes[-1] / np.max(slopes))
    result['slope_at_pi_over_max_slope'] = flattening
    return result


def table(result):
    """Normalized cost (by its value at π/2) and slope at selected angles."""
    angles = np.asarray(result['angles_rad'])
    picks = [int(np.argmin(np.abs(angles - np.radians(d)))) for d in (30, 60, 90, 120, 150, 180)]
    half = int(np.argmin(np.abs(angles - np.pi / 2)))
    rows = []
    for c in common.CONTROLLERS:
        for axis_name in AXES:
            costs = result[c][axis_name]['cost']
            rows.append([f'{common.LABELS[c]} {axis_name}']
                        + [f'{costs[i] / costs[half]:.3f}' for i in picks]
                        + [f'{result["slope_at_pi_over_max_slope"][f"{c} {axis_name}"]:.3f}'])
    title = ('cost-landscape: attitude cost / cost at 90°, default weights (paper Fig. '
             'comparison: the baseline\'s cost flattens at large errors)')
    return common.format_table(['', '30°', '60°', '90°', '120°', '150°', '180°',
                                'slope(π)/max slope'], rows, title)


def plot(result, path):
    """Cost normalized by its maximum, against the angle, both formulations and axes."""
    plt = common.pyplot()
    angles = np.degrees(result['angles_rad'])
    figure, axis = plt.subplots(figsize=(6, 4))
    styles = {'dq': '-', 'baseline': '--'}
    for c in common.CONTROLLERS:
        for axis_name in AXES:
            costs = np.asarray(result[c][axis_name]['cost'])
            axis.plot(angles, costs / np.max(costs), styles[c],
                      label=f'{common.LABELS[c]}, {axis_name}')
    axis.set_xlabel('rotation error θ (deg)')
    axis.set_ylabel('attitude cost / its maximum')
    axis.legend()
    common.save_figure(figure, path)
