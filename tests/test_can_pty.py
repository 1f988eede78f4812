"""The CAN links over a real pseudo-terminal pair with python-can's serial-line interfaces (slcan, serial).

The device end opens the pty master as `fd://N`, the host end the slave path,
as a USB-CAN adapter's driver would: line noise, a vanished peer and double
shutdowns must all end in counted drops or one clear LinkError.
"""

from __future__ import annotations

import os
import re
import select
import threading
import time
import tty
from collections.abc import Callable

import pytest

from core.records import ActuatorCommand, SensorSample
from hil.can_link import open_device_link, open_host_link
from hil.link import PROTOCOL_VERSION, DeviceInfo, LinkError, StopRequested, TimingMode

pytestmark = pytest.mark.e2e

INFO = DeviceInfo(PROTOCOL_VERSION, "pty-dev", 3, TimingMode.LOCKSTEP)
INTERFACES = ["slcan", "serial"]


def sample(seq: int) -> SensorSample:
    return SensorSample(seq * 4000, 500 + seq % 500, 7 * seq, -5 * seq, 7900, seq % 4)


@pytest.fixture(params=INTERFACES)
def pty_links(request):
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    iface = request.param
    device = open_device_link(f"{iface}:fd://{master}")
    host = open_host_link(f"{iface}:{os.ttyname(slave)}")
    t = threading.Thread(target=device.wait_handshake, args=(INFO, 5.0))
    t.start()
    assert host.handshake(TimingMode.LOCKSTEP, 5.0) == INFO
    t.join()
    yield iface, host, device, master
    host.close(), device.close()
    for fd in (master, slave):
        try:
            os.close(fd)
        except OSError:
            pass


def exchange(host, device, seq: int) -> None:
    device.send_sensor(seq, sample(seq))
    assert host.recv_sensor(2.0) == (seq, sample(seq))
    host.send_actuator(seq, ActuatorCommand(seq % 50, -(seq % 50), 1))
    assert device.recv_actuator(2.0) == (seq, ActuatorCommand(seq % 50, -(seq % 50), 1))


def test_lockstep_exchange_and_stop(pty_links):
    _, host, device, _ = pty_links
    for seq in range(300):
        exchange(host, device, seq)
    host.send_stop()
    with pytest.raises(StopRequested):
        device.recv_actuator(2.0)
    for link in (host, device):
        s = link.stats()
        assert s["crc_errors"] == s["malformed"] == s["lost"] == s["incomplete"] == 0


# (bytes written straight onto the line, the drops they must cause)
NOISE = {
    # an unparsable ID, a well-formed frame for SENSOR_A with a wrong CRC, an error bell, a frame cut short
    "slcan": ([b"t12Z8zz\r", b"t1208" + b"00" * 8 + b"\r", b"\x07\r", b"t12", b"\r"], {"malformed": 2, "crc_errors": 1}),
    # bytes before a start byte (skipped by python-can), then a frame with a bad end delimiter
    "serial": ([b"\x00\x01\x02", b"\xaa" + b"\x00" * 4 + b"\x08" + b"\x20\x01\x00\x00" + b"\x00" * 8 + b"\x00"],
               {"malformed": 1, "crc_errors": 0}),
}


def test_line_noise_is_dropped_and_counted_and_the_link_goes_on(pty_links):
    iface, host, device, master = pty_links
    exchange(host, device, 0)
    junk, drops = NOISE[iface]
    for chunk in junk:
        os.write(master, chunk)  # straight onto the line, past the device link
    exchange(host, device, 1)
    s = host.stats()
    assert {k: s[k] for k in drops} == drops, s
    for seq in range(2, 20):
        exchange(host, device, seq)


def test_peer_gone_is_one_clear_link_error_and_close_is_safe(pty_links):
    _, host, device, master = pty_links
    exchange(host, device, 0)
    device.close()
    os.close(master)  # no process holds the device end any more
    with pytest.raises(LinkError, match="CAN (receive|send) failed on"):
        host.recv_sensor(1.0)
        host.send_actuator(0, ActuatorCommand(0, 0, 1))
    host.close()  # slcan writes "C\r" on shutdown: to a line without a peer
    host.close()
    device.close()


@pytest.mark.parametrize("iface", INTERFACES)
def test_device_waits_without_a_time_limit_on_a_serial_line(iface):
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    device = open_device_link(f"{iface}:fd://{master}")
    host = open_host_link(f"{iface}:{os.ttyname(slave)}")
    result = {}
    t = threading.Thread(target=lambda: result.setdefault("mode", device.wait_handshake(INFO, float("inf"))))
    t.start()
    try:
        t.join(1.5)
        assert t.is_alive()
        assert host.handshake(TimingMode.LOCKSTEP, 5.0) == INFO
        t.join(5)
        assert result["mode"] is TimingMode.LOCKSTEP
    finally:
        host.close(), device.close()
        os.close(master), os.close(slave)


# one whole frame on the line, as each interface writes it (slcan: "t" ID DLC DATA CR; serial: 0xAA ... 0xBB, 18 bytes)
WHOLE_FRAME = {"slcan": re.compile(rb"t[0-9A-F]{3}8[0-9A-F]{16}\r"), "serial": re.compile(rb"\xaa.{4}\x08.{4}.{8}\xbb", re.S)}
FRAME_BYTES = {"slcan": 22, "serial": 18}
OPENING = {"slcan": b"O\r", "serial": b""}  # what the host's interface writes when it opens the line (slcan: open channel)
HANG_BOUND_S = 60.0  # a send that blocks on the full line shows as a thread still sending after this long
MAX_SENDS = 20_000  # some 400 kB of frames: far more than a pty holds


def read_all(fd: int, quiet_s: float = 0.5) -> bytes:
    """What the line holds for `fd`, read until it has been quiet for `quiet_s` (only to see that nothing more comes)."""
    data = b""
    while select.select((fd,), (), (), quiet_s)[0]:
        data += os.read(fd, 65536)
    return data


def read_bytes(fd: int, n: int, timeout_s: float = 5.0, between: Callable[[], object] = lambda: None) -> bytes:
    """`n` bytes from `fd`, waited for at most `timeout_s` (fewer only if they did not come); `between` runs between reads."""
    data, deadline = b"", time.monotonic() + timeout_s
    while len(data) < n and (left := deadline - time.monotonic()) > 0:
        if select.select((fd,), (), (), min(left, 0.05))[0]:
            data += os.read(fd, n - len(data))
        between()
    return data


@pytest.mark.parametrize("iface", INTERFACES)
def test_sends_to_a_peer_that_stopped_reading_never_wait_and_never_cut_a_frame(iface):
    """A frozen peer (nobody reads the pty): every send returns at once; frames that found no room are dropped whole and
    counted in tx_dropped, as on the serial link. Before: slcan waited 50 ms, then ended the link; serial waited for good."""
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    host = open_host_link(f"{iface}:{os.ttyname(slave)}")
    assert read_bytes(master, len(OPENING[iface])) == OPENING[iface]
    done: dict[str, object] = {}

    def flood() -> None:
        try:
            seq, slowest = 0, 0.0
            while host.stats().get("tx_dropped", 0) < 200 and seq < MAX_SENDS:
                t0 = time.monotonic()
                host.send_actuator(seq, ActuatorCommand(seq % 100, -(seq % 100), 1))
                slowest = max(slowest, time.monotonic() - t0)
                seq += 1
            done["sends"], done["slowest_s"] = seq, slowest
        except Exception as exc:  # noqa: BLE001 - the test reports whatever ended the flood
            done["error"] = exc

    t = threading.Thread(target=flood, daemon=True)
    t.start()
    t.join(HANG_BOUND_S)
    try:
        assert not t.is_alive(), f"a send blocked on the full line ({host.stats()})"
        assert "error" not in done, done.get("error")
        s = host.stats()
        assert s["tx_dropped"] >= 200 and s["frames_tx"] + s["tx_dropped"] == done["sends"] and s["frames_tx"] > 10
        # the peer reads again: the backlog goes out as room frees (a host call pushes a partly written frame's tail
        # on), and every frame sent arrives whole -- waited for up to 10 s, then a quiet window for any extra bytes
        received = read_bytes(master, s["frames_tx"] * FRAME_BYTES[iface], 10.0, between=lambda: host.recv_sensor(0.0))
        received += read_all(master, 0.1)
        frames = WHOLE_FRAME[iface].findall(received)
        assert len(frames) == s["frames_tx"] and len(b"".join(frames)) == len(received)
    finally:
        host.close()
        os.close(master), os.close(slave)


def _wait_for_bytes(port, count: int) -> None:
    deadline = time.monotonic() + 5.0
    while port.in_waiting < count and time.monotonic() < deadline:
        time.sleep(0.005)


def test_a_backlog_of_samples_is_taken_in_a_few_reads_not_a_read_per_byte(pty_links):
    """python-can reads an slcan line a byte per read (its serial interface a frame in six); through the read-ahead a
    queue of 40 samples comes in a few reads of the port, whole and in order, and a frame split between two writes
    is still read whole. A read per byte made a host on a loaded machine read slower than the device sent."""
    iface, host, device, master = pty_links
    line = host._bus._line
    port = getattr(line, "raw", line)  # the pyserial port under the read-ahead
    port_read = port.read
    reads = []
    port.read = lambda size=1: reads.append(size) or port_read(size)
    for seq in range(40):
        device.send_sensor(seq, sample(seq))
    assert device.stats()["tx_dropped"] == 0
    _wait_for_bytes(port, 40 * 57)  # 57 bytes a sample on python-can's serial interface, 66 on slcan
    assert [host.recv_sensor(2.0) for _ in range(40)] == [(seq, sample(seq)) for seq in range(40)]
    assert len(reads) <= 10, f"{len(reads)} reads of the port for 40 samples"

    device.send_sensor(40, sample(40))
    _wait_for_bytes(port, 57)
    wire = port_read(port.in_waiting)
    cut = len(wire) // 2 + 1  # inside the second frame of three
    os.write(master, wire[:cut])
    if iface == "slcan":  # python-can's serial interface waits 50 ms for a frame's rest, then calls it garbled
        assert host.recv_sensor(0.2) is None
    os.write(master, wire[cut:])
    assert host.recv_sensor(2.0) == (40, sample(40))
    assert host.stats()["malformed"] == 0
