/*
 * Compiled per-sample evaluation of the SOF-PD paper's Table 3 trajectory
 * (reference_fmu/references.py, Table3Trajectory.evaluate_lists; Salas, Llama,
 * Santibanez 2013, section 4.2):
 *
 *   q_di(t) = a_i + b_i [1 - exp(-beta_i t^3)] + c_i [1 - exp(-beta_i t^3)] sin(w_i t)
 *
 * with s = 1 - e, e = exp(-beta t^3), s' = 3 beta t^2 e, s'' = (6 beta t - 9 beta^2 t^4) e:
 *
 *   q_d   = a + (b + c sin wt) s
 *   dq_d  = (b + c sin wt) s' + c w cos(wt) s
 *   ddq_d = (b + c sin wt) s'' + 2 c w cos(wt) s' - c w^2 sin(wt) s
 *
 * The Python is the readable reference and the test oracle.  It evaluates t^3,
 * t^4, exp, sin and cos with numpy, whose vectorised loops (AVX-512 on x86-64)
 * differ from libm's pow/exp by an ulp for some arguments.  To give the same
 * bits this core calls *numpy's own* inner loops (their function pointers are
 * handed over by the binding, table3_native.py, from the running numpy), on
 * the same operands; the rest repeats the Python's float operations in order
 * (compiled with -ffp-contract=off, without -ffast-math).
 *
 * Layout (doubles): cfg = [n, then per joint a, b, c, c w, 2 c w, c w^2,
 * 3 beta, 6 beta, 9 beta^2 (the Python's _coeffs), then -beta[n], w[n]];
 * io = [t, qd[n], dqd[n], ddqd[n]]; work: 6 + 5 n doubles of scratch.
 */

#include <stddef.h>
#include <stdint.h>

/* cores are compiled with -fvisibility=hidden: only these are exported */
#define VG_API __attribute__((visibility("default")))

#define TABLE3_CORE_ABI 2
#define N_COEFFS 9

/* numpy's PyUFuncGenericFunction: one 1-d inner loop of a ufunc. */
typedef void (*ufunc_loop)(char **args, const intptr_t *dimensions, const intptr_t *steps,
                           void *data);

/* The float64 loops of np.power, np.exp, np.sin, np.cos and their data. */
typedef struct {
    ufunc_loop power;
    void *power_data;
    ufunc_loop exp;
    void *exp_data;
    ufunc_loop sin;
    void *sin_data;
    ufunc_loop cos;
    void *cos_data;
} table3_math;

/* What table3_evaluate works on (one pointer: the cheapest ctypes call). */
typedef struct {
    const double *cfg;
    const table3_math *math;
    double *work;
    double *io;
} table3_ctx;

/* Version of the layout above; the binding refuses a library of another one. */
VG_API int table3_core_abi(void) { return TABLE3_CORE_ABI; }

/* y[0..n) = f(x[0..n)) through a unary float64 loop (contiguous, as numpy calls it). */
static void unary(ufunc_loop f, void *data, double *x, double *y, intptr_t n)
{
    char *args[2] = {(char *)x, (char *)y};
    const intptr_t steps[2] = {sizeof(double), sizeof(double)};
    f(args, &n, steps, data);
}

/* One sample of Table3Trajectory.evaluate_lists at io[0]; returns 0. */
VG_API int table3_evaluate(const table3_ctx *ctx)
{
    const double *cfg = ctx->cfg;
    const table3_math *m = ctx->math;
    double *work = ctx->work, *io = ctx->io;
    const intptr_t n = (intptr_t)cfg[0];
    const double *coeffs = cfg + 1;
    const double *neg_beta = coeffs + N_COEFFS * n;
    const double *w = neg_beta + n;
    const double t = io[0];
    double *tt = work, *pw = work + 2, *t34 = work + 4;
    double *x = work + 6, *e = x + n, *wt = e + n, *sn = wt + n, *cs = sn + n;

    /* t3, t4 = np.power(t, [3.0, 4.0]) */
    tt[0] = t;
    tt[1] = t;
    pw[0] = 3.0;
    pw[1] = 4.0;
    {
        char *args[3] = {(char *)tt, (char *)pw, (char *)t34};
        const intptr_t two = 2;
        const intptr_t steps[3] = {sizeof(double), sizeof(double), sizeof(double)};
        m->power(args, &two, steps, m->power_data);
    }
    const double t3 = t34[0], t4 = t34[1];
    const double t2 = t * t; /* numpy's tt**2 is the square t * t */
    for (intptr_t i = 0; i < n; i++) {
        x[i] = neg_beta[i] * t3;
        wt[i] = w[i] * t;
    }
    unary(m->exp, m->exp_data, x, e, n); /* e = exp(-beta t^3) */
    unary(m->sin, m->sin_data, wt, sn, n);
    unary(m->cos, m->cos_data, wt, cs, n);

    double *qd = io + 1, *dqd = qd + n, *ddqd = dqd + n;
    for (intptr_t i = 0; i < n; i++) {
        const double *k = coeffs + N_COEFFS * i;
        const double a = k[0], b = k[1], c = k[2], cw = k[3], cw2x2 = k[4], cw2 = k[5];
        const double beta3 = k[6], beta6 = k[7], beta2x9 = k[8];
        const double ei = e[i], sni = sn[i], csi = cs[i];
        double s = 1.0 - ei;
        double ds = beta3 * t2 * ei;                /* 3 beta t^2 e */
        double dds = (beta6 * t - beta2x9 * t4) * ei; /* (6 beta t - 9 beta^2 t^4) e */
        double amp = b + c * sni;
        qd[i] = a + amp * s;
        dqd[i] = amp * ds + cw * csi * s;
        ddqd[i] = amp * dds + cw2x2 * csi * ds - cw2 * sni * s;
    }
    return 0;
}
