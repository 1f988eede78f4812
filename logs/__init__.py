"""MCAP logs: recording every run, reading logs back, replay, info and plots."""
