/* firmware_c's sources, compiled into the kernels' extension as they are (firmware_c/src/nxf_firmware.c is not
 * changed), with more inlining than -O2 gives: the range tracker's track() is called 17 times a balancing tick.
 * Integer code only: the optimization level cannot change its results. (GCC only; other compilers take -O2.) */
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC optimize("O3")
#endif
#include "nxf_firmware.c"
