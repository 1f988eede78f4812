/* The NXTway-GS firmware in C99, the twin of firmware_py (firmware.py, core.py, calibration.py, drift.py, encoders.py,
 * battery.py, ranges.py): the same steps in the same order, the same Q formats and the same rounding, so that every
 * output and every range-report entry is bit-identical (tests/test_firmware_c.py). docs/firmware.md specifies both.
 *
 * Why int64 is enough: every product and sum on the per-tick path is bounded below 2^63 by the inputs' record ranges,
 * the int32 declared ranges of the tracked values and the largest constants FirmwareConfig accepts (the table in
 * firmware_c/bounds.py, checked by tests/test_firmware_c_bounds.py). The exceptions are the two int64 accumulators
 * e_q32 and theta_ref_q32 (declared +-2^63) and the rounding of a value near int64's end: they go through
 * nxf_add_checked and nxf_rshr (nxf_arith.h), so that they saturate exactly as the unbounded Python ints do.
 */
#include "nxf_firmware.h"

#include <string.h>

#include "nxf_arith.h"

#define I32_MIN_ (-(int64_t)2147483647 - 1)
#define I32_MAX_ ((int64_t)2147483647)
#define PWM_MAX_Q16 ((int64_t)100 << 16)
#define ACC_LIMIT ((int64_t)1 << 55)
#define DRIFT_LIMIT_Q50 ((int64_t)1 << 42)
#define GYRO_MAX_Q20 ((int64_t)1023 << 20)
#define TICK_FAULTS (NXF_GYRO_FAULT | NXF_ENCODER_FAULT | NXF_MOTORS_DISABLED)

/* ------------------------------------------------------------------------------------------ range tracker */

static void slot_init(nxf_firmware *fw, int32_t i, int64_t lo, int64_t hi)
{
    nxf_slot *s = &fw->slots[i];
    s->lo = lo;
    s->hi = hi;
    s->mn = hi;
    s->mx = lo;
    s->sat = 0;
}

/* v taken into the slot's seen range (min and max) */
static int64_t widen(nxf_slot *s, int64_t v)
{
    if (v < s->mn) {
        s->mn = v;
    }
    if (v > s->mx) {
        s->mx = v;
    }
    return v;
}

/* a saturation: the value clamped to v, counted in the slot and in the total, and taken into the seen range */
static int64_t saturated(nxf_firmware *fw, nxf_slot *s, int64_t v)
{
    s->sat++;
    fw->saturations++;
    return widen(s, v);
}

/* ranges.Slot: inside the seen range, nothing to do; else saturate to the declared range (counted) and widen */
static int64_t track(nxf_firmware *fw, int32_t i, int64_t v)
{
    nxf_slot *s = &fw->slots[i];
    if (v >= s->mn && v <= s->mx) {
        return v;
    }
    if (v < s->lo || v > s->hi) {
        return saturated(fw, s, v > s->hi ? s->hi : s->lo);
    }
    return widen(s, v);
}

/* track() of a sum from nxf_add_checked: over != 0 means the exact value lies beyond int64, so beyond the declared range */
static int64_t track_sum(nxf_firmware *fw, int32_t i, int64_t v, int32_t over)
{
    if (!over) {
        return track(fw, i, v);
    }
    nxf_slot *s = &fw->slots[i];
    return saturated(fw, s, over > 0 ? s->hi : s->lo);
}

/* ------------------------------------------------------------------------------------------ events */

static void event(nxf_firmware *fw, int64_t tick, int32_t from_mode, int32_t to_mode, int32_t code, int64_t a, int64_t b)
{
    if (fw->n_events < NXF_MAX_EVENTS) {
        nxf_event *e = &fw->events[fw->n_events++];
        e->tick = tick;
        e->from_mode = from_mode;
        e->to_mode = to_mode;
        e->code = code;
        e->a = a;
        e->b = b;
    }
}

static void transition(nxf_firmware *fw, int32_t to_mode, int32_t code, int64_t a, int64_t b)
{
    event(fw, fw->tick, fw->mode, to_mode, code, a, b);
    fw->mode = to_mode;
}

/* ------------------------------------------------------------------------------------------ balance core (core.py) */

static void core_reset(nxf_firmware *fw)
{
    fw->psi_q24 = fw->psi_dot_q16 = fw->theta_q16 = fw->theta_lpf_q16 = fw->theta_dot_q16 = 0;
    fw->r_dot_q28 = fw->theta_ref_q32 = fw->e_q32 = fw->u_q16 = 0;
}

static int64_t pwm_of(int64_t p)
{
    if (p > PWM_MAX_Q16) {
        p = PWM_MAX_Q16;
    } else if (p < -PWM_MAX_Q16) {
        p = -PWM_MAX_Q16;
    }
    return p >= 0 ? p >> 16 : -((-p) >> 16);
}

static void core_step(nxf_firmware *fw, int64_t cmd_forward, int64_t cmd_turn, int64_t gyro, int64_t offset_q20, int64_t motor_l_deg,
                      int64_t motor_r_deg, int64_t vmax_q16, int64_t *pwm_l, int64_t *pwm_r)
{
    const nxf_gains *g = &fw->g;
    int32_t over;
    int64_t r, psi, psi16, th, lpf, d, thd, rate, psid, tref, terr, e, e16, acc, n, half, u, turn;

    r = fw->r_dot_q28;
    r += nxf_rshr((cmd_forward * g->rdot_per_cmd_q28 - r) * g->one_minus_ar_q30, 30);
    r = track(fw, NXF_R_DOT_Q28, r);

    psi = fw->psi_q24;
    psi16 = nxf_rshr(psi, 8);
    th = nxf_rshr((motor_l_deg + motor_r_deg) * g->deg2rad_q30, 15) + psi16;
    th = track(fw, NXF_THETA_Q16, th);

    lpf = fw->theta_lpf_q16;
    d = th - lpf;
    thd = track(fw, NXF_THETA_DOT_Q16, nxf_rshr(d * g->thetadot_gain_q20, 20));
    lpf = track(fw, NXF_THETA_LPF_Q16, lpf + nxf_rshr(d * g->one_minus_ad_q30, 30));

    rate = track(fw, NXF_GYRO_RATE_Q20, nxf_shl(gyro, 20) - offset_q20);
    psid = track(fw, NXF_PSI_DOT_Q16, nxf_rshr(rate * g->deg2rad_q30, 34));

    tref = fw->theta_ref_q32;
    terr = track(fw, NXF_THETA_ERR_Q16, nxf_rshr(tref, 16) - th);
    e = fw->e_q32;
    e16 = track(fw, NXF_E_Q16, nxf_rshr(e, 16));

    acc = g->ki_q16 * e16 + g->kf0_q16 * terr - g->kf1_q16 * psi16 + g->kf2_q16 * (nxf_rshr(r, 12) - thd) - g->kf3_q16 * psid;
    acc = track(fw, NXF_V_DEMAND_Q32, acc);

    /* u = demand / Vmax x 100, rounded to nearest, halves away from zero */
    n = acc * 100;
    half = nxf_asr(vmax_q16, 1);
    u = n >= 0 ? nxf_floordiv(n + half, vmax_q16) : -nxf_floordiv(half - n, vmax_q16);
    u = track(fw, NXF_U_Q16, u);

    turn = cmd_turn * g->turn_per_cmd_q16;
    *pwm_l = pwm_of(u + turn);
    *pwm_r = pwm_of(u - turn);

    e = nxf_add_checked(e, nxf_rshr(terr * g->dt_q36, 20), &over);
    e = track_sum(fw, NXF_E_Q32, e, over);
    tref = nxf_add_checked(tref, nxf_rshr(r * g->dt_q34, 30), &over);
    tref = track_sum(fw, NXF_THETA_REF_Q32, tref, over);
    psi = track(fw, NXF_PSI_Q24, psi + nxf_rshr(rate * g->psi_per_count_tick_q36, 32));

    fw->r_dot_q28 = r;
    fw->theta_q16 = th;
    fw->theta_lpf_q16 = lpf;
    fw->theta_dot_q16 = thd;
    fw->psi_dot_q16 = psid;
    fw->e_q32 = e;
    fw->theta_ref_q32 = tref;
    fw->psi_q24 = psi;
    fw->u_q16 = u;
}

/* ------------------------------------------------------------------------------------------ encoders, battery, calibration, drift */

/* this tick's counter step, the difference modulo 2^32 as a signed 32-bit value (a wrap from 2^31 - 1 to -2^31 is +1) */
static int64_t counter_step(int64_t now, int64_t last)
{
    uint32_t d = (uint32_t)now - (uint32_t)last;
    return d >= 0x80000000u ? (int64_t)d - ((int64_t)1 << 32) : (int64_t)d;
}

static void encoders_unwrap(nxf_firmware *fw, int64_t enc_l, int64_t enc_r)
{
    fw->motor_l_deg = track(fw, NXF_MOTOR_L_DEG, fw->motor_l_deg + counter_step(enc_l, fw->enc_l));
    fw->motor_r_deg = track(fw, NXF_MOTOR_R_DEG, fw->motor_r_deg + counter_step(enc_r, fw->enc_r));
    fw->enc_l = enc_l;
    fw->enc_r = enc_r;
}

static int64_t battery_update(nxf_firmware *fw, int64_t battery_mv)
{
    const nxf_gains *g = &fw->g;
    int64_t x, b;
    if (battery_mv < g->battery_floor_mv) {
        battery_mv = g->battery_floor_mv;
    } else if (battery_mv > g->battery_ceiling_mv) {
        battery_mv = g->battery_ceiling_mv;
    }
    x = nxf_shl(battery_mv, 16);
    b = fw->battery_mv_q16;
    if (b == 0) {
        b = x;
    } else {
        b += nxf_rshr((x - b) * g->battery_k_q30, 30);
    }
    b = track(fw, NXF_BATTERY_MV_Q16, b);
    fw->battery_mv_q16 = b;
    fw->vmax_q16 = track(fw, NXF_VMAX_Q16, nxf_rshr(b * g->battery_gain_q30, 30) - g->battery_offset_q16);
    return b;
}

static void calibration_restart(nxf_firmware *fw)
{
    fw->cal_n = 0;
}

static void calibration_first(nxf_firmware *fw, int64_t gyro)
{
    fw->cal_n = 1;
    fw->cal_sum = fw->cal_min = fw->cal_max = gyro;
}

/* one CALIBRATING reading; true (and *offset_q20) when the window completes */
static bool calibration_add(nxf_firmware *fw, int64_t gyro, int64_t *offset_q20)
{
    int64_t n = fw->cal_n;
    if (n == 0) {
        calibration_first(fw, gyro);
        n = 1;
    } else {
        fw->cal_n = ++n;
        fw->cal_sum += gyro;
        if (gyro < fw->cal_min) {
            fw->cal_min = gyro;
        } else if (gyro > fw->cal_max) {
            fw->cal_max = gyro;
        }
        if (fw->cal_max - fw->cal_min > fw->g.calib_max_spread_counts) {
            fw->cal_restarts++;
            calibration_first(fw, gyro);
            return false;
        }
    }
    if (n < fw->g.calib_window_ticks) {
        return false;
    }
    *offset_q20 = fw->cal_offset_q20 = nxf_floordiv(nxf_shl(fw->cal_sum, 21) + n, 2 * n);
    fw->cal_windows++;
    fw->cal_converged = true;
    fw->cal_n = 0;
    return true;
}

static void drift_restart(nxf_firmware *fw, int64_t offset_q20)
{
    fw->offset_q20 = offset_q20;
    fw->drift_q50 = fw->rate_lpf_q20 = fw->rem_q50 = fw->hold_ticks = 0;
}

static void drift_update(nxf_firmware *fw, int64_t gyro, int64_t cmd_forward, int64_t r_dot_q28, int64_t psi_q24)
{
    const nxf_gains *g = &fw->g;
    int64_t o = fw->offset_q20, rl = fw->rate_lpf_q20, dref, dq = fw->drift_q50, inc, step;
    bool hold;

    rl += nxf_rshr((nxf_shl(gyro, 20) - o - rl) * g->drift_rate_lpf_k_q30, 30);
    fw->rate_lpf_q20 = rl;
    dref = cmd_forward * g->rdot_per_cmd_q28 - r_dot_q28;
    if (dref > g->drift_hold_rdot_q28 || dref < -g->drift_hold_rdot_q28) {
        int64_t held = fw->hold_ticks;
        if (held <= g->drift_hold_max_ticks) {
            fw->hold_ticks = ++held;
        }
        hold = held <= g->drift_hold_max_ticks;
    } else {
        fw->hold_ticks = 0;
        hold = false;
    }
    if (hold) {
        inc = dq + fw->rem_q50;
    } else {
        int64_t clip = g->drift_rate_clip_q20;
        if (rl > clip) {
            rl = clip;
        } else if (rl < -clip) {
            rl = -clip;
        }
        inc = rl * g->drift_rate_k_q30 + psi_q24 * g->drift_psi_k_q30 + dq + fw->rem_q50;
        dq += nxf_rshr(psi_q24 * g->drift_ramp_k_q36, 10);
        fw->drift_q50 = track(fw, NXF_GYRO_DRIFT_Q50, dq);
    }
    step = nxf_rshr(inc, 30);
    fw->rem_q50 = inc - nxf_shl(step, 30);
    fw->offset_q20 = track(fw, NXF_GYRO_OFFSET_Q20, o + step);
}

/* ------------------------------------------------------------------------------------------ mode machine (firmware.py) */

static void fall(nxf_firmware *fw, int32_t code, int64_t a)
{
    fw->still_run = 0;
    fw->at_rest = false;
    fw->rotated = false;
    transition(fw, NXF_FALLEN, code, a, 0);
}

static void calibrate(nxf_firmware *fw, int64_t gyro)
{
    int64_t offset;
    if (calibration_add(fw, gyro, &offset)) {
        drift_restart(fw, offset);
        core_reset(fw);
        fw->motor_l_deg = fw->motor_r_deg = 0;
        fw->sat_run = 0;
        transition(fw, NXF_BALANCING, NXF_EV_CALIBRATED, offset, fw->g.calib_window_ticks);
    }
}

static void fallen(nxf_firmware *fw, int64_t gyro)
{
    const nxf_gains *g = &fw->g;
    int64_t rate = nxf_shl(gyro, 20) - fw->offset_q20;
    int64_t psi = track(fw, NXF_PSI_Q24, fw->psi_q24 + nxf_rshr(rate * g->psi_per_count_tick_q36, 32));
    fw->psi_q24 = psi;
    if (rate >= -g->standup_still_q20 && rate <= g->standup_still_q20) {
        fw->still_run++;
    } else {
        fw->still_run = 0;
    }
    if (fw->still_run >= g->standup_still_ticks) {
        if (fw->rotated) {
            calibration_restart(fw);
            transition(fw, NXF_CALIBRATING, NXF_EV_STOOD_UP, 0, 0);
        } else {
            fw->at_rest = true;
            fw->rest_psi_q24 = psi;
        }
    } else if (fw->at_rest) {
        int64_t d = psi - fw->rest_psi_q24;
        if (d >= g->standup_rotation_q24 || d <= -g->standup_rotation_q24) {
            fw->rotated = true;
        }
    }
}

static void on_stale(nxf_firmware *fw, int64_t tick)
{
    fw->stale_ticks++;
    fw->stale_run++;
    if (fw->stale_run == 1) {
        fw->stale_episodes++;
        event(fw, tick, fw->mode, fw->mode, NXF_EV_LINK_STALE, 0, 0);
    }
    if (fw->mode == NXF_CALIBRATING) {
        calibration_restart(fw);
    }
    fw->still_run = 0;
}

static void on_fresh(nxf_firmware *fw, int64_t tick)
{
    int64_t run = fw->stale_run, psi = fw->psi_q24;
    fw->stale_run = 0;
    if (fw->mode != NXF_BALANCING) {
        event(fw, tick, fw->mode, fw->mode, NXF_EV_LINK_FRESH, run, 0);
        return;
    }
    if (run > fw->g.stale_max_ticks) {
        fall(fw, NXF_EV_FALL_STALE_LONG, run);
    } else if (psi > fw->g.fall_psi_q24 || psi < -fw->g.fall_psi_q24) {
        fall(fw, NXF_EV_FALL_STALE_PSI, 0);
    } else {
        event(fw, tick, NXF_BALANCING, NXF_BALANCING, NXF_EV_LINK_RESUMED, run, 0);
    }
}

static int64_t episode(nxf_firmware *fw, int64_t tick, int32_t on, int32_t bit, int64_t run)
{
    if (on) {
        if (run == 0) {
            event(fw, tick, fw->mode, fw->mode, NXF_EV_FAULT_ON, bit, 0);
        }
        return run + 1;
    }
    if (run) {
        event(fw, tick, fw->mode, fw->mode, NXF_EV_FAULT_CLEAR, bit, run);
    }
    return 0;
}

static void sensor_fault_stop(nxf_firmware *fw, int32_t bit, int64_t run)
{
    fw->watch_hold_ticks = NXF_SENSOR_FAULT_SETTLE_TICKS;
    transition(fw, NXF_FALLEN, NXF_EV_FAULT_STOP, bit, run);
}

static int32_t device_faults(nxf_firmware *fw, int64_t tick, int32_t status)
{
    int64_t gyro_run, enc_run, off_run, was_off;
    int32_t bits = status & TICK_FAULTS;
    fw->gyro_fault_run = gyro_run = episode(fw, tick, status & NXF_GYRO_FAULT, NXF_GYRO_FAULT, fw->gyro_fault_run);
    fw->encoder_fault_run = enc_run = episode(fw, tick, status & NXF_ENCODER_FAULT, NXF_ENCODER_FAULT, fw->encoder_fault_run);
    was_off = fw->motors_off_run;
    fw->motors_off_run = off_run = episode(fw, tick, status & NXF_MOTORS_DISABLED, NXF_MOTORS_DISABLED, was_off);
    if (fw->mode == NXF_BALANCING) {
        if (was_off && !off_run) {
            fw->theta_ref_q32 = nxf_shl(fw->theta_q16, 16); /* the robot may have rolled while its motors were off */
        }
        if (gyro_run > NXF_SENSOR_FAULT_MAX_TICKS) {
            sensor_fault_stop(fw, NXF_GYRO_FAULT, gyro_run);
        } else if (enc_run > NXF_SENSOR_FAULT_MAX_TICKS) {
            sensor_fault_stop(fw, NXF_ENCODER_FAULT, enc_run);
        }
    } else if (fw->mode == NXF_CALIBRATING) {
        if (bits) {
            calibration_restart(fw);
        }
    } else if (fw->mode == NXF_FALLEN && (bits & NXF_GYRO_FAULT)) {
        fw->watch_hold_ticks = NXF_SENSOR_FAULT_SETTLE_TICKS;
    }
    fw->status_active = gyro_run || enc_run || off_run || fw->standstill;
    return bits;
}

static void hold_stand_up_watch(nxf_firmware *fw, int64_t tick)
{
    fw->still_run = 0;
    fw->at_rest = false;
    fw->rotated = false;
    if (--fw->watch_hold_ticks == 0) {
        event(fw, tick, NXF_FALLEN, NXF_FALLEN, NXF_EV_WATCH_ON, 0, 0);
    }
}

/* the fall checks after a balance step; true if the robot fell (PWM 0) */
static bool fall_checks(nxf_firmware *fw, bool motors_off)
{
    const nxf_gains *g = &fw->g;
    if (fw->psi_q24 > g->fall_psi_q24 || fw->psi_q24 < -g->fall_psi_q24) {
        fall(fw, NXF_EV_FALL_PSI, 0);
        return true;
    }
    if (motors_off) {
        fw->sat_run = 0;
    } else if (fw->u_q16 >= PWM_MAX_Q16 || fw->u_q16 <= -PWM_MAX_Q16) {
        if (++fw->sat_run >= g->fall_saturation_ticks) {
            fall(fw, NXF_EV_FALL_SATURATED, 0);
            return true;
        }
    } else {
        fw->sat_run = 0;
    }
    return false;
}

static void balance_degraded(nxf_firmware *fw, int32_t bits, int64_t fwd, int64_t turn, int64_t gyro, int64_t *pwm_l, int64_t *pwm_r)
{
    bool off = (bits & NXF_MOTORS_DISABLED) != 0;
    int64_t e = fw->e_q32, tref = fw->theta_ref_q32, r = fw->r_dot_q28;
    core_step(fw, fwd, turn, gyro, fw->offset_q20, fw->motor_l_deg, fw->motor_r_deg, fw->vmax_q16, pwm_l, pwm_r);
    if (off) {
        fw->e_q32 = e;
        fw->theta_ref_q32 = tref;
        fw->r_dot_q28 = r;
        *pwm_l = *pwm_r = 0;
    } else if (!(bits & NXF_GYRO_FAULT)) {
        drift_update(fw, gyro, fwd, fw->r_dot_q28, fw->psi_q24);
    }
    if (fall_checks(fw, off)) {
        *pwm_l = *pwm_r = 0;
    }
}

static void battery_low(nxf_firmware *fw, int64_t tick, int64_t battery_mv, bool low)
{
    int32_t mode = fw->mode;
    int64_t held;
    if (low) {
        if (fw->low_since < 0) {
            fw->low_since = tick;
            event(fw, tick, mode, mode, NXF_EV_BATTERY_LOW_ON, battery_mv, 0);
        }
        fw->low_last = tick;
    } else if (tick - fw->low_last >= NXF_BATTERY_LOW_CLEAR_TICKS) {
        event(fw, tick, mode, mode, NXF_EV_BATTERY_LOW_CLEAR, tick - fw->low_last, 0);
        fw->low_since = -1;
        return;
    }
    held = tick - fw->low_since;
    if (mode == NXF_STOPPED) {
        return;
    }
    if (held >= NXF_BATTERY_LOW_STOP_TICKS) {
        transition(fw, NXF_STOPPED, NXF_EV_BATTERY_LOW_STOP, held, 0);
    } else if (held >= NXF_BATTERY_LOW_STANDSTILL_TICKS && !fw->standstill) {
        fw->standstill = fw->status_active = true;
        event(fw, tick, mode, mode, NXF_EV_BATTERY_LOW_STANDSTILL, held, 0);
    }
}

/* ------------------------------------------------------------------------------------------ the scheduler */

void nxf_init(nxf_firmware *fw, const nxf_gains *g)
{
    memset(fw, 0, sizeof *fw);
    fw->g = *g;
    slot_init(fw, NXF_GYRO_RATE_Q20, I32_MIN_, I32_MAX_);
    slot_init(fw, NXF_PSI_Q24, I32_MIN_, I32_MAX_);
    slot_init(fw, NXF_PSI_DOT_Q16, I32_MIN_, I32_MAX_);
    slot_init(fw, NXF_THETA_Q16, I32_MIN_, I32_MAX_);
    slot_init(fw, NXF_THETA_LPF_Q16, I32_MIN_, I32_MAX_);
    slot_init(fw, NXF_THETA_DOT_Q16, I32_MIN_, I32_MAX_);
    slot_init(fw, NXF_R_DOT_Q28, I32_MIN_, I32_MAX_);
    slot_init(fw, NXF_THETA_REF_Q32, INT64_MIN, INT64_MAX);
    slot_init(fw, NXF_THETA_ERR_Q16, I32_MIN_, I32_MAX_);
    slot_init(fw, NXF_E_Q32, INT64_MIN, INT64_MAX);
    slot_init(fw, NXF_E_Q16, I32_MIN_, I32_MAX_);
    slot_init(fw, NXF_V_DEMAND_Q32, -ACC_LIMIT, ACC_LIMIT);
    slot_init(fw, NXF_U_Q16, I32_MIN_, I32_MAX_);
    slot_init(fw, NXF_GYRO_OFFSET_Q20, 0, GYRO_MAX_Q20);
    slot_init(fw, NXF_MOTOR_L_DEG, I32_MIN_, I32_MAX_);
    slot_init(fw, NXF_MOTOR_R_DEG, I32_MIN_, I32_MAX_);
    slot_init(fw, NXF_BATTERY_MV_Q16, nxf_shl(g->battery_floor_mv, 16), nxf_shl(g->battery_ceiling_mv, 16));
    slot_init(fw, NXF_VMAX_Q16, I32_MIN_, I32_MAX_);
    slot_init(fw, NXF_GYRO_DRIFT_Q50, -DRIFT_LIMIT_Q50, DRIFT_LIMIT_Q50);
    fw->vmax_q16 = (int64_t)1 << 16;
    fw->mode = NXF_CALIBRATING;
    fw->low_since = -1;
    fw->low_last = -1;
}

void nxf_balance(nxf_firmware *fw, const nxf_sample *s, const nxf_command *c)
{
    const nxf_gains *g = &fw->g;
    int64_t tick = fw->tick, pwm_l = 0, pwm_r = 0;
    int32_t status = s->status;

    fw->n_events = 0;
    fw->sample = *s;
    if (c->stop && fw->mode != NXF_STOPPED) {
        transition(fw, NXF_STOPPED, NXF_EV_STOP_REQUESTED, 0, 0);
    }
    if (status & NXF_LINK_STALE) {
        on_stale(fw, tick);
    } else {
        int64_t gyro = s->gyro_adc, enc_l = s->enc_l_deg, enc_r = s->enc_r_deg, fwd = c->forward, turn = c->turn;
        int32_t bits = 0;
        if (fw->stale_run) {
            on_fresh(fw, tick);
        }
        if ((status & TICK_FAULTS) || fw->status_active) { /* rare: a device fault, or the end of one, or a battery standstill */
            bits = device_faults(fw, tick, status);
            if (bits & NXF_GYRO_FAULT) {
                gyro = nxf_rshr(fw->offset_q20, 20);
            }
            if (bits & NXF_ENCODER_FAULT) {
                enc_l = fw->enc_l;
                enc_r = fw->enc_r;
            }
            if (fw->standstill) {
                fwd = turn = 0;
            }
        }
        if (fw->mode == NXF_BALANCING) {
            encoders_unwrap(fw, enc_l, enc_r);
            if (bits) {
                balance_degraded(fw, bits, fwd, turn, gyro, &pwm_l, &pwm_r);
            } else {
                core_step(fw, fwd, turn, gyro, fw->offset_q20, fw->motor_l_deg, fw->motor_r_deg, fw->vmax_q16, &pwm_l, &pwm_r);
                drift_update(fw, gyro, fwd, fw->r_dot_q28, fw->psi_q24);
                if (fall_checks(fw, false)) {
                    pwm_l = pwm_r = 0;
                }
            }
        } else {
            fw->enc_l = enc_l;
            fw->enc_r = enc_r;
            if (fw->mode == NXF_CALIBRATING) {
                if (!bits) {
                    calibrate(fw, gyro);
                }
            } else if (fw->mode == NXF_FALLEN) {
                if (fw->watch_hold_ticks) {
                    hold_stand_up_watch(fw, tick);
                } else {
                    fallen(fw, gyro);
                }
            }
        }
    }
    fw->pwm_l = pwm_l;
    fw->pwm_r = pwm_r;
    fw->supervisor_due = tick % g->supervisor_period_ticks == 0;
}

void nxf_balance_args(nxf_firmware *fw, int32_t gyro_adc, int32_t enc_l_deg, int32_t enc_r_deg, int32_t battery_mv, int32_t status,
                      int32_t forward, int32_t turn, int32_t stop)
{
    nxf_sample s;
    nxf_command c;
    s.gyro_adc = gyro_adc;
    s.enc_l_deg = enc_l_deg;
    s.enc_r_deg = enc_r_deg;
    s.battery_mv = battery_mv;
    s.status = status;
    c.forward = forward;
    c.turn = turn;
    c.stop = stop;
    nxf_balance(fw, &s, &c);
}

bool nxf_supervisor_due(const nxf_firmware *fw)
{
    return fw->supervisor_due;
}

void nxf_supervise(nxf_firmware *fw)
{
    const nxf_gains *g = &fw->g;
    int64_t tick = fw->tick, battery_mv = fw->sample.battery_mv;
    int32_t status = fw->sample.status;
    if (status & NXF_LINK_STALE) {
        return;
    }
    if (battery_update(fw, battery_mv) < nxf_shl(g->battery_cutoff_mv, 16)) {
        fw->low_runs++;
        if (fw->low_runs >= g->battery_cutoff_runs && fw->mode != NXF_STOPPED) {
            transition(fw, NXF_STOPPED, NXF_EV_BATTERY_CUTOFF, fw->low_runs, 0);
        }
    } else {
        fw->low_runs = 0;
    }
    if ((status & NXF_BATTERY_LOW) || fw->low_since >= 0) {
        battery_low(fw, tick, battery_mv, (status & NXF_BATTERY_LOW) != 0);
    }
}

/* nxf_finish's first NXF_OUT_STATE outputs (the ActuatorCommand and the overruns) of fw into out[0], out[stride], .. */
static void outputs_command(const nxf_firmware *fw, int64_t *out, int64_t stride)
{
    out[NXF_OUT_PWM_L * stride] = fw->pwm_l;
    out[NXF_OUT_PWM_R * stride] = fw->pwm_r;
    out[NXF_OUT_MODE * stride] = fw->mode;
    out[NXF_OUT_OVERRUNS * stride] = fw->overruns;
}

/* nxf_finish's outputs of fw into out[0], out[stride], .. out[(NXF_N_OUT - 1) * stride] (stride n: one column of n members' rows) */
static void outputs(const nxf_firmware *fw, int64_t *out, int64_t stride)
{
    int64_t *st = out + NXF_OUT_STATE * stride;
    outputs_command(fw, out, stride);
    st[0 * stride] = fw->offset_q20;
    st[1 * stride] = fw->drift_q50;
    st[2 * stride] = fw->psi_q24;
    st[3 * stride] = fw->psi_dot_q16;
    st[4 * stride] = fw->theta_q16;
    st[5 * stride] = fw->theta_lpf_q16;
    st[6 * stride] = fw->theta_dot_q16;
    st[7 * stride] = fw->theta_ref_q32;
    st[8 * stride] = fw->r_dot_q28;
    st[9 * stride] = fw->e_q32;
    st[10 * stride] = fw->battery_mv_q16;
    st[11 * stride] = fw->u_q16;
    st[12 * stride] = fw->saturations;
}

int32_t nxf_finish(nxf_firmware *fw, int64_t balance_us, int64_t supervisor_us, int64_t *out)
{
    if (balance_us > fw->g.balance_deadline_us) {
        fw->overruns++;
    }
    if (fw->supervisor_due) {
        if (supervisor_us > fw->g.supervisor_deadline_us) {
            fw->overruns++;
        }
        if (fw->mode != NXF_BALANCING) {
            fw->pwm_l = fw->pwm_r = 0;
        }
    }
    fw->tick++;
    if (out) {
        outputs(fw, out, 1);
    }
    return fw->n_events;
}

void nxf_tick(nxf_firmware *fw, const nxf_sample *s, const nxf_command *c, int64_t (*now_us)(void *ctx), void *ctx, int64_t *out)
{
    int64_t t0 = now_us(ctx), t1, supervisor_us = 0;
    nxf_balance(fw, s, c);
    t1 = now_us(ctx);
    if (fw->supervisor_due) {
        nxf_supervise(fw);
        supervisor_us = now_us(ctx) - t1;
    }
    nxf_finish(fw, t1 - t0, supervisor_us, out);
}
