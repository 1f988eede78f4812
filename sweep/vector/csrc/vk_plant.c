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

#ifndef VK_LANES
#define VK_LANES 4 /* members integrated together, their instructions interleaved */
#endif

/* One member's integration over a tick: Body.integrate()'s locals. */
typedef struct {
    int64_t i, n;
    vk_model m;
    double sg, cg, ut, up, uf, fl, th, ps, td, pd, phi, fd, x, y, h, h2, h6, h6r;
    vk_trig trig;
} vk_member;

/* Body.integrate()'s set-up of member i under motor voltages v_l, v_r (the slope's trig, the inputs, the sub-steps). */
static void integrate_begin(const vk_body *b, const vk_body_consts *k, int64_t i, double v_l, double v_r, vk_member *w) {
    w->i = i;
    w->m = (vk_model){b->e11[i], b->e22[i], b->mlr[i], b->c2[i], b->mgl[i], b->ml2[i], b->two_ml2[i], b->i0[i],
                      b->two_beta[i], b->two_fw[i], b->yaw_damp[i]};
    double phi = b->phi[i];
    double slope = b->slope[i];
    if (slope != 0.0) { /* Python's `if slope:` (a NaN is true) */
        w->sg = sin(slope) * cos(phi);
        w->cg = sqrt(1.0 - w->sg * w->sg);
    } else {
        w->sg = 0.0;
        w->cg = 1.0;
    }
    /* plant.dynamics' inputs() */
    double av = b->alpha[i] * (v_l + v_r);
    w->ut = av + b->force[i] * b->radius[i] - b->mgr_total[i] * w->sg;
    w->up = b->torque[i] - av;
    w->uf = b->hwa[i] * (v_r - v_l);
    w->fl = b->force[i] * b->length[i];
    w->th = b->theta[i];
    w->ps = b->psi[i];
    w->td = b->theta_dot[i];
    w->pd = b->psi_dot[i];
    w->fd = b->phi_dot[i];
    w->phi = phi;
    w->x = b->x[i];
    w->y = b->y[i];
    double lim = k->fast_rate, pd = w->pd, fd = w->fd;
    w->n = (-lim < pd && pd < lim && -lim < fd && fd < lim) ? k->substeps : k->substeps_fast;
    w->h = k->tick_s / (double)w->n;
    w->h2 = 0.5 * w->h;
    w->h6 = w->h / 6.0;
    w->h6r = w->h6 * b->radius[i];
    w->trig.valid = false;
}

static void integrate_end(const vk_body *b, const vk_member *w) {
    int64_t i = w->i;
    b->theta[i] = w->th;
    b->psi[i] = w->ps;
    b->theta_dot[i] = w->td;
    b->psi_dot[i] = w->pd;
    b->phi[i] = w->phi;
    b->phi_dot[i] = w->fd;
    b->x[i] = w->x;
    b->y[i] = w->y;
}

/* One RK4 sub-step of Body.integrate() for count members with the same number of sub-steps, stage by stage: each member's
   arithmetic is its own and in the scalar order; only the members' instructions are interleaved, so that the CPU overlaps
   one member's sin/cos and divisions with the other's. */
static void substep(vk_member *w, int count) {
    double a1t[VK_LANES], a1p[VK_LANES], a1f[VK_LANES], a2t[VK_LANES], a2p[VK_LANES], a2f[VK_LANES], a3t[VK_LANES], a3p[VK_LANES],
        a3f[VK_LANES], a4t[VK_LANES], a4p[VK_LANES], a4f[VK_LANES];
    double td2[VK_LANES], pd2[VK_LANES], fd2[VK_LANES], td3[VK_LANES], pd3[VK_LANES], fd3[VK_LANES], td4[VK_LANES], pd4[VK_LANES],
        fd4[VK_LANES];
    for (int q = 0; q < count; q++)
        accel(&w[q].m, w[q].ps, w[q].td, w[q].pd, w[q].fd, w[q].ut, w[q].up, w[q].uf, w[q].fl, w[q].sg, w[q].cg, &a1t[q], &a1p[q], &a1f[q]);
    for (int q = 0; q < count; q++) {
        double h2 = w[q].h2;
        td2[q] = w[q].td + h2 * a1t[q], pd2[q] = w[q].pd + h2 * a1p[q], fd2[q] = w[q].fd + h2 * a1f[q];
        accel(&w[q].m, w[q].ps + h2 * w[q].pd, td2[q], pd2[q], fd2[q], w[q].ut, w[q].up, w[q].uf, w[q].fl, w[q].sg, w[q].cg,
              &a2t[q], &a2p[q], &a2f[q]);
    }
    for (int q = 0; q < count; q++) {
        double h2 = w[q].h2;
        td3[q] = w[q].td + h2 * a2t[q], pd3[q] = w[q].pd + h2 * a2p[q], fd3[q] = w[q].fd + h2 * a2f[q];
        accel(&w[q].m, w[q].ps + h2 * pd2[q], td3[q], pd3[q], fd3[q], w[q].ut, w[q].up, w[q].uf, w[q].fl, w[q].sg, w[q].cg,
              &a3t[q], &a3p[q], &a3f[q]);
    }
    for (int q = 0; q < count; q++) {
        double h = w[q].h;
        td4[q] = w[q].td + h * a3t[q], pd4[q] = w[q].pd + h * a3p[q], fd4[q] = w[q].fd + h * a3f[q];
        accel(&w[q].m, w[q].ps + h * pd3[q], td4[q], pd4[q], fd4[q], w[q].ut, w[q].up, w[q].uf, w[q].fl, w[q].sg, w[q].cg,
              &a4t[q], &a4p[q], &a4f[q]);
    }
    for (int q = 0; q < count; q++) {
        vk_member *v = &w[q];
        double h = v->h, h2 = v->h2, h6 = v->h6, h6r = v->h6r, phi = v->phi, fd = v->fd, td = v->td, pd = v->pd;
        double f2 = phi + h2 * fd, f3 = phi + h2 * fd2[q], f4 = phi + h * fd3[q];
        double s1, c1, s2, c2, s3, c3, s4, c4;
        heading(&v->trig, phi, &s1, &c1);
        heading(&v->trig, f2, &s2, &c2);
        heading(&v->trig, f3, &s3, &c3);
        heading(&v->trig, f4, &s4, &c4);
        v->x = v->x + h6r * (td * c1 + 2.0 * (td2[q] * c2 + td3[q] * c3) + td4[q] * c4);
        v->y = v->y + h6r * (td * s1 + 2.0 * (td2[q] * s2 + td3[q] * s3) + td4[q] * s4);
        v->th = v->th + h6 * (td + 2.0 * (td2[q] + td3[q]) + td4[q]);
        v->ps = v->ps + h6 * (pd + 2.0 * (pd2[q] + pd3[q]) + pd4[q]);
        v->phi = phi + h6 * (fd + 2.0 * (fd2[q] + fd3[q]) + fd4[q]);
        v->td = td + h6 * (a1t[q] + 2.0 * (a2t[q] + a3t[q]) + a4t[q]);
        v->pd = pd + h6 * (a1p[q] + 2.0 * (a2p[q] + a3p[q]) + a4p[q]);
        v->fd = fd + h6 * (a1f[q] + 2.0 * (a2f[q] + a3f[q]) + a4f[q]);
    }
}

/* Body.integrate() of up to VK_LANES members (their sub-steps interleaved when they all take as many), then the fall check. */
static void integrate(const vk_body *b, vk_member *w, int count) {
    for (int q = 1; q < count; q++) {
        if (w[q].n != w[0].n) { /* sub-steps differ: one at a time */
            for (int r = 0; r < count; r++)
                integrate(b, &w[r], 1);
            return;
        }
    }
    for (int64_t step = 0; step < w[0].n; step++)
        substep(w, count);
    for (int q = 0; q < count; q++) {
        integrate_end(b, &w[q]);
        if (fabs(w[q].ps) > b->fall_angle[w[q].i])
            b->fallen[w[q].i] = true;
    }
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

/* The motor voltages of member i (Body.step()'s PWM saturation and battery scaling). */
static inline void voltages(const vk_body_consts *k, const int64_t *pwm_l, const int64_t *pwm_r, const double *battery_v, int64_t i,
                            double *v_l, double *v_r) {
    int64_t pl = pwm_l[i] < -100 ? -100 : (pwm_l[i] > 100 ? 100 : pwm_l[i]);
    int64_t pr = pwm_r[i] < -100 ? -100 : (pwm_r[i] > 100 ? 100 : pwm_r[i]);
    double vmax = k->vmax_gain * battery_v[i] - k->battery_offset_v;
    if (vmax < 0.0)
        vmax = 0.0;
    *v_l = (double)pl * 0.01 * vmax;
    *v_r = (double)pr * 0.01 * vmax;
}

void vk_body_step(const vk_body *b, const vk_body_consts *k, const int64_t *pwm_l, const int64_t *pwm_r,
                  const double *battery_v, const bool *held, double *power) {
    vk_member w[VK_LANES];
    int pending = 0;
    for (int64_t i = 0; i < b->n; i++) { /* the moving members: lying ones settle, free ones are integrated VK_LANES at a time */
        if (held[i])
            continue;
        if (b->fallen[i]) {
            lie_down(b, k, i);
            continue;
        }
        double v_l, v_r;
        voltages(k, pwm_l, pwm_r, battery_v, i, &v_l, &v_r);
        integrate_begin(b, k, i, v_l, v_r, &w[pending++]);
        if (pending == VK_LANES) {
            integrate(b, w, VK_LANES);
            pending = 0;
        }
    }
    if (pending)
        integrate(b, w, pending);
    for (int64_t i = 0; i < b->n; i++) { /* every member: the voltages, currents and power after the step */
        double v_l, v_r;
        voltages(k, pwm_l, pwm_r, battery_v, i, &v_l, &v_r);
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
