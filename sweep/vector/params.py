"""Per-member firmware constants: each FixedGains field as one Python int when all members agree, else an int64 array."""

from __future__ import annotations

from dataclasses import fields
from typing import Sequence

import numpy as np

from firmware_py.config import FirmwareConfig
from firmware_py.gains import FixedGains

FIELDS = tuple(f.name for f in fields(FixedGains))


class MemberParams:
    """The FixedGains of N members, field by field (a scalar where uniform, so numpy ops take it as a weak Python int)."""

    def __init__(self, gains: Sequence[FixedGains]) -> None:
        self.gains = list(gains)
        distinct = set(self.gains)
        for name in FIELDS:
            if len(distinct) <= 1:
                value = getattr(self.gains[0], name) if self.gains else 0  # an empty batch: any value
            else:
                values = [getattr(g, name) for g in self.gains]
                first = values[0]
                value = first if all(v == first for v in values) else np.array(values, dtype=np.int64)
            setattr(self, name, value)
        self.battery_lo_q16 = _shift(self.battery_floor_mv, 16)
        self.battery_hi_q16 = _shift(self.battery_ceiling_mv, 16)

    @classmethod
    def from_configs(cls, configs: Sequence[FirmwareConfig]) -> MemberParams:
        """Convert each member's FirmwareConfig once (the same integers firmware_py uses)."""
        cache: dict[FirmwareConfig, FixedGains] = {}
        return cls([cache[c] if c in cache else cache.setdefault(c, FixedGains.from_config(c)) for c in configs])

    def keep(self, keep: np.ndarray) -> MemberParams:
        """The parameters of the members where `keep` is True, in order."""
        return MemberParams([g for g, k in zip(self.gains, keep) if k])


def _shift(value: int | np.ndarray, bits: int) -> int | np.ndarray:
    return value << bits
