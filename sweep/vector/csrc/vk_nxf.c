/* firmware_c's sources, compiled into the kernels' extension as they are (firmware_c/src/nxf_firmware.c is not
 * changed), with more inlining than -O2 gives: the range tracker's track() is called 17 times a balancing tick.
 * Integer code only: the optimization level cannot change its results. */
#pragma GCC optimize("O3")
#include "nxf_firmware.c"
