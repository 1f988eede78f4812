"""Per-variable range tracking and saturation counting for the fixed-point code.

The per-tick code keeps the fast path inline: `if not mn[i] <= v <= mx[i]:
v = track(i, v)`. Only a value outside everything seen so far reaches
`track`, which saturates it to the variable's declared range (counting the
saturation) and widens the seen range. Integers only.
"""

from __future__ import annotations

I32_MIN = -(2**31)
I32_MAX = 2**31 - 1
I64_MIN = -(2**63)
I64_MAX = 2**63 - 1


class RangeTracker:
    """Declared range, seen min/max and saturation count of each named fixed-point variable."""

    __slots__ = ("names", "units", "qs", "lo", "hi", "mn", "mx", "sat", "total")

    def __init__(self) -> None:
        self.names: list[str] = []
        self.units: list[str] = []
        self.qs: list[int] = []
        self.lo: list[int] = []
        self.hi: list[int] = []
        self.mn: list[int] = []
        self.mx: list[int] = []
        self.sat: list[int] = []
        self.total = 0

    def add(self, name: str, unit: str, q: int, lo: int = I32_MIN, hi: int = I32_MAX) -> int:
        """Declare a variable; returns its index for the inline checks."""
        self.names.append(name)
        self.units.append(unit)
        self.qs.append(q)
        self.lo.append(lo)
        self.hi.append(hi)
        self.mn.append(hi)
        self.mx.append(lo)
        self.sat.append(0)
        return len(self.names) - 1

    def track(self, i: int, v: int) -> int:
        """Slow path: saturate `v` to variable i's declared range (counted) and widen its seen range."""
        if v > self.hi[i]:
            v = self.hi[i]
            self.sat[i] += 1
            self.total += 1
        elif v < self.lo[i]:
            v = self.lo[i]
            self.sat[i] += 1
            self.total += 1
        if v < self.mn[i]:
            self.mn[i] = v
        if v > self.mx[i]:
            self.mx[i] = v
        return v

    def report(self) -> dict[str, dict]:
        """{name: {"min", "max", "saturations", "q", "unit"}} in raw integers (min/max None if never set)."""
        out = {}
        for i, name in enumerate(self.names):
            seen = self.mn[i] <= self.mx[i]
            out[name] = {
                "min": self.mn[i] if seen else None,
                "max": self.mx[i] if seen else None,
                "saturations": self.sat[i],
                "q": self.qs[i],
                "unit": self.units[i],
            }
        return out
