"""The QP back ends' result type and common base (:mod:`.qp`, :mod:`.condensed_qp`)."""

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


class QpBackend:
    """What the SQP asks of a QP back end beyond ``solve``; the defaults do nothing."""

    #: Set by the SQP per iteration: solve on the N stages, not partially condensed (near a
    #: tight tolerance: :data:`.qp.CONDENSED_KKT_FLOOR`). Back ends that never condense
    #: ignore it.
    on_stages = False

    def newton_curvature_ok(self, lam_x, shift=0.0, hessian=None):
        """Whether the Newton QP now in the outputs is worth solving (no check here: True).

        ``lam_x`` (nw,): the iterate's bound multipliers (the active bounds are held);
        ``shift``: as if added to the Hessian's diagonal; ``hessian``: the Hessian's nonzeros
        to check in place of the outputs' H (None: H). The outputs are left unchanged.
        """
        return True
