/* The Cortex-M3 vector table for the PIL image: the initial stack pointer and the reset vector (newlib rdimon's _start,
   which clears .bss, sets up semihosting I/O and calls main); every other exception stops in a loop. */
#include <stdint.h>

extern void _start(void);
extern char _stack_top[];

static void halt(void)
{
    for (;;) {
    }
}

#define H ((uint32_t)(uintptr_t)halt)
__attribute__((section(".isr_vector"), used)) static const uint32_t vectors[16] = {
    (uint32_t)(uintptr_t)_stack_top, (uint32_t)(uintptr_t)_start, H, H, H, H, H, 0, 0, 0, 0, H, H, 0, H, H,
};
