/* plant.body.Body.step() for n members: the scalar code's expressions, in its operation order (see vk_kernels.h). The RK4
   sub-steps are plant/csrc/nx_rk4.h's, NX_LANES members at a time. */
#include <math.h>

#include "nx_rk4.h"
#include "vk_kernels.h"
#include "vk_wide.h"

VK_WIDE void vk_sincos_as_kernel(int64_t n, const double *x, double *s, double *c) {
    for (int64_t i = 0; i < n; i++)
        nx_sincos(x[i], &s[i], &c[i]);
}

int vk_lane_doubles(void) {
#ifdef VK_WIDE_CLONED
    return __builtin_cpu_supports("avx2") ? 4 : 2;
#else
    return 2;
#endif
}

/* The motor voltages of member i (Body.step()'s PWM saturation and battery scaling). */
static inline void voltages(const vk_body_consts *k, const int64_t *pwm_l, const int64_t *pwm_r, const double *battery_v, int64_t i,
                            double *v_l, double *v_r) {
    int64_t pl = pwm_l[i] < -100 ? -100 : (pwm_l[i] > 100 ? 100 : pwm_l[i]);
    int64_t pr = pwm_r[i] < -100 ? -100 : (pwm_r[i] > 100 ? 100 : pwm_r[i]);
    double vmax = k->vmax_gain * battery_v[i] - k->battery_offset_v;
    if (vmax < 0.0)
        vmax = 0.0;
    *v_l = (double)(int32_t)pl * 0.01 * vmax; /* the same double from int32 (|pl| <= 100): a conversion AVX2 vectorizes */
    *v_r = (double)(int32_t)pr * 0.01 * vmax;
}

/* Lane q of w: member i's constants, state and the tick's inputs (plant.dynamics' inputs()) under motor voltages v_l,
   v_r on ground whose slope has sine sg and cosine cg (Body.integrate()'s set-up). */
static inline void lane_fill(const vk_body *b, const vk_body_consts *k, int64_t i, int q, double v_l, double v_r, double sg, double cg,
                             nx_lanes *w) {
    w->idx[q] = i;
    w->e11[q] = b->e11[i], w->e22[q] = b->e22[i], w->mlr[q] = b->mlr[i], w->c2[q] = b->c2[i], w->mgl[q] = b->mgl[i];
    w->ml2[q] = b->ml2[i], w->two_ml2[q] = b->two_ml2[i], w->i0[q] = b->i0[i], w->two_beta[q] = b->two_beta[i];
    w->two_fw[q] = b->two_fw[i], w->yaw_damp[q] = b->yaw_damp[i];
    w->sg[q] = sg;
    w->cg[q] = cg;
    double av = b->alpha[i] * (v_l + v_r);
    w->ut[q] = av + b->force[i] * b->radius[i] - b->mgr_total[i] * sg;
    w->up[q] = b->torque[i] - av;
    w->uf[q] = b->hwa[i] * (v_r - v_l);
    w->fl[q] = b->force[i] * b->length[i];
    w->th[q] = b->theta[i], w->ps[q] = b->psi[i], w->td[q] = b->theta_dot[i], w->pd[q] = b->psi_dot[i];
    w->fd[q] = b->phi_dot[i], w->phi[q] = b->phi[i], w->x[q] = b->x[i], w->y[q] = b->y[i];
    nx_steps(w, q, k->tick_s, b->radius[i]);
}

/* Body.integrate()'s set-up of member i into the next lane of w under motor voltages v_l, v_r (the slope's trig, the inputs). */
static inline void integrate_begin(const vk_body *b, const vk_body_consts *k, int64_t i, double v_l, double v_r, nx_lanes *w) {
    double sg = 0.0, cg = 1.0, slope = b->slope[i];
    if (slope != 0.0) { /* Python's `if slope:` (a NaN is true) */
        double s_slope, c_slope, s_phi, c_phi;
        nx_sincos(slope, &s_slope, &c_slope);
        nx_sincos(b->phi[i], &s_phi, &c_phi);
        sg = s_slope * c_phi;
        cg = sqrt(1.0 - sg * sg);
    }
    lane_fill(b, k, i, w->count++, v_l, v_r, sg, cg, w);
}

/* The lanes' results into their members, and the fall check. */
static inline void integrate_end(const vk_body *b, nx_lanes *w) {
    for (int q = 0; q < w->count; q++) {
        int64_t i = w->idx[q];
        b->theta[i] = w->th[q], b->psi[i] = w->ps[q], b->theta_dot[i] = w->td[q], b->psi_dot[i] = w->pd[q];
        b->phi[i] = w->phi[q], b->phi_dot[i] = w->fd[q], b->x[i] = w->x[q], b->y[i] = w->y[q];
        b->fallen[i] |= fabs(w->ps[q]) > b->fall_angle[i];
    }
    w->count = 0;
}

/* Body.integrate() of the lanes' members, then the fall check; the lanes are emptied. The fast lanes' bodies (swinging
   round the axle) are seldom at small pitch angles: theirs are reduced at once. */
VK_WIDE static void integrate(const vk_body *b, nx_lanes *w, bool fast) {
    if (w->count == 0)
        return;
    if (fast)
        nx_integrate_reduced(w);
    else
        nx_integrate(w);
    integrate_end(b, w);
}

/* Body.integrate()'s choice of SUBSTEPS (not SUBSTEPS_FAST): pitch and yaw rates both within (-lim, lim). */
static inline bool slow(double pd, double fd, double lim) {
    return (-lim < pd) & (pd < lim) & (-lim < fd) & (fd < lim);
}

/* Members i .. i + NX_LANES - 1 are all free (neither held nor fallen), on flat ground (slope 0) and slow: one block of
   lanes, set up by one loop over the lanes without branches (vectorized), integrated at substeps. */
static inline bool block_ok(const vk_body *b, const vk_body_consts *k, const bool *held, int64_t i) {
    const double lim = k->fast_rate;
    bool ok = true;
    for (int q = 0; q < NX_LANES; q++) {
        ok &= !held[i + q] & !b->fallen[i + q] & (b->slope[i + q] == 0.0) & slow(b->psi_dot[i + q], b->phi_dot[i + q], lim);
    }
    return ok;
}

/* The lanes of the block of members i .. i + NX_LANES - 1, from the members (lane_fill on flat ground). */
static inline void block_fill(const vk_body *b, const vk_body_consts *k, const int64_t *pwm_l, const int64_t *pwm_r,
                              const double *battery_v, int64_t i, nx_lanes *w) {
    for (int q = 0; q < NX_LANES; q++) {
        double v_l, v_r;
        voltages(k, pwm_l, pwm_r, battery_v, i + q, &v_l, &v_r);
        lane_fill(b, k, i + q, q, v_l, v_r, 0.0, 1.0, w);
    }
}

/* Body.integrate() of the block of members i .. i + NX_LANES - 1 (block_ok), then the fall check. */
VK_WIDE static void integrate_block(const vk_body *b, const vk_body_consts *k, const int64_t *pwm_l, const int64_t *pwm_r,
                                    const double *battery_v, int64_t i) {
    nx_lanes w; /* here, so that the compiler sees that it shares no memory with the members' arrays */
    w.n = k->substeps;
    w.count = NX_LANES;
    block_fill(b, k, pwm_l, pwm_r, battery_v, i, &w);
    if (nx_integrate_small(&w) != 0) { /* a pitch left the small angles: from the start again, reduced */
        block_fill(b, k, pwm_l, pwm_r, battery_v, i, &w);
        nx_integrate_reduced(&w);
    }
    integrate_end(b, &w);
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
    double s_half, c_half, s_mid, c_mid;
    nx_sincos(half, &s_half, &c_half);
    double chord = b->radius[i] * (th1 - th0) * (half != 0.0 ? s_half / half : 1.0);
    nx_sincos(ph0 + half, &s_mid, &c_mid);
    b->x[i] = b->x[i] + chord * c_mid;
    b->y[i] = b->y[i] + chord * s_mid;
}

/* currents()'s loop, its outputs apart from every input (restrict: else the alias checks are too many to vectorize). */
static inline void currents_into(const vk_body *b, const vk_body_consts *k, const int64_t *pwm_l, const int64_t *pwm_r,
                                 const double *battery_v, double *restrict v_l_out, double *restrict v_r_out, double *restrict i_l_out,
                                 double *restrict i_r_out, double *restrict power) {
    const int64_t n = b->n;
    for (int64_t i = 0; i < n; i++) {
        double v_l, v_r;
        voltages(k, pwm_l, pwm_r, battery_v, i, &v_l, &v_r);
        v_l_out[i] = v_l;
        v_r_out[i] = v_r;
        double kb = b->kb[i], rm = b->rm[i];
        double psd_thd = b->psi_dot[i] - b->theta_dot[i];
        double hwp = b->hw[i] * b->phi_dot[i];
        double i_l = (v_l + kb * (psd_thd + hwp)) / rm;
        double i_r = (v_r + kb * (psd_thd - hwp)) / rm;
        i_l_out[i] = i_l;
        i_r_out[i] = i_r;
        power[i] = v_l * i_l + v_r * i_r;
    }
}

/* Every member's motor voltages, currents and power after the step. */
VK_WIDE static void currents(const vk_body *b, const vk_body_consts *k, const int64_t *pwm_l, const int64_t *pwm_r,
                             const double *battery_v, double *power) {
    currents_into(b, k, pwm_l, pwm_r, battery_v, b->v_l, b->v_r, b->i_l, b->i_r, power);
}

VK_WIDE void vk_body_step(const vk_body *b, const vk_body_consts *k, const int64_t *pwm_l, const int64_t *pwm_r,
                  const double *battery_v, const bool *held, double *power) {
    nx_lanes slow_lanes, fast_lanes; /* the free members at substeps and at substeps_fast sub-steps */
    slow_lanes.n = k->substeps, slow_lanes.count = 0;
    fast_lanes.n = k->substeps_fast, fast_lanes.count = 0;
    const double lim = k->fast_rate;
    for (int64_t i = 0; i < b->n; i++) { /* the moving members: lying ones settle, free ones are integrated NX_LANES at a time */
        if (i % NX_LANES == 0 && i + NX_LANES <= b->n && block_ok(b, k, held, i)) {
            integrate_block(b, k, pwm_l, pwm_r, battery_v, i);
            i += NX_LANES - 1;
            continue;
        }
        if (held[i])
            continue;
        if (b->fallen[i]) {
            lie_down(b, k, i);
            continue;
        }
        double v_l, v_r;
        voltages(k, pwm_l, pwm_r, battery_v, i, &v_l, &v_r);
        double pd = b->psi_dot[i], fd = b->phi_dot[i];
        nx_lanes *w = slow(pd, fd, lim) ? &slow_lanes : &fast_lanes;
        integrate_begin(b, k, i, v_l, v_r, w);
        if (w->count == NX_LANES)
            integrate(b, w, w == &fast_lanes);
    }
    integrate(b, &slow_lanes, false);
    integrate(b, &fast_lanes, true);
    currents(b, k, pwm_l, pwm_r, battery_v, power);
}
