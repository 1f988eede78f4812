"""Per-variable range tracking and saturation counting for the fixed-point code.

`RangeTracker.add` declares a variable and returns its `Slot`. The per-tick
code keeps the fast path inline: `if not slot.mn <= v <= slot.mx: v =
slot.track(v)`. Only a value outside everything seen so far reaches
`track`, which saturates it to the variable's declared range (counting the
saturation) and widens the seen range. Integers only.
"""

from __future__ import annotations

I32_MIN = -(2**31)
I32_MAX = 2**31 - 1
I64_MIN = -(2**63)
I64_MAX = 2**63 - 1


class Slot:
    """One tracked variable: declared range lo..hi, seen range mn..mx (empty until the first value) and saturations."""

    __slots__ = ("name", "unit", "q", "lo", "hi", "mn", "mx", "sat", "_owner")

    def __init__(self, owner: RangeTracker, name: str, unit: str, q: int, lo: int, hi: int) -> None:
        self.name = name
        self.unit = unit
        self.q = q
        self.lo = lo
        self.hi = hi
        self.mn = hi
        self.mx = lo
        self.sat = 0
        self._owner = owner

    def track(self, v: int) -> int:
        """Slow path: saturate `v` to the declared range (counted here and in the tracker's total) and widen the seen range."""
        if not self.lo <= v <= self.hi:
            v = self.hi if v > self.hi else self.lo
            self.sat += 1
            self._owner.total += 1
        if v < self.mn:
            self.mn = v
        if v > self.mx:
            self.mx = v
        return v


class RangeTracker:
    """The tracked fixed-point variables of one firmware (or balancer), in declaration order, and their saturation total."""

    __slots__ = ("slots", "total")

    def __init__(self) -> None:
        self.slots: list[Slot] = []
        self.total = 0

    def add(self, name: str, unit: str, q: int, lo: int = I32_MIN, hi: int = I32_MAX) -> Slot:
        """Declare a variable; returns its slot for the inline checks."""
        slot = Slot(self, name, unit, q, lo, hi)
        self.slots.append(slot)
        return slot

    def report(self) -> dict[str, dict]:
        """{name: {"min", "max", "saturations", "q", "unit"}} in raw integers (min/max None if never set)."""
        out = {}
        for s in self.slots:
            seen = s.mn <= s.mx
            out[s.name] = {
                "min": s.mn if seen else None,
                "max": s.mx if seen else None,
                "saturations": s.sat,
                "q": s.q,
                "unit": s.unit,
            }
        return out
