/*
 * Compiled cores of the constant- and variable-gain laws and of the gravity
 * term g(q) (controller_fmu/laws/: pd.py, pid.py, tanh.py, variable_gain.py,
 * gravity.py).  The Python there is the readable reference and the test oracle.
 *
 * A law is a context of plain data (constants and state, no pointers) and one
 * step function.  The standalone controller FMUs (vargain/fmi2/) map their
 * variables onto it; a ctypes binding can hold the same struct.
 */
#ifndef VG_LAWS_CORE_H
#define VG_LAWS_CORE_H

#define VG_LAW_MAXN 6

#define LAWS_CORE_ABI 1

/* g(q) of a serial chain of revolute joints (what pinocchio's
 * computeGeneralizedGravity evaluates for the project's robots). */
typedef struct {
    int n;
    int parent[VG_LAW_MAXN];      /* parent joint (0-based), -1: the base */
    double rot[VG_LAW_MAXN][9];   /* joint placement in the parent's frame: rotation, row-major */
    double pos[VG_LAW_MAXN][3];   /*   and translation, m */
    double axis[VG_LAW_MAXN][3];  /* unit joint axis in the joint frame */
    double mass[VG_LAW_MAXN];     /* body mass, kg (payload included) */
    double mc[VG_LAW_MAXN][3];    /* mass times centre of mass in the joint frame, kg m */
    double gravity[3];            /* gravity vector in the world frame, m/s^2 */
} vg_gravity_model;

/* g(q) (N m) into g[0..n). */
void vg_gravity_eval(const vg_gravity_model *m, const double *q, double *g);

/* Add a point mass (kg) at `tip` (m, in the frame of joint `joint`) to that
 * joint's body (robot_models.model.load_robot's payload). */
void vg_gravity_add_point_mass(vg_gravity_model *m, int joint, const double tip[3], double mass);

enum { VG_LAW_PD = 0, VG_LAW_PID, VG_LAW_TANH, VG_LAW_PDV, VG_LAW_SINHV };

typedef struct {
    int law;      /* VG_LAW_* */
    int n;
    int measured; /* velocity_source: 1 measured dq, 0 backward difference */
    int track;    /* PD damping: 1 "error" K_v (dq_d - dq), 0 "velocity" -K_v dq */
    int gravity_on;
    int have_prev; /* q(t - T) exists */
    double h;      /* sample period T, s */
    double gravity_scale;
    double q_prev[VG_LAW_MAXN];
    double kp[VG_LAW_MAXN], kv[VG_LAW_MAXN], ki[VG_LAW_MAXN]; /* constant gains */
    double z[VG_LAW_MAXN], z_max[VG_LAW_MAXN];               /* PID integral and its clamp */
    double a[VG_LAW_MAXN], b[VG_LAW_MAXN];                   /* eq. (30) */
    double c[VG_LAW_MAXN], d[VG_LAW_MAXN];                   /* eq. (33), c times the speed unit */
    vg_gravity_model gravity;
} vg_law_ctx;

/* Initial state (ControlLaw.reset): no previous position, z = 0. */
void vg_law_reset(vg_law_ctx *ctx);

/* One ControlLaw.step on in = [q, dq, qd, dqd] (4n) into out = [tau, kp, kv] (3n).
 * Returns 0; 1 (state untouched) if an input is not finite; 2 if g(q) or an
 * output is not finite. */
int vg_law_step(vg_law_ctx *ctx, const double *in, double *out);

#endif
