"""The vector engine: N members' firmware, plant, sensors and metrics advanced together in the C engine (csrc/)."""
