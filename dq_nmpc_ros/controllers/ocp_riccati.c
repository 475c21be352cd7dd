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
/* Doubles per stage of the factors ocp_riccati_backward stores for ocp_forward. */
#define OCP_STAGE_FACTORS (LD * LD + LD * LD + LD)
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

/* dst (leading dimension LD, zero elsewhere) = src (m x n, leading dimension ld_src), or
 * its transpose (n x m) when transposed. */
static void pad(int m, int n, const double *src, int ld_src, double *dst, int transposed) {
    int i, j;
    memset(dst, 0, sizeof(double) * LD * LD);
    for (j = 0; j < n; ++j)
        for (i = 0; i < m; ++i) dst[transposed ? j + i * LD : i + j * LD] = src[i + j * ld_src];
}

/* M (n x n, leading dimension LD) = L L' in place (lower). 0 at a pivot below 1e-12 of its
 * diagonal entry or not positive (NaN included), else 1. */
static int cholesky_ld(int n, double *M) {
    int i, j, l;
    for (j = 0; j < n; ++j) {
        double diagonal = M[j + j * LD], pivot = diagonal;
        for (l = 0; l < j; ++l) pivot -= M[j + l * LD] * M[j + l * LD];
        if (!(pivot > 1e-12 * fabs(diagonal)) || !(pivot > 0.0)) return 0;
        pivot = sqrt(pivot);
        M[j + j * LD] = pivot;
        for (i = j + 1; i < n; ++i) {
            double v = M[i + j * LD];
            for (l = 0; l < j; ++l) v -= M[i + l * LD] * M[j + l * LD];
            M[i + j * LD] = v / pivot;
        }
    }
    return 1;
}

/* x (n x m, leading dimension ld) <- L^{-1} x, L the n x n lower factor (leading dimension
 * LD) cholesky_ld left. */
static void forward_substitute(int n, int m, const double *L, double *x, int ld) {
    int i, j, l;
    for (j = 0; j < m; ++j)
        for (i = 0; i < n; ++i) {
            double v = x[i + j * ld];
            for (l = 0; l < i; ++l) v -= L[i + l * LD] * x[l + j * ld];
            x[i + j * ld] = v / L[i + i * LD];
        }
}

/* The Riccati recursion backward from stage N, on Q, S, R, A, B (x_0 fixed: no P_0; the
 * inequalities left out). Each stage's reduced Hessian M_k = R + B'P_{k+1}B must have only
 * positive pivots (cholesky_ld); returns 0 at the first that does not, else 1. NaN or inf in
 * the blocks reaches a pivot through P and fails it.
 * lam_x (nw) or NULL: the variables whose |lam_x| > active are held at their bounds (their
 * diagonal gets ACTIVE_CURVATURE (1 + |own diagonal entry|)).
 * g (nw) or NULL: with the linear terms (q, r from g, b), storing for each stage k < N, in
 * factors + k OCP_STAGE_FACTORS: L_k (nu x nu), L_k^{-1} G_k (nu x nx, G = S + B'PA) and
 * L_k^{-1} (r + B'(P b + p)) (nu), all with leading dimension nu; see ocp_forward.
 * work: OCP_RICCATI_BLOCKS LD x LD blocks, 32-byte aligned. */
static int ocp_riccati_backward(const ocp_blocks *o, const int *x_offset, const int *u_offset,
                                const double *lam_x, double active, const double *g,
                                double *factors, double *work) {
    int N = o->N, k, i, j, l;
    double *P = work, *A = P + LD * LD, *At = A + LD * LD, *B = At + LD * LD;
    double *Bt = B + LD * LD, *PA = Bt + LD * LD, *PB = PA + LD * LD, *M = PB + LD * LD;
    double *G = M + LD * LD, *Gt = G + LD * LD, *T = Gt + LD * LD, *GG = T + LD * LD;
    double p[LD], v[LD], h[LD];
    int n = o->nx[N];
    pad(n, n, o->Q[N], n, P, 0);
    for (i = 0; i < n; ++i) {
        if (lam_x && fabs(lam_x[x_offset[N] + i]) > active)
            P[i + i * LD] += ACTIVE_CURVATURE * (1.0 + fabs(o->Q[N][i + i * n]));
        p[i] = g ? g[x_offset[N] + i] : 0.0;
    }
    for (k = N - 1; k >= 0; --k) {
        int nx1 = o->nx[k + 1], nxk = o->nx[k], nuk = o->nu[k];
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
        if (g) {  /* v = P b + p (P symmetric: by columns); h = r + B' v */
            for (i = 0; i < nx1; ++i) {
                double sum = p[i];
                for (j = 0; j < nx1; ++j) sum += P[j + i * LD] * o->b[k][j];
                v[i] = sum;
            }
            for (i = 0; i < nuk; ++i) {
                double sum = g[u_offset[k] + i];
                for (j = 0; j < nx1; ++j) sum += o->B[k][j + i * nx1] * v[j];
                h[i] = sum;
            }
        }
        if (!cholesky_ld(nuk, M)) return 0;
        /* G <- L^{-1} G, h <- L^{-1} h */
        forward_substitute(nuk, nxk, M, G, LD);
        if (g) {
            forward_substitute(nuk, 1, M, h, LD);
            double *f = factors + (size_t)k * OCP_STAGE_FACTORS;
            for (j = 0; j < nuk; ++j)
                for (i = 0; i < nuk; ++i) f[i + j * nuk] = M[i + j * LD];
            f += nuk * nuk;
            for (j = 0; j < nxk; ++j)
                for (i = 0; i < nuk; ++i) f[i + j * nuk] = G[i + j * LD];
            memcpy(f + nuk * nxk, h, sizeof(double) * nuk);
        }
        if (k == 0) break;  /* x_0 is fixed: no P_0 */
        /* P_k = Q + A' P A - G' G, symmetrized, with the held states; p_k = q + A'v - G'h */
        pad(nx1, nxk, o->A[k], nx1, A, 0);
        pad(nuk, nxk, G, LD, Gt, 1);
        gemm_ld(nxk, nx1, P, A, PA);
        gemm_ld(nxk, nx1, At, PA, T);
        gemm_ld(nxk, nuk, Gt, G, GG);
        memset(P, 0, sizeof(double) * LD * LD);
        for (j = 0; j < nxk; ++j)
            for (i = 0; i < nxk; ++i)
                P[i + j * LD] = o->Q[k][i + j * nxk] + 0.5 * (T[i + j * LD] + T[j + i * LD])
                                - 0.5 * (GG[i + j * LD] + GG[j + i * LD]);
        for (i = 0; i < nxk; ++i) {
            if (lam_x && fabs(lam_x[x_offset[k] + i]) > active)
                P[i + i * LD] += ACTIVE_CURVATURE * (1.0 + fabs(o->Q[k][i + i * nxk]));
            if (g) {
                double sum = g[x_offset[k] + i];
                for (j = 0; j < nx1; ++j) sum += o->A[k][j + i * nx1] * v[j];
                for (l = 0; l < nuk; ++l) sum -= G[l + i * LD] * h[l];
                p[i] = sum;
            }
        }
    }
    return 1;
}

/* The minimizer of the equality-constrained QP from the factors ocp_riccati_backward stored
 * (with g), x_0 = x0: writes x_k and u_k into w at x_offset[k], u_offset[k]. */
static void ocp_forward(const ocp_blocks *o, const int *x_offset, const int *u_offset,
                        const double *x0, const double *factors, double *w) {
    int N = o->N, k, i, j;
    memcpy(w + x_offset[0], x0, sizeof(double) * o->nx[0]);
    for (k = 0; k < N; ++k) {
        int nxk = o->nx[k], nuk = o->nu[k], nx1 = o->nx[k + 1];
        const double *f = factors + (size_t)k * OCP_STAGE_FACTORS, *L = f;
        const double *Gt = f + nuk * nuk, *ht = Gt + nuk * nxk;
        const double *x = w + x_offset[k];
        double *u = w + u_offset[k], *next = w + x_offset[k + 1];
        /* u = -L^{-T} (L^{-1}G x + L^{-1}h) */
        for (i = nuk - 1; i >= 0; --i) {
            double sum = ht[i];
            for (j = 0; j < nxk; ++j) sum += Gt[i + j * nuk] * x[j];
            for (j = i + 1; j < nuk; ++j) sum += L[j + i * nuk] * u[j];
            u[i] = -sum / L[i + i * nuk];
        }
        for (i = 0; i < nx1; ++i) {
            double sum = o->b[k][i];
            for (j = 0; j < nxk; ++j) sum += o->A[k][i + j * nx1] * x[j];
            for (j = 0; j < nuk; ++j) sum += o->B[k][i + j * nx1] * u[j];
            next[i] = sum;
        }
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

/* The dynamics' multipliers of the minimizer w, from the stationarity in x_N, ..., x_1
 * (no inequality active): pi_{N-1} = Q_N x_N + q_N,
 * pi_{k-1} = Q_k x_k + S_k' u_k + q_k + A_k' pi_k; written to pi + gap_row[k] (nx_{k+1}
 * each). x0_force (nx_0) = Q_0 x_0 + S_0' u_0 + q_0 + A_0' pi_0, the force x_0's pin takes. */
static void ocp_dynamics_multipliers(const ocp_blocks *o, const int *x_offset,
                                     const int *u_offset, const int *gap_row, const double *g,
                                     const double *w, double *pi, double *x0_force) {
    int k, i, j;
    for (k = o->N; k >= 0; --k) {
        int nxk = o->nx[k], nuk = o->nu[k];
        const double *x = w + x_offset[k], *u = w + u_offset[k];
        const double *next = k < o->N ? pi + gap_row[k] : NULL;
        double *out = k > 0 ? pi + gap_row[k - 1] : x0_force;
        for (i = 0; i < nxk; ++i) {
            double sum = g[x_offset[k] + i];
            for (j = 0; j < nxk; ++j) sum += o->Q[k][i + j * nxk] * x[j];
            for (j = 0; j < nuk; ++j) sum += o->S[k][j + i * nuk] * u[j];
            if (next)
                for (j = 0; j < o->nx[k + 1]; ++j) sum += o->A[k][j + i * o->nx[k + 1]] * next[j];
            out[i] = sum;
        }
    }
}
