/* The frame codec and the stream decoder of docs/protocol.md: every frame type, every field's range checked. */
#include <string.h>

#include "nxtway_device.h"

#define CRC_BYTES 4u
#define SENSOR_PAYLOAD 21u
#define ACTUATOR_PAYLOAD 7u
#define HELLO_PAYLOAD 2u
#define HELLO_ACK_PAYLOAD 20u
#define FAULT_HEAD 2u
#define GYRO_ADC_MAX 1023u
#define PWM_LIMIT 100
#define MODE_MAX 3u

static void put16(uint8_t *p, uint16_t v) { p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); }
static void put32(uint8_t *p, uint32_t v) { put16(p, (uint16_t)v); put16(p + 2, (uint16_t)(v >> 16)); }
static uint16_t get16(const uint8_t *p) { return (uint16_t)(p[0] | (p[1] << 8)); }
static uint32_t get32(const uint8_t *p) { return (uint32_t)get16(p) | ((uint32_t)get16(p + 2) << 16); }

/* int32 from its two's complement bits without implementation-defined conversion. */
static int32_t as_int32(uint32_t u)
{
    return u <= 0x7FFFFFFFu ? (int32_t)u : -(int32_t)(~u) - 1;
}

static int8_t as_int8(uint8_t u)
{
    return u <= 0x7Fu ? (int8_t)u : (int8_t)(-(int)(uint8_t)~u - 1);
}

/* Strict UTF-8 as Python decodes it: no overlong forms, no surrogates, nothing above U+10FFFF, no cut sequence. */
static bool utf8_valid(const uint8_t *s, size_t len)
{
    size_t i = 0;
    while (i < len) {
        uint8_t c = s[i];
        size_t n, k;
        uint32_t cp, min;
        if (c < 0x80u) { i++; continue; }
        if (c >= 0xC2u && c <= 0xDFu) { n = 1; cp = c & 0x1Fu; min = 0x80u; }
        else if (c >= 0xE0u && c <= 0xEFu) { n = 2; cp = c & 0x0Fu; min = 0x800u; }
        else if (c >= 0xF0u && c <= 0xF4u) { n = 3; cp = c & 0x07u; min = 0x10000u; }
        else return false;
        if (n > len - i - 1)
            return false;
        for (k = 1; k <= n; k++) {
            if ((s[i + k] & 0xC0u) != 0x80u)
                return false;
            cp = (cp << 6) | (s[i + k] & 0x3Fu);
        }
        if (cp < min || cp > 0x10FFFFu || (cp >= 0xD800u && cp <= 0xDFFFu))
            return false;
        i += n + 1;
    }
    return true;
}

/* A device id: ASCII, NUL-padded, no NUL before a non-NUL byte. */
static bool device_id_valid(const char *id)
{
    size_t i;
    bool ended = false;
    for (i = 0; i < NXD_DEVICE_ID_BYTES; i++) {
        uint8_t c = (uint8_t)id[i];
        if (c >= 0x80u || (ended && c != 0))
            return false;
        ended = ended || c == 0;
    }
    return true;
}

static size_t encode_payload(const nxd_frame *f, uint8_t *p)
{
    switch (f->type) {
    case NXD_HELLO:
        p[0] = f->u.hello.version;
        p[1] = f->u.hello.mode;
        return HELLO_PAYLOAD;
    case NXD_ACTUATOR: {
        const nxd_actuator *a = &f->u.actuator;
        if (a->pwm_l < -PWM_LIMIT || a->pwm_l > PWM_LIMIT || a->pwm_r < -PWM_LIMIT || a->pwm_r > PWM_LIMIT || a->mode > MODE_MAX)
            return 0;
        put32(p, a->seq);
        p[4] = (uint8_t)a->pwm_l;
        p[5] = (uint8_t)a->pwm_r;
        p[6] = a->mode;
        return ACTUATOR_PAYLOAD;
    }
    case NXD_STOP:
        return 0;
    case NXD_HELLO_ACK:
        if (!device_id_valid(f->u.hello_ack.device_id))
            return 0;
        p[0] = f->u.hello_ack.version;
        p[1] = f->u.hello_ack.mode;
        put16(p + 2, f->u.hello_ack.capabilities);
        memcpy(p + 4, f->u.hello_ack.device_id, NXD_DEVICE_ID_BYTES);
        return HELLO_ACK_PAYLOAD;
    case NXD_SENSOR: {
        const nxd_sensor *s = &f->u.sensor;
        if (s->gyro_adc > GYRO_ADC_MAX)
            return 0;
        put32(p, s->seq);
        put32(p + 4, s->device_time_us);
        put16(p + 8, s->gyro_adc);
        put32(p + 10, (uint32_t)s->enc_l_deg);
        put32(p + 14, (uint32_t)s->enc_r_deg);
        put16(p + 18, s->battery_mv);
        p[20] = s->status;
        return SENSOR_PAYLOAD;
    }
    case NXD_FAULT:
        if (f->u.fault.detail_len > NXD_FAULT_DETAIL_MAX || !utf8_valid((const uint8_t *)f->u.fault.detail, f->u.fault.detail_len))
            return 0;
        put16(p, f->u.fault.code);
        memcpy(p + FAULT_HEAD, f->u.fault.detail, f->u.fault.detail_len);
        return FAULT_HEAD + f->u.fault.detail_len;
    default:
        return 0;
    }
}

size_t nxd_encode_body(const nxd_frame *frame, uint8_t *body)
{
    size_t n;
    uint32_t crc;
    body[0] = frame->type;
    n = encode_payload(frame, body + 1);
    if (n == 0 && frame->type != NXD_STOP)
        return 0;
    crc = nxd_crc32(0, body, 1 + n);
    put32(body + 1 + n, crc);
    return 1 + n + CRC_BYTES;
}

size_t nxd_encode(const nxd_frame *frame, uint8_t *out)
{
    uint8_t body[NXD_MAX_BODY];
    size_t n = nxd_encode_body(frame, body), m;
    if (n == 0)
        return 0;
    m = nxd_cobs_encode(body, n, out);
    out[m] = 0;
    return m + 1;
}

static nxd_result decode_payload(uint8_t type, const uint8_t *p, size_t n, nxd_frame *f)
{
    f->type = type;
    switch (type) {
    case NXD_HELLO:
        if (n != HELLO_PAYLOAD)
            return NXD_MALFORMED;
        f->u.hello.version = p[0];
        f->u.hello.mode = p[1];
        return NXD_OK;
    case NXD_ACTUATOR: {
        nxd_actuator *a = &f->u.actuator;
        if (n != ACTUATOR_PAYLOAD)
            return NXD_MALFORMED;
        a->seq = get32(p);
        a->pwm_l = as_int8(p[4]);
        a->pwm_r = as_int8(p[5]);
        a->mode = p[6];
        if (a->pwm_l < -PWM_LIMIT || a->pwm_l > PWM_LIMIT || a->pwm_r < -PWM_LIMIT || a->pwm_r > PWM_LIMIT || a->mode > MODE_MAX)
            return NXD_MALFORMED;
        return NXD_OK;
    }
    case NXD_STOP:
        return n == 0 ? NXD_OK : NXD_MALFORMED;
    case NXD_HELLO_ACK:
        if (n != HELLO_ACK_PAYLOAD)
            return NXD_MALFORMED;
        f->u.hello_ack.version = p[0];
        f->u.hello_ack.mode = p[1];
        f->u.hello_ack.capabilities = get16(p + 2);
        memcpy(f->u.hello_ack.device_id, p + 4, NXD_DEVICE_ID_BYTES);
        return device_id_valid(f->u.hello_ack.device_id) ? NXD_OK : NXD_MALFORMED;
    case NXD_SENSOR: {
        nxd_sensor *s = &f->u.sensor;
        if (n != SENSOR_PAYLOAD)
            return NXD_MALFORMED;
        s->seq = get32(p);
        s->device_time_us = get32(p + 4);
        s->gyro_adc = get16(p + 8);
        s->enc_l_deg = as_int32(get32(p + 10));
        s->enc_r_deg = as_int32(get32(p + 14));
        s->battery_mv = get16(p + 18);
        s->status = p[20];
        return s->gyro_adc > GYRO_ADC_MAX ? NXD_MALFORMED : NXD_OK;
    }
    case NXD_FAULT:
        if (n < FAULT_HEAD || n > FAULT_HEAD + NXD_FAULT_DETAIL_MAX || !utf8_valid(p + FAULT_HEAD, n - FAULT_HEAD))
            return NXD_MALFORMED;
        f->u.fault.code = get16(p);
        f->u.fault.detail_len = (uint8_t)(n - FAULT_HEAD);
        memcpy(f->u.fault.detail, p + FAULT_HEAD, n - FAULT_HEAD);
        return NXD_OK;
    default:
        return NXD_UNKNOWN_TYPE;
    }
}

nxd_result nxd_decode_body(const uint8_t *body, size_t len, nxd_frame *out)
{
    if (len < 1 + CRC_BYTES)
        return NXD_TRUNCATED;
    if (nxd_crc32(0, body, len - CRC_BYTES) != get32(body + len - CRC_BYTES))
        return NXD_CRC_ERROR;
    return decode_payload(body[0], body + 1, len - 1 - CRC_BYTES, out);
}

void nxd_rx_init(nxd_rx *rx)
{
    rx->len = 0;
    rx->discarding = false;
}

nxd_result nxd_rx_push(nxd_rx *rx, uint8_t byte, nxd_frame *out)
{
    uint8_t body[NXD_MAX_BODY];
    int n;
    if (byte != 0) {
        if (rx->discarding)
            return NXD_NONE;
        if (rx->len >= NXD_MAX_ENCODED) {
            rx->len = 0;
            rx->discarding = true;
            return NXD_OVERSIZED;
        }
        rx->buf[rx->len++] = byte;
        return NXD_NONE;
    }
    if (rx->discarding || rx->len == 0) {
        rx->discarding = false;
        return NXD_NONE;
    }
    n = nxd_cobs_decode(rx->buf, rx->len, body, sizeof body);
    rx->len = 0;
    if (n < 0)
        return NXD_MALFORMED;
    return nxd_decode_body(body, (size_t)n, out);
}
