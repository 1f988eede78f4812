/* plant.body.Body.step() for n members: the scalar code's expressions, in its operation order (see vk_kernels.h). */
#include <math.h>
#include <string.h>

#include "vk_kernels.h"

/* sin and cos of the last heading asked for: a value with the same bits has the same sine and cosine, so a heading
   that does not change over a tick (no yaw rate) costs its trig once. */
typedef struct {
    uint64_t bits;
    double s, c;
    bool valid;
} vk_trig;

static inline void heading(vk_trig *t, double a, double *s, double *c) {
    uint64_t bits;
    memcpy(&bits, &a, sizeof bits);
    if (!t->valid || bits != t->bits) {
        t->s = sin(a);
        t->c = cos(a);
        t->bits = bits;
        t->valid = true;
    }
    *s = t->s;
    *c = t->c;
}

void vk_sincos_as_kernel(int64_t n, const double *x, double *s, double *c) {
    for (int64_t i = 0; i < n; i++) {
        double si = sin(x[i]);
        double ci = cos(x[i]);
        s[i] = si;
        c[i] = ci;
    }
}

/* The constants of one member's model (plant.dynamics.make_model's closure). */
typedef struct {
    double e11, e22, mlr, c2, mgl, ml2, two_ml2, i0, two_beta, two_fw, yaw_damp;
} vk_model;

/* plant.dynamics' accel(), in its operation order. */
static inline void accel(const vk_model *m, double psi, double thd, double psd, double phd, double u_th, double u_ps, double u_ph,
                         double force_l, double sg, double cg, double *a_t, double *a_p, double *a_f) {
    double s = sin(psi);
    double c = cos(psi);
    double cs = c * cg - s * sg;
    double damp = m->two_beta * (psd - thd);
    double b = m->mlr * cs - m->c2;
    double r1 = u_th + damp - m->two_fw * thd + m->mlr * psd * psd * (s * cg + c * sg);
    double r2 = u_ps - damp + force_l * cs + m->mgl * s + m->ml2 * phd * phd * s * c;
    double det = m->e11 * m->e22 - b * b;
    *a_t = (m->e22 * r1 - b * r2) / det;
    *a_p = (m->e11 * r2 - b * r1) / det;
    *a_f = (u_ph - m->yaw_damp * phd - m->two_ml2 * psd * phd * s * c) / (m->i0 + m->ml2 * s * s);
}

/* Body.integrate() of member i under motor voltages v_l, v_r. */
static void integrate(const vk_body *b, const vk_body_consts *k, int64_t i, double v_l, double v_r) {
    const vk_model m = {b->e11[i], b->e22[i], b->mlr[i], b->c2[i], b->mgl[i], b->ml2[i], b->two_ml2[i], b->i0[i],
                        b->two_beta[i], b->two_fw[i], b->yaw_damp[i]};
    double phi = b->phi[i];
    double slope = b->slope[i];
    double sg, cg;
    if (slope != 0.0) { /* Python's `if slope:` (a NaN is true) */
        sg = sin(slope) * cos(phi);
        cg = sqrt(1.0 - sg * sg);
    } else {
        sg = 0.0;
        cg = 1.0;
    }
    /* plant.dynamics' inputs() */
    double av = b->alpha[i] * (v_l + v_r);
    double ut = av + b->force[i] * b->radius[i] - b->mgr_total[i] * sg;
    double up = b->torque[i] - av;
    double uf = b->hwa[i] * (v_r - v_l);
    double fl = b->force[i] * b->length[i];
    double th = b->theta[i], ps = b->psi[i], td = b->theta_dot[i], pd = b->psi_dot[i], fd = b->phi_dot[i];
    double x = b->x[i], y = b->y[i];
    double lim = k->fast_rate;
    int64_t n = (-lim < pd && pd < lim && -lim < fd && fd < lim) ? k->substeps : k->substeps_fast;
    double h = k->tick_s / (double)n;
    double h2 = 0.5 * h;
    double h6 = h / 6.0;
    double h6r = h6 * b->radius[i];
    vk_trig trig = {0, 0.0, 0.0, false};
    for (int64_t step = 0; step < n; step++) {
        double a1t, a1p, a1f, a2t, a2p, a2f, a3t, a3p, a3f, a4t, a4p, a4f;
        accel(&m, ps, td, pd, fd, ut, up, uf, fl, sg, cg, &a1t, &a1p, &a1f);
        double td2 = td + h2 * a1t, pd2 = pd + h2 * a1p, fd2 = fd + h2 * a1f;
        accel(&m, ps + h2 * pd, td2, pd2, fd2, ut, up, uf, fl, sg, cg, &a2t, &a2p, &a2f);
        double td3 = td + h2 * a2t, pd3 = pd + h2 * a2p, fd3 = fd + h2 * a2f;
        accel(&m, ps + h2 * pd2, td3, pd3, fd3, ut, up, uf, fl, sg, cg, &a3t, &a3p, &a3f);
        double td4 = td + h * a3t, pd4 = pd + h * a3p, fd4 = fd + h * a3f;
        accel(&m, ps + h * pd3, td4, pd4, fd4, ut, up, uf, fl, sg, cg, &a4t, &a4p, &a4f);
        double f2 = phi + h2 * fd, f3 = phi + h2 * fd2, f4 = phi + h * fd3;
        double s1, c1, s2, c2, s3, c3, s4, c4;
        heading(&trig, phi, &s1, &c1);
        heading(&trig, f2, &s2, &c2);
        heading(&trig, f3, &s3, &c3);
        heading(&trig, f4, &s4, &c4);
        x = x + h6r * (td * c1 + 2.0 * (td2 * c2 + td3 * c3) + td4 * c4);
        y = y + h6r * (td * s1 + 2.0 * (td2 * s2 + td3 * s3) + td4 * s4);
        th = th + h6 * (td + 2.0 * (td2 + td3) + td4);
        ps = ps + h6 * (pd + 2.0 * (pd2 + pd3) + pd4);
        phi = phi + h6 * (fd + 2.0 * (fd2 + fd3) + fd4);
        td = td + h6 * (a1t + 2.0 * (a2t + a3t) + a4t);
        pd = pd + h6 * (a1p + 2.0 * (a2p + a3p) + a4p);
        fd = fd + h6 * (a1f + 2.0 * (a2f + a3f) + a4f);
    }
    b->theta[i] = th;
    b->psi[i] = ps;
    b->theta_dot[i] = td;
    b->psi_dot[i] = pd;
    b->phi[i] = phi;
    b->phi_dot[i] = fd;
    b->x[i] = x;
    b->y[i] = y;
}

/* Body._lie_down() with _stop_wheels() and _roll_arc() of member i. */
static void lie_down(const vk_body *b, const vk_body_consts *k, int64_t i) {
    double w = k->lie_omega;
    double psi = b->psi[i];
    double target = copysign(k->lying_angle, psi);
    double e0 = psi - target, de0 = b->psi_dot[i];
    double bb = de0 + w * e0;
    b->psi[i] = target + (e0 + bb * k->tick_s) * k->lie_decay;
    b->psi_dot[i] = (de0 - w * bb * k->tick_s) * k->lie_decay;
    double th0 = b->theta[i], ph0 = b->phi[i];
    double th1 = th0 + b->theta_dot[i] * k->stop_gain;
    double ph1 = ph0 + b->phi_dot[i] * k->stop_gain;
    b->theta[i] = th1;
    b->phi[i] = ph1;
    b->theta_dot[i] = b->theta_dot[i] * k->stop_decay;
    b->phi_dot[i] = b->phi_dot[i] * k->stop_decay;
    double half = 0.5 * (ph1 - ph0);
    double chord = b->radius[i] * (th1 - th0) * (half != 0.0 ? sin(half) / half : 1.0);
    double mid = ph0 + half;
    b->x[i] = b->x[i] + chord * cos(mid);
    b->y[i] = b->y[i] + chord * sin(mid);
}

void vk_body_step(const vk_body *b, const vk_body_consts *k, const int64_t *pwm_l, const int64_t *pwm_r,
                  const double *battery_v, const bool *held, double *power) {
    for (int64_t i = 0; i < b->n; i++) {
        int64_t pl = pwm_l[i] < -100 ? -100 : (pwm_l[i] > 100 ? 100 : pwm_l[i]);
        int64_t pr = pwm_r[i] < -100 ? -100 : (pwm_r[i] > 100 ? 100 : pwm_r[i]);
        double vmax = k->vmax_gain * battery_v[i] - k->battery_offset_v;
        if (vmax < 0.0)
            vmax = 0.0;
        double v_l = (double)pl * 0.01 * vmax;
        double v_r = (double)pr * 0.01 * vmax;
        if (!held[i]) {
            if (b->fallen[i]) {
                lie_down(b, k, i);
            } else {
                integrate(b, k, i, v_l, v_r);
                if (fabs(b->psi[i]) > b->fall_angle[i])
                    b->fallen[i] = true;
            }
        }
        b->v_l[i] = v_l;
        b->v_r[i] = v_r;
        double kb = b->kb[i], rm = b->rm[i];
        double psd_thd = b->psi_dot[i] - b->theta_dot[i];
        double hwp = b->hw[i] * b->phi_dot[i];
        double i_l = (v_l + kb * (psd_thd + hwp)) / rm;
        double i_r = (v_r + kb * (psd_thd - hwp)) / rm;
        b->i_l[i] = i_l;
        b->i_r[i] = i_r;
        power[i] = v_l * i_l + v_r * i_r;
    }
}
