"""Packaging: setup.py declarations, package.xml, and a real colcon build of the checkout."""

import ast
import json
import re
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import colcon_helpers
import pytest
from colcon_helpers import CHECKOUT, EXECUTABLES, PACKAGE, TOOL_EXECUTABLES, find_executable
from import_rules import SOURCE, imports, is_ros_module, source_modules

import dq_nmpc_ros
from dq_nmpc_ros.ros.processes import EXECUTABLE_MODULES

_READ_SETUP = '''
import json, sys
from setuptools import distutils  # noqa: F401  (setuptools' own distutils)
import distutils.core
dist = distutils.core.run_setup('setup.py', stop_after='config')
print(json.dumps({
    'name': dist.get_name(), 'version': dist.get_version(), 'license': dist.get_license(),
    'packages': dist.packages, 'package_data': dist.package_data,
    'data_files': dist.data_files, 'entry_points': dist.entry_points,
}))
'''


@pytest.fixture(scope='module')
def setup_info():
    """What setup.py declares, read by running it (stopped before any command)."""
    result = subprocess.run([sys.executable, '-c', _READ_SETUP], cwd=CHECKOUT,
                            stdin=subprocess.DEVNULL, capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout.strip().splitlines()[-1])


def test_setup_declares_the_console_scripts(setup_info):
    scripts = {}
    for line in setup_info['entry_points']['console_scripts']:
        name, target = (part.strip() for part in line.split('='))
        scripts[name] = target
    assert scripts == {**{exe: f'{EXECUTABLE_MODULES[exe]}:main' for exe in EXECUTABLES},
                       **{exe: f'{module}:main' for exe, module in TOOL_EXECUTABLES.items()}}


def test_setup_installs_marker_package_xml_config_and_launch(setup_info):
    data = {dest: sources for dest, sources in setup_info['data_files']}
    assert data['share/ament_index/resource_index/packages'] == [f'resource/{PACKAGE}']
    assert data[f'share/{PACKAGE}'] == ['package.xml']
    assert 'config/controller.yaml' in data[f'share/{PACKAGE}/config']
    assert 'config/vehicles/paper_quad.yaml' in data[f'share/{PACKAGE}/config/vehicles']
    assert 'launch/flight.launch.py' in data[f'share/{PACKAGE}/launch']
    shipped = sorted(str(p.relative_to(CHECKOUT)) for p in (CHECKOUT / 'config').rglob('*')
                     if p.suffix in ('.yaml', '.json'))
    declared = sorted(s for dest, sources in data.items() if '/config' in dest for s in sources)
    assert declared == shipped, 'every config/**/*.yaml and *.json must be installed'
    for sources in data.values():
        for source in sources:
            assert (CHECKOUT / source).is_file(), source
    assert setup_info['package_data'] == {PACKAGE: ['ros/*.xml', 'controllers/*.c']}


def test_every_source_folder_is_a_package(setup_info):
    # find_packages() skips folders without __init__.py: their modules would not be installed.
    folders = {p.parent for p in (CHECKOUT / PACKAGE).rglob('*.py')
               if '__pycache__' not in p.parts}
    missing = sorted(str(f.relative_to(CHECKOUT)) for f in folders
                     if not (f / '__init__.py').is_file())
    assert not missing, f'folders with modules but no __init__.py: {missing}'
    expected = {'.'.join(f.relative_to(CHECKOUT).parts) for f in folders}
    assert expected <= set(setup_info['packages'])
    assert 'test' not in setup_info['packages']


def test_package_xml_matches_setup(setup_info):
    root = ET.parse(CHECKOUT / 'package.xml').getroot()
    assert root.get('format') == '3'
    assert root.findtext('name') == PACKAGE == setup_info['name']
    assert root.findtext('version') == setup_info['version'] == dq_nmpc_ros.__version__
    assert root.findtext('export/build_type') == 'ament_python'
    assert setup_info['license'] == 'Apache-2.0'
    exec_depends = {e.text for e in root.findall('exec_depend')}
    needed = {'rclpy', 'std_msgs', 'geometry_msgs', 'nav_msgs', 'sensor_msgs', 'trajectory_msgs',
              'visualization_msgs', 'diagnostic_msgs', 'std_srvs', 'python3-numpy',
              'python3-yaml'}
    assert needed <= exec_depends, sorted(needed - exec_depends)
    assert 'python3-pytest' in {e.text for e in root.findall('test_depend')}
    assert (CHECKOUT / 'resource' / PACKAGE).is_file()


def test_setup_cfg_puts_scripts_where_ros2_run_looks():
    text = (CHECKOUT / 'setup.cfg').read_text()
    assert f'script_dir=$base/lib/{PACKAGE}' in text
    assert f'install_scripts=$base/lib/{PACKAGE}' in text


def test_find_executable_follows_the_ament_marker(tmp_path):
    without_marker = tmp_path / 'a'
    with_marker = tmp_path / 'b'
    for prefix in (without_marker, with_marker):
        exe = prefix / 'lib' / PACKAGE / 'controller'
        exe.parent.mkdir(parents=True)
        exe.write_text('#!/bin/sh\n')
        exe.chmod(0o755)
    marker = with_marker / 'share' / 'ament_index' / 'resource_index' / 'packages' / PACKAGE
    marker.parent.mkdir(parents=True)
    marker.touch()
    found = find_executable([without_marker, with_marker], PACKAGE, 'controller')
    assert found == with_marker / 'lib' / PACKAGE / 'controller'
    with pytest.raises(FileNotFoundError, match='sim'):
        find_executable([without_marker, with_marker], PACKAGE, 'sim')
    with pytest.raises(FileNotFoundError, match='not found'):
        find_executable([without_marker], PACKAGE, 'controller')


def test_colcon_build_installs_executables_and_share_files(colcon_install):
    prefix = colcon_install
    for exe in (*EXECUTABLES, *TOOL_EXECUTABLES):
        path = find_executable([prefix], PACKAGE, exe)
        assert path == prefix / 'lib' / PACKAGE / exe
        assert os.access(path, os.X_OK)
        shebang = path.read_text().splitlines()[0]
        assert shebang.startswith('#!') and 'python' in shebang, shebang
    share = prefix / 'share' / PACKAGE
    for relative in ('config/controller.yaml', 'config/vehicles/paper_quad.yaml', 'package.xml',
                     'launch/flight.launch.py', 'launch/px4.launch.py'):
        assert (share / relative).is_file(), relative
    marker = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / PACKAGE
    assert marker.is_file()
    installed = colcon_helpers.site_packages(prefix) / PACKAGE
    assert (installed / '__init__.py').is_file()
    assert (installed / 'ros' / 'fastdds_localhost.xml').is_file()
    assert (installed / 'controllers' / 'hpipm_direct.c').is_file()  # built on first use


def test_installed_fetch_fast_hpipm_never_fails_without_network(colcon_install, tmp_path):
    # What `ros2 run dq_nmpc_ros fetch_fast_hpipm` runs; the registry unreachable.
    env = colcon_helpers.install_env(colcon_install)
    env.update(PIP_INDEX_URL='http://127.0.0.1:9/simple', PIP_RETRIES='0', PIP_TIMEOUT='2',
               PIP_NO_INPUT='1', HOME=str(tmp_path))
    env.pop('PIP_FIND_LINKS', None)
    executable = find_executable([colcon_install], PACKAGE, 'fetch_fast_hpipm')
    dest = tmp_path / 'hpipm'
    result = subprocess.run([str(executable), '--machine', 'aarch64', '--dest', str(dest)],
                            cwd=tmp_path, env=env, stdin=subprocess.DEVNULL,
                            capture_output=True, text=True, timeout=300, check=False)
    assert result.returncode == 0, result.stderr
    assert 'armv8a-cortex-a57 not installed (no network at fetch time' in result.stderr
    assert not dest.exists() and (tmp_path / 'hpipm.fetch-failed').is_file()
    assert (tmp_path / '.cache' / 'dq_nmpc_ros' / 'wheels').is_dir()  # the user's wheel cache


def test_installed_copy_imports_and_finds_its_config(colcon_install, tmp_path):
    # From the install tree alone (checkout off PYTHONPATH), as after `source install/setup.bash`.
    env = colcon_helpers.install_env(colcon_install)
    code = ('import json, dq_nmpc_ros, dq_nmpc_ros.common.paths as p; '
            'print(json.dumps([dq_nmpc_ros.__file__, str(p.config_dir())]))')
    result = subprocess.run([sys.executable, '-c', code], cwd=tmp_path, env=env,
                            stdin=subprocess.DEVNULL, capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    module_file, config_dir = json.loads(result.stdout.strip().splitlines()[-1])
    assert Path(module_file).is_relative_to(colcon_install), module_file
    assert Path(config_dir) == colcon_install / 'share' / PACKAGE / 'config'


def test_package_xml_parses_cleanly_with_catkin_pkg():
    package = pytest.importorskip('catkin_pkg.package', reason='catkin_pkg not installed')
    warnings = []
    parsed = package.parse_package(str(CHECKOUT), warnings=warnings)
    assert warnings == []
    assert parsed.package_format == 3 and parsed.name == PACKAGE
    assert [license_ for license_ in parsed.licenses] == ['Apache-2.0']


# --- import rules of the source tree (ast only: nothing is imported) ----------------------------
#: The layers that may import ROS modules.
ROS_LAYERS = ('ros', 'tools')


def ros_import_violations(modules):
    """``[(module, imported ROS module)]`` outside dq_nmpc_ros/ros/ and dq_nmpc_ros/tools/."""
    layers = {f'{PACKAGE}.{layer}' for layer in ROS_LAYERS}
    violations = []
    for name, tree in modules.items():
        if '.'.join(name.split('.')[:2]) in layers:
            continue
        for module in imports(name, tree, False):
            if is_ros_module(module):
                violations.append((name, module))
    return violations


def import_cycles(modules):
    """Cycles (lists of module names) of the package's import graph (Tarjan's SCCs).

    An edge ``a -> b`` for every import in ``a`` of a package module ``b`` (``from p import
    m`` counts ``p.m`` if it is a module, else ``p``), at any depth of the file. A package's
    ``__init__`` imported by its own submodule is a cycle too.
    """
    graph = {}
    for name, tree in modules.items():
        is_package = (SOURCE / Path(*name.split('.')[1:]) / '__init__.py').is_file()
        targets = {m for m in imports(name, tree, is_package) if m in modules and m != name}
        graph[name] = sorted(targets)
    index, low, stack, on_stack, cycles = {}, {}, [], set(), []

    def visit(node):
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for succ in graph[node]:
            if succ not in index:
                visit(succ)
                low[node] = min(low[node], low[succ])
            elif succ in on_stack:
                low[node] = min(low[node], index[succ])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for node in graph:
        if node not in index:
            visit(node)
    return cycles


def test_rclpy_and_message_packages_only_in_ros_and_tools():
    modules = source_modules()
    assert f'{PACKAGE}.ros.controller_node' in modules and f'{PACKAGE}.algebra' in modules
    assert ros_import_violations(modules) == []
    # The ROS layer itself does import them (the check sees imports at any depth).
    layer = {n: t for n, t in modules.items() if n.startswith(f'{PACKAGE}.ros.')}
    assert any(is_ros_module(m) for n, t in layer.items() for m in imports(n, t, False))


def test_ros_import_check_catches_a_core_module_importing_rclpy(tmp_path):
    tree = ast.parse('def f():\n    from geometry_msgs.msg import Pose\n    import rclpy\n')
    found = ros_import_violations({f'{PACKAGE}.controllers.x': tree,
                                   f'{PACKAGE}.ros.y': tree, f'{PACKAGE}.tools.z': tree})
    assert found == [(f'{PACKAGE}.controllers.x', 'geometry_msgs.msg'),
                     (f'{PACKAGE}.controllers.x', 'geometry_msgs.msg.Pose'),
                     (f'{PACKAGE}.controllers.x', 'rclpy')]


def test_no_import_cycles():
    assert import_cycles(source_modules()) == []


def test_import_cycle_check_finds_a_two_module_cycle():
    a = ast.parse(f'from {PACKAGE}.b import thing\n')
    b = ast.parse(f'def f():\n    from {PACKAGE} import a\n')
    c = ast.parse(f'import {PACKAGE}.a\n')
    assert import_cycles({f'{PACKAGE}.a': a, f'{PACKAGE}.b': b, f'{PACKAGE}.c': c,
                          PACKAGE: ast.parse('')}) == [[f'{PACKAGE}.a', f'{PACKAGE}.b']]


def _contributing_layout():
    """{folder: its text} of CONTRIBUTING.md's layout block: package folders as ``'algebra'``,
    top-level folders as ``'config/'``."""
    text = (CHECKOUT / 'CONTRIBUTING.md').read_text()
    block = text.split('```\ndq_nmpc_ros/\n', 1)[1].split('```', 1)[0]
    entries, current = {}, None
    for line in block.splitlines():
        indent = len(line) - len(line.lstrip())
        first = line.split()[0] if line.strip() else ''
        if first.endswith('/') and indent in (0, 2):
            current = first if indent == 0 else first.rstrip('/')
            entries[current] = line[indent + len(first):]
        elif current is not None:
            entries[current] += ' ' + line.strip()
    return entries


def test_contributing_layout_matches_the_tree():
    entries = _contributing_layout()
    packages = sorted(p.name for p in SOURCE.iterdir()
                      if p.is_dir() and (p / '__init__.py').is_file())
    assert sorted(k for k in entries if not k.endswith('/')) == packages
    for package in packages:
        words = set(re.findall(r'[A-Za-z_][A-Za-z0-9_]*', entries[package]))
        for path in sorted((SOURCE / package).rglob('*.py')):
            if path.stem in ('__init__', '__main__'):
                continue
            assert path.stem in words, f'CONTRIBUTING.md layout misses {path}'
        for sub in (SOURCE / package).iterdir():
            if sub.is_dir() and (sub / '__init__.py').is_file():
                assert f'{sub.name}/' in entries[package], f'CONTRIBUTING.md misses {sub}'
    for folder in ('config/', 'launch/', 'scripts/', 'test/'):
        assert folder in entries and (CHECKOUT / folder).is_dir()
    scripts = set(re.findall(r'[\w.]+\.(?:sh|py)', entries['scripts/']))
    assert scripts == {p.name for p in (CHECKOUT / 'scripts').iterdir() if p.is_file()}
