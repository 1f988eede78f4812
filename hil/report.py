"""End-of-run statistics of the bridge and the device emulator, as text lines."""

from __future__ import annotations

from typing import Any


def _pct(stats: dict[str, Any], prefix: str) -> str | None:
    if not stats.get(f"{prefix}_count"):
        return None
    return "/".join(f"{stats[f'{prefix}_{p}_us']:.0f}" for p in ("p50", "p99", "max")) + " us"


def format_link_stats(stats: dict[str, Any]) -> list[str]:
    """Frames, integrity and sequence counters, then the timing percentiles present in `stats`."""
    g = stats.get
    lines = [
        f"  frames: sent {g('frames_tx', 0)}, dropped (link full) {g('tx_dropped', 0)}, received {g('frames_rx', 0)}; "
        f"CRC errors {g('crc_errors', 0)}, "
        f"malformed {g('malformed', 0)}, truncated {g('truncated', 0)}, oversized {g('oversized', 0)}, "
        f"unknown type {g('unknown_type', 0)}, unexpected {g('unexpected', 0)}",
        f"  sequence: lost {g('lost', 0)}, duplicate {g('duplicate', 0)}, out of order {g('out_of_order', 0)}, "
        f"late {g('late', 0)}, retransmits {g('retransmits', 0)}",
    ]
    extra = [f"{label} {g(key)}" for key, label in (("stale_ticks", "stale ticks"), ("skipped_samples", "skipped samples"),
                                                    ("late_samples", "late samples"), ("backlogged_ticks", "ticks behind the device"),
                                                    ("skipped_ticks", "skipped ticks"),
                                                    ("stalled_periods", "device stalled periods"),
                                                    ("resends", "re-sent samples"), ("deadline_misses", "deadline misses"),
                                                    ("host_silent_events", "host-silent events")) if key in stats]
    if extra:
        lines.append("  " + ", ".join(extra))
    if stats.get("device_time_trusted") == 0:
        lines.append("  the device's device_time_us did not advance with its samples: late samples were not told apart")
    if "cpu_latency_held" in stats:
        lines.append(f"  CPU wake-up latency held at 0 us: {'yes' if stats['cpu_latency_held'] else 'no'}")
    for prefix, label in (("round_trip", "round trip"), ("period_jitter", "tick period jitter"),
                          ("host_latency", "host latency (sample in -> answer out)")):
        text = _pct(stats, prefix)
        if text:
            lines.append(f"  {label} p50/p99/max: {text}")
    return lines
