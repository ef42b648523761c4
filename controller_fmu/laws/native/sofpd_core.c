/*
 * Compiled per-sample core of the SOF-PD law (controller_fmu/laws/sofpd.py).
 *
 * F. Salas, M. Llama, V. Santibanez, "A stable self-organizing fuzzy PD control
 * for robot manipulators", IJICIC 9(5), 2013.  One call of sofpd_step is one
 * sample of SofpdLaw._compute: the input section (par. 2.1), the 2n SOF tuners
 * (par. 2.2, Figure 3, eq. 1, Assumption 3.1) and the torque of eq. (3).
 * sofpd_sample is a whole SofpdLaw.step on checked inputs: the finiteness check
 * of the inputs, the velocity source (ControlLaw's VelocityEstimator: measured
 * dq, or the backward difference (q(t) - q(t - T)) / h, zero at the first
 * sample), then sofpd_step's arithmetic.
 *
 * The Python in sofpd.py is the readable reference and the test oracle.  Every
 * expression below repeats the Python's float operations in the same order, so
 * with -ffp-contract=off (no fused multiply-add) and without -ffast-math the
 * results are identical to the bit; every comparison is the Python's, so the
 * quantization and saturation decisions are identical too.
 *
 * Memory layout (doubles; the Python binding sofpd_native.py builds it):
 *   cfg   constants, indices CFG_* below, then scale_e[n], scale_de_i[n],
 *         scale_de_f[n];
 *   state [0] 1 once e(t - T) exists, [1..n] e(t - T), [n + 1] 1 once
 *         q(t - T) exists, [n + 2..2n + 1] q(t - T), then 2n tuners (the P
 *         tuners of joints 1..n, then the D tuners), each
 *         k, past[depth] (oldest first), R1..R4 (newest first);
 *   io    inputs q[n], v[n] (sofpd_sample: dq[n]), qd[n], dqd[n], then outputs
 *         tau[n], kp[n], kv[n], then h and v[n] (sofpd_sample's scratch).
 * The entry points take one sofpd_ctx pointing at the three (a single ctypes
 * argument is the cheapest call from Python) and at the 4n inputs of
 * sofpd_sample (io's own, or the caller's block read in place).
 */

#include <math.h>

/* cores are compiled with -fvisibility=hidden: only these are exported */
#define VG_API __attribute__((visibility("default")))

#define SOFPD_CORE_ABI 4

#define SF_MAX 6.0
#define N_RULES 4

enum {
    CFG_N = 0,
    CFG_DEPTH,
    CFG_MAGNITUDE,
    CFG_QI_Z,
    CFG_QI_S,
    CFG_QI_M,
    CFG_WIDTH,
    CFG_TABLE_P,                 /* Table 1, 16 entries, rows e_QI, columns de_QI */
    CFG_TABLE_D = CFG_TABLE_P + 16, /* Table 2 */
    CFG_K_PL = CFG_TABLE_D + 16,
    CFG_K_PU,
    CFG_K_VL,
    CFG_K_VU,
    CFG_SCALE_KP,
    CFG_SCALE_KV,
    CFG_D_KP,
    CFG_D_KV,
    CFG_MEASURED, /* velocity_source: 1 measured dq, 0 backward difference */
    CFG_JOINTS /* scale_e[n], scale_de_i[n], scale_de_f[n] follow */
};

typedef struct {
    const double *cfg;
    double *state;
    double *io;
    const double *in; /* sofpd_sample's q, dq, qd, dqd (4n) */
} sofpd_ctx;

/* Version of the layout above; the binding refuses a library of another one. */
VG_API int sofpd_core_abi(void) { return SOFPD_CORE_ABI; }

/* Q_F (par. 2.1): clip to [-6, 6], round to the nearest 0.5, halves away from 0
 * (quantize_f: copysign(floor(2|x| + 0.5) / 2, x) + 0.0). */
static double quantize_f(double x)
{
    if (x > SF_MAX)
        x = SF_MAX;
    else if (x < -SF_MAX)
        x = -SF_MAX;
    return copysign(floor(2.0 * fabs(x) + 0.5) / 2.0, x) + 0.0;
}

/* Q_I (par. 2.1): {1, 2, 3, 4} = {Z, S, M, B} by the thresholds on v. */
static int quantize_i(double v, double qi_z, double qi_s, double qi_m)
{
    return v < qi_z ? 1 : v < qi_s ? 2 : v < qi_m ? 3 : 4;
}

/* Triangular membership clipped at 0 (the Python's "m if m > 0.0 else 0.0"). */
static double clip0(double m) { return m > 0.0 ? m : 0.0; }

/* One SOF tuner sample (SofTuner.update): returns k(t), updates t = [k, past, R]. */
static double tuner_update(double *t, int depth, const double *table, double k_low,
                           double k_high, double scale_k, double d_k, double w, int e_qi,
                           int de_qi, double e_qf, double de_qf)
{
    double *past = t + 1;
    double *rules = t + 1 + depth;
    double k_q = quantize_f(scale_k * t[0]); /* k_Q = Q_F(scale_k k) */
    double p_index = table[(e_qi - 1) * 4 + (de_qi - 1)]; /* Table 1 / Table 2 */
    double old = past[0]; /* past-states buffer output k_Q(t - D T) */
    for (int j = 0; j + 1 < depth; j++)
        past[j] = past[j + 1];
    past[depth - 1] = k_q;
    double rule = p_index + old;
    double r1 = rules[0], r2 = rules[1], r3 = rules[2];
    rules[0] = rule; /* rule buffer R1..R4, R1 newest */
    rules[1] = r1;
    rules[2] = r2;
    rules[3] = r3;
    /* triangular memberships max(0, 1 - |x - R_j| / w) */
    double e0 = clip0(1.0 - fabs(e_qf - rule) / w);
    double e1 = clip0(1.0 - fabs(e_qf - r1) / w);
    double e2 = clip0(1.0 - fabs(e_qf - r2) / w);
    double e3 = clip0(1.0 - fabs(e_qf - r3) / w);
    double d0 = clip0(1.0 - fabs(de_qf - rule) / w);
    double d1 = clip0(1.0 - fabs(de_qf - r1) / w);
    double d2 = clip0(1.0 - fabs(de_qf - r2) / w);
    double d3 = clip0(1.0 - fabs(de_qf - r3) / w);
    /* min inference, G_j = min(mu_j(e_QF), mu_j(de_QF)) */
    double g[N_RULES];
    g[0] = e0 < d0 ? e0 : d0;
    g[1] = e1 < d1 ? e1 : d1;
    g[2] = e2 < d2 ? e2 : d2;
    g[3] = e3 < d3 ? e3 : d3;
    /* the two largest grades; ties go to the newest rule (smallest index) */
    int u = 0;
    double gu = g[0];
    for (int j = 1; j < N_RULES; j++)
        if (g[j] > gu) {
            u = j;
            gu = g[j];
        }
    int u1;
    double gu1;
    if (u == 0) {
        u1 = 1;
        gu1 = g[1];
    } else {
        u1 = 0;
        gu1 = g[0];
        if (u != 1 && g[1] > gu1) {
            u1 = 1;
            gu1 = g[1];
        }
    }
    if (u != 2 && g[2] > gu1) {
        u1 = 2;
        gu1 = g[2];
    }
    if (u != 3 && g[3] > gu1) {
        u1 = 3;
        gu1 = g[3];
    }
    /* mean of maxima, then the output section, eq. (1) */
    double dk = (gu * rules[u] + gu1 * rules[u1]) / 2.0;
    double k_new = t[0] + dk * d_k;
    if (k_new < k_low) /* Assumption 3.1 */
        k_new = k_low;
    if (k_new > k_high)
        k_new = k_high;
    t[0] = k_new;
    return k_new;
}

/* The arithmetic of one sample on q, v, qd, dqd (SofpdLaw._compute). */
static void sample(const double *cfg, double *state, const double *q, const double *v,
                   const double *qd, const double *dqd, double *out)
{
    const int n = (int)cfg[CFG_N];
    const int depth = (int)cfg[CFG_DEPTH];
    const int magnitude = cfg[CFG_MAGNITUDE] != 0.0;
    const double qi_z = cfg[CFG_QI_Z], qi_s = cfg[CFG_QI_S], qi_m = cfg[CFG_QI_M];
    const double w = cfg[CFG_WIDTH];
    const double *scale_e = cfg + CFG_JOINTS;
    const double *scale_de_i = scale_e + n;
    const double *scale_de_f = scale_de_i + n;
    double *tau = out, *kp = out + n, *kv = out + 2 * n;
    double *e_prev = state + 1;
    const int stride = 1 + depth + N_RULES;
    double *p_tuners = state + 2 + 2 * n;
    double *v_tuners = p_tuners + n * stride;
    const int first = state[0] == 0.0; /* no e(t - T) yet: de = 0 */

    for (int i = 0; i < n; i++) {
        double e = qd[i] - q[i];
        double de = e - (first ? e : e_prev[i]);
        /* input section (par. 2.1): SofpdLaw.input_section */
        double xe = scale_e[i] * e;
        double xd = scale_de_i[i] * de;
        double ve = magnitude ? fabs(xe) : xe;
        double vd = magnitude ? fabs(xd) : xd;
        int e_qi = quantize_i(ve, qi_z, qi_s, qi_m);
        int de_qi = quantize_i(vd, qi_z, qi_s, qi_m);
        double e_qf = quantize_f(xe);
        double de_qf = quantize_f(scale_de_f[i] * de);
        double kp_i = tuner_update(p_tuners + i * stride, depth, cfg + CFG_TABLE_P,
                                   cfg[CFG_K_PL], cfg[CFG_K_PU], cfg[CFG_SCALE_KP],
                                   cfg[CFG_D_KP], w, e_qi, de_qi, e_qf, de_qf);
        double kv_i = tuner_update(v_tuners + i * stride, depth, cfg + CFG_TABLE_D,
                                   cfg[CFG_K_VL], cfg[CFG_K_VU], cfg[CFG_SCALE_KV],
                                   cfg[CFG_D_KV], w, e_qi, de_qi, e_qf, de_qf);
        kp[i] = kp_i;
        kv[i] = kv_i;
        tau[i] = kp_i * e + kv_i * (dqd[i] - v[i]); /* eq. (3) */
        e_prev[i] = e;
    }
    state[0] = 1.0;
}

/* One sample of SofpdLaw._compute, with v given; returns 0. */
VG_API int sofpd_step(const sofpd_ctx *ctx)
{
    const double *cfg = ctx->cfg;
    double *state = ctx->state, *io = ctx->io;
    const int n = (int)cfg[CFG_N];
    sample(cfg, state, io, io + n, io + 2 * n, io + 3 * n, io + 4 * n);
    return 0;
}

/* One SofpdLaw.step on q, dq, qd, dqd (ctx->in) and h = io[7n] (a period that
 * passed the law's checks).  Returns 0, or 1 without touching the state if an input is not
 * finite (the caller then runs the Python step, which raises naming it). */
VG_API int sofpd_sample(const sofpd_ctx *ctx)
{
    const double *cfg = ctx->cfg;
    double *state = ctx->state, *io = ctx->io;
    const int n = (int)cfg[CFG_N];
    const double *in = ctx->in;
    const double *q = in, *dq = in + n;
    const double h = io[7 * n];
    double *v = io + 7 * n + 1;
    double *q_prev = state + 2 + n;
    for (int i = 0; i < 4 * n; i++)
        if (!isfinite(in[i]))
            return 1;
    for (int i = 0; i < n; i++) {
        if (cfg[CFG_MEASURED] != 0.0)
            v[i] = dq[i];
        else if (state[1 + n] == 0.0)
            v[i] = 0.0;
        else
            v[i] = (q[i] - q_prev[i]) / h;
        q_prev[i] = q[i];
    }
    state[1 + n] = 1.0;
    sample(cfg, state, q, v, in + 2 * n, in + 3 * n, io + 4 * n);
    return 0;
}
