"""HIL bridge: the firmware over a serial (pyserial) or CAN (python-can) link, and a device emulator."""
