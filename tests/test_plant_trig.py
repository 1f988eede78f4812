"""plant.trig: the plant's own sin/cos, within 2 ulp of the C library's and the same bits in Python, numpy and C."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant import trig
from sim.batch import ckernel


def _ulps(got: float, want: float) -> float:
    return abs(got - want) / math.ulp(want) if want else abs(got) / math.ulp(0.0)


def _samples(seed: int) -> list[float]:
    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.uniform(-1.6, 1.6, 40_000), rng.uniform(-200.0, 200.0, 40_000), rng.uniform(-2.0**20, 2.0**20, 20_000),
                        np.arange(-64, 65) * (math.pi / 4)])  # the quadrant edges, where the reduction changes k
    return x.tolist()


def test_sin_cos_is_within_2_ulp_of_the_c_library_where_the_plant_lives():
    worst = 0.0
    for x in _samples(1):
        s, c = trig.sin_cos(x)
        worst = max(worst, _ulps(s, math.sin(x)) if abs(math.sin(x)) > 1e-9 else 0.0,
                    _ulps(c, math.cos(x)) if abs(math.cos(x)) > 1e-9 else 0.0)
    assert worst <= 2.0


def test_near_a_zero_of_sin_or_cos_the_error_is_absolute_and_tiny():
    for x in _samples(2):
        s, c = trig.sin_cos(x)
        assert abs(s - math.sin(x)) <= 4 * math.ulp(1.0) * max(1.0, abs(x) * 2.0**-40)
        assert abs(c - math.cos(x)) <= 4 * math.ulp(1.0) * max(1.0, abs(x) * 2.0**-40)


def test_small_angles_and_special_values():
    assert trig.sin_cos(0.0) == (0.0, 1.0) and math.copysign(1.0, trig.sin_cos(0.0)[0]) == 1.0
    assert trig.sin_cos(1e-300) == (1e-300, 1.0)
    assert trig.sin_cos(-1e-300) == (-1e-300, 1.0)
    for bad in (math.inf, -math.inf, math.nan):
        assert all(math.isnan(v) for v in trig.sin_cos(bad))
    s, c = trig.sin_cos(math.pi / 2)
    assert c == pytest.approx(6.123233995736766e-17, abs=1e-30) and s == 1.0


def test_numpy_gives_the_scalar_bits():
    x = np.array(_samples(3) + [0.0, -0.0, 1e-300, math.inf, math.nan, 2.0**60])
    with np.errstate(invalid="ignore"):  # inf - inf in the reduction: NaN, as the scalar code gives
        s, c = trig.sin_cos_array(x)
    pairs = [trig.sin_cos(v) for v in x.tolist()]
    assert s.view(np.int64).tolist() == np.array([p[0] for p in pairs]).view(np.int64).tolist()
    assert c.view(np.int64).tolist() == np.array([p[1] for p in pairs]).view(np.int64).tolist()


def test_the_c_kernel_gives_the_scalar_bits_and_its_check_catches_one_that_does_not():
    kernel = ckernel.load()
    ckernel.check_kernel_trig(kernel, samples=5000, seed=7)

    class OneUlpOff:  # a kernel built with contracted arithmetic: its sine one ulp off
        ffi = kernel.ffi

        class lib:
            @staticmethod
            def vk_sincos_as_kernel(n, x, s, c):
                kernel.lib.vk_sincos_as_kernel(n, x, s, c)
                s[0] = math.nextafter(s[0], math.inf)

    with pytest.raises(ckernel.KernelError, match=r"the kernel's sin\(.*differs from plant.trig's"):
        ckernel.check_kernel_trig(OneUlpOff, samples=10)


def test_c_macros_are_exact_hex_literals_of_the_constants():
    macros = dict(trig.c_macros())
    assert float.fromhex(macros["NX_TRIG_S3"].strip("()")) == -1.0 / 6.0
    assert float.fromhex(macros["NX_TRIG_C16"].strip("()")) == float(trig.COS_COEFFS[-1])
    assert float.fromhex(macros["NX_TRIG_PIO2_1"].strip("()")) + float.fromhex(macros["NX_TRIG_PIO2_2"].strip("()")) == math.pi / 2
    assert len(macros) == 5 + len(trig.SIN_COEFFS) + len(trig.COS_COEFFS)


def test_the_c_header_of_the_constants_is_generated_from_them():
    assert trig.CONSTS_HEADER.read_text(encoding="utf-8") == trig.consts_header(), "run: python -m plant.trig"
