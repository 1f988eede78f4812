/* Body.integrate() of one body through nx_rk4.h's lanes (one lane in use). */
#include "nx_body.h"

#include "nx_rk4.h"

void nx_body_integrate(const double *model, double *io, int64_t n) {
    nx_lanes w;
    w.count = 1;
    w.n = n;
    w.idx[0] = 0;
    w.e11[0] = model[0], w.e22[0] = model[1], w.mlr[0] = model[2], w.c2[0] = model[3], w.mgl[0] = model[4], w.ml2[0] = model[5];
    w.two_ml2[0] = model[6], w.i0[0] = model[7], w.two_beta[0] = model[8], w.two_fw[0] = model[9], w.yaw_damp[0] = model[10];
    w.ut[0] = io[0], w.up[0] = io[1], w.uf[0] = io[2], w.fl[0] = io[3], w.sg[0] = io[4], w.cg[0] = io[5];
    w.th[0] = io[6], w.ps[0] = io[7], w.td[0] = io[8], w.pd[0] = io[9], w.phi[0] = io[10], w.fd[0] = io[11], w.x[0] = io[12];
    w.y[0] = io[13];
    nx_steps(&w, 0, model[12], model[11]);
    nx_integrate(&w);
    io[6] = w.th[0], io[7] = w.ps[0], io[8] = w.td[0], io[9] = w.pd[0], io[10] = w.phi[0], io[11] = w.fd[0], io[12] = w.x[0];
    io[13] = w.y[0];
}
