/*
 * Compiled core of the SOF-PD paper's Table 3 trajectory (Salas, Llama,
 * Santibanez 2013, section 4.2): reference_fmu/references.py,
 * Table3Trajectory.evaluate_lists, the readable reference and the test oracle.
 *
 * Layout (doubles): cfg = [n, then per joint a, b, c, c w, 2 c w, c w^2,
 * 3 beta, 6 beta, 9 beta^2 (the Python's _coeffs), then -beta[n], w[n]];
 * io = [t, qd[n], dqd[n], ddqd[n]].
 */
#ifndef VG_TABLE3_CORE_H
#define VG_TABLE3_CORE_H

#define TABLE3_CORE_ABI 3
#define TABLE3_N_COEFFS 9

/* What table3_evaluate works on (one pointer: the cheapest ctypes call). */
typedef struct {
    const double *cfg;
    double *io;
} table3_ctx;

/* Version of the layout above; a binding refuses a library of another one. */
int table3_core_abi(void);

/* qd, dqd, ddqd at t = io[0] into io[1..1+3n); returns 0. */
int table3_evaluate(const table3_ctx *ctx);

#endif
