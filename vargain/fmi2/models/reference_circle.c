/*
 * Standalone model of the SINH paper's Cartesian circle (reference_fmu/
 * references.py, CircleParams and CartesianCircle): the parameters checked as
 * CircleParams.__post_init__ does, then reference_fmu/native/circle_core.c.
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "circle_core.h"
#include "vg_model.h"
#include "vg_vars.h"

static const char *const DIRECTIONS[] = {"ccw", "cw"};
static const char *const ELBOWS[] = {"down", "up"};

static vg_result circle_model_init(void *c, const vg_value *v, char *msg, size_t len)
{
    circle_ctx *ctx = (circle_ctx *)c;
    int direction, elbow;
    if (!vg_check_positive(msg, len, "radius", v[VR_radius].r, 1) ||
        !vg_check_positive(msg, len, "period", v[VR_period].r, 1) ||
        !vg_check_finite(msg, len, "phase", v[VR_phase].r) ||
        !vg_check_finite(msg, len, "base", v[VR_base].r) ||
        !vg_check_positive(msg, len, "l1", v[VR_l1].r, 1) ||
        !vg_check_positive(msg, len, "l2", v[VR_l2].r, 1) ||
        !vg_check_positive(msg, len, "approach_time", v[VR_approach_time].r, 0) ||
        !vg_check_vector(msg, len, "center", v, VR_center, 2, 0) ||
        !vg_check_vector(msg, len, "q_start", v, VR_q_start, 3, 0))
        return VG_BAD_PARAMETER;
    if (!vg_check_choice(msg, len, "direction", v[VR_direction].s, DIRECTIONS, 2, &direction))
        return VG_BAD_PARAMETER;
    if (!vg_check_choice(msg, len, "elbow", v[VR_elbow].s, ELBOWS, 2, &elbow))
        return VG_BAD_PARAMETER;
    const double l1 = v[VR_l1].r, l2 = v[VR_l2].r, r = v[VR_radius].r;
    const double d = hypot(v[VR_center].r, v[VR_center + 1].r);
    const double inner = fabs(l1 - l2), outer = l1 + l2;
    if (!(d - r > inner)) {
        snprintf(msg, len,
                 "|center| - radius must be > |l1 - l2| = %g m (circle within reach); got |center| - radius=%g",
                 inner, d - r);
        return VG_BAD_PARAMETER;
    }
    if (!(d + r < outer)) {
        snprintf(msg, len,
                 "|center| + radius must be < l1 + l2 = %g m (circle within reach); got |center| + radius=%g",
                 outer, d + r);
        return VG_BAD_PARAMETER;
    }
    memset(ctx, 0, sizeof *ctx);
    ctx->radius = r;
    ctx->center[0] = v[VR_center].r;
    ctx->center[1] = v[VR_center + 1].r;
    ctx->period = v[VR_period].r;
    ctx->phase = v[VR_phase].r;
    ctx->base = v[VR_base].r;
    ctx->l1 = l1;
    ctx->l2 = l2;
    ctx->approach_time = v[VR_approach_time].r;
    for (int j = 0; j < 3; j++)
        ctx->q_start[j] = v[VR_q_start + j].r;
    ctx->ccw = direction == 0;
    ctx->elbow_down = elbow == 0;
    circle_init(ctx);
    return VG_OK;
}

static vg_result circle_model_eval(void *c, void *live, vg_value *v, double t, double h, char *msg,
                                   size_t len)
{
    (void)live;
    (void)h;
    const circle_ctx *ctx = (const circle_ctx *)c;
    double qd[3], dqd[3], ddqd[3];
    if (!vg_check_finite(msg, len, "t", t))
        return VG_BAD_OUTPUT;
    if (circle_evaluate(ctx, t, qd, dqd, ddqd)) {
        snprintf(msg, len, "the circle point at t=%g s is out of reach", t);
        return VG_BAD_OUTPUT;
    }
    for (int j = 0; j < 3; j++) {
        v[VR_qd + j].r = qd[j];
        v[VR_dqd + j].r = dqd[j];
        v[VR_ddqd + j].r = ddqd[j];
    }
    return VG_OK;
}

static int circle_ctx_ok(const void *c)
{
    const circle_ctx *ctx = (const circle_ctx *)c;
    return ctx->period > 0 && ctx->l1 > 0 && ctx->l2 > 0;
}

const vg_model_impl vg_model = {sizeof(circle_ctx), 0, circle_model_init, circle_model_eval,
                                circle_ctx_ok, NULL};
