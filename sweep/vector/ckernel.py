"""The vector engine's C kernels (sweep/vector/csrc/): the body's step and the firmware's tick of every member in one call.

Built with cffi (API mode) on first use into a cache keyed by the sources'
hash, as firmware_c/build.py builds the C firmware: `$NXTWAY_C_CACHE/sweep_vector`
or `~/.cache/nxtway/sweep_vector`, a build made in a temporary directory and
renamed into place. The firmware kernel compiles firmware_c's own sources
(firmware_c/src/nxf_firmware.c) into the same extension, one nxf_firmware per
member. The plant kernel is compiled with -ffp-contract=off -fno-fast-math (no
FMA contraction, no reassociation) and calls the C library's sin/cos/sqrt, the
ones Python's math calls, so it is the scalar plant bit for bit; at load, its
sin/cos are checked against math's (as check_trig_agreement checks numpy's).

The selector: NXTWAY_VECTOR_KERNELS=c (the C kernels, an error if they cannot
be built), numpy (the numpy path), or unset/auto (C when it builds, else numpy
with a one-line reason on stderr, once per process). Both give the same
results to the bit (tests/test_sweep_vector.py runs with each).

`python -m sweep.vector.ckernel` builds (if needed) and prints where.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import math
import os
import sys
import sysconfig
from pathlib import Path
from typing import Sequence

from firmware_py.errors import NxtwayError

HERE = Path(__file__).resolve().parent
CSRC = HERE / "csrc"
FIRMWARE_C = HERE.parent.parent / "firmware_c"
SOURCES = [CSRC / "vk_plant.c", CSRC / "vk_world.c", CSRC / "vk_firmware.c", CSRC / "vk_run.c", CSRC / "vk_nxf.c"]  # vk_nxf.c includes firmware_c/src/nxf_firmware.c
HEADERS = [CSRC / "vk_kernels.h", FIRMWARE_C / "src" / "nxf_firmware.c", FIRMWARE_C / "include" / "nxf_firmware.h",
           FIRMWARE_C / "src" / "nxf_arith.h"]
MODULE = "_nxvk_cffi"
CFLAGS = ["-std=c99", "-O2", "-ffp-contract=off", "-fno-fast-math", "-fno-associative-math", "-Wall", "-Wextra", "-Werror"]
ENV = "NXTWAY_VECTOR_KERNELS"

CDEF_KERNELS = """
typedef struct {
    int64_t n;
    double *theta, *psi, *theta_dot, *psi_dot, *phi, *phi_dot, *x, *y, *v_l, *v_r, *i_l, *i_r;
    const double *torque, *force, *slope;
    bool *fallen;
    const double *e11, *e22, *mlr, *c2, *mgl, *ml2, *two_ml2, *i0, *two_beta, *two_fw, *yaw_damp;
    const double *alpha, *radius, *mgr_total, *hw, *length, *hwa, *kb, *rm, *fall_angle;
} vk_body;
typedef struct {
    double tick_s, vmax_gain, battery_offset_v, fast_rate, lying_angle, lie_omega, lie_decay, stop_decay, stop_gain;
    int64_t substeps, substeps_fast;
} vk_body_consts;
void vk_body_step(const vk_body *b, const vk_body_consts *k, const int64_t *pwm_l, const int64_t *pwm_r,
                  const double *battery_v, const bool *held, double *power);
void vk_sincos_as_kernel(int64_t n, const double *x, double *s, double *c);
typedef struct { int64_t lo[8], hi[8]; } vk_fw_bounds;
int64_t vk_fw_tick(int64_t n, nxf_firmware *fw, const int64_t *const *in, const vk_fw_bounds *bounds, int64_t *out,
                   int32_t *n_events);
int64_t vk_fw_keep(int64_t n, nxf_firmware *fw, const bool *keep);
typedef struct {
    int64_t n;
    const double *offset_counts, *drift_counts_per_s, *counts_per_rad_s, *noise_counts, *reading_noise_mv, *low_mv, *hw;
    const bool *stuck, *has_extra;
    const int64_t *stuck_counts, *glitch_l, *glitch_r, *forced_status;
    const double *psi_dot, *theta, *psi, *phi;
    double rad2deg;
    int64_t battery_low_bit;
} vk_sensors;
void vk_sensors_read(const vk_sensors *s, double time_s, const double *gyro_noise, const double *extra, const double *battery_v,
                     const double *battery_noise, int64_t *const *out);
typedef struct {
    int64_t n;
    const double *initial_mv, *drop_mv_per_mah, *floor_mv, *r_int_ohm, *idle_a, *dip_mv;
    double *charge_mah, *current_a;
} vk_battery;
void vk_battery_terminal_v(const vk_battery *b, double *terminal_v);
void vk_battery_draw(const vk_battery *b, double charge_per_a, const double *power_w, const double *battery_v);
typedef struct {
    int64_t n, window, balancing_mode;
    int64_t *last_mode, *balancing_ticks, *saturated_ticks, *recent_count, *first_fall_tick, *upright_ticks;
    double *max_abs_psi_rad, *recent_theta;
    double *start_psi, *start_theta, *start_phi;
    bool *started, *start_fallen, *start_held;
} vk_metrics;
void vk_metrics_update(const vk_metrics *m, const int64_t *pwm_l, const int64_t *pwm_r, const int64_t *mode, const double *psi,
                       const double *theta, const double *phi, const bool *fallen, const bool *held, int64_t tick);
enum { VK_RUN_DONE = 0, VK_RUN_PARTIAL = 1, VK_RUN_STOPPED = 2, VK_RUN_BAD_INPUT = 16 };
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
    const double *gyro_noise, *battery_noise;
    int64_t *sensors, *out, *record_sensors, *record_out, *pwm_l, *pwm_r;
    int32_t *n_events;
    double *battery_v, *power;
    bool *diverged, *fallen_before;
} vk_run;
int64_t vk_run_ticks(const vk_run *r, int64_t max_ticks, int64_t *status);
"""


class KernelError(RuntimeError):
    """The kernels could not be built, loaded or trusted (no cffi, no compiler, a compile error, a libm mismatch)."""


def _cdef() -> str:
    from firmware_c import build as fw_build  # the C firmware's declarations (read, not changed)

    return fw_build.CDEF_LIBRARY + CDEF_KERNELS


def source_hash() -> str:
    """Hash of what the extension depends on: the C sources and headers, this file, firmware_c's cdef, the flags, the ABI."""
    h = hashlib.sha256()
    for path in [*SOURCES, *HEADERS, Path(__file__).resolve(), FIRMWARE_C / "build.py"]:
        h.update(path.name.encode())
        h.update(path.read_bytes())
    h.update(" ".join(CFLAGS).encode())
    h.update(sys.implementation.cache_tag.encode())
    h.update(str(sysconfig.get_config_var("EXT_SUFFIX")).encode())
    h.update(sysconfig.get_platform().encode())
    return h.hexdigest()[:16]


def cache_root() -> Path:
    env = os.environ.get("NXTWAY_C_CACHE")
    if env:
        return Path(env) / "sweep_vector"
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "nxtway" / "sweep_vector"


def _builder():
    import cffi

    ffi = cffi.FFI()
    ffi.cdef(_cdef())
    ffi.set_source(MODULE, '#include "vk_kernels.h"', sources=[str(p) for p in SOURCES], libraries=["m"],
                   include_dirs=[str(CSRC), str(FIRMWARE_C / "include"), str(FIRMWARE_C / "src")], extra_compile_args=CFLAGS)
    return ffi


def build(directory: Path | None = None) -> Path:
    """The compiled extension's path, compiling it first if needed (firmware_c's cached build); KernelError if it cannot be built."""
    from firmware_c import build as fw_build

    return fw_build.compile_cached(directory or cache_root() / source_hash(), MODULE, _builder, ", ".join(p.name for p in SOURCES), KernelError)


def check_kernel_trig(module, samples: int = 20_000, seed: int = 13) -> None:
    """KernelError unless the kernel's sin/cos (as compiled: maybe one sincos call) give math's results to the bit."""
    import numpy as np

    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.uniform(-1.6, 1.6, samples), rng.uniform(-200.0, 200.0, samples), [0.0, -0.0, 1e-300, -1e-300]])
    s, c = np.empty_like(x), np.empty_like(x)
    ffi, lib = module.ffi, module.lib
    lib.vk_sincos_as_kernel(len(x), ffi.cast("double *", x.ctypes.data), ffi.cast("double *", s.ctypes.data),
                            ffi.cast("double *", c.ctypes.data))
    for got, f in ((s, math.sin), (c, math.cos)):
        want = np.array([f(v) for v in x.tolist()])
        bad = np.flatnonzero(got.view(np.int64) != want.view(np.int64))
        if bad.size:
            v = float(x[bad[0]])
            raise KernelError(f"the kernel's {f.__name__}({v!r}) differs from math.{f.__name__} in the last bit")


@functools.cache
def _load():
    """The extension module (`.ffi`, `.lib`), built if needed, loaded and checked once per process; KernelError if not."""
    path = build()
    spec = importlib.util.spec_from_file_location(MODULE, path)
    if spec is None or spec.loader is None:
        raise KernelError(f"cannot load {path}")
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except ImportError as exc:
        raise KernelError(f"cannot load {path}: {exc}") from None
    check_kernel_trig(module)
    return module


def load():
    """The checked extension module; KernelError (the reason in one line) if it cannot be had."""
    try:
        return _load()
    except KernelError:
        raise
    except Exception as exc:  # noqa: BLE001 (anything else on the way is a reason to fall back, said in one line)
        raise KernelError(f"{type(exc).__name__}: {' '.join(str(exc).split())}") from None


class ArrayStruct:
    """A C struct of array pointers (and scalars) over an owner's numpy arrays, rebuilt when one of them was replaced.

    fields: (C field, owner attribute, dtype); an attribute whose array is not C-contiguous, of that dtype and writable
    is replaced by a contiguous copy first (a 2-D array: rows of n, C order). The struct keeps its arrays alive, so their ids cannot be reused."""

    def __init__(self, ffi, ctype: str, fields: Sequence[tuple[str, object, str, object]], scalars: dict | None = None) -> None:
        self.ffi, self.ctype, self.fields, self.scalars = ffi, ctype, list(fields), scalars or {}
        self._key: tuple | None = None
        self._made = None
        self._keep: list = []

    def get(self, n: int):
        import numpy as np

        arrays = [getattr(owner, attr) for _, owner, attr, _ in self.fields]
        key = tuple(map(id, arrays))
        if key == self._key:
            return self._made
        made = self.ffi.new(self.ctype + " *")
        made.n = n
        for name, value in self.scalars.items():
            setattr(made, name, value)
        keep = []
        for field, owner, attr, dtype in self.fields:
            a = getattr(owner, attr)
            if a.dtype != dtype or a.shape[-1:] != (n,) or not a.flags.c_contiguous or not a.flags.writeable:
                a = np.array(a if a.ndim > 1 else np.broadcast_to(a, (n,)), dtype=dtype, order="C", copy=True)
                setattr(owner, attr, a)
            keep.append(a)
            setattr(made, field, self.ffi.from_buffer(_CTYPES[np.dtype(dtype).name], a))
        self._key, self._made, self._keep = tuple(map(id, keep)), made, keep
        return made


_CTYPES = {"float64": "double[]", "int64": "int64_t[]", "bool": "bool[]", "int32": "int32_t[]"}


@functools.cache
def _warn_once(reason: str) -> None:
    print(f"nxtway: vector engine: C kernels unavailable, using numpy ({reason})", file=sys.stderr)


def selected():
    """The kernel module the vector engine uses now, or None for the numpy path (NXTWAY_VECTOR_KERNELS: c, numpy, auto)."""
    choice = os.environ.get(ENV, "auto").strip().lower() or "auto"
    if choice == "numpy":
        return None
    if choice not in ("c", "auto"):
        raise NxtwayError(f"{ENV}={choice!r}: expected c, numpy or auto")
    try:
        return load()
    except KernelError as exc:
        if choice == "c":
            raise NxtwayError(f"vector engine: {ENV}=c but the C kernels cannot be used: {exc}") from None
        _warn_once(str(exc))
        return None


if __name__ == "__main__":
    print(build())
