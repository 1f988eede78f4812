/* VK_WIDE: a loop over members compiled twice, four doubles wide where the processor has AVX2 (chosen when the
 * extension loads, by the loader's ifunc) and two wide (SSE2) elsewhere, so one build runs on every x86-64. The same
 * operations in the same order either way (no FMA: the avx2 target has none, and -ffp-contract=off), so the same bits.
 * gcc only: clang 14's clones of an exported function leave its plain symbol undefined, so clang builds two wide. */
#ifndef VK_WIDE_H
#define VK_WIDE_H

#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__) && defined(__has_attribute)
#if __has_attribute(target_clones)
#define VK_WIDE __attribute__((target_clones("avx2", "default")))
#define VK_WIDE_CLONED 1
#endif
#endif
#ifndef VK_WIDE
#define VK_WIDE
#endif

#endif
