"""Packaging for dq_nmpc_ros (ament_python: builds with colcon and installs with pip)."""

import os
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'dq_nmpc_ros'


def _files(pattern):
    """Sorted regular files matching ``pattern`` (no folders such as __pycache__)."""
    return sorted(path for path in glob(pattern) if os.path.isfile(path))


setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    package_data={PACKAGE: ['ros/*.xml', 'controllers/*.c']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', _files('config/*.yaml')),
        ('share/' + PACKAGE + '/config/vehicles', _files('config/vehicles/*.yaml')),
        ('share/' + PACKAGE + '/config/examples', _files('config/examples/*.yaml')),
        ('share/' + PACKAGE + '/config/arenas', _files('config/arenas/*.yaml')),
        ('share/' + PACKAGE + '/config/missions', _files('config/missions/*.yaml')),
        ('share/' + PACKAGE + '/config/foxglove', _files('config/foxglove/*.json')),
        ('share/' + PACKAGE + '/launch', _files('launch/*')),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='dq_nmpc_ros maintainers',
    maintainer_email='dq_nmpc_ros@example.com',
    description='Dual-quaternion NMPC for quadrotors with a ROS 2 layer and a PX4 bridge.',
    license='Apache-2.0',
    python_requires='>=3.11',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'controller = dq_nmpc_ros.ros.controller_node:main',
            'controller_lifecycle = dq_nmpc_ros.ros.controller_lifecycle_node:main',
            'sim = dq_nmpc_ros.ros.sim_node:main',
            'reference = dq_nmpc_ros.ros.reference_node:main',
            'px4_bridge = dq_nmpc_ros.ros.bridge_node:main',
            'px4_sim = dq_nmpc_ros.tools.px4_sim:main',
            'flight_manager = dq_nmpc_ros.ros.flight_manager_node:main',
            # Fetches the fast BLASFEO/HPIPM (colcon workspaces: `ros2 run dq_nmpc_ros ...`).
            'fetch_fast_hpipm = dq_nmpc_ros.common.fast_hpipm:main',
        ],
    },
)
