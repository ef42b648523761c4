/*
 * The interface between vargain's FMI 2.0 co-simulation shell (fmi2_shell.c)
 * and one model (a controller law or a reference mapped onto its compiled core).
 *
 * A standalone FMU is compiled from four kinds of C source:
 *   fmi2_shell.c      every fmi2* function, once for all FMUs: state masks,
 *                     argument checks, the variable store, logging, FMU state,
 *                     and (for sampled models) the sampling semantics;
 *   vg_vars.c/.h      generated from the pythonfmu twin's modelDescription.xml:
 *                     the variable table (vg_model_vars) and VR_* macros;
 *   <model>.c         a thin model: parameter checks, mapping of variables onto
 *                     a core, one evaluation; defines vg_model_impl;
 *   the cores         controller_fmu/laws/native/, reference_fmu/native/.
 *
 * Everything the shell copies for fmi2GetFMUstate is plain data (no pointers):
 * the variable store, the shell's clock and the model's context of ctx_size
 * bytes.  A model keeps all its state, constants included, in its context.
 */
#ifndef VG_MODEL_H
#define VG_MODEL_H

#include <stddef.h>

#define VG_STRING_MAX 128 /* bytes of a String variable, NUL included */
#define VG_MSG_MAX 1024   /* bytes of one log message */
/* Most internal steps (RK4 substeps) one fmi2DoStep of a model may run: the
 * pythonfmu twin's vargain.fmi_adapter.MAX_INTERNAL_STEPS (its docstring has the
 * reasoning: no value a host sends may make one call run for long). */
#define VG_MAX_INTERNAL_STEPS 10000

typedef enum { VG_REAL = 0, VG_INTEGER, VG_BOOLEAN, VG_STRING } vg_type;
typedef enum { VG_PARAMETER = 0, VG_INPUT, VG_OUTPUT } vg_causality;

/* One scalar variable of the model description (generated table). */
typedef struct {
    const char *name;
    vg_type type;
    vg_causality causality;
    double start_real;        /* VG_REAL */
    int start_int;            /* VG_INTEGER, VG_BOOLEAN */
    const char *start_string; /* VG_STRING */
} vg_var;

/* The value of one variable in the store (indexed by value reference). */
typedef union {
    double r;
    int i; /* Integer; Boolean as 0/1 */
    char s[VG_STRING_MAX];
} vg_value;

/* Result of a model call. */
typedef enum {
    VG_OK = 0,
    VG_BAD_INPUT,  /* a non-finite input: fmi2Discard, the state is untouched */
    VG_BAD_OUTPUT, /* a non-finite result: fmi2Error */
    VG_BAD_PARAMETER /* refused at fmi2ExitInitializationMode: fmi2Error */
} vg_result;

/* Generated from the model description (vg_vars.c). */
typedef struct {
    const char *model_identifier;
    const char *guid;
    int n_vars;
    const vg_var *vars;
    int vr_sample_period; /* sampled models: vr of sample_period; else -1 */
} vg_model_vars;

/* Written by each model file. */
typedef struct {
    size_t ctx_size;
    int sampled; /* 1: a sampled law (the shell runs the sampling semantics) */
    /* Check the parameters in `values` and fill ctx (all of it: constants and the
     * initial state).  On VG_BAD_PARAMETER write the reason into msg
     * ("k_pl must be < k_pu; got k_pl=1200, k_pu=1100"). */
    vg_result (*init)(void *ctx, const vg_value *values, char *msg, size_t len);
    /* Sampled models: one sample on the inputs in `values`, outputs written back.
     * Others: the outputs at time t, after a step of h from t - h (h = 0: at
     * initialization).  `live` is the object of `open` (NULL without one).  On
     * VG_BAD_INPUT the context is untouched. */
    vg_result (*evaluate)(void *ctx, void *live, vg_value *values, double t, double h, char *msg,
                          size_t len);
    /* 1 if a context (from deserialized bytes) can be used without out-of-bounds
     * access; 0 if not. */
    int (*ctx_ok)(const void *ctx);
    /* Optional: an fmi2OK (logInfo) message after a successful init; "" for none. */
    void (*info)(const void *ctx, char *msg, size_t len);
    /* Optional (NULL for models of plain data): a core that lives outside the
     * context (the plant).  The shell keeps the object out of the copied block:
     * open creates it after init (NULL: failed, reason in msg), close frees it,
     * store writes its state into the context before the shell copies the block
     * (fmi2GetFMUstate), load sets it from a context after fmi2SetFMUstate
     * (0: refused, reason in msg).  A restored state carries the parameters it
     * was taken with: fmi2SetFMUstate opens the object from the state's context,
     * as initialization does, unless same_core says the current one serves. */
    void *(*open)(const void *ctx, char *msg, size_t len);
    void (*close)(void *live);
    void (*store)(void *ctx, const void *live);
    int (*load)(const void *ctx, void *live, char *msg, size_t len);
    /* Optional (with open): 1 if an object opened from context a serves context
     * b as well (the same parameters), so fmi2SetFMUstate may keep it; without
     * it every restore opens a new object from the state's context. */
    int (*same_core)(const void *a, const void *b);
    /* Optional (with open): make an object that open made before serve ctx, as
     * open(ctx) would (1), or refuse (0, the shell closes it and opens a new one).
     * With it the shell keeps its object over fmi2Reset and reuses it at the next
     * initialization: a sweep over parameters allocates no new core per run. */
    int (*reopen)(const void *ctx, void *live, char *msg, size_t len);
} vg_model_impl;

extern const vg_model_vars vg_vars;
extern const vg_model_impl vg_model;

/* Helpers for models' parameter checks (vg_check.c); each returns 1 if the
 * check passed, else writes the message and returns 0. */
int vg_check_finite(char *msg, size_t len, const char *name, double v);
int vg_check_positive(char *msg, size_t len, const char *name, double v, int strict);
int vg_check_range(char *msg, size_t len, const char *name, double v, double lo, double hi);
int vg_check_less(char *msg, size_t len, const char *a, double va, const char *b, double vb);
int vg_check_choice(char *msg, size_t len, const char *name, const char *v, const char *const *allowed,
                    int n_allowed, int *index);
/* Per-joint vector at consecutive vrs starting at vr: names "name[1]", ... */
int vg_check_vector(char *msg, size_t len, const char *name, const vg_value *values, int vr, int n,
                    int sign /* 0 finite, 1 >= 0, 2 > 0 */);
/* First non-finite entry of x[0..n) as "name[i]=value (joint i)"; returns 0 if all finite. */
int vg_check_inputs(char *msg, size_t len, const char *name, const double *x, int n);

#endif
