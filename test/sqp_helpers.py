"""Shared set-up of the full-SQP tests: sqp-iterations' poses and the exact-Hessian controller,
and the BLASFEO/HPIPM builds to test on this machine."""

import numpy as np

from dq_nmpc_ros.controllers import hpipm_build
from dq_nmpc_ros.controllers.config import HPIPM_BUILDS
from dq_nmpc_ros.controllers.ocp import hover_reference
from dq_nmpc_ros.experiments import common
from dq_nmpc_ros.experiments.sqp_iterations import large_error_poses

#: This machine's choice ('auto'): its fast build when that runs here, else the generic one.
FAST = hpipm_build.select()
#: The builds to test here: the generic one and, when it runs here, this machine's fast one.
TEST_BUILDS = ['generic'] + ([FAST.name] if FAST.name != 'generic' else [])


def config_build(build):
    """``build`` as ControllerConfig's ``hpipm_build``: its name, or 'auto' (which selects
    this machine's fast build) for a fast build that the config does not list by name."""
    return build if build in HPIPM_BUILDS else 'auto'


def large_error_state(seed, index):
    """Newton-Euler state (13,) at rest at pose ``index`` of sqp-iterations' draw ``seed``."""
    position, rotation, _ = large_error_poses(seed, index + 1)[index]
    return np.concatenate([position, np.zeros(3), rotation, np.zeros(3)])


def exact_hessian_controller(controller_type, **overrides):
    """The cached controller with ``sqp_hessian: exact`` (and ``overrides``), hover references."""
    config = common.controller_config(controller_type, **{'sqp_hessian': 'exact', **overrides})
    controller = common.get_controller(config)
    v = common.vehicle()
    refs = hover_reference(np.zeros(3), mass_kg=v.mass_kg, gravity=v.gravity_m_s2,
                           count=controller.N + 1)
    return controller, refs
