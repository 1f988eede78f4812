/* The device's session rules of docs/protocol.md: handshake, lockstep, real time, STOP, time-outs. */
#include <string.h>

#include "nxtway_device.h"

/* a - b on the 32-bit circle, read as signed: wrap-around of clocks and sequence numbers is harmless. */
static int32_t ahead(uint32_t a, uint32_t b)
{
    uint32_t d = a - b;
    return d <= 0x7FFFFFFFu ? (int32_t)d : -(int32_t)(~d) - 1;
}

static bool send_wire(nxd_device *d, const uint8_t *wire, size_t len)
{
    if (len == 0 || !d->cb.write(d->cb.ctx, wire, len)) {
        d->stats.tx_dropped++;
        return false;
    }
    d->stats.frames_tx++;
    return true;
}

static bool send_frame(nxd_device *d, const nxd_frame *f)
{
    uint8_t wire[NXD_MAX_WIRE];
    return send_wire(d, wire, nxd_encode(f, wire));
}

/* The longest prefix of `text` of at most `max` bytes that does not cut a UTF-8 character. */
static size_t utf8_prefix(const char *text, size_t max)
{
    size_t n = 0;
    while (n < max && text[n] != '\0')
        n++;
    if (text[n] != '\0')
        while (n > 0 && ((uint8_t)text[n] & 0xC0u) == 0x80u)
            n--;
    return n;
}

bool nxd_device_send_fault(nxd_device *dev, uint16_t code, const char *detail)
{
    nxd_frame f;
    memset(&f, 0, sizeof f);
    f.type = NXD_FAULT;
    f.u.fault.code = code;
    f.u.fault.detail_len = (uint8_t)utf8_prefix(detail, NXD_FAULT_DETAIL_MAX);
    memcpy(f.u.fault.detail, detail, f.u.fault.detail_len);
    return send_frame(dev, &f);
}

void nxd_device_init(nxd_device *dev, const nxd_callbacks *cb, const char *device_id, uint16_t capabilities)
{
    size_t i;
    memset(dev, 0, sizeof *dev);
    dev->cb = *cb;
    for (i = 0; i < NXD_DEVICE_ID_BYTES && device_id[i] != '\0'; i++)
        dev->device_id[i] = (char)((uint8_t)device_id[i] & 0x7Fu);
    dev->capabilities = capabilities;
    nxd_rx_init(&dev->rx);
    dev->state = NXD_WAIT_HELLO;
}

static void motors(nxd_device *d, int8_t pwm_l, int8_t pwm_r)
{
    d->drive.pwm_l = pwm_l;
    d->drive.pwm_r = pwm_r;
    d->cb.actuate(d->cb.ctx, d->tick, pwm_l, pwm_r, d->drive.mode);
}

void nxd_device_end(nxd_device *dev, nxd_end_reason reason)
{
    if (dev->state != NXD_RUNNING)
        return;
    motors(dev, 0, 0);
    dev->state = NXD_WAIT_HELLO;
    dev->not_ready_sent = false;
    dev->last_end = reason;
    if (dev->cb.ended != NULL)
        dev->cb.ended(dev->cb.ctx, reason);
}

/* Sample the sensors at the current tick and send it as SENSOR `seq`, kept to be re-sent byte for byte. */
static void send_sample(nxd_device *d, uint32_t now_us)
{
    nxd_frame f;
    memset(&f, 0, sizeof f);
    f.type = NXD_SENSOR;
    d->cb.sample(d->cb.ctx, d->tick, &f.u.sensor);
    f.u.sensor.seq = d->seq;
    f.u.sensor.device_time_us = d->mode == NXD_MODE_LOCKSTEP ? d->tick * NXD_PERIOD_US : now_us;
    if (d->motors_disabled)
        f.u.sensor.status |= NXD_STATUS_MOTORS_DISABLED;
    if (f.u.sensor.gyro_adc > 1023u)
        f.u.sensor.gyro_adc = 1023u;
    d->sample_len = (uint8_t)nxd_encode(&f, d->sample_wire);
    d->answered = false;
    d->last_send_us = now_us;
    send_wire(d, d->sample_wire, d->sample_len);
}

static void host_silent(nxd_device *d, const char *detail)
{
    d->motors_disabled = true;
    d->stats.host_silent_events++;
    motors(d, 0, 0);
    nxd_device_send_fault(d, NXD_FAULT_HOST_SILENT, detail);
}

static void open_session(nxd_device *d, uint8_t version, uint8_t mode, uint32_t now_us)
{
    nxd_frame ack;
    memset(&ack, 0, sizeof ack);
    ack.type = NXD_HELLO_ACK;
    ack.u.hello_ack.version = version;
    ack.u.hello_ack.mode = mode;
    ack.u.hello_ack.capabilities = d->capabilities;
    memcpy(ack.u.hello_ack.device_id, d->device_id, NXD_DEVICE_ID_BYTES);
    d->ack_len = (uint8_t)nxd_encode(&ack, d->ack_wire);
    d->state = NXD_RUNNING;
    d->last_end = NXD_END_NONE;
    d->mode = mode;
    d->version = version;
    d->acted = d->answered = d->motors_disabled = d->have_answer = false;
    d->seq = d->tick = d->missing = 0;
    d->last_answer_us = d->last_heard_us = now_us;
    d->next_tick_us = now_us + NXD_PERIOD_US;
    d->stats.sessions++;
    send_wire(d, d->ack_wire, d->ack_len);
    memset(&d->drive, 0, sizeof d->drive);
    motors(d, 0, 0);
    send_sample(d, now_us);
}

static void on_hello(nxd_device *d, uint8_t version, uint8_t mode, uint32_t now_us)
{
    uint16_t needed;
    if (d->state == NXD_RUNNING) {
        d->last_heard_us = now_us;
        if (!d->acted && mode == d->mode && version == d->version) {
            send_wire(d, d->ack_wire, d->ack_len); /* our answer may have been lost */
            return;
        }
        nxd_device_end(d, NXD_END_NEW_SESSION);
    }
    if (version < NXD_PROTOCOL_VERSION_MIN || version > NXD_PROTOCOL_VERSION) {
        nxd_device_send_fault(d, NXD_FAULT_UNSUPPORTED_VERSION, "host speaks a version this device does not (it speaks 1 and 2)");
        return;
    }
    needed = mode == NXD_MODE_REALTIME ? NXD_CAP_REALTIME : mode == NXD_MODE_LOCKSTEP ? NXD_CAP_LOCKSTEP : 0;
    if ((d->capabilities & needed) == 0) {
        nxd_device_send_fault(d, NXD_FAULT_UNSUPPORTED_MODE, mode == NXD_MODE_REALTIME ? "timing mode realtime not supported"
                              : mode == NXD_MODE_LOCKSTEP ? "timing mode lockstep not supported" : "timing mode not supported");
        return;
    }
    open_session(d, version, mode, now_us);
}

static void on_actuator(nxd_device *d, const nxd_actuator *a, uint32_t now_us)
{
    int32_t diff;
    if (d->state != NXD_RUNNING) {
        d->stats.unexpected++;
        if (!d->not_ready_sent) {
            d->not_ready_sent = true;
            nxd_device_send_fault(d, NXD_FAULT_NOT_READY, "ACTUATOR outside a session");
        }
        return;
    }
    d->last_heard_us = now_us;
    diff = ahead(a->seq, d->seq);
    if (diff != 0 || d->answered) {
        if (diff == 0)
            d->stats.duplicate++;
        else if (diff < 0)
            d->stats.late++;
        else
            d->stats.out_of_order++;
        return;
    }
    d->answered = d->acted = true;
    d->last_answer_us = now_us;
    if (d->mode == NXD_MODE_REALTIME) { /* it drives the motors from the next tick on */
        d->answer = *a;
        d->have_answer = true;
        return;
    }
    d->motors_disabled = false;
    d->drive.mode = a->mode;
    motors(d, a->pwm_l, a->pwm_r);
    d->tick++;
    d->seq++;
    send_sample(d, now_us);
}

static void on_frame(nxd_device *d, const nxd_frame *f, uint32_t now_us)
{
    switch (f->type) {
    case NXD_HELLO:
        on_hello(d, f->u.hello.version, f->u.hello.mode, now_us);
        break;
    case NXD_ACTUATOR:
        on_actuator(d, &f->u.actuator, now_us);
        break;
    case NXD_STOP:
        if (d->state == NXD_RUNNING)
            nxd_device_end(d, NXD_END_STOP);
        else
            d->stats.unexpected++;
        break;
    default: /* a device -> host frame */
        d->stats.unexpected++;
        break;
    }
}

void nxd_device_feed(nxd_device *dev, const uint8_t *bytes, size_t len, uint32_t now_us)
{
    size_t i;
    nxd_frame f;
    dev->stats.bytes_rx += (uint32_t)len;
    for (i = 0; i < len; i++) {
        switch (nxd_rx_push(&dev->rx, bytes[i], &f)) {
        case NXD_OK:
            dev->stats.frames_rx++;
            on_frame(dev, &f, now_us);
            break;
        case NXD_NONE:
            break;
        case NXD_TRUNCATED:
            dev->stats.truncated++;
            break;
        case NXD_CRC_ERROR:
            dev->stats.crc_errors++;
            break;
        case NXD_MALFORMED:
            dev->stats.malformed++;
            break;
        case NXD_OVERSIZED:
            dev->stats.oversized++;
            break;
        case NXD_UNKNOWN_TYPE:
            dev->stats.unknown_type++;
            break;
        }
    }
}

static uint32_t until(uint32_t deadline_us, uint32_t now_us)
{
    int32_t d = ahead(deadline_us, now_us);
    return d > 0 ? (uint32_t)d : 0;
}

static uint32_t poll_lockstep(nxd_device *d, uint32_t now_us)
{
    if (ahead(now_us, d->last_answer_us) > (int32_t)NXD_LOCKSTEP_HOST_SILENT_US && !d->motors_disabled)
        host_silent(d, "no answer for 500 ms: motors off");
    if (ahead(now_us, d->last_send_us) >= (int32_t)NXD_LOCKSTEP_RESEND_US) {
        d->last_send_us = now_us;
        d->stats.resends++;
        send_wire(d, d->sample_wire, d->sample_len); /* the same frame again, byte for byte */
    }
    return until(d->last_send_us + NXD_LOCKSTEP_RESEND_US, now_us);
}

/* Tick k+1 is due: the answer to sample k drives the motors from now on, or the PWM is held, at most two ticks. */
static uint32_t poll_realtime(nxd_device *d, uint32_t now_us)
{
    if (ahead(now_us, d->next_tick_us) < 0)
        return until(d->next_tick_us, now_us);
    d->tick++;
    if (d->have_answer) {
        d->have_answer = false;
        d->missing = 0;
        d->motors_disabled = false;
        d->drive.mode = d->answer.mode;
        motors(d, d->answer.pwm_l, d->answer.pwm_r);
    } else {
        d->missing++;
        d->stats.deadline_misses++;
        if (d->missing >= NXD_HOST_SILENT_TICKS && !d->motors_disabled)
            host_silent(d, "no answer for 3 ticks: motors off");
    }
    while (ahead(now_us, d->next_tick_us + NXD_PERIOD_US) >= 0) { /* the device itself slept through periods */
        d->next_tick_us += NXD_PERIOD_US;
        d->tick++;
        d->stats.stalled_periods++;
    }
    d->next_tick_us += NXD_PERIOD_US;
    d->seq++;
    send_sample(d, now_us);
    return until(d->next_tick_us, now_us);
}

uint32_t nxd_device_poll(nxd_device *dev, uint32_t now_us)
{
    if (dev->state != NXD_RUNNING)
        return NXD_SESSION_TIMEOUT_US;
    if (ahead(now_us, dev->last_heard_us) > (int32_t)NXD_SESSION_TIMEOUT_US) {
        nxd_device_end(dev, NXD_END_HOST_SILENT);
        return NXD_SESSION_TIMEOUT_US;
    }
    return dev->mode == NXD_MODE_LOCKSTEP ? poll_lockstep(dev, now_us) : poll_realtime(dev, now_us);
}
