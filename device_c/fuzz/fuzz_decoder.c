/*
 * fuzz_decoder: the frame decoder and the device session fed arbitrary bytes, under
 * -fsanitize=address,undefined -fno-sanitize-recover=all. Without libFuzzer (no clang here) it runs its own
 * deterministic corpus: valid frame sequences (HELLO, ACTUATORs in and out of order, STOP, ...) and their mutations.
 *
 * usage: fuzz_decoder N [SEED]     N inputs; prints the inputs per second. Exit 0, or an abort naming the broken rule.
 * Built with -DNXD_LIBFUZZER it is a libFuzzer target (LLVMFuzzerTestOneInput) instead.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "nxtway_device.h"

#define MAX_INPUT 2048

#define CHECK(cond) do { if (!(cond)) { fprintf(stderr, "fuzz_decoder: %s:%d: %s\n", __FILE__, __LINE__, #cond); abort(); } } while (0)

typedef struct {
    nxd_rx rx;              /* decodes what the device wrote */
    uint32_t written, samples, refuse_every;
} sink;

static unsigned long frames_decoded, sessions_opened, device_frames;

static bool sink_write(void *ctx, const uint8_t *bytes, size_t len)
{
    sink *s = ctx;
    size_t i;
    nxd_frame f;
    int complete = 0;
    CHECK(len >= 2 && len <= NXD_MAX_WIRE && bytes[len - 1] == 0);
    if (s->refuse_every != 0 && ++s->written % s->refuse_every == 0)
        return false; /* the link is full now and then */
    for (i = 0; i < len; i++) {
        nxd_result r = nxd_rx_push(&s->rx, bytes[i], &f);
        CHECK(i + 1 == len ? r == NXD_OK : r == NXD_NONE); /* every write is exactly one valid frame */
        if (r == NXD_OK) {
            CHECK(f.type == NXD_HELLO_ACK || f.type == NXD_SENSOR || f.type == NXD_FAULT);
            s->samples += f.type == NXD_SENSOR;
            complete++;
        }
    }
    CHECK(complete == 1);
    device_frames++;
    return true;
}

static void sink_actuate(void *ctx, uint32_t tick, int8_t pwm_l, int8_t pwm_r, uint8_t mode)
{
    (void)ctx;
    (void)tick;
    CHECK(pwm_l >= -100 && pwm_l <= 100 && pwm_r >= -100 && pwm_r <= 100 && mode <= 3);
}

static void sink_sample(void *ctx, uint32_t tick, nxd_sensor *out)
{
    (void)ctx;
    out->gyro_adc = (uint16_t)(tick % 1100u); /* sometimes out of range: the library must clip it */
    out->enc_l_deg = (int32_t)(tick * 7u % 1000u) - 500;
    out->enc_r_deg = -out->enc_l_deg;
    out->battery_mv = 8000;
    out->status = 0;
}

/* The decoder alone: split at 0x00 as the stream decoder does; every accepted body must re-encode to itself. */
static void fuzz_codec(const uint8_t *data, size_t size)
{
    nxd_rx rx;
    nxd_frame f, g;
    size_t i, start = 0;
    unsigned long ok_stream = 0, ok_direct = 0;
    nxd_rx_init(&rx);
    for (i = 0; i < size; i++) {
        nxd_result r = nxd_rx_push(&rx, data[i], &f);
        CHECK(rx.len <= NXD_MAX_ENCODED);
        if (r == NXD_OK) {
            uint8_t body[NXD_MAX_BODY], wire[NXD_MAX_WIRE];
            size_t n = nxd_encode_body(&f, body), m = nxd_encode(&f, wire);
            CHECK(n > 0 && m == nxd_cobs_encode(body, n, wire) + 1);
            CHECK(nxd_decode_body(body, n, &g) == NXD_OK && nxd_encode_body(&g, body) == n);
            ok_stream++;
        }
        if (data[i] == 0) {
            size_t len = i - start;
            if (len > 0 && len <= NXD_MAX_ENCODED) {
                uint8_t body[NXD_MAX_BODY], again[NXD_MAX_BODY];
                int n = nxd_cobs_decode(data + start, len, body, sizeof body);
                if (n >= 0 && nxd_decode_body(body, (size_t)n, &f) == NXD_OK) {
                    CHECK(nxd_encode_body(&f, again) == (size_t)n && memcmp(again, body, (size_t)n) == 0);
                    ok_direct++;
                }
            }
            start = i + 1;
        }
    }
    (void)ok_direct;
    frames_decoded += ok_stream;
}

/* The device session: the input in chunks, the clock advanced between them by amounts the input picks. */
static void fuzz_session(const uint8_t *data, size_t size)
{
    nxd_device dev;
    sink s;
    nxd_callbacks cb;
    size_t i = 0;
    uint32_t now = size > 0 ? (uint32_t)data[0] * 0x01010101u : 0; /* clocks near the wrap too */
    memset(&s, 0, sizeof s);
    nxd_rx_init(&s.rx);
    s.refuse_every = size > 1 ? data[1] % 8u : 0;
    cb.ctx = &s;
    cb.write = sink_write;
    cb.actuate = sink_actuate;
    cb.sample = sink_sample;
    cb.ended = NULL;
    nxd_device_init(&dev, &cb, "fuzz", (uint16_t)(size > 2 ? data[2] & 0x0Fu : 0x0Fu));
    while (i < size) {
        size_t chunk = 1 + data[i] % 29u;
        uint32_t wait;
        if (chunk > size - i)
            chunk = size - i;
        nxd_device_feed(&dev, data + i, chunk, now);
        CHECK(dev.rx.len <= NXD_MAX_ENCODED);
        CHECK(dev.state != NXD_RUNNING || dev.sample_len > 0);
        wait = nxd_device_poll(&dev, now);
        CHECK(wait <= NXD_SESSION_TIMEOUT_US);
        now += (data[i] & 0x80u) ? wait : (uint32_t)data[i] * 97u;
        i += chunk;
    }
    nxd_device_poll(&dev, now + NXD_SESSION_TIMEOUT_US + 1u); /* the host goes silent */
    CHECK(dev.state == NXD_WAIT_HELLO);
    sessions_opened += dev.stats.sessions;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    fuzz_codec(data, size);
    fuzz_session(data, size);
    return 0;
}

#ifndef NXD_LIBFUZZER
static uint64_t rng_state;

static uint32_t rnd(void)
{
    rng_state ^= rng_state >> 12;
    rng_state ^= rng_state << 25;
    rng_state ^= rng_state >> 27;
    return (uint32_t)((rng_state * 2685821657736338717ull) >> 32);
}

/* A valid host (or device) frame, picked at random; host frames mostly, so sessions open and run. */
static size_t random_frame(uint8_t *out, uint32_t *seq)
{
    nxd_frame f;
    uint32_t k = rnd() % 16u;
    memset(&f, 0, sizeof f);
    if (k < 3) {
        f.type = NXD_HELLO;
        f.u.hello.version = (uint8_t)(k == 0 ? rnd() % 4u : 1u + rnd() % 2u);
        f.u.hello.mode = (uint8_t)(rnd() % 3u == 0 ? rnd() % 4u : rnd() % 2u);
        *seq = 0;
    } else if (k < 11) {
        f.type = NXD_ACTUATOR;
        f.u.actuator.seq = rnd() % 8u == 0 ? rnd() : (*seq)++ - (rnd() % 4u == 0 ? 1u : 0u);
        f.u.actuator.pwm_l = (int8_t)((int)(rnd() % 201u) - 100);
        f.u.actuator.pwm_r = (int8_t)((int)(rnd() % 201u) - 100);
        f.u.actuator.mode = (uint8_t)(rnd() % 4u);
    } else if (k < 12) {
        f.type = NXD_STOP;
    } else if (k < 13) {
        f.type = NXD_HELLO_ACK;
        memcpy(f.u.hello_ack.device_id, "nxtway-emu", 10);
    } else if (k < 14) {
        f.type = NXD_SENSOR;
        f.u.sensor.seq = rnd();
        f.u.sensor.gyro_adc = (uint16_t)(rnd() % 1024u);
        f.u.sensor.enc_l_deg = (int32_t)(rnd() % 100000u) - 50000;
    } else {
        f.type = NXD_FAULT;
        f.u.fault.code = (uint16_t)rnd();
        f.u.fault.detail_len = (uint8_t)(rnd() % 65u);
        memset(f.u.fault.detail, 'a' + (int)(rnd() % 26u), f.u.fault.detail_len);
    }
    return nxd_encode(&f, out);
}

static size_t make_input(uint8_t *buf)
{
    size_t n = 0, i, mutations;
    uint32_t seq = 0, kind = rnd() % 10u;
    if (kind == 0) { /* pure noise */
        n = rnd() % 512u;
        for (i = 0; i < n; i++)
            buf[i] = (uint8_t)(rnd() % 4u == 0 ? 0 : rnd());
        return n;
    }
    while (n + NXD_MAX_WIRE < MAX_INPUT && rnd() % 12u != 0)
        n += random_frame(buf + n, &seq);
    mutations = kind < 4 ? 0 : rnd() % 8u;
    for (i = 0; i < mutations && n > 0; i++) {
        size_t at = rnd() % n;
        switch (rnd() % 6u) {
        case 0: buf[at] ^= (uint8_t)(1u << (rnd() % 8u)); break;
        case 1: buf[at] = (uint8_t)rnd(); break;
        case 2: buf[at] = 0; break;
        case 3: /* delete a byte */
            memmove(buf + at, buf + at + 1, n - at - 1);
            n--;
            break;
        case 4: /* insert a byte */
            if (n < MAX_INPUT) {
                memmove(buf + at + 1, buf + at, n - at);
                buf[at] = (uint8_t)rnd();
                n++;
            }
            break;
        default: /* a run without delimiters: an oversized frame */
            for (; at < n && at < MAX_INPUT; at++)
                if (buf[at] == 0 && rnd() % 2u == 0)
                    buf[at] = 0x55;
            break;
        }
    }
    return n;
}

int main(int argc, char **argv)
{
    static uint8_t buf[MAX_INPUT];
    unsigned long n_inputs, i;
    clock_t t0;
    double elapsed_s;
    char *end = NULL;
    if (argc < 2 || (n_inputs = strtoul(argv[1], &end, 10), *end != '\0')) {
        fprintf(stderr, "usage: fuzz_decoder N [SEED]   (N inputs, an integer)\n");
        return 2;
    }
    rng_state = argc > 2 ? strtoull(argv[2], NULL, 10) * 0x9E3779B97F4A7C15ull + 1u : 0x853C49E6748FEA9Bull;
    t0 = clock();
    for (i = 0; i < n_inputs; i++) {
        size_t n = make_input(buf);
        LLVMFuzzerTestOneInput(buf, n);
    }
    elapsed_s = (double)(clock() - t0) / CLOCKS_PER_SEC;
    printf("fuzz_decoder: %lu inputs, %lu frames decoded, %lu sessions opened, %lu device frames checked, "
           "%.2f s, %.0f inputs/s\n", n_inputs, frames_decoded, sessions_opened, device_frames, elapsed_s,
           elapsed_s > 0 ? n_inputs / elapsed_s : 0.0);
    return 0;
}
#endif
