"""Where the package's shipped files (config/, launch/) are, in every install layout."""

import os
import sys
from pathlib import Path

PACKAGE = 'dq_nmpc_ros'
_SOURCE_ROOT = Path(__file__).resolve().parents[2]


def share_dirs():
    """Candidate share/dq_nmpc_ros folders: source checkout, ament prefixes, sys.prefix."""
    candidates = [_SOURCE_ROOT]
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            candidates.append(Path(prefix) / 'share' / PACKAGE)
    candidates.append(Path(sys.prefix) / 'share' / PACKAGE)
    return candidates


def config_dir():
    """The folder holding the shipped YAML files (controller.yaml, vehicles/, ...)."""
    for base in share_dirs():
        if (base / 'config' / 'controller.yaml').is_file():
            return base / 'config'
    raise FileNotFoundError(f'{PACKAGE}: no config/ folder found in {share_dirs()}')


def config_file(name):
    """Path of a shipped config file, e.g. ``config_file('controller.yaml')``."""
    return config_dir() / name


def shipped_file(name_or_path, folder, kind):
    """A YAML file by its path, or a shipped one by name (``config/<folder>/<name>.yaml``).

    ``kind`` names the file in the error (``'vehicle'``, ``'arena'``, ``'mission'``). Returns
    the Path; raises ValueError listing the shipped names when neither exists.
    """
    path = Path(name_or_path)
    if path.is_file():
        return path
    shipped_dir = config_dir() / folder
    path = shipped_dir / f'{name_or_path}.yaml'
    if path.is_file():
        return path
    shipped = sorted(p.stem for p in shipped_dir.glob('*.yaml'))
    raise ValueError(f'no {kind} file {str(name_or_path)!r}; shipped {kind}s: {shipped}')
