/*
 * What the models of the laws with a gravity term share (pd.c, pid.c, tanh.c,
 * variable_gain.c): the parameters of LawFields/GravityFields
 * (controller_fmu/laws/base.py), the mapping of q, dq, qd, dqd, tau, kp, kv
 * onto vg_law_step, the context check and the logInfo message.
 * Included once by each of those model files (static functions).
 */
#ifndef VG_LAW_MODEL_H
#define VG_LAW_MODEL_H

#include <math.h>
#include <stdio.h>
#include <string.h>

#include "laws_core.h"
#include "vg_model.h"
#include "vg_robots.h"
#include "vg_vars.h"

#define N VG_N_JOINTS

static const char *const VELOCITY_SOURCES[] = {"measured", "backward_difference"};

/* velocity_source, sample_period, robot, gravity_payload, gravity_scale; the
 * robot's g(q) (with the payload) if `gravity_on`. */
static vg_result law_shared_init(vg_law_ctx *ctx, int law, const vg_value *v, int gravity_on,
                                 char *msg, size_t len)
{
    int source;
    memset(ctx, 0, sizeof *ctx);
    ctx->law = law;
    ctx->n = N;
    ctx->h = v[VR_sample_period].r;
    if (!vg_check_choice(msg, len, "velocity_source", v[VR_velocity_source].s, VELOCITY_SOURCES, 2,
                         &source))
        return VG_BAD_PARAMETER;
    ctx->measured = source == 0;
    const char *robot = v[VR_robot].s;
    if (!robot[0]) {
        snprintf(msg, len, "robot must be a non-empty string; got robot=''");
        return VG_BAD_PARAMETER;
    }
    if (!vg_check_positive(msg, len, "gravity_payload", v[VR_gravity_payload].r, 0) ||
        !vg_check_finite(msg, len, "gravity_scale", v[VR_gravity_scale].r))
        return VG_BAD_PARAMETER;
    ctx->gravity_scale = v[VR_gravity_scale].r;
    ctx->gravity_on = gravity_on;
    if (!gravity_on)
        return VG_OK;
    int k = -1;
    for (int j = 0; j < VG_N_ROBOTS; j++)
        if (strcmp(robot, VG_ROBOTS[j].name) == 0)
            k = j;
    if (k < 0) {
        snprintf(msg, len, "robot must be one of %s; got robot='%s'", VG_ROBOT_NAMES, robot);
        return VG_BAD_PARAMETER;
    }
    if (VG_ROBOTS[k].model.n != N) {
        snprintf(msg, len, "robot '%s' has %d joints but the law has n=%d", robot,
                 VG_ROBOTS[k].model.n, N);
        return VG_BAD_PARAMETER;
    }
    ctx->gravity = VG_ROBOTS[k].model;
    if (v[VR_gravity_payload].r > 0.0)
        vg_gravity_add_point_mass(&ctx->gravity, VG_ROBOTS[k].tip_joint, VG_ROBOTS[k].tip,
                                  v[VR_gravity_payload].r);
    return VG_OK;
}

/* One law step on the inputs of the store; outputs written back. */
static vg_result law_evaluate(void *c, void *live, vg_value *v, double t, double h, char *msg,
                              size_t len)
{
    (void)live;
    (void)h;
    vg_law_ctx *ctx = (vg_law_ctx *)c;
    static const char *const inputs[] = {"q", "dq", "qd", "dqd"};
    static const int input_vr[] = {VR_q, VR_dq, VR_qd, VR_dqd};
    double in[4 * N], out[3 * N];
    (void)t;
    for (int s = 0; s < 4; s++) {
        for (int i = 0; i < N; i++)
            in[s * N + i] = v[input_vr[s] + i].r;
        if (!vg_check_inputs(msg, len, inputs[s], in + s * N, N))
            return VG_BAD_INPUT;
    }
    int rc = vg_law_step(ctx, in, out);
    if (rc == 1)
        return VG_BAD_INPUT; /* not reached: checked above */
    if (rc == 2) {
        static const char *const outputs[] = {"tau", "kp", "kv"};
        for (int k = 0; k < 3 * N; k++)
            if (!isfinite(out[k])) {
                snprintf(msg, len, "%s[%d] is not finite (%g) at q = (%g, %g, ...)",
                         outputs[k / N], k % N + 1, out[k], in[0], N > 1 ? in[1] : 0.0);
                break;
            }
        return VG_BAD_OUTPUT;
    }
    for (int i = 0; i < N; i++) {
        v[VR_tau + i].r = out[i];
        v[VR_kp + i].r = out[N + i];
        v[VR_kv + i].r = out[2 * N + i];
    }
    return VG_OK;
}

static int law_ctx_ok(const void *c)
{
    const vg_law_ctx *ctx = (const vg_law_ctx *)c;
    if (ctx->n != N || ctx->law < VG_LAW_PD || ctx->law > VG_LAW_SINHV)
        return 0;
    if (ctx->gravity_on) {
        if (ctx->gravity.n != N)
            return 0;
        for (int j = 0; j < N; j++)
            if (ctx->gravity.parent[j] < -1 || ctx->gravity.parent[j] >= j)
                return 0;
    }
    return 1;
}

static void law_info(const void *c, char *msg, size_t len)
{
    const vg_law_ctx *ctx = (const vg_law_ctx *)c;
    if (!ctx->measured)
        snprintf(msg, len,
                 "dq[1..%d] are not used: velocity_source = 'backward_difference' estimates the "
                 "joint velocity from q; set velocity_source = 'measured' to use dq",
                 N);
}

#define LAW_MODEL(init_fn)                                                                         \
    const vg_model_impl vg_model = {sizeof(vg_law_ctx), 1, init_fn, law_evaluate, law_ctx_ok,     \
                                    law_info};

#endif
