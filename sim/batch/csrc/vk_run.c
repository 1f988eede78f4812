/* Whole ticks of a chunk in one call: run_batch's tick (sensors, firmware, metrics, the plant, the battery) for every
 * member, repeated while nothing needs Python (see vk_kernels.h, vk_run_ticks). */
#include <string.h>

#include "vk_kernels.h"

static void record_truth(const vk_body *b, const double *battery_v, double *rows) {
    const double *const from[VK_TRUTH_N] = {b->psi, b->psi_dot, b->theta, b->theta_dot, b->phi, b->phi_dot, b->x, b->y,
                                            b->v_l, b->v_r, b->i_l, b->i_r, battery_v};
    const int64_t n = b->n;
    for (int k = 0; k < VK_TRUTH_N; k++)
        memcpy(rows + k * n, from[k], (size_t)n * sizeof *rows);
}

/* Unrecorded, the ticks' firmware wrote its outputs' first rows only: the last tick's are completed from the firmwares. */
static int64_t leave(const vk_run *r, int64_t done) {
    if (r->record_out == NULL)
        vk_fw_outputs(r->n, r->fw, r->out);
    return done;
}

int64_t vk_run_ticks(const vk_run *r, int64_t max_ticks, int64_t *status) {
    const int64_t n = r->n;
    int64_t *s = r->sensors, *out = r->out;
    const int64_t *in[8] = {s, s + n, s + 2 * n, s + 3 * n, s + 4 * n, r->forward, r->turn, r->stop};
    *status = VK_RUN_DONE;
    for (int64_t t = 0; t < max_ticks; t++) {
        int64_t tick = r->tick0 + t;
        if (r->record_sensors != NULL) { /* the caller keeps every tick's inputs and outputs */
            s = r->record_sensors + t * 5 * n;
            in[0] = s, in[1] = s + n, in[2] = s + 2 * n, in[3] = s + 3 * n, in[4] = s + 4 * n;
            out = r->record_out + t * NXF_N_OUT * n;
        }
        int64_t *const sens_rows[5] = {s, s + n, s + 2 * n, s + 3 * n, s + 4 * n};
        vk_battery_terminal_v(r->battery, r->battery_v);
        if (r->record_truth != NULL)
            record_truth(r->body, r->battery_v, r->record_truth + t * VK_TRUTH_N * n);
        vk_normals(n, r->gyro_streams, r->gyro_noise);
        vk_normals(n, r->battery_streams, r->battery_noise);
        vk_sensors_read(r->sensors_cfg, (double)(tick * r->tick_us) * 1e-6, r->gyro_noise, NULL, r->battery_v, r->battery_noise,
                        sens_rows);
        int64_t bad = vk_fw_tick(n, r->fw, in, r->bounds, out, r->n_events, r->record_out != NULL);
        if (bad >= 0) {
            *status = VK_RUN_BAD_INPUT + bad;
            return leave(r, t);
        }
        const int64_t *pwm_l = out, *pwm_r = out + n, *mode = out + 2 * n;
        const vk_body *b = r->body;
        vk_metrics_update(r->metrics, pwm_l, pwm_r, mode, b->psi, b->theta, b->phi, b->fallen, r->held, tick);
        bool python = false; /* the tick's rest is the operator's (a release) or its events are wanted: Python's */
        for (int64_t i = 0; i < n && !python; i++)
            python = r->n_events[i] != 0 || (r->held[i] && mode[i] == r->balancing_mode);
        if (python) {
            *status = VK_RUN_PARTIAL;
            return leave(r, t);
        }
        for (int64_t i = 0; i < n; i++) {
            r->fallen_before[i] = b->fallen[i];
            r->pwm_l[i] = r->motors_disabled[i] ? 0 : pwm_l[i];
            r->pwm_r[i] = r->motors_disabled[i] ? 0 : pwm_r[i];
        }
        vk_body_step(b, r->body_consts, r->pwm_l, r->pwm_r, r->battery_v, r->held, r->power);
        bool stop = false; /* a member diverged or fell: its next tick is Python's */
        for (int64_t i = 0; i < n; i++) {
            double psd = b->psi_dot[i], thd = b->theta_dot[i], phd = b->phi_dot[i], p = r->power[i];
            bool diverged = !(psd * psd + thd * thd + phd * phd + p * p < r->max_squares);
            r->diverged[i] = diverged;
            stop |= diverged || (b->fallen[i] && !r->fallen_before[i]);
        }
        vk_battery_draw(r->battery, r->charge_per_a, r->power, r->battery_v);
        if (stop) {
            *status = VK_RUN_STOPPED;
            return leave(r, t + 1);
        }
    }
    return leave(r, max_ticks);
}
