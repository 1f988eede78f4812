"""The batch engine's C kernels (sim/batch/csrc/): the body's step and the firmware's tick of every member in one call.

Built by core.cbuild from sim/batch/kbuild.py's description: at install (setup.py) into the package, used when the
source hash compiled into it is that of the sources beside it; else on first use into the cache
`$NXTWAY_C_CACHE/sim_batch` or `~/.cache/nxtway/sim_batch`. The firmware kernel compiles firmware_c's own sources
(firmware_c/src/nxf_firmware.c) into the same extension, one nxf_firmware per member. The plant kernel is
plant/csrc/nx_rk4.h's RK4 (the single-run C plant's too), compiled with plant.cbody's flags (-O3, no FMA contraction,
no reassociation) and plant.trig's sin/cos, so it is the reference plant bit for bit; at load, its sin/cos and its
noise are checked against plant.trig's and numpy's.

Where they cannot be had (no C compiler, a compile error, a check that
fails), load() raises KernelError with the reason in one line: `nxtway sweep`
then runs the process engine over the reference code and says so, and
`nxtway sil --firmware c` runs firmware_c per tick in Python.

`python -m sim.batch.ckernel` loads (building if needed) and prints the module's path.
"""

from __future__ import annotations

import functools
import hashlib
from collections.abc import Sequence
from pathlib import Path

from core import cbuild
from plant import trig
from sim.batch.kbuild import CSRC, EXTENSION, HEADERS, SOURCES, source_hash

__all__ = ["CSRC", "HEADERS", "SOURCES", "KernelError", "build", "load", "source_hash"]


class KernelError(cbuild.BuildError):
    """The kernels could not be built, loaded or trusted (no cffi, no compiler, a compile error, a libm mismatch)."""


def build(directory: Path | None = None) -> Path:
    """The compiled extension's path, compiling it first if needed (core.cbuild's cache); KernelError if it cannot be built."""
    return EXTENSION.build(directory, KernelError)


def check_kernel_trig(module, samples: int = 2_000, seed: int = 13) -> None:
    """KernelError unless the kernel's sin/cos (nx_sincos, as compiled) give plant.trig's results to the bit (a compiler that
    contracted or reassociated its arithmetic would not, on most samples). Every process that loads the kernels runs it:
    `samples` per range keeps it to a few ms (the tests check many more)."""
    import numpy as np

    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.uniform(-1.6, 1.6, samples), rng.uniform(-200.0, 200.0, samples), [0.0, -0.0, 1e-300, -1e-300]])
    s, c = np.empty_like(x), np.empty_like(x)
    ffi, lib = module.ffi, module.lib
    lib.vk_sincos_as_kernel(len(x), ffi.cast("double *", x.ctypes.data), ffi.cast("double *", s.ctypes.data),
                            ffi.cast("double *", c.ctypes.data))
    pairs = [trig.sin_cos(v) for v in x.tolist()]
    for got, name, part in ((s, "sin", 0), (c, "cos", 1)):
        want = np.array([p[part] for p in pairs])
        bad = np.flatnonzero(got.view(np.int64) != want.view(np.int64))
        if bad.size:
            v = float(x[bad[0]])
            raise KernelError(f"the kernel's {name}({v!r}) differs from plant.trig's in the last bit")


def check_kernel_noise(module, streams: int = 120, draws: int = 400, seed: int = 13) -> None:
    """Reads numpy's ziggurat tables into the kernel (vk_noise_init); KernelError unless its seeding (vk_pcg64_seeded) gives
    numpy's PCG64 states of SeedSequences spawned from `streams` seeds (the ends of their range among them) and their
    streams (vk_normals) give what numpy's Generator(PCG64).standard_normal() gives, to the bit, for `draws` values of each
    (the ziggurat's rare cases included: about 1 draw in 100)."""
    import numpy as np

    from sim.batch.noise import CNoise, kernel_states, pcg64_states, spawned

    code = int(module.lib.vk_noise_init())
    if code != 0:
        raise KernelError(f"numpy's random_standard_normal is not the ziggurat the kernel expects (vk_noise_init: {code})")
    ends = [0, 1, 2**32 - 1, 2**32, 2**63 - 1]
    seeds = ends + np.random.default_rng(seed).integers(0, 2**63, streams - len(ends)).tolist()
    for child in (0, 1, 2):
        part = seeds[child::3]
        got_states = kernel_states(module, part, child)
        want_states = pcg64_states([spawned(s, child) for s in part])
        bad = np.flatnonzero((got_states != want_states).any(axis=1))
        if bad.size:
            raise KernelError(f"the kernel's PCG64 seeded from SeedSequence({part[bad[0]]}, spawn_key=({child},)) differs from numpy's")
    seqs = [spawned(s, 0) for s in seeds]
    noise = CNoise(module, pcg64_states(seqs))
    got = np.stack([noise.next().copy() for _ in range(draws)], axis=1)
    want = np.stack([np.random.Generator(np.random.PCG64(ss)).standard_normal(draws) for ss in seqs])
    bad = np.argwhere(got.view(np.int64) != want.view(np.int64))
    if bad.size:
        k, t = (int(v) for v in bad[0])
        raise KernelError(f"the kernel's normal draw {t} of stream {k} differs from numpy's ({got[k, t]!r} != {want[k, t]!r})")


@functools.cache
def _load():
    """The extension module (`.ffi`, `.lib`): the one built at install if it is of these sources, else the cache's (built
    if needed); loaded and checked once per process; KernelError if none."""
    module = EXTENSION.load(KernelError)[0]
    marker = checked_marker(module)
    if marker.exists():
        module.lib.vk_noise_init()  # numpy's ziggurat tables into the kernel (vk_normals also reads them on its first call)
        return module
    check_kernel_trig(module)
    check_kernel_noise(module)
    try:
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.touch()
    except OSError:
        pass  # a read-only cache: the checks run again in the next process
    return module


def checked_marker(module) -> Path:
    """The file that says this build's load checks passed with this numpy: the checks depend only on the compiled module
    and numpy's random library, so they run once per build and numpy version, not in every process (each costs ~0.1 s)."""
    import numpy

    so = Path(module.__file__).resolve()
    st = so.stat()
    key = f"{so}|{st.st_size}|{st.st_mtime_ns}|{EXTENSION.compiled_hash(module)}|numpy {numpy.__version__}"
    return cbuild.cache_dir(EXTENSION.kind) / "checked" / hashlib.sha256(key.encode()).hexdigest()[:16]


@functools.cache
def unavailable_reason() -> str | None:
    """Why the kernels cannot be had here, in one line (None: load() gives them); tried once per process."""
    try:
        load()
    except KernelError as exc:
        return str(exc)
    return None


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
            setattr(made, field, self.ffi.from_buffer(CTYPES[np.dtype(dtype).name], a))
        self._key, self._made, self._keep = tuple(map(id, keep)), made, keep
        return made


CTYPES = {"float64": "double[]", "int64": "int64_t[]", "bool": "bool[]", "int32": "int32_t[]"}


if __name__ == "__main__":
    print(load().__file__)
