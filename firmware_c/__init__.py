"""The NXTway-GS firmware in C99 (src/, include/), bit-identical with firmware_py, and its Python wrapper.

`firmware_c.firmware.CFirmware` has the interface of `firmware_py.firmware.Firmware`; the compiled cffi
extension it needs is built on first use (`firmware_c.build`) into a cache directory keyed by the sources' hash.
"""
