"""config/foxglove/flight.json: a Foxglove layout of the topics the nodes publish.

The layout is Foxglove's layout JSON (``configById`` panel configs keyed ``<Type>!<id>``, a
``layout`` tree of splits whose leaves are those ids). Checked here: the tree and the
configs name the same panels, only Foxglove's stock panel types, and every message path
resolves on the message type its topic has in the main job's bag (``/odom.pose.pose.
position.x`` on nav_msgs/Odometry, ...). Installed with the package (setup.py data_files).
"""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
from test_package_layout import _READ_SETUP

from dq_nmpc_ros.ros.step_record import FIELDS
from dq_nmpc_ros.tools.bag_files import message_class

CHECKOUT = Path(__file__).resolve().parent.parent
LAYOUT = CHECKOUT / 'config' / 'foxglove' / 'flight.json'
PANEL_TYPES = {'3D', 'Plot', 'StateTransitions', 'DiagnosticSummary', 'DiagnosticStatusPanel',
               'RawMessages'}
#: The topics the nodes publish (README "Interfaces", docs/flight.md) and their types.
TOPIC_TYPES = {
    '/odom': 'nav_msgs/msg/Odometry', '/sim/ground_truth': 'nav_msgs/msg/Odometry',
    '/px4/odom': 'nav_msgs/msg/Odometry',
    '/reference/path': 'nav_msgs/msg/Path', '/predicted_path': 'nav_msgs/msg/Path',
    '/visualization/markers': 'visualization_msgs/msg/MarkerArray',
    '/cmd/rates_thrust': 'geometry_msgs/msg/TwistStamped',
    '/cmd/wrench': 'geometry_msgs/msg/WrenchStamped',
    '/disturbance/estimate': 'geometry_msgs/msg/WrenchStamped',
    '/controller/step': 'std_msgs/msg/Float64MultiArray',
    '/flight/state': 'std_msgs/msg/String',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
}
#: The layout shows at least these.
SHOWN = set(TOPIC_TYPES) - {'/px4/odom'}


@pytest.fixture(scope='module')
def layout():
    return json.loads(LAYOUT.read_text())


def _leaves(node):
    if isinstance(node, str):
        return [node]
    assert set(node) >= {'first', 'second', 'direction'}, node
    assert node['direction'] in ('row', 'column')
    return _leaves(node['first']) + _leaves(node['second'])


def _paths(config):
    """Message paths of a panel config: Plot/StateTransitions paths, RawMessages topicPath."""
    paths = [p['value'] for p in config.get('paths', ())]
    if 'topicPath' in config:
        paths.append(config['topicPath'])
    return paths


def _resolve(path):
    """Walk ``/topic.field.field[index]`` on a default message of the topic's type."""
    match = re.fullmatch(r'(/[a-z_/]+?)((?:\.[a-z_]+(?:\[\d+\])?)*)', path)
    assert match, f'not a simple message path: {path}'
    topic, fields = match.groups()
    assert topic in TOPIC_TYPES, f'{path}: {topic} is not a topic the nodes publish'
    value = message_class(TOPIC_TYPES[topic])()
    for field, index in re.findall(r'\.([a-z_]+)(?:\[(\d+)\])?', fields):
        assert hasattr(value, field), f'{path}: {type(value).__name__} has no {field}'
        value = getattr(value, field)
        if index:
            assert topic == '/controller/step' and int(index) < len(FIELDS), path
            value = 0.0
    return topic


def test_layout_names_each_panel_once_in_its_tree(layout):
    assert set(layout) == {'configById', 'globalVariables', 'userNodes', 'playbackConfig',
                           'layout'}
    leaves = _leaves(layout['layout'])
    assert sorted(leaves) == sorted(layout['configById']) and len(set(leaves)) == len(leaves)
    assert {panel.split('!')[0] for panel in leaves} == PANEL_TYPES


def test_every_message_path_resolves_on_its_topics_type(layout):
    shown = set()
    for panel, config in layout['configById'].items():
        for path in _paths(config):
            shown.add(_resolve(path))
        if 'topicToRender' in config:
            shown.add(config['topicToRender'])
        shown.update(config.get('topics', {}))
        assert all(t in TOPIC_TYPES for t in config.get('topics', {})), panel
    assert SHOWN <= shown, f'not shown: {sorted(SHOWN - shown)}'
    # The controller/step columns the solve-time plot reads (step_record's layout).
    solve = layout['configById']['Plot!solve']['paths']
    assert [p['value'] for p in solve] == [f'/controller/step.data[{FIELDS.index(name)}]'
                                           for name in ('solve_ms', 'latency_ms')]
    three_d = layout['configById']['3D!flight']
    assert three_d['followTf'] == 'world'
    assert three_d['topics']['/reference/path']['type'] == 'line'


def test_layout_is_installed():
    result = subprocess.run([sys.executable, '-c', _READ_SETUP], cwd=CHECKOUT, timeout=120,
                            stdin=subprocess.DEVNULL, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    data_files = dict(json.loads(result.stdout.strip().splitlines()[-1])['data_files'])
    assert data_files['share/dq_nmpc_ros/config/foxglove'] == ['config/foxglove/flight.json']
