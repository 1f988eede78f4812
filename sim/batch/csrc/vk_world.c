/* The NXT sensors' reading and the battery of n members (sweep/vector/sensors.py, battery.py), element by element in
 * their numpy expressions' operation order; a float converted to int64 as numpy's astype does on x86-64 (out of range
 * or NaN: INT64_MIN), the encoders' 32-bit wrap in unsigned arithmetic (numpy's int64 wraps silently). */
#include <math.h>

#include "vk_kernels.h"
#include "vk_wide.h"

static inline int64_t to_i64(double x) {
    return (x >= -9223372036854775808.0 && x < 9223372036854775808.0) ? (int64_t)x : INT64_MIN;
}

/* np.clip(x, lo, hi) for a float: NaN stays NaN */
static inline double clip(double x, double lo, double hi) {
    return x < lo ? lo : (x > hi ? hi : x);
}

static inline int64_t wrap32(int64_t counts, int64_t glitch) {
    uint64_t v = ((uint64_t)counts + (uint64_t)glitch + 0x80000000u) & 0xFFFFFFFFu;
    return (int64_t)v - (int64_t)0x80000000;
}

#define READ_BLOCK 256 /* members whose readings are computed in floating point before they are converted */

/* The readings of members i0 .. i0 + m - 1 before their conversion to integers: the gyro's ADC value, the encoders' floors and
   the battery's millivolts, as doubles. No conversions and no branches (with_extra constant where it is inlined), so the
   loop vectorizes (floor() too: the kernels are built -fno-trapping-math); AVX2 has no double to int64 conversion. */
static inline void read_floats(const vk_sensors *s, int64_t i0, int64_t m, double time_s, const double *gyro_noise, const double *extra,
                               const double *battery_v, const double *battery_noise, int with_extra, double *restrict adc,
                               double *restrict left, double *restrict right, double *restrict mv) {
    for (int64_t j = 0; j < m; j++) {
        int64_t i = i0 + j;
        double raw = s->offset_counts[i] + s->drift_counts_per_s[i] * time_s + s->counts_per_rad_s[i] * s->psi_dot[i]
                     + s->noise_counts[i] * gyro_noise[i];
        if (with_extra)
            raw = s->has_extra[i] ? raw + extra[i] : raw;
        adc[j] = clip(floor(raw + 0.5), 0.0, 1023.0);
        double motor_deg = (s->theta[i] - s->psi[i]) * s->rad2deg;
        double wheel_deg = s->hw[i] * s->phi[i] * s->rad2deg;
        left[j] = floor(motor_deg - wheel_deg);
        right[j] = floor(motor_deg + wheel_deg);
        mv[j] = clip(floor(battery_v[i] * 1000.0 + s->reading_noise_mv[i] * battery_noise[i] + 0.5), 0.0, 65535.0);
    }
}

VK_WIDE void vk_sensors_read(const vk_sensors *s, double time_s, const double *gyro_noise, const double *extra, const double *battery_v,
                     const double *battery_noise, int64_t *const *out) {
    int64_t *gyro_adc = out[0], *enc_l = out[1], *enc_r = out[2], *battery_mv = out[3], *status = out[4];
    double adc[READ_BLOCK], left[READ_BLOCK], right[READ_BLOCK], mv[READ_BLOCK];
    for (int64_t i0 = 0; i0 < s->n; i0 += READ_BLOCK) {
        int64_t m = s->n - i0 < READ_BLOCK ? s->n - i0 : READ_BLOCK;
        if (extra == NULL)
            read_floats(s, i0, m, time_s, gyro_noise, NULL, battery_v, battery_noise, 0, adc, left, right, mv);
        else
            read_floats(s, i0, m, time_s, gyro_noise, extra, battery_v, battery_noise, 1, adc, left, right, mv);
        for (int64_t j = 0; j < m; j++) {
            int64_t i = i0 + j;
            int64_t g = to_i64(adc[j]);
            if (s->stuck[i]) {
                int64_t c = s->stuck_counts[i];
                g = c < 0 ? 0 : (c > 1023 ? 1023 : c);
            }
            gyro_adc[i] = g;
            enc_l[i] = wrap32(to_i64(left[j]), s->glitch_l[i]);
            enc_r[i] = wrap32(to_i64(right[j]), s->glitch_r[i]);
            status[i] = (mv[j] < s->low_mv[i] ? s->battery_low_bit : 0) | s->forced_status[i];
            battery_mv[i] = to_i64(mv[j]);
        }
    }
}

VK_WIDE void vk_battery_terminal_v(const vk_battery *b, double *terminal_v) {
    for (int64_t i = 0; i < b->n; i++) {
        double v_oc_mv = b->initial_mv[i] - b->drop_mv_per_mah[i] * b->charge_mah[i];
        if (v_oc_mv < b->floor_mv[i])
            v_oc_mv = b->floor_mv[i];
        double mv = v_oc_mv - b->r_int_ohm[i] * b->current_a[i] * 1000.0 - b->dip_mv[i];
        terminal_v[i] = mv > 0.0 ? mv * 1e-3 : 0.0;
    }
}

VK_WIDE void vk_battery_draw(const vk_battery *b, double charge_per_a, const double *power_w, const double *battery_v) {
    for (int64_t i = 0; i < b->n; i++) {
        double bv = battery_v[i];
        double current = bv > 0.1 ? b->idle_a[i] + power_w[i] / bv : b->idle_a[i];
        b->current_a[i] = current;
        double charge = b->charge_mah[i] + current * charge_per_a;
        b->charge_mah[i] = charge > 0.0 ? charge : 0.0;
    }
}

VK_WIDE void vk_metrics_update(const vk_metrics *m, const int64_t *pwm_l, const int64_t *pwm_r, const int64_t *mode, const double *psi,
                       const double *theta, const double *phi, const bool *fallen, const bool *held, int64_t tick) {
    for (int64_t i = 0; i < m->n; i++) {
        m->last_mode[i] = mode[i];
        if (mode[i] == m->balancing_mode) {
            m->balancing_ticks[i]++;
            int64_t l = pwm_l[i] < 0 ? -pwm_l[i] : pwm_l[i], r = pwm_r[i] < 0 ? -pwm_r[i] : pwm_r[i];
            if (l >= 100 || r >= 100)
                m->saturated_ticks[i]++;
        }
        if (held[i])
            continue;
        int64_t count = m->recent_count[i];
        m->recent_theta[(count % m->window) * m->n + i] = theta[i];
        m->recent_count[i] = count + 1;
        if (!m->started[i]) {
            m->start_psi[i] = psi[i];
            m->start_theta[i] = theta[i];
            m->start_phi[i] = phi[i];
            m->start_fallen[i] = fallen[i];
            m->start_held[i] = held[i];
            m->started[i] = true;
        }
        if (fallen[i]) {
            if (m->first_fall_tick[i] < 0)
                m->first_fall_tick[i] = tick;
        } else {
            double a = fabs(psi[i]);
            if (a > m->max_abs_psi_rad[i])
                m->max_abs_psi_rad[i] = a;
            m->upright_ticks[i]++;
        }
    }
}
