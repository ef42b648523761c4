/*
 * Standalone model of the SOF-PD paper's Table 3 trajectory
 * (reference_fmu/references.py, Table3Params and Table3Trajectory): a[i],
 * b[i], c[i], omega[i], beta[i] onto reference_fmu/native/table3_core.c, the
 * core the pythonfmu FMU binds.
 */
#include <stdio.h>
#include <string.h>

#include "table3_core.h"
#include "vg_model.h"
#include "vg_vars.h"

#define N VG_N_JOINTS
#define N_COEFFS TABLE3_N_COEFFS

typedef struct {
    double cfg[1 + N_COEFFS * N + 2 * N];
    double io[1 + 3 * N];
} model_ctx;

static vg_result table3_init(void *c, const vg_value *v, char *msg, size_t len)
{
    model_ctx *ctx = (model_ctx *)c;
    char jname[64];
    if (!vg_check_vector(msg, len, "a", v, VR_a, N, 0) || !vg_check_vector(msg, len, "b", v, VR_b, N, 0) ||
        !vg_check_vector(msg, len, "c", v, VR_c, N, 0) ||
        !vg_check_vector(msg, len, "omega", v, VR_omega, N, 0) ||
        !vg_check_vector(msg, len, "beta", v, VR_beta, N, 0))
        return VG_BAD_PARAMETER;
    for (int g = 0; g < 2; g++)
        for (int i = 0; i < N; i++) {
            const double x = v[(g ? VR_beta : VR_omega) + i].r;
            if (!(x > 0)) {
                snprintf(jname, sizeof jname, "%s[%d]", g ? "beta" : "omega", i + 1);
                snprintf(msg, len, "%s must be > 0 for every joint; got %s=%g", g ? "beta" : "omega",
                         jname, x);
                return VG_BAD_PARAMETER;
            }
        }
    if (table3_core_abi() != TABLE3_CORE_ABI) {
        snprintf(msg, len, "table3_core.c has layout version %d, this model needs %d",
                 table3_core_abi(), TABLE3_CORE_ABI);
        return VG_BAD_PARAMETER;
    }
    memset(ctx, 0, sizeof *ctx);
    ctx->cfg[0] = N;
    double *k = ctx->cfg + 1;
    for (int i = 0; i < N; i++, k += N_COEFFS) {
        /* Table3Trajectory._coeffs, each product formed left to right as there */
        const double a = v[VR_a + i].r, b = v[VR_b + i].r, cc = v[VR_c + i].r;
        const double w = v[VR_omega + i].r, beta = v[VR_beta + i].r;
        k[0] = a;
        k[1] = b;
        k[2] = cc;
        k[3] = cc * w;
        k[4] = 2.0 * cc * w;
        k[5] = cc * (w * w);
        k[6] = 3.0 * beta;
        k[7] = 6.0 * beta;
        k[8] = 9.0 * (beta * beta);
        ctx->cfg[1 + N_COEFFS * N + i] = -beta;
        ctx->cfg[1 + N_COEFFS * N + N + i] = w;
    }
    return VG_OK;
}

static vg_result table3_eval(void *c, void *live, vg_value *v, double t, double h, char *msg,
                             size_t len)
{
    (void)live;
    (void)h;
    model_ctx *ctx = (model_ctx *)c;
    if (!vg_check_finite(msg, len, "t", t))
        return VG_BAD_OUTPUT;
    ctx->io[0] = t;
    const table3_ctx core = {ctx->cfg, ctx->io};
    table3_evaluate(&core);
    for (int i = 0; i < N; i++) {
        v[VR_qd + i].r = ctx->io[1 + i];
        v[VR_dqd + i].r = ctx->io[1 + N + i];
        v[VR_ddqd + i].r = ctx->io[1 + 2 * N + i];
    }
    return VG_OK;
}

static int table3_ctx_ok(const void *c) { return ((const model_ctx *)c)->cfg[0] == N; }

const vg_model_impl vg_model = {sizeof(model_ctx), 0, table3_init, table3_eval, table3_ctx_ok, NULL};
