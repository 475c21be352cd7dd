"""HPIPM called directly, with a workspace kept from one solve to the next.

CasADi's ``conic('hpipm')`` allocates and sets up HPIPM's structures on every
call and boxes every variable (±``qp_inf`` where a bound is infinite); at N = 20
that set-up is a sixth of the QP time. :class:`DirectHpipm` builds a small C
library (``hpipm_direct.c``, compiled once with the system compiler and cached
like the linearization) against a BLASFEO/HPIPM build (the Haswell one when the
CPU allows, else the CasADi wheel's generic one; :mod:`.hpipm_build`), creates
HPIPM's objects once (x_0 as an eliminated equality, ``nbxe``), boxes only the
bounded variables, and reads the linearization's output arrays in place. It
solves the same QP as the conic interface and returns the multipliers in CasADi's
convention; the tests compare the two on recorded QPs. With ``riccati_first`` a solve
first tries the QP's equality-constrained minimizer (``ocp_riccati.c``) and calls HPIPM only
when that is not the QP's solution.

:func:`load_library` returns None (and logs why) when there is no compiler or
the headers are missing; the caller then uses CasADi's interface.
"""

import ctypes
import hashlib
import logging
from pathlib import Path

import casadi as ca
import numpy as np

from dq_nmpc_ros.controllers import hpipm_build
from dq_nmpc_ros.controllers.codegen import CFLAGS, compile_c_library, cpu_signature
from dq_nmpc_ros.controllers.qp_solution import RICCATI_FIRST_MESSAGE

LOG = logging.getLogger(__name__)
SOURCE = Path(__file__).with_name('hpipm_direct.c')
#: What hpipm_direct.c includes: the Riccati kernels and the partial condensing.
INCLUDED_SOURCES = tuple(Path(__file__).with_name(name)
                         for name in ('ocp_riccati.c', 'hpipm_part_cond.c'))
MODES = {'speed_abs': 0, 'speed': 1, 'balance': 2, 'robust': 3}
#: HPIPM's return codes (hpipm_common.h), and the binding's own refusals (negative).
STATUS_MESSAGES = {0: 'SUCCESS', 1: 'MAX_ITER', 2: 'MIN_STEP', 3: 'NAN_SOL', 4: 'INCONS_EQ',
                   -1: 'non-finite QP data', -2: 'crossed or NaN bounds'}
#: A bound whose multiplier exceeds this in magnitude counts as active (Newton check).
ACTIVE_MULTIPLIER = 1e-8
#: Per-stage blocks, in the order of hd_create's stage offsets.
BLOCKS = ('A', 'B', 'b', 'Q', 'S', 'R', 'lbx', 'ubx', 'lbu', 'ubu', 'C', 'D', 'lg', 'ug')

_INT_P = np.ctypeslib.ndpointer(dtype=np.intc, flags='C_CONTIGUOUS')
_DOUBLE_P = np.ctypeslib.ndpointer(dtype=np.float64, flags='C_CONTIGUOUS')
_libraries = {}


def load_library(requested='auto'):
    """The compiled ``hpipm_direct`` library (ctypes.CDLL), or None if it cannot be built.

    ``requested``: the BLASFEO/HPIPM build, one of :data:`.hpipm_build.BUILDS` (see
    :mod:`.hpipm_build`). ``library.hpipm_build`` is the :class:`~.hpipm_build.HpipmBuild`
    in use. A fast build that fails falls back to the generic one, with a log line.
    """
    if requested in _libraries:
        return _libraries[requested]
    build = hpipm_build.select(requested)
    library = _build(build)
    if library is None and build.name != 'generic':
        build = hpipm_build.generic_build(f'the {build.name} binding failed to build or load')
        library = _build(build)
    if library is not None:
        (LOG.info if build.name != 'generic' or build.reason == 'requested' else LOG.warning)(
            'HPIPM: BLASFEO build %s (%s)', build.name, build.reason)
    else:
        LOG.warning("HPIPM: BLASFEO build generic through CasADi's conic interface (%s)",
                    build.reason)
    _libraries[requested] = library
    return library


def _build(build):
    """Compile and load the binding against ``build`` -> CDLL or None (logged)."""
    if not (Path(build.include_dirs[0]) / 'hpipm_d_ocp_qp_ipm.h').is_file():
        LOG.warning('HPIPM headers not found in %s; using CasADi\'s conic interface',
                    build.include_dirs[0])
        return None
    text = SOURCE.read_text()
    # codegen.CFLAGS (-march=native: the Riccati kernels' loops vectorize; the CPU is in the
    # cache key).
    flags = [*CFLAGS, *build.compile_flags(), f'-I{SOURCE.parent}',
             *(['-DHD_HPIPM_NSBX'] if build.name != 'generic' else [])]
    key = hashlib.sha256('\n'.join([text, *(path.read_text() for path in INCLUDED_SOURCES),
                                    ca.__version__, cpu_signature(), *flags]
                                   ).encode()).hexdigest()[:20]
    path = compile_c_library(f'hpipm_direct_{key}', text, flags)
    if path is None:
        return None
    failure = build.preload()
    if failure:
        LOG.warning('HPIPM %s libraries do not load: %s', build.name, failure)
        return None
    library = ctypes.CDLL(str(path))
    library.hd_create.restype = ctypes.c_void_p
    library.hd_create.argtypes = ([_INT_P] * 22 + [ctypes.c_int, ctypes.c_int,
                                                   ctypes.POINTER(ctypes.c_char_p), _DOUBLE_P,
                                                   ctypes.c_double] + [_INT_P] * 4
                                  + [_DOUBLE_P] * 2 + [ctypes.c_double, ctypes.c_int,
                                                       ctypes.c_int])
    library.hd_free.argtypes = [ctypes.c_void_p]
    library.hd_free.restype = None
    library.hd_solve.argtypes = [ctypes.c_void_p] + [ctypes.c_void_p] * 11
    library.hd_solve.restype = None
    library.hd_newton_check.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_double] * 2
    library.hd_newton_check.restype = ctypes.c_int
    library.hd_set_diagonal.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
    library.hd_set_diagonal.restype = None
    library.hpipm_build = build
    return library


def _coordinates(sparsity):
    """Row and column (numpy int arrays) of each nonzero of a CasADi sparsity."""
    rows, cols = sparsity.get_triplet()
    return np.asarray(rows, dtype=int), np.asarray(cols, dtype=int)


class _Layout:
    """Where every QP number goes: HPIPM's per-stage blocks in one data array.

    ``soft_rates``, ``soft_arena``: the (l1, l2) slack weights of the body-rate boxes (soft
    if either is > 0) and of the arena's sides (soft whenever the linearization has an arena).
    """

    def __init__(self, linearization, soft_rates=(0.0, 0.0), soft_arena=(0.0, 0.0)):
        lin = linearization
        N, nx, nu, nz = lin.N, lin.nx, lin.nu, lin.nz
        self.N = N
        self.nx = np.full(N + 1, nx, dtype=np.intc)
        self.nu = np.array([nu] * N + [0], dtype=np.intc)
        self.ng = np.array([0] + [lin.ng] * N, dtype=np.intc)
        bounded_states = lin.box_states()
        bounded_inputs = np.flatnonzero(np.isfinite(lin.lbu) | np.isfinite(lin.ubu))
        # x_0 is fixed by its bounds, so all of it is boxed.
        box_states = [np.arange(nx)] + [bounded_states] * N
        box_inputs = [bounded_inputs] * N + [np.zeros(0, dtype=int)]
        self.nbx = np.array([len(b) for b in box_states], dtype=np.intc)
        self.nbu = np.array([len(b) for b in box_inputs], dtype=np.intc)
        self.idxbx = np.concatenate(box_states).astype(np.intc)
        self.idxbu = np.concatenate(box_inputs).astype(np.intc)
        self.x_offset = (np.arange(N + 1) * nz).astype(np.intc)
        self.u_offset = np.minimum(self.x_offset + nx, lin.nw).astype(np.intc)
        self.box_x = np.concatenate([k * nz + b for k, b in enumerate(box_states)]).astype(np.intc)
        self.box_u = np.concatenate([k * nz + nx + b for k, b in enumerate(box_inputs)]
                                    ).astype(np.intc)
        gap_rows = lin.gap_rows()
        self.gap_row = np.array([rows[0] for rows in gap_rows], dtype=np.intc)
        general_rows = lin.general_rows()  # per stage
        self.general_row = np.concatenate(general_rows).astype(np.intc)
        self._soft(lin, bounded_states, soft_rates, soft_arena)

        offsets = np.zeros((N + 1, len(BLOCKS)), dtype=np.intc)
        size = 0
        for k in range(N + 1):
            nx_next = nx if k < N else 0
            nu_k, ng_k, nbx_k, nbu_k = self.nu[k], self.ng[k], self.nbx[k], self.nbu[k]
            sizes = {'A': nx_next * nx, 'B': nx_next * nu_k, 'b': nx_next, 'Q': nx * nx,
                     'S': nu_k * nx, 'R': nu_k * nu_k, 'lbx': nbx_k, 'ubx': nbx_k,
                     'lbu': nbu_k, 'ubu': nbu_k, 'C': ng_k * nx, 'D': ng_k * nu_k,
                     'lg': ng_k, 'ug': ng_k}
            for column, name in enumerate(BLOCKS):
                offsets[k, column] = size
                size += sizes[name]
        self.stage_offsets = offsets
        self.data_size = size
        block = {name: offsets[:, column] for column, name in enumerate(BLOCKS)}

        def stage_of(variable):
            return np.minimum(variable // nz, N), variable - np.minimum(variable // nz, N) * nz

        # Hessian: Q (x x), S (u rows, x columns), R (u u); the S' half is not copied.
        rows, cols = _coordinates(lin.sparsity_h)
        stage_r, local_r = stage_of(rows)
        stage_c, local_c = stage_of(cols)
        if np.any(stage_r != stage_c):
            raise ValueError('the Hessian is not block diagonal over the stages')
        is_u_r, is_u_c = local_r >= nx, local_c >= nx
        map_h = np.full(rows.size, -1, dtype=np.intc)
        xx = ~is_u_r & ~is_u_c
        map_h[xx] = block['Q'][stage_r[xx]] + local_c[xx] * nx + local_r[xx]
        ux = is_u_r & ~is_u_c
        map_h[ux] = block['S'][stage_r[ux]] + local_c[ux] * nu + (local_r[ux] - nx)
        uu = is_u_r & is_u_c
        map_h[uu] = block['R'][stage_r[uu]] + (local_c[uu] - nx) * nu + (local_r[uu] - nx)
        self.map_h = map_h
        self.diagonal = np.ascontiguousarray(map_h[rows == cols], dtype=np.intc)  # Q's, R's

        # Constraint rows: gap k -> A_k, B_k (the -I of x_{k+1} is implied); general -> C, D.
        row_kind = np.full(lin.sparsity_a.size1(), -1)
        row_stage = np.zeros(lin.sparsity_a.size1(), dtype=int)
        row_local = np.zeros(lin.sparsity_a.size1(), dtype=int)
        for k, gap in enumerate(gap_rows):
            row_kind[gap], row_stage[gap], row_local[gap] = 0, k, np.arange(nx)
        for k, rows in enumerate(general_rows):
            row_kind[rows], row_stage[rows], row_local[rows] = 1, k, np.arange(len(rows))
        rows, cols = _coordinates(lin.sparsity_a)
        stage_c, local_c = stage_of(cols)
        kind, stage, local = row_kind[rows], row_stage[rows], row_local[rows]
        map_a = np.full(rows.size, -1, dtype=np.intc)
        own = stage_c == stage
        height = np.where(kind == 1, self.ng[stage], nx)  # column-major blocks
        for selector, name, column_shift in (
                (own & (kind == 0) & (local_c < nx), 'A', 0),
                (own & (kind == 0) & (local_c >= nx), 'B', nx),
                (own & (kind == 1) & (local_c < nx), 'C', 0),
                (own & (kind == 1) & (local_c >= nx), 'D', nx)):
            map_a[selector] = (block[name][stage[selector]] + local[selector]
                               + (local_c[selector] - column_shift) * height[selector])
        next_state = (kind == 0) & (stage_c == stage + 1)
        if np.any(kind < 0) or not np.all(own | next_state):
            raise ValueError('the constraint matrix does not have the OCP structure')
        if np.any(local_c[next_state] != local[next_state]):
            raise ValueError('a gap row couples to x_{k+1} off the diagonal')
        self.map_a = map_a

        na = lin.sparsity_a.size1()
        self.map_b = np.full(na, -1, dtype=np.intc)
        self.map_lg = np.full(na, -1, dtype=np.intc)
        self.map_ug = np.full(na, -1, dtype=np.intc)
        for k, gap in enumerate(gap_rows):
            self.map_b[gap] = block['b'][k] + np.arange(nx)
        for k, rows in enumerate(general_rows):
            self.map_lg[rows] = block['lg'][k] + np.arange(len(rows))
            self.map_ug[rows] = block['ug'][k] + np.arange(len(rows))
        self.map_lb = np.full(lin.nw, -1, dtype=np.intc)
        self.map_ub = np.full(lin.nw, -1, dtype=np.intc)
        for k in range(N + 1):
            for boxes, start, count, lower, upper in (
                    (box_states[k], self.x_offset[k], self.nbx[k], 'lbx', 'ubx'),
                    (box_inputs[k], self.u_offset[k], self.nbu[k], 'lbu', 'ubu')):
                if count:
                    self.map_lb[start + boxes] = block[lower][k] + np.arange(count)
                    self.map_ub[start + boxes] = block[upper][k] + np.arange(count)


    def _soft(self, lin, bounded_states, soft_rates, soft_arena):
        """The slacks of stages 1..N: ``ns``, ``nsbx``, ``nsg``, ``idxs``, ``soft_l1/l2``.

        HPIPM's constraint order in a stage: input boxes, state boxes, general rows. Soft:
        the body-rate boxes (either rate weight > 0), the arena's boxes (baseline) or rows
        (DQ-NMPC: after the unit-norm row).
        """
        rate_states = np.arange(lin.nx)[lin.ocp.body_rates_slice]
        arena_states = lin.arena.state_entries() if lin.arena is not None else []
        rates_soft = soft_rates[0] > 0.0 or soft_rates[1] > 0.0
        boxes = []  # (position among the state boxes, l1, l2)
        for i, state in enumerate(bounded_states):
            if rates_soft and state in rate_states:
                boxes.append((i, *soft_rates))
            elif state in arena_states:
                boxes.append((i, *soft_arena))
        rows = [(j, *soft_arena) for j in range(lin.nh, lin.ng)]
        idxs, l1, l2 = [], [], []
        for k in range(1, self.N + 1):
            nbu, nbx = int(self.nbu[k]), int(self.nbx[k])
            for offset, entries in ((nbu, boxes), (nbu + nbx, rows)):
                idxs += [offset + e[0] for e in entries]
                l1 += [e[1] for e in entries]
                l2 += [e[2] for e in entries]
        self.nsbx = np.array([0] + [len(boxes)] * self.N, dtype=np.intc)
        self.nsg = np.array([0] + [len(rows)] * self.N, dtype=np.intc)
        self.ns = self.nsbx + self.nsg
        # one entry more than used: ctypes needs an array even without slacks
        self.idxs = np.array(idxs + [0], dtype=np.intc)
        self.soft_l1 = np.array(l1 + [0.0])
        self.soft_l2 = np.array(l2 + [0.0])


class DirectHpipm:
    """HPIPM on the linearization's QP, reading ``lin_outputs`` in place.

    ``solve()`` returns (step, lam_a, lam_x, status, iterations, message) as views of
    arrays it owns (overwritten by the next solve). ``x0_curvature`` > 0: each solve adds
    ``x0_curvature (1 + |H_ii|)`` to the Hessian on the pinned x_0 entries and takes it out of
    their multipliers (same solution, another HPIPM path: :data:`.qp.FULL_SQP_X0_CURVATURE`).
    ``riccati_first``: each solve first computes the equality-constrained minimizer (one
    Riccati recursion, x_0 pinned, ``ocp_riccati.c``) and returns it, with 0 iterations, when
    it is the QP's solution: every reduced Hessian positive definite and every inequality met
    (then every inequality multiplier is zero). Otherwise HPIPM solves the QP. ``blocks`` in
    (0, N): HPIPM solves the QP partially condensed into that many stage blocks (HPIPM's
    ``d_part_cond_qp``) and the solution is expanded back to the N stages; the step and the
    multipliers are the same QP's, in the same convention (the riccati_first solve and the
    Newton check stay on the N stages).
    """

    def __init__(self, library, linearization, lin_outputs, mode, options, qp_inf,
                 soft_rates=(0.0, 0.0), x0_curvature=0.0, riccati_first=False, blocks=0,
                 soft_arena=(0.0, 0.0)):
        self._library = library
        self.build = library.hpipm_build
        layout = _Layout(linearization, soft_rates, soft_arena)
        self._layout = layout  # the C side keeps pointers into its arrays
        dims = np.array([layout.N, linearization.nw, linearization.sparsity_a.size1(),
                         linearization.sparsity_h.nnz(), linearization.sparsity_a.nnz(),
                         layout.data_size], dtype=np.intc)
        self._dims = dims
        handle = library.hd_create(
            dims, layout.nx, layout.nu, layout.nbx, layout.nbu, layout.ng,
            np.ascontiguousarray(layout.stage_offsets.reshape(-1)), layout.idxbx, layout.idxbu,
            layout.map_h, layout.map_a, layout.map_b, layout.map_lg, layout.map_ug,
            layout.map_lb, layout.map_ub, layout.x_offset, layout.u_offset, layout.gap_row,
            layout.general_row, layout.box_x, layout.box_u, MODES[mode], len(options),
            (ctypes.c_char_p * max(len(options), 1))(*[name.encode() for name in options]),
            np.array([float(v) for v in options.values()] or [0.0]), float(qp_inf),
            layout.ns, layout.nsbx, layout.nsg, layout.idxs, layout.soft_l1, layout.soft_l2,
            float(x0_curvature), int(bool(riccati_first)), int(blocks))
        if not handle:
            raise MemoryError('hpipm_direct: out of memory creating the solver')
        self._handle = ctypes.c_void_p(handle)
        #: The stage blocks HPIPM solves the QP in (0: the N stages, not condensed).
        self.blocks = int(blocks) if 0 < blocks < layout.N else 0
        library.hd_set_diagonal(self._handle, layout.diagonal.ctypes.data_as(ctypes.c_void_p),
                                len(layout.diagonal))
        self.step = np.zeros(linearization.nw)
        self.lam_a = np.zeros(dims[2])
        self.lam_x = np.zeros(linearization.nw)
        self.info = np.zeros(3)
        arrays = [lin_outputs[name] for name in ('H', 'g', 'A', 'lba', 'uba', 'lbx', 'ubx')]
        arrays += [self.step, self.lam_a, self.lam_x, self.info]
        for array in arrays:
            if array.dtype != np.float64 or not array.flags['C_CONTIGUOUS']:
                raise ValueError('hpipm_direct needs contiguous float64 arrays')
        self._arguments = [self._handle] + [array.ctypes.data_as(ctypes.c_void_p)
                                            for array in arrays]
        self._keep = arrays

    def solve(self):
        """Solve the QP now in the linearization's outputs -> (success, iterations, message).

        Non-finite data or crossed bounds are refused before HPIPM (negative status).
        """
        self._library.hd_solve(*self._arguments)
        if self.info[2]:
            return True, 0, RICCATI_FIRST_MESSAGE
        status, iterations = int(self.info[0]), int(self.info[1])
        return status == 0, iterations, STATUS_MESSAGES.get(status, f'status {status}')

    def reduced_hessians_positive_definite(self, lam_x, active=ACTIVE_MULTIPLIER, shift=0.0,
                                           hessian=None):
        """Whether the Riccati recursion of the QP now in the outputs meets only positive pivots.

        The recursion runs on H and A alone (x_0 fixed, no inequalities), with the variables
        whose bound multiplier in ``lam_x`` (nw,) exceeds ``active`` in magnitude held at
        their bounds. HPIPM's Riccati recursion needs these pivots positive (its barrier
        terms help only near the bounds): on sqp-iterations' Newton QPs, most of those that
        fail this test end in MIN_STEP or MAX_ITER. Costs about half an interior-point
        iteration. ``shift``: checked as if added to every diagonal entry of H; ``hessian``:
        H's nonzeros to check in place of the outputs' (same sparsity, float64); neither
        changes the outputs. ValueError for a ``hessian`` of another size.
        """
        lam_x = np.ascontiguousarray(lam_x, dtype=float)
        h = self._arguments[1]
        if hessian is not None:
            if hessian.dtype != np.float64 or hessian.shape != (int(self._dims[3]),) or \
                    not hessian.flags['C_CONTIGUOUS']:
                raise ValueError(f'hessian: {hessian.shape} {hessian.dtype}, expected '
                                 f'({int(self._dims[3])},) contiguous float64')
            h = hessian.ctypes.data_as(ctypes.c_void_p)
        return bool(self._library.hd_newton_check(
            self._handle, h, self._arguments[3], lam_x.ctypes.data_as(ctypes.c_void_p),
            float(active), float(shift)))

    def __del__(self):
        handle = getattr(self, '_handle', None)
        if handle is not None and handle.value:
            self._library.hd_free(handle)
            self._handle = None
