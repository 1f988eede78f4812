/* The NXTway-GS plant of plant/body.py, plant/battery.py and plant/sensors.py, with the default parameters of
 * plant/params.py and the default scenario's gyro and battery; doubles are fine here: this is the plant, not the firmware. */
#include <math.h>
#include <string.h>

#include "plant.h"

#define TICK_S 0.004
#define PI 3.14159265358979323846
#define RAD2DEG (180.0 / PI)
/* robot (plant/params.py defaults) */
#define G 9.81
#define M_WHEEL 0.03
#define R 0.04
#define M_BODY 0.6
#define W 0.14
#define D 0.04
#define H 0.144
#define JM 1e-5
#define RM 6.69
#define KB 0.468
#define KT 0.317
#define N_GEAR 1.0
#define FM 0.0022
#define FW 0.0
#define JW (M_WHEEL * R * R / 2.0)
#define L (H / 2.0)
#define JPSI (M_BODY * L * L / 3.0)
#define JPHI (M_BODY * (W * W + D * D) / 12.0)
/* body (plant/body.py) */
#define SUBSTEPS 2
#define SUBSTEPS_FAST 8
#define FAST_RATE_RAD_S 8.0
#define BATTERY_GAIN 0.001089
#define BATTERY_OFFSET_V 0.625
#define FALL_ANGLE_RAD 0.9
#define LYING_ANGLE_RAD 1.35
#define LIE_DOWN_OMEGA_RAD_S 20.0
#define WHEEL_STOP_TAU_S 0.05
/* the default scenario's gyro and battery (nxtway/default_scenario.toml over plant/sensors.py, plant/battery.py) */
#define GYRO_OFFSET_COUNTS 603.4
#define GYRO_DRIFT_COUNTS_PER_S 0.02
#define GYRO_COUNTS_PER_DPS 1.0
#define GYRO_NOISE_COUNTS 0.5
#define BATTERY_INITIAL_MV 8000.0
#define BATTERY_R_INT_OHM 0.5
#define BATTERY_DROP_MV_PER_MAH 1.0
#define BATTERY_NOISE_MV 5.0
#define BATTERY_FLOOR_MV 6000.0
#define BATTERY_IDLE_A 0.060
#define BATTERY_LOW_MV 6500.0

typedef struct { double thdd, psdd, phdd; } accel3;
typedef struct { double u_th, u_ps, u_ph; } inputs3;

static accel3 accel(double psi, double thd, double psd, double phd, inputs3 u)
{
    const double n2jm = N_GEAR * N_GEAR * JM;
    const double e11 = (2 * M_WHEEL + M_BODY) * R * R + 2 * JW + 2 * n2jm;
    const double mlr = M_BODY * L * R, c2 = 2 * n2jm, e22 = M_BODY * L * L + JPSI + 2 * n2jm;
    const double mgl = M_BODY * G * L, ml2 = M_BODY * L * L;
    const double i0 = 0.5 * M_WHEEL * W * W + JPHI + W * W / (2 * R * R) * (JW + n2jm);
    const double hw = W / (2 * R), beta = N_GEAR * KT * KB / RM + FM;
    const double yaw_damp = 2.0 * hw * hw * (beta + FW);
    double s = sin(psi), c = cos(psi);
    double damp = 2.0 * beta * (psd - thd), b = mlr * c - c2;
    double r1 = u.u_th + damp - 2.0 * FW * thd + mlr * psd * psd * s;
    double r2 = u.u_ps - damp + mgl * s + ml2 * phd * phd * s * c;
    double det = e11 * e22 - b * b;
    accel3 a;
    a.thdd = (e22 * r1 - b * r2) / det;
    a.psdd = (e11 * r2 - b * r1) / det;
    a.phdd = (u.u_ph - yaw_damp * phd - 2.0 * ml2 * psd * phd * s * c) / (i0 + ml2 * s * s);
    return a;
}

static void integrate(plant *p, double v_l, double v_r)
{
    const double alpha = N_GEAR * KT / RM, hw = W / (2 * R);
    inputs3 u;
    double th = p->theta_rad, ps = p->psi_rad, td = p->theta_dot_rad_s, pd = p->psi_dot_rad_s;
    double phi = p->phi_rad, fd = p->phi_dot_rad_s, h, h2, h6;
    int n, i;
    u.u_th = alpha * (v_l + v_r);
    u.u_ps = -u.u_th;
    u.u_ph = hw * alpha * (v_r - v_l);
    n = (fabs(pd) < FAST_RATE_RAD_S && fabs(fd) < FAST_RATE_RAD_S) ? SUBSTEPS : SUBSTEPS_FAST;
    h = TICK_S / n;
    h2 = 0.5 * h;
    h6 = h / 6.0;
    for (i = 0; i < n; i++) {
        accel3 a1 = accel(ps, td, pd, fd, u);
        double td2 = td + h2 * a1.thdd, pd2 = pd + h2 * a1.psdd, fd2 = fd + h2 * a1.phdd;
        accel3 a2 = accel(ps + h2 * pd, td2, pd2, fd2, u);
        double td3 = td + h2 * a2.thdd, pd3 = pd + h2 * a2.psdd, fd3 = fd + h2 * a2.phdd;
        accel3 a3 = accel(ps + h2 * pd2, td3, pd3, fd3, u);
        double td4 = td + h * a3.thdd, pd4 = pd + h * a3.psdd, fd4 = fd + h * a3.phdd;
        accel3 a4 = accel(ps + h * pd3, td4, pd4, fd4, u);
        th += h6 * (td + 2.0 * (td2 + td3) + td4);
        ps += h6 * (pd + 2.0 * (pd2 + pd3) + pd4);
        phi += h6 * (fd + 2.0 * (fd2 + fd3) + fd4);
        td += h6 * (a1.thdd + 2.0 * (a2.thdd + a3.thdd) + a4.thdd);
        pd += h6 * (a1.psdd + 2.0 * (a2.psdd + a3.psdd) + a4.psdd);
        fd += h6 * (a1.phdd + 2.0 * (a2.phdd + a3.phdd) + a4.phdd);
    }
    p->theta_rad = th;
    p->psi_rad = ps;
    p->theta_dot_rad_s = td;
    p->psi_dot_rad_s = pd;
    p->phi_rad = phi;
    p->phi_dot_rad_s = fd;
}

/* Critically damped settling onto the floor at the lying angle; the wheels drag to a stop. */
static void lie_down(plant *p)
{
    const double w = LIE_DOWN_OMEGA_RAD_S, target = p->psi_rad < 0 ? -LYING_ANGLE_RAD : LYING_ANGLE_RAD;
    double e0 = p->psi_rad - target, de0 = p->psi_dot_rad_s, b = de0 + w * e0, decay = exp(-w * TICK_S);
    double wdecay = exp(-TICK_S / WHEEL_STOP_TAU_S), gain = WHEEL_STOP_TAU_S * (1.0 - wdecay);
    p->psi_rad = target + (e0 + b * TICK_S) * decay;
    p->psi_dot_rad_s = (de0 - w * b * TICK_S) * decay;
    p->theta_rad += p->theta_dot_rad_s * gain;
    p->phi_rad += p->phi_dot_rad_s * gain;
    p->theta_dot_rad_s *= wdecay;
    p->phi_dot_rad_s *= wdecay;
}

static double battery_v(const plant *p)
{
    double v_oc_mv = BATTERY_INITIAL_MV - BATTERY_DROP_MV_PER_MAH * p->charge_mah, mv;
    if (v_oc_mv < BATTERY_FLOOR_MV)
        v_oc_mv = BATTERY_FLOOR_MV;
    mv = v_oc_mv - BATTERY_R_INT_OHM * p->current_a * 1000.0;
    return mv > 0.0 ? mv * 1e-3 : 0.0;
}

/* A standard normal from the plant's own stream (xorshift64* and Box-Muller). */
static double normal(plant *p)
{
    double u1, u2;
    do {
        p->rng ^= p->rng >> 12;
        p->rng ^= p->rng << 25;
        p->rng ^= p->rng >> 27;
        u1 = (double)((p->rng * 2685821657736338717ull) >> 11) * (1.0 / 9007199254740992.0);
    } while (u1 <= 0.0);
    p->rng ^= p->rng >> 12;
    p->rng ^= p->rng << 25;
    p->rng ^= p->rng >> 27;
    u2 = (double)((p->rng * 2685821657736338717ull) >> 11) * (1.0 / 9007199254740992.0);
    return sqrt(-2.0 * log(u1)) * cos(2.0 * PI * u2);
}

void plant_init(plant *p, uint64_t seed)
{
    memset(p, 0, sizeof *p);
    p->held = true;
    p->current_a = BATTERY_IDLE_A;
    p->rng = seed * 0x9E3779B97F4A7C15ull + 0x2545F4914F6CDD1Dull;
    if (p->rng == 0)
        p->rng = 1;
}

void plant_release(plant *p)
{
    p->held = false;
    p->theta_dot_rad_s = p->phi_dot_rad_s = 0.0;
}

void plant_step(plant *p, int pwm_l, int pwm_r)
{
    const double hw = W / (2 * R);
    double bv = battery_v(p), vmax = BATTERY_GAIN * 1000.0 * bv - BATTERY_OFFSET_V, v_l, v_r, psd_thd, hwp, power, charge;
    pwm_l = pwm_l < -100 ? -100 : pwm_l > 100 ? 100 : pwm_l;
    pwm_r = pwm_r < -100 ? -100 : pwm_r > 100 ? 100 : pwm_r;
    if (vmax < 0.0)
        vmax = 0.0;
    v_l = pwm_l * 0.01 * vmax;
    v_r = pwm_r * 0.01 * vmax;
    if (!p->held) {
        if (p->fallen) {
            lie_down(p);
        } else {
            integrate(p, v_l, v_r);
            if (fabs(p->psi_rad) > p->max_abs_psi_rad)
                p->max_abs_psi_rad = fabs(p->psi_rad);
            if (fabs(p->psi_rad) > FALL_ANGLE_RAD)
                p->fallen = true;
        }
    }
    p->v_l_v = v_l;
    p->v_r_v = v_r;
    psd_thd = p->psi_dot_rad_s - p->theta_dot_rad_s;
    hwp = hw * p->phi_dot_rad_s;
    p->i_l_a = (v_l + KB * (psd_thd + hwp)) / RM;
    p->i_r_a = (v_r + KB * (psd_thd - hwp)) / RM;
    power = v_l * p->i_l_a + v_r * p->i_r_a;
    p->time_us += NXD_PERIOD_US;
    p->current_a = BATTERY_IDLE_A + (bv > 0.1 ? power / bv : 0.0);
    charge = p->charge_mah + p->current_a * (TICK_S / 3.6);
    p->charge_mah = charge > 0.0 ? charge : 0.0;
}

/* floor(x) into int32, wrapping at 32 bits as the NXT's counters do. */
static int32_t wrap32(double x)
{
    double f = floor(x);
    uint32_t u = (uint32_t)(int64_t)fmod(f, 4294967296.0);
    return u <= 0x7FFFFFFFu ? (int32_t)u : -(int32_t)(~u) - 1;
}

void plant_read(plant *p, nxd_sensor *out)
{
    const double hw = W / (2 * R);
    double raw = GYRO_OFFSET_COUNTS + GYRO_DRIFT_COUNTS_PER_S * (p->time_us * 1e-6)
                 + GYRO_COUNTS_PER_DPS * RAD2DEG * p->psi_dot_rad_s + GYRO_NOISE_COUNTS * normal(p);
    double adc = floor(raw + 0.5), motor_deg = (p->theta_rad - p->psi_rad) * RAD2DEG, wheel_deg = hw * p->phi_rad * RAD2DEG;
    double mv = floor(battery_v(p) * 1000.0 + BATTERY_NOISE_MV * normal(p) + 0.5);
    out->gyro_adc = (uint16_t)(adc < 0.0 ? 0.0 : adc > 1023.0 ? 1023.0 : adc);
    out->enc_l_deg = wrap32(motor_deg - wheel_deg);
    out->enc_r_deg = wrap32(motor_deg + wheel_deg);
    out->battery_mv = (uint16_t)(mv < 0.0 ? 0.0 : mv > 65535.0 ? 65535.0 : mv);
    out->status = mv < BATTERY_LOW_MV ? NXD_STATUS_BATTERY_LOW : 0;
}
