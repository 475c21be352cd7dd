"""Shared pytest set-up: hypothesis profile, the ``ros`` marker, ROS and colcon fixtures.

Where rclpy is not importable (aarch64: the PyPI ROS wheels are x86-64 only;
``scripts/test_arm64.sh``), the tests that need it are left out, each with its reason: test
modules whose imports reach rclpy or a message package (directly, through the package's
modules or the test helpers: ``import_rules.RosNeeds``) are not collected; of the rest,
tests marked ``ros`` (they start rclpy nodes) and tests whose own body imports ROS are
skipped. With rclpy importable nothing changes.

Fixtures:

- ``ros_env`` (session): environment ``dict`` for ROS 2 subprocesses, loopback-only discovery
  and one random ``ROS_DOMAIN_ID`` for the run (see ``dq_nmpc_ros.ros.processes``).
- ``ros_domain_env`` (function): the same with a ``ROS_DOMAIN_ID`` of its own per test.
- ``colcon_install`` (session): the install prefix of a colcon build of this checkout
  (``<tmp>/install/dq_nmpc_ros``); skips if colcon is not installed.
"""

import importlib.util
import os
import random
import sys
from pathlib import Path

import pytest
from hypothesis import settings

CHECKOUT = Path(__file__).resolve().parent.parent
if str(CHECKOUT) not in sys.path:  # run from anywhere, with or without the editable install
    sys.path.insert(0, str(CHECKOUT))

from dq_nmpc_ros.ros.processes import ros_environment  # noqa: E402

#: Whether rclpy is importable here (not imported: the ROS wheels re-execute the interpreter).
HAVE_RCLPY = importlib.util.find_spec('rclpy') is not None
if not HAVE_RCLPY:
    from import_rules import RosNeeds

    _ROS_NEEDS = RosNeeds()
    _IGNORED = {path.name: _ROS_NEEDS.of_file(path)
                for path in sorted(Path(__file__).parent.glob('test_*.py'))}
    _IGNORED = {name: module for name, module in _IGNORED.items() if module}
    collect_ignore = sorted(_IGNORED)

settings.register_profile('ci', derandomize=True, deadline=None)
settings.load_profile(os.environ.get('HYPOTHESIS_PROFILE', 'ci'))

_DOMAIN_MIN, _DOMAIN_MAX = 1, 100


def pytest_configure(config):
    config.addinivalue_line(
        'markers', 'ros: starts real rclpy nodes in subprocesses (loopback discovery only)')
    config.addinivalue_line(
        'markers', 'soak: long-running soak of the whole loop (deselect with -m "not soak")')


def pytest_collection_modifyitems(config, items):
    if HAVE_RCLPY:
        return
    for item in items:
        needed = ('rclpy (marked ros: starts rclpy nodes)' if item.get_closest_marker('ros')
                  else _ROS_NEEDS.of_function(getattr(item, 'function', None)))
        if needed:
            item.add_marker(pytest.mark.skip(reason=f'rclpy is not importable; needs {needed}'))


def pytest_report_header(config):
    if not HAVE_RCLPY:
        return [f'rclpy is not importable: {len(_IGNORED)} test modules left out (their '
                f'imports need ROS): ' + ', '.join(f'{name} ({module})'
                                                  for name, module in _IGNORED.items())]
    return []


class _DomainIds:
    """Domain IDs in 1..100 in a random order (no repeats for 100 draws), random start."""

    def __init__(self):
        self._rng = random.SystemRandom()  # independent of any test seeding
        self._pool = []

    def next(self, avoid=()):
        for _ in range(2):
            if not self._pool:
                self._pool = list(range(_DOMAIN_MIN, _DOMAIN_MAX + 1))
                self._rng.shuffle(self._pool)
            while self._pool:
                domain = self._pool.pop()
                if domain not in avoid:
                    return domain
        return self._rng.randint(_DOMAIN_MIN, _DOMAIN_MAX)


_DOMAINS = _DomainIds()


@pytest.fixture(scope='session')
def ros_env():
    """Environment for ROS subprocesses of this session (one random ROS_DOMAIN_ID in 1..100)."""
    return ros_environment(domain_id=_DOMAINS.next())


@pytest.fixture
def ros_domain_env(ros_env):
    """Like ``ros_env`` but with a ROS_DOMAIN_ID of this test's own (not the session's)."""
    return ros_environment(domain_id=_DOMAINS.next(avoid={int(ros_env['ROS_DOMAIN_ID'])}))


@pytest.fixture(scope='session')
def colcon_install(tmp_path_factory):
    """Install prefix (``Path``) of a colcon build of this checkout; skips without colcon."""
    pytest.importorskip('colcon_core', reason='colcon is not installed in this environment')
    import colcon_helpers

    if colcon_helpers.colcon_command() is None:
        pytest.skip('colcon_core is importable but the colcon command is missing')
    return colcon_helpers.colcon_build(tmp_path_factory.mktemp('colcon_ws'))
