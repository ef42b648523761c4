/*
 * Standalone model of the robot plant (plant_fmu/slave.py, plant_fmu/plant.py
 * PlantCore): the FMU's parameters onto vg_plant_params, each communication
 * step one vg_plant_step of the compiled plant core (plant_fmu/native/
 * plant_core.h, pinocchio's dynamics compiled in), the robot's numbers from the
 * model table generated from its URDF at build time (VG_PLANT_MODEL, vg_vars.h).
 *
 * The core is a heap object outside the shell's copied block (vg_model.open);
 * its state goes through the context's flat array for FMU states.
 */
#include <stdio.h>
#include <string.h>

#include "plant_core.h"
#include "vg_model.h"
#include "vg_vars.h"

#define N VG_N_JOINTS
#define STATE_MAX 64

extern const vg_plant_model VG_PLANT_MODEL;

typedef struct {
    int n;
    vg_plant_params params;
    size_t state_size;
    double state[STATE_MAX]; /* vg_plant_get_state, written by store */
} plant_ctx;

/* The core's checks, then the bound on the work of one step (the twin's
 * message, plant_fmu/slave.py); 1 if the parameters pass. */
static int plant_check(const vg_plant_params *p, char *msg, size_t len)
{
    if (vg_plant_check(&VG_PLANT_MODEL, p, msg, len) != VG_PLANT_OK)
        return 0;
    if (p->substeps > VG_MAX_INTERNAL_STEPS) {
        snprintf(msg, len,
                 "substeps must be <= %d (MAX_INTERNAL_STEPS: RK4 substeps one fmi2DoStep may "
                 "run); got substeps=%d",
                 VG_MAX_INTERNAL_STEPS, p->substeps);
        return 0;
    }
    return 1;
}

static vg_result plant_init(void *c, const vg_value *v, char *msg, size_t len)
{
    plant_ctx *ctx = (plant_ctx *)c;
    memset(ctx, 0, sizeof *ctx);
    ctx->n = N;
    vg_plant_params *p = &ctx->params;
    vg_plant_default_params(p);
    p->substeps = v[VR_substeps].i;
    p->friction = v[VR_friction].i;
    p->saturation = v[VR_saturation].i;
    p->quantization = v[VR_quantization].i;
    for (int i = 0; i < VG_PLANT_MAX_JOINTS; i++)
        p->encoder_counts_per_rev[i] = v[VR_encoder_counts_per_rev].i;
    p->payload = v[VR_payload].r;
    p->friction_scale = v[VR_friction_scale].r;
    for (int i = 0; i < N; i++) {
        p->q0[i] = v[VR_q0 + i].r;
        p->dq0[i] = v[VR_dq0 + i].r;
    }
    if (vg_plant_model_size() != sizeof(vg_plant_model) ||
        vg_plant_params_size() != sizeof(vg_plant_params)) {
        snprintf(msg, len, "the plant core library has another layout than plant_core.h");
        return VG_BAD_PARAMETER;
    }
    return plant_check(p, msg, len) ? VG_OK : VG_BAD_PARAMETER;
}

static void *plant_open(const void *c, char *msg, size_t len)
{
    const plant_ctx *ctx = (const plant_ctx *)c;
    if (!plant_check(&ctx->params, msg, len)) /* a context from deserialized bytes */
        return NULL;
    return vg_plant_create(&VG_PLANT_MODEL, &ctx->params, msg, len);
}

static int plant_same_core(const void *a, const void *b)
{
    const plant_ctx *x = (const plant_ctx *)a, *y = (const plant_ctx *)b;
    return x->n == y->n && memcmp(&x->params, &y->params, sizeof x->params) == 0;
}

/* A core of the previous initialization (kept over fmi2Reset) for ctx's parameters:
 * pinocchio's model and data are reused, only the payload's inertia changes. */
static int plant_reopen(const void *c, void *live, char *msg, size_t len)
{
    const plant_ctx *ctx = (const plant_ctx *)c;
    return vg_plant_configure((vg_plant *)live, &VG_PLANT_MODEL, &ctx->params, msg, len) ==
           VG_PLANT_OK;
}

static void plant_close(void *live) { vg_plant_free((vg_plant *)live); }

static void plant_store(void *c, const void *live)
{
    plant_ctx *ctx = (plant_ctx *)c;
    size_t size = vg_plant_state_size((const vg_plant *)live);
    if (size > STATE_MAX)
        size = 0; /* not reached for up to 3 joints; load then refuses */
    else
        vg_plant_get_state((const vg_plant *)live, ctx->state);
    ctx->state_size = size;
}

static int plant_load(const void *c, void *live, char *msg, size_t len)
{
    const plant_ctx *ctx = (const plant_ctx *)c;
    if (ctx->state_size == 0) { /* no store yet: the initial state */
        vg_plant_reset((vg_plant *)live);
        return 1;
    }
    if (vg_plant_set_state((vg_plant *)live, ctx->state, ctx->state_size) != VG_PLANT_OK) {
        snprintf(msg, len, "%s", vg_plant_message((const vg_plant *)live));
        return 0;
    }
    return 1;
}

/* PlantSlave._do_step and the outputs q (measured), dq, tau_applied. */
static vg_result plant_evaluate(void *c, void *live, vg_value *v, double t, double h, char *msg,
                                size_t len)
{
    vg_plant *plant = (vg_plant *)live;
    double tau[N], q[N];
    (void)c;
    (void)t;
    if (h > 0.0) {
        for (int i = 0; i < N; i++)
            tau[i] = v[VR_tau + i].r;
        if (!vg_check_inputs(msg, len, "tau", tau, N))
            return VG_BAD_INPUT;
        int rc = vg_plant_step(plant, tau, h);
        if (rc != VG_PLANT_OK) {
            snprintf(msg, len, "%s", vg_plant_message(plant));
            return rc == VG_PLANT_BAD_ARGUMENT ? VG_BAD_INPUT : VG_BAD_OUTPUT;
        }
    }
    vg_plant_q_measured(plant, q);
    const double *dq = vg_plant_dq(plant), *applied = vg_plant_tau_applied(plant);
    for (int i = 0; i < N; i++) {
        v[VR_q + i].r = q[i];
        v[VR_dq + i].r = dq[i];
        v[VR_tau_applied + i].r = applied[i];
    }
    return VG_OK;
}

static int plant_ctx_ok(const void *c)
{
    const plant_ctx *ctx = (const plant_ctx *)c;
    return ctx->n == N && ctx->state_size <= STATE_MAX;
}

const vg_model_impl vg_model = {sizeof(plant_ctx), 0,          plant_init,  plant_evaluate,
                                plant_ctx_ok,      NULL,       plant_open,  plant_close,
                                plant_store,       plant_load, plant_same_core,
                                plant_reopen};
