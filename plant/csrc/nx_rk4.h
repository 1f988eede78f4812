/* plant.body.Body.integrate()'s RK4 sub-step for up to NX_LANES members at once, in C: plant/body.py's expressions in its
 * operation order, IEEE doubles and plant.trig's sin/cos, so each member's result is what plant/body.py computes, to the bit.
 * The loop over members has no calls and no branches, so the compiler vectorizes it (each lane's arithmetic stays its own).
 * Compile without FMA contraction or reassociation (-ffp-contract=off, no -ffast-math). Used by plant/csrc/nx_body.c (one
 * member, the single-run plant) and by the sweep's vector kernels (sweep/vector/csrc/vk_plant.c). */
#ifndef NX_RK4_H
#define NX_RK4_H

#include <stdint.h>

#include "nx_trig.h"

#ifndef NX_LANES
#define NX_LANES 8
#endif

/* inlined into every caller whatever its size: a vector kernel calls it from code compiled for several instruction sets */
#if defined(__GNUC__)
#define NX_ALWAYS_INLINE static inline __attribute__((always_inline))
#else
#define NX_ALWAYS_INLINE static inline
#endif

/* The members' integration over one tick, one element per member: plant.dynamics.make_model's constants, the tick's
   inputs (plant.dynamics' inputs() and the slope's sin and cos), the state, and the sub-step lengths. */
typedef struct {
    int64_t idx[NX_LANES]; /* the caller's own index of each member */
    double e11[NX_LANES], e22[NX_LANES], mlr[NX_LANES], c2[NX_LANES], mgl[NX_LANES], ml2[NX_LANES], two_ml2[NX_LANES], i0[NX_LANES],
        two_beta[NX_LANES], two_fw[NX_LANES], yaw_damp[NX_LANES];
    double sg[NX_LANES], cg[NX_LANES], ut[NX_LANES], up[NX_LANES], uf[NX_LANES], fl[NX_LANES];
    double th[NX_LANES], ps[NX_LANES], td[NX_LANES], pd[NX_LANES], phi[NX_LANES], fd[NX_LANES], x[NX_LANES], y[NX_LANES];
    double h[NX_LANES], h2[NX_LANES], h6[NX_LANES], h6r[NX_LANES];
    int64_t n; /* sub-steps this tick, the same for every member */
    int count; /* members in use */
} nx_lanes;

/* Lane q's sub-step lengths for n sub-steps of a tick_s tick (Body.integrate()'s h, h2, h6, h6r). */
static inline void nx_steps(nx_lanes *w, int q, double tick_s, double radius) {
    double h = tick_s / (double)w->n;
    w->h[q] = h;
    w->h2[q] = 0.5 * h;
    w->h6[q] = h / 6.0;
    w->h6r[q] = w->h6[q] * radius;
}

/* nx_sincos(x); small: by the series alone, and *bad set unless |x| < NX_TRIG_SMALL_X (where that is nx_sincos's result,
   bit for bit). */
NX_ALWAYS_INLINE void nx_sincos_at(double x, int small, int *bad, double *s, double *c) {
    if (small) {
        *bad |= !((x < NX_TRIG_SMALL_X) & (x > -NX_TRIG_SMALL_X));
        nx_sincos_series(x, s, c);
    } else {
        nx_sincos(x, s, c);
    }
}

/* plant.dynamics' accel() of lane q, in its operation order (small, bad: the pitch's nx_sincos_at). */
NX_ALWAYS_INLINE void nx_accel(const nx_lanes *w, int q, double psi, double thd, double psd, double phd, double *a_t, double *a_p,
                               double *a_f, int small, int *bad) {
    double s, c;
    nx_sincos_at(psi, small, bad, &s, &c);
    double sg = w->sg[q], cg = w->cg[q], mlr = w->mlr[q], ml2 = w->ml2[q];
    double cs = c * cg - s * sg;
    double damp = w->two_beta[q] * (psd - thd);
    double b = mlr * cs - w->c2[q];
    double r1 = w->ut[q] + damp - w->two_fw[q] * thd + mlr * psd * psd * (s * cg + c * sg);
    double r2 = w->up[q] - damp + w->fl[q] * cs + w->mgl[q] * s + ml2 * phd * phd * s * c;
    double det = w->e11[q] * w->e22[q] - b * b;
    *a_t = (w->e22[q] * r1 - b * r2) / det;
    *a_p = (w->e11[q] * r2 - b * r1) / det;
    *a_f = (w->uf[q] - w->yaw_damp[q] * phd - w->two_ml2[q] * psd * phd * s * c) / (w->i0[q] + ml2 * s * s);
}

/* One RK4 sub-step of Body.integrate() for the lanes in use (small, small_phi, bad: nx_sincos_at's for the pitch and for
   the heading). */
NX_ALWAYS_INLINE void nx_substep(nx_lanes *w, int small, int small_phi, int *bad) {
    int out = 0;
    for (int q = 0; q < w->count; q++) {
        double th = w->th[q], ps = w->ps[q], td = w->td[q], pd = w->pd[q], phi = w->phi[q], fd = w->fd[q];
        double h = w->h[q], h2 = w->h2[q], h6 = w->h6[q], h6r = w->h6r[q];
        double a1t, a1p, a1f, a2t, a2p, a2f, a3t, a3p, a3f, a4t, a4p, a4f;
        nx_accel(w, q, ps, td, pd, fd, &a1t, &a1p, &a1f, small, &out);
        double td2 = td + h2 * a1t, pd2 = pd + h2 * a1p, fd2 = fd + h2 * a1f;
        nx_accel(w, q, ps + h2 * pd, td2, pd2, fd2, &a2t, &a2p, &a2f, small, &out);
        double td3 = td + h2 * a2t, pd3 = pd + h2 * a2p, fd3 = fd + h2 * a2f;
        nx_accel(w, q, ps + h2 * pd2, td3, pd3, fd3, &a3t, &a3p, &a3f, small, &out);
        double td4 = td + h * a3t, pd4 = pd + h * a3p, fd4 = fd + h * a3f;
        nx_accel(w, q, ps + h * pd3, td4, pd4, fd4, &a4t, &a4p, &a4f, small, &out);
        double s1, c1, s2, c2, s3, c3, s4, c4;
        nx_sincos_at(phi, small_phi, &out, &s1, &c1);
        nx_sincos_at(phi + h2 * fd, small_phi, &out, &s2, &c2);
        nx_sincos_at(phi + h2 * fd2, small_phi, &out, &s3, &c3);
        nx_sincos_at(phi + h * fd3, small_phi, &out, &s4, &c4);
        w->x[q] = w->x[q] + h6r * (td * c1 + 2.0 * (td2 * c2 + td3 * c3) + td4 * c4);
        w->y[q] = w->y[q] + h6r * (td * s1 + 2.0 * (td2 * s2 + td3 * s3) + td4 * s4);
        w->th[q] = th + h6 * (td + 2.0 * (td2 + td3) + td4);
        w->ps[q] = ps + h6 * (pd + 2.0 * (pd2 + pd3) + pd4);
        w->phi[q] = phi + h6 * (fd + 2.0 * (fd2 + fd3) + fd4);
        w->td[q] = td + h6 * (a1t + 2.0 * (a2t + a3t) + a4t);
        w->pd[q] = pd + h6 * (a1p + 2.0 * (a2p + a3p) + a4p);
        w->fd[q] = fd + h6 * (a1f + 2.0 * (a2f + a3f) + a4f);
    }
    *bad |= out;
}

/* Body.integrate()'s sub-steps of every lane in use (the caller has set them up and reads them back), every sine reduced. */
NX_ALWAYS_INLINE void nx_integrate_reduced(nx_lanes *w) {
    int bad = 0;
    for (int64_t step = 0; step < w->n; step++)
        nx_substep(w, 0, 0, &bad);
}

/* nx_integrate_reduced() while every lane's pitch (and with small_phi, its heading) stays below NX_TRIG_SMALL_X in every
   RK4 stage: those sines and cosines need no reduction. 0 if so (the lanes hold nx_integrate_reduced's results, bit for
   bit); else nonzero, and the lanes hold nothing of use. */
NX_ALWAYS_INLINE int nx_integrate_small_as(nx_lanes *w, int small_phi) {
    int bad = 0;
    for (int64_t step = 0; step < w->n; step++)
        nx_substep(w, 1, small_phi, &bad);
    return bad;
}

/* nx_integrate_small_as() with the heading's sines by the series too where every lane's heading starts well inside the
   small angles (0.7 rad: a tick's stages move it by a few hundredths), reduced where not. */
NX_ALWAYS_INLINE int nx_integrate_small(nx_lanes *w) {
    int small_phi = 1;
    for (int q = 0; q < w->count; q++)
        small_phi &= (w->phi[q] < 0.7) & (w->phi[q] > -0.7);
    return small_phi ? nx_integrate_small_as(w, 1) : nx_integrate_small_as(w, 0);
}

/* nx_integrate_reduced()'s results, by nx_integrate_small_as() where every pitch stays small (a balancing body's does;
   its sines then take about half the operations), else by nx_integrate_reduced() from the lanes as they were. The heading is reduced:
   here (lanes filled member by member, the sweep's mixed members) its series variant made a batch's C call 50 %
   slower, where the sweep's blocks of alike members gain from it (vk_plant.c's integrate_block calls nx_integrate_small). */
NX_ALWAYS_INLINE void nx_integrate(nx_lanes *w) {
    nx_lanes start = *w;
    if (nx_integrate_small_as(w, 0) != 0) {
        *w = start;
        nx_integrate_reduced(w);
    }
}

#endif
