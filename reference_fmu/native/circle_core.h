/*
 * Compiled core of the SINH paper's Cartesian circle task (section 7) as
 * joint references of rotradi3: reference_fmu/references.py, CartesianCircle
 * with planar_ik, planar_jacobian and the optional quintic approach.  The
 * Python there is the readable reference and the test oracle.
 */
#ifndef VG_CIRCLE_CORE_H
#define VG_CIRCLE_CORE_H

#define CIRCLE_CORE_ABI 1

typedef struct {
    double radius, center[2], period, phase, base, l1, l2, approach_time;
    double q_start[3];
    int ccw;        /* direction: 1 "ccw", 0 "cw" */
    int elbow_down; /* elbow: 1 "down" (q3 >= 0), 0 "up" */
    /* derived by circle_init */
    double omega;         /* (2 pi / period) (+1 ccw, -1 cw), rad/s */
    int has_approach;
    double coeffs[6][3];  /* q_j(t) = sum_k coeffs[k][j] t^k on [0, approach_time) */
} circle_ctx;

/* Derive omega and the approach polynomial from the parameters. */
void circle_init(circle_ctx *ctx);

/* qd, dqd, ddqd (3 each: base, shoulder, elbow) at time t.  Returns 0, or 1
 * if the circle point is out of reach (not for parameters CircleParams accepts). */
int circle_evaluate(const circle_ctx *ctx, double t, double *qd, double *dqd, double *ddqd);

#endif
