/*
 * Compiled core of the SINH paper's Cartesian circle as joint references
 * (circle_core.h).  Each function names its Python twin in
 * reference_fmu/references.py.  The 2x2 systems J x = y are solved in closed
 * form (the Python uses numpy.linalg.solve), and the approach's quintic
 * coefficients come from the closed-form solution of the same end
 * conditions (the Python solves the 6x6 system): equal to rounding.
 */
#include <math.h>

#include "circle_core.h"

#define VG_API __attribute__((visibility("default")))
#define PI 3.141592653589793

VG_API int circle_core_abi(void) { return CIRCLE_CORE_ABI; }

/* planar_ik: (q2, q3) of the tip (x, z); returns 1 if out of reach. */
static int planar_ik(double x, double z, double l1, double l2, int elbow_down, double *q2, double *q3)
{
    const double rho2 = x * x + z * z;
    const double cos3 = (rho2 - l1 * l1 - l2 * l2) / (2.0 * l1 * l2);
    if (!(-1.0 <= cos3 && cos3 <= 1.0))
        return 1;
    double b = acos(cos3);
    if (!elbow_down)
        b = -b;
    const double phi = atan2(x, -z); /* direction of the tip from the downward vertical */
    *q2 = phi - atan2(l2 * sin(b), l1 + l2 * cos(b));
    *q3 = b;
    return 0;
}

/* x = J^{-1} y for a 2x2 J (row-major) */
static void solve2(const double J[4], const double y[2], double x[2])
{
    const double det = J[0] * J[3] - J[1] * J[2];
    x[0] = (y[0] * J[3] - J[1] * y[1]) / det;
    x[1] = (J[0] * y[1] - J[2] * y[0]) / det;
}

/* CartesianCircle._circle at circle time s. */
static int circle_point(const circle_ctx *c, double s, double *q, double *dq, double *ddq)
{
    const double w = c->omega;
    const double th = c->phase + w * s;
    const double co = cos(th), sn = sin(th);
    const double pos[2] = {c->center[0] + c->radius * co, c->center[1] + c->radius * sn};
    const double rw = c->radius * w, rww = -c->radius * w * w;
    const double vel[2] = {rw * -sn, rw * co};
    const double acc[2] = {rww * co, rww * sn};
    double q2, q3;
    if (planar_ik(pos[0], pos[1], c->l1, c->l2, c->elbow_down, &q2, &q3))
        return 1;
    const double l1 = c->l1, l2 = c->l2;
    const double c2 = cos(q2), s2 = sin(q2), c23 = cos(q2 + q3), s23 = sin(q2 + q3);
    const double J[4] = {l1 * c2 + l2 * c23, l2 * c23, l1 * s2 + l2 * s23, l2 * s23}; /* planar_jacobian */
    double v[2], a[2];
    solve2(J, vel, v);
    const double w23 = v[0] + v[1]; /* _jacobian_dot */
    const double Jd[4] = {-l1 * s2 * v[0] - l2 * s23 * w23, -l2 * s23 * w23,
                          l1 * c2 * v[0] + l2 * c23 * w23, l2 * c23 * w23};
    const double rhs[2] = {acc[0] - (Jd[0] * v[0] + Jd[1] * v[1]), acc[1] - (Jd[2] * v[0] + Jd[3] * v[1])};
    solve2(J, rhs, a);
    q[0] = c->base;
    q[1] = q2;
    q[2] = q3;
    dq[0] = 0.0;
    dq[1] = v[0];
    dq[2] = v[1];
    ddq[0] = 0.0;
    ddq[1] = a[0];
    ddq[2] = a[1];
    return 0;
}

VG_API void circle_init(circle_ctx *c)
{
    c->omega = (2.0 * PI / c->period) * (c->ccw ? 1.0 : -1.0);
    c->has_approach = c->approach_time > 0;
    if (!c->has_approach)
        return;
    /* _quintic_coefficients: from (q_start, 0, 0) to the circle's state at s = 0 */
    double q1[3], v1[3], a1[3];
    const double T = c->approach_time;
    circle_point(c, 0.0, q1, v1, a1);
    for (int j = 0; j < 3; j++) {
        const double q0 = c->q_start[j], v0 = 0.0, a0 = 0.0;
        const double h = q1[j] - q0;
        c->coeffs[0][j] = q0;
        c->coeffs[1][j] = v0;
        c->coeffs[2][j] = a0 / 2.0;
        c->coeffs[3][j] = (20.0 * h - (8.0 * v1[j] + 12.0 * v0) * T - (3.0 * a0 - a1[j]) * T * T) /
                          (2.0 * T * T * T);
        c->coeffs[4][j] = (-30.0 * h + (14.0 * v1[j] + 16.0 * v0) * T + (3.0 * a0 - 2.0 * a1[j]) * T * T) /
                          (2.0 * T * T * T * T);
        c->coeffs[5][j] = (12.0 * h - 6.0 * (v1[j] + v0) * T + (a1[j] - a0) * T * T) /
                          (2.0 * T * T * T * T * T);
    }
}

VG_API int circle_evaluate(const circle_ctx *c, double t, double *qd, double *dqd, double *ddqd)
{
    const double T = c->approach_time;
    if (c->has_approach && t < T) { /* _quintic_eval */
        const double s = t > 0.0 ? t : 0.0;
        for (int j = 0; j < 3; j++) {
            double q = 0.0, dq = 0.0, ddq = 0.0, p = 1.0;
            for (int k = 0; k < 6; k++, p *= s) {
                q += c->coeffs[k][j] * p;
                if (k + 1 < 6)
                    dq += (k + 1) * c->coeffs[k + 1][j] * p;
                if (k + 2 < 6)
                    ddq += (k + 2) * (k + 1) * c->coeffs[k + 2][j] * p;
            }
            qd[j] = q;
            dqd[j] = dq;
            ddqd[j] = ddq;
        }
        return 0;
    }
    return circle_point(c, t - T, qd, dqd, ddqd);
}
