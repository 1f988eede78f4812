/* A simulated NXTway-GS for the example device: the seed's equations of motion (RK4), battery and NXT sensors. */
#ifndef NXD_EXAMPLE_PLANT_H
#define NXD_EXAMPLE_PLANT_H

#include <stdbool.h>
#include <stdint.h>

#include "nxtway_device.h"

typedef struct {
    double theta_rad, psi_rad, theta_dot_rad_s, psi_dot_rad_s, phi_rad, phi_dot_rad_s;
    double v_l_v, v_r_v, i_l_a, i_r_a;
    double charge_mah, current_a;    /* battery */
    bool fallen, held;
    uint32_t time_us;
    uint64_t rng;                    /* sensor noise: one seeded stream */
    double max_abs_psi_rad;          /* once released */
} plant;

/* The robot held upright and still by an operator, battery full, noise seeded with `seed`. */
void plant_init(plant *p, uint64_t seed);

/* One 4 ms tick under PWM duties (saturated to -100..100). */
void plant_step(plant *p, int pwm_l, int pwm_r);

/* The operator lets go (the firmware is balancing). */
void plant_release(plant *p);

/* What the NXT reads now: gyro ADC, encoder degrees, battery mV and the BATTERY_LOW bit. */
void plant_read(plant *p, nxd_sensor *out);

#endif
