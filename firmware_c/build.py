"""Build and load the C firmware's cffi extension (API mode): built at install, else on demand into a cache.

`load()` returns the extension module (its `ffi` and `lib`), the first that fits of
1. the one built when the package was installed (`pip install .`: setup.py builds `firmware_c._nxf_cffi` into the
   package with `make_ffi`), used only if the source hash compiled into it is the hash of the sources shipped beside
   it (a module of other sources is refused, not loaded); where that build failed, setup.py ships its reason in
   `_nxf_not_built.txt` instead;
2. one compiled on first use, for this exact source set, compiler flags and Python ABI, in the cache
   `$NXTWAY_C_CACHE` or `~/.cache/nxtway/firmware_c/<hash>` (a source checkout has no installed module: this is its
   way). A build happens in a temporary directory renamed into place, so concurrent processes never see half a build.
If neither can be had, BuildError says why, for both ways.

`python -m firmware_c.build` loads (building if needed) and prints which module it uses.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import shutil
import sys
import sysconfig
import tempfile
from pathlib import Path
from typing import Any, Callable

HERE = Path(__file__).resolve().parent
SOURCES = [HERE / "src" / "nxf_firmware.c"]
HEADERS = [HERE / "include" / "nxf_firmware.h", HERE / "src" / "nxf_arith.h"]
MODULE = "_nxf_cffi"  # the cache's module; the installed one is PACKAGE_MODULE, beside this file
PACKAGE_MODULE = "firmware_c." + MODULE
NOT_BUILT_NOTE = "_nxf_not_built.txt"  # shipped by setup.py instead of the module when the build at install failed
# No -Werror here: a warning of a compiler never tried must not cost the C firmware (the tests hold the sources to
# -Werror under the strict flags with gcc and clang).
CFLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Wconversion", "-Wshadow"]

# What Python sees of the C library: its functions, the gains (every field), and the firmware fields the wrapper reads
# (the vector engine's kernels, sim/batch/ckernel.py, declare the library with it too).
CDEF_LIBRARY = """
typedef struct {
    int64_t kf0_q16, kf1_q16, kf2_q16, kf3_q16, ki_q16;
    int64_t turn_per_cmd_q16, rdot_per_cmd_q28, one_minus_ar_q30, one_minus_ad_q30, thetadot_gain_q20;
    int64_t deg2rad_q30, psi_per_count_tick_q36, dt_q34, dt_q36;
    int64_t battery_gain_q30, battery_offset_q16, battery_k_q30;
    int64_t drift_rate_k_q30, drift_rate_clip_q20, drift_rate_lpf_k_q30, drift_psi_k_q30, drift_hold_rdot_q28;
    int64_t drift_hold_max_ticks, drift_ramp_k_q36;
    int64_t battery_floor_mv, battery_ceiling_mv, battery_cutoff_mv, battery_cutoff_runs;
    int64_t calib_window_ticks, calib_max_spread_counts;
    int64_t fall_psi_q24, fall_saturation_ticks, standup_rotation_q24, standup_still_q20, standup_still_ticks;
    int64_t stale_max_ticks, supervisor_period_ticks, balance_deadline_us, supervisor_deadline_us;
} nxf_gains;
typedef struct { int64_t lo, hi, mn, mx, sat; } nxf_slot;
typedef struct { int64_t tick; int32_t from_mode, to_mode, code; int64_t a, b; } nxf_event;
typedef struct { int32_t gyro_adc, enc_l_deg, enc_r_deg, battery_mv, status; } nxf_sample;
typedef struct { int32_t forward, turn, stop; } nxf_command;
typedef struct {
    nxf_slot slots[19];
    int64_t psi_q24, theta_ref_q32, e_q32;  /* read and set by the tests (to reach int64's end) */
    int64_t offset_q20, drift_q50;
    int64_t cal_restarts, cal_windows, cal_offset_q20;
    bool cal_converged;
    int32_t mode;
    int64_t tick;
    int64_t stale_ticks, stale_episodes;
    bool supervisor_due;
    int32_t n_events;
    nxf_event events[16];
    ...;
} nxf_firmware;
#define NXF_N_SLOTS ...
#define NXF_N_OUT ...
#define NXF_MAX_EVENTS ...
void nxf_init(nxf_firmware *fw, const nxf_gains *g);
void nxf_balance(nxf_firmware *fw, const nxf_sample *s, const nxf_command *c);
void nxf_balance_args(nxf_firmware *fw, int32_t gyro_adc, int32_t enc_l_deg, int32_t enc_r_deg, int32_t battery_mv, int32_t status,
                      int32_t forward, int32_t turn, int32_t stop);
bool nxf_supervisor_due(const nxf_firmware *fw);
void nxf_supervise(nxf_firmware *fw);
int32_t nxf_finish(nxf_firmware *fw, int64_t balance_us, int64_t supervisor_us, int64_t *out);
"""
# ... and of the functions only this extension has (PREAMBLE below).
CDEF_EXTENSION = """
const char *nxf_source_hash(void);
int32_t nxf_step(nxf_firmware *fw, const nxf_sample *s, const nxf_command *c, int64_t balance_us, int64_t supervisor_us, int64_t *out);
void nxf_steps(nxf_firmware *fw, const nxf_sample *s, const nxf_command *c, int32_t n, int64_t *out);
"""
CDEF = CDEF_LIBRARY + CDEF_EXTENSION

# Compiled into the extension beside the firmware (not part of the C library): the source hash, and whole ticks in one
# call with the task times given, for bench/firmware_c_speed.py (the C tick behind one cffi call, and with no call).
PREAMBLE = """#include "nxf_firmware.h"
static const char *nxf_source_hash(void) { return "%s"; }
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


class BuildError(RuntimeError):
    """The extension could not be built or loaded (no cffi, no C compiler, a compile error): the message says which."""


def source_hash() -> str:
    """Hash of everything the extension depends on: the C sources and headers, this script, the Python ABI and platform."""
    h = hashlib.sha256()
    for path in [*SOURCES, *HEADERS, Path(__file__).resolve()]:
        h.update(path.name.encode())
        h.update(path.read_bytes())
    h.update(sys.implementation.cache_tag.encode())
    h.update(str(sysconfig.get_config_var("EXT_SUFFIX")).encode())
    h.update(sysconfig.get_platform().encode())
    return h.hexdigest()[:16]


def cache_dir(kind: str | None = None) -> Path:
    """Where built extensions of `kind` live: $NXTWAY_C_CACHE[/kind], else ~/.cache/nxtway/<kind> (XDG_CACHE_HOME honoured);
    kind None is the C firmware's own (the root of $NXTWAY_C_CACHE)."""
    env = os.environ.get("NXTWAY_C_CACHE")
    if env:
        return Path(env) / kind if kind else Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "nxtway" / (kind or "firmware_c")


def cache_root() -> Path:
    """Where the C firmware's built extensions live: $NXTWAY_C_CACHE, else ~/.cache/nxtway/firmware_c."""
    return cache_dir()


def built_module(directory: Path, module: str) -> Path | None:
    """The compiled extension `module` in `directory`, if one is there."""
    found = sorted(directory.glob(module + "*" + str(sysconfig.get_config_var("EXT_SUFFIX"))))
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


def make_ffi(module_name: str, digest: str | None = None):
    """The cffi builder of the extension `module_name` (MODULE or PACKAGE_MODULE), the source hash `digest` compiled in."""
    import cffi

    ffi = cffi.FFI()
    ffi.cdef(CDEF)
    ffi.set_source(module_name, PREAMBLE % (digest or source_hash()), sources=[str(p) for p in SOURCES],
                   include_dirs=[str(HERE / "include"), str(HERE / "src")],
                   extra_compile_args=CFLAGS)
    return ffi


def build(directory: Path | None = None) -> Path:
    """The compiled extension's path, compiling it first if needed; BuildError if it cannot be built."""
    return compile_cached(directory or cache_root() / source_hash(), MODULE, lambda: make_ffi(MODULE),
                          ", ".join(p.name for p in SOURCES), BuildError)


_module = None
origin: str | None = None  # after load(): "installed PATH" or "cache PATH"


def packaged_path() -> Path:
    """Where the extension built at install lives: beside this file."""
    return HERE / (MODULE + str(sysconfig.get_config_var("EXT_SUFFIX")))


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


class Selector:
    """A compiled extension or its fallback, as an environment variable says: c, the fallback's name, or auto (the default).

    Called, it gives the module `load()` returns, or None for the fallback. The
    outcome is decided once per process and choice: auto falls back saying why
    in one line on stderr; c that cannot be loaded, and any other value, are
    NxtwayErrors naming the variable. The C plant and the vector engine's
    kernels both choose this way.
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


def _compiled_hash(module) -> str:
    try:
        return module.ffi.string(module.lib.nxf_source_hash()).decode()
    except AttributeError:  # a module older than the hash in it
        return "none"


def _installed():
    """(the module built at install, None) if it is there and of these sources, else (None, why not)."""
    path = packaged_path()
    if not path.is_file():
        note = HERE / NOT_BUILT_NOTE
        if note.is_file():
            first = (note.read_text().splitlines() or ["(no reason recorded)"])[0]  # the rest: the full error, for a reader
            return None, f"the build at install failed: {first}"
        return None, None  # a source checkout, or an install from before setup.py: nothing to say
    try:
        module = exec_extension(PACKAGE_MODULE, path)
    except BuildError as exc:
        return None, f"the extension built at install is unusable: {exc}"
    compiled, here = _compiled_hash(module), source_hash()
    if compiled != here:
        return None, f"the extension built at install ({path}) is of other sources (hash {compiled}, the sources beside it: {here}): not used"
    return module, None


def load():
    """The extension module (`.ffi`, `.lib`): the one built at install if it fits, else the cache's (built if needed); once per process."""
    global _module, origin
    if _module is None:
        module, why_not = _installed()
        if module is not None:
            _module, origin = module, f"installed {packaged_path()}"
            return _module
        try:
            path = build()
        except BuildError as exc:
            raise BuildError(f"{why_not}; on first use: {exc}" if why_not else str(exc)) from None
        module = exec_extension(MODULE, path)
        if _compiled_hash(module) != source_hash():
            raise BuildError(f"{path} is not of the sources beside {__file__} (hash {_compiled_hash(module)}, not {source_hash()})")
        _module, origin = module, f"cache {path}" + (f" ({why_not})" if why_not else "")
    return _module


if __name__ == "__main__":
    try:
        load()
    except BuildError as exc:
        sys.exit(f"the C firmware was not built: {exc}")
    print(origin)
