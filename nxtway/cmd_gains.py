"""`nxtway gains`: the LQR servo design of facts section 2 on the linear model of the robot's parameters."""

from __future__ import annotations

import argparse
import json

from plant.gains import design_servo_gains
from plant.params import RobotParams, load_params_toml


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `nxtway gains`."""
    parser.add_argument("--params", metavar="FILE.toml", help="robot parameters ([robot] table or flat); default: the seed's")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of text")


def _pole(z: complex) -> str:
    return f"{z.real:.6g}" if z.imag == 0 else f"{z.real:.6g} {'+' if z.imag > 0 else '-'} {abs(z.imag):.6g}j"


def run(args: argparse.Namespace) -> int:
    """Design the gains and print them (text, or JSON with --json)."""
    params = load_params_toml(args.params) if args.params else RobotParams()
    design = design_servo_gains(params)
    if args.json:
        print(json.dumps(design.to_json()))
        return 0
    print("LQR servo design (Q = diag(1, 6e5, 1, 1, 4e2), R = 1e3 I), u = k_f . (ref - x) + k_i . e")
    print("k_f (theta, psi, theta_dot, psi_dot): " + ", ".join(f"{k:.6g}" for k in design.k_f))
    print(f"k_i: {design.k_i:.6g}")
    print("closed-loop poles: " + ", ".join(_pole(z) for z in design.poles_closed))
    print("open-loop poles (A1): " + ", ".join(_pole(z) for z in design.poles_open))
    return 0
