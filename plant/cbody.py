"""The single-run plant's RK4 integration in C (plant/csrc/nx_body.c over nx_rk4.h): Body.integrate(), the same bits, faster.

`load()` returns the extension module (its `ffi` and `lib`), the first that fits of
1. the one built when the package was installed (setup.py builds `plant._nxplant_cffi` with `make_ffi`), used only if
   the source hash compiled into it is the hash of the sources beside it;
2. one compiled on first use into the cache `$NXTWAY_C_CACHE/plant` or `~/.cache/nxtway/plant` (firmware_c/build.py's
   compile_cached: a build in a temporary directory renamed into place).
The floating-point flags (FLOAT_CFLAGS) forbid FMA contraction and reassociation, so the C code computes plant/body.py's
expressions exactly. No -march, so the build runs on every x86-64 and under valgrind: the single-run plant integrates one
body, which wider vectors would not speed up (the sweep's kernels, many members a loop, clone their loops for AVX2:
sim/batch/csrc/vk_wide.h).

The selector: NXTWAY_PLANT=c (an error if the C plant cannot be had), python (plant/body.py's own loop), or unset/auto
(C when it can be had, else Python with a one-line reason on stderr, once per process). Both give the same bits
(tests/test_plant_c.py). This module imports only the standard library at import (setup.py loads it from its file).
"""

from __future__ import annotations

import functools
import hashlib
import sys
import sysconfig
from pathlib import Path
from typing import Sequence

HERE = Path(__file__).resolve().parent
CSRC = HERE / "csrc"
SOURCES = [CSRC / "nx_body.c"]
HEADERS = [CSRC / "nx_body.h", CSRC / "nx_rk4.h", CSRC / "nx_trig.h", CSRC / "nx_trig_consts.h"]
MODULE = "_nxplant_cffi"  # the cache's module; the installed one is PACKAGE_MODULE, beside this file
PACKAGE_MODULE = "plant." + MODULE
ENV = "NXTWAY_PLANT"
FLOAT_CFLAGS = ["-std=c99", "-O3", "-ffp-contract=off", "-fno-fast-math", "-fno-associative-math", "-Wall", "-Wextra", "-Werror"]
CDEF = """
enum { NX_MODEL_N = 13, NX_IO_N = 14 };
void nx_body_integrate(const double *model, double *io, int64_t n);
const char *nx_plant_source_hash(void);
"""


class PlantBuildError(RuntimeError):
    """The C plant could not be built or loaded (no cffi, no compiler, a compile error)."""


def hash_of(paths: Sequence[Path]) -> str:
    """A build's key: the files' names and contents, the flags and the Python ABI."""
    h = hashlib.sha256()
    for path in paths:
        h.update(path.name.encode())
        h.update(path.read_bytes())
    for text in (" ".join(FLOAT_CFLAGS), sys.implementation.cache_tag, str(sysconfig.get_config_var("EXT_SUFFIX")), sysconfig.get_platform()):
        h.update(text.encode())
    return h.hexdigest()[:16]


def source_hash() -> str:
    """This extension's key: its sources and headers, this file, the flags, the ABI."""
    return hash_of([*SOURCES, *HEADERS, Path(__file__).resolve()])


def make_ffi(module_name: str = MODULE):
    """The cffi builder of the extension `module_name` (MODULE or PACKAGE_MODULE), with its source hash compiled in."""
    import cffi

    ffi = cffi.FFI()
    ffi.cdef(CDEF)
    preamble = '#include "nx_body.h"\nstatic const char *nx_plant_source_hash(void) { return "%s"; }\n' % source_hash()
    ffi.set_source(module_name, preamble, sources=[str(p) for p in SOURCES], include_dirs=[str(CSRC)], extra_compile_args=FLOAT_CFLAGS)
    return ffi


def _fits(module) -> bool:
    return module.ffi.string(module.lib.nx_plant_source_hash()).decode() == source_hash()


@functools.cache
def load():
    """The extension module (`.ffi`, `.lib`): the installed one if it fits, else the cache's (built if needed); PlantBuildError if none."""
    from firmware_c import build as fw_build

    installed = HERE / (MODULE + str(sysconfig.get_config_var("EXT_SUFFIX")))
    if installed.is_file():
        try:
            module = fw_build.exec_extension(PACKAGE_MODULE, installed, PlantBuildError)
        except PlantBuildError:
            module = None
        if module is not None and _fits(module):
            return module
    path = fw_build.compile_cached(fw_build.cache_dir("plant") / source_hash(), MODULE, make_ffi, "plant/csrc/nx_body.c", PlantBuildError)
    module = fw_build.exec_extension(MODULE, path, PlantBuildError)
    if not _fits(module):
        raise PlantBuildError(f"{path} is not of the sources beside {__file__}")
    return module


def selected():
    """The C plant's module, or None for plant/body.py's Python loop (NXTWAY_PLANT: c, python, auto)."""
    return selector()()


@functools.cache
def selector():
    """The NXTWAY_PLANT selector (firmware_c.build.Selector, imported on first use: setup.py loads this file alone)."""
    from firmware_c import build as fw_build

    return fw_build.Selector(ENV, "python", "plant", "C plant", "Python", lambda: load())


if __name__ == "__main__":
    print(load().__file__)
