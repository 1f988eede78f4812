"""Reports about a run, made outside the per-tick path: raw fixed-point values plus their physical meaning."""

from __future__ import annotations


def calibration_report(
    offset_q20: int, tracked_offset_q20: int, restarts: int, windows: int, converged: bool, window_ticks: int
) -> dict:
    """The gyro calibration result as a JSON-able dict."""
    return {
        "converged": converged,
        "offset_q20": offset_q20,
        "offset_counts": offset_q20 / (1 << 20) if converged else None,
        "tracked_offset_q20": tracked_offset_q20,
        "tracked_offset_counts": tracked_offset_q20 / (1 << 20),
        "window_restarts": restarts,
        "windows_completed": windows,
        "window_ticks": window_ticks,
    }
