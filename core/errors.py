"""The one exception root for errors caused by the user's input (files, ports, options), and the check of an input file.

The command line prints these as one clear line and exits non-zero; anything
else is a bug and keeps its traceback.
"""


import math
import os
import stat

_KINDS = ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISDIR, "a directory"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


class NxtwayError(Exception):
    """A problem with what the user gave us, stated so that they can fix it; the command exits with `exit_code`."""

    exit_code = 2


class ConfigError(NxtwayError, ValueError):
    """A bad parameter, scenario or settings value; the message names the key."""


def require_regular_file(path: str | os.PathLike, what: str) -> None:
    """NxtwayError unless `path` is a regular file: reading a FIFO or a device as an input would wait forever."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return  # the caller's own open names a missing or unreadable file
    if not stat.S_ISREG(mode):
        kind = next((name for test, name in _KINDS if test(mode)), "not a regular file")
        raise NxtwayError(f"{os.fspath(path)}: {what} must be a regular file, this is {kind}")


def refuse_output_over_input(output: str | os.PathLike, inputs: dict[str | os.PathLike, str], option: str) -> None:
    """NxtwayError if `output` is one of `inputs` ({path: what it is}) by identity: same device and inode
    (a hard link, a symlink, another spelling)."""
    for path, what in inputs.items():
        try:
            same = os.path.samefile(output, path)
        except OSError:
            continue  # the output does not exist yet (or the input does not): nothing to destroy
        if same:
            raise NxtwayError(f"{option} {os.fspath(output)}: that is {what} ({os.fspath(path)}, the same file); choose another file")


def is_finite_number(value: object) -> bool:
    """An int or float (not a bool) that is a finite float: an integer too large for a float (a TOML file may hold one
    of any length) is not, and never raises OverflowError."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    if isinstance(value, int):
        return abs(value) < 2**1024
    return math.isfinite(value)


def shown(value: object) -> str:
    """A value as an error message shows it: repr, but a huge integer by its number of digits (in a list too)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10**30:
        return f"an integer of {len(str(abs(value))) if abs(value) < 10**4000 else 'more than 4000'} digits"
    if isinstance(value, list) and len(value) <= 16:
        return "[" + ", ".join(map(shown, value)) + "]"
    return repr(value)


def parse_toml(text: str, source: str) -> dict:
    """A TOML file's tables; ConfigError "SOURCE: not valid TOML: ..." for bad syntax and for nesting too deep to read
    (tomllib recurses: an array nested thousands deep would be a RecursionError)."""
    import tomllib

    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from None
    except RecursionError:
        raise ConfigError(f"{source}: not valid TOML: nested too deeply to read (arrays or tables thousands of levels deep)") from None
