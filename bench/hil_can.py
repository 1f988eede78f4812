"""HIL over CAN: lockstep ticks per second and link round-trip latency, on the virtual bus and over a pty.

Run: python3 bench/hil_can.py [--round-trips N] [--realtime-s S] [--json]

- lockstep: the default scenario (5000 ticks) through `run_bridge` + `run_device`:
  virtual bus (both in one process, two threads) and a real pty pair with the
  device in another process (`nxtway device --can IFACE:fd://N`, `nxtway hil
  --can IFACE:/dev/pts/M`) for python-can's slcan and serial interfaces;
  the SIL runner's speed on the same scenario for comparison.
- real time: S seconds over the pty pair per interface: the bridge's period
  jitter and deadline misses, the device's round trip and late answers.
- round trip: ACTUATOR host -> device, the next sample (3 frames) device -> host,
  links only (no firmware, no plant), p50/p99/max over N exchanges.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
import tty
from pathlib import Path

from core.records import ActuatorCommand, SensorSample
from hil.bridge import run_bridge
from hil.can_link import CanDeviceLink, CanHostLink, open_device_link, open_host_link
from hil.cpu_latency import CpuLatencyHold
from hil.device import run_device
from hil.link import PROTOCOL_VERSION, DeviceInfo, StopRequested, TimingMode
from hil.timing_stats import LatencyStats
from sim.scenario import default_scenario
from sim.sil import run_scenario

NXTWAY = [sys.executable, "-m", "nxtway.cli"]
INFO = DeviceInfo(PROTOCOL_VERSION, "bench-echo", 3, TimingMode.LOCKSTEP)
SAMPLE = SensorSample(0, 600, 0, 0, 8000, 0)


def echo_device(link: CanDeviceLink) -> None:
    """The device side of the round-trip bench: answer every ACTUATOR with the next sample, until STOP."""
    link.wait_handshake(INFO, 30.0)
    seq = 0
    link.send_sensor(seq, SAMPLE)
    try:
        while True:
            got = link.recv_actuator(5.0)
            if got is None:
                return
            seq += 1
            link.send_sensor(seq, SAMPLE)
    except StopRequested:
        return


def host_round_trips(host: CanHostLink, n: int) -> dict[str, float]:
    """Time n exchanges: send_actuator, then the next sample back."""
    host.handshake(TimingMode.LOCKSTEP, 30.0)
    stats = LatencyStats()
    seq, _ = host.recv_sensor(5.0)
    cmd = ActuatorCommand(10, -10, 1)
    for _ in range(n):
        t0 = time.perf_counter_ns()
        host.send_actuator(seq, cmd)
        got = host.recv_sensor(5.0)
        stats.add_ns(time.perf_counter_ns() - t0)
        if got is None:
            raise RuntimeError("the echo device stopped answering")
        seq = got[0]
    host.send_stop()
    return stats.summary("round_trip")


def _pty_pair() -> tuple[int, int]:
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    return master, slave


def round_trip_virtual(n: int) -> dict[str, float]:
    """Round trips on python-can's virtual bus, host and echo device in one process."""
    host, device = CanHostLink("virtual:bench-rt"), CanDeviceLink("virtual:bench-rt")
    t = threading.Thread(target=echo_device, args=(device,))
    t.start()
    try:
        return host_round_trips(host, n)
    finally:
        t.join()
        host.close()
        device.close()


def round_trip_pty(interface: str, n: int) -> dict[str, float]:
    """Round trips over a pty pair with a serial-line interface (slcan, serial), the echo device in a child process."""
    master, slave = _pty_pair()
    child = subprocess.Popen([sys.executable, __file__, "--echo", f"{interface}:fd://{master}"], pass_fds=(master,))
    os.close(master)
    try:
        host = open_host_link(f"{interface}:{os.ttyname(slave)}")
        try:
            return host_round_trips(host, n)
        finally:
            host.close()
    finally:
        child.wait(30)
        os.close(slave)


def lockstep_virtual(out_dir: Path) -> dict[str, float]:
    """The default scenario in lockstep on the virtual bus (bridge and device emulator in one process): ticks per second."""
    scenario = default_scenario()
    host, device = CanHostLink("virtual:bench-ls"), CanDeviceLink("virtual:bench-ls")
    t = threading.Thread(target=run_device, args=(device, scenario), kwargs={"handshake_timeout_s": 30})
    t.start()
    try:
        r = run_bridge(host, scenario, out_dir / "virtual.mcap", link_name="can virtual:bench-ls")
    finally:
        t.join()
        host.close()
        device.close()
    return {"ticks": r.ticks, "wall_s": r.wall_time_s, "ticks_per_s": round(r.ticks / r.wall_time_s),
            "passed": r.passed, **{k: v for k, v in r.stats.items() if k.startswith("round_trip")}}


def _pty_run(interface: str, out_dir: Path, *hil_args: str) -> tuple[dict, dict]:
    """`nxtway device` on the pty master and `nxtway hil` on the slave; both --json results."""
    master, slave = _pty_pair()
    dev = subprocess.Popen([*NXTWAY, "device", "--can", f"{interface}:fd://{master}", "--json", "--handshake-timeout", "30"],
                           pass_fds=(master,), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    os.close(master)
    try:
        br = subprocess.run([*NXTWAY, "hil", "--can", f"{interface}:{os.ttyname(slave)}", "--json",
                             "--out", str(out_dir / f"{interface}.mcap"), *hil_args], capture_output=True, text=True, timeout=900)
        dev_out, _ = dev.communicate(timeout=60)
    finally:
        os.close(slave)
    if br.returncode not in (0, 1):
        raise RuntimeError(br.stderr)
    return json.loads(br.stdout.strip().splitlines()[-1]), json.loads(dev_out.strip().splitlines()[-1])


def lockstep_pty(interface: str, out_dir: Path) -> dict[str, float]:
    """The default scenario in lockstep over a pty pair, `nxtway device` and `nxtway hil` in two processes."""
    r, _ = _pty_run(interface, out_dir)
    return {"ticks": r["ticks"], "wall_s": r["wall_time_s"], "ticks_per_s": round(r["ticks"] / r["wall_time_s"]),
            "passed": r["passed"], **{k: v for k, v in r["stats"].items() if k.startswith("round_trip")}}


def realtime_pty(interface: str, out_dir: Path, seconds: float) -> dict[str, float]:
    """A real-time run: the bridge's period jitter and deadline misses, the device's round trip and late answers."""
    r, d = _pty_run(interface, out_dir, "--mode", "realtime", "--duration", str(seconds))
    s, ds = r["stats"], d["stats"]
    keys = ("stale_ticks", "deadline_misses", "period_jitter_p50_us", "period_jitter_p99_us", "period_jitter_max_us")
    return {"ticks": r["ticks"], "passed": r["passed"], **{k: s[k] for k in keys},
            "device_late": ds["late"], "device_deadline_misses": ds["deadline_misses"],
            **{f"device_{k}": v for k, v in ds.items() if k.startswith("round_trip") and not k.endswith("count")}}


def sil_speed(out_dir: Path) -> dict[str, float]:
    """The SIL runner's ticks per second on the default scenario, for comparison."""
    t0 = time.perf_counter()
    r = run_scenario(default_scenario(), out_dir / "sil.mcap")
    wall = time.perf_counter() - t0
    ticks = default_scenario().ticks
    return {"ticks": ticks, "wall_s": round(wall, 3), "ticks_per_s": round(ticks / wall), "passed": r.passed}


def main(argv: list[str] | None = None) -> int:
    """Run the benchmarks and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--round-trips", type=int, default=3000, metavar="N")
    parser.add_argument("--realtime-s", type=float, default=20.0, metavar="S", help="length of each real-time run (0: none)")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--echo", metavar="SPEC", help=argparse.SUPPRESS)  # the child process of the pty round trip
    args = parser.parse_args(argv)
    if args.echo:
        link = open_device_link(args.echo)
        try:
            echo_device(link)
        finally:
            link.close()
        return 0
    results: dict[str, dict] = {}
    with CpuLatencyHold() as hold:  # as `nxtway hil` and `nxtway device` hold it; the in-process runs need it held here
        results["cpu_latency"] = {"held": hold.held}
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp)
            results["sil"] = sil_speed(out)
            results["lockstep_virtual"] = lockstep_virtual(out)
            for iface in ("serial", "slcan"):
                results[f"lockstep_pty_{iface}"] = lockstep_pty(iface, out)
            if args.realtime_s > 0:
                for iface in ("serial", "slcan"):
                    results[f"realtime_pty_{iface}"] = realtime_pty(iface, out, args.realtime_s)
        results["round_trip_virtual"] = round_trip_virtual(args.round_trips)
        for iface in ("serial", "slcan"):
            results[f"round_trip_pty_{iface}"] = round_trip_pty(iface, args.round_trips)
    if args.json:
        print(json.dumps(results))
    else:
        for name, r in results.items():
            print(f"{name:24s} " + "  ".join(f"{k}={v}" for k, v in r.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
