"""The one thing pyproject.toml cannot say: build the C extensions at install, and survive their failure.

`pip install .` builds every C extension described for core.cbuild into its package: the C firmware
(`firmware_c._nxf_cffi`, firmware_c/build.py), the plant's RK4 (`plant._nxplant_cffi`, plant/cbody.py) and the batch
engine's kernels (`sim.batch._nxvk_cffi`, sim/batch/kbuild.py): the same C code, flags and source hash as the build on
first use. Where one cannot be built (no cffi, no C compiler, a compile error) the install still succeeds: the build
prints a warning, and for the C firmware ships the reason in `firmware_c/_nxf_not_built.txt`, which `--firmware c`
then gives (after trying to build it on first use, in case a compiler has come since); the plant then compiles its C
on first use or runs its Python loop (the same results), and a sweep compiles the kernels on first use or runs the
process engine. Everything else is in pyproject.toml.
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))  # the extensions' descriptions import only the standard library (core.cbuild)

from firmware_c import build as fcb  # noqa: E402
from plant import cbody as pcb  # noqa: E402
from sim.batch import kbuild as vkb  # noqa: E402

EXTENSIONS = {e.package_module: e for e in (fcb.EXTENSION, pcb.EXTENSION, vkb.EXTENSION)}  # by module name
FALLS_BACK = {pcb.PACKAGE_MODULE: ("the plant's C integration", "the plant compiles it on first use, or runs its Python loop"),
              vkb.PACKAGE_MODULE: ("the sweep's vector kernels", "they are compiled on first use, or a sweep runs the process engine")}


class BuildFirmwareC(build_ext):
    """build_ext whose failure is a warning: the reason goes into firmware_c/_nxf_not_built.txt instead of the module."""

    def run(self) -> None:
        self._failed: set[str] = set()
        try:
            super().run()
        except Exception as exc:  # noqa: BLE001  # the compiler set-up itself, or (editable) copying a module not built
            for ext in self.extensions:
                if ext.name not in self._failed:  # a failed build's own reason stays
                    self._not_built(ext, exc)

    def build_extension(self, ext: Extension) -> None:
        declared = {name: getattr(ext, name) for name in ("sources", "include_dirs", "extra_compile_args", "libraries", "library_dirs")}
        try:
            ffi = EXTENSIONS[ext.name].make_ffi(ext.name)
            # the generated C file, and the sources, include dirs and flags of make_ffi (absolute paths: only while building)
            generated = ffi.distutils_extension(tmpdir=os.path.join(self.build_temp, "cffi"), verbose=False)
            for name in declared:
                setattr(ext, name, getattr(generated, name))
            super().build_extension(ext)
        except Exception as exc:  # noqa: BLE001  # no cffi, no compiler (spawn), a compile or link error: all say why
            self._not_built(ext, exc)
        else:
            for note in self._notes(ext):
                if note.exists():
                    note.unlink()
        finally:  # setuptools checks the declared sources later (editable installs): relative paths only
            for name, value in declared.items():
                setattr(ext, name, value)

    def _notes(self, ext: Extension) -> list[Path]:
        """Where the not-built note goes: beside the module in the build, and in the source tree for an editable install
        (whose build_ext copies the module there afterwards)."""
        paths = [Path(self.get_ext_fullpath(ext.name)).parent / fcb.NOT_BUILT_NOTE]
        if getattr(self, "editable_mode", False) and not self.inplace:
            self.inplace = True
            try:
                paths.append(Path(self.get_ext_fullpath(ext.name)).parent / fcb.NOT_BUILT_NOTE)
            finally:
                self.inplace = False
        return paths

    def _not_built(self, ext: Extension, exc: BaseException) -> None:
        getattr(self, "_failed", set()).add(ext.name)
        if ext.name in FALLS_BACK:
            what, then = FALLS_BACK[ext.name]
            print(f"WARNING: {ext.name} ({what}) was not built: {type(exc).__name__}: {' '.join(str(exc).split())[:300]}\n  {then}",
                  file=sys.stderr)
            return
        full = f"{type(exc).__name__}: {exc}".strip()
        # the one-line reason (first line of the note, what --firmware c says): a failed compiler command by its name
        m = re.search(r"Command '\['([^']+)', .*?'-c', '([^']+)'.*?\]' returned non-zero exit status (\d+)", full, re.DOTALL)
        reason = f"{type(exc).__name__}: {m.group(1)} failed with exit code {m.group(3)} compiling {Path(m.group(2)).name}" if m \
            else full.splitlines()[0].rstrip(".")
        for note in self._notes(ext):
            note.parent.mkdir(parents=True, exist_ok=True)
            note.write_text(reason + "\n" + (full + "\n" if full != reason else ""))
        print(f"WARNING: the C firmware ({ext.name}) was not built: {reason}\n"
              "  nxtway is installed without it; --firmware c will try to compile it on first use", file=sys.stderr)


setup(
    # sources are set by BuildFirmwareC from firmware_c/build.py (the cffi-generated file is made at build time)
    ext_modules=[Extension(name, sources=[str(e.sources[0].relative_to(HERE))]) for name, e in EXTENSIONS.items()],
    cmdclass={"build_ext": BuildFirmwareC},
)
