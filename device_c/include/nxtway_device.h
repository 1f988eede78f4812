/*
 * nxtway_device.h - the device side of the nxtway HIL serial protocol (docs/protocol.md), versions 1 and 2.
 *
 * C99, no heap, no OS calls: every byte in and out and every clock reading
 * goes through the caller. All state lives in structs the caller owns.
 *
 * Layers, each usable alone:
 *   nxd_crc32, nxd_cobs_encode/decode   CRC-32/ISO-HDLC and COBS
 *   nxd_encode / nxd_decode_body        the frame codec (every frame type, every field range checked)
 *   nxd_rx_push                         a byte-at-a-time stream decoder (bounded to 97 bytes)
 *   nxd_device_*                        the device's session rules: handshake, lockstep, real time, STOP,
 *                                       time-outs; it calls back to sample the sensors and drive the motors
 *
 * The session in ten lines:
 *   nxd_device dev; nxd_callbacks cb = {ctx, my_write, my_actuate, my_sample, my_ended};
 *   nxd_device_init(&dev, &cb, "my-nxt", NXD_CAP_REALTIME | NXD_CAP_LOCKSTEP | NXD_CAP_FAULT_REPORTS | NXD_CAP_LOCKSTEP_RESEND);
 *   for (;;) {
 *       n = read_some(buf);                      // whatever arrived, without blocking
 *       nxd_device_feed(&dev, buf, n, now_us());  // frames decoded and acted upon
 *       wait_us = nxd_device_poll(&dev, now_us()); // timers: real-time ticks, lockstep re-send, time-outs
 *       sleep_or_wait_for_input(wait_us);         // real time: sleep to an absolute deadline
 *   }
 * my_write must never block: return false when the link cannot take the whole frame now (it is dropped, counted).
 * my_actuate(tick, pwm_l, pwm_r, mode) drives the motors from device tick `tick` on; my_sample(tick, &s) reads the sensors.
 */
#ifndef NXTWAY_DEVICE_H
#define NXTWAY_DEVICE_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define NXD_PROTOCOL_VERSION 2u              /* the newest version spoken; the serial frames of 1 and 2 are the same */
#define NXD_PROTOCOL_VERSION_MIN 1u          /* a HELLO of any version in MIN..NXD_PROTOCOL_VERSION is answered in its version */
#define NXD_PERIOD_US 4000u                 /* one tick */
#define NXD_MAX_PAYLOAD 91u
#define NXD_MAX_BODY 96u                    /* type + payload + CRC */
#define NXD_MAX_ENCODED 97u                 /* COBS of the longest body, without the delimiter */
#define NXD_MAX_WIRE 98u                    /* what nxd_encode writes at most: COBS and the 0x00 delimiter */
#define NXD_DEVICE_ID_BYTES 16u
#define NXD_FAULT_DETAIL_MAX 64u
#define NXD_LOCKSTEP_RESEND_US 20000u       /* re-send the unanswered sample after this */
#define NXD_LOCKSTEP_HOST_SILENT_US 500000u /* lockstep: motors off after this without an answer */
#define NXD_HOST_SILENT_TICKS 3u            /* real time: motors off at the 3rd tick in a row without an answer */
#define NXD_SESSION_TIMEOUT_US 5000000u     /* no valid frame from the host this long: the session ends */

enum nxd_frame_type {
    NXD_HELLO = 0x01, NXD_ACTUATOR = 0x02, NXD_STOP = 0x03,
    NXD_HELLO_ACK = 0x81, NXD_SENSOR = 0x82, NXD_FAULT = 0x83
};

enum nxd_timing_mode { NXD_MODE_REALTIME = 0, NXD_MODE_LOCKSTEP = 1 };

enum nxd_capability {
    NXD_CAP_REALTIME = 1u << 0, NXD_CAP_LOCKSTEP = 1u << 1, NXD_CAP_FAULT_REPORTS = 1u << 2, NXD_CAP_LOCKSTEP_RESEND = 1u << 3
};

enum nxd_status_flag {
    NXD_STATUS_GYRO_FAULT = 0x01, NXD_STATUS_ENCODER_FAULT = 0x02, NXD_STATUS_BATTERY_LOW = 0x04,
    NXD_STATUS_MOTORS_DISABLED = 0x08
};

enum nxd_fault_code {
    NXD_FAULT_HOST_SILENT = 1, NXD_FAULT_UNSUPPORTED_VERSION = 2, NXD_FAULT_UNSUPPORTED_MODE = 3,
    NXD_FAULT_SENSOR_HARDWARE = 4, NXD_FAULT_MOTOR_HARDWARE = 5, NXD_FAULT_NOT_READY = 6
};

/* ---- CRC-32 and COBS ------------------------------------------------------------------------ */

/* CRC-32/ISO-HDLC (zlib): start with crc = 0, feed chunks, the result is the CRC of all of them. */
uint32_t nxd_crc32(uint32_t crc, const uint8_t *data, size_t len);

/* COBS-encode `len` bytes into `out` (room for len + len / 254 + 1 bytes); returns the encoded length. */
size_t nxd_cobs_encode(const uint8_t *in, size_t len, uint8_t *out);

/* COBS-decode `len` bytes (no 0x00 among them) into `out` (room for `cap`); the decoded length, or -1 if invalid. */
int nxd_cobs_decode(const uint8_t *in, size_t len, uint8_t *out, size_t cap);

/* ---- frames ----------------------------------------------------------------------------------- */

typedef struct {
    uint32_t seq;
    uint32_t device_time_us;
    uint16_t gyro_adc;        /* 0..1023 */
    int32_t enc_l_deg;
    int32_t enc_r_deg;
    uint16_t battery_mv;
    uint8_t status;           /* enum nxd_status_flag bits */
} nxd_sensor;

typedef struct {
    uint32_t seq;             /* the SENSOR frame answered */
    int8_t pwm_l;             /* -100..100 % */
    int8_t pwm_r;
    uint8_t mode;             /* firmware mode: 0 CALIBRATING, 1 BALANCING, 2 FALLEN, 3 STOPPED */
} nxd_actuator;

typedef struct {
    uint8_t type;             /* enum nxd_frame_type: says which member of u is valid */
    union {
        struct { uint8_t version, mode; } hello;
        struct { uint8_t version, mode; uint16_t capabilities; char device_id[NXD_DEVICE_ID_BYTES]; } hello_ack;
        nxd_sensor sensor;
        nxd_actuator actuator;
        struct { uint16_t code; uint8_t detail_len; char detail[NXD_FAULT_DETAIL_MAX]; } fault;
    } u;
} nxd_frame;

/* Why a frame was dropped (or NXD_OK / NXD_NONE); the names are the counters of docs/protocol.md. */
typedef enum {
    NXD_OK = 0, NXD_NONE, NXD_TRUNCATED, NXD_CRC_ERROR, NXD_MALFORMED, NXD_OVERSIZED, NXD_UNKNOWN_TYPE
} nxd_result;

/* Body (type, payload, CRC) of a frame into `body` (NXD_MAX_BODY bytes); its length, 0 if a field is out of range. */
size_t nxd_encode_body(const nxd_frame *frame, uint8_t *body);

/* The frame as it goes on the wire (COBS and 0x00) into `out` (NXD_MAX_WIRE bytes); its length, 0 if invalid. */
size_t nxd_encode(const nxd_frame *frame, uint8_t *out);

/* Check and parse one decoded body, in the document's order: length, CRC, type, payload length, ranges. */
nxd_result nxd_decode_body(const uint8_t *body, size_t len, nxd_frame *out);

/* ---- stream decoder --------------------------------------------------------------------------- */

typedef struct {
    uint8_t buf[NXD_MAX_ENCODED];
    uint8_t len;
    bool discarding;
} nxd_rx;

void nxd_rx_init(nxd_rx *rx);

/* One received byte: NXD_OK when it completed a valid frame (in *out), NXD_NONE when nothing happened, else why a frame was dropped. */
nxd_result nxd_rx_push(nxd_rx *rx, uint8_t byte, nxd_frame *out);

/* ---- the device session ----------------------------------------------------------------------- */

typedef enum { NXD_WAIT_HELLO = 0, NXD_RUNNING } nxd_state;

typedef enum {
    NXD_END_NONE = 0, NXD_END_STOP, NXD_END_HOST_SILENT, NXD_END_NEW_SESSION
} nxd_end_reason;

typedef struct {
    void *ctx;
    /* Queue a whole frame for sending without blocking; false if the link cannot take it now (dropped, counted). */
    bool (*write)(void *ctx, const uint8_t *bytes, size_t len);
    /* Drive the motors with these duties from device tick `tick` on (0, 0 when the motors go off). */
    void (*actuate)(void *ctx, uint32_t tick, int8_t pwm_l, int8_t pwm_r, uint8_t mode);
    /* Sample the sensors at device tick `tick`: fill gyro_adc, enc_*, battery_mv, status (seq and time are the library's). */
    void (*sample)(void *ctx, uint32_t tick, nxd_sensor *out);
    /* Optional (NULL): the session ended, the motors are off. */
    void (*ended)(void *ctx, nxd_end_reason reason);
} nxd_callbacks;

/* What the device counted; rx counters as in docs/protocol.md, "Error handling". */
typedef struct {
    uint32_t frames_rx, bytes_rx, crc_errors, malformed, truncated, oversized, unknown_type;
    uint32_t unexpected, duplicate, late, out_of_order;
    uint32_t frames_tx, tx_dropped, resends, deadline_misses, stalled_periods, host_silent_events, sessions;
} nxd_stats;

typedef struct {
    nxd_callbacks cb;
    char device_id[NXD_DEVICE_ID_BYTES];
    uint16_t capabilities;
    nxd_rx rx;
    nxd_state state;
    nxd_end_reason last_end;
    uint8_t mode;                 /* the session's enum nxd_timing_mode */
    uint8_t version;              /* the session's protocol version (the HELLO's) */
    bool not_ready_sent, acted, answered, motors_disabled, have_answer;
    uint32_t seq, tick, missing;  /* latest sample sent, device tick, real time: ticks in a row without an answer */
    uint32_t next_tick_us, last_send_us, last_answer_us, last_heard_us;
    nxd_actuator answer;          /* real time: the answer waiting for the next tick */
    nxd_actuator drive;           /* what drives the motors now */
    uint8_t ack_wire[NXD_MAX_WIRE], sample_wire[NXD_MAX_WIRE];
    uint8_t ack_len, sample_len;
    nxd_stats stats;
} nxd_device;

/* Set up a device waiting for HELLO; capabilities are enum nxd_capability bits; device_id ASCII, cut to 16 bytes. */
void nxd_device_init(nxd_device *dev, const nxd_callbacks *cb, const char *device_id, uint16_t capabilities);

/* Bytes received from the host, at now_us on the device's free-running microsecond clock (it may wrap). */
void nxd_device_feed(nxd_device *dev, const uint8_t *bytes, size_t len, uint32_t now_us);

/* Run the timers at now_us; returns the microseconds until it wants to be called again. */
uint32_t nxd_device_poll(nxd_device *dev, uint32_t now_us);

/* Send a FAULT frame (detail cut to 64 bytes); false if the link could not take it. */
bool nxd_device_send_fault(nxd_device *dev, uint16_t code, const char *detail);

/* End the session from the device's side (the motors off, as on STOP), e.g. on Ctrl-C. */
void nxd_device_end(nxd_device *dev, nxd_end_reason reason);

#ifdef __cplusplus
}
#endif
#endif
