"""The single-run plant's RK4 integration in C (plant/csrc/nx_body.c over nx_rk4.h): Body.integrate(), the same bits, faster.

Described for core.cbuild: built at install (setup.py), else compiled on first use into `$NXTWAY_C_CACHE/plant` or
`~/.cache/nxtway/plant`; its declarations are read from csrc/nx_body.h. The floating-point flags (FLOAT_CFLAGS) forbid
FMA contraction and reassociation, so the C code computes plant/body.py's expressions exactly. No -march, so the build
runs on every x86-64 and under valgrind: the single-run plant integrates one body, which wider vectors would not speed
up (the batch engine's kernels, many members a loop, clone their loops for AVX2: sim/batch/csrc/vk_wide.h).

The selector: NXTWAY_PLANT=c (an error if the C plant cannot be had), python (plant/body.py's own loop, the reference),
or unset/auto (C when it can be had, else Python with a one-line reason on stderr, once per process). Both give the same
bits (tests/test_plant_c.py). This module imports only the standard library at import (setup.py loads it).
"""

from __future__ import annotations

import functools
from pathlib import Path

from core import cbuild

HERE = Path(__file__).resolve().parent
CSRC = HERE / "csrc"
ENV = "NXTWAY_PLANT"
FLOAT_CFLAGS = ["-std=c99", "-O3", "-ffp-contract=off", "-fno-fast-math", "-fno-associative-math", "-Wall", "-Wextra", "-Werror"]
EXTENSION = cbuild.CExtension(
    home=HERE, package="plant", module="_nxplant_cffi", kind="plant", what="the C plant",
    sources=(CSRC / "nx_body.c",), headers=(CSRC / "nx_body.h", CSRC / "nx_rk4.h", CSRC / "nx_trig.h", CSRC / "nx_trig_consts.h"),
    cdef_headers=(CSRC / "nx_body.h",), preamble='#include "nx_body.h"\n', hash_function="nx_plant_source_hash",
    cflags=tuple(FLOAT_CFLAGS), include_dirs=(CSRC,), hashed=(Path(__file__).resolve(),))
MODULE = EXTENSION.module
PACKAGE_MODULE = EXTENSION.package_module


class PlantBuildError(cbuild.BuildError):
    """The C plant could not be built or loaded (no cffi, no compiler, a compile error)."""


def make_ffi(module_name: str = MODULE):
    """The cffi builder of the extension `module_name` (MODULE or PACKAGE_MODULE), with its source hash compiled in."""
    return EXTENSION.make_ffi(module_name)


@functools.cache
def load():
    """The extension module (`.ffi`, `.lib`): the installed one if it fits, else the cache's (built if needed); PlantBuildError if none."""
    return EXTENSION.load(PlantBuildError)[0]


def selected():
    """The C plant's module, or None for plant/body.py's Python loop (NXTWAY_PLANT: c, python, auto)."""
    return selector()()


@functools.cache
def selector() -> cbuild.Selector:
    """The NXTWAY_PLANT selector."""
    return cbuild.Selector(ENV, "python", "plant", "C plant", "Python", lambda: load())


if __name__ == "__main__":
    print(load().__file__)
