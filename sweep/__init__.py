"""Sweeps: many scenario variants run as one batch (issue 13): the sweep file, members, engines, result tables, `nxtway sweep`."""
