"""The launch files, checked structurally (the ``launch`` package is not installable here).

Each file under launch/ parses, defines ``generate_launch_description``, starts nodes through
``node(executable, params_file, overrides, remappings)`` whose executables are console scripts
in setup.py and whose parameter files exist in config/ with a block named after the node; the
parameter names it overrides are parameters of that node; every ``LaunchConfiguration`` it
reads is declared with ``DeclareLaunchArgument``, and choices hold the default.
"""

import ast
from pathlib import Path

import pytest
import yaml

from dq_nmpc_ros.ros.bridge_node import BridgeNodeConfig
from dq_nmpc_ros.ros.flight_manager_config import FlightManagerNodeConfig
from dq_nmpc_ros.ros.node_config import ControllerNodeConfig, SimNodeConfig
from dq_nmpc_ros.trajectories.config import ReferenceConfig

ROOT = Path(__file__).resolve().parent.parent
LAUNCH = ROOT / 'launch'
#: The parameters each executable declares (the config type's flat names).
NODE_PARAMETERS = {
    'controller': set(ControllerNodeConfig().to_flat()),
    'controller_lifecycle': set(ControllerNodeConfig().to_flat()),
    'sim': set(SimNodeConfig().to_flat()),
    'reference': set(ReferenceConfig().to_flat()),
    'px4_bridge': set(BridgeNodeConfig().to_flat()),
    'flight_manager': set(FlightManagerNodeConfig().to_flat()),
}
#: What each launch file must start.
EXPECTED = {
    'flight.launch.py': {'sim', 'reference', 'controller', 'flight_manager'},
    'px4.launch.py': {'reference', 'controller', 'px4_bridge', 'flight_manager'},
}


def console_scripts():
    """Executable names of setup.py's ``console_scripts``, read with ast."""
    tree = ast.parse((ROOT / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == 'console_scripts':
                    return {entry.split('=')[0].strip() for entry in ast.literal_eval(value)}
    raise AssertionError('no console_scripts in setup.py')


class LaunchFile:
    """What a launch file says, read with ast (module constants resolved)."""

    def __init__(self, path):
        self.tree = ast.parse(path.read_text(), filename=str(path))
        self.constants = {}
        for node in self.tree.body:
            if isinstance(node, ast.Assign) and isinstance(node.value, ast.Constant):
                for target in node.targets:
                    if isinstance(target, ast.Name):
                        self.constants[target.id] = node.value.value
        self.functions = {n.name for n in self.tree.body if isinstance(n, ast.FunctionDef)}

    def value(self, node):
        if isinstance(node, ast.Constant):
            return node.value
        if isinstance(node, ast.Name) and node.id in self.constants:
            return self.constants[node.id]
        return None

    def calls(self, name):
        return [n for n in ast.walk(self.tree) if isinstance(n, ast.Call)
                and isinstance(n.func, ast.Name) and n.func.id == name]

    def nodes(self):
        """``[(executable, params file, {overridden parameter names}, [remapped topics])]``."""
        out = []
        for call in self.calls('node'):
            executable, params = (self.value(a) for a in call.args[:2])
            overrides = set()
            if len(call.args) > 2 and isinstance(call.args[2], ast.Dict):
                overrides = {self.value(k) for k in call.args[2].keys}
            remaps = []
            if len(call.args) > 3 and isinstance(call.args[3], ast.List):
                remaps = [self.value(t.elts[0]) for t in call.args[3].elts]
            out.append((executable, params, overrides, remaps))
        return out

    def arguments(self):
        """``{name: (default, choices or None)}`` of the DeclareLaunchArgument calls."""
        out = {}
        for call in self.calls('DeclareLaunchArgument'):
            keywords = {k.arg: k.value for k in call.keywords}
            choices = keywords.get('choices')
            out[self.value(call.args[0])] = (
                self.value(keywords['default_value']),
                ast.literal_eval(choices) if choices is not None else None)
        return out

    def configurations(self):
        return {self.value(c.args[0]) for c in self.calls('LaunchConfiguration')}


@pytest.mark.parametrize('name', sorted(EXPECTED))
def test_launch_file_structure(name):
    launch = LaunchFile(LAUNCH / name)
    assert 'generate_launch_description' in launch.functions
    nodes = launch.nodes()
    assert {n[0] for n in nodes} == EXPECTED[name]
    scripts = console_scripts()
    for executable, params, overrides, remaps in nodes:
        assert executable in scripts, f'{name}: {executable} is not a console script'
        path = ROOT / 'config' / params
        assert path.is_file(), f'{name}: parameter file {params} not in config/'
        assert executable in yaml.safe_load(path.read_text()), (
            f'{name}: {params} has no {executable!r} block (the node name)')
        unknown = overrides - NODE_PARAMETERS[executable]
        assert not unknown, f'{name}: {executable} has no parameter(s) {unknown}'
        assert None not in remaps
    arguments = launch.arguments()
    assert launch.configurations() <= set(arguments), 'a LaunchConfiguration is not declared'
    for argument, (default, choices) in arguments.items():
        assert default is not None, f'{name}: argument {argument} has no literal default'
        assert choices is None or default in choices


def test_px4_launch_takes_the_url_and_flies_on_px4_odometry():
    launch = LaunchFile(LAUNCH / 'px4.launch.py')
    arguments = launch.arguments()
    assert arguments['url'][0].startswith('udpin:')
    bridge = next(n for n in launch.nodes() if n[0] == 'px4_bridge')
    assert 'url' in bridge[2]
    controller = next(n for n in launch.nodes() if n[0] == 'controller')
    assert controller[3] == ['odom'] and arguments['controller_odom'][0] == 'px4/odom'
    ReferenceConfig(trajectory=arguments['trajectory'][0]).validate()


def _literal_overrides(launch, executable):
    """``{parameter: value}`` of a node's literal (constant) overrides in a launch file."""
    for call in launch.calls('node'):
        if launch.value(call.args[0]) == executable and len(call.args) > 2:
            return {launch.value(k): launch.value(v)
                    for k, v in zip(call.args[2].keys, call.args[2].values)}
    raise AssertionError(f'no {executable} node')


def test_the_flight_manager_reaches_its_vehicle():
    sim = _literal_overrides(LaunchFile(LAUNCH / 'flight.launch.py'), 'flight_manager')
    assert 'arm_service' not in sim  # the defaults: sim/arm, sim/kill, no OFFBOARD
    defaults = FlightManagerNodeConfig()
    assert (defaults.arm_service, defaults.kill_service, defaults.offboard_service) == (
        'sim/arm', 'sim/kill', '')
    px4 = _literal_overrides(LaunchFile(LAUNCH / 'px4.launch.py'), 'flight_manager')
    assert {k: px4[k] for k in ('arm_service', 'kill_service', 'offboard_service')} == {
        'arm_service': 'px4_bridge/arm', 'kill_service': 'px4_bridge/kill',
        'offboard_service': 'px4_bridge/offboard'}
    assert 'odom_topic' in px4  # the controller's odometry (controller_odom)


@pytest.mark.parametrize('name', sorted(EXPECTED))
def test_the_manager_and_the_reference_node_never_both_publish_references(name):
    launch = LaunchFile(LAUNCH / name)
    conditions = {}
    for call in launch.calls('node'):
        keywords = {k.arg: k.value for k in call.keywords}
        condition = keywords.get('condition')
        if condition is not None:
            conditions.setdefault(launch.value(call.args[0]), set()).add((
                condition.func.id, launch.value(condition.args[0].args[0])
                if isinstance(condition.args[0], ast.Call) else condition.args[0].id))
    expected = {'reference': {('UnlessCondition', 'manager')},
                'flight_manager': {('IfCondition', 'manager')}}
    if name == 'flight.launch.py':  # the sim starts on the floor for the manager, else aloft
        expected['sim'] = {('IfCondition', 'manager'), ('UnlessCondition', 'manager')}
    assert conditions == expected, conditions
    assert launch.arguments()['use_flight_manager'] == ('true', ['true', 'false'])
