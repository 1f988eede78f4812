"""The batch engine's C kernels, described for core.cbuild (importing only the standard library: setup.py loads this file):
their sources, flags and libraries; the declarations are read from csrc/vk_kernels.h and firmware_c's nxf_firmware.h.

setup.py builds it at install into the package as PACKAGE_MODULE; sim/batch/ckernel.py uses that one when the source
hash compiled into it is the hash of the sources beside it, else compiles MODULE on first use into the cache.
"""

from __future__ import annotations

from pathlib import Path

from core import cbuild
from firmware_c import build as fw_build
from plant import cbody

HERE = Path(__file__).resolve().parent
CSRC = HERE / "csrc"
FIRMWARE_C = fw_build.HERE
# vk_nxf.c includes firmware_c/src/nxf_firmware.c (and ticks it)
SOURCES = [CSRC / "vk_plant.c", CSRC / "vk_world.c", CSRC / "vk_noise.c", CSRC / "vk_run.c", CSRC / "vk_nxf.c"]
HEADERS = [CSRC / "vk_kernels.h", CSRC / "vk_wide.h", FIRMWARE_C / "src" / "nxf_firmware.c", *fw_build.HEADERS,
           cbody.CSRC / "nx_rk4.h", cbody.CSRC / "nx_trig.h", cbody.CSRC / "nx_trig_consts.h"]
# -fno-semantic-interposition: calls between the kernels' own functions may be inlined (an extension is built -fPIC, where an
# exported function would otherwise stay a call: vk_fw_tick inlines firmware_c's tick). -fno-trapping-math: loops with
# floor() or a guarded division vectorize (floor as one rounding instruction); it changes no result, only which
# floating-point exception flags may be raised, and nothing reads them.
KERNEL_CFLAGS = ["-fno-semantic-interposition", "-fno-trapping-math"]


def numpy_random() -> tuple[str, str]:
    """numpy's C random library: the include directory of numpy/random/bitgen.h and the directory of libnpyrandom.a,
    whose random_standard_normal vk_noise.c links (numpy ships both for extensions like this one)."""
    import numpy
    import numpy.random

    return numpy.get_include(), str(Path(numpy.random.__file__).resolve().parent / "lib")


EXTENSION = cbuild.CExtension(
    home=HERE, package="sim.batch", module="_nxvk_cffi", kind="sim_batch", what="the batch engine's C kernels",
    sources=tuple(SOURCES), headers=tuple(HEADERS), cdef_headers=(fw_build.HEADER, CSRC / "vk_kernels.h"),
    preamble='#include "vk_kernels.h"\n', hash_function="vk_source_hash", cflags=tuple(cbody.FLOAT_CFLAGS + KERNEL_CFLAGS),
    include_dirs=(CSRC, cbody.CSRC, FIRMWARE_C / "include", FIRMWARE_C / "src"), libraries=("npyrandom", "m"),
    extra_include_dirs=lambda: (numpy_random()[0],), library_dirs=lambda: (numpy_random()[1],), hashed=(Path(__file__).resolve(),))
MODULE = EXTENSION.module
PACKAGE_MODULE = EXTENSION.package_module


def source_hash() -> str:
    """Hash of what the extension depends on: the C sources and headers, this file, the flags, the ABI."""
    return EXTENSION.source_hash()


def make_ffi(module_name: str = MODULE):
    """The cffi builder of the extension `module_name` (MODULE or PACKAGE_MODULE), with its source hash compiled in."""
    return EXTENSION.make_ffi(module_name)


def compiled_hash(module) -> str:
    """The source hash compiled into a loaded extension."""
    return EXTENSION.compiled_hash(module)
