/*
 * Standalone model of the SOF-PD paper's Table 3 trajectory
 * (reference_fmu/references.py, Table3Params and Table3Trajectory): a[i],
 * b[i], c[i], omega[i], beta[i] onto reference_fmu/native/table3_core.c, the
 * core the pythonfmu FMU binds.  That core takes its power/exp/sin/cos as
 * loops of numpy's ufunc signature; here they are libm's.
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "vg_model.h"
#include "vg_vars.h"

#define N VG_N_JOINTS
#define N_COEFFS 9
#define TABLE3_CORE_ABI 2

typedef void (*ufunc_loop)(char **args, const intptr_t *dimensions, const intptr_t *steps, void *data);
typedef struct {
    ufunc_loop power;
    void *power_data;
    ufunc_loop exp;
    void *exp_data;
    ufunc_loop sin;
    void *sin_data;
    ufunc_loop cos;
    void *cos_data;
} table3_math;
typedef struct {
    const double *cfg;
    const table3_math *math;
    double *work;
    double *io;
} table3_ctx;

int table3_core_abi(void);
int table3_evaluate(const table3_ctx *ctx);

static void loop_power(char **args, const intptr_t *dims, const intptr_t *steps, void *data)
{
    (void)data;
    for (intptr_t i = 0; i < dims[0]; i++)
        *(double *)(args[2] + i * steps[2]) =
            pow(*(const double *)(args[0] + i * steps[0]), *(const double *)(args[1] + i * steps[1]));
}

#define UNARY_LOOP(name, fn)                                                                       \
    static void name(char **args, const intptr_t *dims, const intptr_t *steps, void *data)        \
    {                                                                                              \
        (void)data;                                                                                \
        for (intptr_t i = 0; i < dims[0]; i++)                                                     \
            *(double *)(args[1] + i * steps[1]) = fn(*(const double *)(args[0] + i * steps[0])); \
    }
UNARY_LOOP(loop_exp, exp)
UNARY_LOOP(loop_sin, sin)
UNARY_LOOP(loop_cos, cos)

static const table3_math LIBM = {loop_power, NULL, loop_exp, NULL, loop_sin, NULL, loop_cos, NULL};

typedef struct {
    double cfg[1 + N_COEFFS * N + 2 * N];
    double work[6 + 5 * N];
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
    const table3_ctx core = {ctx->cfg, &LIBM, ctx->work, ctx->io};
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
