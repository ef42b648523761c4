/*
 * Compiled cores of the PD, PID (eq. 34), Tanh (eq. 35), PDv (eq. 4) and SINHv
 * (eq. 7) laws with the gains of eqs. (30)-(33), and of the gravity term g(q).
 * Y. Limon-Diaz et al., SINH paper (2016), and F. Salas et al., SOF-PD paper
 * (2013, Table 6 PD).  See laws_core.h; the Python in controller_fmu/laws/ is
 * the readable reference and the test oracle.  Each expression follows the
 * Python's order of operations; compiled with -ffp-contract=off and without
 * -ffast-math.
 */
#include <math.h>
#include <stddef.h>

#include "laws_core.h"

/* cores are compiled with -fvisibility=hidden: only these are exported */
#define VG_API __attribute__((visibility("default")))

VG_API int laws_core_abi(void) { return LAWS_CORE_ABI; }

/* sizeof(vg_law_ctx): a binding checks its copy of the layout against it. */
VG_API size_t vg_law_ctx_size(void) { return sizeof(vg_law_ctx); }

/* r = a b (3x3, row-major) */
static void mat_mul(const double *a, const double *b, double *r)
{
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            r[3 * i + j] = a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j] + a[3 * i + 2] * b[6 + j];
}

/* r = a x */
static void mat_vec(const double *a, const double *x, double *r)
{
    for (int i = 0; i < 3; i++)
        r[i] = a[3 * i] * x[0] + a[3 * i + 1] * x[1] + a[3 * i + 2] * x[2];
}

/* Rotation by angle q about the unit axis u (Rodrigues, as pinocchio's revolute joints). */
static void axis_rotation(const double *u, double q, double *r)
{
    const double c = cos(q), s = sin(q), t = 1.0 - c;
    const double x = u[0], y = u[1], z = u[2];
    r[0] = c + t * x * x;
    r[1] = t * x * y - s * z;
    r[2] = t * x * z + s * y;
    r[3] = t * x * y + s * z;
    r[4] = c + t * y * y;
    r[5] = t * y * z - s * x;
    r[6] = t * x * z - s * y;
    r[7] = t * y * z + s * x;
    r[8] = c + t * z * z;
}

/*
 * g(q) = dU/dq with U = -sum_j m_j g . c_j (pinocchio's computeGeneralizedGravity):
 *   g_i = -sum_{j in subtree(i)} g . (z_i x (m_j c_j - m_j p_i))
 * with z_i, p_i the world axis and origin of joint i and c_j the world centre
 * of mass of body j.
 */
VG_API void vg_gravity_eval(const vg_gravity_model *m, const double *q, double *g)
{
    double orot[VG_LAW_MAXN][9], opos[VG_LAW_MAXN][3], oz[VG_LAW_MAXN][3], omc[VG_LAW_MAXN][3];
    static const double eye[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
    const int n = m->n;
    for (int j = 0; j < n; j++) {
        const double *prot = m->parent[j] < 0 ? eye : orot[m->parent[j]];
        double ppos[3] = {0.0, 0.0, 0.0};
        if (m->parent[j] >= 0) {
            ppos[0] = opos[m->parent[j]][0];
            ppos[1] = opos[m->parent[j]][1];
            ppos[2] = opos[m->parent[j]][2];
        }
        double place[9], rq[9], off[3];
        mat_mul(prot, m->rot[j], place);
        mat_vec(prot, m->pos[j], off);
        for (int k = 0; k < 3; k++)
            opos[j][k] = ppos[k] + off[k];
        axis_rotation(m->axis[j], q[j], rq);
        mat_mul(place, rq, orot[j]);
        mat_vec(place, m->axis[j], oz[j]);
        double mc[3];
        mat_vec(orot[j], m->mc[j], mc);
        for (int k = 0; k < 3; k++)
            omc[j][k] = m->mass[j] * opos[j][k] + mc[k];
    }
    const double *gv = m->gravity;
    for (int i = 0; i < n; i++) {
        double sum = 0.0;
        for (int j = 0; j < n; j++) {
            int a = j;
            while (a >= 0 && a != i)
                a = m->parent[a];
            if (a != i)
                continue; /* j is not in the subtree of i */
            const double r[3] = {omc[j][0] - m->mass[j] * opos[i][0],
                                 omc[j][1] - m->mass[j] * opos[i][1],
                                 omc[j][2] - m->mass[j] * opos[i][2]};
            const double *z = oz[i];
            const double zx[3] = {z[1] * r[2] - z[2] * r[1], z[2] * r[0] - z[0] * r[2],
                                  z[0] * r[1] - z[1] * r[0]};
            sum += gv[0] * zx[0] + gv[1] * zx[1] + gv[2] * zx[2];
        }
        g[i] = -sum;
    }
}

VG_API void vg_gravity_add_point_mass(vg_gravity_model *m, int joint, const double tip[3], double mass)
{
    m->mass[joint] += mass;
    for (int k = 0; k < 3; k++)
        m->mc[joint][k] += mass * tip[k];
}

VG_API void vg_law_reset(vg_law_ctx *ctx)
{
    ctx->have_prev = 0;
    for (int i = 0; i < VG_LAW_MAXN; i++) {
        ctx->q_prev[i] = 0.0;
        ctx->z[i] = 0.0;
    }
}

VG_API int vg_law_step(vg_law_ctx *ctx, const double *in, double *out)
{
    const int n = ctx->n;
    const double *q = in, *dq = in + n, *qd = in + 2 * n, *dqd = in + 3 * n;
    double *tau = out, *kp = out + n, *kv = out + 2 * n;
    double v[VG_LAW_MAXN], g[VG_LAW_MAXN];
    for (int i = 0; i < 4 * n; i++)
        if (!isfinite(in[i]))
            return 1;
    /* velocity source (ControlLaw's VelocityEstimator) */
    for (int i = 0; i < n; i++) {
        if (ctx->measured)
            v[i] = dq[i];
        else if (!ctx->have_prev)
            v[i] = 0.0;
        else
            v[i] = (q[i] - ctx->q_prev[i]) / ctx->h;
        ctx->q_prev[i] = q[i];
    }
    ctx->have_prev = 1;
    if (ctx->gravity_on) {
        vg_gravity_eval(&ctx->gravity, q, g);
        for (int i = 0; i < n; i++)
            g[i] = ctx->gravity_scale * g[i];
    } else
        for (int i = 0; i < n; i++)
            g[i] = 0.0;
    for (int i = 0; i < n; i++) {
        const double e = qd[i] - q[i];
        double t;
        switch (ctx->law) {
        case VG_LAW_PD: /* SOF-PD Table 6 / SINH paper's PD */
            t = ctx->kp[i] * e + ctx->kv[i] * (ctx->track ? (dqd[i] - v[i]) : -v[i]);
            kp[i] = ctx->kp[i];
            kv[i] = ctx->kv[i];
            break;
        case VG_LAW_PID: { /* eq. (34), rectangle rule, clamped integral */
            double z = ctx->z[i] + ctx->h * e;
            if (z < -ctx->z_max[i])
                z = -ctx->z_max[i];
            if (z > ctx->z_max[i])
                z = ctx->z_max[i];
            ctx->z[i] = z;
            t = ctx->kp[i] * e + ctx->ki[i] * z - ctx->kv[i] * v[i];
            kp[i] = ctx->kp[i];
            kv[i] = ctx->kv[i];
            break;
        }
        case VG_LAW_TANH: /* eq. (35) */
            t = ctx->kp[i] * tanh(e) - ctx->kv[i] * tanh(v[i]);
            kp[i] = ctx->kp[i];
            kv[i] = ctx->kv[i];
            break;
        default: { /* PDv eq. (4), SINHv eq. (7) */
            const double k_p = exp(-ctx->a[i] * fabs(e) + ctx->b[i]); /* eq. (30) */
            const double k_v = ctx->c[i] * fabs(v[i]) + ctx->d[i];     /* eq. (33) */
            t = k_p * (ctx->law == VG_LAW_SINHV ? sinh(e) : e) - k_v * v[i];
            kp[i] = k_p;
            kv[i] = k_v;
            break;
        }
        }
        tau[i] = ctx->gravity_on ? t + g[i] : t;
    }
    for (int i = 0; i < 3 * n; i++)
        if (!isfinite(out[i]))
            return 2;
    return 0;
}
