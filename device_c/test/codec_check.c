/*
 * codec_check: the device library's codec driven line by line from stdin, so tests can hold it against the
 * Python implementation (hil/serial_protocol.py). One command per line, one answer line per command:
 *   crc HEX | cobs HEX | uncobs HEX          -> HEX (uncobs: "error" if invalid)
 *   stream HEX                               -> the frames and drops the stream decoder gave, "; "-separated
 *   encode hello V M | actuator SEQ L R MODE | stop | hello_ack V M CAPS IDHEX | sensor SEQ T GYRO L R MV ST
 *        | fault CODE DETAILHEX              -> the wire bytes as HEX, or "invalid"
 * `codec_check --selftest` checks the CRC check value and the worked examples of docs/protocol.md instead.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "nxtway_device.h"

#define LINE_BYTES 8192

static int hex_digit(char c)
{
    if (c >= '0' && c <= '9')
        return c - '0';
    if (c >= 'a' && c <= 'f')
        return c - 'a' + 10;
    if (c >= 'A' && c <= 'F')
        return c - 'A' + 10;
    return -1;
}

/* Hex digits into bytes (spaces between them ignored), up to the first other character. */
static size_t from_hex(const char *s, uint8_t *out, size_t cap)
{
    size_t n = 0;
    int hi = -1;
    for (; *s != '\0' && n < cap; s++) {
        int v = hex_digit(*s);
        if (*s == ' ')
            continue;
        if (v < 0)
            break;
        if (hi < 0) {
            hi = v;
        } else {
            out[n++] = (uint8_t)(hi << 4 | v);
            hi = -1;
        }
    }
    return n;
}

static void put_hex(const uint8_t *b, size_t n)
{
    size_t i;
    for (i = 0; i < n; i++)
        printf("%02x", b[i]);
}

static const char *drop_name(nxd_result r)
{
    switch (r) {
    case NXD_TRUNCATED: return "truncated";
    case NXD_CRC_ERROR: return "crc_errors";
    case NXD_MALFORMED: return "malformed";
    case NXD_OVERSIZED: return "oversized";
    case NXD_UNKNOWN_TYPE: return "unknown_type";
    default: return "?";
    }
}

static void print_frame(const nxd_frame *f)
{
    switch (f->type) {
    case NXD_HELLO:
        printf("hello %u %u", f->u.hello.version, f->u.hello.mode);
        break;
    case NXD_ACTUATOR:
        printf("actuator %lu %d %d %u", (unsigned long)f->u.actuator.seq, f->u.actuator.pwm_l, f->u.actuator.pwm_r,
               f->u.actuator.mode);
        break;
    case NXD_STOP:
        printf("stop");
        break;
    case NXD_HELLO_ACK:
        printf("hello_ack %u %u %u ", f->u.hello_ack.version, f->u.hello_ack.mode, f->u.hello_ack.capabilities);
        put_hex((const uint8_t *)f->u.hello_ack.device_id, NXD_DEVICE_ID_BYTES);
        break;
    case NXD_SENSOR:
        printf("sensor %lu %lu %u %ld %ld %u %u", (unsigned long)f->u.sensor.seq, (unsigned long)f->u.sensor.device_time_us,
               f->u.sensor.gyro_adc, (long)f->u.sensor.enc_l_deg, (long)f->u.sensor.enc_r_deg, f->u.sensor.battery_mv,
               f->u.sensor.status);
        break;
    case NXD_FAULT:
        printf("fault %u ", f->u.fault.code);
        put_hex((const uint8_t *)f->u.fault.detail, f->u.fault.detail_len);
        break;
    default:
        printf("?");
    }
}

static bool parse_frame(const char *args, nxd_frame *f)
{
    char kind[16], hex[512];
    unsigned a, b, c;
    long l, r, seq, t, mv, st, gyro, mode;
    memset(f, 0, sizeof *f);
    if (sscanf(args, "%15s", kind) != 1)
        return false;
    args += strlen(kind);
    if (strcmp(kind, "hello") == 0 && sscanf(args, "%u %u", &a, &b) == 2) {
        f->type = NXD_HELLO;
        f->u.hello.version = (uint8_t)a;
        f->u.hello.mode = (uint8_t)b;
    } else if (strcmp(kind, "actuator") == 0 && sscanf(args, "%ld %ld %ld %ld", &seq, &l, &r, &mode) == 4) {
        f->type = NXD_ACTUATOR;
        f->u.actuator.seq = (uint32_t)seq;
        f->u.actuator.pwm_l = (int8_t)l;
        f->u.actuator.pwm_r = (int8_t)r;
        f->u.actuator.mode = (uint8_t)mode;
    } else if (strcmp(kind, "stop") == 0) {
        f->type = NXD_STOP;
    } else if (strcmp(kind, "hello_ack") == 0 && sscanf(args, "%u %u %u %511s", &a, &b, &c, hex) == 4) {
        f->type = NXD_HELLO_ACK;
        f->u.hello_ack.version = (uint8_t)a;
        f->u.hello_ack.mode = (uint8_t)b;
        f->u.hello_ack.capabilities = (uint16_t)c;
        from_hex(hex, (uint8_t *)f->u.hello_ack.device_id, NXD_DEVICE_ID_BYTES);
    } else if (strcmp(kind, "sensor") == 0
               && sscanf(args, "%ld %ld %ld %ld %ld %ld %ld", &seq, &t, &gyro, &l, &r, &mv, &st) == 7) {
        f->type = NXD_SENSOR;
        f->u.sensor.seq = (uint32_t)seq;
        f->u.sensor.device_time_us = (uint32_t)t;
        f->u.sensor.gyro_adc = (uint16_t)gyro;
        f->u.sensor.enc_l_deg = (int32_t)l;
        f->u.sensor.enc_r_deg = (int32_t)r;
        f->u.sensor.battery_mv = (uint16_t)mv;
        f->u.sensor.status = (uint8_t)st;
    } else if (strcmp(kind, "fault") == 0 && sscanf(args, "%u", &a) == 1) {
        const char *p = strchr(args + 1, ' ');
        f->type = NXD_FAULT;
        f->u.fault.code = (uint16_t)a;
        f->u.fault.detail_len = p == NULL ? 0 : (uint8_t)from_hex(p, (uint8_t *)f->u.fault.detail, NXD_FAULT_DETAIL_MAX);
    } else {
        return false;
    }
    return true;
}

static void command(char *line)
{
    static uint8_t in[LINE_BYTES], out[LINE_BYTES];
    char *arg = strchr(line, ' ');
    size_t n;
    arg = arg == NULL ? line + strlen(line) : arg + 1;
    if (strncmp(line, "crc ", 4) == 0) {
        n = from_hex(arg, in, sizeof in);
        printf("%08lx", (unsigned long)nxd_crc32(0, in, n));
    } else if (strncmp(line, "cobs ", 5) == 0 || strcmp(line, "cobs") == 0) {
        n = from_hex(arg, in, sizeof in);
        put_hex(out, nxd_cobs_encode(in, n, out));
    } else if (strncmp(line, "uncobs ", 7) == 0) {
        int m;
        n = from_hex(arg, in, sizeof in);
        m = nxd_cobs_decode(in, n, out, sizeof out);
        if (m < 0)
            printf("error");
        else
            put_hex(out, (size_t)m);
    } else if (strncmp(line, "stream ", 7) == 0) {
        nxd_rx rx;
        nxd_frame f;
        size_t i;
        const char *sep = "";
        nxd_rx_init(&rx);
        n = from_hex(arg, in, sizeof in);
        for (i = 0; i < n; i++) {
            nxd_result r = nxd_rx_push(&rx, in[i], &f);
            if (r == NXD_NONE)
                continue;
            printf("%s", sep);
            sep = "; ";
            if (r == NXD_OK)
                print_frame(&f);
            else
                printf("drop %s", drop_name(r));
        }
    } else if (strncmp(line, "encode ", 7) == 0) {
        nxd_frame f;
        uint8_t wire[NXD_MAX_WIRE];
        if (!parse_frame(arg, &f) || (n = nxd_encode(&f, wire)) == 0)
            printf("invalid");
        else
            put_hex(wire, n);
    } else {
        printf("unknown command");
    }
    printf("\n");
}

static int expect_wire(const char *frame, const char *wire_hex)
{
    nxd_frame f;
    uint8_t wire[NXD_MAX_WIRE], want[NXD_MAX_WIRE];
    size_t n, m = from_hex(wire_hex, want, sizeof want);
    if (!parse_frame(frame, &f) || (n = nxd_encode(&f, wire)) != m || memcmp(wire, want, m) != 0) {
        fprintf(stderr, "selftest: %s does not encode to %s\n", frame, wire_hex);
        return 1;
    }
    return 0;
}

/* The CRC check value and the version-independent worked examples of docs/protocol.md. */
static int selftest(void)
{
    int bad = 0;
    if (nxd_crc32(0, (const uint8_t *)"123456789", 9) != 0xCBF43926u) {
        fprintf(stderr, "selftest: CRC-32 check value\n");
        bad++;
    }
    bad += expect_wire("sensor 0 0 601 0 0 8200 0", "028201010101010101035902010101010101010308200" "5b3ef273000");
    bad += expect_wire("sensor 7 28000 612 -15 12 8123 0", "03820701010360 6d0108640 2f1ffffff0c010103bb1f057e1913c400");
    bad += expect_wire("actuator 7 -100 55 1", "030207010108 9c3701ac37a9f100");
    bad += expect_wire("stop", "060337be0b4b00");
    bad += expect_wire("fault 1 686f73742073696c656e74", "038301106 86f73742073696c656e7432c3239d00");
    bad += expect_wire("actuator 7 -101 0 1", "");
    bad += expect_wire("sensor 0 0 1024 0 0 0 0", "");
    printf(bad == 0 ? "selftest: ok\n" : "selftest: %d failures\n", bad);
    return bad == 0 ? 0 : 1;
}

int main(int argc, char **argv)
{
    static char line[LINE_BYTES * 2 + 64];
    if (argc > 1 && strcmp(argv[1], "--selftest") == 0)
        return selftest();
    while (fgets(line, sizeof line, stdin) != NULL) {
        line[strcspn(line, "\r\n")] = '\0';
        command(line);
        fflush(stdout);
    }
    return 0;
}
