/* Standalone model of the constant set-point (reference_fmu/references.py,
 * ConstantSetpoint): outputs (setpoint, 0, 0) at every time. */
#include <stdio.h>
#include <string.h>

#include "vg_model.h"
#include "vg_vars.h"

#define N VG_N_JOINTS

typedef struct {
    int n;
    double qd[N];
} model_ctx;

static vg_result setpoint_init(void *c, const vg_value *v, char *msg, size_t len)
{
    model_ctx *ctx = (model_ctx *)c;
    if (!vg_check_vector(msg, len, "setpoint", v, VR_setpoint, N, 0))
        return VG_BAD_PARAMETER;
    ctx->n = N;
    for (int i = 0; i < N; i++)
        ctx->qd[i] = v[VR_setpoint + i].r;
    return VG_OK;
}

static vg_result setpoint_eval(void *c, void *live, vg_value *v, double t, double h, char *msg,
                               size_t len)
{
    (void)live;
    (void)h;
    const model_ctx *ctx = (const model_ctx *)c;
    if (!vg_check_finite(msg, len, "t", t))
        return VG_BAD_OUTPUT;
    for (int i = 0; i < N; i++) {
        v[VR_qd + i].r = ctx->qd[i];
        v[VR_dqd + i].r = 0.0;
        v[VR_ddqd + i].r = 0.0;
    }
    return VG_OK;
}

static int setpoint_ctx_ok(const void *c) { return ((const model_ctx *)c)->n == N; }

const vg_model_impl vg_model = {sizeof(model_ctx), 0, setpoint_init, setpoint_eval, setpoint_ctx_ok,
                                NULL};
