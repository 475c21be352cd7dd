/* A persistent HPIPM OCP-QP solver for the Gauss-Newton step (see hpipm_direct.py).
 *
 * CasADi's conic interface creates HPIPM's dimensions, QP, solution, options and
 * workspace on every call and boxes every variable. Here they are created once;
 * a solve scatters the linearization's CasADi-format outputs (sparse nonzeros and
 * dense vectors, through index maps built in Python) into per-stage column-major
 * blocks, runs HPIPM and writes the step and the multipliers back in CasADi's
 * convention (H dw + g + A' lam_a + lam_x = 0).
 *
 * Maps are arrays of destination offsets into `data` (-1: not copied); hd_create turns each
 * into (source, destination) pairs of the entries it copies, so a solve's copies branch on
 * nothing.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include <hpipm_d_ocp_qp.h>
#include <hpipm_d_ocp_qp_dim.h>
#include <hpipm_d_ocp_qp_ipm.h>
#include <hpipm_d_ocp_qp_sol.h>

/* The next `bytes` (rounded up to 64) of an allocation at *cursor. */
static void *take(char **cursor, size_t bytes) {
    void *at = *cursor;
    *cursor += (bytes + 63) & ~(size_t)63;
    return at;
}

#include "hpipm_part_cond.c"
#include "ocp_riccati.c"

/* The copies from the CasADi arrays into data, in hd_create's map order. */
enum { COPY_H, COPY_A, COPY_B, COPY_LG, COPY_UG, COPY_LB, COPY_UB, COPIES };

typedef struct {
    ocp_blocks o;  /* the dimensions and per-stage pointers into data */
    int nw, na, nnz_h, nnz_a;
    double *data;
    /* the maps as copies from the CasADi arrays into data: COPY_H ... COPY_UB pairs */
    int n_copy[COPIES];
    const int *copy_src[COPIES], *copy_dst[COPIES];
    /* where stage quantities live in the CasADi vectors */
    const int *x_offset, *u_offset, *gap_row, *general_row, *box_x, *box_u;
    double inf;
    /* HPIPM objects and the three allocations behind everything */
    void *memory, *block, *ws_memory;
    struct d_ocp_qp_dim dim;
    struct d_ocp_qp qp;
    struct d_ocp_qp_sol sol;
    struct d_ocp_qp_ipm_arg arg;
    struct d_ocp_qp_ipm_ws ws;
    part_cond cond;  /* cond.blocks > 0: arg and ws are on cond.dim2 (hpipm_part_cond.c) */
    double *scratch;
    double *riccati;  /* ocp_riccati_backward's work space */
    double *factors;  /* and the factors it stores (riccati_first) */
    int riccati_first;
    double x0_curvature, *x0_added;  /* see hd_create */
    const int *diagonal;  /* data positions of H's diagonal (hd_set_diagonal), the caller's */
    int n_diagonal;
} hd_solver;

/* dims: N, nw, na, nnz_h, nnz_a, data_size; stage arrays of length N+1.
 * Soft constraints: ns[k] of stage k's constraints (nsbx[k] state boxes, nsg[k] general rows)
 * have slacks, their indices in HPIPM's order (input boxes, state boxes, general rows) in idxs
 * (ascending per stage, the stages one after another), each side's slack penalized by
 * soft_l1 |s| + soft_l2 s^2 / 2 (HPIPM's zl/zu and Zl/Zu; one pair per slack, as idxs).
 * stage_offsets: for each stage the data offsets of A B b Q S R lbx ubx lbu ubu C D lg ug
 * (14 per stage). x0_curvature > 0: each solve adds x0_curvature (1 + |Q_0,ii|) to the
 * diagonal of Q_0 for the x_0 entries whose box is pinned (lbx == ubx), and takes it out of
 * their multipliers afterwards, so the step and the multipliers are the QP's own. On Newton
 * QPs, whose x_0 block is often indefinite, HPIPM then fails less often and needs fewer
 * iterations (measured: qp.FULL_SQP_X0_CURVATURE). riccati_first: each solve first tries the
 * equality-constrained minimizer (riccati_first_solve) and calls HPIPM only when it is not the
 * QP's solution. blocks in (0, N): HPIPM solves the QP partially condensed into that many
 * stage blocks (hpipm_part_cond.c), the solution expanded back; else the N stages. Returns
 * NULL when memory is short. */
hd_solver *hd_create(const int *dims, const int *nx, const int *nu, const int *nbx,
                     const int *nbu, const int *ng, const int *stage_offsets,
                     const int *idxbx, const int *idxbu,
                     const int *map_h, const int *map_a, const int *map_b, const int *map_lg,
                     const int *map_ug, const int *map_lb, const int *map_ub,
                     const int *x_offset, const int *u_offset, const int *gap_row,
                     const int *general_row, const int *box_x, const int *box_u,
                     int mode, int n_options, const char *const *option_names,
                     const double *option_values, double inf, const int *ns,
                     const int *nsbx, const int *nsg, const int *idxs, const double *soft_l1,
                     const double *soft_l2, double x0_curvature, int riccati_first,
                     int blocks) {
    int N = dims[0], k, i, total_nbx = 0, total_nbu = 0;
    size_t data_size = (size_t)dims[5];
    hd_solver *s = calloc(1, sizeof(hd_solver));
    if (!s) return NULL;
    s->o.N = N; s->nw = dims[1]; s->na = dims[2]; s->nnz_h = dims[3]; s->nnz_a = dims[4];
    s->inf = inf;
    s->x0_curvature = x0_curvature;
    s->riccati_first = riccati_first;
    const int *maps[COPIES] = {map_h, map_a, map_b, map_lg, map_ug, map_lb, map_ub};
    const int lengths[COPIES] = {dims[3], dims[4], dims[2], dims[2], dims[2], dims[1], dims[1]};
    size_t copy_ints = 0;
    for (i = 0; i < COPIES; ++i) copy_ints += 2 * (size_t)lengths[i];
    s->x_offset = x_offset; s->u_offset = u_offset; s->gap_row = gap_row;
    s->general_row = general_row; s->box_x = box_x; s->box_u = box_u;
    for (k = 0; k <= N; ++k) { total_nbx += nbx[k]; total_nbu += nbu[k]; }

    size_t ints = 6 * (size_t)(N + 1) * sizeof(int) + (size_t)(total_nbx + total_nbu) * sizeof(int);
    size_t pointers = 16 * (size_t)(N + 1) * sizeof(void *);
    hpipm_size_t dim_size = d_ocp_qp_dim_memsize(N);
    size_t head = ints + pointers + data_size * sizeof(double) + (size_t)dims[1] * sizeof(double)
                  + (size_t)nx[0] * sizeof(double) + dim_size + copy_ints * sizeof(int) + 64 * 42;
    char *block = calloc(1, head);
    if (!block) { free(s); return NULL; }
    char *cursor = block;
    int *stage_ints = take(&cursor, ints);
    s->o.nx = stage_ints; s->o.nu = s->o.nx + N + 1; s->o.nbx = s->o.nu + N + 1;
    s->o.nbu = s->o.nbx + N + 1;
    s->o.ng = s->o.nbu + N + 1; s->o.ns = s->o.ng + N + 1;
    int *index = s->o.ns + N + 1;
    memcpy(s->o.nx, nx, (N + 1) * sizeof(int)); memcpy(s->o.nu, nu, (N + 1) * sizeof(int));
    memcpy(s->o.nbx, nbx, (N + 1) * sizeof(int)); memcpy(s->o.nbu, nbu, (N + 1) * sizeof(int));
    memcpy(s->o.ng, ng, (N + 1) * sizeof(int));
    double ***slots[] = {&s->o.A, &s->o.B, &s->o.b, &s->o.Q, &s->o.S, &s->o.R, &s->o.lbx,
                         &s->o.ubx, &s->o.lbu, &s->o.ubu, &s->o.C, &s->o.D, &s->o.lg, &s->o.ug};
    for (i = 0; i < 14; ++i) *slots[i] = take(&cursor, (N + 1) * sizeof(double *));
    s->o.idxbx = take(&cursor, (N + 1) * sizeof(int *));
    s->o.idxbu = take(&cursor, (N + 1) * sizeof(int *));
    s->data = take(&cursor, data_size * sizeof(double));
    s->scratch = take(&cursor, (size_t)dims[1] * sizeof(double));
    s->x0_added = take(&cursor, (size_t)nx[0] * sizeof(double));
    void *dim_memory = take(&cursor, dim_size);
    int *copy = take(&cursor, copy_ints * sizeof(int));
    for (i = 0; i < COPIES; ++i) {
        int e, n = 0;
        for (e = 0; e < lengths[i]; ++e) n += maps[i][e] >= 0;
        int *src = copy, *dst = copy + n;
        for (e = 0, n = 0; e < lengths[i]; ++e)
            if (maps[i][e] >= 0) { src[n] = e; dst[n] = maps[i][e]; ++n; }
        s->copy_src[i] = src; s->copy_dst[i] = dst; s->n_copy[i] = n;
        copy += 2 * n;
    }
    for (k = 0; k <= N; ++k) {
        const int *o = stage_offsets + 14 * k;
        for (i = 0; i < 14; ++i) (*slots[i])[k] = s->data + o[i];
        s->o.idxbx[k] = index; memcpy(index, idxbx, nbx[k] * sizeof(int));
        index += nbx[k]; idxbx += nbx[k];
        s->o.idxbu[k] = index; memcpy(index, idxbu, nbu[k] * sizeof(int));
        index += nbu[k]; idxbu += nbu[k];
    }

    d_ocp_qp_dim_create(N, &s->dim, dim_memory);
    int max_ns = 0;
    for (k = 0; k <= N; ++k) {  /* field setters: unambiguous across HPIPM versions */
        d_ocp_qp_dim_set_nx(k, nx[k], &s->dim);
        d_ocp_qp_dim_set_nu(k, nu[k], &s->dim);
        d_ocp_qp_dim_set_nbx(k, nbx[k], &s->dim);
        d_ocp_qp_dim_set_nbu(k, nbu[k], &s->dim);
        d_ocp_qp_dim_set_ng(k, ng[k], &s->dim);
        d_ocp_qp_dim_set_ns(k, ns[k], &s->dim);
#ifdef HD_HPIPM_NSBX  /* newer HPIPM: soft constraints are counted by type */
        d_ocp_qp_dim_set_nsbx(k, nsbx[k], &s->dim);
        d_ocp_qp_dim_set_nsg(k, nsg[k], &s->dim);
#else
        (void)nsbx; (void)nsg;
#endif
        max_ns = ns[k] > max_ns ? ns[k] : max_ns;
    }
    /* x_0 is fixed: its box is an equality that HPIPM eliminates (no barrier terms on a
     * zero-width box), as acados does. */
    d_ocp_qp_dim_set_nbxe(0, nbx[0], &s->dim);
    hpipm_size_t qp_size = d_ocp_qp_memsize(&s->dim);
    hpipm_size_t sol_size = d_ocp_qp_sol_memsize(&s->dim);
    hpipm_size_t arg_size = d_ocp_qp_ipm_arg_memsize(&s->dim);
    s->memory = calloc(1, qp_size + sol_size + arg_size + 64 * 4);
    if (!s->memory) { free(block); free(s); return NULL; }
    cursor = s->memory;
    d_ocp_qp_create(&s->dim, &s->qp, take(&cursor, qp_size));
    for (k = 0; k <= N; ++k) {
        if (nbx[k]) d_ocp_qp_set_idxbx(k, s->o.idxbx[k], &s->qp);
        if (nbu[k]) d_ocp_qp_set_idxbu(k, s->o.idxbu[k], &s->qp);
    }
    if (nbx[0]) d_ocp_qp_set_idxbxe(0, s->o.idxbx[0], &s->qp);  /* idxbx[0] = 0..nx-1 */
    if (max_ns) {
        double *zero = calloc((size_t)max_ns, sizeof(double));
        if (!zero) { free(s->memory); free(block); free(s); return NULL; }
        for (k = 0; k <= N; ++k) {
            if (!ns[k]) continue;
            /* the setters copy: the caller's arrays need not outlive this */
            d_ocp_qp_set_idxs(k, (int *)idxs, &s->qp);
            d_ocp_qp_set_Zl(k, (double *)soft_l2, &s->qp);
            d_ocp_qp_set_Zu(k, (double *)soft_l2, &s->qp);
            d_ocp_qp_set_zl(k, (double *)soft_l1, &s->qp);
            d_ocp_qp_set_zu(k, (double *)soft_l1, &s->qp);
            d_ocp_qp_set_lls(k, zero, &s->qp);
            d_ocp_qp_set_lus(k, zero, &s->qp);
            idxs += ns[k]; soft_l1 += ns[k]; soft_l2 += ns[k];
        }
        free(zero);
    }
    d_ocp_qp_sol_create(&s->dim, &s->sol, take(&cursor, sol_size));
    struct d_ocp_qp_dim *ipm_dim = &s->dim;
    void *arg_memory = take(&cursor, arg_size);
    if (blocks > 0 && blocks < N) {
        if (!part_cond_create(&s->cond, &s->dim, N, blocks)) {
            part_cond_free(&s->cond); free(s->memory); free(block); free(s);
            return NULL;
        }
        ipm_dim = &s->cond.dim2;
        arg_memory = part_cond_arg_memory(&s->cond);
    }
    d_ocp_qp_ipm_arg_create(ipm_dim, &s->arg, arg_memory);
    d_ocp_qp_ipm_arg_set_default((enum hpipm_mode)mode, &s->arg);
    /* options by HPIPM's field names; integer fields get the value rounded */
    for (i = 0; i < n_options; ++i) {
        double real = option_values[i];
        int integer = (int)(real + (real >= 0 ? 0.5 : -0.5));
        const char *name = option_names[i];
        int is_real = !strcmp(name, "mu0") || !strcmp(name, "alpha_min") ||
                      !strncmp(name, "tol_", 4) || !strcmp(name, "reg_prim") ||
                      !strcmp(name, "lam_min") || !strcmp(name, "t_min") ||
                      !strcmp(name, "tau_min");
        d_ocp_qp_ipm_arg_set((char *)name, is_real ? (void *)&real : (void *)&integer, &s->arg);
    }
    hpipm_size_t ws_size = d_ocp_qp_ipm_ws_memsize(ipm_dim, &s->arg);
    void *ws_memory = calloc(1, ws_size + 64);
    if (!ws_memory) {
        part_cond_free(&s->cond); free(s->memory); free(block); free(s);
        return NULL;
    }
    d_ocp_qp_ipm_ws_create(ipm_dim, &s->arg, &s->ws, ws_memory);
    s->riccati = aligned_alloc(64, OCP_RICCATI_BLOCKS * LD * LD * sizeof(double));
    /* the factors only for riccati_first (the Newton check stores none) */
    s->factors = riccati_first
                 ? malloc((size_t)N * OCP_STAGE_FACTORS * sizeof(double) + sizeof(double))
                 : NULL;
    if (!s->riccati || (riccati_first && !s->factors)) {
        free(s->riccati); free(s->factors); free(ws_memory); part_cond_free(&s->cond);
        free(s->memory); free(block); free(s);
        return NULL;
    }
    s->block = block;
    s->ws_memory = ws_memory;
    return s;
}

void hd_free(hd_solver *s) {
    if (!s) return;
    free(s->riccati);
    free(s->factors);
    part_cond_free(&s->cond);
    free(s->ws_memory);
    free(s->memory);
    free(s->block);
    free(s);
}

typedef void (*stage_getter)(int stage, struct d_ocp_qp_sol *sol, double *vec);

/* out[target[i]] = upper_i - lower_i for the n multipliers of stage k (CasADi's sign:
 * positive on an active upper bound); returns the targets of the next stage. */
static const int *scatter_multipliers(hd_solver *s, int k, int n, stage_getter lower,
                                      stage_getter upper, const int *target, double *out) {
    int i;
    double *low = s->scratch, *up = s->scratch + n;
    if (!n) return target;
    lower(k, &s->sol, low);
    upper(k, &s->sol, up);
    for (i = 0; i < n; ++i) out[target[i]] = up[i] - low[i];
    return target + n;
}

static double clip(double v, double limit) {
    return v > limit ? limit : (v < -limit ? -limit : v);
}

/* 1 if every entry is finite and below ~1e154: v * v * 0 is NaN for inf, NaN and entries
 * whose square overflows (HPIPM's products would), not folded away without -ffast-math.
 * Sixteen independent sums (strict floating point does not reorder one sum into vectors). */
static int all_finite(const double *v, int n) {
    v4d z0 = {0.0}, z1 = {0.0}, z2 = {0.0}, z3 = {0.0};
    double zero = 0.0;
    int i;
    for (i = 0; i + 16 <= n; i += 16) {
        const v4d *w = (const v4d *)(v + i);
        z0 += w[0] * w[0] * 0.0; z1 += w[1] * w[1] * 0.0;
        z2 += w[2] * w[2] * 0.0; z3 += w[3] * w[3] * 0.0;
    }
    for (; i < n; ++i) zero += v[i] * v[i] * 0.0;
    z0 += z1 + z2 + z3;
    zero += z0[0] + z0[1] + z0[2] + z0[3];
    return zero == 0.0;
}

/* Copy the Hessian and constraint matrix nonzeros into the stage blocks. */
static void scatter_matrices(hd_solver *s, const double *h, const double *a) {
    int e;
    double *data = s->data;
    const int *src = s->copy_src[COPY_H], *dst = s->copy_dst[COPY_H];
    for (e = 0; e < s->n_copy[COPY_H]; ++e) data[dst[e]] = h[src[e]];
    src = s->copy_src[COPY_A]; dst = s->copy_dst[COPY_A];
    for (e = 0; e < s->n_copy[COPY_A]; ++e) data[dst[e]] = a[src[e]];
}

/* The data positions of H's diagonal entries, for hd_newton_check's shift; the array stays
 * the caller's and must outlive s. */
void hd_set_diagonal(hd_solver *s, const int *positions, int count) {
    s->diagonal = positions;
    s->n_diagonal = count;
}

/* Whether every reduced Hessian R_k + B_k' P_{k+1} B_k of the Riccati recursion (x_0 fixed,
 * inequalities and general rows left out) is positive definite, with the variables whose
 * |lam_x| > active held at their bounds (a curvature of ACTIVE_CURVATURE * (1 + |H_ii|),
 * H_ii the variable's own diagonal entry, stands for the bound). Pivots below 1e-12 of their
 * diagonal entry count as not positive; a NaN or inf in the blocks reaches a pivot through P
 * and fails that test. A Newton QP that fails it mostly ends in HPIPM's MIN_STEP or MAX_ITER
 * (sqp.py); it costs about half an interior-point iteration. shift: added to H's diagonal
 * (hd_set_diagonal) as it is copied, as h[i] + shift (the same numbers as a caller's H with
 * the shift added). Returns 1 or 0, and 1 (no check: HPIPM decides) for blocks larger than
 * LD. */
int hd_newton_check(hd_solver *s, const double *h, const double *a, const double *lam_x,
                    double active, double shift) {
    int i;
    if (!ocp_fits(&s->o)) return 1;
    scatter_matrices(s, h, a);
    if (shift != 0.0)
        for (i = 0; i < s->n_diagonal; ++i) s->data[s->diagonal[i]] += shift;
    return ocp_riccati_backward(&s->o, s->x_offset, s->u_offset, lam_x, active, NULL, NULL,
                                s->riccati);
}

/* riccati_first: the QP now in data solved without HPIPM, if that is its solution. The
 * equality-constrained minimizer (one Riccati recursion, x_0 at its pin) is the QP's own
 * solution when every reduced Hessian is positive definite (the QP is then strictly convex on
 * the dynamics' affine set) and the minimizer meets every inequality (the inequality
 * multipliers are zero; a soft box's slack is zero). Writes step, lam_a (the dynamics'
 * multipliers, zero on general rows) and lam_x (zero but on x_0) and returns 1; returns 0
 * (HPIPM solves the QP) when a pivot is not positive, x_0 is not pinned, a block is larger
 * than LD or an inequality does not hold. */
static int riccati_first_solve(hd_solver *s, const double *g, const double *lbx,
                               const double *ubx, double *step, double *lam_a, double *lam_x) {
    int i, nx0 = s->o.nx[0], x0 = s->x_offset[0];
    if (!s->riccati_first || !ocp_fits(&s->o)) return 0;
    for (i = 0; i < nx0; ++i)
        if (!(lbx[x0 + i] == ubx[x0 + i])) return 0;
    if (!ocp_riccati_backward(&s->o, s->x_offset, s->u_offset, NULL, 0.0, g, s->factors,
                              s->riccati))
        return 0;
    memset(lam_a, 0, s->na * sizeof(double));
    ocp_forward(&s->o, s->x_offset, s->u_offset, s->gap_row, lbx + x0, s->factors, step, lam_a);
    if (!all_finite(step, s->nw) || !all_finite(lam_a, s->na) ||
        !ocp_inequalities_hold(&s->o, s->x_offset, s->u_offset, step))
        return 0;
    memset(lam_x, 0, s->nw * sizeof(double));
    ocp_x0_force(&s->o, s->x_offset, s->u_offset, s->gap_row, g, step, lam_a, lam_x + x0);
    for (i = 0; i < nx0; ++i) lam_x[x0 + i] = -lam_x[x0 + i];  /* H dw + g + A'lam + lam_x = 0 */
    return 1;
}

/* Solve from the linearization outputs; write step (nw), lam_a (na), lam_x (nw) and
 * info[0..2] = status, HPIPM's iterations, 1 if riccati_first_solve solved it (else 0).
 * Status -1: non-finite QP data, or an initial-state step beyond inf (the equality cannot be
 * clipped like a bound); -2: crossed or NaN bounds (HPIPM is not called; the outputs are
 * untouched). */
void hd_solve(hd_solver *s, const double *h, const double *g, const double *a,
              const double *lba, const double *uba, const double *lbx, const double *ubx,
              double *step, double *lam_a, double *lam_x, double *info) {
    int N = s->o.N, k, i, status, iterations;
    double *data = s->data;
    info[1] = 0;
    info[2] = 0;
    if (!(all_finite(h, s->nnz_h) && all_finite(g, s->nw) && all_finite(a, s->nnz_a) &&
          all_finite(lba, s->na) && all_finite(uba, s->na))) {
        info[0] = -1;
        return;
    }
    for (i = 0; i < s->o.nbx[0]; ++i) {  /* x_0 is w[0..nx-1] */
        if (!(lbx[i] > -s->inf && lbx[i] < s->inf)) {
            info[0] = -1;
            return;
        }
    }
    for (i = 0; i < s->nw; ++i) {
        if (!(lbx[i] <= ubx[i])) {
            info[0] = -2;
            return;
        }
    }
    scatter_matrices(s, h, a);
    {
        const int *const *src = s->copy_src, *const *dst = s->copy_dst;
        const int *n = s->n_copy;
        for (i = 0; i < n[COPY_B]; ++i) data[dst[COPY_B][i]] = -lba[src[COPY_B][i]];
        for (i = 0; i < n[COPY_LG]; ++i) data[dst[COPY_LG][i]] = clip(lba[src[COPY_LG][i]], s->inf);
        for (i = 0; i < n[COPY_UG]; ++i) data[dst[COPY_UG][i]] = clip(uba[src[COPY_UG][i]], s->inf);
        for (i = 0; i < n[COPY_LB]; ++i) data[dst[COPY_LB][i]] = clip(lbx[src[COPY_LB][i]], s->inf);
        for (i = 0; i < n[COPY_UB]; ++i) data[dst[COPY_UB][i]] = clip(ubx[src[COPY_UB][i]], s->inf);
    }
    if (riccati_first_solve(s, g, lbx, ubx, step, lam_a, lam_x)) {
        info[0] = 0;  /* the QP's solution, without an interior-point iteration */
        info[2] = 1;
        return;
    }
    int nx0 = s->o.nx[0], x0 = s->x_offset[0];
    for (i = 0; i < nx0; ++i) {
        double *q = s->o.Q[0] + i + i * nx0;
        s->x0_added[i] = s->x0_curvature > 0.0 && lbx[x0 + i] == ubx[x0 + i]
                         ? s->x0_curvature * (1.0 + fabs(*q)) : 0.0;
        *q += s->x0_added[i];
    }
    /* per-stage setters: the wheel's d_ocp_qp_set_all does not match its header */
    for (k = 0; k <= N; ++k) {
        if (k < N) {
            d_ocp_qp_set_A(k, s->o.A[k], &s->qp);
            d_ocp_qp_set_B(k, s->o.B[k], &s->qp);
            d_ocp_qp_set_b(k, s->o.b[k], &s->qp);
        }
        d_ocp_qp_set_Q(k, s->o.Q[k], &s->qp);
        d_ocp_qp_set_q(k, (double *)g + s->x_offset[k], &s->qp);
        if (s->o.nu[k]) {
            d_ocp_qp_set_S(k, s->o.S[k], &s->qp);
            d_ocp_qp_set_R(k, s->o.R[k], &s->qp);
            d_ocp_qp_set_r(k, (double *)g + s->u_offset[k], &s->qp);
        }
        if (s->o.nbx[k]) {
            d_ocp_qp_set_lbx(k, s->o.lbx[k], &s->qp);
            d_ocp_qp_set_ubx(k, s->o.ubx[k], &s->qp);
        }
        if (s->o.nbu[k]) {
            d_ocp_qp_set_lbu(k, s->o.lbu[k], &s->qp);
            d_ocp_qp_set_ubu(k, s->o.ubu[k], &s->qp);
        }
        if (s->o.ng[k]) {
            d_ocp_qp_set_C(k, s->o.C[k], &s->qp);
            d_ocp_qp_set_D(k, s->o.D[k], &s->qp);
            d_ocp_qp_set_lg(k, s->o.lg[k], &s->qp);
            d_ocp_qp_set_ug(k, s->o.ug[k], &s->qp);
        }
    }
    if (s->cond.blocks)
        part_cond_solve(&s->cond, &s->qp, &s->sol, &s->arg, &s->ws);
    else
        d_ocp_qp_ipm_solve(&s->qp, &s->sol, &s->arg, &s->ws);
    d_ocp_qp_ipm_get_status(&s->ws, &status);
    d_ocp_qp_ipm_get_iter(&s->ws, &iterations);
    info[0] = status;
    info[1] = iterations;
    for (i = 0; i < nx0; ++i) s->o.Q[0][i + i * nx0] -= s->x0_added[i];  /* unmapped entries */

    memset(lam_a, 0, s->na * sizeof(double));
    memset(lam_x, 0, s->nw * sizeof(double));
    const int *box_x = s->box_x, *box_u = s->box_u, *general = s->general_row;
    for (k = 0; k <= N; ++k) {
        d_ocp_qp_sol_get_x(k, &s->sol, step + s->x_offset[k]);
        if (s->o.nu[k]) d_ocp_qp_sol_get_u(k, &s->sol, step + s->u_offset[k]);
        if (k < N) d_ocp_qp_sol_get_pi(k, &s->sol, lam_a + s->gap_row[k]);
        box_x = scatter_multipliers(s, k, s->o.nbx[k], d_ocp_qp_sol_get_lam_lbx,
                                    d_ocp_qp_sol_get_lam_ubx, box_x, lam_x);
        box_u = scatter_multipliers(s, k, s->o.nbu[k], d_ocp_qp_sol_get_lam_lbu,
                                    d_ocp_qp_sol_get_lam_ubu, box_u, lam_x);
        general = scatter_multipliers(s, k, s->o.ng[k], d_ocp_qp_sol_get_lam_lg,
                                      d_ocp_qp_sol_get_lam_ug, general, lam_a);
    }
    /* H' = H + D on x_0: H' dw + ... + lam' = 0 is H dw + ... + (lam' + D dw) = 0 */
    for (i = 0; i < nx0; ++i) lam_x[x0 + i] += s->x0_added[i] * step[x0 + i];
}
