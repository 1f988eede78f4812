"""The vector kernels' extension: its sources, source hash and cffi builder (importing only the standard library: setup.py loads
this file alone; the builder needs cffi and numpy, whose C random library vk_noise.c links).

setup.py builds it at install into the package as PACKAGE_MODULE; sim/batch/ckernel.py uses that one when the source
hash compiled into it is the hash of the sources beside it, else compiles MODULE on first use into the cache.
"""

from __future__ import annotations

from pathlib import Path

from firmware_c import build as fw_build
from plant import cbody

HERE = Path(__file__).resolve().parent
CSRC = HERE / "csrc"
FIRMWARE_C = HERE.parent.parent / "firmware_c"
SOURCES = [CSRC / "vk_plant.c", CSRC / "vk_world.c", CSRC / "vk_noise.c", CSRC / "vk_run.c", CSRC / "vk_nxf.c"]  # vk_nxf.c includes firmware_c/src/nxf_firmware.c (and ticks it)
HEADERS = [CSRC / "vk_kernels.h", CSRC / "vk_wide.h", FIRMWARE_C / "src" / "nxf_firmware.c", FIRMWARE_C / "include" / "nxf_firmware.h",
           FIRMWARE_C / "src" / "nxf_arith.h", cbody.CSRC / "nx_rk4.h", cbody.CSRC / "nx_trig.h", cbody.CSRC / "nx_trig_consts.h"]
MODULE = "_nxvk_cffi"  # the cache's module; the installed one is PACKAGE_MODULE, beside this file
PACKAGE_MODULE = "sim.batch." + MODULE
# -fno-semantic-interposition: calls between the kernels' own functions may be inlined (an extension is built -fPIC, where an
# exported function would otherwise stay a call: vk_fw_tick inlines firmware_c's tick). -fno-trapping-math: loops with
# floor() or a guarded division vectorize (floor as one rounding instruction); it changes no result, only which
# floating-point exception flags may be raised, and nothing reads them.
KERNEL_CFLAGS = ["-fno-semantic-interposition", "-fno-trapping-math"]
_HASH_CDEF = "const char *vk_source_hash(void);\n"


def _header_cdef(path: Path) -> str:
    """A header's declarations as cffi's cdef takes them: its text without the preprocessor lines (cffi drops the comments)."""
    return "\n".join(line for line in path.read_text(encoding="utf-8").splitlines() if not line.lstrip().startswith("#"))


def source_hash() -> str:
    """Hash of what the extension depends on: the C sources and headers, this file, firmware_c's cdef, the flags, the ABI."""
    return cbody.hash_of([*SOURCES, *HEADERS, Path(__file__).resolve(), FIRMWARE_C / "build.py"])


def numpy_random() -> tuple[str, str]:
    """numpy's C random library: the include directory of numpy/random/bitgen.h and the directory of libnpyrandom.a,
    whose random_standard_normal vk_noise.c links (numpy ships both for extensions like this one)."""
    import numpy
    import numpy.random

    return numpy.get_include(), str(Path(numpy.random.__file__).resolve().parent / "lib")


def make_ffi(module_name: str = MODULE):
    """The cffi builder of the extension `module_name` (MODULE or PACKAGE_MODULE), with its source hash compiled in."""
    import cffi

    np_include, np_lib = numpy_random()
    ffi = cffi.FFI()
    ffi.cdef(fw_build.CDEF_LIBRARY + _header_cdef(CSRC / "vk_kernels.h") + "\n" + _HASH_CDEF)
    preamble = '#include "vk_kernels.h"\nstatic const char *vk_source_hash(void) { return "%s"; }\n' % source_hash()
    ffi.set_source(module_name, preamble, sources=[str(p) for p in SOURCES], libraries=["npyrandom", "m"], library_dirs=[np_lib],
                   include_dirs=[str(CSRC), str(cbody.CSRC), str(FIRMWARE_C / "include"), str(FIRMWARE_C / "src"), np_include],
                   extra_compile_args=cbody.FLOAT_CFLAGS + KERNEL_CFLAGS)
    return ffi


def compiled_hash(module) -> str:
    """The source hash compiled into a loaded extension."""
    return module.ffi.string(module.lib.vk_source_hash()).decode()
