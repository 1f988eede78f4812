/* Generated from plant/trig.py by `python -m plant.trig`: do not edit. */
#ifndef NX_TRIG_CONSTS_H
#define NX_TRIG_CONSTS_H
#define NX_TRIG_ROUND_MAGIC (0x1.8000000000000p+52)
#define NX_TRIG_TWO_OVER_PI (0x1.45f306dc9c883p-1)
#define NX_TRIG_PIO2_1 (0x1.921fb54400000p+0)
#define NX_TRIG_PIO2_2 (0x1.0b4611a600000p-34)
#define NX_TRIG_PIO2_3 (0x1.3198a2e037073p-69)
#define NX_TRIG_S3 (-0x1.5555555555555p-3)
#define NX_TRIG_S5 (0x1.1111111111111p-7)
#define NX_TRIG_S7 (-0x1.a01a01a01a01ap-13)
#define NX_TRIG_S9 (0x1.71de3a556c734p-19)
#define NX_TRIG_S11 (-0x1.ae64567f544e4p-26)
#define NX_TRIG_S13 (0x1.6124613a86d09p-33)
#define NX_TRIG_S15 (-0x1.ae7f3e733b81fp-41)
#define NX_TRIG_S17 (0x1.952c77030ad4ap-49)
#define NX_TRIG_C4 (0x1.5555555555555p-5)
#define NX_TRIG_C6 (-0x1.6c16c16c16c17p-10)
#define NX_TRIG_C8 (0x1.a01a01a01a01ap-16)
#define NX_TRIG_C10 (-0x1.27e4fb7789f5cp-22)
#define NX_TRIG_C12 (0x1.1eed8eff8d898p-29)
#define NX_TRIG_C14 (-0x1.93974a8c07c9dp-37)
#define NX_TRIG_C16 (0x1.ae7f3e733b81fp-45)
#endif
