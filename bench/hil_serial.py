"""Benchmark of the serial HIL link over a pseudo-terminal, the device emulator in another process.

Targets (issue 6): jitter p99 <= 50 us, round trip p99 <= 500 us, no missed
deadline, lockstep >= half the SIL speed. Measured:
- real time (default 60 s): the bridge's tick period jitter p50/p99/max and
  deadline misses; the round trip (sample out -> answer in, measured by the
  device) p50/p99/max and the device's missed answers;
- lockstep: ticks per second against the SIL runner's on the same scenario;
  also over TCP on localhost (device --listen, bridge on socket://), and both
  again with bridge and device pinned to one CPU (lockstep is sequential);
- controls, so the machine's limits show apart from ours: the bare pty floor
  (two processes bouncing 28 bytes over a pty pair, no codec, firmware or
  plant); the bare pacer (the 4 ms sleep-then-spin loop alone), whose missed
  periods are the machine's own stalls; and the CPU time the hypervisor stole
  (/proc/stat) during the real-time run and the bare pacer.
Idle CPUs are held quick to wake (hil.cpu_latency), here and in the processes
started, unless --allow-cpu-sleep, which shows what that is worth.

    python3 bench/hil_serial.py [--realtime-s 60] [--lockstep-s 60] [--pacer-s 60] [--pin-cpu 0]
                                [--rt-priority N] [--allow-cpu-sleep] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.timebase import TICK_NS  # noqa: E402
from hil.cpu_latency import CpuLatencyHold  # noqa: E402
from hil.pacer import Pacer  # noqa: E402
from hil_testing.harness import bridge_result, start_bridge, start_device  # noqa: E402
from sim.scenario import default_scenario  # noqa: E402
from sim.sil import run_scenario  # noqa: E402

PROCESS_FLAGS: tuple[str, ...] = ()  # ("--allow-cpu-sleep",) when the bench is asked to leave idle CPUs alone


def sil_speed(duration_s: float, out: Path) -> float:
    """SIL ticks per second on the default scenario."""
    r = run_scenario(default_scenario().with_run_overrides(duration_s), out / "sil.mcap")
    return r.ticks / r.wall_time_s


def hil_run(mode: str, duration_s: float, out: Path, rt_priority: int | None = None,
            cpus: set[int] | None = None) -> tuple[dict, dict]:
    """One bridge run against a device process (both pinned to `cpus` if given); (bridge --json result, device --json result)."""
    prio = () if rt_priority is None else ("--rt-priority", str(rt_priority))
    device = start_device(*PROCESS_FLAGS, cpus=cpus)  # the device stands in for hardware: a second SCHED_FIFO process starved the pty's kernel worker
    rc, result, err = bridge_result(start_bridge(device.port, "--mode", mode, "--duration", str(duration_s),
                                                 "--out", str(out / f"hil-{mode}.mcap"), *prio, *PROCESS_FLAGS, cpus=cpus),
                                    timeout_s=duration_s * 5 + 60)
    _, dev = device.result()
    if not result:
        raise SystemExit(f"bridge failed (exit {rc}): {err}")
    return result, dev


ECHO_DEVICE = """
from hil.serial_link import open_device_link
from hil.link import PROTOCOL_VERSION, DeviceInfo, TimingMode, StopRequested
from core.records import SensorSample
link = open_device_link("pty")
link.wait_handshake(DeviceInfo(PROTOCOL_VERSION, "echo", 3, TimingMode.LOCKSTEP), float("inf"))
sample, seq = SensorSample(0, 600, 0, 0, 8000, 0), 0
link.send_sensor(0, sample)
try:
    while True:
        if link.recv_actuator(1.0) is not None:
            seq += 1
            link.send_sensor(seq, sample)
except StopRequested:
    pass
"""


def link_floor(duration_s: float, out: Path) -> dict:
    """Lockstep against a device that answers at once with a constant sample: what the pty and the codecs cost alone."""
    import subprocess

    proc = subprocess.Popen([sys.executable, "-c", ECHO_DEVICE], stdout=subprocess.PIPE, text=True)
    port = proc.stdout.readline().rsplit(" ", 1)[1].strip()
    rc, result, err = bridge_result(start_bridge(port, "--duration", str(duration_s), "--out", str(out / "echo.mcap"), *PROCESS_FLAGS))
    proc.wait(timeout=30)
    return {"echo_device_ticks_per_s": round(result["ticks"] / result["wall_time_s"]), "echo_round_trip_p50_us": result["stats"]["round_trip_p50_us"]}


def tcp_lockstep(duration_s: float, out: Path, cpus: set[int] | None = None) -> dict:
    """Lockstep over TCP on localhost: `nxtway device --listen 127.0.0.1:0` and the bridge on its socket:// URL."""
    import subprocess

    from hil_testing.harness import NXTWAY, pinned_to

    device = subprocess.Popen([*NXTWAY, "device", "--listen", "127.0.0.1:0", "--json", *PROCESS_FLAGS], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, preexec_fn=pinned_to(cpus))
    line = device.stdout.readline()
    if "socket://" not in line:
        device.kill()
        raise SystemExit(f"the TCP device did not start: {line!r} {device.communicate()[1]}")
    url = line[line.index("socket://"):].strip()
    rc, result, err = bridge_result(start_bridge(url, "--duration", str(duration_s), "--out", str(out / "tcp.mcap"), *PROCESS_FLAGS, cpus=cpus),
                                    timeout_s=duration_s * 5 + 60)
    device.communicate(timeout=30)
    if not result:
        raise SystemExit(f"bridge over TCP failed (exit {rc}): {err}")
    return {"tcp_lockstep_ticks_per_s": round(result["ticks"] / result["wall_time_s"]),
            "tcp_lockstep_round_trip_p50_us": result["stats"]["round_trip_p50_us"]}


def bare_pty_floor(round_trips: int = 20_000, cpus: set[int] | None = None) -> dict:
    """Two processes bouncing 28 bytes over a raw pty pair with blocking reads: round trips per second and p50/p99 in us."""
    import tty

    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    message = bytes(28)

    def read_message(fd: int) -> None:
        got = 0
        while got < len(message):
            chunk = os.read(fd, len(message) - got)
            if not chunk:
                raise SystemExit("bare pty floor: the other process closed its end")
            got += len(chunk)

    own_cpus = os.sched_getaffinity(0)
    pid = os.fork()
    if pid == 0:
        if cpus is not None:
            os.sched_setaffinity(0, cpus)
        for _ in range(round_trips):
            read_message(slave)
            os.write(slave, message)
        os._exit(0)
    if cpus is not None:
        os.sched_setaffinity(0, cpus)
    times_ns = []
    t0 = time.perf_counter_ns()
    for _ in range(round_trips):
        t = time.perf_counter_ns()
        os.write(master, message)
        read_message(master)
        times_ns.append(time.perf_counter_ns() - t)
    wall_ns = time.perf_counter_ns() - t0
    os.waitpid(pid, 0)
    os.sched_setaffinity(0, own_cpus)
    os.close(master)
    os.close(slave)
    times_ns.sort()
    return {"round_trips_per_s": round(round_trips * 1e9 / wall_ns), "p50_us": times_ns[len(times_ns) // 2] // 1000,
            "p99_us": times_ns[len(times_ns) * 99 // 100] // 1000}


def steal_ms() -> float | None:
    """CPU time the hypervisor took from this VM so far (all CPUs, /proc/stat 'steal'), in ms; None where unknown."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
        return int(fields[8]) * 1000 / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def steal_during(before_ms: float | None) -> float | None:
    """Steal time since `before_ms` (a steal_ms() reading), in ms."""
    now_ms = steal_ms()
    return None if before_ms is None or now_ms is None else round(now_ms - before_ms, 1)


def bare_pacer(duration_s: float) -> dict:
    """The real-time pacer alone for duration_s: its jitter and the periods the machine's stalls made it skip."""
    pacer = Pacer(TICK_NS)
    pacer.start(time.perf_counter_ns() + TICK_NS)
    periods = int(duration_s * 1e9) // TICK_NS
    stolen = steal_ms()
    while pacer.k < periods:
        pacer.wait()
    j = pacer.jitter
    return {"bare_pacer_s": duration_s, "bare_pacer_jitter_p99_us": j.percentile_us(99), "bare_pacer_jitter_max_us": round(j.max_us, 1),
            "bare_pacer_skipped_periods": pacer.skipped_periods, "bare_pacer_steal_ms": steal_during(stolen)}


def main() -> int:
    """Run the benchmarks and print the figures (and which targets were met)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--realtime-s", type=float, default=60.0)
    ap.add_argument("--lockstep-s", type=float, default=60.0)
    ap.add_argument("--rt-priority", type=int, default=None, help="SCHED_FIFO priority for the bridge in the real-time run")
    ap.add_argument("--pacer-s", type=float, default=60.0, help="how long the bare pacer runs (0: skip it)")
    ap.add_argument("--pin-cpu", type=int, default=0, help="the CPU the pinned lockstep runs share (default 0)")
    ap.add_argument("--allow-cpu-sleep", action="store_true",
                    help="let idle CPUs sleep (no hold on /dev/cpu_dma_latency, here or in the bridge and device processes)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    pin = {args.pin_cpu}
    global PROCESS_FLAGS
    PROCESS_FLAGS = ("--allow-cpu-sleep",) if args.allow_cpu_sleep else ()
    with CpuLatencyHold(enabled=not args.allow_cpu_sleep) as hold, tempfile.TemporaryDirectory() as tmp:
        held = hold.held
        out = Path(tmp)
        sil_tps = sil_speed(args.lockstep_s, out)
        lock, _ = hil_run("lockstep", args.lockstep_s, out)
        lock_tps = lock["ticks"] / lock["wall_time_s"]
        sil_tps_after = sil_speed(args.lockstep_s, out)
        floor = link_floor(args.lockstep_s, out)
        tcp = tcp_lockstep(args.lockstep_s, out)
        pinned_lock, _ = hil_run("lockstep", args.lockstep_s, out, cpus=pin)
        pinned_tcp = tcp_lockstep(args.lockstep_s, out, cpus=pin)
        bare, bare_pinned = bare_pty_floor(), bare_pty_floor(cpus=pin)
        stolen = steal_ms()
        rt, dev = hil_run("realtime", args.realtime_s, out, args.rt_priority)
        realtime_steal_ms = steal_during(stolen)
        pacer_alone = bare_pacer(args.pacer_s) if args.pacer_s > 0 else {}
    s, d = rt["stats"], dev["stats"]
    sil_mean = (sil_tps + sil_tps_after) / 2
    figures = {
        "machine": {"cpus": os.cpu_count(), "load_avg_1min": round(os.getloadavg()[0], 2)},
        "cpu_latency_held": held,
        "realtime_s": args.realtime_s,
        "rt_priority": args.rt_priority,
        "realtime_ticks": rt["ticks"],
        "period_jitter_p50_us": s["period_jitter_p50_us"], "period_jitter_p99_us": s["period_jitter_p99_us"],
        "period_jitter_max_us": s["period_jitter_max_us"],
        "bridge_deadline_misses": s["deadline_misses"], "stale_ticks": s["stale_ticks"],
        "realtime_steal_ms": realtime_steal_ms,
        "round_trip_p50_us": d.get("round_trip_p50_us"), "round_trip_p99_us": d.get("round_trip_p99_us"),
        "round_trip_max_us": d.get("round_trip_max_us"),
        "device_missed_answers": d["deadline_misses"],
        "host_latency_p99_us": s["host_latency_p99_us"],
        "lockstep_ticks_per_s": round(lock_tps), "sil_ticks_per_s": round(sil_mean),
        "lockstep_vs_sil": round(lock_tps / sil_mean, 3),
        "lockstep_round_trip_p50_us": lock["stats"]["round_trip_p50_us"], "lockstep_round_trip_p99_us": lock["stats"]["round_trip_p99_us"],
        **floor,
        **tcp,
        "pinned_cpu": args.pin_cpu,
        "pinned_lockstep_ticks_per_s": round(pinned_lock["ticks"] / pinned_lock["wall_time_s"]),
        "pinned_tcp_lockstep_ticks_per_s": pinned_tcp["tcp_lockstep_ticks_per_s"],
        "bare_pty_round_trips_per_s": bare["round_trips_per_s"], "bare_pty_p50_us": bare["p50_us"], "bare_pty_p99_us": bare["p99_us"],
        "bare_pty_pinned_round_trips_per_s": bare_pinned["round_trips_per_s"], "bare_pty_pinned_p50_us": bare_pinned["p50_us"],
        "half_sil_budget_us_per_tick": round(2e6 / sil_mean, 1),
        "late_samples": s.get("late_samples"), "skipped_ticks": s.get("skipped_ticks"),
        **pacer_alone,
    }
    targets = {
        "jitter p99 <= 50 us": figures["period_jitter_p99_us"] <= 50,
        "round trip p99 <= 500 us": (figures["round_trip_p99_us"] or 1e9) <= 500,
        "no missed deadline": figures["bridge_deadline_misses"] == 0 and figures["device_missed_answers"] == 0,
        "lockstep >= 0.5 x SIL": figures["lockstep_vs_sil"] >= 0.5,
    }
    figures["targets_met"] = targets
    if args.json:
        print(json.dumps(figures))
    else:
        for k, v in figures.items():
            if k != "targets_met":
                print(f"{k:32s} {v}")
        for k, ok in targets.items():
            print(f"target {k:25s} {'met' if ok else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
