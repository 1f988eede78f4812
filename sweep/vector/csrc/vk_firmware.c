/* firmware_c's tick for n members, one nxf_firmware each (see vk_kernels.h). */
#include <stddef.h>
#include <string.h>

#include "vk_kernels.h"

int64_t vk_fw_tick(int64_t n, nxf_firmware *fw, const int64_t *const *in, const vk_fw_bounds *bounds, int64_t *out,
                   int32_t *n_events) {
    for (int64_t i = 0; i < n; i++)
        for (int r = 0; r < 8; r++)
            if (in[r][i] < bounds->lo[r] || in[r][i] > bounds->hi[r])
                return 8 * i + r;
    int64_t v[NXF_N_OUT];
    for (int64_t i = 0; i < n; i++) {
        nxf_firmware *f = &fw[i];
        nxf_balance_args(f, (int32_t)in[0][i], (int32_t)in[1][i], (int32_t)in[2][i], (int32_t)in[3][i], (int32_t)in[4][i],
                         (int32_t)in[5][i], (int32_t)in[6][i], (int32_t)in[7][i]);
        if (nxf_supervisor_due(f))
            nxf_supervise(f);
        n_events[i] = nxf_finish(f, 0, 0, v); /* SIL's clock: 0 us per task */
        for (int r = 0; r < NXF_N_OUT; r++)
            out[r * n + i] = v[r];
    }
    return -1;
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
