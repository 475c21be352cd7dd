"""Shared set-up of the full-SQP tests: sqp-iterations' poses and the exact-Hessian controller."""

import numpy as np

from dq_nmpc_ros.controllers.ocp import hover_reference
from dq_nmpc_ros.experiments import common
from dq_nmpc_ros.experiments.sqp_iterations import large_error_poses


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
