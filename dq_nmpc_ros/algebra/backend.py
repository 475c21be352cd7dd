"""Array backend dispatch: one formula serves numpy numbers and CasADi symbols.

Every algebra function is written once in terms of element indexing and the few
operations below. ``ops_for(x)`` picks numpy for ``numpy.ndarray`` / lists and
CasADi for ``SX``, ``MX`` and ``DM``, so the controller (symbolic), the simulator
and the tests (numeric) evaluate the same code.

Numeric inputs are column-free 1-D arrays; symbolic inputs are CasADi column
vectors. Results keep the backend of the input.
"""

import casadi as ca
import numpy as np

_CASADI_TYPES = (ca.SX, ca.MX, ca.DM)


def is_symbolic(*values):
    """Return True if any of ``values`` is a CasADi SX, MX or DM object."""
    return any(isinstance(v, _CASADI_TYPES) for v in values)


class _NumpyOps:
    """Numeric backend: float64 numpy arrays of shape (n,)."""

    symbolic = False

    @staticmethod
    def asvec(x):
        return np.asarray(x, dtype=float).reshape(-1)

    @staticmethod
    def stack(items):
        return np.array(items, dtype=float)

    @staticmethod
    def concat(parts):
        return np.concatenate([np.asarray(p, dtype=float).reshape(-1) for p in parts])

    sqrt = staticmethod(np.sqrt)
    sin = staticmethod(np.sin)
    cos = staticmethod(np.cos)
    atan2 = staticmethod(np.arctan2)
    fmax = staticmethod(np.maximum)

    @staticmethod
    def if_else(cond, a, b):
        return np.where(cond, a, b)

    @staticmethod
    def matvec(matrix, v):
        return np.asarray(matrix, dtype=float) @ np.asarray(v, dtype=float).reshape(-1)

    @staticmethod
    def solve(matrix, v):
        return np.linalg.solve(np.asarray(matrix, dtype=float), np.asarray(v).reshape(-1))


class _CasadiOps:
    """Symbolic backend: CasADi column vectors (SX, MX or DM)."""

    symbolic = True

    @staticmethod
    def asvec(x):
        if isinstance(x, _CASADI_TYPES):
            return ca.vec(x)
        return ca.DM(np.asarray(x, dtype=float).reshape(-1))

    @staticmethod
    def stack(items):
        return ca.vertcat(*items)

    @staticmethod
    def concat(parts):
        return ca.vertcat(*[ca.vec(p) if isinstance(p, _CASADI_TYPES) else ca.DM(p)
                            for p in parts])

    sqrt = staticmethod(ca.sqrt)
    sin = staticmethod(ca.sin)
    cos = staticmethod(ca.cos)
    atan2 = staticmethod(ca.atan2)
    fmax = staticmethod(ca.fmax)

    @staticmethod
    def if_else(cond, a, b):
        return ca.if_else(cond, a, b)

    @staticmethod
    def matvec(matrix, v):
        return ca.mtimes(matrix if isinstance(matrix, _CASADI_TYPES) else ca.DM(matrix), v)

    @staticmethod
    def solve(matrix, v):
        if isinstance(matrix, _CASADI_TYPES):
            return ca.solve(matrix, v)
        return ca.mtimes(ca.DM(np.linalg.inv(np.asarray(matrix, dtype=float))), v)


NUMPY = _NumpyOps()
CASADI = _CasadiOps()


def ops_for(*values):
    """Return the backend namespace (numpy or CasADi) that fits ``values``."""
    return CASADI if is_symbolic(*values) else NUMPY
