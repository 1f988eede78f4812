/* firmware_c's tick for n members, one nxf_firmware each (see vk_kernels.h). firmware_c's sources are compiled in here
 * as they are (firmware_c/src/nxf_firmware.c is included, not changed), so that its functions inline into the loop over
 * members, with more inlining than -O2 gives: the range tracker's track() is called 17 times a balancing tick.
 * Integer code only: the optimization level cannot change its results. (GCC only; other compilers take -O2.) */
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC optimize("O3")
#endif
#include "nxf_firmware.c"

#include "vk_kernels.h"
#include "vk_wide.h"

#if defined(__GNUC__) && !defined(__clang__)
#define VK_FLATTEN __attribute__((flatten)) /* the tick's firmware calls inlined into the loop over members */
#else
#define VK_FLATTEN
#endif

/* -1, or 8 * i + r of the first input (in member order) outside its range */
VK_WIDE static int64_t first_bad_input(int64_t n, const int64_t *const *in, const vk_fw_bounds *bounds) {
    if (n <= 0)
        return -1;
    bool bad = false;
    for (int r = 0; r < 8; r++) { /* each row's least and greatest value: no exit in the loop, so it vectorizes */
        const int64_t *x = in[r];
        int64_t mn = x[0], mx = x[0];
        for (int64_t i = 1; i < n; i++) {
            mn = x[i] < mn ? x[i] : mn;
            mx = x[i] > mx ? x[i] : mx;
        }
        bad |= mn < bounds->lo[r] || mx > bounds->hi[r];
    }
    if (!bad)
        return -1;
    for (int64_t i = 0; i < n; i++)
        for (int r = 0; r < 8; r++)
            if (in[r][i] < bounds->lo[r] || in[r][i] > bounds->hi[r])
                return 8 * i + r;
    return -1;
}

VK_FLATTEN int64_t vk_fw_tick(int64_t n, nxf_firmware *fw, const int64_t *const *in, const vk_fw_bounds *bounds, int64_t *out,
                   int32_t *n_events, bool state) {
    int64_t bad = first_bad_input(n, in, bounds);
    if (bad >= 0)
        return bad;
    for (int64_t i = 0; i < n; i++) {
        nxf_firmware *f = &fw[i];
        nxf_balance_args(f, (int32_t)in[0][i], (int32_t)in[1][i], (int32_t)in[2][i], (int32_t)in[3][i], (int32_t)in[4][i],
                         (int32_t)in[5][i], (int32_t)in[6][i], (int32_t)in[7][i]);
        if (nxf_supervisor_due(f))
            nxf_supervise(f);
        n_events[i] = nxf_finish(f, 0, 0, NULL); /* SIL's clock: 0 us per task */
        if (state)
            outputs(f, out + i, n);
        else
            outputs_command(f, out + i, n);
    }
    return -1;
}

void vk_fw_outputs(int64_t n, const nxf_firmware *fw, int64_t *out) {
    for (int64_t i = 0; i < n; i++)
        outputs(&fw[i], out + i, n);
}

int64_t vk_fw_keep(int64_t n, nxf_firmware *fw, const bool *keep) {
    int64_t k = 0;
    for (int64_t i = 0; i < n; i++) {
        if (!keep[i])
            continue;
        if (k != i)
            memcpy(&fw[k], &fw[i], sizeof *fw);
        k++;
    }
    return k;
}
