/* Standalone model of the classic PD (controller_fmu/laws/pd.py: SOF-PD paper
 * Table 6, SINH paper's PD): parameters Kp[i], Kv[i], gravity_compensation,
 * damping onto vg_law_ctx (laws_core.c). */
#include "law_model.h"

static const char *const DAMPINGS[] = {"error", "velocity"};

static vg_result pd_init(void *c, const vg_value *v, char *msg, size_t len)
{
    vg_law_ctx *ctx = (vg_law_ctx *)c;
    int damping;
    if (!vg_check_vector(msg, len, "Kp", v, VR_Kp, N, 1) ||
        !vg_check_vector(msg, len, "Kv", v, VR_Kv, N, 1) ||
        !vg_check_choice(msg, len, "damping", v[VR_damping].s, DAMPINGS, 2, &damping))
        return VG_BAD_PARAMETER;
    vg_result r = law_shared_init(ctx, VG_LAW_PD, v, v[VR_gravity_compensation].i, msg, len);
    if (r != VG_OK)
        return r;
    ctx->track = damping == 0;
    for (int i = 0; i < N; i++) {
        ctx->kp[i] = v[VR_Kp + i].r;
        ctx->kv[i] = v[VR_Kv + i].r;
    }
    return VG_OK;
}

LAW_MODEL(pd_init)
