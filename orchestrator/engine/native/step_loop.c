/* The master's communication loop, compiled (orchestrator.engine.master, System.run).
 *
 * The same FMI calls as the Python loop, from the same prebuilt call plan, in the
 * same order: at every communication point t_k = start + h k, the getReal/setReal
 * sweep (every output where the point is recorded, the connected ones otherwise;
 * each setReal after its memmoves of the connected outputs), the divergence check
 * of every signal (max |x| <= limit, a NaN fails: the master's definition), the
 * recorded row, then each component's fmi2DoStep(t_k, h).  Used only where no FMU
 * needs the GIL (no pythonfmu FMU): the host calls this with the GIL released.
 */
#include <math.h>
#include <stddef.h>
#include <string.h>

#define VG_EXPORT __attribute__((visibility("default")))

typedef int (*vg_values_fn)(void* c, const unsigned int* vr, size_t n, double* values);
typedef int (*vg_step_fn)(void* c, double t, double h, int no_set_prior);

typedef struct {
    void* dst;
    const void* src;
    size_t n;
} vg_move;

typedef struct {
    void* fn;           /* fmi2GetReal / fmi2SetReal, or fmi2DoStep */
    void* component;
    const unsigned int* vr;
    size_t n;
    double* values;
    const vg_move* moves;
    size_t n_moves;
} vg_op;

typedef struct {
    const vg_op* ops;
    size_t n;
} vg_ops;

/* Where a run stopped: what the Python loop raises there. */
typedef struct {
    long long k;     /* the communication point */
    int which;       /* 0: recorded sweep, 1: unrecorded sweep, 2: doStep */
    long long op;    /* index in that list */
    int status;      /* the fmi2Status (> fmi2Warning) */
} vg_stop;

enum { VG_CHUNK_DONE = 0, VG_CALL_FAILED = 1, VG_SIGNAL = 2, VG_FINISHED = 3, VG_NO_ROW = 4 };

static int sweep(const vg_ops* ops, int which, long long k, vg_stop* stop) {
    for (size_t i = 0; i < ops->n; ++i) {
        const vg_op* op = &ops->ops[i];
        for (size_t m = 0; m < op->n_moves; ++m)
            memmove(op->moves[m].dst, op->moves[m].src, op->moves[m].n);
        int st = ((vg_values_fn)op->fn)(op->component, op->vr, op->n, op->values);
        if (st > 1) {
            stop->k = k, stop->which = which, stop->op = (long long)i, stop->status = st;
            return 1;
        }
    }
    return 0;
}

/* Points k0 .. k1 - 1 (and the last point n_steps, which ends the run).  ``*j`` is the
 * next row of ``values`` (n_sig doubles per row, ``rows`` rows: a point to record
 * beyond them stops the chunk with VG_NO_ROW, nothing written). */
VG_EXPORT int vg_run_chunk(const vg_ops* rec, const vg_ops* skip, const vg_ops* steps,
                           double start, double h, long long k0, long long k1,
                           long long n_steps, long long every, const double* out, size_t n_sig,
                           double limit, double* values, long long rows, long long* j,
                           vg_stop* stop) {
    const double limit_sq = limit * limit;
    for (long long k = k0; k < k1 && k <= n_steps; ++k) {
        const double t = start + h * (double)k;
        const int recording = k % every == 0 || k == n_steps;
        if (sweep(recording ? rec : skip, recording ? 0 : 1, k, stop)) return VG_CALL_FAILED;
        double sum = 0.0;
        for (size_t i = 0; i < n_sig; ++i) sum += out[i] * out[i];
        if (!(sum <= limit_sq)) { /* sufficient; otherwise (or NaN) the definition decides */
            for (size_t i = 0; i < n_sig; ++i) {
                if (!(fabs(out[i]) <= limit)) {
                    stop->k = k;
                    return VG_SIGNAL;
                }
            }
        }
        if (recording) {
            if (*j < 0 || *j >= rows) {
                stop->k = k;
                return VG_NO_ROW;
            }
            memcpy(values + (size_t)(*j) * n_sig, out, n_sig * sizeof(double));
            *j += 1;
        }
        if (k == n_steps) return VG_FINISHED;
        for (size_t i = 0; i < steps->n; ++i) {
            const vg_op* op = &steps->ops[i];
            int st = ((vg_step_fn)op->fn)(op->component, t, h, 1);
            if (st > 1) {
                stop->k = k, stop->which = 2, stop->op = (long long)i, stop->status = st;
                return VG_CALL_FAILED;
            }
        }
    }
    return VG_CHUNK_DONE;
}
