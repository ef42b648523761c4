/*
 * Parameter and input checks of the standalone FMUs' models (vg_model.h).
 * The messages read like the Python records' (vargain/validation.py):
 * "kp[2] must be >= 0; got kp[2]=-1".
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "vg_model.h"

/* %g as Python's format(v, "g") (nan without a sign). */
static const char *fmt_g(char *buf, size_t len, double v)
{
    if (isnan(v))
        snprintf(buf, len, "nan");
    else
        snprintf(buf, len, "%g", v);
    return buf;
}

int vg_check_finite(char *msg, size_t len, const char *name, double v)
{
    char b[64];
    if (isfinite(v))
        return 1;
    snprintf(msg, len, "%s must be finite; got %s=%s", name, name, fmt_g(b, sizeof b, v));
    return 0;
}

int vg_check_positive(char *msg, size_t len, const char *name, double v, int strict)
{
    char b[64];
    if (!vg_check_finite(msg, len, name, v))
        return 0;
    if (strict && !(v > 0)) {
        snprintf(msg, len, "%s must be > 0; got %s=%s", name, name, fmt_g(b, sizeof b, v));
        return 0;
    }
    if (!strict && !(v >= 0)) {
        snprintf(msg, len, "%s must be >= 0; got %s=%s", name, name, fmt_g(b, sizeof b, v));
        return 0;
    }
    return 1;
}

int vg_check_range(char *msg, size_t len, const char *name, double v, double lo, double hi)
{
    char b[64], l[64], h[64];
    if (!vg_check_finite(msg, len, name, v))
        return 0;
    if (v >= lo && v <= hi)
        return 1;
    snprintf(msg, len, "%s must be in [%s, %s]; got %s=%s", name, fmt_g(l, sizeof l, lo),
             fmt_g(h, sizeof h, hi), name, fmt_g(b, sizeof b, v));
    return 0;
}

int vg_check_less(char *msg, size_t len, const char *a, double va, const char *b, double vb)
{
    char x[64], y[64];
    if (va < vb)
        return 1;
    snprintf(msg, len, "%s must be < %s; got %s=%s, %s=%s", a, b, a, fmt_g(x, sizeof x, va), b,
             fmt_g(y, sizeof y, vb));
    return 0;
}

int vg_check_choice(char *msg, size_t len, const char *name, const char *v, const char *const *allowed,
                    int n_allowed, int *index)
{
    char list[512] = "";
    for (int k = 0; k < n_allowed; k++)
        if (strcmp(v, allowed[k]) == 0) {
            *index = k;
            return 1;
        }
    for (int k = 0; k < n_allowed; k++) {
        size_t used = strlen(list);
        snprintf(list + used, sizeof list - used, "%s'%s'", k ? ", " : "", allowed[k]);
    }
    snprintf(msg, len, "%s must be one of %s; got %s='%s'", name, list, name, v);
    return 0;
}

int vg_check_vector(char *msg, size_t len, const char *name, const vg_value *values, int vr, int n,
                    int sign)
{
    char jname[96];
    for (int i = 0; i < n; i++) {
        snprintf(jname, sizeof jname, "%s[%d]", name, i + 1);
        double v = values[vr + i].r;
        int ok = sign == 0   ? vg_check_finite(msg, len, jname, v)
                 : sign == 1 ? vg_check_positive(msg, len, jname, v, 0)
                             : vg_check_positive(msg, len, jname, v, 1);
        if (!ok)
            return 0;
    }
    return 1;
}

int vg_check_inputs(char *msg, size_t len, const char *name, const double *x, int n)
{
    char b[64];
    for (int i = 0; i < n; i++)
        if (!isfinite(x[i])) {
            snprintf(msg, len, "%s must be finite; got %s[%d]=%s (joint %d)", name, name, i + 1,
                     fmt_g(b, sizeof b, x[i]), i + 1);
            return 0;
        }
    return 1;
}
