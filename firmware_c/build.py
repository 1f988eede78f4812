"""The C firmware's cffi extension (API mode), described for core.cbuild: built at install, else on demand into a cache.

`load()` returns the extension module (its `ffi` and `lib`): the one built at install (setup.py) if it is of the
sources beside it, else one compiled on first use into `$NXTWAY_C_CACHE/firmware_c` or `~/.cache/nxtway/firmware_c`
(core.cbuild.CExtension.load). If neither can be had, BuildError says why, for both ways; where the build at install
failed, setup.py ships its reason in `_nxf_not_built.txt` instead of the module.

Its cffi declarations are the C header's own (include/nxf_firmware.h, read by core.cbuild.header_cdef) plus the two
functions compiled in beside the firmware (PREAMBLE). `python -m firmware_c.build` loads (building if needed) and
prints which module it uses.
"""

from __future__ import annotations

import sys
from pathlib import Path

from core import cbuild

HERE = Path(__file__).resolve().parent
HEADER = HERE / "include" / "nxf_firmware.h"
SOURCES = [HERE / "src" / "nxf_firmware.c"]
HEADERS = [HEADER, HERE / "src" / "nxf_arith.h"]
# No -Werror here: a warning of a compiler never tried must not cost the C firmware (the tests hold the sources to
# -Werror under the strict flags with gcc and clang).
CFLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Wconversion", "-Wshadow"]

# Compiled into the extension beside the firmware (not part of the C library): whole ticks in one call with the task
# times given, for bench/firmware_c_speed.py (the C tick behind one cffi call, and with no call).
PREAMBLE = """#include "nxf_firmware.h"
static int32_t nxf_step(nxf_firmware *fw, const nxf_sample *s, const nxf_command *c, int64_t balance_us, int64_t supervisor_us,
                        int64_t *out)
{
    nxf_balance(fw, s, c);
    if (nxf_supervisor_due(fw)) {
        nxf_supervise(fw);
    }
    return nxf_finish(fw, balance_us, supervisor_us, out);
}
static void nxf_steps(nxf_firmware *fw, const nxf_sample *s, const nxf_command *c, int32_t n, int64_t *out)
{
    int32_t k;
    for (k = 0; k < n; k++) {
        (void)nxf_step(fw, &s[k], &c[k], 0, 0, out);
    }
}
"""
CDEF_PREAMBLE = """
int32_t nxf_step(nxf_firmware *fw, const nxf_sample *s, const nxf_command *c, int64_t balance_us, int64_t supervisor_us, int64_t *out);
void nxf_steps(nxf_firmware *fw, const nxf_sample *s, const nxf_command *c, int32_t n, int64_t *out);
"""

EXTENSION = cbuild.CExtension(
    home=HERE, package="firmware_c", module="_nxf_cffi", kind="firmware_c", what="the C firmware",
    sources=tuple(SOURCES), headers=tuple(HEADERS), cdef_headers=(HEADER,), cdef=CDEF_PREAMBLE, preamble=PREAMBLE,
    hash_function="nxf_source_hash", cflags=tuple(CFLAGS), include_dirs=(HERE / "include", HERE / "src"),
    hashed=(Path(__file__).resolve(),), note_name="_nxf_not_built.txt")
MODULE = EXTENSION.module
PACKAGE_MODULE = EXTENSION.package_module
NOT_BUILT_NOTE = EXTENSION.not_built_note.name
BuildError = cbuild.BuildError

_module = None
origin: str | None = None  # after load(): "installed PATH" or "cache PATH"


def source_hash() -> str:
    """Hash of everything the extension depends on (core.cbuild.CExtension.source_hash)."""
    return EXTENSION.source_hash()


def make_ffi(module_name: str = MODULE):
    """The cffi builder of the extension `module_name` (MODULE or PACKAGE_MODULE), its source hash compiled in."""
    return EXTENSION.make_ffi(module_name)


def build(directory: Path | None = None) -> Path:
    """The compiled extension's path, compiling it first if needed; BuildError if it cannot be built."""
    return EXTENSION.build(directory)


def load():
    """The extension module (`.ffi`, `.lib`): the one built at install if it fits, else the cache's (built if needed); once per process."""
    global _module, origin
    if _module is None:
        _module, origin = EXTENSION.load()
    return _module


if __name__ == "__main__":
    try:
        load()
    except BuildError as exc:
        sys.exit(f"the C firmware was not built: {exc}")
    print(origin)
