/* plant.trig's sin_cos() in C: the same operations in the same order, so the same bits as Python and numpy.
 * The constants are plant/trig.py's, in nx_trig_consts.h (generated from it). Branch-free, so a
 * loop over members that calls it is vectorized. Compile without FMA contraction or reassociation. */
#ifndef NX_TRIG_H
#define NX_TRIG_H

#include "nx_trig_consts.h"

/* The series of sin and cos at r, |r| <= pi/4. */
static inline void nx_sincos_series(double r, double *s_out, double *c_out) {
    double z = r * r;
    *s_out = r + r * z * (NX_TRIG_S3 + z * (NX_TRIG_S5 + z * (NX_TRIG_S7 + z * (NX_TRIG_S9 + z * (NX_TRIG_S11 + z * (NX_TRIG_S13
                 + z * (NX_TRIG_S15 + z * NX_TRIG_S17)))))));
    *c_out = 1.0 - 0.5 * z + z * z * (NX_TRIG_C4 + z * (NX_TRIG_C6 + z * (NX_TRIG_C8 + z * (NX_TRIG_C10 + z * (NX_TRIG_C12
                 + z * (NX_TRIG_C14 + z * NX_TRIG_C16))))));
}

/* Below this |x|, x * 2/pi rounds to k = 0 (0.78 * 2/pi < 0.497): the reduction leaves r = x (x - 0.0 is x, -0.0 too) and no
   quadrant changes the series, so nx_sincos(x) is nx_sincos_series(x), bit for bit. */
#define NX_TRIG_SMALL_X 0.78

static inline void nx_sincos(double x, double *s_out, double *c_out) {
    const double m = NX_TRIG_ROUND_MAGIC;
    double k = (x * NX_TRIG_TWO_OVER_PI + m) - m;
    double r = ((x - k * NX_TRIG_PIO2_1) - k * NX_TRIG_PIO2_2) - k * NX_TRIG_PIO2_3;
    double s, c;
    nx_sincos_series(r, &s, &c);
    double q = k - 4.0 * ((k * 0.25 + m) - m); /* k mod 4, as -2 .. 2 */
    int odd = q == 1.0 || q == -1.0;
    double a = odd ? c : s, b = odd ? s : c;
    *s_out = (q == 2.0 || q == -2.0 || q == -1.0) ? -a : a;
    *c_out = (q == 1.0 || q == 2.0 || q == -2.0) ? -b : b;
}

#endif
