/* A minimal image for the NXT's processor (AT91SAM7S256: ARM7TDMI, Thumb, no FPU): the firmware and a 4 ms loop
 * around nxf_tick, its inputs and clock in RAM where a HAL would put them. Linked only to check what the firmware
 * pulls in (no floating-point helper) and to report its flash and RAM bytes (tests/test_firmware_c.py). */
#include "nxf_firmware.h"

static nxf_firmware fw;
static nxf_gains gains; /* the host's FixedGains, written before the start */
static volatile nxf_sample sample;
static volatile nxf_command command;
static volatile int64_t clock_us;
static int64_t out[NXF_N_OUT];

static int64_t now_us(void *ctx)
{
    (void)ctx;
    return clock_us;
}

int main(void)
{
    nxf_init(&fw, &gains);
    for (;;) {
        nxf_sample s;
        nxf_command c;
        s.gyro_adc = sample.gyro_adc;
        s.enc_l_deg = sample.enc_l_deg;
        s.enc_r_deg = sample.enc_r_deg;
        s.battery_mv = sample.battery_mv;
        s.status = sample.status;
        c.forward = command.forward;
        c.turn = command.turn;
        c.stop = command.stop;
        nxf_tick(&fw, &s, &c, now_us, 0, out);
    }
}
