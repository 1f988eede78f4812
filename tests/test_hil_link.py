"""The serial links' protocol rules over a real pty, frame by frame: sequence checks, handshake, STOP, re-send."""

from __future__ import annotations

import argparse
import os
import tty

import pytest
import serial

from core.errors import ConfigError
from core.records import ActuatorCommand, SensorSample
from hil import serial_protocol as sp
from hil import transports
from hil.link import PROTOCOL_VERSION, DeviceInfo, LinkError, StopRequested, TimingMode
from hil.serial_link import SerialDeviceLink, open_host_link
from hil_testing.raw_end import RawEnd

pytestmark = pytest.mark.e2e

SAMPLE = SensorSample(0, 600, 1, -1, 8000, 0)
CMD = ActuatorCommand(10, -10, 1)
INFO = DeviceInfo(PROTOCOL_VERSION, "test-dev", int(sp.Capability.LOCKSTEP | sp.Capability.FAULT_REPORTS | sp.Capability.LOCKSTEP_RESEND),
                  TimingMode.LOCKSTEP)


@pytest.fixture
def host():
    """A host link on a pty slave; the test plays the device on the master."""
    master, slave = os.openpty()
    tty.setraw(master)
    link = open_host_link(os.ttyname(slave), 460800)
    os.close(slave)
    raw = RawEnd(master)
    raw.send(sp.HelloAck(PROTOCOL_VERSION, 1, INFO.capabilities, "test-dev"))
    info = link.handshake(TimingMode.LOCKSTEP, 2.0)
    assert info.device_id == "test-dev" and info.timing_mode == TimingMode.LOCKSTEP
    yield link, raw
    link.close()
    os.close(master)


@pytest.fixture
def device():
    """A device link on a pty master; the test plays the host on the slave."""
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    link = SerialDeviceLink(serial.serial_for_url(f"fd://{master}"), "test")  # hil.serial_link registered fd://
    yield link, RawEnd(slave)
    link.close()
    os.close(master)
    os.close(slave)


def test_host_takes_newer_samples_counts_gaps_and_drops_repeats_and_old_ones(host):
    link, raw = host
    raw.send(sp.SensorFrame(5, SAMPLE))
    assert link.recv_sensor(1.0) == (5, SAMPLE)
    raw.send(sp.SensorFrame(8, SAMPLE), sp.SensorFrame(8, SAMPLE), sp.SensorFrame(6, SAMPLE), sp.SensorFrame(9, SAMPLE))
    assert link.recv_sensor(1.0)[0] == 8
    assert link.recv_sensor(1.0)[0] == 9
    s = link.stats()
    assert (s["lost"], s["duplicate"], s["out_of_order"]) == (2, 1, 1)
    assert link.recv_sensor(0.05) is None


def test_host_resends_its_answer_when_the_device_resends_the_sample(host):
    link, raw = host
    raw.send(sp.SensorFrame(0, SAMPLE))
    seq, _ = link.recv_sensor(1.0)
    link.send_actuator(seq, CMD)
    hellos = link.stats()["frames_tx"] - 1  # one HELLO per 100 ms until the HELLO_ACK was read
    assert raw.expect(hellos + 1) == [sp.Hello(PROTOCOL_VERSION, 1)] * hellos + [sp.ActuatorFrame(0, CMD)]
    # the device did not get the answer; sample 1 after the repeat shows when the host has read the repeat
    raw.send(sp.SensorFrame(0, SAMPLE), sp.SensorFrame(1, SAMPLE))
    assert link.recv_sensor(5.0) == (1, SAMPLE)  # the repeat was no new sample...
    assert raw.expect(1) + raw.frames() == [sp.ActuatorFrame(0, CMD)]  # ...but it got the answer again, unchanged
    assert (link.stats()["duplicate"], link.stats()["retransmits"]) == (1, 1)


def test_host_never_takes_a_corrupted_sample_and_keeps_faults(host):
    link, raw = host
    bad = bytearray(sp.encode(sp.SensorFrame(1, SAMPLE)))
    bad[5] ^= 0x40
    os.write(raw.fd, bytes(bad) + b"\x13\x37" * 80 + b"\x00")
    raw.send(sp.FaultFrame(sp.FaultCode.SENSOR_HARDWARE, "gyro open"), sp.SensorFrame(2, SAMPLE))  # 2: all before it was read
    assert link.recv_sensor(5.0) == (2, SAMPLE)  # not the corrupted sample 1
    assert link.poll_faults()[0].detail == "gyro open" and link.poll_faults() == []
    s = link.stats()
    assert s["crc_errors"] + s["malformed"] == 1 and s["oversized"] == 1


def test_handshake_refused_or_unanswered_is_a_link_error():
    master, slave = os.openpty()
    tty.setraw(master)
    link = open_host_link(os.ttyname(slave), 460800)
    try:
        with pytest.raises(LinkError, match="no answer from a device within 0.2 s"):
            link.handshake(TimingMode.REALTIME, 0.2)
        RawEnd(master).send(sp.FaultFrame(sp.FaultCode.UNSUPPORTED_MODE, "timing mode 0 not supported"))
        with pytest.raises(LinkError, match="UNSUPPORTED_MODE"):
            link.handshake(TimingMode.REALTIME, 1.0)
    finally:
        link.close()
        os.close(master)
        os.close(slave)


def test_device_refuses_an_unsupported_mode_and_version_then_accepts(device):
    link, raw = device
    raw.send(sp.Hello(PROTOCOL_VERSION, int(TimingMode.REALTIME)), sp.Hello(PROTOCOL_VERSION + 1, 1), sp.Hello(PROTOCOL_VERSION, 1))
    assert link.wait_handshake(INFO, 1.0) == TimingMode.LOCKSTEP
    got = raw.expect(3) + raw.frames()
    assert [type(f) for f in got] == [sp.FaultFrame, sp.FaultFrame, sp.HelloAck]
    assert [f.code for f in got[:2]] == [sp.FaultCode.UNSUPPORTED_MODE, sp.FaultCode.UNSUPPORTED_VERSION]


def test_device_takes_only_the_answer_to_its_latest_sample_once(device):
    link, raw = device
    raw.send(sp.Hello(PROTOCOL_VERSION, 1))
    link.wait_handshake(INFO, 1.0)
    link.send_sensor(0, SAMPLE)
    raw.send(sp.ActuatorFrame(1, CMD), sp.ActuatorFrame(0, CMD), sp.ActuatorFrame(0, CMD))
    assert link.recv_actuator(1.0) == (0, CMD)
    assert link.recv_actuator(0.05) is None
    link.send_sensor(1, SAMPLE)
    raw.send(sp.ActuatorFrame(0, CMD), sp.ActuatorFrame(1, CMD))
    assert link.recv_actuator(1.0) == (1, CMD)
    s = link.stats()
    assert (s["out_of_order"], s["duplicate"], s["late"]) == (1, 1, 1)


def test_device_answers_a_repeated_hello_and_ends_the_session_on_stop_or_a_later_hello(device):
    link, raw = device
    raw.send(sp.Hello(PROTOCOL_VERSION, 1))
    link.wait_handshake(INFO, 1.0)
    link.send_sensor(0, SAMPLE)
    # our HELLO_ACK was lost: the repeat is answered again, in the same session (the answer after it is taken), ...
    raw.send(sp.Hello(PROTOCOL_VERSION, 1), sp.ActuatorFrame(0, CMD), sp.Hello(PROTOCOL_VERSION, 1))
    assert link.recv_actuator(5.0) == (0, CMD)
    ack = sp.HelloAck(PROTOCOL_VERSION, 1, INFO.capabilities, "test-dev")
    assert raw.expect(3) + raw.frames() == [ack, sp.SensorFrame(0, SAMPLE), ack]
    with pytest.raises(StopRequested, match="new session"):  # ... but a HELLO after an answer opens a new one
        link.recv_actuator(1.0)
    assert link.wait_handshake(INFO, 1.0) == TimingMode.LOCKSTEP  # the pending HELLO opens the next session
    raw.send(sp.StopFrame())
    with pytest.raises(StopRequested, match="STOP"):
        link.recv_actuator(1.0)


def test_a_sample_arriving_with_the_hello_ack_is_not_lost():
    master, slave = os.openpty()
    tty.setraw(master)
    link = open_host_link(os.ttyname(slave), 460800)
    try:
        RawEnd(master).send(sp.HelloAck(PROTOCOL_VERSION, 1, INFO.capabilities, "test-dev"), sp.SensorFrame(0, SAMPLE))
        link.handshake(TimingMode.LOCKSTEP, 1.0)
        assert link.recv_sensor(5.0) == (0, SAMPLE)
    finally:
        link.close()
        os.close(master)
        os.close(slave)


def test_host_on_a_socket_url_has_nagle_off_and_takes_a_burst_of_frames_whole():
    """socket://: the host's TCP socket sends each answer at once, and a burst of samples is read in one go."""
    import socket
    import time

    server = socket.create_server(("127.0.0.1", 0))
    link = open_host_link(f"socket://127.0.0.1:{server.getsockname()[1]}")
    conn, _ = server.accept()
    server.close()
    try:
        sock = link._port.serial._socket
        assert sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) != 0
        conn.sendall(sp.encode(sp.HelloAck(PROTOCOL_VERSION, 1, INFO.capabilities, "tcp-dev")))
        assert link.handshake(TimingMode.LOCKSTEP, 2.0).device_id == "tcp-dev"
        conn.sendall(b"".join(sp.encode(sp.SensorFrame(seq, SAMPLE)) for seq in range(20)))
        time.sleep(0.05)
        assert link.recv_sensor(1.0) == (0, SAMPLE)
        assert link.stats()["bytes_rx"] >= 20 * len(sp.encode(sp.SensorFrame(0, SAMPLE)))  # all read at once
        assert [link.recv_sensor(1.0)[0] for _ in range(19)] == list(range(1, 20))
        link.send_actuator(19, CMD)
        conn.settimeout(1.0)
        decoder, frames = sp.StreamDecoder(), []
        while not frames or frames[-1] != sp.ActuatorFrame(19, CMD):
            frames += decoder.feed(conn.recv(4096))
        assert frames[0] == sp.Hello(PROTOCOL_VERSION, 1)
    finally:
        link.close()
        conn.close()


def test_device_sequence_numbers_wrap_at_2_pow_32_and_the_host_takes_the_wrap(device, host):
    """docs/protocol.md: samples are numbered modulo 2**32; the device goes on after 2**32 - 1, the host counts no loss."""
    import threading

    from hil import device as dev
    from hil.link import SEQ_MODULO
    from sim.scenario import default_scenario
    from sim.world import World

    link, raw = device
    session = dev._Session(World(default_scenario()), link)
    session.seq = SEQ_MODULO - 1
    ended: list[str] = []

    def serve() -> None:
        try:
            ended.append(dev._lockstep(link, session))
        except StopRequested as exc:
            ended.append(f"stopped: {exc}")

    worker = threading.Thread(target=serve)
    worker.start()
    try:
        first = raw.expect(match=lambda f: isinstance(f, sp.SensorFrame))[-1]
        assert first.seq == SEQ_MODULO - 1
        raw.send(sp.ActuatorFrame(SEQ_MODULO - 1, CMD))
        # until the answer arrives the device re-sends sample 2**32 - 1 every 20 ms, and some of those may already be
        # on their way: the sample after the wrap is the first with another seq
        second = raw.expect(match=lambda f: isinstance(f, sp.SensorFrame) and f.seq != SEQ_MODULO - 1)[-1]
        assert second.seq == 0
    finally:
        raw.send(sp.StopFrame())
        worker.join(5.0)
    assert not worker.is_alive() and ended == ["stopped: the host sent STOP"]
    host_link, host_raw = host
    host_raw.send(sp.SensorFrame(SEQ_MODULO - 1, SAMPLE), sp.SensorFrame(0, SAMPLE))
    assert [host_link.recv_sensor(1.0)[0] for _ in range(2)] == [SEQ_MODULO - 1, 0]
    assert host_link.stats()["lost"] == 0


def test_device_outside_a_session_drops_everything_but_hello_and_says_not_ready_once(device):
    """docs/protocol.md, Session: in WAIT_HELLO frames other than HELLO are dropped; stray ACTUATORs get one NOT_READY."""
    link, raw = device
    raw.send(sp.ActuatorFrame(0, CMD), sp.StopFrame(), sp.ActuatorFrame(1, CMD), sp.Hello(PROTOCOL_VERSION, 1))
    assert link.wait_handshake(INFO, 1.0) == TimingMode.LOCKSTEP
    got = raw.expect(2) + raw.frames()
    assert [type(f) for f in got] == [sp.FaultFrame, sp.HelloAck]
    assert got[0].code == sp.FaultCode.NOT_READY
    assert link.stats()["unexpected"] == 3


def test_host_keeps_the_newest_64_faults_and_counts_the_dropped_ones(host):
    """hil/session.py: an unpolled fault queue stays bounded on every transport; what it drops is counted."""
    link, raw = host
    raw.send(*(sp.FaultFrame(sp.FaultCode.SENSOR_HARDWARE, f"fault {i}") for i in range(70)), sp.SensorFrame(0, SAMPLE))
    assert link.recv_sensor(5.0) == (0, SAMPLE)  # every fault before it was read
    faults = link.poll_faults()
    assert [f.detail for f in faults] == [f"fault {i}" for i in range(6, 70)]
    assert link.stats()["faults_dropped"] == 6


@pytest.mark.parametrize("spelling", ["pty", "pty://"])
def test_device_on_a_pty_url_announces_the_slave_and_serves_a_host_there(spelling):
    """pty:// (and the old spelling `pty`) is a pyserial URL: the device tells where the host finds the slave."""
    import threading

    from hil.serial_link import open_device_link

    said: list[str] = []
    device = open_device_link(spelling, announce=said.append)
    assert len(said) == 1 and said[0].startswith("serial port /dev/")
    host = open_host_link(said[0].removeprefix("serial port "), 460800)
    try:
        t = threading.Thread(target=device.wait_handshake, args=(INFO, 2.0))
        t.start()
        assert host.handshake(TimingMode.LOCKSTEP, 2.0).device_id == "test-dev"
        t.join()
        device.send_sensor(0, SAMPLE)
        assert host.recv_sensor(1.0) == (0, SAMPLE)
    finally:
        host.close(), device.close()


def test_device_on_a_listen_url_takes_one_tcp_host():
    """listen://HOST:PORT announces the bound address (port 0 picks one) and serves the host that connects."""
    import threading

    from hil.serial_link import open_device_link

    said: list[str] = []
    links: dict = {}

    def connect() -> None:
        while not said:
            threading.Event().wait(0.01)
        links["host"] = open_host_link(said[0].removeprefix("listening on "))

    t = threading.Thread(target=connect)
    t.start()
    device = open_device_link("listen://127.0.0.1:0", announce=said.append, accept_timeout_s=5.0)
    t.join()
    host = links["host"]
    try:
        assert said[0].startswith("listening on socket://127.0.0.1:")
        t = threading.Thread(target=device.wait_handshake, args=(INFO, 2.0))
        t.start()
        assert host.handshake(TimingMode.LOCKSTEP, 2.0).device_id == "test-dev"
        t.join()
        host.send_stop()
        with pytest.raises(StopRequested):
            device.recv_actuator(1.0)
    finally:
        host.close(), device.close()


def _parse_options(device: bool, *argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    transports.add_arguments(parser, device=device)
    return parser.parse_args(argv)


def test_transport_table_offers_listen_on_the_device_only_by_the_device_only():
    assert _parse_options(True, "--listen", "0").listen == "0"
    with pytest.raises(SystemExit):
        _parse_options(False, "--listen", "0")


@pytest.mark.parametrize("device, argv, message", [
    (False, ("--serial", "loop://", "--bitrate", "500000"), "--bitrate is for --can; use --baud with --serial"),
    (False, ("--can", "virtual:x", "--baud", "9600"), "--baud is for --serial or --listen; use --bitrate with --can"),
    (True, ("--listen", "0", "--bitrate", "500000"), "--bitrate is for --can; use --baud with --listen"),
    (False, ("--serial", "loop://", "--baud", "0"), "--baud must be positive, got 0"),
])
def test_a_rate_option_of_another_transport_or_out_of_range_is_refused(device, argv, message):
    args = _parse_options(device, *argv)
    with pytest.raises(ConfigError, match=message):
        transports.open_device(args, None) if device else transports.open_host(args)


def test_transport_table_host_link_name_carries_the_default_baud():
    link, name = transports.open_host(_parse_options(False, "--serial", "loop://"))
    try:
        assert name == "serial loop:// @ 460800 baud"
    finally:
        link.close()
