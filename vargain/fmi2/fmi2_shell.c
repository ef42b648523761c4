/*
 * vargain's FMI 2.0 co-simulation shell: every fmi2* function, once, for every
 * standalone FMU (docs/standalone.md).  A model (vg_model.h) only checks its
 * parameters and maps variables onto its compiled core.
 *
 * Structure follows the FMI standard's Reference FMUs (src/fmi2Functions.c):
 * each function checks the instance's state against a mask of the states in
 * which the standard allows the call, then its arguments; messages are
 * formatted here, completely, and handed to the host's logger as a format
 * without arguments, every '%' doubled (vg_log).
 *
 * The instance's data is one block of plain data (header, variable store,
 * model context, committed model context); fmi2GetFMUstate copies it,
 * fmi2SerializeFMUstate writes it behind a versioned header with the GUID,
 * the length and a 64-bit FNV-1a checksum, and fmi2DeSerializeFMUstate
 * refuses bytes that do not match all of them (and contexts the model's
 * ctx_ok rejects) with fmi2Error.
 *
 * Sampled models (the controllers) get the semantics of the pythonfmu twin's
 * adapter (controller_fmu/slave.py): sample period T = sample_period; at a
 * sample instant the outputs are a direct feedthrough of the inputs (a read
 * evaluates the law from the committed state); fmi2DoStep(t, h) commits, and
 *   h = T      one sample;
 *   h = m T    m samples, the inputs held (a warning once);
 *   h = T / d  sample-and-hold between sample instants;
 *   otherwise  fmi2Error naming h, T and the allowed steps.
 * Steps match within a relative tolerance of 1e-9 T; the clock is a sample
 * counter plus an exact fraction of T.  At most VG_MAX_INTERNAL_STEPS internal samples
 * per step (m) and divisors up to VG_MAX_INTERNAL_STEPS (d), as the pythonfmu twin.
 */
#include <ctype.h>
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#include "fmi2Functions.h"
#include "vg_model.h"

#define VG_STATE_MAGIC "VGFMUST\0"
#define VG_STATE_VERSION 1u
#define VG_STEP_TOLERANCE 1e-9
#define VG_DATA_MAGIC 0x7661726761696e31ULL /* "vargain1" */

/* FMI 2.0 co-simulation states */
enum {
    S_INSTANTIATED = 1 << 0,
    S_INIT_MODE = 1 << 1,
    S_STEP_COMPLETE = 1 << 2,
    S_STEP_FAILED = 1 << 3,
    S_TERMINATED = 1 << 4,
    S_ERROR = 1 << 5
};
#define S_ANY (S_INSTANTIATED | S_INIT_MODE | S_STEP_COMPLETE | S_STEP_FAILED | S_TERMINATED | S_ERROR)

#define MASK_SetDebugLogging S_ANY
#define MASK_FreeInstance S_ANY
#define MASK_Reset S_ANY
#define MASK_SetupExperiment S_INSTANTIATED
#define MASK_EnterInitializationMode S_INSTANTIATED
#define MASK_ExitInitializationMode S_INIT_MODE
#define MASK_Terminate (S_STEP_COMPLETE | S_STEP_FAILED | S_ERROR)
#define MASK_Get (S_INIT_MODE | S_STEP_COMPLETE | S_STEP_FAILED | S_TERMINATED | S_ERROR)
#define MASK_Set (S_INSTANTIATED | S_INIT_MODE | S_STEP_COMPLETE)
#define MASK_FMUstate (S_INSTANTIATED | S_INIT_MODE | S_STEP_COMPLETE | S_STEP_FAILED | S_TERMINATED)
#define MASK_DoStep S_STEP_COMPLETE
#define MASK_Status (S_STEP_COMPLETE | S_STEP_FAILED | S_TERMINATED)
#define MASK_InputDerivatives (S_INSTANTIATED | S_INIT_MODE | S_STEP_COMPLETE)
#define MASK_OutputDerivatives (S_STEP_COMPLETE | S_STEP_FAILED | S_TERMINATED)
#define MASK_DirectionalDerivative (S_INIT_MODE | S_STEP_COMPLETE | S_STEP_FAILED | S_TERMINATED)

/* Log categories of the model description (the twin's). */
static const char *const CATEGORIES[] = {"logStatusWarning", "logStatusDiscard", "logStatusError",
                                         "logStatusFatal",   "logAll",           "logInfo"};
enum { CAT_WARNING, CAT_DISCARD, CAT_ERROR, CAT_FATAL, CAT_ALL, CAT_INFO, N_CATEGORIES };

/* The plain-data block of an instance (copied as a whole for FMU states). */
typedef struct {
    uint64_t magic;
    uint64_t size; /* bytes of the whole block */
    int mode;      /* S_* */
    int initialized;
    double time;
    /* sampling clock (sampled models) */
    long long samples;
    long long phase_num, phase_den; /* fraction of T since the last sample instant */
    int between;  /* strictly between two sample instants: outputs held */
    int warned;   /* the coarse-step warning was logged */
    int fresh;    /* the outputs belong to the current inputs */
    int sampled;  /* the law ran at the current communication point */
    int have_committed;
    int pending; /* VG_BAD_INPUT / VG_BAD_OUTPUT found when reading outputs */
    char pending_msg[VG_MSG_MAX];
    double last_successful_time;
} vg_header;

typedef struct {
    fmi2CallbackFunctions cb;
    char *name;
    int logging_on;
    unsigned categories; /* bit per CAT_* enabled by fmi2SetDebugLogging */
    size_t size;
    unsigned char *data; /* header | values | ctx | committed */
    void *live;          /* the model's object outside the block (vg_model.open), or NULL */
    void *spare;         /* a reset's object for the next initialization (vg_model.reopen) */
    double step;         /* the step size of the fmi2DoStep under way (for its messages) */
    char msg[VG_MSG_MAX];
} vg_instance;

#define HEADER(I) ((vg_header *)(I)->data)
#define VALUES(I) ((vg_value *)((I)->data + values_offset()))
#define CTX(I) ((void *)((I)->data + ctx_offset()))
#define COMMITTED(I) ((void *)((I)->data + ctx_offset() + ctx_bytes()))

static size_t align8(size_t n) { return (n + 7u) & ~(size_t)7u; }
static size_t values_offset(void) { return align8(sizeof(vg_header)); }
static size_t ctx_offset(void) { return values_offset() + align8(sizeof(vg_value) * (size_t)vg_vars.n_vars); }
static size_t ctx_bytes(void) { return align8(vg_model.ctx_size); }
static size_t block_size(void) { return ctx_offset() + 2 * ctx_bytes(); }

/* ------------------------------------------------------------------ logging */

static int category_of(fmi2Status status)
{
    switch (status) {
    case fmi2Warning: return CAT_WARNING;
    case fmi2Discard: return CAT_DISCARD;
    case fmi2Error: return CAT_ERROR;
    case fmi2Fatal: return CAT_FATAL;
    default: return CAT_INFO;
    }
}

/* `text` as a format without arguments: every '%' doubled.  The text is
 * complete (formatted here); a logger that formats (a C host) prints it as is,
 * one that does not (a Python callback: ctypes cannot take the varargs) gets
 * the text itself rather than "%s". */
static void emit(const fmi2CallbackFunctions *cb, const char *name, fmi2Status status,
                 const char *category, const char *text)
{
    char escaped[2 * VG_MSG_MAX];
    size_t k = 0;
    for (const char *p = text; *p && k + 2 < sizeof escaped; p++) {
        if (*p == '%')
            escaped[k++] = '%';
        escaped[k++] = *p;
    }
    escaped[k] = '\0';
    cb->logger(cb->componentEnvironment, name, status, category, escaped);
}

/* Warnings and worse always reach the host's logger (as the twin's); other
 * messages only with debug logging on and their category enabled. */
static void vg_log(vg_instance *I, fmi2Status status, const char *fmt, ...)
{
    int cat = category_of(status);
    if (!I || !I->cb.logger)
        return;
    if (status == fmi2OK && !(I->logging_on && (I->categories & (1u << cat | 1u << CAT_ALL))))
        return;
    char text[VG_MSG_MAX];
    int used = snprintf(text, sizeof text, "%s: ", I->name);
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(text + used, sizeof text - (size_t)used, fmt, ap);
    va_end(ap);
    emit(&I->cb, I->name, status, CATEGORIES[cat], text);
}

/* A call in a state where the standard does not allow it. */
static int allowed(vg_instance *I, int mask, const char *fn)
{
    if (!I)
        return 0;
    if (HEADER(I)->mode & mask)
        return 1;
    vg_log(I, fmi2Error, "%s: illegal call sequence (not allowed in the current state)", fn);
    return 0;
}

static int null_arg(vg_instance *I, const char *fn, const char *arg, const void *p)
{
    if (p)
        return 0;
    vg_log(I, fmi2Error, "%s: argument %s must not be NULL", fn, arg);
    return 1;
}

#define BEGIN(F)                                                                                   \
    vg_instance *I = (vg_instance *)c;                                                            \
    if (!allowed(I, MASK_##F, "fmi2" #F))                                                         \
        return fmi2Error;

/* ------------------------------------------------------------------ store */

static void set_start_values(vg_instance *I)
{
    vg_value *v = VALUES(I);
    for (int k = 0; k < vg_vars.n_vars; k++) {
        const vg_var *var = &vg_vars.vars[k];
        memset(&v[k], 0, sizeof v[k]);
        if (var->type == VG_REAL)
            v[k].r = var->start_real;
        else if (var->type == VG_STRING) {
            strncpy(v[k].s, var->start_string ? var->start_string : "", VG_STRING_MAX - 1);
        } else
            v[k].i = var->start_int;
    }
}

static void close_live(vg_instance *I)
{
    if (I->live && vg_model.close)
        vg_model.close(I->live);
    I->live = NULL;
}

/* The object is no longer the instance's: kept for the next initialization where
 * the model can reopen it, else closed. */
static void retire_live(vg_instance *I)
{
    if (!vg_model.reopen) {
        close_live(I);
        return;
    }
    if (I->live) {
        if (I->spare && vg_model.close)
            vg_model.close(I->spare);
        I->spare = I->live;
        I->live = NULL;
    }
}

/* The object of a new initialization from the context: the kept one reopened,
 * else a new one (NULL: failed, reason in I->msg). */
static void *open_live(vg_instance *I)
{
    void *spare = I->spare;
    I->spare = NULL;
    if (spare) {
        if (vg_model.reopen(CTX(I), spare, I->msg, sizeof I->msg))
            return spare;
        vg_model.close(spare);
        I->msg[0] = '\0';
    }
    return vg_model.open(CTX(I), I->msg, sizeof I->msg);
}

static void reset_data(vg_instance *I)
{
    memset(I->data, 0, I->size);
    vg_header *h = HEADER(I);
    h->magic = VG_DATA_MAGIC;
    h->size = I->size;
    h->mode = S_INSTANTIATED;
    h->phase_den = 1;
    set_start_values(I);
}

static const char *type_name(vg_type t)
{
    static const char *const names[] = {"Real", "Integer", "Boolean", "String"};
    return names[t];
}

/* Check a value reference for fmi2Get/Set<type>: known, of that type; for a
 * set, settable in the current state. */
static int check_vr(vg_instance *I, const char *fn, fmi2ValueReference vr, vg_type type, int set)
{
    if (vr >= (fmi2ValueReference)vg_vars.n_vars) {
        vg_log(I, fmi2Error, "%s: unknown value reference %u (this FMU has 0..%d)", fn, vr,
               vg_vars.n_vars - 1);
        return 0;
    }
    const vg_var *var = &vg_vars.vars[vr];
    if (var->type != type) {
        vg_log(I, fmi2Error, "%s: value reference %u (%s) is a %s variable, not %s", fn, vr,
               var->name, type_name(var->type), type_name(type));
        return 0;
    }
    if (set) {
        if (var->causality == VG_OUTPUT) {
            vg_log(I, fmi2Error, "%s: %s (vr %u) is an output and cannot be set", fn, var->name, vr);
            return 0;
        }
        if (var->causality == VG_PARAMETER && HEADER(I)->initialized) {
            vg_log(I, fmi2Error,
                   "%s: %s (vr %u) is a fixed parameter; set it before fmi2ExitInitializationMode",
                   fn, var->name, vr);
            return 0;
        }
    }
    return 1;
}

/* ------------------------------------------------------------------ sampling */

static void mark_nan_outputs(vg_instance *I)
{
    vg_value *v = VALUES(I);
    for (int k = 0; k < vg_vars.n_vars; k++)
        if (vg_vars.vars[k].causality == VG_OUTPUT && vg_vars.vars[k].type == VG_REAL)
            v[k].r = NAN;
}

/* One law evaluation from the committed state (ControllerSlave._compute). */
static vg_result compute(vg_instance *I)
{
    vg_header *h = HEADER(I);
    if (!h->have_committed) {
        memcpy(COMMITTED(I), CTX(I), vg_model.ctx_size);
        h->have_committed = 1;
    } else
        memcpy(CTX(I), COMMITTED(I), vg_model.ctx_size);
    I->msg[0] = '\0';
    vg_result r = vg_model.evaluate(CTX(I), I->live, VALUES(I), h->time, 0.0, I->msg, sizeof I->msg);
    if (r != VG_OK) {
        memcpy(CTX(I), COMMITTED(I), vg_model.ctx_size);
        return r;
    }
    h->fresh = 1;
    h->sampled = 1;
    return VG_OK;
}

/* Outputs due for a read (ControllerSlave._output_vector). */
static void refresh_outputs(vg_instance *I)
{
    vg_header *h = HEADER(I);
    if (!vg_model.sampled || !h->initialized || h->fresh)
        return;
    vg_result r = compute(I);
    if (r != VG_OK) {
        h->pending = r;
        snprintf(h->pending_msg, sizeof h->pending_msg, "%s", I->msg);
        mark_nan_outputs(I);
        h->fresh = 1;
    }
}

static double sample_period(vg_instance *I) { return VALUES(I)[vg_vars.vr_sample_period].r; }

static vg_result sample_and_commit(vg_instance *I)
{
    vg_header *h = HEADER(I);
    if (!h->sampled) {
        vg_result r = compute(I);
        if (r != VG_OK)
            return r;
    }
    h->have_committed = 0;
    h->fresh = 1;
    h->sampled = 0;
    h->samples++;
    return VG_OK;
}

static long long gcd_ll(long long a, long long b)
{
    while (b) {
        long long t = a % b;
        a = b;
        b = t;
    }
    return a;
}

static fmi2Status step_failed(vg_instance *I, vg_result r, double t)
{
    vg_header *h = HEADER(I);
    if (r == VG_BAD_INPUT) {
        vg_log(I, fmi2Error, "fmi2DoStep at t=%.6g s (step %.6g s): %s", t, I->step, I->msg);
        h->mode = S_STEP_FAILED;
        return fmi2Discard;
    }
    vg_log(I, fmi2Error, "fmi2DoStep at t=%.6g s (step %.6g s): %s", t, I->step, I->msg);
    h->mode = S_ERROR;
    return fmi2Error;
}

static fmi2Status step_error(vg_instance *I, double t, const char *fmt, ...)
{
    char text[VG_MSG_MAX];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(text, sizeof text, fmt, ap);
    va_end(ap);
    vg_log(I, fmi2Error, "fmi2DoStep at t=%.6g s (step %.6g s): %s", t, I->step, text);
    HEADER(I)->mode = S_ERROR;
    return fmi2Error;
}

/* ControllerSlave._do_step */
static fmi2Status sampled_step(vg_instance *I, double t, double step)
{
    vg_header *h = HEADER(I);
    const double T = sample_period(I);
    const double tol = VG_STEP_TOLERANCE * T;
    vg_result r;
    if (h->pending) {
        r = (vg_result)h->pending;
        h->pending = 0;
        snprintf(I->msg, sizeof I->msg, "%s", h->pending_msg);
        return step_failed(I, r, t);
    }
    if (!h->between && fabs(step - T) <= tol) {
        r = sample_and_commit(I); /* h = T: the papers' loop */
        return r == VG_OK ? fmi2OK : step_failed(I, r, t);
    }
    double mr = round(step / T);
    if (mr >= 1 && fabs(step - mr * T) <= tol) {
        if (mr > (double)VG_MAX_INTERNAL_STEPS)
            return step_error(I, t,
                              "step size %g s = %.0f x sample_period %g s exceeds the limit of %lld "
                              "internal samples per communication step (MAX_INTERNAL_STEPS)",
                              step, mr, T, (long long)VG_MAX_INTERNAL_STEPS);
        long long m = (long long)mr;
        if (h->between)
            return step_error(I, t,
                              "step size %g s (= %lld x sample_period %g s) starts between two sample "
                              "instants (%lld/%lld of a sample period after the last one); steps that "
                              "are multiples of sample_period must start at a sample instant",
                              step, m, T, h->phase_num, h->phase_den);
        r = sample_and_commit(I);
        if (r != VG_OK)
            return step_failed(I, r, t);
        for (long long k = 0; k < m - 1; k++) { /* internal samples, the inputs held */
            r = compute(I);
            if (r != VG_OK)
                return step_failed(I, r, t);
            h->have_committed = 0;
            h->samples++;
        }
        h->sampled = 0; /* the next doStep is a new sample, as after h = T */
        if (!h->warned) {
            h->warned = 1;
            vg_log(I, fmi2Warning,
                   "communication step %g s = %lld x sample_period %g s: the law runs %lld samples "
                   "per step with the inputs held, so q, dq, qd, dqd are sampled every %g s instead "
                   "of every %g s (logged once)",
                   step, m, T, m, step, T);
        }
        return fmi2OK;
    }
    double dr = round(T / step);
    if (dr >= 2 && dr <= (double)VG_MAX_INTERNAL_STEPS && fabs(dr * step - T) <= tol) {
        long long d = (long long)dr;
        /* phase + 1/d, exact */
        long long num = h->phase_num * d + h->phase_den;
        long long den = h->phase_den * d;
        long long g = gcd_ll(num, den);
        num /= g;
        den /= g;
        if (num > den)
            return step_error(I, t,
                              "step size %g s (= sample_period/%lld) starting %lld/%lld of a sample "
                              "period after a sample instant would cross the next sample instant; "
                              "steps must not straddle a sample instant",
                              step, d, h->phase_num, h->phase_den);
        if (!h->between) {
            r = sample_and_commit(I);
            if (r != VG_OK)
                return step_failed(I, r, t);
        }
        if (num == den) {
            h->phase_num = 0;
            h->phase_den = 1;
            h->between = 0;
            h->fresh = 0; /* a sample instant: the next read runs the law */
            h->sampled = 0;
        } else {
            h->phase_num = num;
            h->phase_den = den;
            h->between = 1;
        }
        return fmi2OK;
    }
    if (dr > (double)VG_MAX_INTERNAL_STEPS && fabs(dr * step - T) <= tol)
        return step_error(I, t,
                          "step size %g s = sample_period/%.0f: at most %lld steps per sample "
                          "period are supported",
                          step, dr, (long long)VG_MAX_INTERNAL_STEPS);
    return step_error(I, t,
                      "step size %g s is neither an integer multiple nor an integer divisor of the "
                      "law's sample_period %g s (relative tolerance %g); use e.g. %g, %g, %g or %g "
                      "s, or set the parameter sample_period",
                      step, T, VG_STEP_TOLERANCE, T, 2 * T, 4 * T, T / 2);
}

/* ------------------------------------------------------------------ FMI functions */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

/* The folder a file: URI names (RFC 8089: file:/path, file:///path,
 * file://localhost/path; %XX decoded) into path; 0 with the reason in why if
 * the URI is not a file: URI of a local path. */
static int uri_to_path(const char *uri, char *path, size_t len, const char **why)
{
    if (strncmp(uri, "file:", 5) != 0) {
        *why = "is not a file: URI";
        return 0;
    }
    const char *p = uri + 5;
    if (p[0] == '/' && p[1] == '/') { /* an authority: empty or localhost */
        p += 2;
        if (strncmp(p, "localhost/", 10) == 0)
            p += 9;
        else if (*p != '/') {
            *why = "names a host other than localhost";
            return 0;
        }
    }
    if (*p != '/') {
        *why = "is not an absolute file: URI";
        return 0;
    }
    size_t k = 0;
    for (; *p; p++) {
        int c = (unsigned char)*p;
        if (c == '%') {
            if (!isxdigit((unsigned char)p[1]) || !isxdigit((unsigned char)p[2])) {
                *why = "has a malformed %XX escape";
                return 0;
            }
            const char hex[3] = {p[1], p[2], '\0'};
            c = (int)strtol(hex, NULL, 16);
            p += 2;
        }
        if (c == '\0' || k + 1 >= len) {
            *why = c ? "is too long" : "has an escaped NUL byte";
            return 0;
        }
        path[k++] = (char)c;
    }
    path[k] = '\0';
    return 1;
}

/* NULL if fmuResourceLocation names an existing folder, else the reason. */
static const char *resource_problem(const char *uri)
{
    char path[4096]; /* on the stack: hosts may instantiate from several threads */
    const char *why = NULL;
    struct stat st;
    if (!uri)
        return "is NULL";
    if (!uri_to_path(uri, path, sizeof path, &why))
        return why;
    if (stat(path, &st) != 0)
        return "names a folder that does not exist";
    if (!S_ISDIR(st.st_mode))
        return "does not name a folder";
    return NULL;
}

static void instantiate_error(const fmi2CallbackFunctions *functions, const char *name, const char *fmt,
                              ...)
{
    char text[VG_MSG_MAX];
    int used = snprintf(text, sizeof text, "%s: fmi2Instantiate: ", name);
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(text + used, sizeof text - (size_t)used, fmt, ap);
    va_end(ap);
    emit(functions, name, fmi2Error, "logStatusError", text);
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    (void)visible;
    if (!functions || !functions->logger)
        return NULL; /* nobody to tell */
    if (!instanceName || !*instanceName) {
        instantiate_error(functions, "?", "instanceName must be a non-empty string; got %s",
                          instanceName ? "\"\"" : "NULL");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        instantiate_error(functions, instanceName,
                          "this FMU supports co-simulation only (fmuType = fmi2CoSimulation); got "
                          "fmuType=%d",
                          (int)fmuType);
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, vg_vars.guid) != 0) {
        instantiate_error(functions, instanceName, "wrong GUID %s (this FMU, %s, has %s)",
                          fmuGUID ? fmuGUID : "NULL", vg_vars.model_identifier, vg_vars.guid);
        return NULL;
    }
    const char *problem = resource_problem(fmuResourceLocation);
    if (problem) {
        instantiate_error(functions, instanceName,
                          "fmuResourceLocation %s %s; expected the file: URI of the FMU's extracted "
                          "resources folder",
                          fmuResourceLocation ? fmuResourceLocation : "NULL", problem);
        return NULL;
    }
    vg_instance *I = calloc(1, sizeof *I);
    if (!I)
        return NULL;
    I->cb = *functions;
    I->name = strdup(instanceName);
    I->size = block_size();
    I->data = calloc(1, I->size);
    if (!I->name || !I->data) {
        free(I->name);
        free(I->data);
        free(I);
        return NULL;
    }
    I->logging_on = loggingOn ? 1 : 0;
    I->categories = (1u << N_CATEGORIES) - 1;
    reset_data(I);
    return I;
}

void fmi2FreeInstance(fmi2Component c)
{
    vg_instance *I = (vg_instance *)c;
    if (!I)
        return;
    close_live(I);
    if (I->spare && vg_model.close)
        vg_model.close(I->spare);
    free(I->data);
    free(I->name);
    free(I);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    BEGIN(SetDebugLogging)
    unsigned mask = 0;
    if (nCategories > 0 && null_arg(I, "fmi2SetDebugLogging", "categories", categories))
        return fmi2Error;
    for (size_t k = 0; k < nCategories; k++) {
        int found = -1;
        for (int j = 0; j < N_CATEGORIES; j++)
            if (categories[k] && strcmp(categories[k], CATEGORIES[j]) == 0)
                found = j;
        if (found < 0) {
            vg_log(I, fmi2Error,
                   "fmi2SetDebugLogging: unknown log category %s; the categories are "
                   "logStatusWarning, logStatusDiscard, logStatusError, logStatusFatal, logAll, logInfo",
                   categories[k] ? categories[k] : "NULL");
            return fmi2Error;
        }
        mask |= 1u << found;
    }
    I->logging_on = loggingOn ? 1 : 0;
    I->categories = nCategories ? mask : (1u << N_CATEGORIES) - 1;
    return fmi2OK;
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    BEGIN(SetupExperiment)
    if (!isfinite(startTime)) {
        vg_log(I, fmi2Error, "fmi2SetupExperiment: startTime must be finite; got %g", startTime);
        return fmi2Error;
    }
    HEADER(I)->time = startTime;
    HEADER(I)->last_successful_time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    BEGIN(EnterInitializationMode)
    HEADER(I)->mode = S_INIT_MODE;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    BEGIN(ExitInitializationMode)
    vg_header *h = HEADER(I);
    I->msg[0] = '\0';
    if (vg_model.sampled) {
        double T = sample_period(I);
        if (!(T > 0 && isfinite(T))) {
            vg_log(I, fmi2Error,
                   "fmi2ExitInitializationMode: initialization failed: sample_period must be finite and > 0; got sample_period=%g", T);
            h->mode = S_ERROR;
            return fmi2Error;
        }
    }
    memset(CTX(I), 0, ctx_bytes());
    vg_result r = vg_model.init(CTX(I), VALUES(I), I->msg, sizeof I->msg);
    if (r == VG_OK && vg_model.open) {
        retire_live(I);
        I->live = open_live(I);
        if (!I->live)
            r = VG_BAD_PARAMETER;
    }
    if (r != VG_OK) {
        vg_log(I, fmi2Error, "fmi2ExitInitializationMode: initialization failed: %s", I->msg);
        h->mode = S_ERROR;
        return fmi2Error;
    }
    h->initialized = 1;
    h->have_committed = 0;
    h->fresh = 0;
    h->sampled = 0;
    h->samples = 0;
    h->phase_num = 0;
    h->phase_den = 1;
    h->between = 0;
    h->pending = 0;
    if (!vg_model.sampled) {
        r = vg_model.evaluate(CTX(I), I->live, VALUES(I), h->time, 0.0, I->msg, sizeof I->msg);
        if (r != VG_OK) {
            vg_log(I, fmi2Error, "fmi2ExitInitializationMode: initialization failed: %s", I->msg);
            h->mode = S_ERROR;
            return fmi2Error;
        }
    }
    if (vg_model.info) {
        I->msg[0] = '\0';
        vg_model.info(CTX(I), I->msg, sizeof I->msg);
        if (I->msg[0])
            vg_log(I, fmi2OK, "%s", I->msg);
    }
    h->mode = S_STEP_COMPLETE;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    BEGIN(Terminate)
    HEADER(I)->mode = S_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c)
{
    BEGIN(Reset)
    retire_live(I);
    reset_data(I);
    return fmi2OK;
}

/* ------------------------------------------------------------------ get / set */

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    BEGIN(Get)
    if (nvr == 0)
        return fmi2OK;
    if (null_arg(I, "fmi2GetReal", "vr", vr) || null_arg(I, "fmi2GetReal", "value", value))
        return fmi2Error;
    for (size_t k = 0; k < nvr; k++)
        if (!check_vr(I, "fmi2GetReal", vr[k], VG_REAL, 0))
            return fmi2Error;
    for (size_t k = 0; k < nvr; k++)
        if (vg_vars.vars[vr[k]].causality == VG_OUTPUT) {
            refresh_outputs(I);
            break;
        }
    const vg_value *v = VALUES(I);
    for (size_t k = 0; k < nvr; k++)
        value[k] = v[vr[k]].r;
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    BEGIN(Get)
    if (nvr == 0)
        return fmi2OK;
    if (null_arg(I, "fmi2GetInteger", "vr", vr) || null_arg(I, "fmi2GetInteger", "value", value))
        return fmi2Error;
    for (size_t k = 0; k < nvr; k++)
        if (!check_vr(I, "fmi2GetInteger", vr[k], VG_INTEGER, 0))
            return fmi2Error;
    for (size_t k = 0; k < nvr; k++)
        value[k] = VALUES(I)[vr[k]].i;
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
{
    BEGIN(Get)
    if (nvr == 0)
        return fmi2OK;
    if (null_arg(I, "fmi2GetBoolean", "vr", vr) || null_arg(I, "fmi2GetBoolean", "value", value))
        return fmi2Error;
    for (size_t k = 0; k < nvr; k++)
        if (!check_vr(I, "fmi2GetBoolean", vr[k], VG_BOOLEAN, 0))
            return fmi2Error;
    for (size_t k = 0; k < nvr; k++)
        value[k] = VALUES(I)[vr[k]].i ? fmi2True : fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    BEGIN(Get)
    if (nvr == 0)
        return fmi2OK;
    if (null_arg(I, "fmi2GetString", "vr", vr) || null_arg(I, "fmi2GetString", "value", value))
        return fmi2Error;
    for (size_t k = 0; k < nvr; k++)
        if (!check_vr(I, "fmi2GetString", vr[k], VG_STRING, 0))
            return fmi2Error;
    for (size_t k = 0; k < nvr; k++)
        value[k] = VALUES(I)[vr[k]].s;
    return fmi2OK;
}

/* An input changed (ControllerSlave._inputs_changed). */
static void inputs_changed(vg_instance *I, const fmi2ValueReference vr[], size_t nvr)
{
    vg_header *h = HEADER(I);
    for (size_t k = 0; k < nvr; k++)
        if (vg_vars.vars[vr[k]].causality == VG_INPUT) {
            if (!h->between) {
                h->fresh = 0;
                h->sampled = 0;
            }
            return;
        }
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    BEGIN(Set)
    if (nvr == 0)
        return fmi2OK;
    if (null_arg(I, "fmi2SetReal", "vr", vr) || null_arg(I, "fmi2SetReal", "value", value))
        return fmi2Error;
    for (size_t k = 0; k < nvr; k++)
        if (!check_vr(I, "fmi2SetReal", vr[k], VG_REAL, 1))
            return fmi2Error;
    for (size_t k = 0; k < nvr; k++)
        VALUES(I)[vr[k]].r = value[k];
    inputs_changed(I, vr, nvr);
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[])
{
    BEGIN(Set)
    if (nvr == 0)
        return fmi2OK;
    if (null_arg(I, "fmi2SetInteger", "vr", vr) || null_arg(I, "fmi2SetInteger", "value", value))
        return fmi2Error;
    for (size_t k = 0; k < nvr; k++)
        if (!check_vr(I, "fmi2SetInteger", vr[k], VG_INTEGER, 1))
            return fmi2Error;
    for (size_t k = 0; k < nvr; k++)
        VALUES(I)[vr[k]].i = value[k];
    inputs_changed(I, vr, nvr);
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[])
{
    BEGIN(Set)
    if (nvr == 0)
        return fmi2OK;
    if (null_arg(I, "fmi2SetBoolean", "vr", vr) || null_arg(I, "fmi2SetBoolean", "value", value))
        return fmi2Error;
    for (size_t k = 0; k < nvr; k++)
        if (!check_vr(I, "fmi2SetBoolean", vr[k], VG_BOOLEAN, 1))
            return fmi2Error;
    for (size_t k = 0; k < nvr; k++)
        VALUES(I)[vr[k]].i = value[k] ? 1 : 0;
    inputs_changed(I, vr, nvr);
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
{
    BEGIN(Set)
    if (nvr == 0)
        return fmi2OK;
    if (null_arg(I, "fmi2SetString", "vr", vr) || null_arg(I, "fmi2SetString", "value", value))
        return fmi2Error;
    for (size_t k = 0; k < nvr; k++) {
        if (!check_vr(I, "fmi2SetString", vr[k], VG_STRING, 1))
            return fmi2Error;
        if (!value[k]) {
            vg_log(I, fmi2Error, "fmi2SetString: the value of %s must not be NULL",
                   vg_vars.vars[vr[k]].name);
            return fmi2Error;
        }
        size_t len = strnlen(value[k], VG_STRING_MAX);
        if (len >= VG_STRING_MAX) {
            vg_log(I, fmi2Error, "fmi2SetString: the value of %s must be shorter than %d bytes",
                   vg_vars.vars[vr[k]].name, VG_STRING_MAX);
            return fmi2Error;
        }
    }
    for (size_t k = 0; k < nvr; k++) {
        memset(VALUES(I)[vr[k]].s, 0, VG_STRING_MAX);
        memcpy(VALUES(I)[vr[k]].s, value[k], strlen(value[k]));
    }
    return fmi2OK;
}

/* ------------------------------------------------------------------ FMU state */

typedef struct {
    char magic[8];
    uint32_t version;
    uint32_t guid_len;
    char guid[64];
    uint64_t length; /* bytes of the payload (the data block) */
    uint64_t checksum;
} vg_state_header;

static uint64_t fnv1a(const unsigned char *p, size_t n)
{
    uint64_t h = 1469598103934665603ULL;
    for (size_t k = 0; k < n; k++) {
        h ^= p[k];
        h *= 1099511628211ULL;
    }
    return h;
}

/* A data block that can be used: our magic and size, a known mode, a sane
 * clock, NUL-terminated strings and contexts the model accepts. */
static int block_ok(const unsigned char *data, size_t size)
{
    vg_header h;
    if (size != block_size())
        return 0;
    memcpy(&h, data, sizeof h);
    if (h.magic != VG_DATA_MAGIC || h.size != size)
        return 0;
    if (h.mode != S_INSTANTIATED && h.mode != S_INIT_MODE && h.mode != S_STEP_COMPLETE &&
        h.mode != S_STEP_FAILED && h.mode != S_TERMINATED)
        return 0;
    if (h.phase_den < 1 || h.phase_num < 0 || h.phase_num >= h.phase_den)
        return 0;
    if (memchr(h.pending_msg, '\0', sizeof h.pending_msg) == NULL)
        return 0;
    const vg_value *v = (const vg_value *)(data + values_offset());
    for (int k = 0; k < vg_vars.n_vars; k++)
        if (vg_vars.vars[k].type == VG_STRING && memchr(v[k].s, '\0', VG_STRING_MAX) == NULL)
            return 0;
    if (h.initialized && vg_model.ctx_ok) {
        if (!vg_model.ctx_ok(data + ctx_offset()))
            return 0;
        if (h.have_committed && !vg_model.ctx_ok(data + ctx_offset() + ctx_bytes()))
            return 0;
    }
    return 1;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    BEGIN(FMUstate)
    if (null_arg(I, "fmi2GetFMUstate", "FMUstate", FMUstate))
        return fmi2Error;
    unsigned char *copy = *FMUstate;
    if (copy && !block_ok(copy, I->size)) {
        vg_log(I, fmi2Error, "fmi2GetFMUstate: *FMUstate is not a state of this FMU");
        return fmi2Error;
    }
    if (!copy)
        copy = malloc(I->size);
    if (!copy) {
        vg_log(I, fmi2Error, "fmi2GetFMUstate: out of memory");
        return fmi2Error;
    }
    if (I->live && vg_model.store)
        vg_model.store(CTX(I), I->live);
    memcpy(copy, I->data, I->size);
    *FMUstate = copy;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    BEGIN(FMUstate)
    if (null_arg(I, "fmi2SetFMUstate", "FMUstate", FMUstate))
        return fmi2Error;
    if (!block_ok(FMUstate, I->size)) {
        vg_log(I, fmi2Error, "fmi2SetFMUstate: FMUstate is not a state of this FMU");
        return fmi2Error;
    }
    const vg_header *saved = (const vg_header *)FMUstate;
    const unsigned char *saved_ctx = (const unsigned char *)FMUstate + ctx_offset();
    if (vg_model.open && saved->initialized) {
        /* the core outside the block follows, built from the state's parameters
         * (as at initialization) unless the current core has the same ones */
        int keep = I->live && HEADER(I)->initialized && vg_model.same_core &&
                   vg_model.same_core(CTX(I), saved_ctx);
        I->msg[0] = '\0';
        void *live = keep ? I->live : vg_model.open(saved_ctx, I->msg, sizeof I->msg);
        if (!live || !vg_model.load(saved_ctx, live, I->msg, sizeof I->msg)) {
            if (live && live != I->live)
                vg_model.close(live);
            vg_log(I, fmi2Error, "fmi2SetFMUstate: the state cannot be restored: %s", I->msg);
            return fmi2Error;
        }
        if (live != I->live)
            close_live(I);
        I->live = live;
    } else if (vg_model.open)
        retire_live(I);
    memcpy(I->data, FMUstate, I->size);
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    BEGIN(FMUstate)
    if (!FMUstate)
        return fmi2OK;
    free(*FMUstate);
    *FMUstate = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    BEGIN(FMUstate)
    if (null_arg(I, "fmi2SerializedFMUstateSize", "FMUstate", FMUstate) ||
        null_arg(I, "fmi2SerializedFMUstateSize", "size", size))
        return fmi2Error;
    *size = sizeof(vg_state_header) + I->size;
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                                 size_t size)
{
    BEGIN(FMUstate)
    if (null_arg(I, "fmi2SerializeFMUstate", "FMUstate", FMUstate) ||
        null_arg(I, "fmi2SerializeFMUstate", "serializedState", serializedState))
        return fmi2Error;
    size_t need = sizeof(vg_state_header) + I->size;
    if (size < need) {
        vg_log(I, fmi2Error, "fmi2SerializeFMUstate: size must be >= %zu (fmi2SerializedFMUstateSize); got %zu",
               need, size);
        return fmi2Error;
    }
    if (!block_ok(FMUstate, I->size)) {
        vg_log(I, fmi2Error, "fmi2SerializeFMUstate: FMUstate is not a state of this FMU");
        return fmi2Error;
    }
    vg_state_header sh;
    memset(&sh, 0, sizeof sh);
    memcpy(sh.magic, VG_STATE_MAGIC, 8);
    sh.version = VG_STATE_VERSION;
    sh.guid_len = (uint32_t)strlen(vg_vars.guid);
    strncpy(sh.guid, vg_vars.guid, sizeof sh.guid - 1);
    sh.length = I->size;
    sh.checksum = fnv1a(FMUstate, I->size);
    memcpy(serializedState, &sh, sizeof sh);
    memcpy(serializedState + sizeof sh, FMUstate, I->size);
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    BEGIN(FMUstate)
    if (null_arg(I, "fmi2DeSerializeFMUstate", "serializedState", serializedState) ||
        null_arg(I, "fmi2DeSerializeFMUstate", "FMUstate", FMUstate))
        return fmi2Error;
    vg_state_header sh;
    const char *why = NULL;
    if (size < sizeof sh)
        why = "shorter than the state header";
    else {
        memcpy(&sh, serializedState, sizeof sh);
        const unsigned char *payload = (const unsigned char *)serializedState + sizeof sh;
        if (memcmp(sh.magic, VG_STATE_MAGIC, 8) != 0)
            why = "not a vargain FMU state (bad magic)";
        else if (sh.version != VG_STATE_VERSION)
            why = "a state of another format version";
        else if (sh.guid_len != strlen(vg_vars.guid) ||
                 strncmp(sh.guid, vg_vars.guid, sizeof sh.guid) != 0)
            why = "a state of another FMU (GUID differs)";
        else if (sh.length != I->size || size != sizeof sh + I->size)
            why = "of the wrong length";
        else if (fnv1a(payload, I->size) != sh.checksum)
            why = "corrupt (checksum differs)";
        else if (!block_ok(payload, I->size))
            why = "inconsistent (fields out of range)";
    }
    if (why) {
        vg_log(I, fmi2Error, "fmi2DeSerializeFMUstate: the %zu bytes are %s; expected %zu bytes "
               "serialized by this FMU (%s, GUID %s)",
               size, why, sizeof sh + I->size, vg_vars.model_identifier, vg_vars.guid);
        return fmi2Error;
    }
    unsigned char *copy = *FMUstate ? *FMUstate : malloc(I->size);
    if (!copy) {
        vg_log(I, fmi2Error, "fmi2DeSerializeFMUstate: out of memory");
        return fmi2Error;
    }
    memcpy(copy, (const unsigned char *)serializedState + sizeof sh, I->size);
    *FMUstate = copy;
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown, const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    (void)vUnknown_ref;
    (void)nUnknown;
    (void)vKnown_ref;
    (void)nKnown;
    (void)dvKnown;
    (void)dvUnknown;
    BEGIN(DirectionalDerivative)
    vg_log(I, fmi2Error, "fmi2GetDirectionalDerivative: not provided (providesDirectionalDerivative = false)");
    return fmi2Error;
}

/* ------------------------------------------------------------------ co-simulation */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    BEGIN(InputDerivatives)
    vg_log(I, fmi2Error, "fmi2SetRealInputDerivatives: not supported (canInterpolateInputs = false)");
    return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    BEGIN(OutputDerivatives)
    vg_log(I, fmi2Error, "fmi2GetRealOutputDerivatives: not supported (maxOutputDerivativeOrder = 0)");
    return fmi2Error;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    BEGIN(DoStep)
    vg_header *h = HEADER(I);
    const double t = currentCommunicationPoint, step = communicationStepSize;
    I->step = step;
    if (!isfinite(t))
        return step_error(I, t, "currentCommunicationPoint must be finite; got %g", t);
    if (!(isfinite(step) && step > 0.0))
        return step_error(I, t, "communication step size must be finite and > 0; got %g", step);
    fmi2Status status;
    if (vg_model.sampled) {
        h->time = t;
        status = sampled_step(I, t, step);
    } else {
        h->time = t + step;
        I->msg[0] = '\0';
        vg_result r = vg_model.evaluate(CTX(I), I->live, VALUES(I), h->time, step, I->msg, sizeof I->msg);
        status = r == VG_OK ? fmi2OK : step_failed(I, r, t);
    }
    if (status == fmi2OK)
        h->last_successful_time = t + step;
    return status;
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    vg_instance *I = (vg_instance *)c;
    if (!I)
        return fmi2Error;
    vg_log(I, fmi2Error, "fmi2CancelStep: illegal call sequence (fmi2DoStep never returns fmi2Pending)");
    return fmi2Error;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    BEGIN(Status)
    if (null_arg(I, "fmi2GetStatus", "value", value))
        return fmi2Error;
    if (s == fmi2DoStepStatus) {
        *value = fmi2OK;
        return fmi2OK;
    }
    vg_log(I, fmi2Error, "fmi2GetStatus: status kind %d is not provided", (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    BEGIN(Status)
    if (null_arg(I, "fmi2GetRealStatus", "value", value))
        return fmi2Error;
    if (s == fmi2LastSuccessfulTime) {
        *value = HEADER(I)->last_successful_time;
        return fmi2OK;
    }
    vg_log(I, fmi2Error, "fmi2GetRealStatus: status kind %d is not provided", (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    (void)s;
    BEGIN(Status)
    if (null_arg(I, "fmi2GetIntegerStatus", "value", value))
        return fmi2Error;
    vg_log(I, fmi2Error, "fmi2GetIntegerStatus: no integer status is provided");
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    BEGIN(Status)
    if (null_arg(I, "fmi2GetBooleanStatus", "value", value))
        return fmi2Error;
    if (s == fmi2Terminated) {
        *value = HEADER(I)->mode == S_STEP_FAILED ? fmi2True : fmi2False;
        return fmi2OK;
    }
    vg_log(I, fmi2Error, "fmi2GetBooleanStatus: status kind %d is not provided", (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    (void)s;
    BEGIN(Status)
    if (null_arg(I, "fmi2GetStringStatus", "value", value))
        return fmi2Error;
    vg_log(I, fmi2Error, "fmi2GetStringStatus: no string status is provided");
    return fmi2Discard;
}
