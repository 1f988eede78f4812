"""The one place that builds, hashes, caches and loads nxtway's C extensions (cffi, API mode): the C firmware
(firmware_c/build.py), the plant's RK4 (plant/cbody.py) and the batch engine's kernels (sim/batch/kbuild.py).

Each extension is described once (`CExtension`: its sources, the headers its declarations are read from, flags,
libraries) and loaded by `load()`, the first that fits of
1. the module built at install (`pip install .`: setup.py builds every CExtension into its package), used only if the
   source hash compiled into it is the hash of the sources shipped beside it;
2. one compiled on first use, for this exact source set, flags and Python ABI, into the cache
   `$NXTWAY_C_CACHE/<kind>` or `~/.cache/nxtway/<kind>/<hash>`, in a temporary directory renamed into place, so
   concurrent processes never see half a build.
cffi's declarations are read from the C headers themselves (`header_cdef`), never copied. Imports only the standard
library (setup.py loads this before anything is installed); cffi is imported when a build is made.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import re
import shutil
import sys
import sysconfig
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

EXT_SUFFIX = str(sysconfig.get_config_var("EXT_SUFFIX"))
_INT_DEFINE = re.compile(r"#\s*define\s+(\w+)\s+(-?\d+)\b")


class BuildError(RuntimeError):
    """An extension could not be built or loaded (no cffi, no C compiler, a compile error): the message says which."""


def header_cdef(path: Path) -> str:
    """A C header's declarations as cffi's cdef takes them: its text with the preprocessor lines dropped, but for integer
    constants (`#define NAME 123`), which cffi declares too."""
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        stripped = line.strip()
        if stripped.startswith("#"):
            m = _INT_DEFINE.match(stripped)
            if m:
                out.append(f"#define {m.group(1)} {m.group(2)}")
            continue
        out.append(line)
    return "\n".join(out) + "\n"


def hash_of(paths: Sequence[Path], flags: Sequence[str] = ()) -> str:
    """A build's key: the files' names and contents, the flags, the Python ABI and the platform."""
    h = hashlib.sha256()
    for path in paths:
        h.update(path.name.encode())
        h.update(path.read_bytes())
    for text in (" ".join(flags), sys.implementation.cache_tag, EXT_SUFFIX, sysconfig.get_platform()):
        h.update(text.encode())
    return h.hexdigest()[:16]


def cache_dir(kind: str) -> Path:
    """Where built extensions of `kind` live: $NXTWAY_C_CACHE/kind, else ~/.cache/nxtway/kind (XDG_CACHE_HOME honoured)."""
    env = os.environ.get("NXTWAY_C_CACHE")
    if env:
        return Path(env) / kind
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "nxtway" / kind


def built_module(directory: Path, module: str) -> Path | None:
    """The compiled extension `module` in `directory`, if one is there."""
    found = sorted(directory.glob(module + "*" + EXT_SUFFIX))
    return found[0] if found else None


def compile_cached(target: Path, module: str, make_builder: Callable[[], Any], what: str, error: type[Exception]) -> Path:
    """The extension `module` in `target`, compiled there first (cffi builder from `make_builder()`) if it is not yet.

    Built in a temporary directory beside `target` and renamed into place, so concurrent builds never see half a module
    (the loser of a race uses the winner's copy). `error(message)` says why it cannot be built (`what`: the sources).
    """
    ext = built_module(target, module) if target.is_dir() else None
    if ext is not None:
        return ext
    try:
        import cffi  # noqa: F401
    except ImportError as exc:
        raise error(f"cffi is not installed ({exc}); pip install cffi") from None
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=target.name + ".", dir=target.parent))
    try:
        try:
            make_builder().compile(tmpdir=str(tmp), verbose=False)
        except Exception as exc:  # distutils' CompileError, LinkError, a missing compiler: all say why
            raise error(f"compiling {what} failed: {' '.join(str(exc).split())}") from None
        built = built_module(tmp, module)
        if built is None:
            raise error(f"the cffi build in {tmp} produced no {module} extension")
        for junk in tmp.iterdir():  # keep only the extension
            if junk != built:
                shutil.rmtree(junk) if junk.is_dir() else junk.unlink()
        try:
            os.rename(tmp, target)
        except OSError:  # another process finished the same build first: use its copy
            if built_module(target, module) is None:
                raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    ext = built_module(target, module)
    assert ext is not None
    return ext


def exec_extension(name: str, path: Path, error: type[Exception] = BuildError):
    """Load the extension at `path` as module `name`; error(why) if it cannot be."""
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise error(f"cannot load {path}")
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except ImportError as exc:
        raise error(f"cannot load {path}: {exc}") from None
    return module


@dataclass(frozen=True)
class CExtension:
    """One C extension: where it lives, what it is built from, and how. Its cffi declarations are `cdef_headers` (read from
    the headers) plus `cdef` (the functions of its own preamble); `preamble` is C with one %s, the source hash, which a
    function `hash_function` returns, so that a loaded module says which sources it was built from."""

    home: Path  # the package folder the module is installed in
    package: str
    module: str  # the extension's module name (the cache's); the installed one is package.module
    kind: str  # the cache's folder
    what: str  # for messages: "the C firmware"
    sources: tuple[Path, ...]
    headers: tuple[Path, ...]  # hashed with the sources (every header the sources include)
    cdef_headers: tuple[Path, ...]
    preamble: str
    hash_function: str
    cdef: str = ""
    cflags: tuple[str, ...] = ()
    include_dirs: tuple[Path, ...] = ()
    libraries: tuple[str, ...] = ()
    library_dirs: Callable[[], tuple[str, ...]] | None = None
    extra_include_dirs: Callable[[], tuple[str, ...]] | None = None
    hashed: tuple[Path, ...] = field(default_factory=tuple)  # more files the build depends on (the module describing it)
    note_name: str = ""  # the not-built note's file name (default: MODULE_not_built.txt)

    @property
    def package_module(self) -> str:
        return f"{self.package}.{self.module}"

    @property
    def installed_path(self) -> Path:
        """Where the module built at install lives."""
        return self.home / (self.module + EXT_SUFFIX)

    @property
    def not_built_note(self) -> Path:
        """What setup.py ships instead of the module when the build at install failed: the reason."""
        return self.home / (self.note_name or self.module + "_not_built.txt")

    def source_hash(self) -> str:
        """Hash of everything the extension depends on: sources, headers, this file, the flags, the ABI."""
        return hash_of([*self.sources, *self.headers, *self.hashed, Path(__file__).resolve()], self.cflags)

    def make_ffi(self, module_name: str | None = None):
        """The cffi builder of the extension as `module_name` (default: the cache's module), its source hash compiled in."""
        import cffi

        ffi = cffi.FFI()
        ffi.cdef("".join(header_cdef(h) for h in self.cdef_headers) + self.cdef
                 + f"const char *{self.hash_function}(void);\n")
        preamble = self.preamble + f'static const char *{self.hash_function}(void) {{ return "{self.source_hash()}"; }}\n'
        include = [str(p) for p in self.include_dirs] + list(self.extra_include_dirs() if self.extra_include_dirs else ())
        ffi.set_source(module_name or self.module, preamble, sources=[str(p) for p in self.sources], include_dirs=include,
                       libraries=list(self.libraries), library_dirs=list(self.library_dirs() if self.library_dirs else ()),
                       extra_compile_args=list(self.cflags))
        return ffi

    def compiled_hash(self, module) -> str:
        """The source hash compiled into a loaded module ("none" for a module without one)."""
        try:
            return module.ffi.string(getattr(module.lib, self.hash_function)()).decode()
        except AttributeError:
            return "none"

    def build(self, directory: Path | None = None, error: type[Exception] = BuildError) -> Path:
        """The compiled extension's path in the cache (or `directory`), compiling it first if needed."""
        return compile_cached(directory or cache_dir(self.kind) / self.source_hash(), self.module, self.make_ffi,
                              ", ".join(p.name for p in self.sources), error)

    def installed(self, error: type[Exception] = BuildError) -> tuple[Any, str | None]:
        """(the module built at install, None) if it is there and of these sources, else (None, why not: None where there is
        nothing to say, a source checkout)."""
        path = self.installed_path
        if not path.is_file():
            note = self.not_built_note
            if note.is_file():
                first = (note.read_text().splitlines() or ["(no reason recorded)"])[0]  # the rest: the full error
                return None, f"the build at install failed: {first}"
            return None, None
        try:
            module = exec_extension(self.package_module, path, error)
        except error as exc:
            return None, f"the extension built at install is unusable: {exc}"
        compiled, here = self.compiled_hash(module), self.source_hash()
        if compiled != here:
            return None, (f"the extension built at install ({path}) is of other sources (hash {compiled}, the sources beside it: "
                          f"{here}): not used")
        return module, None

    def load(self, error: type[Exception] = BuildError) -> tuple[Any, str]:
        """(the module, where it came from): the one built at install if it fits, else the cache's (built if needed);
        error(why, for both ways) if neither can be had."""
        module, why_not = self.installed(error)
        if module is not None:
            return module, f"installed {self.installed_path}"
        try:
            path = self.build(error=error)
        except error as exc:
            raise error(f"{why_not}; on first use: {exc}" if why_not else str(exc)) from None
        module = exec_extension(self.module, path, error)
        if self.compiled_hash(module) != self.source_hash():
            raise error(f"{path} is not of the sources beside {self.home} (hash {self.compiled_hash(module)}, "
                        f"not {self.source_hash()})")
        return module, f"cache {path}" + (f" ({why_not})" if why_not else "")


class Selector:
    """A compiled extension or its fallback, as an environment variable says: c, the fallback's name, or auto (the default).

    Called, it gives the module `load()` returns, or None for the fallback. The outcome is decided once per process and
    choice: auto falls back saying why in one line on stderr; c that cannot be loaded, and any other value, are
    NxtwayErrors naming the variable (the single-run C plant chooses this way: NXTWAY_PLANT).
    """

    def __init__(self, env: str, fallback: str, what: str, c_name: str, fallback_desc: str, load: Callable[[], Any]):
        self.env, self.fallback, self.what, self.c_name, self.fallback_desc = env, fallback, what, c_name, fallback_desc
        self._load = load
        self._outcomes: dict[str, tuple[Any, str | None]] = {}

    def __call__(self):
        from core.errors import NxtwayError

        choice = os.environ.get(self.env, "auto").strip().lower() or "auto"
        if choice not in ("c", self.fallback, "auto"):
            raise NxtwayError(f"{self.env}={choice!r}: expected c, {self.fallback} or auto")
        if choice not in self._outcomes:
            self._outcomes[choice] = self._decide(choice)
        module, reason = self._outcomes[choice]
        if module is None and choice == "c":
            raise NxtwayError(f"{self.what}: {self.env}=c but the {self.c_name} cannot be used: {reason}")
        return module

    def _decide(self, choice: str) -> tuple[Any, str | None]:
        if choice == self.fallback:
            return None, f"{self.env}={choice}"
        try:
            return self._load(), None
        except Exception as exc:  # noqa: BLE001 (any reason to fall back is said in one line)
            reason = " ".join(str(exc).split())
            if choice == "auto":
                print(f"nxtway: {self.what}: {self.c_name} unavailable, using {self.fallback_desc} ({reason})", file=sys.stderr)
            return None, reason

    def clear(self) -> None:
        """Forget the outcomes (a test that changes what load() does)."""
        self._outcomes.clear()
