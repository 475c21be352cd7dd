"""The result type every QP back end returns (:mod:`.qp`, :mod:`.condensed_qp`)."""

import dataclasses

import numpy as np

#: The message of a QP solved by its equality-constrained minimizer, without an interior
#: point (:mod:`.hpipm_direct`'s ``riccati_first``; iterations 0).
RICCATI_FIRST_MESSAGE = 'SUCCESS (Riccati: no inequality active)'


@dataclasses.dataclass
class QpSolution:
    """Result of one QP solve: step (nw,), multipliers, status, iterations (numpy copies)."""

    step: np.ndarray
    lam_a: np.ndarray
    lam_x: np.ndarray
    success: bool
    iterations: int
    message: str


def failed_solution(linearization, message):
    """A failed QpSolution for ``linearization``: NaN step, zero multipliers, ``message``."""
    nan = np.full(linearization.nw, np.nan)
    return QpSolution(nan, np.zeros(linearization.sparsity_a.size1()),
                      np.zeros(linearization.nw), False, 0, message)
