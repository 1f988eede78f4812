"""The vector engine's firmware: N fixed-point firmware instances advanced together in numpy int64, bit-identical to firmware_py."""

from sweep.vector.batch import CommandBatch, SensorBatch, VectorTick
from sweep.vector.firmware import VectorFirmware

__all__ = ["CommandBatch", "SensorBatch", "VectorFirmware", "VectorTick"]
