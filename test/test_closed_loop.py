"""Offline closed loop: circle tracking, regulation from a large pose error, divergence, metrics.

The controllers are built once per module (the compiled linearization is cached on disk).
"""

import math

import numpy as np
import pytest

from dq_nmpc_ros.algebra import quat_from_axis_angle
from dq_nmpc_ros.controllers.config import ControllerConfig
from dq_nmpc_ros.controllers.nmpc import NmpcController
from dq_nmpc_ros.simulation import Plant, PlantConfig, hover_state
from dq_nmpc_ros.simulation.closed_loop import ClosedLoopResult, run_closed_loop
from dq_nmpc_ros.simulation.metrics import (
    orientation_errors, percentiles, position_errors, rmse, total_variation,
)
from dq_nmpc_ros.trajectories import Circle, Hover
from dq_nmpc_ros.vehicles import VehicleConfig

VEHICLE = VehicleConfig()


@pytest.fixture(scope='module')
def controllers():
    """One DQ-NMPC and one baseline controller with the default configuration."""
    return {name: NmpcController(ControllerConfig(controller_type=name), VEHICLE)
            for name in ('dq', 'baseline')}


# --- tracking ----------------------------------------------------------------------------------
@pytest.mark.parametrize('mode', ['rates_thrust', 'wrench'])
def test_dq_nmpc_tracks_a_circle(controllers, mode):
    source = Circle(1.0, 2.0, 1.0, (0.0, 0.0), ramp_s=0.0)
    duration = 4.0
    result = run_closed_loop(controllers['dq'], source, Plant(VEHICLE, PlantConfig(
        input_mode=mode)), duration, control_rate_hz=100.0)
    steps = int(duration * 100)
    assert len(result.time_s) == steps and result.states.shape == (steps, 13)
    np.testing.assert_allclose(np.diff(result.time_s), 0.01)
    assert not result.diverged
    assert set(result.statuses) == {'ok'}
    metrics = result.metrics(after_s=1.0)
    assert metrics['pos_rmse_m'] < 0.02, metrics
    assert metrics['ori_rmse_rad'] < 0.05, metrics
    assert metrics['converged'] is True
    assert metrics['solver_ok_fraction'] == 1.0
    # The run really went round: the reference covers most of a lap (period π s).
    assert np.ptp(result.reference_position[:, 0]) > 1.9
    assert np.ptp(result.states[:, 1]) > 1.9
    # Commands stay inside the vehicle's bounds.
    assert np.all(result.thrust_n >= VEHICLE.thrust_min_n - 1e-9)
    assert np.all(result.thrust_n <= VEHICLE.thrust_max_n + 1e-9)
    assert np.all(np.abs(result.body_rates_cmd) <= np.asarray(VEHICLE.body_rate_max_rad_s)
                  + 1e-9)
    for key in ('step_ms', 'linearization_ms', 'qp_ms'):
        assert set(metrics[key]) == {'p50', 'p90', 'p99', 'max'}
        assert all(math.isfinite(v) and v >= 0.0 for v in metrics[key].values())
    assert np.all(np.isfinite(result.kkt))
    assert np.all(result.sqp_iterations >= 1)
    assert result.sqp_iterations[0] == controllers['dq'].config.recovery_sqp_iterations


def _pose_error_start(position_offset_m=2.0, angle_rad=0.5 * math.pi):
    direction = np.array([1.0, 1.0, 0.5]) / 1.5
    state = hover_state(np.array([0.0, 0.0, 1.5]) + position_offset_m * direction)
    state[6:10] = quat_from_axis_angle((0.0, 0.0, 1.0), angle_rad)
    return state


@pytest.mark.parametrize('name', ['dq', 'baseline'])
def test_both_controllers_regulate_a_2m_90deg_pose_error(controllers, name):
    start = _pose_error_start()
    source = Hover((0.0, 0.0, 1.5))
    result = run_closed_loop(controllers[name], source, Plant(VEHICLE, PlantConfig()), 5.0,
                             initial_state=start)
    assert result.position_errors[0] == pytest.approx(2.0)
    assert result.orientation_errors[0] == pytest.approx(0.5 * math.pi)
    assert not result.diverged and len(result.time_s) == 500
    # Settled, not just passing through: the last half second is inside the bounds.
    settled = result.time_s >= 4.5
    assert np.max(result.position_errors[settled]) < 0.05, result.metrics()
    assert np.max(result.orientation_errors[settled]) < 0.05, result.metrics()
    assert np.all(np.isfinite(result.states))


def test_a_diverging_run_stops_early_without_raising(controllers):
    # 100 N pulling down against 42 N of thrust: the vehicle falls more than 5 m in < 1 s.
    plant = Plant(VEHICLE, PlantConfig(external_force_n=(0.0, 0.0, -100.0)))
    result = run_closed_loop(controllers['dq'], Hover((0.0, 0.0, 1.0)), plant, 3.0)
    assert result.diverged
    assert 0 < len(result.time_s) < 300
    assert result.metrics()['converged'] is False


def test_closed_loop_starts_on_the_reference_by_default(controllers):
    source = Circle(1.0, 2.0, 1.0, (0.0, 0.0), ramp_s=0.0)
    result = run_closed_loop(controllers['baseline'], source,
                             Plant(VEHICLE, PlantConfig(input_mode='wrench')), 0.05)
    np.testing.assert_allclose(result.states[0, 0:3], [1.0, 0.0, 1.0], atol=1e-3)
    np.testing.assert_allclose(result.reference_position[0], [1.0, 0.0, 1.0], atol=1e-12)


# --- metrics on hand-made arrays -----------------------------------------------------------------
def test_rmse():
    assert rmse([3.0, 4.0]) == pytest.approx(math.sqrt(12.5))
    assert rmse([-2.0, 2.0, 2.0, -2.0]) == pytest.approx(2.0)
    assert rmse([0.0]) == 0.0
    assert math.isnan(rmse([]))


def test_total_variation():
    assert total_variation([0.0, 1.0, 3.0, 2.0]) == pytest.approx(4.0)
    assert total_variation([[0.0, 0.0], [3.0, 4.0], [3.0, 4.0], [0.0, 0.0]]) == pytest.approx(
        10.0)
    assert total_variation([5.0]) == 0.0
    assert total_variation(np.ones((7, 3))) == 0.0


def test_position_and_orientation_errors():
    reference = np.array([[0.0, 0.0, 1.0], [1.0, 1.0, 1.0]])
    actual = np.array([[0.0, 3.0, 5.0], [1.0, 1.0, 1.0]])
    np.testing.assert_allclose(position_errors(reference, actual), [5.0, 0.0])
    identity = np.array([1.0, 0.0, 0.0, 0.0])
    r_d = quat_from_axis_angle((0.0, 0.0, 1.0), 0.4)
    rotated = [quat_from_axis_angle((1.0, 0.0, 0.0), 0.3), -r_d,
               quat_from_axis_angle((0.0, 1.0, 0.0), 1.9 * math.pi)]
    errors = orientation_errors([identity, r_d, identity], rotated)
    # -q is the same attitude; 1.9π about y is 0.1π the short way.
    np.testing.assert_allclose(errors, [0.3, 0.0, 0.1 * math.pi], atol=1e-12)


def test_percentiles():
    values = np.arange(101, dtype=float)
    out = percentiles(values)
    assert out == pytest.approx({'p50': 50.0, 'p90': 90.0, 'p99': 99.0, 'max': 100.0})
    empty = percentiles([])
    assert set(empty) == {'p50', 'p90', 'p99', 'max'}
    assert all(math.isnan(v) for v in empty.values())


def test_result_metrics_use_the_samples_after_the_cut():
    count = 4
    identity = np.tile([1.0, 0.0, 0.0, 0.0], (count, 1))
    states = np.zeros((count, 13))
    states[:, 6] = 1.0
    states[:, 0] = [10.0, 10.0, 3.0, 4.0]  # large errors before t = 0.02 only
    result = ClosedLoopResult(
        time_s=np.array([0.0, 0.01, 0.02, 0.03]), states=states,
        reference_position=np.zeros((count, 3)), reference_rotation=identity,
        thrust_n=np.array([1.0, 2.0, 4.0, 3.0]), body_rates_cmd=np.zeros((count, 3)),
        torque_cmd=np.zeros((count, 3)), step_ms=np.ones(count), linearization_ms=np.ones(count),
        qp_ms=np.ones(count), kkt=np.zeros(count), sqp_iterations=np.ones(count, dtype=int),
        statuses=['ok', 'ok', 'qp_failed', 'ok'], diverged=False)
    metrics = result.metrics(after_s=0.02)
    assert metrics['pos_rmse_m'] == pytest.approx(math.sqrt(12.5))
    assert metrics['ori_rmse_rad'] == pytest.approx(0.0)
    assert metrics['du_rate'] == pytest.approx([1.0, 0.0])
    assert metrics['final_pos_err_m'] == pytest.approx(4.0)
    assert metrics['solver_ok_fraction'] == pytest.approx(0.75)
    assert metrics['converged'] is False
    assert result.metrics()['pos_rmse_m'] == pytest.approx(math.sqrt((200 + 25) / 4))
