/* A host driver for the C firmware: reads a stream on stdin, runs it, prints every tick's outputs (for the sanitizer test).
 *
 *   G v0 .. v38          the nxf_gains fields in declaration order; (re)starts the firmware
 *   T gyro enc_l enc_r battery status forward turn stop balance_us supervisor_us
 *                        one tick: prints  O pwm_l pwm_r mode overruns <13 ControllerState fields>  then  V tick from to code a b  per event
 *   A e_q32 theta_ref_q32 psi_q24   overwrite the two int64 accumulators and the pitch (to reach int64's end in a short stream)
 *   R                    prints  S lo hi mn mx sat  per range slot
 *
 * Built with -DNXF_PIL_SYSTICK for a Cortex-M3 board under QEMU (processor-in-the-loop, firmware_c/test/pil/), it also
 * prints  K empty nop1000  at the start (SysTick counts of an empty interval and of 1000 nop instructions, to turn
 * counts into instructions) and  C counts  after each tick's O line (nxf_balance to nxf_finish, the supervisor included).
 */
#include <stdio.h>
#include <string.h>

#include "nxf_firmware.h"

#define N_GAINS ((int)(sizeof(nxf_gains) / sizeof(int64_t)))

static nxf_firmware fw;

#ifdef NXF_PIL_SYSTICK
#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)
#define ELAPSED(start, end) (((start) - (end)) & 0xFFFFFFu) /* SysTick counts down, 24 bits */
static uint32_t systick(void)
{
    return SYST_CVR;
}
#endif

int main(void)
{
    char op[4];
#ifdef NXF_PIL_SYSTICK
    uint32_t t0, t1, t2;
    SYST_RVR = 0xFFFFFFu;
    SYST_CVR = 0u;
    SYST_CSR = 5u; /* enabled, processor clock, no interrupt */
    t0 = systick();
    t1 = systick();
    __asm__ volatile(".rept 1000\n\tnop\n\t.endr");
    t2 = systick();
    printf("K %lu %lu\n", (unsigned long)ELAPSED(t0, t1), (unsigned long)ELAPSED(t1, t2));
#endif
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
#ifdef NXF_PIL_SYSTICK
            t0 = systick();
#endif
            nxf_balance(&fw, &s, &c);
            if (nxf_supervisor_due(&fw)) {
                nxf_supervise(&fw);
            } else {
                x[9] = 0;
            }
            nxf_finish(&fw, (int64_t)x[8], (int64_t)x[9], out);
#ifdef NXF_PIL_SYSTICK
            t1 = systick();
#endif
            printf("O");
            for (i = 0; i < NXF_N_OUT; i++) {
                printf(" %lld", (long long)out[i]);
            }
            printf("\n");
#ifdef NXF_PIL_SYSTICK
            printf("C %lu\n", (unsigned long)ELAPSED(t0, t1));
#endif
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
