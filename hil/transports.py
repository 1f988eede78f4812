"""The link transports `nxtway hil` and `nxtway device` offer, in one table: options, rate option, openers.

Each command adds the options of the transports on its side (one of them is
required) and opens the link the options name; a rate option (--baud,
--bitrate) given with a transport it does not belong to is refused here.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass

from core.errors import ConfigError
from hil.link import DeviceLink, HostLink
from hil.serial_port import DEFAULT_BAUD


@dataclass(frozen=True)
class Rate:
    """A transport's rate option: its flag, help text and default (None: the interface's own)."""

    option: str
    help: str
    default: int | None


BAUD = Rate("--baud", f"serial baud rate (default {DEFAULT_BAUD}; ignored on ptys and TCP)", DEFAULT_BAUD)
BITRATE = Rate("--bitrate", "CAN bit rate (default: the interface's)", None)


def _serial_host(port: str, baud: int | None) -> tuple[HostLink, str]:
    from hil.serial_link import open_host_link

    return open_host_link(port, baud), f"serial {port} @ {baud} baud"


def _serial_device(port: str, baud: int | None, accept_timeout_s: float | None) -> tuple[DeviceLink, str]:
    from hil.serial_link import open_device_link

    return open_device_link(port, baud, accept_timeout_s=accept_timeout_s), f"serial {port} @ {baud} baud"


def _can_host(spec: str, bitrate: int | None) -> tuple[HostLink, str]:
    from hil.can_link import open_host_link

    return open_host_link(spec, bitrate), f"can {spec}"


def _can_device(spec: str, bitrate: int | None, accept_timeout_s: float | None) -> tuple[DeviceLink, str]:
    from hil.can_link import open_device_link

    return open_device_link(spec, bitrate), f"can {spec}"


@dataclass(frozen=True)
class Transport:
    """One way to reach the other end: its option, its rate option, and how each side opens it."""

    option: str
    metavar: str
    host_help: str | None  # None: not offered by `nxtway hil`
    device_help: str
    rate: Rate
    open_host: Callable[[str, int | None], tuple[HostLink, str]] | None
    open_device: Callable[[str, int | None, float | None], tuple[DeviceLink, str]]
    to_url: Callable[[str], str] = str

    @property
    def dest(self) -> str:
        """The argparse attribute of the option."""
        return self.option.lstrip("-").replace("-", "_")


TRANSPORTS = (
    Transport("--serial", "PORT",
              "serial port: a path (/dev/ttyUSB0) or a pyserial URL (socket://HOST:PORT, rfc2217://..., loop://)",
              "serial port path or pyserial URL; 'pty' (pty://) creates a pseudo-terminal and prints its path",
              BAUD, _serial_host, _serial_device),
    Transport("--listen", "[HOST:]PORT", None,
              "serve the serial protocol on TCP (listen://HOST:PORT; HOST defaults to 127.0.0.1; port 0 picks one); "
              "the bridge connects with --serial socket://HOST:PORT",
              BAUD, None, _serial_device, lambda where: f"listen://{where}"),
    Transport("--can", "IFACE:CHANNEL", "python-can interface and channel, e.g. socketcan:can0, virtual:bench",
              "python-can interface and channel, e.g. socketcan:can0, virtual:bench",
              BITRATE, _can_host, _can_device),
)
RATES = tuple(dict.fromkeys(t.rate for t in TRANSPORTS))


def add_arguments(parser: argparse.ArgumentParser, device: bool) -> None:
    """The transport options of one side (exactly one is required) and the rate options."""
    where = parser.add_mutually_exclusive_group(required=True)
    for t in TRANSPORTS:
        text = t.device_help if device else t.host_help
        if text is not None:
            where.add_argument(t.option, metavar=t.metavar, help=text)
    for rate in RATES:
        parser.add_argument(rate.option, type=int, default=None, metavar="N", help=rate.help)


def _chosen(args: argparse.Namespace) -> tuple[Transport, str, int | None]:
    """The transport the options name, its URL or spec, and its rate; ConfigError for a rate of another transport."""
    t = next(t for t in TRANSPORTS if getattr(args, t.dest, None) is not None)
    for other in RATES:
        if other is not t.rate and getattr(args, other.option.lstrip("-")) is not None:
            raise ConfigError(f"{other.option} is for {_users(other)}; use {t.rate.option} with {t.option}")
    rate = getattr(args, t.rate.option.lstrip("-"))
    rate = t.rate.default if rate is None else rate
    if rate is not None and rate <= 0:
        raise ConfigError(f"{t.rate.option} must be positive, got {rate}")
    return t, t.to_url(getattr(args, t.dest)), rate


def _users(rate: Rate) -> str:
    return " or ".join(t.option for t in TRANSPORTS if t.rate is rate)


def open_host(args: argparse.Namespace) -> tuple[HostLink, str]:
    """The HostLink the options of `nxtway hil` ask for, and its name for the log."""
    t, where, rate = _chosen(args)
    return t.open_host(where, rate)


def open_device(args: argparse.Namespace, accept_timeout_s: float | None) -> tuple[DeviceLink, str]:
    """The DeviceLink the options of `nxtway device` ask for (a TCP listener waits up to accept_timeout_s), and its name for the log."""
    t, where, rate = _chosen(args)
    return t.open_device(where, rate, accept_timeout_s)
