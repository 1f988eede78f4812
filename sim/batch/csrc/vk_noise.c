/* Each member's standard normals in C: the values numpy.random.Generator(PCG64(seed_seq)).standard_normal() draws, to the
 * bit. PCG64 (numpy's: the 128-bit LCG, then the XSL-RR output of the new state) is stepped here, inline; the ziggurat's
 * common case (99 % of draws) too, with numpy's own tables, read once out of numpy's random_standard_normal
 * (libnpyrandom, linked in) by vk_noise_init; every other draw is numpy's function itself, handed the bits already
 * drawn. ckernel.check_kernel_noise compares the streams with numpy's at load. */
#include <stdbool.h>
#include <string.h>

#include "numpy/random/bitgen.h"
#include "vk_kernels.h"

double random_standard_normal(bitgen_t *bitgen_state); /* numpy/random/lib/libnpyrandom.a */

typedef unsigned __int128 u128;

static const u128 PCG64_MULTIPLIER = ((u128)2549297995355413924u << 64) | 4865540595714422341u;
static const double TWO_M53 = 1.0 / 9007199254740992.0;

static uint64_t ki[256]; /* the ziggurat's layers: the common case is rabs < ki[idx], x = rabs * wi[idx] */
static double wi[256];
static bool tables_read;

static inline uint64_t pcg64_next(vk_pcg64 *g) {
    u128 s = ((u128)g->state_hi << 64 | g->state_lo) * PCG64_MULTIPLIER + ((u128)g->inc_hi << 64 | g->inc_lo);
    uint64_t hi = (uint64_t)(s >> 64), lo = (uint64_t)s;
    g->state_hi = hi, g->state_lo = lo;
    uint64_t x = hi ^ lo;
    unsigned rot = (unsigned)(hi >> 58);
    return (x >> rot) | (x << ((64u - rot) & 63u));
}

/* numpy's bitgen_t over a member's PCG64 that first gives back the 64 bits already drawn */
typedef struct {
    vk_pcg64 *g;
    uint64_t first;
    bool given;
} replay;

static uint64_t replay_u64(void *st) {
    replay *r = st;
    if (!r->given) {
        r->given = true;
        return r->first;
    }
    return pcg64_next(r->g);
}

static uint32_t replay_u32(void *st) { /* random_standard_normal draws no 32-bit values */
    return (uint32_t)(replay_u64(st) >> 32);
}

static double replay_double(void *st) {
    return (double)(replay_u64(st) >> 11) * TWO_M53;
}

static double slow_normal(vk_pcg64 *g, uint64_t first) {
    replay r = {g, first, false};
    bitgen_t b = {&r, replay_u64, replay_u32, replay_double, replay_u64};
    return random_standard_normal(&b);
}

static inline double normal(vk_pcg64 *g) {
    uint64_t r = pcg64_next(g);
    int idx = (int)(r & 0xff);
    uint64_t rabs = (r >> 9) & 0x000fffffffffffffu;
    double x = (double)(int64_t)rabs * wi[idx]; /* rabs < 2^52: the signed conversion is exact (and one instruction) */
    uint64_t bits;
    memcpy(&bits, &x, sizeof bits);
    bits ^= ((r >> 8) & 1) << 63; /* numpy's `if (sign) x = -x;` without a branch (the sign is a coin toss: mispredicted) */
    memcpy(&x, &bits, sizeof x);
    return rabs < ki[idx] ? x : slow_normal(g, r);
}

void vk_normals(int64_t n, vk_pcg64 *g, double *out) {
    if (!tables_read)
        vk_noise_init();
    for (int64_t i = 0; i < n; i++)
        out[i] = normal(&g[i]);
}

/* numpy's SeedSequence (after O'Neill's seed_seq): a pool of four 32-bit words hashed from the entropy words, every word
   mixed into every other, and the state words hashed out of the pool in turn. */
#define SS_POOL 4
#define SS_INIT_A 0x43b0d7e5u
#define SS_MULT_A 0x931e8875u
#define SS_INIT_B 0x8b51f9ddu
#define SS_MULT_B 0x58f38dedu
#define SS_MIX_L 0xca01f9ddu
#define SS_MIX_R 0x4973f715u

static inline uint32_t ss_hash(uint32_t v, uint32_t *k) {
    v ^= *k;
    *k *= SS_MULT_A;
    v *= *k;
    return v ^ (v >> 16);
}

static inline uint32_t ss_mix(uint32_t x, uint32_t y) {
    uint32_t r = SS_MIX_L * x - SS_MIX_R * y;
    return r ^ (r >> 16);
}

/* SeedSequence(entropy, spawn_key=(child,)).generate_state(4, uint64) for an entropy below 2^64: its entropy words are the
   entropy's low and high words, zeros up to the pool's size (numpy pads a spawned sequence's), then the child. */
static void ss_state(uint64_t entropy, uint32_t child, uint64_t words[4]) {
    const uint32_t e[SS_POOL + 1] = {(uint32_t)entropy, (uint32_t)(entropy >> 32), 0u, 0u, child};
    uint32_t pool[SS_POOL], k = SS_INIT_A;
    for (int i = 0; i < SS_POOL; i++)
        pool[i] = ss_hash(e[i], &k);
    for (int src = 0; src < SS_POOL; src++)
        for (int dst = 0; dst < SS_POOL; dst++)
            if (src != dst)
                pool[dst] = ss_mix(pool[dst], ss_hash(pool[src], &k));
    for (int dst = 0; dst < SS_POOL; dst++)
        pool[dst] = ss_mix(pool[dst], ss_hash(e[SS_POOL], &k));
    uint32_t kb = SS_INIT_B, out[8];
    for (int i = 0; i < 8; i++) {
        uint32_t v = pool[i % SS_POOL] ^ kb;
        kb *= SS_MULT_B;
        v *= kb;
        out[i] = v ^ (v >> 16);
    }
    for (int i = 0; i < 4; i++)
        words[i] = (uint64_t)out[2 * i] | (uint64_t)out[2 * i + 1] << 32; /* numpy views the words little-endian */
}

void vk_pcg64_seeded(int64_t n, const uint64_t *seeds, uint32_t child, vk_pcg64 *out) {
    for (int64_t i = 0; i < n; i++) {
        uint64_t w[4];
        ss_state(seeds[i], child, w);
        /* PCG64's seeding (pcg_setseq_128_srandom_r): inc = 2 initseq + 1, one step from 0, add initstate, one step */
        u128 inc = ((u128)w[2] << 64 | w[3]) << 1 | 1u;
        u128 s = inc;
        s += (u128)w[0] << 64 | w[1];
        s = s * PCG64_MULTIPLIER + inc;
        out[i].state_hi = (uint64_t)(s >> 64), out[i].state_lo = (uint64_t)s;
        out[i].inc_hi = (uint64_t)(inc >> 64), out[i].inc_lo = (uint64_t)inc;
    }
}

/* a bitgen_t that gives one chosen value, then values that end any draw at once, and counts its doubles */
typedef struct {
    uint64_t value;
    int u64_calls, double_calls;
} probe;

static uint64_t probe_u64(void *st) {
    probe *p = st;
    return p->u64_calls++ == 0 ? p->value : 0u; /* layer 0, rabs 0: returned at once */
}

static uint32_t probe_u32(void *st) {
    return (uint32_t)probe_u64(st);
}

static double probe_double(void *st) {
    ((probe *)st)->double_calls++;
    return 0.5;
}

static double probe_draw(int idx, uint64_t rabs, bool *common) {
    probe p = {(rabs << 9) | (uint64_t)idx, 0, 0};
    bitgen_t b = {&p, probe_u64, probe_u32, probe_double, probe_u64};
    double x = random_standard_normal(&b);
    *common = p.u64_calls == 1 && p.double_calls == 0;
    return x;
}

int vk_noise_init(void) {
    if (tables_read)
        return 0;
    for (int idx = 0; idx < 256; idx++) {
        bool common;
        uint64_t lo = 0, hi = (uint64_t)1 << 52; /* ki[idx]: the least rabs not in the common case (2^52: none) */
        while (lo < hi) {
            uint64_t mid = lo + (hi - lo) / 2;
            probe_draw(idx, mid, &common);
            if (common)
                lo = mid + 1;
            else
                hi = mid;
        }
        ki[idx] = lo;
        wi[idx] = lo > 1 ? probe_draw(idx, 1, &common) : 0.0; /* 1 * wi[idx]; a layer never common needs none */
    }
    if (ki[0] <= 1)
        return -1; /* the probes end on layer 0's rabs 0 */
    tables_read = true;
    return 0;
}
