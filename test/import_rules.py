"""Import analysis of the source tree and the tests with ast (nothing is imported).

Used by test_package_layout (only ros/ and tools/ import ROS; no cycles) and by conftest
(which tests need rclpy, to leave them out where it is not installed, e.g. on aarch64).
"""

import ast
import collections
import inspect
import textwrap
from pathlib import Path

CHECKOUT = Path(__file__).resolve().parent.parent
PACKAGE = 'dq_nmpc_ros'
SOURCE = CHECKOUT / PACKAGE
TESTS = CHECKOUT / 'test'
#: Top-level modules that only the ROS layer (ros/) and the tools (tools/) may import.
ROS_MODULES = {'rclpy', 'std_msgs', 'geometry_msgs', 'nav_msgs', 'sensor_msgs', 'diagnostic_msgs',
               'visualization_msgs', 'rosgraph_msgs', 'lifecycle_msgs', 'builtin_interfaces',
               'rcl_interfaces', 'trajectory_msgs', 'std_srvs', 'ament_index_python'}


def module_name(path, root=CHECKOUT):
    """Dotted module name of the file ``path`` under ``root`` (a package: its folder's)."""
    parts = list(Path(path).relative_to(root).with_suffix('').parts)
    if parts[-1] == '__init__':
        parts.pop()
    return '.'.join(parts)


def source_modules(root=SOURCE):
    """{module name: ast} of every .py file of the package."""
    return {module_name(path): ast.parse(path.read_text(), str(path))
            for path in sorted(root.rglob('*.py'))}


def _walk(tree, top_level_only):
    """The nodes of ``tree``; with ``top_level_only``, not those inside functions."""
    pending = collections.deque([tree])  # breadth first, as ast.walk
    while pending:
        node = pending.popleft()
        yield node
        pending.extend(child for child in ast.iter_child_nodes(node)
                       if not (top_level_only and isinstance(child, (ast.FunctionDef,
                                                                     ast.AsyncFunctionDef))))


def imports(name, tree, is_package, top_level_only=False):
    """Every module named by an import in ``tree`` (at any depth, or outside functions).

    ``from p import m`` names both ``p`` and ``p.m``.
    """
    found = []
    for node in _walk(tree, top_level_only):
        if isinstance(node, ast.Import):
            found += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split('.')[:len(name.split('.')) + (1 if is_package else 0)
                                       - node.level]
                module = '.'.join(base + ([node.module] if node.module else []))
            else:
                module = node.module
            found.append(module)
            found += [f'{module}.{alias.name}' for alias in node.names]
    return found


def is_ros_module(module):
    """True for rclpy, a ROS message or service package, or another ROS 2 Python package."""
    top = module.split('.')[0]
    return top in ROS_MODULES or top.startswith('rosidl_')


class RosNeeds:
    """Which tests need ROS: imports reaching a ROS module, directly or through the package's
    modules (their imports outside functions: what importing them runs) or the test helpers
    (theirs at any depth)."""

    def __init__(self, source=SOURCE, tests=TESTS):
        self._package = {name: (tree, (source.parent / Path(*name.split('.'))).is_dir())
                         for name, tree in source_modules(source).items()}
        self._helpers = {path.stem: ast.parse(path.read_text(), str(path))
                         for path in sorted(tests.glob('*.py'))
                         if not path.stem.startswith('test_') and path.stem != 'conftest'}
        self._memo = {}

    def _reached(self, module):
        """The ROS module ``module`` leads to on import ('' if none)."""
        if is_ros_module(module):
            return module
        if module in self._memo:
            return self._memo[module]
        self._memo[module] = ''  # an import cycle ends here
        if module in self._package:
            tree, is_package = self._package[module]
            found = imports(module, tree, is_package, top_level_only=True)
        elif module in self._helpers:
            found = imports(module, self._helpers[module], False)
        else:
            found = []
        self._memo[module] = next(filter(None, map(self._reached, found)), '')
        return self._memo[module]

    def of_tree(self, tree, top_level_only=False):
        """The ROS module the imports of ``tree`` reach ('' if none)."""
        return next(filter(None, map(self._reached, imports('', tree, False, top_level_only))),
                    '')

    def of_file(self, path):
        """The ROS module that importing the test file ``path`` reaches ('' if none)."""
        return self.of_tree(ast.parse(Path(path).read_text(), str(path)), top_level_only=True)

    def of_function(self, function):
        """The ROS module the imports inside ``function`` reach ('' if none or no source)."""
        try:
            source = textwrap.dedent(inspect.getsource(function))
        except (OSError, TypeError):
            return ''
        return self.of_tree(ast.parse(source))
