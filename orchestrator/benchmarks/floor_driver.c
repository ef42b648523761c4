/*
 * The floor of `vargain bench`: the compiled cores of one system stepped by a C
 * loop, no FMI.  Each component is a shared object built at bench time from
 * its standalone FMU's sources without the FMI shell (the thin model, its
 * cores and the generated variable table; orchestrator/benchmarks/floor.py),
 * opened with dlopen and driven through its model interface (vg_model.h) with
 * the master's sampled semantics: per step, the components in order, each
 * given its inputs from the components before it and, if sampled, evaluated
 * at t; then the inputs from components after it; then every other component
 * stepped to t + h.
 *
 * The system (libraries, parameters, connections) comes from the generated
 * floor_config.h.  Prints one JSON line: microseconds per step of the loop and
 * the final value of every connected output.
 *
 * Usage: floor_driver N_STEPS STEP_SIZE
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "vg_model.h"

typedef void (*floor_api_fn)(const vg_model_vars **vars, const vg_model_impl **impl);

typedef struct {
    int comp;
    const char *name;
    int type; /* vg_type */
    double r;
    int i;
    const char *s;
} floor_param;

typedef struct {
    int src;
    const char *src_var;
    int dst;
    const char *dst_var;
} floor_conn;

#include "floor_config.h"

typedef struct {
    const vg_model_vars *vars;
    const vg_model_impl *impl;
    vg_value *values;
    void *ctx;
    void *live;
} comp_t;

static comp_t C[N_COMP];
static char MSG[VG_MSG_MAX];

static int vr_of(int comp, const char *name)
{
    for (int k = 0; k < C[comp].vars->n_vars; k++)
        if (strcmp(C[comp].vars->vars[k].name, name) == 0)
            return k;
    fprintf(stderr, "floor: %s has no variable %s\n", COMP_NAMES[comp], name);
    exit(2);
}

static void check(vg_result r, int comp, const char *what)
{
    if (r != VG_OK) {
        fprintf(stderr, "floor: %s %s failed (%d): %s\n", COMP_NAMES[comp], what, (int)r, MSG);
        exit(3);
    }
}

int main(int argc, char **argv)
{
    if (argc != 3) {
        fprintf(stderr, "usage: floor_driver N_STEPS STEP_SIZE\n");
        return 2;
    }
    const long n_steps = atol(argv[1]);
    const double h = atof(argv[2]);
    for (int c = 0; c < N_COMP; c++) {
        void *lib = dlopen(LIBS[c], RTLD_NOW | RTLD_LOCAL);
        if (!lib) {
            fprintf(stderr, "floor: %s\n", dlerror());
            return 2;
        }
        floor_api_fn api = (floor_api_fn)dlsym(lib, "vg_floor_api");
        if (!api) {
            fprintf(stderr, "floor: %s\n", dlerror());
            return 2;
        }
        api(&C[c].vars, &C[c].impl);
        C[c].values = calloc((size_t)C[c].vars->n_vars, sizeof(vg_value));
        C[c].ctx = calloc(1, C[c].impl->ctx_size);
        for (int k = 0; k < C[c].vars->n_vars; k++) {
            const vg_var *v = &C[c].vars->vars[k];
            if (v->type == VG_REAL)
                C[c].values[k].r = v->start_real;
            else if (v->type == VG_STRING)
                snprintf(C[c].values[k].s, VG_STRING_MAX, "%s", v->start_string ? v->start_string : "");
            else
                C[c].values[k].i = v->start_int;
        }
    }
    for (int p = 0; p < N_PARAMS; p++) {
        const floor_param *fp = &PARAMS[p];
        vg_value *v = &C[fp->comp].values[vr_of(fp->comp, fp->name)];
        if (fp->type == VG_REAL)
            v->r = fp->r;
        else if (fp->type == VG_STRING)
            snprintf(v->s, VG_STRING_MAX, "%s", fp->s);
        else
            v->i = fp->i;
    }
    int src_vr[N_CONNS > 0 ? N_CONNS : 1], dst_vr[N_CONNS > 0 ? N_CONNS : 1];
    for (int k = 0; k < N_CONNS; k++) {
        src_vr[k] = vr_of(CONNS[k].src, CONNS[k].src_var);
        dst_vr[k] = vr_of(CONNS[k].dst, CONNS[k].dst_var);
    }
    for (int c = 0; c < N_COMP; c++) { /* fmi2ExitInitializationMode */
        check(C[c].impl->init(C[c].ctx, C[c].values, MSG, sizeof MSG), c, "init");
        if (C[c].impl->open) {
            C[c].live = C[c].impl->open(C[c].ctx, MSG, sizeof MSG);
            if (!C[c].live)
                check(VG_BAD_PARAMETER, c, "open");
        }
        if (!C[c].impl->sampled)
            check(C[c].impl->evaluate(C[c].ctx, C[c].live, C[c].values, 0.0, 0.0, MSG, sizeof MSG),
                  c, "evaluate");
    }
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (long k = 0; k < n_steps; k++) {
        const double t = (double)k * h;
        for (int c = 0; c < N_COMP; c++) { /* the sweep: inputs from before, sampled laws at t */
            for (int j = 0; j < N_CONNS; j++)
                if (CONNS[j].dst == c && RANK[CONNS[j].src] < RANK[c])
                    C[c].values[dst_vr[j]].r = C[CONNS[j].src].values[src_vr[j]].r;
            if (C[c].impl->sampled)
                check(C[c].impl->evaluate(C[c].ctx, C[c].live, C[c].values, t, 0.0, MSG, sizeof MSG),
                      c, "evaluate");
        }
        for (int j = 0; j < N_CONNS; j++) /* inputs from components later in the order */
            if (RANK[CONNS[j].src] >= RANK[CONNS[j].dst])
                C[CONNS[j].dst].values[dst_vr[j]].r = C[CONNS[j].src].values[src_vr[j]].r;
        for (int c = 0; c < N_COMP; c++) /* the step to t + h */
            if (!C[c].impl->sampled)
                check(C[c].impl->evaluate(C[c].ctx, C[c].live, C[c].values, (double)(k + 1) * h, h,
                                          MSG, sizeof MSG),
                      c, "step");
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    const double wall = (double)(t1.tv_sec - t0.tv_sec) + 1e-9 * (double)(t1.tv_nsec - t0.tv_nsec);
    printf("{\"us_per_step\": %.17g, \"wall_s\": %.17g, \"steps\": %ld, \"final\": {", wall / (double)n_steps * 1e6,
           wall, n_steps);
    for (int j = 0; j < N_CONNS; j++)
        printf("%s\"%s.%s\": %.17g", j ? ", " : "", COMP_NAMES[CONNS[j].src], CONNS[j].src_var,
               C[CONNS[j].src].values[src_vr[j]].r);
    printf("}}\n");
    for (int c = 0; c < N_COMP; c++)
        if (C[c].live && C[c].impl->close)
            C[c].impl->close(C[c].live);
    return 0;
}
