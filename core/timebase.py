"""The firmware's base period, defined once: one 4 ms tick, for the firmware, the plant, the links and the runners."""

TICK_US = 4000
TICK_NS = TICK_US * 1000
TICKS_PER_S = 1_000_000 // TICK_US
TICK_S = TICK_US / 1_000_000  # configuration time and the plant only: the firmware's per-tick code counts ticks
