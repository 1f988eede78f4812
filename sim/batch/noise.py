"""Each member's seeded standard normals, the very stream plant.sensors draws, served a tick's row at a time.

The C engine draws each member's values from its PCG64 state (numpy's
bit generator, seeded as numpy's SeedSequence spawns it) with numpy's
ziggurat, one row per tick (sim/batch/csrc/vk_noise.c); rare streams (a
fault's extra noise) are numpy Generators drawn one value at a time.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def spawned(seed: int, child: int) -> np.random.SeedSequence:
    """SeedSequence(seed).spawn(n)[child] without the parent and its other children (the same entropy and spawn key)."""
    return np.random.SeedSequence(seed, spawn_key=(child,))


def pcg64_states(seed_seqs: Sequence[np.random.SeedSequence]) -> np.ndarray:
    """numpy.random.PCG64(ss)'s state for each SeedSequence as vk_pcg64 rows: state high and low, increment high and low."""
    rows = np.empty((len(seed_seqs), 4), dtype=np.uint64)
    mask = (1 << 64) - 1
    for row, ss in zip(rows, seed_seqs):
        st = np.random.PCG64(ss).state["state"]
        row[:] = (st["state"] >> 64, st["state"] & mask, st["inc"] >> 64, st["inc"] & mask)
    return rows


def kernel_states(kernel, seeds: Sequence[int], child: int) -> np.ndarray:
    """pcg64_states([spawned(seed, child) for seed in seeds]), computed by the C kernels (vk_pcg64_seeded): no SeedSequence
    or PCG64 object per stream (seeds below 2^63, child below 2^32)."""
    ffi = kernel.ffi
    seed_words = np.asarray(seeds, dtype=np.uint64)
    rows = np.empty((len(seed_words), 4), dtype=np.uint64)
    kernel.lib.vk_pcg64_seeded(len(seed_words), ffi.from_buffer("uint64_t[]", seed_words), child,
                               ffi.cast("vk_pcg64 *", ffi.from_buffer("uint64_t[]", rows)))
    return rows


class CNoise:
    """numpy's standard normals of each member's stream, drawn by the C kernels (vk_normals, one row per tick):
    each member's PCG64 is stepped in C, so the fused ticks draw their noise as they go (c_streams()).
    states: pcg64_states' (or kernel_states') rows."""

    def __init__(self, kernel, states: np.ndarray) -> None:
        self._ffi, self._lib = kernel.ffi, kernel.lib
        self._states = np.ascontiguousarray(states, dtype=np.uint64)
        self._row = np.empty(len(self._states), dtype=np.float64)

    def next(self) -> np.ndarray:
        """This tick's value of every member (a row valid until the next call)."""
        ffi = self._ffi
        self._lib.vk_normals(len(self._row), self.c_streams(), ffi.from_buffer("double[]", self._row))
        return self._row

    def c_streams(self):
        """The members' vk_pcg64 array (stepped in place by the kernels)."""
        return self._ffi.cast("vk_pcg64 *", self._ffi.from_buffer("uint64_t[]", self._states))

    def keep(self, keep: np.ndarray) -> None:
        """Only the members where keep is True remain (their streams where they were)."""
        self._states = np.ascontiguousarray(self._states[keep])
        self._row = np.empty(len(self._states), dtype=np.float64)


class LazyNoise:
    """One member's stream drawn one value at a time, its Generator made on first use (a rare fault's stream)."""

    __slots__ = ("_seed", "_child", "_gen")

    def __init__(self, seed: int, child: int) -> None:
        self._seed, self._child = seed, child
        self._gen: np.random.Generator | None = None

    def next(self) -> float:
        """The stream's next standard normal value."""
        if self._gen is None:
            self._gen = np.random.Generator(np.random.PCG64(spawned(self._seed, self._child)))
        return float(self._gen.standard_normal())
