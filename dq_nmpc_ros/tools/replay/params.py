"""The parameters a flight ran with: ``params.yaml`` beside the bag, and overrides.

Format of ``params.yaml`` (in the bag folder; written by the main job, or by
:func:`write_params_file`): a ROS 2 parameter file with one block per node, each holding
that node's effective parameters, nested as in ``config/controller.yaml`` (flat dotted
names are read too)::

    controller:
      ros__parameters:
        vehicle: paper_quad
        nmpc:
          controller_type: dq
          dq:
            pose: [5.0, 5.0, 200.0, 800.0, 800.0, 2000.0]
        ...
    sim:
      ros__parameters: {...}

Every node reads the file with ``--ros-args --params-file`` (its own block). The replay
reads the ``controller`` block (:func:`controller_parameters`): the shipped
``config/controller.yaml``, updated with the bag's ``params.yaml``, then with a
``--params`` file's ``controller`` block (or ``/**``), then ``nmpc.controller_type`` from
``--controller``. Top-level names that are no ControllerNodeConfig field (``use_sim_time``;
parameters of a newer or older node) are left out and listed; unknown names under
``nmpc.`` are errors (they change the solve).
"""

import dataclasses
from pathlib import Path

import yaml

from dq_nmpc_ros.common.config_io import flatten, read_yaml, ros_parameters_block, unflatten
from dq_nmpc_ros.common.paths import config_file
from dq_nmpc_ros.ros.node_config import ControllerNodeConfig

#: The parameter file the main job writes into the bag folder.
PARAMS_FILE_NAME = 'params.yaml'
CONTROLLER_NODE = 'controller'


class _ParamsDumper(yaml.SafeDumper):
    """Mappings as blocks, lists on one line (as config/controller.yaml writes them)."""


_ParamsDumper.add_representer(
    list, lambda dumper, data: dumper.represent_sequence('tag:yaml.org,2002:seq', data,
                                                         flow_style=True))


def write_params_file(path, blocks):
    """Write a ROS 2 parameter file: ``blocks`` ``{node: {dotted name: value}}``; returns path.

    Names are nested (``nmpc.dq.pose`` under ``nmpc:`` ``dq:``); values plain YAML (numbers,
    strings, booleans, lists; tuples and numpy arrays become lists).
    """
    def plain(value):
        if hasattr(value, 'tolist'):
            return value.tolist()
        if isinstance(value, (list, tuple)):
            return [plain(v) for v in value]
        return value

    document = {node: {'ros__parameters': unflatten({name: plain(value) for name, value
                                                     in sorted(flat.items())})}
                for node, flat in blocks.items()}
    Path(path).write_text(yaml.dump(document, Dumper=_ParamsDumper, sort_keys=False))
    return Path(path)


def _controller_block(path):
    return flatten(ros_parameters_block(read_yaml(path), CONTROLLER_NODE, path))


def controller_parameters(bag_dir, params_file=None, controller_type=None):
    """``(ControllerNodeConfig, provenance)`` of a flight's controller.

    ``provenance``: ``{'source': 'bag' | 'shipped', 'files': [paths read, in order],
    'ignored': [names left out], 'controller_type_override': str or None}``. Raises
    ValueError for a file without a controller block or a bad value (naming it).
    """
    files = [config_file('controller.yaml')]
    bag_params = Path(bag_dir) / PARAMS_FILE_NAME
    if bag_params.is_file():
        files.append(bag_params)
    if params_file is not None:
        files.append(Path(params_file))
    flat = {}
    for path in files:
        flat.update(_controller_block(path))
    if controller_type is not None:
        flat['nmpc.controller_type'] = controller_type
    fields = {f.name for f in dataclasses.fields(ControllerNodeConfig)}
    ignored = sorted(k for k in flat if k.split('.')[0] not in fields)
    config = ControllerNodeConfig.from_flat({k: v for k, v in flat.items()
                                             if k not in ignored})
    return config, {'source': 'bag' if bag_params.is_file() else 'shipped',
                    'files': [str(p) for p in files], 'ignored': ignored,
                    'controller_type_override': controller_type}
