"""The CPU wake-up latency hold of `nxtway hil` / `nxtway device`: in force inside the block, gone after, honest when refused."""

from __future__ import annotations

import os
import struct

import pytest

from hil.cpu_latency import PM_QOS_CPU_LATENCY, CpuLatencyHold
from hil_testing.harness import bridge_result, start_bridge, start_device

pytestmark = pytest.mark.realtime


def _current_target_us() -> int:
    with open(PM_QOS_CPU_LATENCY, "rb") as f:
        return struct.unpack("=i", f.read(4))[0]


def test_the_hold_is_in_force_inside_the_block_and_released_after_or_says_why_not():
    allowed = os.access(PM_QOS_CPU_LATENCY, os.W_OK)
    before_us = _current_target_us() if allowed else None
    with CpuLatencyHold(max_us=0) as hold:
        if allowed:
            assert hold.held and hold.why_not == ""
            assert _current_target_us() == 0
        else:
            assert not hold.held and PM_QOS_CPU_LATENCY in hold.why_not
    assert not hold.held
    if allowed:
        assert _current_target_us() == before_us


def test_a_hold_not_asked_for_touches_nothing():
    with CpuLatencyHold(enabled=False) as hold:
        assert not hold.held and hold.why_not == "not asked for"


def test_allow_cpu_sleep_leaves_the_cpus_alone_and_says_so(tmp_path):
    device = start_device("--allow-cpu-sleep")
    rc, result, err = bridge_result(start_bridge(device.port, "--allow-cpu-sleep", "--duration", "1",
                                                 "--out", str(tmp_path / "sleepy.mcap")))
    _, dev = device.result()
    assert result["ended"] == "completed", err
    assert result["stats"]["cpu_latency_held"] == 0 and dev["stats"]["cpu_latency_held"] == 0
    assert "not held" not in err


def test_the_report_says_when_the_device_clock_was_not_trusted_and_whether_the_cpus_were_held():
    from hil.report import format_link_stats

    text = "\n".join(format_link_stats({"device_time_trusted": 0, "cpu_latency_held": 1, "late_samples": 0}))
    assert "did not advance" in text and "held at 0 us: yes" in text
    assert "did not advance" not in "\n".join(format_link_stats({"device_time_trusted": 1}))
