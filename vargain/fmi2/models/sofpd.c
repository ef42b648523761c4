/*
 * Standalone model of the SOF-PD law (controller_fmu/laws/sofpd.py; Salas,
 * Llama, Santibanez 2013, eq. 3 with the SOF tuners of par. 2.2): the record
 * SofpdParams checked as its __post_init__ does, then each sample is one
 * sofpd_sample of controller_fmu/laws/native/sofpd_core.c (the same core the
 * pythonfmu FMU binds through sofpd_native.py), on the layout that binding
 * builds: cfg, state, io as plain arrays of this model's context.
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "vg_model.h"
#include "vg_vars.h"

#define N VG_N_JOINTS
#define MAX_DEPTH 64 /* past_buffer_depth limit of the standalone FMU (fixed-size state) */
#define N_RULES 4
#define SF_MAX 6.0

/* sofpd_core.c's layout (its CFG_* enum; sofpd_native.py's _CFG_*) */
enum { CFG_N = 0, CFG_DEPTH, CFG_MAGNITUDE, CFG_QI, CFG_WIDTH = 6, CFG_TABLE_P = 7 };
#define CFG_TABLE_D (CFG_TABLE_P + 16)
#define CFG_K (CFG_TABLE_D + 16)
#define CFG_MEASURED (CFG_K + 8)
#define CFG_JOINTS (CFG_MEASURED + 1)
#define SOFPD_CORE_ABI 4

typedef struct {
    const double *cfg;
    double *state;
    double *io;
    const double *in;
} sofpd_ctx;

int sofpd_core_abi(void);
int sofpd_sample(const sofpd_ctx *ctx);

typedef struct {
    int depth;
    double cfg[CFG_JOINTS + 3 * N];
    double state[2 + 2 * N + 2 * N * (1 + MAX_DEPTH + N_RULES)];
    double io[8 * N + 1];
    double in[4 * N];
} model_ctx;

static const char *const VELOCITY_SOURCES[] = {"measured", "backward_difference"};
static const char *const QI_SIGNS[] = {"magnitude", "signed"};
static const char *const RULE_INITS[] = {"gain", "zero"};

/* Q_F of par. 2.1 (sofpd.py quantize_f): the initial k_Q of a tuner. */
static double quantize_f(double x)
{
    if (x > SF_MAX)
        x = SF_MAX;
    else if (x < -SF_MAX)
        x = -SF_MAX;
    return copysign(floor(2.0 * fabs(x) + 0.5) / 2.0, x) + 0.0;
}

static int check_table(char *msg, size_t len, const char *name, const vg_value *v, int vr)
{
    for (int k = 0; k < 16; k++)
        if (!isfinite(v[vr + k].r)) {
            snprintf(msg, len, "%s must be finite; got %s[%d,%d]=%g", name, name, k / 4 + 1,
                     k % 4 + 1, v[vr + k].r);
            return 0;
        }
    return 1;
}

/* SofpdParams.__post_init__, then the initial state of SofpdLaw.reset. */
static vg_result sofpd_init(void *c, const vg_value *v, char *msg, size_t len)
{
    model_ctx *ctx = (model_ctx *)c;
    const double k_pl = v[VR_k_pl].r, k_pu = v[VR_k_pu].r, k_vl = v[VR_k_vl].r, k_vu = v[VR_k_vu].r;
    char jname[64];
    int source, sign, rule_init;
    if (!vg_check_positive(msg, len, "k_pl", k_pl, 1) || !vg_check_positive(msg, len, "k_pu", k_pu, 1) ||
        !vg_check_positive(msg, len, "k_vl", k_vl, 1) || !vg_check_positive(msg, len, "k_vu", k_vu, 1) ||
        !vg_check_less(msg, len, "k_pl", k_pl, "k_pu", k_pu) ||
        !vg_check_less(msg, len, "k_vl", k_vl, "k_vu", k_vu))
        return VG_BAD_PARAMETER;
    for (int g = 0; g < 2; g++) {
        const char *name = g ? "kv0" : "kp0";
        const int vr = g ? VR_kv0 : VR_kp0;
        const double lo = g ? k_vl : k_pl, hi = g ? k_vu : k_pu;
        if (!vg_check_vector(msg, len, name, v, vr, N, 2))
            return VG_BAD_PARAMETER;
        for (int i = 0; i < N; i++)
            if (!(lo <= v[vr + i].r && v[vr + i].r <= hi)) {
                snprintf(jname, sizeof jname, "%s[%d]", name, i + 1);
                snprintf(msg, len, "%s must lie in [%s, %s] = [%g, %g]; got %s=%g", name,
                         g ? "k_vl" : "k_pl", g ? "k_vu" : "k_pu", lo, hi, jname, v[vr + i].r);
                return VG_BAD_PARAMETER;
            }
    }
    if (!check_table(msg, len, "performance_index_p", v, VR_performance_index_p) ||
        !check_table(msg, len, "performance_index_d", v, VR_performance_index_d) ||
        !vg_check_vector(msg, len, "scale_e", v, VR_scale_e, N, 2) ||
        !vg_check_vector(msg, len, "scale_de_i", v, VR_scale_de_i, N, 2) ||
        !vg_check_vector(msg, len, "scale_de_f", v, VR_scale_de_f, N, 2) ||
        !vg_check_positive(msg, len, "qi_z", v[VR_qi_z].r, 1) ||
        !vg_check_positive(msg, len, "qi_s", v[VR_qi_s].r, 1) ||
        !vg_check_positive(msg, len, "qi_m", v[VR_qi_m].r, 1) ||
        !vg_check_less(msg, len, "qi_z", v[VR_qi_z].r, "qi_s", v[VR_qi_s].r) ||
        !vg_check_less(msg, len, "qi_s", v[VR_qi_s].r, "qi_m", v[VR_qi_m].r) ||
        !vg_check_choice(msg, len, "qi_sign", v[VR_qi_sign].s, QI_SIGNS, 2, &sign))
        return VG_BAD_PARAMETER;
    static const int positive[] = {VR_scale_kp, VR_scale_kv, VR_membership_width, VR_d_kp, VR_d_kv,
                                   VR_sample_period};
    static const char *const positive_names[] = {"scale_kp", "scale_kv", "membership_width",
                                                 "d_kp", "d_kv", "sample_period"};
    for (int k = 0; k < 6; k++)
        if (!vg_check_positive(msg, len, positive_names[k], v[positive[k]].r, 1))
            return VG_BAD_PARAMETER;
    const int depth = v[VR_past_buffer_depth].i;
    if (depth < 1 || depth > MAX_DEPTH) {
        snprintf(msg, len, "past_buffer_depth must be an integer in [1, %d]; got past_buffer_depth=%d",
                 MAX_DEPTH, depth);
        return VG_BAD_PARAMETER;
    }
    if (!vg_check_choice(msg, len, "rule_buffer_init", v[VR_rule_buffer_init].s, RULE_INITS, 2,
                         &rule_init) ||
        !vg_check_choice(msg, len, "velocity_source", v[VR_velocity_source].s, VELOCITY_SOURCES, 2,
                         &source))
        return VG_BAD_PARAMETER;
    if (sofpd_core_abi() != SOFPD_CORE_ABI) {
        snprintf(msg, len, "sofpd_core.c has layout version %d, this model needs %d", sofpd_core_abi(),
                 SOFPD_CORE_ABI);
        return VG_BAD_PARAMETER;
    }
    /* constants (SofpdCore.__init__ of sofpd_native.py) */
    memset(ctx, 0, sizeof *ctx);
    ctx->depth = depth;
    double *cfg = ctx->cfg;
    cfg[CFG_N] = N;
    cfg[CFG_DEPTH] = depth;
    cfg[CFG_MAGNITUDE] = sign == 0 ? 1.0 : 0.0;
    cfg[CFG_QI] = v[VR_qi_z].r;
    cfg[CFG_QI + 1] = v[VR_qi_s].r;
    cfg[CFG_QI + 2] = v[VR_qi_m].r;
    cfg[CFG_WIDTH] = v[VR_membership_width].r;
    for (int k = 0; k < 16; k++) {
        cfg[CFG_TABLE_P + k] = v[VR_performance_index_p + k].r;
        cfg[CFG_TABLE_D + k] = v[VR_performance_index_d + k].r;
    }
    const double ks[8] = {k_pl, k_pu, k_vl, k_vu, v[VR_scale_kp].r, v[VR_scale_kv].r, v[VR_d_kp].r,
                          v[VR_d_kv].r};
    for (int k = 0; k < 8; k++)
        cfg[CFG_K + k] = ks[k];
    cfg[CFG_MEASURED] = source == 0 ? 1.0 : 0.0;
    for (int i = 0; i < N; i++) {
        cfg[CFG_JOINTS + i] = v[VR_scale_e + i].r;
        cfg[CFG_JOINTS + N + i] = v[VR_scale_de_i + i].r;
        cfg[CFG_JOINTS + 2 * N + i] = v[VR_scale_de_f + i].r;
    }
    /* state: no e(t - T), no q(t - T); tuners k0, past = k_Q(k0), rules (SofTuner.reset) */
    const int stride = 1 + depth + N_RULES;
    double *tuner = ctx->state + 2 + 2 * N;
    for (int g = 0; g < 2; g++)
        for (int i = 0; i < N; i++, tuner += stride) {
            const double k0 = g ? v[VR_kv0 + i].r : v[VR_kp0 + i].r;
            const double kq0 = quantize_f((g ? v[VR_scale_kv].r : v[VR_scale_kp].r) * k0);
            tuner[0] = k0;
            for (int j = 0; j < depth; j++)
                tuner[1 + j] = kq0;
            for (int j = 0; j < N_RULES; j++)
                tuner[1 + depth + j] = rule_init == 0 ? kq0 : 0.0;
        }
    ctx->io[7 * N] = v[VR_sample_period].r;
    return VG_OK;
}

static vg_result sofpd_evaluate(void *c, void *live, vg_value *v, double t, double h, char *msg,
                                size_t len)
{
    (void)live;
    (void)h;
    model_ctx *ctx = (model_ctx *)c;
    static const char *const inputs[] = {"q", "dq", "qd", "dqd"};
    static const int input_vr[] = {VR_q, VR_dq, VR_qd, VR_dqd};
    (void)t;
    for (int s = 0; s < 4; s++) {
        for (int i = 0; i < N; i++)
            ctx->in[s * N + i] = v[input_vr[s] + i].r;
        if (!vg_check_inputs(msg, len, inputs[s], ctx->in + s * N, N))
            return VG_BAD_INPUT;
    }
    const sofpd_ctx core = {ctx->cfg, ctx->state, ctx->io, ctx->in};
    if (sofpd_sample(&core) != 0)
        return VG_BAD_INPUT; /* not reached: checked above */
    const double *out = ctx->io + 4 * N;
    for (int k = 0; k < 3 * N; k++)
        if (!isfinite(out[k])) {
            snprintf(msg, len, "%s[%d] is not finite (%g)", k < N ? "tau" : k < 2 * N ? "kp" : "kv",
                     k % N + 1, out[k]);
            return VG_BAD_OUTPUT;
        }
    for (int i = 0; i < N; i++) {
        v[VR_tau + i].r = out[i];
        v[VR_kp + i].r = out[N + i];
        v[VR_kv + i].r = out[2 * N + i];
    }
    return VG_OK;
}

static int sofpd_ctx_ok(const void *c)
{
    const model_ctx *ctx = (const model_ctx *)c;
    return ctx->depth >= 1 && ctx->depth <= MAX_DEPTH && ctx->cfg[CFG_N] == N &&
           ctx->cfg[CFG_DEPTH] == ctx->depth;
}

static void sofpd_info(const void *c, char *msg, size_t len)
{
    const model_ctx *ctx = (const model_ctx *)c;
    if (ctx->cfg[CFG_MEASURED] == 0.0)
        snprintf(msg, len,
                 "dq[1..%d] are not used: velocity_source = 'backward_difference' estimates the "
                 "joint velocity from q; set velocity_source = 'measured' to use dq",
                 N);
}

const vg_model_impl vg_model = {sizeof(model_ctx), 1, sofpd_init, sofpd_evaluate, sofpd_ctx_ok,
                                sofpd_info};
