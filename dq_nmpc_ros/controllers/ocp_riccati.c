/* Riccati recursions on an OCP-structured QP's stage blocks, for hpipm_direct.c (which
 * includes this file). No HPIPM here: plain C on the blocks the binding fills.
 *
 * The QP, stages k = 0..N, x_0 fixed:
 *   min  sum_k 1/2 [x;u]' [Q S'; S R] [x;u] + q'x + r'u
 *   s.t. x_{k+1} = A_k x_k + B_k u_k + b_k,  lbx <= x[idxbx] <= ubx,  lbu <= u[idxbu] <= ubu,
 *        lg <= C x + D u <= ug.
 * Blocks are column-major with their own row count as leading dimension (A: nx_{k+1} x nx_k,
 * B: nx_{k+1} x nu_k, S: nu x nx, C: ng x nx, D: ng x nu). The kernels copy them into LD x LD
 * zero-padded blocks, so that a column is four 4-double vectors and a product sums in
 * registers; blocks larger than LD are not handled (the callers check ocp_fits).
 */
#include <math.h>
#include <string.h>

#define LD 16
/* LD x LD blocks of work space that ocp_riccati_backward needs. */
#define OCP_RICCATI_BLOCKS 12
/* The factors ocp_riccati_backward stores for ocp_forward: offsets within a stage's
 * OCP_STAGE_FACTORS doubles, each block compact (leading dimension its own row count). */
#define F_L 0                          /* L_k, nu x nu */
#define F_G (LD * LD)                  /* L_k^{-1} G_k, nu x nx */
#define F_H (2 * LD * LD)              /* L_k^{-1} (r + B'(P b + p)), nu */
#define F_INVERSE (2 * LD * LD + LD)   /* 1 / diag(L_k), nu */
#define F_P (2 * LD * LD + 2 * LD)     /* P_{k+1}, nx_{k+1} x nx_{k+1} */
#define F_PV (3 * LD * LD + 2 * LD)    /* p_{k+1}, nx_{k+1} */
#define OCP_STAGE_FACTORS (3 * LD * LD + 3 * LD)
/* A held variable (a bound active in the multipliers) gets this times (1 + |its diagonal|). */
#define ACTIVE_CURVATURE 1e8

typedef struct {
    int N;
    int *nx, *nu, *nbx, *nbu, *ng, *ns;
    double **A, **B, **b, **Q, **S, **R, **lbx, **ubx, **lbu, **ubu, **C, **D, **lg, **ug;
    int **idxbx, **idxbu;
} ocp_blocks;

typedef double v4d __attribute__((vector_size(32), aligned(8)));

static int ocp_fits(const ocp_blocks *o) {
    int k;
    for (k = 0; k <= o->N; ++k)
        if (o->nx[k] > LD || o->nu[k] > LD) return 0;
    return 1;
}

/* c (LD x n) = a (LD x p) * b (the first p rows of LD x n), all with leading dimension LD.
 * Two columns at a time: eight independent sums hide the adds' latency. */
static void gemm_ld(int n, int p, const double *restrict a, const double *restrict b,
                    double *restrict c) {
    int j, l;
    for (j = 0; j + 1 < n; j += 2) {
        v4d c0 = {0.0}, c1 = {0.0}, c2 = {0.0}, c3 = {0.0};
        v4d d0 = {0.0}, d1 = {0.0}, d2 = {0.0}, d3 = {0.0};
        for (l = 0; l < p; ++l) {
            const v4d *al = (const v4d *)(a + l * LD);
            double blj = b[l + j * LD], blk = b[l + (j + 1) * LD];
            c0 += al[0] * blj; c1 += al[1] * blj; c2 += al[2] * blj; c3 += al[3] * blj;
            d0 += al[0] * blk; d1 += al[1] * blk; d2 += al[2] * blk; d3 += al[3] * blk;
        }
        v4d *cj = (v4d *)(c + j * LD), *ck = (v4d *)(c + (j + 1) * LD);
        cj[0] = c0; cj[1] = c1; cj[2] = c2; cj[3] = c3;
        ck[0] = d0; ck[1] = d1; ck[2] = d2; ck[3] = d3;
    }
    if (j < n) {
        v4d c0 = {0.0}, c1 = {0.0}, c2 = {0.0}, c3 = {0.0};
        for (l = 0; l < p; ++l) {
            const v4d *al = (const v4d *)(a + l * LD);
            double blj = b[l + j * LD];
            c0 += al[0] * blj; c1 += al[1] * blj; c2 += al[2] * blj; c3 += al[3] * blj;
        }
        v4d *cj = (v4d *)(c + j * LD);
        cj[0] = c0; cj[1] = c1; cj[2] = c2; cj[3] = c3;
    }
}

/* dst (leading dimension LD) = src (m x n, leading dimension ld_src), or its transpose
 * (n x m) when transposed; entries of dst outside that block are left as they are (zero:
 * see clear_blocks). */
static void pad(int m, int n, const double *src, int ld_src, double *dst, int transposed) {
    int i, j;
    for (j = 0; j < n; ++j)
        for (i = 0; i < m; ++i) dst[transposed ? j + i * LD : i + j * LD] = src[i + j * ld_src];
}

/* Zero the work blocks: the products read whole LD-row columns, so the padding must be zero.
 * pad and the recursion write only inside a stage's dimensions, so this is needed again only
 * when they change from one stage to the next. */
static void clear_blocks(double *blocks, int count) {
    memset(blocks, 0, sizeof(double) * (size_t)count * LD * LD);
}

/* y (m) = y + a (m x n, leading dimension lda) x (n): columns scaled and added, so that the
 * loop vectorizes (strict floating point does not reorder a dot product's sum). */
static void gemv(int m, int n, const double *restrict a, int lda, const double *restrict x,
                 double *restrict y) {
    int i, j;
    for (j = 0; j < n; ++j) {
        double xj = x[j];
        for (i = 0; i < m; ++i) y[i] += a[i + j * lda] * xj;
    }
}

/* dst (m x n, leading dimension m) = the block src (leading dimension LD). */
static void compact(int m, int n, const double *src, double *dst) {
    int j;
    for (j = 0; j < n; ++j) memcpy(dst + j * m, src + j * LD, sizeof(double) * m);
}

/* M (n x n, leading dimension LD) = L L' in place (lower); inverse (n) = 1 / diag(L).
 * 0 at a pivot below 1e-12 of its diagonal entry or not positive (NaN included), else 1. */
static int cholesky_ld(int n, double *M, double *inverse) {
    int i, j, l;
    for (j = 0; j < n; ++j) {
        double diagonal = M[j + j * LD], pivot = diagonal;
        for (l = 0; l < j; ++l) pivot -= M[j + l * LD] * M[j + l * LD];
        if (!(pivot > 1e-12 * fabs(diagonal)) || !(pivot > 0.0)) return 0;
        pivot = sqrt(pivot);
        M[j + j * LD] = pivot;
        inverse[j] = 1.0 / pivot;
        for (i = j + 1; i < n; ++i) {
            double v = M[i + j * LD];
            for (l = 0; l < j; ++l) v -= M[i + l * LD] * M[j + l * LD];
            M[i + j * LD] = v * inverse[j];
        }
    }
    return 1;
}

/* x (n x m, leading dimension ld) <- L^{-1} x, L the n x n lower factor (leading dimension
 * LD) and inverse its diagonal's reciprocals, as cholesky_ld left them. */
static void forward_substitute(int n, int m, const double *L, const double *inverse, double *x,
                               int ld) {
    int i, j, l;
    for (j = 0; j < m; ++j)
        for (i = 0; i < n; ++i) {
            double v = x[i + j * ld];
            for (l = 0; l < i; ++l) v -= L[i + l * LD] * x[l + j * ld];
            x[i + j * ld] = v * inverse[i];
        }
}

/* The Riccati recursion backward from stage N, on Q, S, R, A, B (x_0 fixed: no P_0; the
 * inequalities left out). Each stage's reduced Hessian M_k = R + B'P_{k+1}B must have only
 * positive pivots (cholesky_ld); returns 0 at the first that does not, else 1. NaN or inf in
 * the blocks reaches a pivot through P and fails it. P is kept symmetric by its lower
 * triangle (as HPIPM's recursion keeps it).
 * lam_x (nw) or NULL: the variables whose |lam_x| > active are held at their bounds (their
 * diagonal gets ACTIVE_CURVATURE (1 + |own diagonal entry|)).
 * g (nw) or NULL: with the linear terms (q, r from g, b), storing for each stage k < N, in
 * factors + k OCP_STAGE_FACTORS, the blocks F_L ... F_PV (G_k = S + B'PA; P_{k+1}, p_{k+1}:
 * x_{k+1}'s cost to go) for ocp_forward.
 * work: OCP_RICCATI_BLOCKS LD x LD blocks, 32-byte aligned. */
static int ocp_riccati_backward(const ocp_blocks *o, const int *x_offset, const int *u_offset,
                                const double *lam_x, double active, const double *g,
                                double *factors, double *work) {
    int N = o->N, k, i, j, nx_last = -1, nu_last = -1;
    double *P = work, *A = P + LD * LD, *At = A + LD * LD, *B = At + LD * LD;
    double *Bt = B + LD * LD, *PA = Bt + LD * LD, *PB = PA + LD * LD, *M = PB + LD * LD;
    double *G = M + LD * LD, *Gt = G + LD * LD, *T = Gt + LD * LD, *GG = T + LD * LD;
    double p[LD] = {0.0}, v[LD], h[LD], inverse[LD];
    int n = o->nx[N];
    clear_blocks(work, OCP_RICCATI_BLOCKS);
    pad(n, n, o->Q[N], n, P, 0);
    for (i = 0; i < n; ++i) {
        if (lam_x && fabs(lam_x[x_offset[N] + i]) > active)
            P[i + i * LD] += ACTIVE_CURVATURE * (1.0 + fabs(o->Q[N][i + i * n]));
        if (g) p[i] = g[x_offset[N] + i];
    }
    for (k = N - 1; k >= 0; --k) {
        int nx1 = o->nx[k + 1], nxk = o->nx[k], nuk = o->nu[k];
        double *f = g ? factors + (size_t)k * OCP_STAGE_FACTORS : NULL;
        if ((nx_last >= 0 && nxk != nx_last) || (nu_last >= 0 && nuk != nu_last)) {
            clear_blocks(work + LD * LD, OCP_RICCATI_BLOCKS - 1);  /* all but P */
        }
        nx_last = nxk; nu_last = nuk;
        /* PB = P B; M = R + B' P B, G = S + B' P A (as (A' P B)': 16 x nu, not 16 x nx) */
        pad(nx1, nuk, o->B[k], nx1, B, 0);
        pad(nx1, nuk, o->B[k], nx1, Bt, 1);
        pad(nx1, nxk, o->A[k], nx1, At, 1);
        gemm_ld(nuk, nx1, P, B, PB);
        gemm_ld(nuk, nx1, Bt, PB, M);
        gemm_ld(nuk, nx1, At, PB, T);
        for (j = 0; j < nuk; ++j)
            for (i = 0; i < nuk; ++i) M[i + j * LD] += o->R[k][i + j * nuk];
        for (j = 0; j < nxk; ++j)
            for (i = 0; i < nuk; ++i) G[i + j * LD] = T[j + i * LD] + o->S[k][i + j * nuk];
        for (i = 0; i < nuk; ++i)
            if (lam_x && fabs(lam_x[u_offset[k] + i]) > active)
                M[i + i * LD] += ACTIVE_CURVATURE * (1.0 + fabs(o->R[k][i + i * nuk]));
        if (g) {  /* v = P b + p; h = r + B' v */
            compact(nx1, nx1, P, f + F_P);
            memcpy(f + F_PV, p, sizeof(double) * nx1);
            memcpy(v, p, sizeof(double) * nx1);
            gemv(nx1, nx1, P, LD, o->b[k], v);
            for (i = 0; i < nuk; ++i) h[i] = g[u_offset[k] + i];
            gemv(nuk, nx1, Bt, LD, v, h);
        }
        if (!cholesky_ld(nuk, M, inverse)) return 0;
        /* G <- L^{-1} G, h <- L^{-1} h */
        forward_substitute(nuk, nxk, M, inverse, G, LD);
        if (g) {
            forward_substitute(nuk, 1, M, inverse, h, LD);
            compact(nuk, nuk, M, f + F_L);
            compact(nuk, nxk, G, f + F_G);
            memcpy(f + F_H, h, sizeof(double) * nuk);
            memcpy(f + F_INVERSE, inverse, sizeof(double) * nuk);
        }
        if (k == 0) break;  /* x_0 is fixed: no P_0 */
        /* P_k = Q + A' P A - G' G from its lower triangle, with the held states;
         * p_k = q + A'v - G'h */
        pad(nx1, nxk, o->A[k], nx1, A, 0);
        pad(nuk, nxk, G, LD, Gt, 1);
        gemm_ld(nxk, nx1, P, A, PA);
        gemm_ld(nxk, nx1, At, PA, T);
        gemm_ld(nxk, nuk, Gt, G, GG);
        for (j = 0; j < nxk; ++j) {
            for (i = j; i < nxk; ++i)
                P[i + j * LD] = o->Q[k][i + j * nxk] + T[i + j * LD] - GG[i + j * LD];
            for (i = 0; i < j; ++i) P[i + j * LD] = P[j + i * LD];
        }
        for (i = 0; i < nxk; ++i)
            if (lam_x && fabs(lam_x[x_offset[k] + i]) > active)
                P[i + i * LD] += ACTIVE_CURVATURE * (1.0 + fabs(o->Q[k][i + i * nxk]));
        if (g) {
            for (i = 0; i < nxk; ++i) p[i] = g[x_offset[k] + i];
            for (i = 0; i < nuk; ++i) h[i] = -h[i];
            gemv(nxk, nx1, At, LD, v, p);
            gemv(nxk, nuk, Gt, LD, h, p);
        }
    }
    return 1;
}

/* The minimizer of the equality-constrained QP and its dynamics' multipliers, from the
 * factors ocp_riccati_backward stored (with g), x_0 = x0: writes x_k and u_k into w at
 * x_offset[k], u_offset[k], and pi_k = P_{k+1} x_{k+1} + p_{k+1} (the cost to go's gradient:
 * the multiplier of x_{k+1} = A_k x_k + B_k u_k + b_k) into pi + gap_row[k]. */
static void ocp_forward(const ocp_blocks *o, const int *x_offset, const int *u_offset,
                        const int *gap_row, const double *x0, const double *factors, double *w,
                        double *pi) {
    int N = o->N, k, i, j;
    memcpy(w + x_offset[0], x0, sizeof(double) * o->nx[0]);
    for (k = 0; k < N; ++k) {
        int nxk = o->nx[k], nuk = o->nu[k], nx1 = o->nx[k + 1];
        const double *f = factors + (size_t)k * OCP_STAGE_FACTORS, *L = f + F_L;
        const double *inverse = f + F_INVERSE;
        const double *x = w + x_offset[k];
        double *u = w + u_offset[k], *next = w + x_offset[k + 1], *multiplier = pi + gap_row[k];
        double v[LD];
        /* u = -L^{-T} (L^{-1}G x + L^{-1}h) */
        memcpy(v, f + F_H, sizeof(double) * nuk);
        gemv(nuk, nxk, f + F_G, nuk, x, v);
        for (i = nuk - 1; i >= 0; --i) {
            double sum = v[i];
            for (j = i + 1; j < nuk; ++j) sum += L[j + i * nuk] * u[j];
            u[i] = -sum * inverse[i];
        }
        memcpy(next, o->b[k], sizeof(double) * nx1);
        gemv(nx1, nxk, o->A[k], nx1, x, next);
        gemv(nx1, nuk, o->B[k], nx1, u, next);
        memcpy(multiplier, f + F_PV, sizeof(double) * nx1);
        gemv(nx1, nx1, f + F_P, nx1, next, multiplier);
    }
}

/* 1 if w (the x_k, u_k at x_offset, u_offset) meets every box of stages 1..N (and the input
 * boxes of stage 0) and every general row, else 0. x_0's box is not checked. */
static int ocp_inequalities_hold(const ocp_blocks *o, const int *x_offset, const int *u_offset,
                                 const double *w) {
    int k, i, j;
    for (k = 0; k <= o->N; ++k) {
        const double *x = w + x_offset[k], *u = w + u_offset[k];
        if (k > 0)
            for (i = 0; i < o->nbx[k]; ++i) {
                double value = x[o->idxbx[k][i]];
                if (!(value >= o->lbx[k][i] && value <= o->ubx[k][i])) return 0;
            }
        for (i = 0; i < o->nbu[k]; ++i) {
            double value = u[o->idxbu[k][i]];
            if (!(value >= o->lbu[k][i] && value <= o->ubu[k][i])) return 0;
        }
        for (i = 0; i < o->ng[k]; ++i) {
            double value = 0.0;
            for (j = 0; j < o->nx[k]; ++j) value += o->C[k][i + j * o->ng[k]] * x[j];
            for (j = 0; j < o->nu[k]; ++j) value += o->D[k][i + j * o->ng[k]] * u[j];
            if (!(value >= o->lg[k][i] && value <= o->ug[k][i])) return 0;
        }
    }
    return 1;
}

/* The force x_0's pin takes at the minimizer w with dynamics' multipliers pi (no inequality
 * active): Q_0 x_0 + S_0' u_0 + q_0 + A_0' pi_0 (nx_0, into out). */
static void ocp_x0_force(const ocp_blocks *o, const int *x_offset, const int *u_offset,
                         const int *gap_row, const double *g, const double *w,
                         const double *pi, double *out) {
    int i, j, nx0 = o->nx[0], nu0 = o->nu[0], nx1 = o->N > 0 ? o->nx[1] : 0;
    const double *x = w + x_offset[0], *u = w + u_offset[0];
    memcpy(out, g + x_offset[0], sizeof(double) * nx0);
    gemv(nx0, nx0, o->Q[0], nx0, x, out);
    for (i = 0; i < nx0; ++i) {
        double sum = 0.0;
        for (j = 0; j < nu0; ++j) sum += o->S[0][j + i * nu0] * u[j];
        for (j = 0; j < nx1; ++j) sum += o->A[0][j + i * nx1] * pi[gap_row[0] + j];
        out[i] += sum;
    }
}
