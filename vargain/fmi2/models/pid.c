/* Standalone model of the PID regulator, eq. (34) of the SINH paper
 * (controller_fmu/laws/pid.py): Kp[i], Ki[i], Kv[i], tau_max[i],
 * integral_fraction onto vg_law_ctx (laws_core.c). */
#include "law_model.h"

static vg_result pid_init(void *c, const vg_value *v, char *msg, size_t len)
{
    vg_law_ctx *ctx = (vg_law_ctx *)c;
    if (!vg_check_vector(msg, len, "Kp", v, VR_Kp, N, 1) ||
        !vg_check_vector(msg, len, "Ki", v, VR_Ki, N, 1) ||
        !vg_check_vector(msg, len, "Kv", v, VR_Kv, N, 1) ||
        !vg_check_vector(msg, len, "tau_max", v, VR_tau_max, N, 2) ||
        !vg_check_range(msg, len, "integral_fraction", v[VR_integral_fraction].r, 0.0, 1.0))
        return VG_BAD_PARAMETER;
    vg_result r = law_shared_init(ctx, VG_LAW_PID, v, 1, msg, len);
    if (r != VG_OK)
        return r;
    const double fraction = v[VR_integral_fraction].r;
    for (int i = 0; i < N; i++) {
        ctx->kp[i] = v[VR_Kp + i].r;
        ctx->ki[i] = v[VR_Ki + i].r;
        ctx->kv[i] = v[VR_Kv + i].r;
        /* anti-windup clamp |z_i| <= integral_fraction tau_max_i / k_i (0 where k_i = 0) */
        ctx->z_max[i] = ctx->ki[i] > 0 ? fraction * v[VR_tau_max + i].r / ctx->ki[i] : 0.0;
    }
    vg_law_reset(ctx);
    return VG_OK;
}

LAW_MODEL(pid_init)
