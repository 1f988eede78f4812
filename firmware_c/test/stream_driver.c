/* A host driver for the C firmware: reads a stream on stdin, runs it, prints every tick's outputs (for the sanitizer test).
 *
 *   G v0 .. v38          the nxf_gains fields in declaration order; (re)starts the firmware
 *   T gyro enc_l enc_r battery status forward turn stop balance_us supervisor_us
 *                        one tick: prints  O pwm_l pwm_r mode overruns <13 ControllerState fields>  then  V tick from to code a b  per event
 *   A e_q32 theta_ref_q32 psi_q24   overwrite the two int64 accumulators and the pitch (to reach int64's end in a short stream)
 *   R                    prints  S lo hi mn mx sat  per range slot
 */
#include <stdio.h>
#include <string.h>

#include "nxf_firmware.h"

#define N_GAINS ((int)(sizeof(nxf_gains) / sizeof(int64_t)))

static nxf_firmware fw;

int main(void)
{
    char op[4];
    while (scanf("%3s", op) == 1) {
        if (strcmp(op, "G") == 0) {
            nxf_gains g;
            int64_t v[N_GAINS] = {0};
            int i;
            for (i = 0; i < N_GAINS; i++) {
                long long x;
                if (scanf("%lld", &x) != 1) {
                    return 2;
                }
                v[i] = (int64_t)x;
            }
            memcpy(&g, v, sizeof g);
            nxf_init(&fw, &g);
        } else if (strcmp(op, "T") == 0) {
            long long x[10];
            int64_t out[NXF_N_OUT];
            nxf_sample s;
            nxf_command c;
            int i;
            for (i = 0; i < 10; i++) {
                if (scanf("%lld", &x[i]) != 1) {
                    return 2;
                }
            }
            s.gyro_adc = (int32_t)x[0];
            s.enc_l_deg = (int32_t)x[1];
            s.enc_r_deg = (int32_t)x[2];
            s.battery_mv = (int32_t)x[3];
            s.status = (int32_t)x[4];
            c.forward = (int32_t)x[5];
            c.turn = (int32_t)x[6];
            c.stop = (int32_t)x[7];
            nxf_balance(&fw, &s, &c);
            if (nxf_supervisor_due(&fw)) {
                nxf_supervise(&fw);
            } else {
                x[9] = 0;
            }
            nxf_finish(&fw, (int64_t)x[8], (int64_t)x[9], out);
            printf("O");
            for (i = 0; i < NXF_N_OUT; i++) {
                printf(" %lld", (long long)out[i]);
            }
            printf("\n");
            for (i = 0; i < fw.n_events; i++) {
                const nxf_event *e = &fw.events[i];
                printf("V %lld %d %d %d %lld %lld\n", (long long)e->tick, (int)e->from_mode, (int)e->to_mode, (int)e->code, (long long)e->a,
                       (long long)e->b);
            }
        } else if (strcmp(op, "A") == 0) {
            long long e, tref, psi;
            if (scanf("%lld %lld %lld", &e, &tref, &psi) != 3) {
                return 2;
            }
            fw.e_q32 = (int64_t)e;
            fw.theta_ref_q32 = (int64_t)tref;
            fw.psi_q24 = (int64_t)psi;
        } else if (strcmp(op, "R") == 0) {
            int i;
            for (i = 0; i < NXF_N_SLOTS; i++) {
                const nxf_slot *sl = &fw.slots[i];
                printf("S %lld %lld %lld %lld %lld\n", (long long)sl->lo, (long long)sl->hi, (long long)sl->mn, (long long)sl->mx, (long long)sl->sat);
            }
        } else {
            return 2;
        }
    }
    return 0;
}
