"""What every floor shares: the record types that cross the HAL, the 4 ms time base, the error types, signal handling and the
version. Imports nothing of nxtway's other packages."""
