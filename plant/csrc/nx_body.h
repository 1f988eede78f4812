/* The single-run plant's integration in C (plant/cbody.py loads it): Body.integrate() of one body, to the bit. */
#ifndef NX_BODY_H
#define NX_BODY_H

#include <stdint.h>

/* model: NX_MODEL_N constants, in this order: e11, e22, mlr, c2, mgl, ml2, two_ml2, i0, two_beta, two_fw, yaw_damp (the
   closure constants of plant.dynamics.make_model), radius [m], tick_s [s]. io: NX_IO_N values, ut, up, uf, fl (plant.dynamics'
   inputs()), sin and cos of the slope along the path, then the state theta, psi, theta_dot, psi_dot, phi, phi_dot, x, y,
   which n RK4 sub-steps advance in place. */
enum { NX_MODEL_N = 13, NX_IO_N = 14 };
void nx_body_integrate(const double *model, double *io, int64_t n);

#endif
