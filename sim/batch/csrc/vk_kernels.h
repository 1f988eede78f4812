/* The vector engine's C kernels: one call advances every member of a chunk (sweep/vector/ckernel.py builds and loads them).
 *
 * vk_body_step is plant.body.Body.step() for n members, element by element in the scalar code's operation order, IEEE
 * doubles, plant.trig's sin/cos (plant/csrc/nx_trig.h) and sqrt: bit for bit what plant/body.py computes (compiled
 * without FMA contraction or reassociation). vk_fw_tick is firmware_c's tick (nxf_balance, nxf_supervise when due, nxf_finish with the SIL
 * clock's 0 us task times) for n members, one nxf_firmware each.
 */
#ifndef VK_KERNELS_H
#define VK_KERNELS_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "nxf_firmware.h"

/* The body state and per-member constants of n members: one double array per plant.body.Body attribute and per
   constant of plant.dynamics.make_model (sweep.vector.plant.ModelConstants). */
typedef struct {
    int64_t n;
    double *theta, *psi, *theta_dot, *psi_dot, *phi, *phi_dot, *x, *y, *v_l, *v_r, *i_l, *i_r;
    const double *torque, *force, *slope;
    bool *fallen;
    const double *e11, *e22, *mlr, *c2, *mgl, *ml2, *two_ml2, *i0, *two_beta, *two_fw, *yaw_damp;
    const double *alpha, *radius, *mgr_total, *hw, *length, *hwa, *kb, *rm, *fall_angle;
} vk_body;

/* plant.body's module constants (and the decays sweep.vector.plant computed from them with Python's math.exp). */
typedef struct {
    double tick_s, vmax_gain, battery_offset_v, fast_rate, lying_angle, lie_omega, lie_decay, stop_decay, stop_gain;
    int64_t substeps, substeps_fast;
} vk_body_consts;

/* Body.step() of every member: PWM (saturated to -100..100) at battery_v [V], held members do not move; power[i] gets
   the motors' electrical power [W]. */
void vk_body_step(const vk_body *b, const vk_body_consts *k, const int64_t *pwm_l, const int64_t *pwm_r,
                  const double *battery_v, const bool *held, double *power);

/* sin and cos of x[i] as the kernels compute them (nx_sincos, as compiled here: checked against plant.trig at load). */
void vk_sincos_as_kernel(int64_t n, const double *x, double *s, double *c);

/* How many doubles wide the loops over members run here: 4 where the processor has AVX2 (vk_wide.h), else 2. */
int vk_lane_doubles(void);

/* The firmware inputs' declared ranges (firmware_py.records: SensorSample, DriveCommand), checked before a tick. */
typedef struct { int64_t lo[8], hi[8]; } vk_fw_bounds;

/* One tick of n firmwares. Inputs: 8 rows of n int64 (gyro_adc, enc_l_deg, enc_r_deg, battery_mv, status, forward, turn,
   stop). Outputs: out, NXF_N_OUT rows of n int64 (nxf_finish's values, row-major: out[r * n + i]), or without state only
   its first NXF_OUT_STATE rows (the ControllerState rows are left as they were); n_events[i] the member's events this tick
   (fw[i].events). Returns -1, or 8 * i + row of the first input outside its range (nothing is ticked then). */
int64_t vk_fw_tick(int64_t n, nxf_firmware *fw, const int64_t *const *in, const vk_fw_bounds *bounds, int64_t *out,
                   int32_t *n_events, bool state);

/* nxf_finish's NXF_N_OUT output rows of n members as their firmwares are now (after their last tick). */
void vk_fw_outputs(int64_t n, const nxf_firmware *fw, int64_t *out);

/* Keep the firmwares where keep[i] (in order, moved to the front); returns how many remain. */
int64_t vk_fw_keep(int64_t n, nxf_firmware *fw, const bool *keep);

/* The sensors of n members (sweep.vector.sensors.VectorSensors): their configuration, fault state and the body they read. */
typedef struct {
    int64_t n;
    const double *offset_counts, *drift_counts_per_s, *counts_per_rad_s, *noise_counts, *reading_noise_mv, *low_mv, *hw;
    const bool *stuck, *has_extra;
    const int64_t *stuck_counts, *glitch_l, *glitch_r, *forced_status;
    const double *psi_dot, *theta, *psi, *phi;
    double rad2deg;
    int64_t battery_low_bit;
} vk_sensors;

/* VectorSensors.read(): out[0..4] get gyro_adc, enc_l_deg, enc_r_deg, battery_mv, status; time_s is time_us * 1e-6;
   extra (NULL: none) the extra gyro noise of the members with has_extra. */
void vk_sensors_read(const vk_sensors *s, double time_s, const double *gyro_noise, const double *extra, const double *battery_v,
                     const double *battery_noise, int64_t *const *out);

/* The batteries of n members (sweep.vector.battery.VectorBattery). */
typedef struct {
    int64_t n;
    const double *initial_mv, *drop_mv_per_mah, *floor_mv, *r_int_ohm, *idle_a, *dip_mv;
    double *charge_mah, *current_a;
} vk_battery;

void vk_battery_terminal_v(const vk_battery *b, double *terminal_v);
void vk_battery_draw(const vk_battery *b, double charge_per_a, const double *power_w, const double *battery_v);

/* The run metrics of n members (sweep.vector.metrics.VectorMetrics): RunMetrics.update() of every member, one tick. */
typedef struct {
    int64_t n, window, balancing_mode;
    int64_t *last_mode, *balancing_ticks, *saturated_ticks, *recent_count, *first_fall_tick, *upright_ticks;
    double *max_abs_psi_rad, *recent_theta; /* recent_theta: window rows of n */
    double *start_psi, *start_theta, *start_phi;
    bool *started, *start_fallen, *start_held;
} vk_metrics;
void vk_metrics_update(const vk_metrics *m, const int64_t *pwm_l, const int64_t *pwm_r, const int64_t *mode, const double *psi,
                       const double *theta, const double *phi, const bool *fallen, const bool *held, int64_t tick);

/* One noise stream: numpy.random.PCG64's state (its 128-bit LCG state and increment, high and low 64 bits). */
typedef struct { uint64_t state_hi, state_lo, inc_hi, inc_lo; } vk_pcg64;

/* Reads numpy's ziggurat tables once (vk_normals does on its first call); 0, or negative if numpy's function is not as
   expected (ckernel's load check calls it, and refuses such a kernel). */
int vk_noise_init(void);

/* out[i]: numpy.random.PCG64(SeedSequence(seeds[i], spawn_key=(child,))), the stream sweep.vector.noise.spawned() seeds, for
   n streams (seeds[i] < 2^63, as scenarios' are); without a SeedSequence and a PCG64 object per stream in Python. */
void vk_pcg64_seeded(int64_t n, const uint64_t *seeds, uint32_t child, vk_pcg64 *out);

/* out[i]: stream i's next standard normal, the value numpy's Generator(PCG64).standard_normal() would draw, for n streams. */
void vk_normals(int64_t n, vk_pcg64 *g, double *out);

/* run_batch's whole tick for every member, for up to max_ticks ticks: the battery's terminal voltage, the sensors (this
   tick's noise drawn from gyro_streams and battery_streams into gyro_noise and battery_noise; no extra gyro noise), the
   firmware, the run metrics on the body as it was when the sensors were read, then the PWM (0 where motors_disabled)
   into the body (held: the operator's hands; nobody is being stood up) and the battery. The caller has made sure that no event, command, member's end or
   stand-up falls in those ticks. Returns the ticks done whole; *status says why it stopped:
   VK_RUN_DONE      all max_ticks done;
   VK_RUN_PARTIAL   tick <returned> has its sensors, firmware and metrics done, and its rest is the caller's: a member has
                    firmware events, or is held and balancing (the operator lets go);
   VK_RUN_STOPPED   the last tick done made a member diverge (diverged[i]) or fall;
   VK_RUN_BAD_INPUT + k   tick <returned> had a firmware input outside its range (k: as vk_fw_tick returns), nothing ticked.
   Each tick's sensors go to sensors (5 rows of n) and at return out (NXF_N_OUT rows of n) holds the last firmware tick's
   outputs; or with record_sensors and record_out (not NULL) every tick's go to their row block t. record_truth (NULL: not kept) gets, in its row block t, the body
   and battery as the tick's sensors read them: VK_TRUTH_N rows of n in the order of the VK_TRUTH_ names. */
enum { VK_RUN_DONE = 0, VK_RUN_PARTIAL = 1, VK_RUN_STOPPED = 2, VK_RUN_BAD_INPUT = 16 };
enum { VK_TRUTH_PSI, VK_TRUTH_PSI_DOT, VK_TRUTH_THETA, VK_TRUTH_THETA_DOT, VK_TRUTH_PHI, VK_TRUTH_PHI_DOT, VK_TRUTH_X, VK_TRUTH_Y,
       VK_TRUTH_V_L, VK_TRUTH_V_R, VK_TRUTH_I_L, VK_TRUTH_I_R, VK_TRUTH_BATTERY_V, VK_TRUTH_N };
typedef struct {
    int64_t n, tick0, tick_us, balancing_mode;
    double max_squares, charge_per_a;
    const vk_body *body;
    const vk_body_consts *body_consts;
    const vk_sensors *sensors_cfg;
    const vk_battery *battery;
    const vk_metrics *metrics;
    nxf_firmware *fw;
    const vk_fw_bounds *bounds;
    const int64_t *forward, *turn, *stop;
    const bool *held, *motors_disabled;
    vk_pcg64 *gyro_streams, *battery_streams;
    double *gyro_noise, *battery_noise;
    int64_t *sensors, *out, *record_sensors, *record_out, *pwm_l, *pwm_r;
    double *record_truth;
    int32_t *n_events;
    double *battery_v, *power;
    bool *diverged, *fallen_before;
} vk_run;
int64_t vk_run_ticks(const vk_run *r, int64_t max_ticks, int64_t *status);

#endif
