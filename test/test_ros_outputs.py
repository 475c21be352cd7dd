"""The controller's off-path outputs as messages: per-concern diagnostics and RViz markers."""

import types

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from visualization_msgs.msg import Marker

from dq_nmpc_ros.algebra import quat_from_axis_angle, rotate
from dq_nmpc_ros.ros import controller_diagnostics as cd
from dq_nmpc_ros.ros import conversions as conv
from dq_nmpc_ros.ros import diagnostic_messages as diag_msgs
from dq_nmpc_ros.ros import visualization as viz

WEIGHT_N = 9.81


def _values(**changes):
    values = dict.fromkeys(cd.SOLVER_KEYS + cd.ODOMETRY_KEYS + cd.REFERENCE_KEYS
                           + cd.FLIGHT_KEYS, 0)
    values.update(status='ok', control_rate_hz=199.0, odometry_age_s=0.004,
                  reference='trajectory', wait_for_flight_manager=False)
    values.update(changes)
    return values


def test_each_concern_has_its_level():
    diagnostics = cd.ControllerDiagnostics('/uav1/controller', '/uav1')
    command = types.SimpleNamespace()  # a command without disturbance fields
    statuses = diagnostics.statuses(_values(), True, False, False, command)
    assert [s.name for s in statuses] == [f'/uav1/controller: {c}' for c in cd.CONCERNS]
    assert {s.hardware_id for s in statuses} == {'/uav1'}
    assert [s.level for s in statuses] == [DiagnosticStatus.OK] * 5
    assert statuses[3].message == 'no disturbance estimator'
    # Odometry refused in this window: only the odometry status warns; next window OK again.
    statuses = diagnostics.statuses(_values(refused_clock_skew=3), True, False, False, command)
    assert [s.level for s in statuses[:3]] == [DiagnosticStatus.OK, DiagnosticStatus.WARN,
                                                DiagnosticStatus.OK]
    assert statuses[1].message == '3 odometry message(s) refused'
    statuses = diagnostics.statuses(_values(refused_clock_skew=3), True, False, False, command)
    assert statuses[1].level == DiagnosticStatus.OK
    # Timeout and a safe command: odometry ERROR, solver ERROR; inactive: solver OK "inactive".
    statuses = diagnostics.statuses(_values(refused_clock_skew=3), True, True, True, command)
    assert [s.level for s in statuses[:2]] == [DiagnosticStatus.ERROR, DiagnosticStatus.ERROR]
    statuses = diagnostics.statuses(_values(refused_clock_skew=3), True, False, False, command,
                                    active=False)
    assert statuses[0].message.startswith('inactive')
    # Before anything: solver STALE, odometry WARN, reference STALE.
    fresh = cd.ControllerDiagnostics('/controller', '')
    statuses = fresh.statuses(_values(reference='none'), False, False, False, None)
    assert [s.level for s in statuses] == [DiagnosticStatus.STALE, DiagnosticStatus.WARN,
                                           DiagnosticStatus.STALE, DiagnosticStatus.OK,
                                           DiagnosticStatus.OK]
    assert statuses[0].hardware_id == '/'
    keys = diag_msgs.diagnostic_values(diag_msgs.diagnostic_statuses(0.0, statuses), ': solver')
    assert set(keys) == set(cd.SOLVER_KEYS)


def test_disturbance_status_reads_the_command_fields():
    command = types.SimpleNamespace(disturbance_force_n=np.array([0.0, 0.5, -1.2]),
                                    disturbance_torque_n_m=np.array([0.0, 0.0, 0.01]))
    level, message, values = cd.disturbance_status(command)
    assert level == 'ok' and message == '|force| 1.300 N'
    assert values['force_y_n'] == 0.5 and values['torque_z_n_m'] == 0.01
    command.disturbance_force_n = np.array([np.nan, 0.0, 0.0])
    assert cd.disturbance_status(command)[0] == 'error'
    assert cd.disturbance_status(None)[0:2] == ('ok', 'no disturbance estimator')


def test_markers_in_the_world_frame_at_the_vehicle():
    tilt = quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), 0.3)
    state = np.concatenate([[1.0, 2.0, 3.0], np.zeros(3), tilt, np.zeros(3)])
    markers = viz.command_markers(state, 2.0 * WEIGHT_N, np.array([0.0, WEIGHT_N, 0.0]),
                                  WEIGHT_N, 5.0, 'world').markers
    thrust, disturbance = markers
    assert (thrust.ns, thrust.type, thrust.action) == ('thrust', Marker.ARROW, Marker.ADD)
    assert thrust.header.frame_id == disturbance.header.frame_id == 'world'
    start, end = (conv.vector_from_ros(p) for p in thrust.points)
    np.testing.assert_allclose(start, [1.0, 2.0, 3.0])
    # Twice the weight: twice the scale, along the body z axis in the world.
    np.testing.assert_allclose(end - start, 2 * viz.MARKER_M_PER_WEIGHT * rotate(tilt, [0, 0, 1]),
                               atol=1e-12)
    start, end = (conv.vector_from_ros(p) for p in disturbance.points)
    np.testing.assert_allclose(end - start, [0.0, viz.MARKER_M_PER_WEIGHT, 0.0], atol=1e-12)
    no_estimate = viz.command_markers(state, WEIGHT_N, None, WEIGHT_N, 5.0).markers
    assert no_estimate[1].action == Marker.DELETE


def test_reference_path_poses_and_stamps():
    refs = np.zeros((3, 17))
    refs[:, 0] = [0.0, 1.0, 2.0]
    refs[:, 6] = 1.0
    path = viz.reference_path(refs, [10.0, 10.1, 10.2], 'world')
    assert [conv.stamp_to_seconds(p.header.stamp) for p in path.poses] == [10.0, 10.1, 10.2]
    assert [p.pose.position.x for p in path.poses] == [0.0, 1.0, 2.0]
    assert path.header.frame_id == 'world'


def test_the_flight_concern_and_the_idle_solver_status():
    diagnostics = cd.ControllerDiagnostics('/controller', '')
    command = types.SimpleNamespace()

    def flight(**changes):
        values = _values(**{'wait_for_flight_manager': True, 'phase': 'armed', 'mode': 'idle',
                            **changes})
        statuses = diagnostics.statuses(values, True, False, False, command)
        return statuses[0], statuses[cd.CONCERNS.index('flight')]

    solver, status = flight(status='idle')
    assert (status.level, status.message) == (DiagnosticStatus.OK, 'phase armed: idle stream')
    assert solver.level == DiagnosticStatus.OK and solver.message.startswith('idle stream at')
    keys = diag_msgs.diagnostic_values(diag_msgs.diagnostic_statuses(0.0, [status]))
    assert set(keys) == set(cd.FLIGHT_KEYS)
    assert flight(phase='none')[1].level == DiagnosticStatus.WARN
    # A refusal warns in its window only.
    assert flight(refused_invalid_flight_state=1)[1].level == DiagnosticStatus.WARN
    assert flight(refused_invalid_flight_state=1)[1].level == DiagnosticStatus.OK
    _, status = flight(phase='takeoff', mode='track', estimator_frozen=True,
                       refused_invalid_flight_state=1)
    assert status.message == 'phase takeoff: NMPC (disturbance estimate frozen until airborne)'
    _, status = flight(phase='hold', mode='lost', manager_lost=True,
                       refused_invalid_flight_state=1)
    assert (status.level, status.message) == (
        DiagnosticStatus.ERROR, 'flight manager lost in phase hold: holding position')
    # An arena refusal warns on the reference status.
    reference = diagnostics.statuses(_values(refused_outside_arena=1), True, False, False,
                                     command)[2]
    assert reference.level == DiagnosticStatus.WARN
