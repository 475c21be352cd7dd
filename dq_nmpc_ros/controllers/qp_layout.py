"""Where each variable and row of the SQP's QP sits: :class:`QpLayout`, a Linearization mixin.

Decision variables ``w = (x_0, u_0, ..., x_{N-1}, u_{N-1}, x_N)``; rows of A: each stage's gap
rows, then (stages 1..N) its general rows: the unit-norm row, then the arena's (DQ-NMPC).
The mixin reads the linearization's sizes (``N``, ``nx``, ``nu``, ``nz``, ``nw``, ``nh``,
``na``, ``ng``), its bounds ``lbu``, ``ubu``, ``lbs``, ``ubs``, ``ocp`` and ``arena``; it also
gives the numeric inputs of the bounds (:meth:`QpLayout.bounds_matrix`, ...).
"""

import numpy as np


class QpLayout:
    """Index helpers of the QP's layout (mixin of Linearization)."""

    def general_rows(self):
        """Row index arrays (ng,) in A of each stage's general rows, stages 0..N (0: none).

        Stage k's follow gap k (k >= 1) and stage N's come last: the unit-norm row, then
        the arena's rows (DQ-NMPC), in that order.
        """
        stages, row = [np.zeros(0, dtype=int)], 0
        for k in range(self.N):
            row += self.nx
            if k > 0:
                stages.append(np.arange(row, row + self.ng))
                row += self.ng
        stages.append(np.arange(row, row + self.ng))
        return stages

    def norm_rows(self):
        """Row indices of the unit-norm constraints in A (after gap k for k >= 1, and last)."""
        if not self.nh:
            return []
        return [int(rows[0]) for rows in self.general_rows()[1:]]

    def arena_rows(self):
        """Row index arrays (na,) of the arena's rows of nodes 1..N in A (DQ-NMPC; else [])."""
        if not self.na:
            return []
        return [rows[self.nh:] for rows in self.general_rows()[1:]]

    def gap_rows(self):
        """Row index arrays (nx,) of each gap constraint in A."""
        rows, row = [], 0
        for k in range(self.N):
            rows.append(np.arange(row, row + self.nx))
            row += self.nx + (self.ng if k > 0 else 0)
        return rows

    def box_states(self):
        """Indices of the state entries boxed at nodes 1..N: bounded, or the arena's (sorted)."""
        bounded = np.flatnonzero(np.isfinite(self.lbs) | np.isfinite(self.ubs))
        if self.arena is None:
            return bounded
        return np.union1d(bounded, self.arena.state_entries()).astype(int)

    def hard_entries(self):
        """Indices in w after x_0's whose bounds are hard (all but the arena's boxes)."""
        soft = self.arena.soft_entries() if self.arena is not None else []
        return np.setdiff1d(np.arange(self.nx, self.nw), soft)

    def arena_input(self, config):
        """The ``arena`` input's values (4, axes) for ``config``'s slack weights, or None."""
        return None if self.arena is None else self.arena.input_matrix(config)

    def bounds_matrix(self):
        """The (4, max(nx, nu)) bounds input: rows lbu, ubu, lbs, ubs (inf-padded)."""
        width = max(self.nx, self.nu)
        matrix = np.zeros((4, width))
        matrix[0, :self.nu] = self.lbu
        matrix[1, :self.nu] = self.ubu
        matrix[2, :self.nx] = self.lbs
        matrix[3, :self.nx] = self.ubs
        return matrix

    def norm_bounds(self):
        """Bounds on ``|P|² - 1``: 0 for equality, ±band for inequality."""
        band = self.ocp.config.unit_norm_band if self.unit_norm == 'inequality' else 0.0
        return np.array([-band, band])

    def structure(self):
        """HPIPM's block sizes ``N, nx, nu, ng``."""
        ng = [0] + [self.ng] * self.N
        return {'N': self.N, 'nx': [self.nx] * (self.N + 1), 'nu': [self.nu] * self.N + [0],
                'ng': ng}

    def split(self, w):
        """Split ``w`` (nw,) into states (N+1, nx) and inputs (N, nu)."""
        z = w[:self.N * self.nz].reshape(self.N, self.nz)
        xs = np.vstack([z[:, :self.nx], w[self.N * self.nz:][None, :]])
        return xs, z[:, self.nx:]

    def join(self, xs, us):
        """Inverse of :meth:`split`."""
        return np.concatenate([np.hstack([xs[:-1], us]).reshape(-1), xs[-1]])
