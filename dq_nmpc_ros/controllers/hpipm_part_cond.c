/* HPIPM's partial condensing around one OCP QP, for hpipm_direct.c (which includes this file
 * after its `take`).
 *
 * A part_cond condenses a QP of N stages into `blocks` stages (qp2), on which the interior
 * point runs; its solution (sol2) is expanded back to the N stages. The condensing runs the
 * classical Riccati-like recursion whatever the interior point's ric_alg: the square-root one
 * needs every stage's Hessian block positive definite, which Gauss-Newton's and the
 * convexified exact cost's need not be. With it, regulation under the controller's schedule
 * (seed 0) had 4 of 600 DQ-NMPC trials end their QPs in qp_failed and diverge; with the
 * classical one all 600 converge.
 */
#include <hpipm_d_part_cond.h>

typedef struct {
    int blocks;  /* 0: not condensed (part_cond_create not called or failed) */
    int *block_size;
    char *memory, *data;  /* the two allocations behind everything below */
    size_t arg_offset;    /* room for the interior point's arg on dim2, in data */
    struct d_ocp_qp_dim dim2;
    struct d_ocp_qp qp2;
    struct d_ocp_qp_sol sol2;
    struct d_part_cond_qp_arg arg;
    struct d_part_cond_qp_ws ws;
} part_cond;

/* Set up the condensing of QPs of dimensions `dim` (N stages) into `blocks` in (0, N) stages,
 * with room for an interior-point arg of ipm_arg_size(dim2) bytes at part_cond_arg_memory.
 * Returns 0 when memory is short (call part_cond_free either way). */
static int part_cond_create(part_cond *c, struct d_ocp_qp_dim *dim, int N, int blocks) {
    hpipm_size_t dim2_size = d_ocp_qp_dim_memsize(blocks);
    hpipm_size_t arg_size = d_part_cond_qp_arg_memsize(blocks);
    /* the block sizes, dim2 and the arg first: the workspace's size depends on them */
    char *cursor = c->memory = calloc(1, (N + 1) * sizeof(int) + dim2_size + arg_size + 64 * 3);
    if (!cursor) return 0;
    c->block_size = take(&cursor, (size_t)(N + 1) * sizeof(int));
    d_part_cond_qp_compute_block_size(N, blocks, c->block_size);
    d_ocp_qp_dim_create(blocks, &c->dim2, take(&cursor, dim2_size));
    d_part_cond_qp_compute_dim(dim, c->block_size, &c->dim2);
    d_part_cond_qp_arg_create(blocks, &c->arg, take(&cursor, arg_size));
    d_part_cond_qp_arg_set_default(&c->arg);
    d_part_cond_qp_arg_set_ric_alg(0, &c->arg);
    hpipm_size_t ws_size = d_part_cond_qp_ws_memsize(dim, c->block_size, &c->dim2, &c->arg);
    hpipm_size_t qp_size = d_ocp_qp_memsize(&c->dim2), sol_size = d_ocp_qp_sol_memsize(&c->dim2);
    hpipm_size_t ipm_arg_size = d_ocp_qp_ipm_arg_memsize(&c->dim2);
    cursor = c->data = calloc(1, ws_size + qp_size + sol_size + ipm_arg_size + 64 * 4);
    if (!cursor) return 0;
    d_part_cond_qp_ws_create(dim, c->block_size, &c->dim2, &c->arg, &c->ws,
                             take(&cursor, ws_size));
    d_ocp_qp_create(&c->dim2, &c->qp2, take(&cursor, qp_size));
    d_ocp_qp_sol_create(&c->dim2, &c->sol2, take(&cursor, sol_size));
    c->arg_offset = (size_t)(cursor - c->data);
    c->blocks = blocks;
    return 1;
}

/* The memory for the interior point's arg on dim2 (part_cond_create reserved it). */
static void *part_cond_arg_memory(part_cond *c) {
    return c->data + c->arg_offset;
}

/* Condense qp, run the interior point on qp2 and expand its solution into sol. */
static void part_cond_solve(part_cond *c, struct d_ocp_qp *qp, struct d_ocp_qp_sol *sol,
                            struct d_ocp_qp_ipm_arg *ipm_arg, struct d_ocp_qp_ipm_ws *ipm_ws) {
    d_part_cond_qp_cond(qp, &c->qp2, &c->arg, &c->ws);
    d_ocp_qp_ipm_solve(&c->qp2, &c->sol2, ipm_arg, ipm_ws);
#ifdef HD_HPIPM_NSBX  /* newer HPIPM: the expansion also reads the condensed QP */
    d_part_cond_qp_expand_sol(qp, &c->qp2, &c->sol2, sol, &c->arg, &c->ws);
#else
    d_part_cond_qp_expand_sol(qp, &c->sol2, sol, &c->arg, &c->ws);
#endif
}

static void part_cond_free(part_cond *c) {
    free(c->memory);
    free(c->data);
    c->memory = c->data = NULL;
}
