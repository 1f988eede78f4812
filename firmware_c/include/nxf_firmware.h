/* The NXTway-GS firmware in C99: the twin of firmware_py, bit for bit (docs/firmware.md, "The C twin").
 *
 * Integers only (int32_t, int64_t), no heap, nothing from libc beyond <stdint.h>, <stdbool.h> and <string.h>.
 * All state lives in one nxf_firmware the caller owns; the HAL stays on the caller's side: a tick is
 *   nxf_balance()      after reading the sample and the command (the stop request and the balance task),
 *   nxf_supervise()    when nxf_supervisor_due() (the supervisor task),
 *   nxf_finish()       with the two tasks' measured times (overruns, the PWM, the tick count, the outputs),
 * or nxf_tick() with a clock callback, which does the three.
 * Events carry a code and integer arguments; their text is made by the caller (firmware_c/firmware.py).
 */
#ifndef NXF_FIRMWARE_H
#define NXF_FIRMWARE_H

#include <stdbool.h>
#include <stdint.h>

#define NXF_VERSION "1.4.0" /* firmware_py.config.FIRMWARE_VERSION this twin implements */

/* Modes (firmware_py.records.Mode) and status bits (StatusFlag) */
enum { NXF_CALIBRATING = 0, NXF_BALANCING = 1, NXF_FALLEN = 2, NXF_STOPPED = 3 };
enum { NXF_GYRO_FAULT = 1, NXF_ENCODER_FAULT = 2, NXF_BATTERY_LOW = 4, NXF_MOTORS_DISABLED = 8, NXF_LINK_STALE = 16 };

/* firmware_py.device_status, in 4 ms ticks */
#define NXF_TICKS_PER_S 250
#define NXF_SENSOR_FAULT_MAX_TICKS 5
#define NXF_SENSOR_FAULT_SETTLE_TICKS (2 * NXF_TICKS_PER_S)
#define NXF_BATTERY_LOW_CLEAR_TICKS NXF_TICKS_PER_S
#define NXF_BATTERY_LOW_STANDSTILL_TICKS (2 * NXF_TICKS_PER_S)
#define NXF_BATTERY_LOW_STOP_TICKS (5 * NXF_TICKS_PER_S)

/* The constants the per-tick code uses: firmware_py.gains.FixedGains, field for field, made at configuration time. */
typedef struct {
    int64_t kf0_q16, kf1_q16, kf2_q16, kf3_q16, ki_q16;
    int64_t turn_per_cmd_q16, rdot_per_cmd_q28, one_minus_ar_q30, one_minus_ad_q30, thetadot_gain_q20;
    int64_t deg2rad_q30, psi_per_count_tick_q36, dt_q34, dt_q36;
    int64_t battery_gain_q30, battery_offset_q16, battery_k_q30;
    int64_t drift_rate_k_q30, drift_rate_clip_q20, drift_rate_lpf_k_q30, drift_psi_k_q30, drift_hold_rdot_q28;
    int64_t drift_hold_max_ticks, drift_ramp_k_q36;
    int64_t battery_floor_mv, battery_ceiling_mv, battery_cutoff_mv, battery_cutoff_runs;
    int64_t calib_window_ticks, calib_max_spread_counts;
    int64_t fall_psi_q24, fall_saturation_ticks, standup_rotation_q24, standup_still_q20, standup_still_ticks;
    int64_t stale_max_ticks, supervisor_period_ticks, balance_deadline_us, supervisor_deadline_us;
} nxf_gains;

/* One tick's inputs (SensorSample without its device time, DriveCommand), in their record ranges. */
typedef struct {
    int32_t gyro_adc;   /* 0..1023 */
    int32_t enc_l_deg;  /* signed 32-bit counter */
    int32_t enc_r_deg;
    int32_t battery_mv; /* 0..65535 */
    int32_t status;     /* StatusFlag bits */
} nxf_sample;

typedef struct {
    int32_t forward; /* -100..100 */
    int32_t turn;    /* -100..100 */
    int32_t stop;    /* 0 or 1 */
} nxf_command;

/* The range tracker's variables, in firmware_py's declaration order (RangeTracker.report()). */
enum {
    NXF_GYRO_RATE_Q20, NXF_PSI_Q24, NXF_PSI_DOT_Q16, NXF_THETA_Q16, NXF_THETA_LPF_Q16, NXF_THETA_DOT_Q16, NXF_R_DOT_Q28,
    NXF_THETA_REF_Q32, NXF_THETA_ERR_Q16, NXF_E_Q32, NXF_E_Q16, NXF_V_DEMAND_Q32, NXF_U_Q16,
    NXF_GYRO_OFFSET_Q20, NXF_MOTOR_L_DEG, NXF_MOTOR_R_DEG, NXF_BATTERY_MV_Q16, NXF_VMAX_Q16, NXF_GYRO_DRIFT_Q50,
    NXF_N_SLOTS
};

typedef struct {
    int64_t lo, hi;  /* declared range */
    int64_t mn, mx;  /* seen range: empty (mn > mx) until the first value */
    int64_t sat;     /* saturations */
} nxf_slot;

/* Event codes; the reason texts are firmware_py's (firmware_c/firmware.py makes them from code, a and b). */
enum {
    NXF_EV_STOP_REQUESTED = 1,    /* "stop requested" */
    NXF_EV_CALIBRATED,            /* a = offset_q20, b = window ticks */
    NXF_EV_FALL_PSI,              /* fallen: pitch estimate beyond fall_psi_deg */
    NXF_EV_FALL_SATURATED,        /* fallen: balancing PWM demand saturated */
    NXF_EV_STOOD_UP,
    NXF_EV_LINK_STALE,
    NXF_EV_LINK_FRESH,            /* a = stale run (not balancing) */
    NXF_EV_FALL_STALE_LONG,       /* a = stale run */
    NXF_EV_FALL_STALE_PSI,
    NXF_EV_LINK_RESUMED,          /* a = stale run */
    NXF_EV_FAULT_ON,              /* a = status bit */
    NXF_EV_FAULT_CLEAR,           /* a = status bit, b = run */
    NXF_EV_FAULT_STOP,            /* a = status bit, b = run */
    NXF_EV_WATCH_ON,
    NXF_EV_BATTERY_CUTOFF,        /* a = supervisor runs below the cutoff */
    NXF_EV_BATTERY_LOW_ON,        /* a = reading in mV */
    NXF_EV_BATTERY_LOW_CLEAR,     /* a = ticks clear */
    NXF_EV_BATTERY_LOW_STOP,      /* a = ticks held */
    NXF_EV_BATTERY_LOW_STANDSTILL /* a = ticks held */
};

typedef struct {
    int64_t tick;
    int32_t from_mode, to_mode, code;
    int64_t a, b;
} nxf_event;

#define NXF_MAX_EVENTS 16 /* a tick makes at most 10: stop, link, three fault episodes, two in the mode step, three in the supervisor */

/* What nxf_finish() writes: the ActuatorCommand, TaskTiming.overruns and the ControllerState, in record order. */
enum { NXF_OUT_PWM_L, NXF_OUT_PWM_R, NXF_OUT_MODE, NXF_OUT_OVERRUNS, NXF_OUT_STATE, NXF_N_OUT = NXF_OUT_STATE + 13 };

typedef struct {
    nxf_gains g;
    nxf_slot slots[NXF_N_SLOTS];
    int64_t saturations; /* over all slots */

    /* balance core (BalanceCore) */
    int64_t psi_q24, psi_dot_q16, theta_q16, theta_lpf_q16, theta_dot_q16, r_dot_q28, theta_ref_q32, e_q32, u_q16;
    /* encoders */
    int64_t enc_l, enc_r, motor_l_deg, motor_r_deg;
    /* battery */
    int64_t battery_mv_q16, vmax_q16;
    /* drift tracker */
    int64_t offset_q20, drift_q50, rate_lpf_q20, rem_q50, hold_ticks;
    /* calibration */
    int64_t cal_n, cal_sum, cal_min, cal_max, cal_restarts, cal_windows, cal_offset_q20;
    bool cal_converged;
    /* scheduler and mode machine */
    int32_t mode;
    int64_t tick, overruns;
    int64_t low_runs, sat_run, still_run, rest_psi_q24;
    bool at_rest, rotated;
    int64_t stale_run, stale_ticks, stale_episodes;
    int64_t gyro_fault_run, encoder_fault_run, motors_off_run, watch_hold_ticks, low_since, low_last;
    bool status_active, standstill;
    /* this tick */
    nxf_sample sample;
    int64_t pwm_l, pwm_r;
    bool supervisor_due;
    int32_t n_events;
    nxf_event events[NXF_MAX_EVENTS];
} nxf_firmware;

/* Start (or restart) a firmware with these constants: firmware_py's Firmware(config) with FixedGains.from_config(config). */
void nxf_init(nxf_firmware *fw, const nxf_gains *g);
/* The start of a tick: the events of the last tick dropped, the stop request, the balance task. */
void nxf_balance(nxf_firmware *fw, const nxf_sample *s, const nxf_command *c);
/* nxf_balance with the inputs as arguments (one call from Python through cffi). */
void nxf_balance_args(nxf_firmware *fw, int32_t gyro_adc, int32_t enc_l_deg, int32_t enc_r_deg, int32_t battery_mv, int32_t status,
                      int32_t forward, int32_t turn, int32_t stop);
/* Whether this tick runs the supervisor task (every supervisor_period_ticks, tick 0 included). */
bool nxf_supervisor_due(const nxf_firmware *fw);
/* The supervisor task (call only when due): nothing on a stale tick. */
void nxf_supervise(nxf_firmware *fw);
/* The end of a tick: overruns from the tasks' times (supervisor_us: 0 if it did not run), the PWM, the tick count;
   out (may be NULL) receives NXF_N_OUT values; returns the number of events this tick (fw->events). */
int32_t nxf_finish(nxf_firmware *fw, int64_t balance_us, int64_t supervisor_us, int64_t *out);
/* A whole tick with a clock (microseconds) for the task times; out as for nxf_finish. */
void nxf_tick(nxf_firmware *fw, const nxf_sample *s, const nxf_command *c, int64_t (*now_us)(void *ctx), void *ctx, int64_t *out);

#endif
