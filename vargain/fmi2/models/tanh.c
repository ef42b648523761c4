/* Standalone model of the Tanh regulator, eq. (35) of the SINH paper
 * (controller_fmu/laws/tanh.py): Kp[i], Kv[i] onto vg_law_ctx (laws_core.c). */
#include "law_model.h"

static vg_result tanh_init(void *c, const vg_value *v, char *msg, size_t len)
{
    vg_law_ctx *ctx = (vg_law_ctx *)c;
    if (!vg_check_vector(msg, len, "Kp", v, VR_Kp, N, 1) ||
        !vg_check_vector(msg, len, "Kv", v, VR_Kv, N, 1))
        return VG_BAD_PARAMETER;
    vg_result r = law_shared_init(ctx, VG_LAW_TANH, v, 1, msg, len);
    if (r != VG_OK)
        return r;
    for (int i = 0; i < N; i++) {
        ctx->kp[i] = v[VR_Kp + i].r;
        ctx->kv[i] = v[VR_Kv + i].r;
    }
    return VG_OK;
}

LAW_MODEL(tanh_init)
