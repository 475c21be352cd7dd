"""Experiments that reproduce the paper: ``python -m dq_nmpc_ros.experiments``."""
