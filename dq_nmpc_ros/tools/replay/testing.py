"""Flight bags as regression tests in your own pytest suite (docs/replay.md).

::

    import pytest
    from dq_nmpc_ros.tools.replay.testing import assert_replay_matches, bag_cases

    @pytest.mark.parametrize('bag, expectation', bag_cases('tests/bags'))
    def test_flight_replays_as_recorded(bag, expectation):
        assert_replay_matches(bag, expectation, tolerance=1e-6)

:func:`assert_replay_matches` replays a bag offline (:func:`~.offline.replay_bag`: the
parameters in its ``params.yaml``, or ``params``) and raises AssertionError naming the first
stamp and quantity where the commands part from the expectation by more than ``tolerance``
(N, rad/s), or a command missing on either side. The expectation is a JSON file of
``bag replay --record-expectation`` (:mod:`.compare`), or ``'recorded'``: the bag's own
commands. With the environment variable :data:`UPDATE_VARIABLE` set to ``1``, an
expectation file is (re)written from the replay instead, and the check passes: review the
change in version control. Nothing here imports pytest.
"""

import os
from pathlib import Path

from dq_nmpc_ros.tools.replay import DEFAULT_TOLERANCE
from dq_nmpc_ros.tools.replay.compare import (
    check_expectation, expectation_document, read_expectation, write_expectation,
)
from dq_nmpc_ros.tools.replay.bag_inputs import RATES_TOPIC
from dq_nmpc_ros.tools.replay.offline import replay_bag, replayable_setpoints

RECORDED = 'recorded'
UPDATE_VARIABLE = 'DQ_NMPC_ROS_UPDATE_EXPECTATIONS'
#: The expectation file of ``<bag folder>`` in :func:`bag_cases`: ``<bag folder>.expect.json``.
EXPECTATION_SUFFIX = '.expect.json'


def assert_replay_matches(bag, expectation=RECORDED, tolerance=DEFAULT_TOLERANCE,
                          params=None, controller=None):
    """Replay ``bag`` offline; AssertionError unless it matches ``expectation``.

    ``expectation``: a JSON file path or ``'recorded'``; ``tolerance`` (N, rad/s);
    ``params``, ``controller``: as ``bag replay --params`` / ``--controller``. Returns the
    ReplayResult (its ``summary`` has the differences, solve times, skipped odometry).
    """
    result = replay_bag(bag, params=params, controller=controller, tolerance=tolerance)
    if expectation == RECORDED:
        if not result.bag.setpoints:
            raise AssertionError(f'{bag} has no recorded commands '
                                 f'({result.bag.name(RATES_TOPIC)}) to compare with')
        expected = replayable_setpoints(result)
    else:
        if os.environ.get(UPDATE_VARIABLE) == '1':
            write_expectation(expectation, expectation_document(
                result.commands, bag, result.summary['controller'], result.summary['params']))
            return result
        if not Path(expectation).is_file():
            raise AssertionError(f'no expectation {expectation}: record it with `python -m '
                                 f'dq_nmpc_ros.tools.bag replay {bag} --record-expectation '
                                 f'{expectation}` (or {UPDATE_VARIABLE}=1)')
        expected = read_expectation(expectation)
    passed, message, _ = check_expectation(result.commands, expected, tolerance)
    if not passed:
        raise AssertionError(f'replay of {bag} {message}')
    return result


def bag_cases(folder):
    """``[(bag folder, expectation)]`` of every rosbag2 folder under ``folder`` (sorted).

    The expectation is ``<bag folder>.expect.json`` beside it when that file exists (or
    when :data:`UPDATE_VARIABLE` is set: it will be written), else ``'recorded'``.
    """
    cases = []
    for metadata in sorted(Path(folder).rglob('metadata.yaml')):
        bag = metadata.parent
        expectation = bag.with_name(bag.name + EXPECTATION_SUFFIX)
        use_file = expectation.is_file() or os.environ.get(UPDATE_VARIABLE) == '1'
        cases.append((bag, expectation if use_file else RECORDED))
    return cases
