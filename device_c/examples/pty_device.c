/*
 * pty_device: an nxtway device on Linux, built on the device library: it creates a pseudo-terminal, prints
 * "pty_device: serial port /dev/pts/N" (as `nxtway device --serial pty` does), and serves one session of
 * `nxtway hil --serial /dev/pts/N` in lockstep or real time with a simulated NXTway-GS (plant.c).
 * At the end it prints one JSON line of what it counted; exit 0 when the host ended the session with STOP.
 *
 * usage: pty_device [--seed N] [--id TEXT]
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "nxtway_device.h"
#include "plant.h"

#define TX_BUFFER_BYTES 4096
#define BALANCING 1u

typedef struct {
    int fd;
    uint8_t tx[TX_BUFFER_BYTES];
    size_t tx_len;
    plant body;
    uint32_t tick;          /* the plant's tick */
    int pwm_l, pwm_r;
    uint64_t t0_ns;
} device_io;

static volatile sig_atomic_t interrupted;

static void on_signal(int sig)
{
    (void)sig;
    interrupted = 1;
}

static uint64_t mono_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000ull + (uint64_t)ts.tv_nsec;
}

static uint32_t us_of(const device_io *io, uint64_t ns)
{
    return (uint32_t)((ns - io->t0_ns) / 1000u);
}

static uint32_t now_us(const device_io *io)
{
    return us_of(io, mono_ns());
}

static void flush_tx(device_io *io)
{
    while (io->tx_len > 0) {
        ssize_t n = write(io->fd, io->tx, io->tx_len);
        if (n <= 0)
            return; /* EAGAIN: the rest goes when the pty can take it */
        memmove(io->tx, io->tx + n, io->tx_len - (size_t)n);
        io->tx_len -= (size_t)n;
    }
}

static bool io_write(void *ctx, const uint8_t *bytes, size_t len)
{
    device_io *io = ctx;
    flush_tx(io);
    if (len > sizeof io->tx - io->tx_len)
        return false;
    memcpy(io->tx + io->tx_len, bytes, len);
    io->tx_len += len;
    flush_tx(io);
    return true;
}

/* Step the plant up to device tick `tick` under the PWM driving it now. */
static void advance_to(device_io *io, uint32_t tick)
{
    while ((int32_t)(tick - io->tick) > 0) {
        plant_step(&io->body, io->pwm_l, io->pwm_r);
        io->tick++;
    }
}

static void io_actuate(void *ctx, uint32_t tick, int8_t pwm_l, int8_t pwm_r, uint8_t mode)
{
    device_io *io = ctx;
    advance_to(io, tick);
    if (io->body.held && mode == BALANCING)
        plant_release(&io->body);
    io->pwm_l = pwm_l;
    io->pwm_r = pwm_r;
}

static void io_sample(void *ctx, uint32_t tick, nxd_sensor *out)
{
    device_io *io = ctx;
    advance_to(io, tick);
    plant_read(&io->body, out);
}

static int open_pty(char *path, size_t cap, int *slave)
{
    struct termios t;
    int master = posix_openpt(O_RDWR | O_NOCTTY);
    if (master < 0 || grantpt(master) != 0 || unlockpt(master) != 0 || ptsname_r(master, path, cap) != 0)
        return -1;
    *slave = open(path, O_RDWR | O_NOCTTY); /* held until the session opens: until the host opened it, the master reads EIO */
    if (*slave < 0 || tcgetattr(*slave, &t) != 0)
        return -1;
    cfmakeraw(&t);
    if (tcsetattr(*slave, TCSANOW, &t) != 0)
        return -1;
    fcntl(master, F_SETFL, fcntl(master, F_GETFL) | O_NONBLOCK);
    return master;
}

static const char *end_text(nxd_end_reason r)
{
    switch (r) {
    case NXD_END_STOP: return "stopped: the host sent STOP";
    case NXD_END_HOST_SILENT: return "host silent for 5 s";
    case NXD_END_NEW_SESSION: return "stopped: the host opened a new session";
    case NXD_END_NONE: break;
    }
    return "interrupted";
}

static void print_result(const nxd_device *d, const device_io *io)
{
    const nxd_stats *s = &d->stats;
    printf("{\"mode\": \"%s\", \"ticks\": %lu, \"ended\": \"%s\", \"fell\": %s, \"max_abs_psi_deg\": %.3f, \"stats\": {"
           "\"frames_rx\": %lu, \"bytes_rx\": %lu, \"crc_errors\": %lu, \"malformed\": %lu, \"truncated\": %lu, "
           "\"oversized\": %lu, \"unknown_type\": %lu, \"unexpected\": %lu, \"duplicate\": %lu, \"late\": %lu, "
           "\"out_of_order\": %lu, \"frames_tx\": %lu, \"tx_dropped\": %lu, \"resends\": %lu, \"deadline_misses\": %lu, "
           "\"stalled_periods\": %lu, \"host_silent_events\": %lu, \"sessions\": %lu}}\n",
           d->mode == NXD_MODE_LOCKSTEP ? "lockstep" : "realtime", (unsigned long)io->tick, end_text(d->last_end),
           io->body.fallen ? "true" : "false", io->body.max_abs_psi_rad * 180.0 / 3.14159265358979323846,
           (unsigned long)s->frames_rx, (unsigned long)s->bytes_rx, (unsigned long)s->crc_errors, (unsigned long)s->malformed,
           (unsigned long)s->truncated, (unsigned long)s->oversized, (unsigned long)s->unknown_type,
           (unsigned long)s->unexpected, (unsigned long)s->duplicate, (unsigned long)s->late, (unsigned long)s->out_of_order,
           (unsigned long)s->frames_tx, (unsigned long)s->tx_dropped, (unsigned long)s->resends,
           (unsigned long)s->deadline_misses, (unsigned long)s->stalled_periods, (unsigned long)s->host_silent_events,
           (unsigned long)s->sessions);
    fflush(stdout);
}

/* Read what the host sent; false once the host closed its end. */
static bool receive(nxd_device *d, device_io *io)
{
    uint8_t buf[512];
    for (;;) {
        ssize_t n = read(io->fd, buf, sizeof buf);
        if (n > 0) {
            nxd_device_feed(d, buf, (size_t)n, now_us(io));
            continue;
        }
        return n < 0 && (errno == EAGAIN || errno == EINTR);
    }
}

/* Wait for input or output room until the absolute deadline; then sleep to it exactly if it has not passed. */
static void wait_until(device_io *io, uint64_t deadline_ns)
{
    struct pollfd pfd;
    struct timespec rel, abs_ts;
    uint64_t now = mono_ns();
    if (now < deadline_ns) {
        pfd.fd = io->fd;
        pfd.events = (short)(POLLIN | (io->tx_len > 0 ? POLLOUT : 0));
        rel.tv_sec = (time_t)((deadline_ns - now) / 1000000000ull);
        rel.tv_nsec = (long)((deadline_ns - now) % 1000000000ull);
        if (ppoll(&pfd, 1, &rel, NULL) > 0)
            return;
    }
    abs_ts.tv_sec = (time_t)(deadline_ns / 1000000000ull);
    abs_ts.tv_nsec = (long)(deadline_ns % 1000000000ull);
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &abs_ts, NULL) == EINTR && !interrupted) {
    }
}

static int parse_args(int argc, char **argv, unsigned long long *seed, const char **id)
{
    int i;
    for (i = 1; i < argc; i++) {
        char *end = NULL;
        if (strcmp(argv[i], "--seed") == 0 && i + 1 < argc) {
            *seed = strtoull(argv[++i], &end, 10);
            if (*end != '\0' || end == argv[i]) {
                fprintf(stderr, "pty_device: --seed: expected an integer >= 0, got '%s'\n", argv[i]);
                return 2;
            }
        } else if (strcmp(argv[i], "--id") == 0 && i + 1 < argc) {
            *id = argv[++i];
        } else {
            fprintf(stderr, "pty_device: unknown option '%s' (usage: pty_device [--seed N] [--id TEXT])\n", argv[i]);
            return 2;
        }
    }
    return 0;
}

int main(int argc, char **argv)
{
    static device_io io;
    static nxd_device dev;
    nxd_callbacks cb = {&io, io_write, io_actuate, io_sample, NULL};
    unsigned long long seed = 1;
    const char *id = "nxtway-c-pty";
    char path[128];
    int slave = -1, rc = parse_args(argc, argv, &seed, &id);
    bool host_open = true;
    if (rc != 0)
        return rc;
    signal(SIGINT, on_signal);
    signal(SIGTERM, on_signal);
    io.fd = open_pty(path, sizeof path, &slave);
    if (io.fd < 0) {
        fprintf(stderr, "pty_device: cannot create a pseudo-terminal: %s\n", strerror(errno));
        return 2;
    }
    io.t0_ns = mono_ns();
    plant_init(&io.body, seed);
    nxd_device_init(&dev, &cb, id, NXD_CAP_REALTIME | NXD_CAP_LOCKSTEP | NXD_CAP_FAULT_REPORTS | NXD_CAP_LOCKSTEP_RESEND);
    printf("pty_device: serial port %s\n", path);
    fflush(stdout);
    while (!interrupted && host_open) {
        uint32_t wait_us;
        uint64_t polled_ns;
        host_open = receive(&dev, &io);
        if (dev.stats.sessions > 0 && slave >= 0) {
            close(slave);
            slave = -1;
        }
        if (dev.stats.sessions > 0 && dev.state != NXD_RUNNING)
            break; /* one session served */
        polled_ns = mono_ns();
        wait_us = nxd_device_poll(&dev, us_of(&io, polled_ns));
        if (dev.stats.sessions > 0 && dev.state != NXD_RUNNING)
            break;
        flush_tx(&io);
        wait_until(&io, polled_ns + (uint64_t)wait_us * 1000u); /* the library's deadlines are absolute: no drift */
    }
    nxd_device_end(&dev, NXD_END_NONE); /* interrupted or the host went away: motors off */
    flush_tx(&io);
    print_result(&dev, &io);
    close(io.fd);
    return dev.last_end == NXD_END_STOP ? 0 : interrupted ? 130 : 1;
}
