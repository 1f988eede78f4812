"""The plant's sine and cosine: one computation in + - * only, so Python, numpy and C give the same bits.

The C library's sin/cos (what math.sin calls) cannot be vectorized to the bit,
and numpy's may differ from it in the last bit; the plant therefore uses this
instead, everywhere it needs a sine or cosine of its state. Method: reduce x by
the nearest multiple k of pi/2 (k rounded by adding and subtracting 1.5 * 2**52,
pi/2 split in three parts, Cody-Waite), then the Taylor series of sin and cos on
|r| <= pi/4 to r**17 and r**16 (truncation below 3e-18), by Horner in z = r * r.
Error against the C library: at most 2 units in the last place for |x| < 2**20
(tests/test_plant_trig.py); beyond about 2**51 the reduction is meaningless (a
plant state that large has diverged long before). NaN and infinities give NaN.

The constants are defined here only: plant/csrc/nx_trig_consts.h is generated
from them (`python -m plant.trig`; a test checks that it is up to date).
"""

from __future__ import annotations

from fractions import Fraction
from math import factorial
from pathlib import Path

import numpy as np

ROUND_MAGIC = 6755399441055744.0  # 1.5 * 2**52: (t + M) - M is t rounded to an integer (ties to even) for |t| < 2**51
TWO_OVER_PI = float.fromhex("0x1.45f306dc9c883p-1")
PIO2_1 = float.fromhex("0x1.921fb54400000p+0")  # pi/2 = PIO2_1 + PIO2_2 + PIO2_3; the first two have 33 bits, so k * them is exact
PIO2_2 = float.fromhex("0x1.0b4611a600000p-34")
PIO2_3 = float.fromhex("0x1.3198a2e037073p-69")
SIN_COEFFS = tuple(Fraction((-1) ** i, factorial(2 * i + 1)) for i in range(1, 9))  # r**3 .. r**17
COS_COEFFS = tuple(Fraction((-1) ** i, factorial(2 * i)) for i in range(2, 9))  # r**4 .. r**16
S3, S5, S7, S9, S11, S13, S15, S17 = (float(c) for c in SIN_COEFFS)
C4, C6, C8, C10, C12, C14, C16 = (float(c) for c in COS_COEFFS)


def sin_cos(x: float) -> tuple[float, float]:
    """(sin x, cos x) of a float, the plant's way (see the module doc)."""
    k = (x * TWO_OVER_PI + ROUND_MAGIC) - ROUND_MAGIC
    r = ((x - k * PIO2_1) - k * PIO2_2) - k * PIO2_3
    z = r * r
    s = r + r * z * (S3 + z * (S5 + z * (S7 + z * (S9 + z * (S11 + z * (S13 + z * (S15 + z * S17)))))))
    c = 1.0 - 0.5 * z + z * z * (C4 + z * (C6 + z * (C8 + z * (C10 + z * (C12 + z * (C14 + z * C16))))))
    q = k - 4.0 * ((k * 0.25 + ROUND_MAGIC) - ROUND_MAGIC)  # k mod 4, as -2 .. 2
    if q == 1.0 or q == -1.0:
        s, c = c, s
    return (-s if q == 2.0 or q == -2.0 or q == -1.0 else s), (-c if q == 1.0 or q == 2.0 or q == -2.0 else c)


def sin_cos_array(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """sin_cos() elementwise on a float64 array, to the bit."""
    x = np.asarray(x, dtype=np.float64)
    k = (x * TWO_OVER_PI + ROUND_MAGIC) - ROUND_MAGIC
    r = ((x - k * PIO2_1) - k * PIO2_2) - k * PIO2_3
    z = r * r
    s = r + r * z * (S3 + z * (S5 + z * (S7 + z * (S9 + z * (S11 + z * (S13 + z * (S15 + z * S17)))))))
    c = 1.0 - 0.5 * z + z * z * (C4 + z * (C6 + z * (C8 + z * (C10 + z * (C12 + z * (C14 + z * C16))))))
    q = k - 4.0 * ((k * 0.25 + ROUND_MAGIC) - ROUND_MAGIC)
    odd = (q == 1.0) | (q == -1.0)
    s, c = np.where(odd, c, s), np.where(odd, s, c)
    return np.where((q == 2.0) | (q == -2.0) | (q == -1.0), -s, s), np.where((q == 1.0) | (q == 2.0) | (q == -2.0), -c, c)


CONSTS_HEADER = Path(__file__).resolve().parent / "csrc" / "nx_trig_consts.h"


def c_macros() -> list[tuple[str, str]]:
    """The constants as C macros (exact hexadecimal literals) for plant/csrc/nx_trig.h: (name, value) pairs."""
    names = {"ROUND_MAGIC": ROUND_MAGIC, "TWO_OVER_PI": TWO_OVER_PI, "PIO2_1": PIO2_1, "PIO2_2": PIO2_2, "PIO2_3": PIO2_3,
             **{f"S{2 * i + 3}": float(c) for i, c in enumerate(SIN_COEFFS)},
             **{f"C{2 * i + 4}": float(c) for i, c in enumerate(COS_COEFFS)}}
    return [(f"NX_TRIG_{name}", f"({value.hex()})") for name, value in names.items()]


def consts_header() -> str:
    """The text of plant/csrc/nx_trig_consts.h."""
    lines = ["/* Generated from plant/trig.py by `python -m plant.trig`: do not edit. */", "#ifndef NX_TRIG_CONSTS_H",
             "#define NX_TRIG_CONSTS_H", *(f"#define {name} {value}" for name, value in c_macros()), "#endif", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    CONSTS_HEADER.write_text(consts_header(), encoding="utf-8")
    print(CONSTS_HEADER)
