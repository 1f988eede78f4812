"""NXTway-GS firmware in integer fixed point, as it would run on the NXT's ARM7.

Imports nothing from plant, hil or logs: it sees the world through a HAL.
"""
