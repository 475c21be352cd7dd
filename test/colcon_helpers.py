"""Helpers for tests that build the package with colcon and run it from the install tree.

- :func:`find_executable` finds ``<prefix>/lib/<pkg>/<exe>`` the way ``ros2 run`` does (it
  delegates to :func:`dq_nmpc_ros.ros.processes.find_executable`, the runtime copy).
- :func:`colcon_build` copies the package into ``<workspace>/src/dq_nmpc_ros`` and runs
  ``colcon build --base-paths src`` with the venv's colcon; it returns the package's install
  prefix ``<workspace>/install/dq_nmpc_ros`` (an ament prefix).
- :func:`install_env` is the environment that runs executables from that prefix
  (``AMENT_PREFIX_PATH`` and ``PYTHONPATH`` pointing into it, the checkout taken off
  ``PYTHONPATH``), as ``source install/setup.bash`` would.
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

from dq_nmpc_ros.ros.processes import find_executable as _find_executable

CHECKOUT = Path(__file__).resolve().parent.parent
PACKAGE = 'dq_nmpc_ros'
EXECUTABLES = ('controller', 'controller_lifecycle', 'sim', 'reference', 'px4_bridge', 'px4_sim',
               'flight_manager')
#: Console scripts that are not ROS executables: name -> module with ``main``.
TOOL_EXECUTABLES = {'fetch_fast_hpipm': 'dq_nmpc_ros.common.fast_hpipm'}
# What a source checkout of the package consists of (copied into the colcon workspace).
PACKAGE_ITEMS = ('package.xml', 'setup.py', 'setup.cfg', 'LICENSE', 'README.md', 'resource',
                 'config', 'launch', PACKAGE)


def colcon_command():
    """The colcon executable of this interpreter's environment, or None if there is none."""
    candidate = Path(sys.executable).parent / 'colcon'
    if candidate.is_file() and os.access(candidate, os.X_OK):
        return str(candidate)
    return shutil.which('colcon')


def find_executable(prefix_paths, package, exe):
    """``Path`` of executable ``exe`` of ROS package ``package``, found as ``ros2 run`` does.

    ``prefix_paths``: ament prefixes (folders, in order). The first prefix holding the marker
    ``share/ament_index/resource_index/packages/<package>`` and an executable file
    ``lib/<package>/<exe>`` wins. Raises FileNotFoundError naming what was searched.
    """
    return _find_executable(package, exe, prefixes=list(prefix_paths))


def copy_package(destination, source=CHECKOUT):
    """Copy the package's source files from ``source`` into folder ``destination``."""
    destination = Path(destination)
    destination.mkdir(parents=True, exist_ok=True)
    ignore = shutil.ignore_patterns('__pycache__', '*.pyc', '*.egg-info')
    for name in PACKAGE_ITEMS:
        item = Path(source) / name
        if item.is_dir():
            shutil.copytree(item, destination / name, ignore=ignore)
        elif item.is_file():
            shutil.copy2(item, destination / name)
    return destination


def colcon_build(workspace, source=CHECKOUT, timeout=300):
    """Build the package in a fresh colcon workspace; return its install prefix (``Path``).

    ``workspace``: an empty folder; gets ``src/dq_nmpc_ros`` (a copy of ``source``),
    ``build/``, ``install/`` and ``log/``. Raises RuntimeError with colcon's output if the
    build fails, FileNotFoundError if colcon is not installed.
    """
    colcon = colcon_command()
    if colcon is None:
        raise FileNotFoundError('colcon is not installed (pip install colcon-core colcon-ros)')
    workspace = Path(workspace)
    copy_package(workspace / 'src' / PACKAGE, source)
    env = dict(os.environ)
    env['COLCON_HOME'] = str(workspace / '.colcon')  # no user defaults/mixins
    env.pop('COLCON_DEFAULTS_FILE', None)
    result = subprocess.run(
        [colcon, '--log-base', str(workspace / 'log'), 'build', '--base-paths', 'src',
         '--build-base', 'build', '--install-base', 'install',
         '--event-handlers', 'console_direct-'],
        cwd=workspace, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, timeout=timeout)
    if result.returncode != 0:
        raise RuntimeError(f'colcon build failed (exit code {result.returncode}):\n'
                           f'{result.stdout[-6000:]}')
    return workspace / 'install' / PACKAGE


def site_packages(prefix):
    """The ``lib/pythonX.Y/site-packages`` folder of an install prefix (``Path``)."""
    version = f'python{sys.version_info.major}.{sys.version_info.minor}'
    return Path(prefix) / 'lib' / version / 'site-packages'


def install_env(prefix, base=None):
    """Environment (new ``dict``) that runs the package from install ``prefix``.

    ``base``: the environment to extend (default ``os.environ``), e.g. the ``ros_env``
    fixture. ``prefix`` goes first in ``AMENT_PREFIX_PATH`` and its site-packages first in
    ``PYTHONPATH``; the source checkout is removed from ``PYTHONPATH`` so the installed copy
    is the one imported.
    """
    env = dict(os.environ if base is None else base)
    ament = [p for p in env.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    env['AMENT_PREFIX_PATH'] = os.pathsep.join([str(prefix), *ament])
    python_path = [p for p in env.get('PYTHONPATH', '').split(os.pathsep)
                   if p and Path(p).resolve() != CHECKOUT]
    env['PYTHONPATH'] = os.pathsep.join([str(site_packages(prefix)), *python_path])
    return env
