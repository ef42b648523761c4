/* Standalone model of PDv (eq. 4) and SINHv (eq. 7) of the SINH paper with the
 * gains of eqs. (30) and (33) (controller_fmu/laws/variable_gain.py): a[i],
 * b[i], c[i], d[i], kv_speed_unit onto vg_law_ctx (laws_core.c).  VG_LAW is
 * VG_LAW_PDV or VG_LAW_SINHV (vg_vars.h). */
#include "law_model.h"

static const char *const KV_SPEED_UNITS[] = {"deg/s", "rad/s"};

static vg_result variable_gain_init(void *c, const vg_value *v, char *msg, size_t len)
{
    vg_law_ctx *ctx = (vg_law_ctx *)c;
    int unit;
    if (!vg_check_vector(msg, len, "a", v, VR_a, N, 1) ||
        !vg_check_vector(msg, len, "b", v, VR_b, N, 0) ||
        !vg_check_vector(msg, len, "c", v, VR_c, N, 1) ||
        !vg_check_vector(msg, len, "d", v, VR_d, N, 2) ||
        !vg_check_choice(msg, len, "kv_speed_unit", v[VR_kv_speed_unit].s, KV_SPEED_UNITS, 2, &unit))
        return VG_BAD_PARAMETER;
    vg_result r = law_shared_init(ctx, VG_LAW, v, 1, msg, len);
    if (r != VG_OK)
        return r;
    /* eq. (33) with |dq| in kv_speed_unit (KV_SPEED_FACTOR of variable_gain.py) */
    const double factor = unit == 0 ? 180.0 / 3.141592653589793 /* math.pi */ : 1.0;
    for (int i = 0; i < N; i++) {
        ctx->a[i] = v[VR_a + i].r;
        ctx->b[i] = v[VR_b + i].r;
        ctx->c[i] = v[VR_c + i].r * factor;
        ctx->d[i] = v[VR_d + i].r;
    }
    return VG_OK;
}

LAW_MODEL(variable_gain_init)
