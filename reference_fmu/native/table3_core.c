/*
 * Compiled per-sample evaluation of the SOF-PD paper's Table 3 trajectory
 * (table3_core.h; Salas, Llama, Santibanez 2013, section 4.2):
 *
 *   q_di(t) = a_i + b_i [1 - exp(-beta_i t^3)] + c_i [1 - exp(-beta_i t^3)] sin(w_i t)
 *
 * with s = 1 - e, e = exp(-beta t^3), s' = 3 beta t^2 e, s'' = (6 beta t - 9 beta^2 t^4) e:
 *
 *   q_d   = a + (b + c sin wt) s
 *   dq_d  = (b + c sin wt) s' + c w cos(wt) s
 *   ddq_d = (b + c sin wt) s'' + 2 c w cos(wt) s' - c w^2 sin(wt) s
 *
 * libm's pow, exp, sin and cos; the Python (numpy's vectorised loops) agrees
 * within the tolerances of tests/reference_fmu/test_table3_native.py.
 */
#include <math.h>

#include "table3_core.h"

/* cores are compiled with -fvisibility=hidden: only these are exported */
#define VG_API __attribute__((visibility("default")))

VG_API int table3_core_abi(void) { return TABLE3_CORE_ABI; }

VG_API int table3_evaluate(const table3_ctx *ctx)
{
    const double *cfg = ctx->cfg;
    double *io = ctx->io;
    const int n = (int)cfg[0];
    const double *coeffs = cfg + 1;
    const double *neg_beta = coeffs + TABLE3_N_COEFFS * n;
    const double *w = neg_beta + n;
    const double t = io[0];
    const double t2 = t * t, t3 = pow(t, 3.0), t4 = pow(t, 4.0);
    double *qd = io + 1, *dqd = qd + n, *ddqd = dqd + n;
    for (int i = 0; i < n; i++) {
        const double *k = coeffs + TABLE3_N_COEFFS * i;
        const double a = k[0], b = k[1], c = k[2], cw = k[3], cw2x2 = k[4], cw2 = k[5];
        const double beta3 = k[6], beta6 = k[7], beta2x9 = k[8];
        const double e = exp(neg_beta[i] * t3), sn = sin(w[i] * t), cs = cos(w[i] * t);
        const double s = 1.0 - e;
        const double ds = beta3 * t2 * e;                /* 3 beta t^2 e */
        const double dds = (beta6 * t - beta2x9 * t4) * e; /* (6 beta t - 9 beta^2 t^4) e */
        const double amp = b + c * sn;
        qd[i] = a + amp * s;
        dqd[i] = amp * ds + cw * cs * s;
        ddqd[i] = amp * dds + cw2x2 * cs * ds - cw2 * sn * s;
    }
    return 0;
}
